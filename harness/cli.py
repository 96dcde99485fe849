"""`tarc-hil` command line: thin commands, each calling one typed function.

Exit codes: 0 success / pass, 1 failure (a run's verdict ``fail``, a diverged sim), 2 bad
configuration or usage (the message names the value and the rule).
"""

from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Callable, Sequence

from controller.errors import ConfigError, TarcHilError

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_CONFIG = 2


def _version() -> str:
    try:
        return version("tarc-hil")
    except PackageNotFoundError:  # running from a source tree
        return "0+unknown"


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=False))


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", metavar="FILE.toml", help="scenario file (defaults: the documented Pioneer-3 scenario)")
    p.add_argument("--controller", choices=["tarc", "ftdc", "tdc", "asmc"], help="control law")
    p.add_argument("--plant", choices=["pioneer3dx", "arm2"], help="plant model")
    p.add_argument("--h", type=float, dest="h_s", metavar="SECONDS", help="sampling interval h, s")
    p.add_argument("--duration", type=float, dest="duration_s", metavar="SECONDS", help="run length, s")
    p.add_argument("--payload-kg", type=float, metavar="KG", help="payload of the chosen plant, kg")
    p.add_argument("--seed", type=int, metavar="N", help="disturbance seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any scenario field by dotted key, value in TOML syntax (repeatable)")


