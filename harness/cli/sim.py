"""`tarc-hil sim`: the closed loop in one process (plant, law, reference), sampled at h."""

from __future__ import annotations

import argparse
import sys
import tomllib
from typing import Any

from controller.errors import ConfigError
from harness.cli.common import (
    EXIT_FAIL,
    EXIT_OK,
    Formatter,
    add_json_flag,
    add_scenario_flags,
    check_one_output_form,
    load_from_args,
    print_json,
)


def parse_sweep(spec: str) -> tuple[str, list[Any]]:
    """'KEY=V1,V2,…' → (KEY, [values parsed as TOML scalars]), each value once (a row per value: a
    repeated one would print its row twice)."""
    k, sep, raw = spec.partition("=")
    if not sep or not k.strip() or not raw.strip():
        raise ConfigError("--sweep", spec, "must be KEY=V1,V2,… with a dotted scenario key")
    if raw.rstrip().endswith(","):
        raise ConfigError("--sweep", spec, "ends with a comma: a value is missing after it")
    try:
        values = tomllib.loads(f"v = [{raw}]")["v"]
    except tomllib.TOMLDecodeError:
        raise ConfigError("--sweep", spec, "values must be comma-separated TOML scalars") from None
    def same(a: Any, b: Any) -> bool:  # equal numbers however written (1e-2, 0.01); true is not 1
        return isinstance(a, bool) == isinstance(b, bool) and a == b

    repeated = [v for i, v in enumerate(values) if any(same(v, u) for u in values[:i])]
    if repeated:
        raise ConfigError("--sweep", spec, f"each value once: {', '.join(map(repr, repeated))} given again")
    return k.strip(), values


def cmd_seeded(args: argparse.Namespace, scenario: Any, sweeps: list[tuple[str, list[Any]]]) -> int:
    """--compare / --sweep with --seeds, --match or --law-gains (``harness.compare``); ``sweeps``: the
    parsed --sweep options."""
    from harness.compare import compare_seeds, parse_law_gains, sweep_seeds, to_json
    from harness.report.text import seeded_compare_table, seeded_sweep_table

    seeds = 1 if args.seeds is None else args.seeds
    extra = [parse_law_gains(g) for g in args.law_gains]
    if sweeps:
        if args.match:
            raise ConfigError("--match", args.match, "is a --compare option (not with --sweep)")
        from harness.compare import default_entries

        res = sweep_seeds(scenario, sweeps, seeds, [*default_entries(), *extra])
        if args.json:
            print_json(to_json(res))
        else:
            print(seeded_sweep_table(scenario, res, markdown=args.markdown))
        return EXIT_OK
    rows = compare_seeds(scenario, seeds, args.match, extra)
    if args.json:
        print_json(to_json(rows))
    else:
        print(seeded_compare_table(scenario, rows, markdown=args.markdown))
    return EXIT_FAIL if any(r["diverged"] for r in rows) else EXIT_OK


def cmd_sim(args: argparse.Namespace) -> int:
    from harness.report.text import compare_table, sim_table, sweep_header, sweep_table
    from harness.sim import compare, compare_sweep, run_sim, sim_steps

    if args.seeds is not None and args.seeds < 1:
        raise ConfigError("--seeds", args.seeds, "need at least 1 seed")
    check_one_output_form(args)
    seeded = args.seeds is not None or args.match is not None or bool(args.law_gains) or len(args.sweep or []) > 1
    if seeded and not (args.compare or args.sweep):
        given = [(flag, value) for flag, value, on in (
            ("--seeds", args.seeds, args.seeds is not None), ("--match", args.match, args.match is not None),
            ("--law-gains", args.law_gains, bool(args.law_gains))) if on]
        raise ConfigError.collect([ConfigError(flag, value, "belongs to --compare or --sweep: add one of them")
                                   for flag, value in given])
    for g in args.law_gains:
        from harness.compare import parse_law_gains

        parse_law_gains(g)
    if args.match is not None:
        from harness.compare import scalar_gains

        scalar_gains(load_from_args(args))
    scenario = load_from_args(args)
    sim_steps(scenario)
    sweeps = [parse_sweep(sw) for sw in args.sweep]
    for k, values in sweeps:  # every swept value checked before a note is printed or anything runs
        for v in values:
            sim_steps(scenario.with_overrides({k: v}))
    if scenario.duration_s <= scenario.sim.transient_s:
        print(f"tarc-hil sim: note: the tracking metrics use t >= sim.transient_s = {scenario.sim.transient_s:g} s: a "
              f"{scenario.duration_s:g} s run has none (they print '-', growth inf): run longer or lower sim.transient_s",
              file=sys.stderr)
    if scenario.links:
        print(f"tarc-hil sim: note: the scenario's links ({', '.join(link.name for link in scenario.links)}) are not "
              "applied: sim runs the law and the plant in one loop, with no transport to impair (`tarc-hil run` and "
              "`tarc-hil sweep` apply them)", file=sys.stderr)
    if seeded:
        return cmd_seeded(args, scenario, sweeps)
    if sweeps:
        k, values = sweeps[0]
        sweep = compare_sweep(scenario, k, values)
        if args.json:
            print_json([{"value": v, "results": [r.to_json() for r in rs]} for v, rs in sweep])
        else:
            print(sweep_header(scenario, k))
            print(sweep_table(k, sweep, markdown=args.markdown))
        return EXIT_OK
    if args.compare:
        results = compare(scenario)
        if args.json:
            print_json([r.to_json() for r in results])
        else:
            print(compare_table(scenario, results, markdown=args.markdown))
        return EXIT_FAIL if any(r.diverged for r in results) else EXIT_OK
    result = run_sim(scenario)
    if args.json:
        print_json(result.to_json())
    else:
        print(sim_table(result, markdown=args.markdown))
    return EXIT_FAIL if result.diverged else EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("sim", help="closed loop in one process (plant, law, reference), sampled at h",
                       description="The closed loop in one process, sampled at h with zero-order hold; prints the "
                                   "metrics (RMS/max tracking and cross-track error after the transient).",
                       formatter_class=Formatter)
    add_scenario_flags(p)
    p.add_argument("--compare", action="store_true", help="run all four laws on the same scenario")
    p.add_argument("--sweep", metavar="KEY=V1,V2,…", action="append", default=[],
                   help="--compare at each value of one scenario key, a row per value; repeatable with --seeds: one "
                   "row per distinct scenario over all sweeps (the base scenario once) and the tally of lowest errors")
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="--compare/--sweep: mean ± std over N disturbance seeds (seed, seed+1, …); adds TARC with the "
                   "σ-modification beside the paper's law, the measured and predicted ĉ drift, and the growth")
    p.add_argument("--match", choices=["torque"], help="--compare: add TDC and F-TDC with K1 = ω², K2 = 2ζω at the ω "
                   "whose mean RMS torque equals TARC's")
    p.add_argument("--law-gains", action="append", default=[], metavar="LAW=K1,K2",
                   help="--compare/--sweep: add LAW (tarc, tarc-sigma, ftdc, tdc) at these scalar gains (repeatable)")
    p.add_argument("--markdown", action="store_true", help="tables as Markdown (for docs)")
    add_json_flag(p)
    p.set_defaults(func=cmd_sim)
