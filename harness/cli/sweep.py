"""Sweep h × link delay (or jitter) × seeds, judge every run, draw the measured outcome over the
exact sampled-data region with Theorem 1 and the continuous-delay margin (DIR/sweep.json,
DIR/stability_map.png).

Exactly one of --delay-ms / --jitter-ms is the swept axis (A:B:N: from A to B in N steps; one of
them is required); the other may be a single value held constant. lockstep (default): simulated
time, deterministic (the same grid and seeds give byte-identical rows), on a local process pool
(--jobs) or a Dask cluster (--executor dask://HOST:PORT); realtime: the real processes over Zenoh,
one run at a time unless the machine has cores to spare. --h sets the scenario's h_s (--set h_s=…
is refused); a sweep takes at most 10000 runs.

Exit codes: 0 the sweep ran (whatever the runs' verdicts), 2 configuration error.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from controller.errors import ConfigError, empty_path
from harness.cli.common import (
    EXIT_OK,
    Formatter,
    add_json_flag,
    add_scenario_flags,
    load_from_args,
)


RANGE_FLAGS = ("--h", "--delay-ms", "--jitter-ms")
"""The flags whose value is a range A:B:N: a value starting with '-' is theirs, not an option."""

_DASH_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def join_dash_values(argv: Sequence[str]) -> list[str]:
    """``sweep … --h -0.01:0.02:2`` -> ``--h=-0.01:0.02:2``: argparse takes a value starting with '-'
    for an option unless it is a plain negative number, so such a range would never reach
    ``parse_range`` (and its "values must be finite and > 0"); other commands are left as they are."""
    out = list(argv)
    if not out or out[0] != "sweep":
        return out
    joined: list[str] = []
    i = 0
    while i < len(out):
        if out[i] in RANGE_FLAGS and i + 1 < len(out) and _DASH_VALUE.match(out[i + 1]):
            joined.append(f"{out[i]}={out[i + 1]}")
            i += 2
        else:
            joined.append(out[i])
            i += 1
    return joined


def _parsed(spec: str, flag: str, scale: float, problems: list[ConfigError], *,
            positive: bool = False) -> tuple[float, ...] | None:
    """parse_range, its ConfigError added to ``problems`` (None) instead of raised."""
    from harness.sweep import parse_range

    try:
        return parse_range(spec, flag, scale, positive=positive)
    except ConfigError as exc:
        problems.append(exc)
        return None


def axis_problem(delay_ms: str | None, jitter_ms: str | None) -> ConfigError | None:
    """The swept axis: exactly one of --delay-ms / --jitter-ms is a range A:B:N (the other may be one value)."""
    from harness.sweep import is_range

    if is_range(delay_ms) != is_range(jitter_ms):
        return None
    if is_range(delay_ms):
        return ConfigError("--delay-ms/--jitter-ms", [delay_ms, jitter_ms],
                           "both are ranges: only one of them is the swept axis A:B:N; give the other as one value")
    given = [(flag, value) for flag, value in (("--delay-ms", delay_ms), ("--jitter-ms", jitter_ms)) if value is not None]
    rule = "one of --delay-ms A:B:N or --jitter-ms A:B:N is required (the swept axis; the other may be one value)"
    if not given:
        return ConfigError("--delay-ms/--jitter-ms", "<missing>", rule)
    if len(given) == 1:
        return ConfigError(given[0][0], given[0][1], f"is one value, not a range: {rule}")
    return ConfigError("--delay-ms/--jitter-ms", [delay_ms, jitter_ms], f"both are one value, not a range: {rule}")


@contextlib.contextmanager
def interrupt_on_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the main thread while inside — the first one only:
    a second signal does not break the writing of the rows that the first one started."""
    from harness.transport.lifecycle import on_signals

    raised: list[str] = []

    def interrupt(name: str) -> None:
        if not raised:
            raised.append(name)
            raise KeyboardInterrupt(name)

    with on_signals(interrupt):
        yield