def scenario_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Dotted-key overrides from the shared scenario flags (CLI wins over the file)."""
    import tomllib

    ov: dict[str, Any] = {
        "controller.kind": getattr(args, "controller", None),
        "plant": getattr(args, "plant", None),
        "h_s": getattr(args, "h_s", None),
        "duration_s": getattr(args, "duration_s", None),
        "seed": getattr(args, "seed", None),
    }
    for item in getattr(args, "set", []) or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError("--set", item, "must be KEY=VALUE with a dotted scenario key")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw  # bare word: a string
        ov[key.strip()] = value
    return ov


def load_from_args(args: argparse.Namespace) -> Any:
    """The scenario of the shared flags: file, then overrides; --payload-kg goes to the chosen plant."""
    from harness.scenario import load_scenario

    scenario = load_scenario(getattr(args, "scenario", None), scenario_overrides(args))
    payload = getattr(args, "payload_kg", None)
    if payload is not None:
        scenario = scenario.with_overrides({f"{scenario.plant}.payload_kg": payload})
    return scenario


# ----------------------------------------------------------------------------- sim
def cmd_sim(args: argparse.Namespace) -> int:
    from harness.report_text import compare_table, sim_table, sweep_header, sweep_table
    from harness.sim import compare, compare_sweep, run_sim

    scenario = load_from_args(args)
    if args.sweep:
        key, values = parse_sweep(args.sweep)
        sweep = compare_sweep(scenario, key, values)
        if args.json:
            _print_json([{"value": v, "results": [r.to_json() for r in rs]} for v, rs in sweep])
        else:
            print(sweep_header(scenario, key))
            print(sweep_table(key, sweep, markdown=args.markdown))
        return EXIT_OK
    if args.compare:
        results = compare(scenario)
        if args.json:
            _print_json([r.to_json() for r in results])
        else:
            print(compare_table(scenario, results, markdown=args.markdown))
        return EXIT_FAIL if any(r.diverged for r in results) else EXIT_OK
    result = run_sim(scenario)
    if args.json:
        _print_json(result.to_json())
    else:
        print(sim_table(result))
    return EXIT_FAIL if result.diverged else EXIT_OK


def parse_sweep(spec: str) -> tuple[str, list[Any]]:
    """'KEY=V1,V2,…' → (KEY, [values parsed as TOML scalars])."""
    import tomllib

    key, sep, raw = spec.partition("=")
    if not sep or not key.strip() or not raw.strip():
        raise ConfigError("--sweep", spec, "must be KEY=V1,V2,… with a dotted scenario key")
    try:
        values = tomllib.loads(f"v = [{raw}]")["v"]
    except tomllib.TOMLDecodeError:
        raise ConfigError("--sweep", spec, "values must be comma-separated TOML scalars") from None
    return key.strip(), values


# ----------------------------------------------------------------------------- theory
def cmd_theory(args: argparse.Namespace) -> int:
    from harness.theory_cmd import format_sweep_markdown, format_theory_report, load_gain_file, theory_report, theory_sweep

    empirical_fn: Callable[..., float] | None = None
    if args.empirical:
        from harness.sim import empirical_margin

        empirical_fn = empirical_margin
    if args.omega_sweep:
        try:
            omegas = [float(w) for w in args.omega_sweep.split(",")]
        except ValueError:
            raise ConfigError("--omega-sweep", args.omega_sweep, "must be comma-separated numbers (rad/s)") from None
        rows = theory_sweep(omegas, args.zeta, args.lam, args.varsigma, empirical_fn=empirical_fn)
        if args.json:
            _print_json(rows)
        else:
            print(format_sweep_markdown(rows))
        return EXIT_OK
    n = args.n
    if args.gains_file:
        k1, k2 = load_gain_file(args.gains_file)
        n = int(k1.shape[0])
    else:
        k1, k2 = args.k1, args.k2
    report = theory_report(k1, k2, n=n, lam=args.lam, varsigma=args.varsigma,
                           empirical=args.empirical, empirical_fn=empirical_fn)
    if args.json:
        _print_json(report)
    else:
        print(format_theory_report(report))
    return EXIT_OK


# ----------------------------------------------------------------------------- bench
def cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "controller":
        from harness.bench import bench_controller, format_bench

        res = bench_controller(steps=args.steps)
    else:
        from harness.bench_transport import bench_transport as run_transport
        from harness.bench import format_bench

        res = run_transport(samples=args.steps)
    if args.json:
        _print_json(res)
    else:
        print(format_bench(res))
    return EXIT_OK


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tarc-hil",
        description="Hardware-in-the-loop test harness for the TARC controller of Roy & Kar "
        "(with TDC, F-TDC and ASMC baselines): in-process sim, theory, distributed runs over Zenoh.",
        epilog="exit codes: 0 success/pass, 1 failure (verdict fail, diverged), 2 configuration error",
    )
    parser.add_argument("--version", action="version", version=f"tarc-hil {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p_sim = sub.add_parser("sim", help="closed loop in one process (plant, law, reference), sampled at h")
    _scenario_args(p_sim)
    p_sim.add_argument("--compare", action="store_true", help="run all four laws on the same scenario")
    p_sim.add_argument("--sweep", metavar="KEY=V1,V2,…",
                       help="--compare at each value of one scenario key, one table row per value")
    p_sim.add_argument("--markdown", action="store_true", help="tables as Markdown (for docs)")
    p_sim.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p_sim.set_defaults(func=cmd_sim)

    p_th = sub.add_parser("theory", help="Theorems 1/2 delay bounds with certificates, exact and empirical margins")
    p_th.add_argument("--k1", type=float, default=25.0, help="K1 (scalar times identity), 1/s²")
    p_th.add_argument("--k2", type=float, default=10.0, help="K2 (scalar times identity), 1/s")
    p_th.add_argument("--gains-file", metavar="FILE", help="JSON or TOML file with matrices k1, k2")
    p_th.add_argument("--n", type=int, default=2, help="plant dimension for scalar gains (a gains file sets its own)")
    p_th.add_argument("--lambda", type=int, dest="lam", default=2, help="Λ of Lemma 1")
    p_th.add_argument("--varsigma", type=float, default=0.03, help="ς of Lemma 1, s")
    p_th.add_argument("--empirical", action="store_true",
                      help="also bisect the largest h at which each law stays bounded in the default sim scenario "
                      "(its estimator window follows h: ς = (Λ + ½)·h, not --varsigma)")
    p_th.add_argument("--omega-sweep", metavar="W1,W2,…", help="table over K1 = ω², K2 = 2ζω for these ω")
    p_th.add_argument("--zeta", type=float, default=1.0, help="ζ for --omega-sweep")
    p_th.add_argument("--json", action="store_true")
    p_th.set_defaults(func=cmd_theory)

    p_b = sub.add_parser("bench", help="benchmarks that print figures beside a baseline measured in the same run")
    p_b.add_argument("what", choices=["controller", "transport"])
    p_b.add_argument("--steps", type=int, default=10_000, help="samples per measurement (>= 10000 for p99)")
    p_b.add_argument("--json", action="store_true")
    p_b.set_defaults(func=cmd_bench)

    _add_distributed_commands(sub)
    return parser


def _add_distributed_commands(sub: Any) -> None:
    """`run` and `node` (harness/cli_run.py) take the same scenario flags."""
    from harness import cli_run

    cli_run.register(sub, _scenario_args)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"tarc-hil: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except TarcHilError as exc:
        print(f"tarc-hil: error: {exc}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
