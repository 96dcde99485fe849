"""A distributed HIL run: spawn and supervise the nodes over Zenoh, judge, write DIR/summary.json.

The recorder writes DIR/run.mcap; summary.json and DIR/report/ (report.html, PNG plots) are built
from it, as `tarc-hil report` does (--no-record: no recording, the summary from the live collector;
--no-report: the recording and its summary, no plots or HTML).
--foxglove serves the live topics to the Foxglove app.

Exit codes: 0 verdict pass; 1 verdict fail (a node died / hung / was not ready, cross-track beyond
the limit, no command applied, the plant's watchdog tripped, the effective delay beyond its limit,
the tracking diverged — the run then stops at once, naming the
time — or the run was interrupted by SIGINT/SIGTERM at any time before summary.json was written:
clean stop, summary written); 2 configuration error (the message names the value and the rule,
nothing is started).

Link flags (--delay-ms, --jitter-ms, --jitter-dist, --loss-pct, --link) put a link process on the
chosen direction(s) (docs/faults.md); summary.json then reports what it did under "links".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from controller.errors import empty_path
from harness.cli.common import EXIT_FAIL, EXIT_OK, Formatter, add_json_flag, add_scenario_flags, load_from_args


def scenario_with_links(args: argparse.Namespace) -> Any:
    """The scenario of the flags with the link flags applied and trace paths made absolute."""
    from harness.run.links import absolute_trace_paths, flag_link, with_flag_link

    scenario = load_from_args(args)
    link = flag_link(delay_ms=args.delay_ms, jitter_ms=args.jitter_ms, jitter_dist=args.jitter_dist,
                     loss_pct=args.loss_pct, direction=args.link)
    scenario = with_flag_link(scenario, link)
    base = Path(args.scenario).parent if getattr(args, "scenario", None) else Path.cwd()
    return absolute_trace_paths(scenario, base)


def add_link_flags(p: argparse.ArgumentParser) -> None:
    """The impairment flags (one link named 'cli'; the full set, several links: [[links]] in the scenario)."""
    g = p.add_argument_group("link impairment (one link named 'cli'; bursts, outages, traces, correlation, several "
                             "links: [[links]] in the scenario TOML)")
    g.add_argument("--delay-ms", type=float, metavar="D", help="constant delay per direction, ms")
    g.add_argument("--jitter-ms", type=float, metavar="J", help="jitter scale, ms (see --jitter-dist)")
    g.add_argument("--jitter-dist", choices=["uniform", "normal", "pareto", "paretonormal"],
                   help="jitter distribution (netem's tables; default uniform on [D-J, D+J))")
    g.add_argument("--loss-pct", type=float, metavar="P", help="Bernoulli loss, percent")
    g.add_argument("--link", choices=["sensors", "commands", "both"],
                   help="which direction the link impairs (default both when any link flag is given)")


def cmd_run(args: argparse.Namespace) -> int:
    from harness.report.text import summary_table
    from harness.run.contention import CpuBurn
    from harness.run.links import check_trace_files
    from harness.run.orchestrator import RunOptions, check_scenario_file_outside, default_out_dir, run_hil
    from harness.run.plan import build_plan

    scenario = scenario_with_links(args)
    if args.rig is not None:
        scenario = scenario.with_overrides({"rig": args.rig})
    opts = RunOptions(external=tuple(args.external), listen=tuple(args.listen), connect=tuple(args.connect),
                      can=args.can, emulator=not args.no_emulator, can_log=args.can_log,
                      can_clear_estop=args.can_clear_estop, can_sample_time=args.can_sample_time,
                      grace_s=args.grace, progress=sys.stderr,
                      progress_line=not args.quiet, theory=not args.no_theory,
                      cpu_burn=tuple(CpuBurn(d) for d in args.cpu_burn), record=not args.no_record,
                      report=not args.no_report, foxglove_port=args.foxglove)
    if args.plan:  # refused as the run refuses (which checks both itself: Orchestrator), before anything is printed
        opts.check()
        check_trace_files(scenario)
        from harness.run.can_plan import auto_note

        resolved = scenario.resolved()
        plan = build_plan(resolved, args.can, tuple(args.external), record=not args.no_record,
                          emulator=not args.no_emulator, can_log=args.can_log,
                          clear_estop=args.can_clear_estop, can_sample_time=args.can_sample_time)
        note = auto_note(resolved, args.can)  # why --can auto gave the plan no bus, as the run says
        if note is not None:
            print(f"tarc-hil run: {note}", file=sys.stderr)
        print(plan.model_dump_json(indent=2) if args.json else plan.describe())  # --json: the plan.json a run writes
        return EXIT_OK
    empty = empty_path("--out", args.out, "omit --out for runs/<UTC timestamp>-<rig>")  # not runs/ unnoticed
    if empty is not None:
        raise empty
    out = Path(args.out) if args.out is not None else default_out_dir(scenario.rig)
    check_scenario_file_outside(out, args.scenario)
    summary = run_hil(scenario, out, opts)
    if args.json:
        print(json.dumps(summary.to_json(), indent=2))
    else:
        print(summary_table(summary))
        if summary.links:
            from harness.report.links import links_table

            print("\n" + links_table(summary.links))
        print(f"\nsummary: {out / 'summary.json'}")
        if summary.artifacts.get("mcap"):
            print(f"recording: {summary.artifacts['mcap']}")
        if summary.artifacts.get("report"):
            print(f"report: {summary.artifacts['report']}")
    return EXIT_OK if summary.verdict == "pass" else EXIT_FAIL


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="distributed HIL run: spawn and supervise the nodes over Zenoh, judge, "
                                   "write summary.json", description=__doc__, formatter_class=Formatter)
    add_scenario_flags(p)
    add_link_flags(p)
    p.add_argument("--out", metavar="DIR", help="run directory (default: runs/<UTC timestamp>-<rig>)")
    p.add_argument("--rig", metavar="R", help="rig name: namespaces the Zenoh keys hil/<rig>/… (default: scenario.rig)")
    p.add_argument("--can", default="auto", metavar="MODE",
                   help="CAN path between the bridge and the robot: 'auto' (SocketCAN vcan0 where the kernel has it, "
                        "else udp_multicast with a port derived from the rig), 'socketcan:<channel>' (vcan0, can0), "
                        "'udp_multicast[:<group>][:<port>][?ttl=N]', or 'none' (plant <-> controller directly over Zenoh)")
    p.add_argument("--no-emulator", action="store_true",
                   help="drive a real robot on the CAN bus (no plant node; e.g. --can socketcan:can0): no truth, so the "
                        "verdict judges supervision, the robot's watchdog and its motors enabled only")
    p.add_argument("--can-log", metavar="FILE.log",
                   help="write every frame the bridge sends or receives to a candump-format log "
                        "(replay: python -m can.player FILE.log)")
    p.add_argument("--can-sample-time", choices=["robot", "receive"], default="robot",
                   help="time stamp of the bridge's sensor messages: the robot's sampling clock mapped onto the "
                        "bridge's (regular, as sampled), or each frame's receive time (carries the bus jitter)")
    p.add_argument("--can-clear-estop", action="store_true",
                   help="at start, clear a robot e-stop latched before the run (real robots; the emulator starts unlatched)")
    p.add_argument("--external", action="append", default=[], metavar="NODE",
                   help="do not spawn NODE; wait for one started elsewhere (repeatable; multi-host)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="orchestrator Zenoh listen endpoint (default tcp/127.0.0.1:<free port>); nodes connect to the first")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="extra Zenoh endpoint to connect to")
    p.add_argument("--grace", type=float, default=3.0, metavar="SECONDS", help="stop → SIGTERM → SIGKILL grace period, s")
    p.add_argument("--no-theory", action="store_true", help="do not compute the theory for the run's gains")
    p.add_argument("--cpu-burn", type=float, action="append", default=[], metavar="DUTY",
                   help="a process burning a core at this duty (0..1] during the run, for scheduling jitter "
                        "(repeatable)")
    p.add_argument("--no-record", action="store_true",
                   help="no recorder: no DIR/run.mcap and no report (summary.json from the orchestrator's collector)")
    p.add_argument("--no-report", action="store_true",
                   help="record, but build no DIR/report/ (plots, HTML): summary.json still comes from DIR/run.mcap; "
                        "`tarc-hil report DIR/run.mcap` builds the report later")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the live topics to the Foxglove app on ws://127.0.0.1:PORT (default port 8765; 0: free)")
    p.add_argument("--plan", action="store_true", help="print the run's plan (nodes, keys, publishers, consumers) and exit; "
                                                       "with --json the plan as DIR/plan.json holds it")
    p.add_argument("--quiet", action="store_true", help="no live progress line on stderr (lifecycle messages stay)")
    add_json_flag(p)
    p.set_defaults(func=cmd_run)
