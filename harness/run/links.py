"""Links of a run from the command line and trace files made absolute (the scenario's own ``[[links]]``
need nothing: they are part of the scenario).

``flag_link`` builds the link of ``tarc-hil run --delay-ms D --jitter-ms J --jitter-dist X
--loss-pct P --link DIR`` (named ``cli``), ``with_flag_link`` appends it to a scenario, and
``absolute_trace_paths`` rewrites every relative ``trace.csv_path`` against the scenario file's
folder, so the copy every node loads (DIR/scenario.toml) still finds its trace.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from controller.errors import ConfigError
from harness.impairment import load_trace_files
from harness.impairment.config import DIRECTIONS, JITTER_DISTRIBUTIONS, LinkConfig
from harness.scenario import Scenario

FLAG_LINK_NAME = "cli"
"""The name of the link the run flags describe (its topics: hil/<rig>/link/cli/…)."""


def flag_link(*, delay_ms: float | None = None, jitter_ms: float | None = None, jitter_dist: str | None = None,
              loss_pct: float | None = None, direction: str | None = None,
              name: str = FLAG_LINK_NAME) -> LinkConfig | None:
    """The link the flags describe; None when no flag is given. ConfigError names a bad flag value."""
    given = {"--delay-ms": delay_ms, "--jitter-ms": jitter_ms, "--jitter-dist": jitter_dist, "--loss-pct": loss_pct,
             "--link": direction}
    if all(v is None for v in given.values()):
        return None
    problems: list[ConfigError] = []
    if direction is not None and direction not in DIRECTIONS:
        problems.append(ConfigError("--link", direction, f"must be one of {', '.join(DIRECTIONS)}"))
    if jitter_dist is not None and jitter_dist not in JITTER_DISTRIBUTIONS:
        problems.append(ConfigError("--jitter-dist", jitter_dist, f"must be one of {', '.join(JITTER_DISTRIBUTIONS)}"))
    for flag, v in (("--delay-ms", delay_ms), ("--jitter-ms", jitter_ms)):
        if v is not None and not (math.isfinite(v) and v >= 0.0):
            problems.append(ConfigError(flag, v, "must be a finite number of milliseconds >= 0"))
    if loss_pct is not None and not (math.isfinite(loss_pct) and 0.0 <= loss_pct <= 100.0):
        problems.append(ConfigError("--loss-pct", loss_pct, "must be a percentage, a finite number in [0, 100]"))
    if problems:
        raise ConfigError.collect(problems)
    fields: dict[str, Any] = {"name": name, "direction": direction or "both"}
    if delay_ms is not None:
        fields["delay_s"] = float(delay_ms) / 1e3
    if jitter_ms is not None:
        fields["jitter_s"] = float(jitter_ms) / 1e3
    if jitter_dist is not None:
        fields["jitter_dist"] = jitter_dist
    if loss_pct is not None:
        fields["loss_pct"] = float(loss_pct)
    return LinkConfig(**fields)


def with_flag_link(scenario: Scenario, link: LinkConfig | None) -> Scenario:
    """``scenario`` with the flag link appended (a scenario link of the same name is a ConfigError)."""
    if link is None:
        return scenario
    if any(existing.name == link.name for existing in scenario.links):
        raise ConfigError("--delay-ms/--link", link.name, f"the scenario has a link named {link.name!r} already; "
                                                          "set it in the scenario file instead")
    links = [existing.model_dump() for existing in scenario.links] + [link.model_dump()]
    return scenario.with_overrides({"links": links})


def absolute_trace_paths(scenario: Scenario, base_dir: str | Path) -> Scenario:
    """Every relative ``links[i].trace.csv_path`` made absolute against ``base_dir`` (the scenario's folder)."""
    base = Path(base_dir).resolve()
    changed = False
    links = []
    for link in scenario.links:
        data = link.model_dump()
        trace = data.get("trace")
        if trace is not None and trace.get("csv_path") and not Path(trace["csv_path"]).is_absolute():
            trace["csv_path"] = str(base / trace["csv_path"])
            changed = True
        links.append(data)
    return scenario.with_overrides({"links": links}) if changed else scenario


def check_trace_files(scenario: Scenario) -> None:
    """Read every link's trace file as the link node will (``load_trace_files``): ConfigError naming the
    link, the file and the rule when one is missing or malformed — before a run starts any node."""
    for link in scenario.links:
        trace = link.trace
        if trace is None or trace.csv_path is None or trace.delays_s is not None:
            continue
        try:
            load_trace_files(link.impairment())
        except ConfigError as exc:  # every problem kept, each under the link's name
            raise ConfigError.collect([ConfigError(_trace_problem_name(link.name, name), value, rule)
                                       for name, value, rule in exc.problems]) from None


def _trace_problem_name(link: str, name: str) -> str:
    """``trace.column`` -> ``links['up'].trace.column``; a row (``delays.csv:3.delay_s``) -> ``links['up'].trace
    delays.csv:3.delay_s``."""
    return f"links[{link!r}].{name}" if name.startswith("trace.") else f"links[{link!r}].trace {name}"