def cmd_sweep(args: argparse.Namespace) -> int:
    from harness.run.links import absolute_trace_paths
    from harness.run.orchestrator import prepare_out_dir
    from harness.sweep import (
        SweepSpec,
        check_sweep,
        grid_problems,
        is_range,
        realtime_jobs_note,
        realtime_parallelism,
        resumed_rows,
        run_problems,
        run_sweep,
        sweep_table,
    )

    # every flag on its own, every problem in one message
    problems: list[ConfigError] = []
    h_values = _parsed(args.h_range, "--h", 1.0, problems, positive=True)
    delay = None if args.delay_ms is None else _parsed(args.delay_ms, "--delay-ms", 1e-3, problems)
    jitter = None if args.jitter_ms is None else _parsed(args.jitter_ms, "--jitter-ms", 1e-3, problems)
    parsed_links = (args.delay_ms is None or delay is not None) and (args.jitter_ms is None or jitter is not None)
    axis_error = axis_problem(args.delay_ms, args.jitter_ms) if parsed_links else None
    if axis_error is not None:
        problems.append(axis_error)
    axis = "delay" if is_range(args.delay_ms) else "jitter"
    axis_values = None if (not parsed_links or axis_error is not None) else (delay if axis == "delay" else jitter)
    for item in args.set:
        if item.partition("=")[0].strip() == "h_s":
            problems.append(ConfigError("--set", item, "h_s is what the sweep varies: --h A:B:N sets it"))
    problems += grid_problems(h_values, None if axis_values is None else len(axis_values), args.seeds, args.link,
                              args.jitter_dist, args.mode, axis)
    problems += run_problems(args.jobs, args.executor, args.mode)
    empty = empty_path("--out", args.out, "'.' writes into the current one")
    if empty is not None:
        problems.append(empty)
    try:
        scenario = load_from_args(args)
    except ConfigError as exc:
        problems.append(exc)
    if problems:
        raise ConfigError.collect(problems)
    assert h_values is not None and axis_values is not None

    scenario = absolute_trace_paths(scenario, Path(args.scenario).parent if args.scenario else Path.cwd())
    fixed_delay = delay[0] if (delay is not None and axis != "delay") else 0.0
    fixed_jitter = jitter[0] if (jitter is not None and axis != "jitter") else 0.0
    spec = SweepSpec(base=scenario, h_values_s=h_values, axis=axis, axis_values_s=axis_values,
                     fixed_delay_s=fixed_delay, fixed_jitter_s=fixed_jitter, seeds=args.seeds, direction=args.link,
                     jitter_dist=args.jitter_dist, mode=args.mode)
    resumed = len(resumed_rows(spec, Path(args.out) / "sweep.json")) if args.resume else 0
    check_sweep(spec, args.out)  # before any line is printed: a refused sweep prints only its refusal
    prepare_out_dir(Path(args.out))  # and so is an --out that is a file or cannot be written
    jobs = args.jobs
    if args.mode == "realtime" and args.executor == "local":
        note = realtime_jobs_note(args.jobs)
        if note is not None:
            print(f"tarc-hil sweep: {note}", file=sys.stderr)
        jobs = realtime_parallelism(args.jobs)
    progress = None if args.quiet else sys.stderr
    if progress is not None:
        print(f"tarc-hil sweep: {len(spec.cells())} runs ({len(h_values)} h × {len(axis_values)} {axis} × {args.seeds} "
              f"seed(s)), {args.mode}, executor {args.executor}, jobs {jobs}; out {args.out}"
              + (f"; resumed: {resumed} finished, {len(spec.cells()) - resumed} to run" if args.resume else ""),
              file=progress)
    with interrupt_on_signals():  # SIGTERM as Ctrl-C: the finished cells' rows are written either way
        result = run_sweep(spec, args.out, jobs=args.jobs, executor=args.executor, progress=progress,
                           draw_map=not args.no_map, resume=args.resume)
    if result.removed_map is not None:
        print(f"tarc-hil sweep: removed {result.removed_map}: an earlier sweep's map, it would not match the new "
              "sweep.json (--no-map)", file=sys.stderr)
    if args.json:
        print(json.dumps(json.loads(result.sweep_json.read_text(encoding="utf-8")), indent=1))
    else:
        print(sweep_table(result, axis))
        t1 = result.theory["theorem1_h_max_s"]
        margin = result.theory["continuous_delay_margin_s"]
        print(f"\nTheorem 1 h_max {1e3 * t1:.1f} ms; continuous-delay margin "
              + ("-" if margin is None else f"{1e3 * margin:.1f} ms"))
        print(f"sweep: {result.sweep_json}" + (f"\nmap: {result.map_png}" if result.map_png else ""))
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("sweep", help="sweep h × link delay/jitter × seeds; stability map with theory and measured "
                                     "breakdown", description=__doc__, formatter_class=Formatter,
                       conflict_handler="resolve")  # --h is the swept range here, not the scenario's single h
    add_scenario_flags(p)
    p.add_argument("--h", dest="h_range", required=True, metavar="A:B:N",
                   help="sampling intervals, s (A to B in N steps, or one value)")
    p.add_argument("--delay-ms", metavar="A:B:N",
                   help="link delay per direction, ms: the swept range, or one value held constant; exactly one of "
                        "--delay-ms / --jitter-ms must be a range A:B:N")
    p.add_argument("--jitter-ms", metavar="A:B:N",
                   help="link jitter scale, ms: the swept range, or one value held constant; exactly one of "
                        "--delay-ms / --jitter-ms must be a range A:B:N")
    p.add_argument("--jitter-dist", default="uniform", choices=["uniform", "normal", "pareto", "paretonormal"],
                   help="jitter distribution")
    p.add_argument("--link", default="both", choices=["sensors", "commands", "both"], help="impaired direction(s)")
    p.add_argument("--seeds", type=int, default=1, metavar="K", help="seeds per cell (scenario seed, seed+1, …)")
    p.add_argument("--mode", default="lockstep", choices=["lockstep", "realtime"], help="simulated time or real processes")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="cells at once (realtime: at most max(1, cpus // 4); a line says so when clamped)")
    p.add_argument("--executor", default="local", metavar="local|dask://HOST:PORT",
                   help="where lockstep cells run: a local process pool, or an existing Dask cluster")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (sweep.json, stability_map.png)")
    p.add_argument("--no-map", action="store_true",
                   help="do not draw stability_map.png (one of an earlier sweep in DIR is removed)")
    p.add_argument("--resume", action="store_true",
                   help="DIR/sweep.json holds this sweep, interrupted: run only the cells it did not finish (lockstep)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_json_flag(p)
    p.set_defaults(func=cmd_sweep)
