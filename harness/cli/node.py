"""One node by itself, for runs spread over several hosts (the same as python -m harness.nodes ROLE …).

It prints what it waits for (the events key, its Zenoh endpoints, the start timeout) and the
scenario it uses, then runs until the orchestrator's stop, SIGINT or SIGTERM."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from controller.errors import ConfigError, empty_path
from harness.cli.common import EXIT_OK, Formatter, add_zenoh_flags, zenoh_args_from


def cmd_node(args: argparse.Namespace) -> int:
    from harness.nodes.registry import NODE_CLASSES, available_roles
    from harness.nodes.runner import run_node
    from harness.scenario import load_scenario
    from harness.wire.plan import RunPlan

    known = [str(r) for r in NODE_CLASSES]
    if args.role not in known:
        raise ConfigError("role", args.role, f"must be one of {', '.join(map(str, available_roles()))}")
    if args.role not in available_roles():
        raise ConfigError("role", args.role, f"node {args.role!r} is not available yet "
                                             f"(available: {', '.join(map(str, available_roles()))})")
    scenario = load_scenario(args.scenario, {"rig": args.rig})
    empty = empty_path("--run-dir", args.run_dir, "omit --run-dir for the current directory")
    if empty is not None:  # the recorder would write there unasked
        raise empty
    if args.run_dir is not None:
        from harness.run.orchestrator import prepare_out_dir

        prepare_out_dir(Path(args.run_dir), flag="--run-dir")
    if args.role == "recorder":  # known before the node starts: refuse it here, not once it is up (exit 1)
        from harness.nodes.recorder import RECORDING_FILE

        run_dir = Path(args.run_dir) if args.run_dir is not None else Path.cwd()
        recording = run_dir / RECORDING_FILE
        if recording.exists() and not recording.is_dir():  # a directory there: the writer's unwritable-path error
            raise ConfigError("--run-dir", str(run_dir),
                              f"must not hold a {RECORDING_FILE} already (a recording is never overwritten"
                              f"{'' if args.run_dir is not None else '; without --run-dir: the current directory'}); "
                              "start the recorder in a fresh directory or give another --run-dir")
    plan = None
    if args.plan:
        try:
            plan = RunPlan.model_validate_json(open(args.plan, encoding="utf-8").read())
        except OSError as exc:
            raise ConfigError("--plan", args.plan, f"must be a readable plan file ({exc.strerror})") from None
        except ValueError as exc:
            raise ConfigError("--plan", args.plan, f"must be a plan JSON file as `tarc-hil run` writes DIR/plan.json "
                                                   f"({_first_problems(exc)})") from None
    if plan is not None and plan.rig != scenario.rig:  # its token and start watch would be on one rig, its data on the other
        source = ("" if args.rig is not None else f" (the rig of --scenario {args.scenario})" if args.scenario
                  else " (the default rig: no --rig given)")
        raise ConfigError("--rig", scenario.rig, f"must be the rig of --plan {args.plan}, {plan.rig!r}{source}: "
                                                 f"give --rig {plan.rig}")
    if args.scenario is None:
        print(f"tarc-hil node {args.role}: no --scenario given: using the built-in default scenario", flush=True)
    return int(run_node(args.role, scenario, zenoh_args_from(args), plan=plan, run_id=args.run_id,
                        run_dir=args.run_dir) or EXIT_OK)


def add_node_arguments(p: argparse.ArgumentParser) -> None:
    from harness.nodes.registry import available_roles

    p.add_argument("role", metavar="ROLE", help=f"which node: {', '.join(map(str, available_roles()))}")
    p.add_argument("--scenario", metavar="FILE.toml", help="scenario file (default: the built-in defaults)")
    p.add_argument("--plan", metavar="FILE.json", help="the run's plan (default: the standard plan of the rig)")
    p.add_argument("--rig", help="rig name: namespaces every key hil/<rig>/… (overrides the scenario)")
    p.add_argument("--run-id", dest="run_id", help="run identifier (shown in the ready event and the log)")
    p.add_argument("--run-dir", dest="run_dir", metavar="DIR",
                   help="the run directory (the recorder writes DIR/run.mcap; default: the current directory)")
    add_zenoh_flags(p)


def register(sub: Any) -> None:
    p = sub.add_parser("node", help="start one node by itself", description=__doc__, formatter_class=Formatter)
    add_node_arguments(p)
    p.set_defaults(func=cmd_node)


def _first_problems(exc: ValueError, most: int = 3) -> str:
    """What is wrong with a plan file, by field: the first ``most`` of pydantic's errors (and how many more)."""
    errors = getattr(exc, "errors", None)
    if not callable(errors):
        return str(exc).splitlines()[0]
    found = errors()
    if not found:
        return str(exc).splitlines()[0]
    parts = [f"{'.'.join(map(str, e.get('loc', ()))) or 'the file'}: {e.get('msg')}" for e in found[:most]]
    more = f"; and {len(found) - most} more" if len(found) > most else ""
    return "; ".join(parts) + more
