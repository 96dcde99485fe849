"""``python -m harness.node {plant,controller} --scenario FILE.toml [--rig R] [zenoh flags]``.

Parses flags, loads the scenario (``--rig`` overrides its ``rig``), and calls the node's typed
``main(scenario, zenoh_args)``. Exit codes: 0 clean stop (SIGINT/SIGTERM or a ``stop`` event),
2 configuration error (message on stderr names the value), 1 any other tarc-hil error.
``tarc-hil node …`` is the same through the CLI (``register_node_parser``).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any, Sequence

from controller.errors import ConfigError, TarcHilError
from harness.transport import RUN_ID_ENV, add_zenoh_flags, zenoh_args_from

NODE_KINDS = ("plant", "controller")
EXIT_OK, EXIT_FAIL, EXIT_CONFIG = 0, 1, 2


def _add_node_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("node", choices=NODE_KINDS, help="which node to run")
    p.add_argument("--scenario", metavar="FILE.toml", help="scenario file (default: the built-in defaults)")
    p.add_argument("--rig", help="rig name: namespaces every key hil/<rig>/… (overrides the scenario)")
    p.add_argument("--run-id", dest="run_id", help="run identifier (informational, shown in the ready event)")
    add_zenoh_flags(p)


def build_node_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m harness.node", description="run one tarc-hil node process")
    _add_node_args(p)
    return p


def run_node(args: argparse.Namespace) -> int:
    """Load the scenario of ``args`` and run the node; raises ConfigError / TarcHilError."""
    from harness.scenario import load_scenario

    scenario = load_scenario(args.scenario, {"rig": args.rig})
    if args.run_id:
        os.environ[RUN_ID_ENV] = str(args.run_id)  # echoed in the node's ready event
    zargs = zenoh_args_from(args)
    if args.node == "plant":
        from plant_emulator.node import main as node_main_fn
    else:
        from controller.node import main as node_main_fn
    return int(node_main_fn(scenario, zargs))


def register_node_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``node`` to a CLI's subparsers (``func`` = run_node; the CLI maps the errors)."""
    p = subparsers.add_parser("node", help="run one node process (plant or controller) of a distributed run")
    _add_node_args(p)
    p.set_defaults(func=run_node)
    return p


def node_main(argv: Sequence[str] | None = None) -> int:
    args = build_node_parser().parse_args(argv)
    try:
        return run_node(args)
    except ConfigError as exc:
        print(f"tarc-hil node {args.node}: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except TarcHilError as exc:
        print(f"tarc-hil node {args.node}: error: {exc}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:  # a signal before the handlers were installed
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(node_main())
