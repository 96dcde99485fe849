"""The dependency rule of the project, checked on the source (issue 7; README *Layout*).

controller ← plant_emulator, can_bridge ← harness: ``controller`` imports nothing else of the
project; ``plant_emulator`` and ``can_bridge`` only ``controller.types``/``controller.errors``
(and themselves); inside ``harness``, ``evaluate`` never imports ``transport`` or ``run``;
``harness.impairment`` is pure like the domain packages (controller's errors and types only), so
the scenario may hold its link configs and the evaluation its delay statistics; third-party
boundaries: zenoh only in ``harness/transport/``, python-can/cantools only in ``can_bridge/``,
mcap only in ``harness/record/``, subprocess only in ``harness/run/``. And no
import cycle between modules (lazy imports inside functions count; ``if TYPE_CHECKING:`` blocks do
not). Every import of every module is read from its AST, so a new module is covered at once.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import REPO

PACKAGES = ("controller", "plant_emulator", "can_bridge", "harness")


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _modules()
EXTENSIONS = {_module_name(p) for pkg in PACKAGES for p in (REPO / pkg).rglob("*.c")}
"""C extension modules (``plant_emulator/_rk4.c`` is ``plant_emulator._rk4``): they import nothing of the
project, and an import of one is an import of it, not of its package."""


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(path: Path) -> list[tuple[str, int]]:
    """(imported module name, line) of every import outside TYPE_CHECKING blocks; relative imports
    resolved; ``from pkg import name`` is ``pkg.name`` when that is a module of the project."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")
                parent = parent[: len(parent) - (node.level - 1)]
                base = ".".join([*parent, base] if base else parent)
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.append((sub if sub in MODULES else base, node.lineno))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


IMPORTS = {m: _imports(p) for m, p in MODULES.items()}


def _project(name: str) -> str | None:
    """The project module an import refers to (longest known prefix), None for third-party."""
    if name in EXTENSIONS:
        return None  # a leaf: no project import leaves it
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        cand = ".".join(parts[:i])
        if cand in MODULES:
            return cand
    return None


def _violations(where: str, allowed: tuple[str, ...]) -> list[str]:
    bad = []
    for mod, imports in IMPORTS.items():
        if mod != where and not mod.startswith(where + "."):
            continue
        for name, line in imports:
            target = _project(name)
            if target is None or target == where or target.startswith(where + "."):
                continue
            if not any(target == a or target.startswith(a + ".") for a in allowed):
                bad.append(f"{MODULES[mod].relative_to(REPO)}:{line} imports {target}")
    return bad


@pytest.mark.parametrize("package, allowed", [
    ("controller", ()),
    ("plant_emulator", ("controller.types", "controller.errors")),
    ("can_bridge", ("controller.types", "controller.errors")),
    # harness.theory_sampled: the pure composition of the sampled-data analysis (issue 8: the run verdict's check)
    ("harness.evaluate", ("controller", "plant_emulator", "harness.evaluate", "harness.scenario", "harness.wire",
                          "harness.impairment", "harness.theory_sampled")),
    ("harness.wire", ("controller.errors", "controller.types")),
    ("harness.impairment", ("controller.errors", "controller.types")),
    ("harness.scenario", ("controller", "plant_emulator", "harness.impairment.config")),
    ("harness.transport", ("controller.errors", "harness.wire")),
])
def test_layers_import_only_what_they_may(package: str, allowed: tuple[str, ...]) -> None:
    assert _violations(package, allowed) == []


@pytest.mark.parametrize("third_party, home", [
    ("zenoh", ("harness.transport",)),
    ("can", ("can_bridge",)),
    ("cantools", ("can_bridge",)),
    ("mcap", ("harness.record",)),
    ("subprocess", ("harness.run",)),
])
def test_third_party_boundaries(third_party: str, home: tuple[str, ...]) -> None:
    bad = []
    for mod, imports in IMPORTS.items():
        if any(mod == h or mod.startswith(h + ".") for h in home):
            continue
        for name, line in imports:
            if name == third_party or name.startswith(third_party + "."):
                bad.append(f"{MODULES[mod].relative_to(REPO)}:{line} imports {name}")
    assert bad == [], f"{third_party} may be imported only under {home}"


def _sccs(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
                continue
            if nxt not in index:
                index[nxt] = low[nxt] = counter
                counter += 1
                stack.append(nxt)
                on_stack.add(nxt)
                work.append((nxt, iter(sorted(graph[nxt]))))
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
    return out


def test_no_import_cycle_between_modules() -> None:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, imports in IMPORTS.items():
        for name, _ in imports:
            target = _project(name)
            if target is not None and target != mod:
                graph[mod].add(target)
    assert _sccs(graph) == []


def test_the_checker_sees_imports() -> None:
    """The rule cannot pass vacuously: known imports are found, relative and lazy ones included."""
    assert any(n == "controller.errors" for n, _ in IMPORTS["controller.config"])
    assert _violations("harness.cli", ("controller",)) != []  # a layer that imports more is caught
    assert any(n == "zenoh" for n, _ in IMPORTS["harness.transport.zenoh_backend"])
    assert any(_project(n) == "harness.run.plan" for n, _ in IMPORTS["harness.cli.run"])  # a lazy import
    assert len(MODULES) > 50


def test_pytest_collects_every_test_directory() -> None:
    """``testpaths`` lists the suite's directories; a test directory missing from it would silently
    never run."""
    import tomllib

    paths = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["pytest"]["ini_options"]["testpaths"]
    listed = {REPO / p for p in paths}
    tests = REPO / "tests"
    wanted = {d for d in tests.iterdir() if d.is_dir() and any(d.rglob("test_*.py"))} | set(tests.glob("test_*.py"))
    assert wanted <= listed, sorted(str(p.relative_to(REPO)) for p in wanted - listed)


README_WHERE = {"scipy": "scipy", "eclipse-zenoh": "zenoh", "python-can": "can", "cantools": "cantools",
                "mcap": "mcap", "zstandard": "zstandard", "tomli-w": "tomli_w", "matplotlib": "matplotlib",
                "foxglove-sdk": "foxglove", "cryptography": "cryptography"}
"""Rows of README *Dependencies and why* whose "where" column names every place the project's packages
import the package (backticked paths), by the module they import."""


@pytest.mark.parametrize("package", sorted(README_WHERE))
def test_readme_dependency_table_names_every_importer(package: str) -> None:
    """The table said scipy was imported in controller/theory/ and plant_emulator/reference.py while
    controller/matrices.py imported it too: every importing module lies under a path the row names."""
    rows = [line for line in (REPO / "README.md").read_text(encoding="utf-8").splitlines()
            if line.startswith((f"| {package} |", f"| {package} ("))]
    assert len(rows) == 1, f"README has no single dependency row for {package}"
    where = [w.rstrip("/") for w in rows[0].split("|")[2].split("`")[1::2]]
    top = README_WHERE[package]
    importers = {str(MODULES[mod].relative_to(REPO)) for mod, imports in IMPORTS.items()
                 if any(name == top or name.startswith(top + ".") for name, _ in imports)}
    assert importers, f"nothing of the project imports {top}"
    unnamed = sorted(p for p in importers if not any(p == w or p.startswith(w + "/") for w in where))
    assert unnamed == [], f"README's row for {package} names {where}, not these importers"
