"""`tarc-hil run` and `tarc-hil node` (issue 4), registered by harness/cli.py when this module exists.

Exit codes (as the rest of the CLI): 0 verdict pass, 1 verdict fail (a node died / hung / was not
ready, the tracking diverged, cross-track beyond the limit, no command applied, the plant's
watchdog tripped, the effective delay beyond ``verdict.max_effective_delay_s`` — see
harness.scenario.VerdictSection — or the run was interrupted by SIGINT/SIGTERM at any time before
summary.json was written: clean stop, summary written, exit 1 so the summary is not hidden behind
130), 2 configuration error (the message names the value and the rule).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Callable

EXIT_OK, EXIT_FAIL, EXIT_CONFIG = 0, 1, 2
# Same as harness.orchestrator.NODE_ROLES / AVAILABLE_ROLES (tests/unit/test_summary.py checks); repeated
# here so that building the CLI parser does not import the orchestrator.
NODE_ROLES = ("plant", "controller", "bridge", "link", "recorder")
AVAILABLE_ROLES = ("plant", "controller")


def cmd_run(args: argparse.Namespace) -> int:
    from harness.cli import load_from_args
    from harness.orchestrator import default_out_dir, run_hil
    from harness.summary import summary_table

    scenario = load_from_args(args)
    if args.rig is not None:
        scenario = scenario.with_overrides({"rig": args.rig})
    out = Path(args.out) if args.out else default_out_dir(scenario.rig)
    summary = run_hil(scenario, out, external=args.external, progress=sys.stderr, progress_line=not args.quiet,
                      listen=args.listen, connect=args.connect, can=args.can, grace_s=args.grace)
    if args.json:
        print(json.dumps(summary.to_json(), indent=2))
    else:
        print(summary_table(summary))
        print(f"\nsummary: {out / 'summary.json'}")
    return EXIT_OK if summary.verdict == "pass" else EXIT_FAIL


def cmd_node(args: argparse.Namespace) -> int:
    if args.role not in AVAILABLE_ROLES:
        print(f"tarc-hil: configuration error: node {args.role!r} is not available yet "
              f"(available: {', '.join(AVAILABLE_ROLES)})", file=sys.stderr)
        return EXIT_CONFIG
    from harness.node import node_main  # the node engineer's entry point (lazy: zenoh, numpy…)

    return int(node_main([args.role, *args.node_args]))


def register(sub: Any, scenario_args_fn: Callable[[argparse.ArgumentParser], None]) -> None:
    """Add `run` and `node` to the tarc-hil subparsers."""
    p = sub.add_parser("run", help="distributed HIL run: spawn and supervise the nodes over Zenoh, judge, write summary.json",
                       description=__doc__)
    scenario_args_fn(p)
    p.add_argument("--out", metavar="DIR", help="run directory (default: runs/<UTC timestamp>-<rig>)")
    p.add_argument("--rig", metavar="R", help="rig name: namespaces the Zenoh keys hil/<rig>/… (default: scenario.rig)")
    p.add_argument("--can", default="none", metavar="MODE",
                   help="CAN path: 'none' wires plant <-> controller directly over Zenoh (the only option for now)")
    p.add_argument("--external", action="append", default=[], metavar="NODE", choices=None,
                   help="do not spawn NODE; wait for one started elsewhere (repeatable; multi-host)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="orchestrator Zenoh listen endpoint (default tcp/127.0.0.1:<free port>); nodes connect to the first")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="extra Zenoh endpoint to connect to")
    p.add_argument("--grace", type=float, default=3.0, metavar="SECONDS", help="SIGTERM → SIGKILL grace period, s")
    p.add_argument("--json", action="store_true", help="print summary.json instead of the table")
    p.add_argument("--quiet", action="store_true", help="no live progress line on stderr (lifecycle messages stay)")
    p.set_defaults(func=cmd_run)

    # Our own `node` parser (not harness.node.register_node_parser): it must also know the roles that
    # do not exist yet (bridge, link, recorder) and refuse them with exit code 2; everything after the
    # role goes verbatim to the node engineer's harness.node.node_main.
    pn = sub.add_parser("node", help="start one node by itself (plant, controller; bridge/link/recorder: not yet)",
                        description="tarc-hil node ROLE --scenario FILE [--rig R] [--run-id ID] [zenoh flags]: "
                                    "the same as python -m harness.node ROLE …")
    pn.add_argument("role", choices=NODE_ROLES, help="which node")
    pn.add_argument("node_args", nargs=argparse.REMAINDER,
                    help="--scenario FILE [--rig R] [--run-id ID] [--connect EP]... [--listen EP]... "
                         "[--zenoh-config FILE] [--cfg KEY:VALUE]...")
    pn.set_defaults(func=cmd_node)
