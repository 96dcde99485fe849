"""`tarc-hil bench`: benchmarks that print figures beside a baseline measured in the same run."""

from __future__ import annotations

import argparse
from typing import Any

from controller.errors import ConfigError
from harness.cli.common import EXIT_OK, Formatter, add_json_flag, print_json


def _benches(names: tuple[str, ...]) -> str:
    return " and ".join(f"`bench {n}`" for n in names)


def _given(**values: Any) -> dict[str, Any]:
    """The options given (not None): the benchmark's own defaults hold for the rest."""
    return {k: v for k, v in values.items() if v is not None}


def cmd_bench(args: argparse.Namespace) -> int:
    from harness.report.text import format_bench

    owners: dict[str, tuple[str, ...]] = {
        "--duration": ("lockstep",), "--repeats": ("lockstep",), "--profile": ("lockstep",),
        "--steps": ("controller", "transport"), "--idle-steps": ("controller",)}
    given = [(flag, v) for flag, v in (("--duration", args.duration), ("--repeats", args.repeats),
                                       ("--profile", args.profile or None), ("--steps", args.steps),
                                       ("--idle-steps", args.idle_steps)) if v is not None]
    misplaced = [(flag, v) for flag, v in given if args.what not in owners[flag]]
    if misplaced:  # a flag another benchmark reads would be ignored here: refused, not silently dropped
        raise ConfigError.collect([ConfigError(flag, v, f"belongs to {_benches(owners[flag])}, not `bench {args.what}`")
                                   for flag, v in misplaced])
    if args.what == "lockstep":
        from harness.bench.lockstep import bench_lockstep, format_lockstep_bench

        res = bench_lockstep(**_given(duration_s=args.duration, repeats=args.repeats), profile=args.profile)
        print_json(res) if args.json else print(format_lockstep_bench(res))
        return EXIT_OK
    if args.what == "controller":
        from harness.bench.controller import bench_controller

        res = bench_controller(**_given(steps=args.steps, idle_steps=args.idle_steps))
    else:
        from harness.bench.transport import bench_transport

        res = bench_transport(**_given(samples=args.steps))
    if args.json:
        print_json(res)
    else:
        print(format_bench(res))
        if "targets" in res:
            from harness.bench.transport import format_targets

            print(format_targets(res["targets"]))
        if res.get("cpu_latency"):
            print(res["cpu_latency"]["text"])
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks that print figures beside a baseline measured in the same run",
                       description="controller: per-law step time beside a plain numpy PD law; transport: Zenoh round "
                                   "trip beside raw UDP, and the HIL loop at 100 Hz and 1 kHz; lockstep: simulated "
                                   "seconds per CPU second of lockstep runs (with and without a link) beside the "
                                   "in-process sim.",
                       formatter_class=Formatter)
    p.add_argument("what", choices=["controller", "transport", "lockstep"], help="what to measure")
    p.add_argument("--steps", type=int, default=None,
                   help="controller: steps per law (10000 to 1000000: at least 10000 for a meaningful p99); transport: "
                        "round trips (1000 to 1000000); default 10000")
    p.add_argument("--idle-steps", type=int, default=None,
                   help="controller: steps of PD and TARC each after 10 ms asleep (the 100 Hz loop's case; 0: none; "
                        "at most --steps; default 200)")
    p.add_argument("--duration", type=float, default=None, help="lockstep: simulated seconds per run (default 20)")
    p.add_argument("--repeats", type=int, default=None, help="lockstep: runs per case, the best reported (default 3)")
    p.add_argument("--profile", action="store_true", help="lockstep: also show where the time goes, by part of the code")
    add_json_flag(p)
    p.set_defaults(func=cmd_bench)
