"""The credentials of a run on disk: one Zenoh session config per identity, written 0600.

``prepare_security(plan, mode, directory)`` generates fresh credentials for one run (what the
orchestrator does in configure: DIR/security/, mode 0700) — a random password per identity and the
user:password dictionaries of the accepting sessions (acl), or a CA and one certificate per identity,
embedded base64 in each config (tls) — and writes ``manifest.json`` (no secret: which file is whose,
which endpoints each node listens on and connects to). ``load_security(directory)`` reads a bundle
made beforehand (``transport.security_dir``: multi-host runs, where every host needs its node's
file). The configs are built by ``harness.transport.security`` (pure); secrets never reach a log,
the ready events or summary.json (the scenario holds only the mode and the directory).

``python -m harness.run.security --scenario FILE --out DIR [--mode tls] [--listen NODE=ENDPOINT]… [--force]``
makes such a bundle (with ``plan.json``, the plan it was made for) and prints the orchestrator's and
every node's command line, shell-quoted, that run that plan (docs/security.md); every bad value is a
ConfigError before anything is written, and an ``--out`` holding a bundle is kept unless ``--force``
(which removes the earlier bundle's own files first: ``remove_bundle``).
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from controller.errors import ConfigError, empty_path
from harness.transport.security import (
    ORCHESTRATOR,
    SecurityMode,
    TlsMaterial,
    check_endpoint,
    check_host,
    check_mode,
    direct_links,
    identities,
    listening_nodes,
    new_zid,
    parse_endpoint,
    scheme,
    session_config,
    with_scheme,
)
from harness.transport.zenoh_backend import free_tcp_endpoint
from harness.wire.plan import RunPlan

MANIFEST = "manifest.json"
PLAN = "plan.json"
"""The bundle command writes the plan the bundle was made for beside it (no secret): the printed node
command lines pass it as ``--plan`` (a node on a CAN run needs the plan's CAN link)."""
RETRY = "#exit_on_failure=false;retry_period_init_ms=100;retry_period_max_ms=1000"
"""Appended to a direct-link endpoint: the acceptor may start later than its connector."""


@dataclass(frozen=True)
class SecurityFiles:
    """Where a run's credentials are (see the module docstring). Paths only: no secret in here."""

    mode: SecurityMode
    directory: Path
    configs: Mapping[str, Path] = field(default_factory=dict)
    listen: Mapping[str, list[str]] = field(default_factory=dict)
    connect: Mapping[str, list[str]] = field(default_factory=dict)

    def node_args(self, name: str) -> list[str]:
        """The flags node ``name`` needs: its config file and the direct links it opens."""
        if self.mode == "off":
            return []
        args = ["--zenoh-config", str(self.configs[name])]
        for ep in self.connect.get(name, []):
            args += ["--connect", ep]
        return args

    def describe(self) -> str:
        if self.mode == "off":
            return "transport security off (plain TCP, no authentication, no access control)"
        what = ("user/password authentication (one-way: the accepting side identifies) + access control"
                if self.mode == "acl" else "mutual TLS (certificate per node, CN = node name) + access control")
        return f"transport security {self.mode}: {what}; credentials in {self.directory} (0600)"


def _write_secret(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)


def _private_dir(directory: Path, flag: str) -> Path:
    if directory.exists() and not directory.is_dir():
        raise ConfigError(flag, str(directory), "must be a directory (it names a file)")
    try:
        directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        os.chmod(directory, 0o700)
    except OSError as exc:
        raise ConfigError(flag, str(directory), f"must be creatable by this user ({exc.strerror})") from None
    return directory


def _tls_material(plan: RunPlan, hosts: Sequence[str]) -> dict[str, TlsMaterial]:
    from harness.transport.certs import CertificateAuthority

    ca = CertificateAuthority(f"tarc-hil {plan.rig} CA")
    out = {}
    for who in identities(plan):
        issued = ca.issue(who, hosts)
        out[who] = TlsMaterial(ca.cert_pem, issued.cert_pem, issued.key_pem)
    return out


def prepare_security(plan: RunPlan, mode: str, directory: str | os.PathLike[str], *, zenoh_mode: str = "peer",
                     listen: Mapping[str, str] | None = None,
                     hosts: Sequence[str] = ("127.0.0.1", "::1", "localhost"),
                     flag: str = "security directory") -> SecurityFiles:
    """Generate and write the credentials of a run (module docstring); ``mode`` "off" writes nothing.
    ``flag``: what a refusal of ``directory`` names (the bundle command's ``--out``).

    listen: node -> the endpoint it listens on (``check_listen``): acl, an accepting node's endpoint
    for its direct links (default: a free loopback port); tls, any node's (default
    ``tls/127.0.0.1:0``); hosts: TLS subject alternative names of every certificate."""
    m = check_mode(mode)
    d = Path(directory)
    if m == "off":
        return SecurityFiles("off", d)
    chosen = dict(listen or {})
    problems = check_listen(plan, m, chosen)
    if problems:
        raise ConfigError.collect(problems)
    _private_dir(d, flag)
    links = direct_links(plan) if m == "acl" else []
    acceptors = listening_nodes(plan, m) if m == "acl" else []
    listen_of: dict[str, list[str]] = {}
    connect_of: dict[str, list[str]] = {n.name: [] for n in plan.nodes}
    for a in acceptors:
        ep = chosen.get(a) or free_tcp_endpoint()
        listen_of[a] = [ep]
        for acc, conn in links:
            if acc == a:
                connect_of[conn].append(ep.split("#", 1)[0] + RETRY)
    if m == "tls":
        for n in plan.nodes:
            listen_of[n.name] = [chosen.get(n.name) or "tls/127.0.0.1:0"]
    passwords = {who: secrets.token_urlsafe(24) for who in identities(plan)} if m == "acl" else {}
    zids = {who: new_zid(secrets.randbits(128)) for who in identities(plan)} if m == "acl" else None
    tls = _tls_material(plan, hosts) if m == "tls" else {}
    configs: dict[str, Path] = {}
    for who in identities(plan):
        dictionary = None
        if m == "acl":
            may_connect = ([n.name for n in plan.nodes] if who == ORCHESTRATOR
                           else [conn for acc, conn in links if acc == who])
            if may_connect:
                dictionary = d / f"{who}.users"
                _write_secret(dictionary, "".join(f"{u}:{passwords[u]}\n" for u in may_connect).encode())
        conf = session_config(plan, m, who, zenoh_mode="router" if who == ORCHESTRATOR else zenoh_mode,
                              listen=listen_of.get(who, []), password=passwords.get(who),
                              dictionary_file=None if dictionary is None else str(dictionary.resolve()),
                              tls=tls.get(who), zids=zids)
        path = d / f"{who}.json5"
        _write_secret(path, json.dumps(conf, indent=2).encode())
        configs[who] = path
    manifest = {"mode": m, "rig": plan.rig, "identities": {
        who: {"config": configs[who].name, "listen": listen_of.get(who, []), "connect": connect_of.get(who, [])}
        for who in identities(plan)}}
    _write_secret(d / MANIFEST, json.dumps(manifest, indent=2).encode())
    return SecurityFiles(m, d, configs, listen_of, connect_of)


def check_listen(plan: RunPlan, mode: SecurityMode, listen: Mapping[str, str],
                 what: str = "--listen") -> list[ConfigError]:
    """The problems of a node -> listen endpoint mapping (none: it is fine), each naming ``what`` and
    ``NODE=ENDPOINT``: the node must listen in ``mode`` (``listening_nodes``), the endpoint must be
    one of the mode's protocol, and in acl mode one that its connectors can connect to."""
    nodes = listening_nodes(plan, mode)
    problems = []
    for node, ep in listen.items():
        item = f"{node}={ep}"
        if node not in nodes:
            if node == ORCHESTRATOR:
                why = " (the orchestrator listens on the router endpoint, --router)"
            elif node in identities(plan):
                why = f" ({node} accepts no direct link in acl mode: it has no listener)"
            else:
                why = ""
            problems.append(ConfigError(what, item, f"must name a node that listens in {mode} mode: "
                                                    f"{', '.join(nodes) or 'none'}{why}"))
            continue
        try:
            check_endpoint(what, ep, mode, connected_to=mode == "acl")
        except ConfigError as exc:
            problems.append(ConfigError(what, item, exc.rule))
    return problems


def load_security(directory: str | os.PathLike[str], plan: RunPlan, mode: str) -> SecurityFiles:
    """A bundle written by ``prepare_security`` (``transport.security_dir``), checked against the run:
    its manifest names every identity of the plan, and the config file of each session started on
    this host (the orchestrator's, every spawned node's) is here; an external node's may be missing."""
    d = Path(directory)
    m = check_mode(mode)
    try:
        manifest: dict[str, Any] = json.loads((d / MANIFEST).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError("transport.security_dir", str(d), f"must hold a {MANIFEST} ({exc.strerror})") from None
    except ValueError as exc:
        raise ConfigError("transport.security_dir", str(d), f"{MANIFEST} must be JSON ({exc})") from None
    problems = []
    if manifest.get("mode") != m:
        problems.append(ConfigError("transport.security_dir", str(d),
                                    f"holds {manifest.get('mode')!r} credentials, the scenario asks for {m!r}"))
    if manifest.get("rig") != plan.rig:
        problems.append(ConfigError("transport.security_dir", str(d),
                                    f"was made for rig {manifest.get('rig')!r}, this run is rig {plan.rig!r}"))
    ids = manifest.get("identities", {})
    unnamed = [w for w in identities(plan) if w not in ids]
    if unnamed:
        problems.append(ConfigError("transport.security_dir", str(d), f"has no config for {', '.join(unnamed)}"))
    # the files of the sessions started here: an external node's file is on its own host only (docs/security.md)
    here = [ORCHESTRATOR, *[n.name for n in plan.nodes if n.spawned]]
    absent = [w for w in here if w in ids and not (d / ids[w].get("config", "")).is_file()]
    if absent:
        problems.append(ConfigError("transport.security_dir", str(d),
                                    f"has no config for {', '.join(absent)} (no {', '.join(ids[w].get('config', '?') for w in absent)} "
                                    "here: sessions started on this host need theirs; an --external node's file "
                                    "is needed on its own host only)"))
    if problems:
        raise ConfigError.collect(problems)
    return SecurityFiles(m, d, {w: d / ids[w]["config"] for w in identities(plan)},
                         {w: list(ids[w].get("listen", [])) for w in identities(plan)},
                         {w: list(ids[w].get("connect", [])) for w in identities(plan)})


def run_security(scenario: Any, plan: RunPlan, out_dir: Path) -> SecurityFiles:
    """The credentials of one run of ``scenario``: its ``transport.security_dir`` bundle, else fresh
    ones in ``out_dir``/security (nothing for ``transport.security = "off"``, which refuses a
    ``transport.security_dir``: a bundle given without its mode would be ignored)."""
    tr = scenario.transport
    if tr.security == "off" and tr.security_dir is not None:  # else the run would go unsecured, silently
        raise ConfigError("transport.security_dir", tr.security_dir,
                          'needs transport.security = "acl" or "tls", the bundle\'s mode (it is "off": the bundle '
                          "would be ignored and the run unsecured); set both, as `tarc-hil security` prints them")
    if tr.security == "off":
        return SecurityFiles("off", out_dir / "security")
    if tr.security_dir is not None:
        return load_security(tr.security_dir, plan, tr.security)
    return prepare_security(plan, tr.security, out_dir / "security", zenoh_mode=tr.mode)


# ------------------------------------------------------------------------- bundle command
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The bundle command's flags (``python -m harness.run.security``, ``tarc-hil security``)."""
    p.add_argument("--scenario", metavar="FILE.toml", help="the scenario of the runs (its rig and plan)")
    p.add_argument("--rig", help="rig name (overrides the scenario)")
    p.add_argument("--out", required=True, metavar="DIR", help="where to write the bundle (created 0700)")
    p.add_argument("--mode", choices=["acl", "tls"], help="default: the scenario's transport.security")
    p.add_argument("--listen", action="append", default=[], metavar="NODE=ENDPOINT",
                   help="where a node listens (repeatable). acl: each accepting node (the recorder, and the plant "
                        "or, on a CAN run, the bridge), e.g. plant=tcp/10.0.0.7:7450 — its connectors connect there, so "
                        "give one for every accepting node on a multi-host run (default: a loopback port); tls: any "
                        "node, e.g. plant=tls/10.0.0.7:7450 (default tls/127.0.0.1:0: reached through the router only)")
    p.add_argument("--host", action="append", default=[], metavar="ADDRESS",
                   help="tls: an address or DNS name to put in every certificate (repeatable; loopback always)")
    p.add_argument("--router", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                   help="the orchestrator's endpoint, where every node connects (for the printed command lines; "
                        "tcp/ or tls/ follows the mode; a multi-host run needs an address the nodes' hosts reach)")
    p.add_argument("--can", default="none", metavar="MODE", help="the runs' CAN path (as tarc-hil run --can)")
    p.add_argument("--no-record", action="store_true", help="the runs have no recorder (as tarc-hil run --no-record)")
    p.add_argument("--force", action="store_true",
                   help="replace a bundle DIR already holds (new CA, keys and passwords: every copy of the old one "
                        "on other hosts stops working; the old bundle's files are removed first, other files kept); "
                        "without it an existing bundle is refused")


def parse_listen(items: Sequence[str], what: str = "--listen") -> tuple[dict[str, str], list[ConfigError]]:
    """``NODE=ENDPOINT`` items as a mapping, and the problems of the malformed or repeated ones."""
    listen: dict[str, str] = {}
    problems = []
    for item in items:
        node, sep, ep = item.partition("=")
        if not sep or not node or not ep:
            problems.append(ConfigError(what, item, "must be NODE=ENDPOINT, e.g. plant=tcp/10.0.0.7:7450"))
        elif node in listen:
            problems.append(ConfigError(what, item, f"gives {node} a second endpoint (it has {listen[node]})"))
        else:
            listen[node] = ep
    return listen, problems


def bundle(args: argparse.Namespace) -> int:
    """Write a bundle and print every node's command line; raises ConfigError on bad input (every
    problem found, before anything is written)."""
    from harness.run.plan import build_plan
    from harness.scenario import load_scenario

    scenario = load_scenario(args.scenario, {"rig": args.rig}).resolved()
    mode = check_mode(args.mode or scenario.transport.security)
    if mode == "off":
        raise ConfigError("--mode", mode, "must be acl or tls (the scenario's transport.security is off)")
    plan = build_plan(scenario, args.can, record=not args.no_record)  # the plan the runs will have
    out = Path(args.out).resolve()
    listen, problems = parse_listen(args.listen)
    empty = empty_path("--out", args.out, "the bundle would be written (and chmod 0700) into the current directory")
    if empty is not None:
        problems.append(empty)
    problems += check_listen(plan, mode, listen)
    hosts: list[str] = []
    for h in args.host:
        try:
            hosts.append(check_host("--host", h))
        except ConfigError as exc:
            problems.append(exc)
    if hosts and mode != "tls":
        problems.append(ConfigError("--host", hosts[0], "is for tls mode only (it names the certificates' hosts; "
                                                         f"{mode} mode has no certificate)"))
    try:
        parse_endpoint("--router", args.router)
        router = with_scheme(args.router, mode)
        check_endpoint("--router", router, mode, connected_to=True)
    except ConfigError as exc:
        problems.append(ConfigError("--router", args.router, exc.rule))
        router = args.router
    if (out / MANIFEST).exists() and not args.force:
        problems.append(ConfigError("--out", str(out), f"already holds a bundle ({MANIFEST}): a new one replaces its "
                                                       "CA, keys and passwords, and the copies on other hosts stop "
                                                       "working; give --force to replace it, or another --out"))
    if problems:
        raise ConfigError.collect(problems)
    removed = remove_bundle(out) if args.force else []
    files = prepare_security(plan, mode, out, zenoh_mode=scenario.transport.mode, listen=listen,
                             hosts=("127.0.0.1", "::1", "localhost", *hosts), flag="--out")
    _write_secret(out / PLAN, plan.model_dump_json(indent=2).encode())
    for line in command_lines(plan, files, router, scenario_file=args.scenario, record=not args.no_record,
                              given_listen=listen):
        print(line)
    stale = sorted(p.name for p in removed if not p.exists())
    if stale:
        print(f"note: --force removed the earlier bundle's {', '.join(stale)} (no part of the new bundle)")
    return 0


def remove_bundle(directory: Path) -> list[Path]:
    """Remove the files an earlier bundle wrote in ``directory`` — its manifest, plan.json and the
    NAME.json5 / NAME.users of each identity its manifest names — so that no old credential stays
    beside a new bundle (e.g. a node the new plan has not, or a .users file tls mode has not);
    nothing else in the directory is touched. Returns what was removed."""
    names: list[str] = []
    try:
        identities_ = json.loads((directory / MANIFEST).read_text(encoding="utf-8")).get("identities", {})
        names = [who for who in identities_ if isinstance(who, str) and who and Path(who).name == who]
    except (OSError, ValueError, AttributeError):
        pass  # no readable manifest: its own file and plan.json only
    removed = []
    for path in [directory / MANIFEST, directory / PLAN,
                 *(directory / f"{who}{ext}" for who in names for ext in (".json5", ".users"))]:
        if path.is_file():
            path.unlink()
            removed.append(path)
    return removed


def command_lines(plan: RunPlan, files: SecurityFiles, router: str, *, scenario_file: str | None, record: bool,
                  given_listen: Mapping[str, str]) -> list[str]:
    """What the bundle command prints: what the bundle is, the orchestrator's and every node's command
    line (``LABEL: COMMAND``, each argument shell-quoted, no placeholder: pasted, the run's plan is
    the bundle's), then warnings for loopback endpoints (given or defaulted) and what to copy where."""
    scen = ["--scenario", str(Path(scenario_file).resolve())] if scenario_file else []
    can = plan.can.bus if plan.can is not None else "none"
    orch = ["tarc-hil", "run", *scen, "--rig", plan.rig, "--can", can, *([] if record else ["--no-record"]),
            "--set", f"transport.security={files.mode}", "--set", f"transport.security_dir={files.directory}",
            "--listen", router, *[a for n in plan.nodes for a in ("--external", n.name)]]
    lines = [files.describe(), f"orchestrator: {shlex.join(orch)}"]
    for n in plan.nodes:
        argv = ["tarc-hil", "node", n.name, *scen, "--plan", str(files.directory / PLAN), "--rig", plan.rig,
                *files.node_args(n.name), "--connect", router]
        lines.append(f"{n.name}: {shlex.join(argv)}")
    lines.append("note: the orchestrator's line marks every node --external (each started by hand with its line); "
                 "drop the --external of a node the orchestrator should start on its own host")
    if any(n.name == "recorder" for n in plan.nodes):
        lines.append("note: the recorder writes run.mcap into the directory it starts in (or --run-dir DIR) and never "
                     "overwrites one: start each run's recorder in a fresh directory, or add --run-dir DIR")
    proto = scheme(files.mode)
    if parse_endpoint("--router", router).loopback:
        lines.append(f"warning: the router endpoint {router} is loopback: nodes on other hosts cannot reach it; "
                     f"give --router {proto}/HOST:PORT for a multi-host run")
    loopback = [node for node in listening_nodes(plan, files.mode)
                if parse_endpoint(node, files.listen[node][0]).loopback]
    if files.mode == "acl":
        for node in loopback:
            who = ", ".join(conn for acc, conn in direct_links(plan) if acc == node)
            lines.append(f"warning: {node} listens on {files.listen[node][0]}, loopback"
                         + ("" if node in given_listen else " (the default)")
                         + f": {who} cannot connect to it from another host; give --listen {node}={proto}/HOST:PORT "
                         "for a multi-host run")
    elif loopback:
        lines.append(f"note: {', '.join(loopback)} listen on loopback"
                     + (" (the default, tls/127.0.0.1:0)" if all(n not in given_listen for n in loopback) else "")
                     + f": other hosts reach them through the router only; --listen NODE={proto}/HOST:PORT lets "
                     "them link directly")
    d = files.directory
    lines.append(f"copy to each host, at the same paths: {d / PLAN}"
                 + (f", {scen[1]}" if scen else "")
                 + f" and the files of who runs there, {d}/NAME.json5"
                 + (f" and {d}/NAME.users where there is one" if files.mode == "acl" else "")
                 + " (the orchestrator's too); keep them 0600")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.run.security", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return bundle(args)
    except ConfigError as exc:
        print(f"python -m harness.run.security: configuration error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
