"""`tarc-hil theory`: Theorem 1/2 delay bounds with certificates, the exact continuous-delay margin
and, optionally, the empirical breakdown in the sim; the exact sampled-data stability region of
the loop we run (``--sampled``, ``--map``); the emulator validation table (``--validate``); the
readings of Theorem 2 (``--theorem2-readings``).

Every flag value is checked before any computation starts (a ConfigError, exit 2, naming the value
and the rule).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any, Callable

from controller.errors import ConfigError
from harness.cli.common import EXIT_OK, Formatter, add_json_flag, check_one_output_form, print_json

DEFAULT_K1 = 25.0
DEFAULT_K2 = 10.0
DEFAULT_H_S = 0.01
DEFAULT_LAM = 2


def _finite(name: str, v: float | None, rule: str, *, lo: float = 0.0, strict: bool = True) -> None:
    if v is None:
        return
    ok = math.isfinite(v) and (v > lo if strict else v >= lo)
    if not ok:
        raise ConfigError(name, v, rule)


def _numbers(name: str, text: str | None, rule: str, *, strict: bool) -> list[float] | None:
    """'A' or 'A,B,…' as floats, each finite and > 0 (strict) or >= 0."""
    if text is None:
        return None
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise ConfigError(name, text, f"must be a number or comma-separated numbers ({rule})") from None
    bad = [v for v in vals if not (math.isfinite(v) and (v > 0.0 if strict else v >= 0.0))]
    if bad:
        raise ConfigError(name, text, rule)
    return vals


def _check_map_path(path: str | None) -> Path | None:
    """The --map path, its directory created and probed for writing (before any computation)."""
    if path is None:
        return None
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise ConfigError("--map", path, "the stability map is written as a .png file (name must end in .png)")
    if p.is_dir():
        raise ConfigError("--map", path, "must name a file, not a directory")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        probe = p.parent / f".tarc-hil-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError("--map", path, f"its directory must be one this user can create and write ({exc.strerror})") from None
    return p


def check_args(args: argparse.Namespace) -> dict[str, Any]:
    """Every flag value checked (ConfigError naming it) before anything is computed; returns the
    parsed list values."""
    modes = [m for m in ("sampled", "validate", "theorem2_readings") if getattr(args, m)]
    if len(modes) > 1:
        raise ConfigError("--" + modes[1].replace("_", "-"), True, f"cannot be combined with --{modes[0].replace('_', '-')}")
    if args.map and not args.sampled:
        raise ConfigError("--map", args.map, "draws the sampled-data region: use it with --sampled")
    if args.omega_sweep and modes:
        raise ConfigError("--omega-sweep", args.omega_sweep, f"is a Theorem 1/2 table: not with --{modes[0].replace('_', '-')}")
    check_one_output_form(args)
    if args.markdown and not (args.validate or args.theorem2_readings):
        where = f"--{modes[0].replace('_', '-')}" if modes else ("--omega-sweep" if args.omega_sweep else "the Theorem 1/2 report")
        already = " (its table is Markdown already)" if args.omega_sweep and not modes else ""
        raise ConfigError("--markdown", True, f"applies to the --validate and --theorem2-readings tables, not to {where}{already}")
    if args.empirical and modes:
        raise ConfigError("--empirical", True, f"belongs to the Theorem 1/2 report: not with --{modes[0].replace('_', '-')}")
    if not (args.sampled or args.validate):  # the sampled-data analysis' flags would be ignored: refuse them
        where = ("--theorem2-readings" if args.theorem2_readings else
                 "--omega-sweep" if args.omega_sweep else "the Theorem 1/2 report")
        for flag, v in (("--controller", args.controller), ("--latency-ms", args.latency_ms),
                        ("--m-hat-ratio", args.m_hat_ratio), ("--c-hat", args.c_hat)):
            if v is not None:
                raise ConfigError(flag, v, f"belongs to the sampled-data analysis: use it with --sampled or --validate "
                                           f"(not used by {where})")
    if args.omega_sweep and not modes:  # the sweep's gains are K1 = ω², K2 = 2ζω: given ones would be ignored
        for flag, v in (("--k1", args.k1), ("--k2", args.k2), ("--gains-file", args.gains_file)):
            if v is not None:
                raise ConfigError(flag, v, "is not used by --omega-sweep (its gains are K1 = ω², K2 = 2ζω per ω)")
    if args.theorem2_readings and args.gains_file:
        raise ConfigError("--gains-file", args.gains_file, "is not used by --theorem2-readings (it takes scalar gains: "
                                                           "give --k1 and --k2)")
    if args.sim_duration is not None and not args.validate:
        raise ConfigError("--sim-duration", args.sim_duration, "is the length of --validate's sim runs: use it with "
                                                               "--validate (not used otherwise)")
    if args.c_hat is not None and args.validate:
        raise ConfigError("--c-hat", args.c_hat, "applies to --sampled only (--validate analyses each law at its ĉ₀)")
    for name, v in (("k1", args.k1), ("k2", args.k2)):
        if v is not None and not math.isfinite(v):
            raise ConfigError(name, v, "gain must be a finite number (and K1, K2 positive definite)")
    _finite("--h", args.h_s, "sampling interval must be a finite number > 0 s")
    _finite("--varsigma", args.varsigma, "estimation window ς must be a finite number > 0 s")
    _finite("--c-hat", args.c_hat, "ĉ must be a finite number >= 0", strict=False)
    if args.lam is not None and args.lam < 2:
        raise ConfigError("lambda", args.lam, "Λ must be an integer >= 2 (the derivative order F-TDC/TARC need)")
    latencies = _numbers("--latency-ms", args.latency_ms, "input latency must be finite and >= 0 ms", strict=False)
    from controller.theory.sampled import H_HI_S, MAX_DELAY_SAMPLES

    most_ms = MAX_DELAY_SAMPLES * H_HI_S * 1e3
    if latencies is not None and any(v >= most_ms for v in latencies):
        raise ConfigError("--latency-ms", args.latency_ms, f"must be below {most_ms:g} ms: the sampled-data analysis "
                                                           f"takes at most {MAX_DELAY_SAMPLES} samples of latency at the "
                                                           f"largest h it scans ({H_HI_S * 1e3:g} ms)")
    from harness.theory import MAX_N

    if not 1 <= args.n <= MAX_N:
        raise ConfigError("--n", args.n, f"plant dimension must be an integer from 1 to {MAX_N}: scalar gains "
                                         "give every joint the same bounds, so a larger n only adds work (n = 1000 "
                                         "ran for minutes without a line)")
    if args.gains_file and (args.k1 is not None or args.k2 is not None):
        raise ConfigError("--gains-file", args.gains_file, "sets K1 and K2: give it or --k1/--k2, not both")
    ratios = _numbers("--m-hat-ratio", args.m_hat_ratio, "M̂/M must be finite and > 0", strict=True)
    if args.sampled:
        if latencies is not None and len(latencies) != 1:
            raise ConfigError("--latency-ms", args.latency_ms, "--sampled takes one latency (a list only with --validate)")
        if ratios is not None and len(ratios) > 2:
            raise ConfigError("--m-hat-ratio", args.m_hat_ratio, "one ratio R, or the n = 2 eigenvalues of M⁻¹M̂")
    if args.c_hat is not None and args.controller not in (None, "tarc", "asmc") and args.sampled:
        raise ConfigError("--c-hat", args.c_hat, f"ĉ belongs to TARC and ASMC, not to --controller {args.controller}")
    if args.validate and args.sim_duration is not None:
        _finite("--sim-duration", args.sim_duration, "sim length must be a finite number > 0 s")
    return {"latencies_ms": latencies, "ratios": ratios, "map": _check_map_path(args.map)}


def _scenario(args: argparse.Namespace) -> Any:
    """The analysed scenario: --scenario FILE (default: the documented one), then --set, --payload-kg,
    --controller, --h, --lambda, --varsigma (validated as one scenario: a bad value is a ConfigError)."""
    from harness.cli.common import scenario_overrides
    from harness.scenario import load_scenario

    sc = load_scenario(args.scenario, scenario_overrides(args))
    if args.payload_kg is not None:
        sc = sc.with_overrides({f"{sc.plant}.payload_kg": args.payload_kg})
    overrides: dict[str, Any] = {}
    if args.h_s is not None:
        overrides["h_s"] = float(args.h_s)  # with the window below, so ς is checked against this h
    if args.lam is not None:
        overrides["controller.estimator.lam"] = int(args.lam)
    if args.varsigma is not None:
        overrides["controller.estimator.window_s"] = float(args.varsigma)
    return sc.with_overrides(overrides) if overrides else sc


def _gains(args: argparse.Namespace, sc: Any) -> tuple[Any, Any]:
    """--k1/--k2 or the --gains-file matrices for the analysed scenario (None: the scenario's own)."""
    from harness.theory import load_gain_file

    if args.gains_file:
        k1m, k2m = load_gain_file(args.gains_file, n=sc.n)
        return k1m.tolist(), k2m.tolist()
    return args.k1, args.k2


def cmd_sampled(args: argparse.Namespace, parsed: dict[str, Any]) -> int:
    from harness.report.text import format_sampled_report
    from harness.theory_sampled import sampled_map, sampled_theory, scenario_with_flags

    sc = _scenario(args)
    k1, k2 = _gains(args, sc)
    # validate the whole configuration (gains, window against h) before the scan
    scenario_with_flags(sc, controller=args.controller, k1=k1, k2=k2, h_s=args.h_s).resolved()
    ratios = parsed["ratios"]
    ratio: Any = None if ratios is None else (ratios[0] if len(ratios) == 1 else ratios)
    latency_s = None if parsed["latencies_ms"] is None else parsed["latencies_ms"][0] / 1e3
    out = sampled_theory(sc, controller=args.controller, k1=k1, k2=k2, h_s=args.h_s, latency_s=latency_s,
                         m_hat_ratio=ratio, c_hat=args.c_hat)
    if parsed["map"] is not None:
        out["map"] = sampled_map(str(parsed["map"]), sc, controller=args.controller, k1=k1, k2=k2, h_s=args.h_s,
                                 m_hat_ratio=ratio, c_hat=args.c_hat)
    if args.json:
        print_json(out)
    else:
        print(format_sampled_report(out))
    return EXIT_OK


def cmd_validate(args: argparse.Namespace, parsed: dict[str, Any]) -> int:
    from harness.report.text import format_bounds_table
    from harness.theory_sampled import scenario_with_flags
    from harness.theory_tables import bounds_rows

    sc = _scenario(args)
    k1, k2 = _gains(args, sc)
    sc = scenario_with_flags(sc, k1=k1, k2=k2)  # every row, and Theorem 1, at these gains
    sc.resolved()  # the gains checked with the scenario before the sims
    laws = (args.controller,) if args.controller else ("tdc", "ftdc")
    ratios = tuple(parsed["ratios"]) if parsed["ratios"] else (0.7, 1.0, 1.6)
    lats = tuple(d / 1e3 for d in parsed["latencies_ms"]) if parsed["latencies_ms"] else (0.0, 0.005)
    kw = {} if args.sim_duration is None else {"duration_s": float(args.sim_duration)}
    rows = bounds_rows(laws, ratios, lats, base=sc, **kw)
    if args.json:
        print_json(rows)
    else:
        print(format_bounds_table(rows, markdown=args.markdown))
    for note in validate_notes(laws, args.sim_duration, sc):
        print(f"note: {note}", file=sys.stderr)
    return EXIT_OK


def validate_notes(laws: tuple[str, ...], sim_duration_s: float | None, sc: Any) -> list[str]:
    """What a --validate table does not show: a sim too short to judge growth, and the laws whose
    predicted boundary is their linear loop (TARC's F-TDC loop at ĉ = 0, ASMC's at its starting ĉ)."""
    from harness.theory_sampled import SIM_DURATION_S

    notes = []
    duration = SIM_DURATION_S if sim_duration_s is None else sim_duration_s
    if duration < SIM_DURATION_S:
        notes.append(f"--sim-duration {duration:g} s is below the default {SIM_DURATION_S:g} s: the sim breakdown judges "
                     f"growth over thirds of t >= sim.transient_s = {sc.sim.transient_s:g} s, and short runs can put "
                     "the measured boundary far from where longer runs put it")
    if "tarc" in laws or "asmc" in laws:
        notes.append("the predicted boundary of tarc and asmc is their linear loop's (TARC's F-TDC loop; ASMC at its "
                     "starting ĉ): their switching term is not in it, and the sim rows measure the whole law")
    return notes


def cmd_readings(args: argparse.Namespace) -> int:
    from harness.report.text import format_readings_table
    from harness.theory_tables import theorem2_readings

    k1 = DEFAULT_K1 if args.k1 is None else args.k1
    k2 = DEFAULT_K2 if args.k2 is None else args.k2
    lam = DEFAULT_LAM if args.lam is None else args.lam
    windows = (0.025, 1.0, 7.0, 30.0, math.inf) if args.varsigma is None else (args.varsigma,)
    rows = theorem2_readings(k1, k2, lam, windows)
    if args.json:
        print_json(rows)
    else:
        print(format_readings_table(rows, markdown=args.markdown))
    return EXIT_OK


def cmd_theory(args: argparse.Namespace) -> int:
    parsed = check_args(args)
    if (args.set or args.payload_kg is not None or args.scenario) and not (args.sampled or args.validate):
        raise ConfigError("--set/--payload-kg/--scenario", True, "describe the analysed scenario: use them with "
                          "--sampled or --validate")
    if args.sampled or args.validate:
        _scenario(args)  # every scenario value checked before any computation
    if args.sampled:
        return cmd_sampled(args, parsed)
    if args.validate:
        return cmd_validate(args, parsed)
    if args.theorem2_readings:
        return cmd_readings(args)
    from controller.config import default_window_s
    from harness.report.text import format_sweep_markdown, format_theory_report
    from harness.theory import LONG_N, MAX_N, load_gain_file, theory_report, theory_sweep, validate_estimator

    h_s = DEFAULT_H_S if args.h_s is None else args.h_s
    lam = DEFAULT_LAM if args.lam is None else args.lam
    varsigma = args.varsigma if args.varsigma is not None else default_window_s(lam, h_s)
    validate_estimator(lam, varsigma)
    empirical_fn: Callable[..., float] | None = None
    if args.empirical:
        from harness.sim import empirical_margin

        empirical_fn = empirical_margin
    if args.omega_sweep:
        try:
            omegas = [float(w) for w in args.omega_sweep.split(",")]
        except ValueError:
            raise ConfigError("--omega-sweep", args.omega_sweep, "must be comma-separated numbers (rad/s)") from None
        rows = theory_sweep(omegas, args.zeta, lam, varsigma, empirical_fn=empirical_fn)
        if args.json:
            print_json(rows)
        else:
            print(format_sweep_markdown(rows))
        return EXIT_OK
    n = args.n
    if args.gains_file:
        k1, k2 = load_gain_file(args.gains_file)
        n = int(k1.shape[0])
    else:
        k1 = DEFAULT_K1 if args.k1 is None else args.k1
        k2 = DEFAULT_K2 if args.k2 is None else args.k2
    if LONG_N <= n <= MAX_N:
        print(f"note: n = {n}: Theorem 1's search grows with the plant dimension; this takes a while (about a minute "
              f"at n = {MAX_N})", file=sys.stderr)
    report = theory_report(k1, k2, n=n, lam=lam, varsigma=varsigma, empirical=args.empirical,
                           empirical_fn=empirical_fn)
    if args.json:
        print_json(report)
    else:
        print(format_theory_report(report))
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("theory", help="delay bounds: Theorems 1/2 with certificates, the exact sampled-data region, "
                                      "the emulator validation",
                       description="Without a mode flag: the paper's Theorem 1 (TDC) h_max with its certificate, "
                                   "Theorem 2 (F-TDC/TARC) with the reason it admits no h as printed, the exact "
                                   "delay margin of the continuous delay equation, and optionally the empirical "
                                   "breakdown in the sim.\n\n"
                                   "--sampled: the exact stability region of the sampled loop we run (linearised "
                                   "plant with zero-order hold and input latency, each law's discrete structure): "
                                   "stable h-intervals, and the spectral radius at --h; --map draws it over "
                                   "(h, latency).\n"
                                   "--validate: the predicted boundaries beside the nonlinear sim's breakdown, with "
                                   "Theorem 1 and the continuous-delay margin (takes minutes).\n"
                                   "--theorem2-readings: Theorem 2 as printed and three alternative readings, "
                                   "searched over the window ς (takes minutes).",
                       formatter_class=Formatter)
    modes = p.add_argument_group("modes (default: the Theorem 1/2 report)")
    modes.add_argument("--sampled", action="store_true", help="exact sampled-data stability region of the loop")
    modes.add_argument("--validate", action="store_true",
                       help="predicted boundary h beside the sim's breakdown per law, M̂/M and latency")
    modes.add_argument("--theorem2-readings", dest="theorem2_readings", action="store_true",
                       help="Theorem 2's h_max as printed and under three other readings, per window ς")
    g = p.add_argument_group("gains and sampling")
    g.add_argument("--k1", type=float, default=None, help="K1 (scalar times identity), 1/s²; default 25, or the "
                   "scenario's with --sampled")
    g.add_argument("--k2", type=float, default=None, help="K2 (scalar times identity), 1/s; default 10, or the "
                   "scenario's with --sampled")
    g.add_argument("--gains-file", metavar="FILE", help="JSON or TOML file with matrices k1, k2")
    g.add_argument("--n", type=int, default=2, help="plant dimension for scalar gains (a gains file sets its own)")
    g.add_argument("--h", type=float, dest="h_s", default=None, metavar="SECONDS",
                   help="sampling interval h, s (default 0.01); with --sampled: report the spectral radius at h "
                   "(the intervals come from a scan over h)")
    g.add_argument("--lambda", type=int, dest="lam", default=None, help="Λ of Lemma 1 (default 2)")
    g.add_argument("--varsigma", type=float, default=None, help="ς of Lemma 1, s (default (Λ + ½)·h)")
    sp = p.add_argument_group("sampled-data analysis (--sampled, --validate)")
    sp.add_argument("--scenario", metavar="FILE.toml", help="scenario whose law, gains, M̂ and plant are analysed "
                    "(default: the documented Pioneer-3 scenario)")
    sp.add_argument("--payload-kg", type=float, metavar="KG", help="payload of the scenario's plant, kg")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override any scenario field by dotted key, value in TOML syntax (repeatable)")
    sp.add_argument("--controller", choices=["tdc", "ftdc", "tarc", "asmc"],
                    help="law to analyse (default: the scenario's; --validate: tdc and ftdc)")
    sp.add_argument("--latency-ms", metavar="D", help="input latency, ms (default: the scenario's sim.latency_s; "
                    "--validate: a list, default 0,5)")
    sp.add_argument("--m-hat-ratio", metavar="R", help="analyse the unit inertia with M̂ = R·M and no friction (or two "
                    "eigenvalues R1,R2 of M⁻¹M̂); --validate: the list of M̂/M rows, default 0.7,1,1.6")
    sp.add_argument("--c-hat", type=float, default=None, metavar="C",
                    help="TARC/ASMC: the ĉ at which the boundary layer is linearised (default: the law's ĉ₀)")
    sp.add_argument("--map", metavar="FILE.png", help="with --sampled: draw the stable region over (h, latency) with "
                    "Theorem 1's h_max and the continuous-delay margin")
    sp.add_argument("--sim-duration", type=float, default=None, metavar="SECONDS",
                    help="--validate: length of each sim run (default 30 s)")
    p.add_argument("--empirical", action="store_true",
                   help="also bisect the largest h at which each law stays bounded in the default sim scenario "
                   "(its estimator window follows h: ς = (Λ + ½)·h, not --varsigma)")
    p.add_argument("--omega-sweep", metavar="W1,W2,…", help="table over K1 = ω², K2 = 2ζω for these ω")
    p.add_argument("--zeta", type=float, default=1.0, help="ζ for --omega-sweep")
    p.add_argument("--markdown", action="store_true", help="--validate, --theorem2-readings: Markdown tables")
    add_json_flag(p)
    p.set_defaults(func=cmd_theory)
