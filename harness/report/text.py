"""Every text and Markdown table the harness prints: sim results, run summaries, theory, benchmarks.

No computation here beyond formatting: each function takes a result object and returns text.
"""

from __future__ import annotations

import math
import textwrap
from typing import TYPE_CHECKING, Any, Sequence

if TYPE_CHECKING:
    from harness.evaluate.stats import Percentiles
    from harness.evaluate.summary import RunSummary
    from harness.evaluate.theory_check import TheoryCheck
    from harness.scenario import Scenario
    from harness.sim import SimResult
    from harness.wire.messages import Scheduling


# ============================================================================ tables
def fmt(v: Any, digits: int = 4) -> str:
    """A number with `digits` significant digits, '-' for None, yes/no for booleans."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A fixed-width table with a rule under the header."""
    cells = [[fmt(c) for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    line = lambda items: "  ".join(s.rjust(w) if i else s.ljust(w) for i, (s, w) in enumerate(zip(items, widths)))  # noqa: E731
    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in cells)])


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """The same rows as a GitHub-flavoured Markdown table."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(fmt(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


# ============================================================================ sim
def sim_table(r: SimResult, markdown: bool = False) -> str:
    """Key/value table of one run (as Markdown with ``markdown``)."""
    rows = [(k, v) for k, v in r.to_json().items()]
    return (markdown_table if markdown else table)(["metric", "value"], rows)


COMPARE_HEADERS = (
    "controller", "diverged", "rms e (rad)", "max e (rad)", "rms xtrack (m)", "max xtrack (m)",
    "rms tau (N·m)", "max abs tau (N·m)", "sat. frac", "final c_hat",
)


def compare_rows(results: Sequence[SimResult]) -> list[list[Any]]:
    return [
        [r.controller, r.diverged, r.rms_tracking_error_rad, r.max_tracking_error_rad, r.rms_cross_track_m,
         r.max_cross_track_m, r.rms_torque_nm, r.max_abs_torque_nm, r.saturated_fraction, r.final_c_hat]
        for r in results
    ]


def scenario_line(scenario: Scenario) -> str:
    """One line naming what a table was computed on."""
    pc = scenario.plant_config
    return (f"plant={scenario.plant} payload={pc.payload_kg} kg h={scenario.h_s} s duration={scenario.duration_s} s "
            f"seed={scenario.seed} metrics over t >= {scenario.sim.transient_s} s")


def sweep_header(scenario: Scenario, key: str) -> str:
    return f"sweep of {key} on: {scenario_line(scenario)}"


def compare_table(scenario: Scenario, results: Sequence[SimResult], markdown: bool = False) -> str:
    """All laws side by side, with the scenario line that produced them."""
    head = scenario_line(scenario)
    body = (markdown_table if markdown else table)(COMPARE_HEADERS, compare_rows(results))
    return head + "\n" + body


def sweep_table(key: str, sweep: Sequence[tuple[Any, Sequence[SimResult]]], markdown: bool = False) -> str:
    """One row per swept value: RMS tracking error (rad) per law, then RMS cross-track (m) per law.

    A diverged run shows 'diverged' instead of its numbers.
    """
    laws = [r.controller for r in sweep[0][1]] if sweep else []
    headers = [key, *(f"rms e {law} (rad)" for law in laws), *(f"rms xtrack {law} (m)" for law in laws), "best rms e"]
    rows = []
    for value, results in sweep:
        e = ["diverged" if r.diverged else r.rms_tracking_error_rad for r in results]
        x = ["diverged" if r.diverged else r.rms_cross_track_m for r in results]
        ok = [r for r in results if not r.diverged and r.rms_tracking_error_rad is not None]
        best = min(ok, key=lambda r: r.rms_tracking_error_rad).controller if ok else "-"  # type: ignore[arg-type,return-value]
        rows.append([value, *e, *x, best])
    return (markdown_table if markdown else table)(headers, rows)


def pm(st: Any, digits: int = 3) -> str:
    """A ``harness.compare.Stat`` as 'mean ± std' ('-' when empty)."""
    if st is None or st.mean is None:
        return "-"
    return f"{st.mean:.{digits}g} ± {st.std:.{digits - 1 if digits > 1 else 1}g}" if st.n > 1 else f"{st.mean:.{digits}g}"


SEEDED_HEADERS = ("entry", "K1", "K2", "diverged", "rms e (rad)", "max e (rad)", "rms xtrack (m)", "max xtrack (m)",
                  "rms tau (N·m)", "sat. frac", "growth (max)", "final ĉ", "ĉ rate meas. (/s)",
                  "ĉ rate pred. (/s)")


def _gain_txt(k: Any) -> str:
    return f"{k:g}" if isinstance(k, (int, float)) else str(k)


def seeded_compare_table(scenario: Scenario, rows: Sequence[dict[str, Any]], markdown: bool = False) -> str:
    """``tarc-hil sim --compare --seeds N``: mean ± std over the seeds per entry (``harness.compare``)."""
    n = len(rows[0]["seeds"]) if rows else 0
    head = (scenario_line(scenario) + f"; mean ± std over {n} seeds {rows[0]['seeds'] if rows else []}; "
            "ĉ rate pred. = E|Δ‖s‖|/2 (TARC; σ variant: minus σ·mean(ĉ − γ))")
    body = [[r["label"], _gain_txt(r["k1"]), _gain_txt(r["k2"]), f"{r['diverged']}/{n}", pm(r["rms_e_rad"]),
             pm(r["max_e_rad"]), pm(r["rms_xtrack_m"]), pm(r["max_xtrack_m"]), pm(r["rms_torque_nm"]),
             pm(r["saturated_fraction"]), "-" if r["growth_max"] is None else f"{r['growth_max']:.3g}",
             pm(r["final_c_hat"]), pm(r["c_rate_measured"]), pm(r["c_rate_predicted"])] for r in rows]
    notes = [f"{r['label']}: {r['note']}" for r in rows if r.get("note")]
    out = head + "\n" + (markdown_table if markdown else table)(SEEDED_HEADERS, body)
    return out + ("\n" + "\n".join(notes) if notes else "")


def seeded_sweep_table(scenario: Scenario, res: dict[str, Any], markdown: bool = False) -> str:
    """``tarc-hil sim --sweep … --seeds N``: one row per distinct scenario, RMS e and RMS cross-track
    (mean ± std) per entry, the lowest mean in each, and the tally over the distinct scenarios."""
    rows = res["rows"]
    labels = [x["label"] for x in rows[0]["results"]] if rows else []
    headers = ["scenario", *(f"rms e {lb} (rad)" for lb in labels), *(f"rms xtrack {lb} (m)" for lb in labels),
               "lowest rms e", "lowest rms xtrack"]

    def best(r: dict[str, Any], metric: str) -> str:
        ok = [x for x in r["results"] if x[metric].mean is not None and not x["diverged"]]
        return min(ok, key=lambda x: x[metric].mean)["label"] if ok else "-"

    body = []
    for r in rows:
        e = ["diverged" if x["diverged"] else pm(x["rms_e_rad"]) for x in r["results"]]
        xt = ["diverged" if x["diverged"] else pm(x["rms_xtrack_m"]) for x in r["results"]]
        body.append([r["scenario"], *e, *xt, best(r, "rms_e_rad"), best(r, "rms_xtrack_m")])
    head = (f"{res['distinct_scenarios']} distinct scenarios (each once; base: {scenario_line(scenario)}), mean ± std "
            f"over {res['seeds']} seeds")
    tally = []
    for metric, name in (("rms_e_rad", "rms e"), ("rms_xtrack_m", "rms xtrack")):
        low = ", ".join(f"{k} {v}" for k, v in sorted(res["lowest_mean"][metric].items(), key=lambda kv: -kv[1]))
        clear = ", ".join(f"{k} {v}" for k, v in sorted(res["clear_lowest"][metric].items(), key=lambda kv: -kv[1]))
        tally.append(f"lowest mean {name} in the {res['distinct_scenarios']} distinct scenarios: {low or '-'}; "
                     f"lower than the runner-up by more than both stds: {clear or 'none'}")
        vs = res["tarc_vs_baselines"][metric]
        tally.append(f"  the paper's TARC against the best of F-TDC, TDC and ASMC ({vs['of']} scenarios where all ran): "
                     f"lower mean {name} in {vs['lower']}, by more than both stds in {vs['clearly_lower']}")
    return head + "\n" + (markdown_table if markdown else table)(headers, body) + "\n" + "\n".join(tally)


# ============================================================================ run summary
def _ms(p: Percentiles | None) -> list[Any]:
    return ["-", "-", "-"] if p is None else [p.p50 * 1e3, p.p99 * 1e3, p.max * 1e3]


def never_applied(s: RunSummary) -> str | None:
    """"N of M": the commands sampled in the window that the plant never applied (None: not counted)."""
    return None if s.commands_not_applied is None else f"{s.commands_not_applied} of {s.commands_sampled}"


def theory_timing_rows(tc: Any, sub: str = "") -> list[list[Any]]:
    """The theory check's timing rows — label, p50, p99, max (ms), n (the exact effective delay: its holds) —
    the verdict's effective-delay limit judges too; ``sub`` indents the per-hold row under its parent."""
    t = tc.timing
    eff = t.effective_delay_s

    def row(label: str, p: Any) -> list[Any]:
        return [label, *(["-"] * 4 if p is None else [p.p50 * 1e3, p.p99 * 1e3, p.max * 1e3, p.n])]

    return [row("law interval (meas.)", t.interval_s), row("latency (1st appl.)", t.latency_s),
            ["eff. delay over time", *(["-"] * 4 if eff is None else [eff.p50 * 1e3, eff.p99 * 1e3, eff.max * 1e3,
                                                                     eff.holds])],
            row(f"{sub}peak per hold", None if eff is None else eff.peak_s)]


def can_rows(c: Any) -> list[list[Any]]:
    """The CAN bus counts of a summary (``summary.can``), as the text summary and the HTML report show them."""
    return [["frames sent by the bridge", c.frames_tx], ["frames received by the bridge", c.frames_rx],
            ["malformed (bridge + robot)", c.malformed], ["robot watchdog trips", c.watchdog_trips],
            ["e-stops sent", c.estops], ["controller lost", c.controller_lost],
            ["saturated commands", c.saturated_commands], ["candump log", c.log or "-"]]


WIDTH = 100
"""Line width of the wrapped header and reason lines."""


def _wrapped(label: str, text: str) -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent=label, subsequent_indent=" " * len(label)) or [label]


def summary_table(s: RunSummary) -> str:
    """The end-of-run report printed by ``tarc-hil run``: verdict and reasons, metrics, timing,
    per-stream accounting, processes. A missing figure shows '-' and its reason is printed below."""
    head = [f"verdict: {s.verdict.upper()}"]
    for r in s.reasons:
        head += _wrapped("  - ", r)
    for w in s.warnings:
        head += _wrapped("  warning: ", w)
    nbsp = "\u00a0"  # a value and its unit stay on one line (textwrap breaks at spaces only)
    head += [line.replace(nbsp, " ") for line in _wrapped(
        "run ", f"{s.run_id}  rig={s.rig}  plant={s.plant}  controller={s.controller}  h={s.h_s:g}{nbsp}s  "
                f"duration={fmt(s.duration_s)}{nbsp}s")]
    head += _wrapped("topology: ", s.topology)
    theory = s.theory or {}
    metrics = table(["metric", "value"], [
        ["rms tracking error (rad)", s.rms_tracking_error_rad],
        ["max tracking error (rad)", s.max_tracking_error_rad],
        ["rms cross-track (m)", s.rms_cross_track_m],
        ["max cross-track (m)", s.max_cross_track_m],
        ["commands applied", s.commands_applied],
        ["commands never applied", never_applied(s)],
        ["deadline misses", s.deadline_misses],
        ["final c_hat", s.final_c_hat],
        ["watchdog trips (window)", s.watchdog_trips],
        ["theorem 1 h_max (s)", theory.get("theorem1_h_max_s")],
        ["theorem 2 h_max (s)", theory.get("theorem2_h_max_s")],
    ])
    notes = []
    if s.theory is None:
        notes += _wrapped("  theory: ", s.theory_reason or "not computed")
    elif theory.get("theorem2_h_max_s") == 0.0:
        notes += _wrapped("  theorem 2: ", "0 = no h > 0 is admissible: the theorem as printed is infeasible for every "
                                          "gain (README, Theory)")
    rows = [
        ["sampling interval", *_ms(s.sampling_interval_s)],
        ["loop latency", *_ms(s.loop_latency_s)],
        ["effective delay" if s.theory_check is None else "effective delay @truth", *_ms(s.effective_delay_s)],
        ["  loop = meas. age", *_ms(s.measurement_age_s)],
        ["       + cmd path", *_ms(s.command_path_s)],
    ]
    tc = s.theory_check
    if tc is not None:
        rows += [r[:4] for r in theory_timing_rows(tc, sub="  ")]  # no n column here
    timing = table(["timing (ms)", "p50", "p99", "max"], rows)
    msgs = table(["stream", "sent", "received", "rejected", "lost", "consumer"],
                 [[t, c.sent, c.received, c.rejected, c.lost, c.consumer] for t, c in s.messages.items()])
    for t, c in s.messages.items():
        if c.note:
            notes += _wrapped(f"  {t}: ", c.note)
    total = s.node_counters.get("plant", {}).get("watchdog_trips")
    if total is not None and total != s.watchdog_trips:
        notes += _wrapped("  watchdog: ", f"the plant counted {total} trip(s) in all, {total - s.watchdog_trips} of them "
                                         "outside the run window (before start or while stopping); only trips inside "
                                         "the window count for the verdict")
    if s.rejections:
        notes += _wrapped("  rejected: ", "; ".join(f"{t}: " + ", ".join(f"{r} {n}" for r, n in rs.items())
                                                    for t, rs in s.rejections.items()))
    procs = table(["process", "pid", "exit code", "scheduling", "CPU"],
                  [[n, "external" if p.external else p.pid, p.exit_code, _scheduling_cell(p.scheduling), cpu_cell(s, n)]
                   for n, p in s.processes.items()])
    note = cpu_note(s)
    if note is not None:
        notes += _wrapped("  CPU: ", note)
    for n, p in s.processes.items():
        if p.scheduling is not None and p.scheduling.reason is not None and p.scheduling.requested_priority > 0:
            notes += _wrapped(f"  {n}: ", f"asked for SCHED_FIFO {p.scheduling.requested_priority}: "
                                          f"{p.scheduling.reason}")
    parts = ["\n".join(head), metrics]
    if tc is not None:
        parts.append(theory_check_table(tc))
        notes += theory_check_notes(tc)
    if s.stalls is not None and s.stalls.cause:
        notes += _wrapped("  stalls: ", s.stalls.cause)
    parts += [timing, msgs]
    if s.can is not None:
        c = s.can
        parts.append(table(["CAN bus", c.bus], can_rows(c)))
        if c.note:
            notes += _wrapped("  can: ", c.note)
    parts.append(procs)
    if notes:
        parts.append("notes:\n" + "\n".join(notes))
    return "\n\n".join(parts)


def _yn(v: bool | None) -> str:
    return "-" if v is None else ("yes" if v else "NO")


def theory_check_table(tc: TheoryCheck) -> str:
    """The ``theory_check`` block of the run summary: each check with the numbers it compared."""
    pb, s, u, tr = tc.paper_bound, tc.sampled, tc.uub_check, tc.tracking
    paper = _yn(tc.within_paper_bound)
    if pb.sum_s is not None and pb.theorem1_h_max_s is not None and tc.within_paper_bound is not None:
        paper += (f": max interval {pb.max_interval_s * 1e3:.4g} + max latency {pb.max_latency_s * 1e3:.4g} = "  # type: ignore[operator]
                  f"{pb.sum_s * 1e3:.4g} ms vs Theorem 1 h_max {pb.theorem1_h_max_s * 1e3:.4g} ms")
    region = _yn(tc.within_sampled_region)
    if s is not None:
        region += (f": ρ = {s['spectral_radius']:.4g} at interval p99 {s['interval_p99_s'] * 1e3:.4g} ms, latency p99 "
                   f"{s['latency_p99_s'] * 1e3:.4g} ms ({s['basis']})")
        bl = s.get("boundary_layer")
        if bl is not None:
            region += f"; boundary-layer loop at ĉ = {bl['c_hat']:.3g}: ρ = {bl['spectral_radius']:.4g}"
        p50 = s.get("at_p50_interval")
        if p50 is not None:
            region += (f"; at the p50 interval {p50['interval_s'] * 1e3:.4g} ms with the p99 latency: ρ = "
                       f"{p50['spectral_radius']:.4g}" + ("" if p50["within_sampled_region"] else " (outside)"))
    margin = fmt(tc.margin_ratio)
    if s is not None and s.get("boundary_high_s") is not None:
        margin += f" (upper boundary {s['boundary_high_s'] * 1e3:.4g} ms at the measured latency)"
    elif s is not None and s.get("margin_basis"):
        margin += f" ({s['margin_basis']})"
    uub = _yn(tc.uub)
    if u.growth is not None and u.middle_peak_rad is not None:
        uub += (f": last-third peak {u.last_peak_rad:.4g} rad = {u.growth:.3g} x middle third's "
                f"{u.middle_peak_rad:.4g} rad (limit {u.max_growth:g}, or a peak <= {u.floor_rad:g} rad)")
    rms = "-" if tr.rms_error_rad is None else f"{tr.rms_error_rad:.4g} rad (limit {tr.max_rms_error_rad:g})"
    sat = "-" if tr.saturated_fraction is None else \
        f"{tr.saturated_fraction:.4g} ({tr.saturated_samples} of {tr.samples}; limit {tr.max_saturated_fraction:g})"
    rows = [["within paper bound", paper], ["within sampled region", region], ["margin ratio", margin], ["uub", uub],
            ["rms error after transient", rms], ["saturated fraction", sat]]
    w = max(len(r[0]) for r in rows)
    lines = [f"{'theory check':<{w}}  value", f"{'-' * w}  {'-' * 5}"]
    for k, v in rows:
        lines += textwrap.wrap(v, WIDTH, initial_indent=f"{k:<{w}}  ", subsequent_indent=" " * (w + 2)) or [k]
    return "\n".join(lines)


def theory_check_notes(tc: TheoryCheck) -> list[str]:
    """Why a theory check is '-' (None)."""
    notes = []
    if tc.within_paper_bound is None and tc.paper_bound.reason:
        notes += _wrapped("  paper bound: ", tc.paper_bound.reason)
    if tc.within_sampled_region is None and tc.sampled_reason:
        notes += _wrapped("  sampled region: ", tc.sampled_reason)
    if tc.uub is None and tc.uub_check.reason:
        notes += _wrapped("  uub: ", tc.uub_check.reason)
    return notes


# ============================================================================ theory
def _g(v: Any) -> str:
    return "—" if v is None else f"{float(v):.4g}"


def format_theory_report(report: dict[str, Any]) -> str:
    """A readable table plus the plain sentence on the admissible sampling interval."""
    t1, t2 = report["theorem1"], report["theorem2"]
    rows = [
        ("Theorem 1 (TDC), h_max", f"{_g(t1['h_max_s'])} s", f"λ_min(Ψ) = {t1['lambda_min']:.3g}, β = {t1['certificate']['beta']:.4g}, ξ = {t1['certificate']['xi']:.7g}"
         + (f"; {t1['search']['agreeing_starts']}/{t1['search']['starts']} search starts agree within 1 %" if "search" in t1 else "")),
        (
            "Theorem 2 (F-TDC/TARC), h_max",
            f"{_g(t2['h_max_s'])} s",
            "infeasible" if t2["certificate"] is None else f"λ_min(Θ) = {t2['lambda_min']:.3g}",
        ),
        ("exact delay margin", f"{_g(report['exact_delay_margin_s'])} s", "ë = −K2 ė(t−h) − K1 e(t−h)"),
    ]
    emp = report.get("empirical_margin_s")
    if emp:
        rows += [(f"empirical breakdown ({law})", f"{_g(h)} s", "sim: max ‖e1‖ < 2 rad (a saturated limit cycle counts)")
                 for law, h in emp.items()]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"K1 = {report['gains']['k1']}", f"K2 = {report['gains']['k2']}", ""]
    lines += [f"{a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows]
    t2_text = f"{_g(t2['h_max_s'])} s (Theorem 2)"
    if t2["certificate"] is None:
        t2_text = "0 s (Theorem 2: no h > 0 is admissible)"
    lines += ["", f"with these gains the sampling interval must not exceed {_g(t1['h_max_s'])} s (Theorem 1) / {t2_text}"]
    if t2["certificate"] is None:
        lines.append(f"Theorem 2 status: {THEOREM2_STATUS}")
    if t2.get("reason"):
        lines.append(f"Theorem 2: {t2['reason']}")
    if emp:
        lines.append("empirical breakdown: the largest h whose sim run stays within 2 rad; a bounded but saturated "
                     "limit cycle passes it, so it can lie above the exact region and the delay margin (tarc-hil theory "
                     "--validate judges stability by growth and saturation instead)")
    return "\n".join(lines)


THEOREM2_STATUS = ("no h > 0 is admissible for any gains, because the derivation bounds the estimator error "
                   "B K2 (ė1h − ė̂1h) as two separate pieces and leaves the undamped A + B̆ = [[0, I], [−K1, 0]] to be "
                   "Hurwitz, which it never is; F-TDC and TARC are therefore judged by the exact sampled-data region "
                   "(tarc-hil theory --sampled) instead.")
"""Theorem 2's status in one sentence (printed under the Theorem 1/2 report)."""


def _ms_or_dash(v: float | None, digits: int = 4) -> str:
    return "—" if v is None else f"{1e3 * v:.{digits}g}"


def _intervals_ms(ivs: list[list[float]], open_low: bool = False) -> str:
    out = [f"[{1e3 * a:.4g}, {1e3 * b:.4g}]" for a, b in ivs]
    if out and open_low:
        out[0] = "[≤" + out[0][1:]
    return ", ".join(out) or "none"


def format_sampled_report(out: dict[str, Any]) -> str:
    """Text of ``tarc-hil theory --sampled`` (the JSON has every field)."""
    r = out["sampled"]
    if r.get("m_hat_ratio") is not None:
        ratio = f"M̂ = R·M, R = {r['m_hat_ratio']} (unit inertia, no friction)"
    else:
        ratio = "eig(M⁻¹M̂) = " + ", ".join(f"{v:.4g}" for v in r["m_inv_m_hat_eigenvalues"]) + \
            f" (true M with payload {r.get('payload_kg', '-')} kg, viscous {r.get('viscous_nms_per_rad', '-')} N·m·s/rad)"
    scan = r["scan"]
    lines = [
        f"exact sampled-data stability of {r['controller'].upper()} ({r['mode']} mode, scenario {r.get('scenario', '-')})",
        f"K1 = {r['k1']}, K2 = {r['k2']}",
        ratio,
        f"input latency d = {1e3 * r['latency_s']:.4g} ms" + ("" if r["c_hat"] is None else f", ĉ = {r['c_hat']:g}"),
    ]
    if r.get("window"):
        w = r["window"]
        lines.append(f"Lemma-1 window: Λ = {w['lam']}, ς " + ("= (Λ + ½)·h at each h" if w["window_s"] is None
                                                              else f"= {1e3 * w['window_s']:.4g} ms (fixed)"))
    lines += ["", f"stable h-intervals (ms): {_intervals_ms(r['stable_h_intervals_s'], scan['open_low'])}"]
    lines += textwrap.wrap(
        f"h_min {'≤' if scan['open_low'] and r['h_min_s'] is not None else '='} {_ms_or_dash(r['h_min_s'])} ms, h_max = {_ms_or_dash(r['h_max_s'])} ms (the interval holding the "
        f"smallest stable h; scan {1e3 * scan['h_lo_s']:.3g}-{1e3 * scan['h_hi_s']:.4g} ms, {scan['grid_points']} points, "
        f"boundaries to {scan['rel_tol']:g} relative)", WIDTH, subsequent_indent="  ")
    if "spectral_radius_at_h" in r:
        lines.append(f"at h = {1e3 * r['h_s']:.4g} ms: spectral radius {r['spectral_radius_at_h']:.6g} "
                     f"({'stable' if r['stable_at_h'] else 'UNSTABLE'}; derivatives: {r['derivative_at_h']})")
    else:
        lines.append("(--h S adds the spectral radius at that h)")
    if "base_ftdc" in r:
        b = r["base_ftdc"]
        lines.append(f"F-TDC loop (ĉ = 0, bounds TARC in every regime): stable h-intervals (ms) "
                     f"{_intervals_ms(b['stable_h_intervals_s'], bool(b.get('open_low')))}" +
                     (f"; at h: ρ = {b['spectral_radius_at_h']:.6g}" if "spectral_radius_at_h" in b else ""))
    if "map" in out:
        m = out["map"]
        lines.append(f"map: {m['path']} (Theorem 1: h + d = {_ms_or_dash(m['theorem1_h_max_s'])} ms; continuous-delay "
                     f"margin: h + d = {_ms_or_dash(m['continuous_delay_margin_s'])} ms)")
    lines.append("")
    lines += [textwrap.fill(n, WIDTH, initial_indent="note: ", subsequent_indent="      ") for n in r["notes"]]
    return "\n".join(lines)


def format_bounds_table(rows: list[dict[str, Any]], markdown: bool = False) -> str:
    """``tarc-hil theory --validate``: Theorem 1, the continuous-delay margin, the exact sampled
    boundaries and the sim's breakdown per law, M̂/M and latency (ms; — : none in the scan)."""

    def pct(v: float | None) -> str:
        return "—" if v is None else f"{100 * v:+.1f} %"

    headers = ["law", "M̂/M", "latency ms", "Thm 1: h ≤ ms", "cont. delay: h ≤ ms", "sampled h_min ms",
               "sim h_low ms", "Δ low", "sampled h_max ms", "sim h_high ms", "Δ high"]
    body = []
    for r in rows:
        thm1 = (_ms_or_dash(r["theorem1_h_allowed_s"]) if r["controller"] == "tdc" else
                "— (Thm 2: none)" if r["controller"] in ("ftdc", "tarc") else "— (no paper bound)")
        if r["predicted_h_max_s"] is None and r["sim_h_high_s"] is None and r["sim_h_low_s"] is None:
            cells = ["none stable", "none stable", "—", "none stable", "none stable", "—"]
        else:
            cells = [_ms_or_dash(r["predicted_h_min_s"]), _ms_or_dash(r["sim_h_low_s"]), pct(r["low_rel_diff"]),
                     _ms_or_dash(r["predicted_h_max_s"]), _ms_or_dash(r["sim_h_high_s"]), pct(r["high_rel_diff"])]
        body.append([r["controller"], f"{r['m_hat_ratio']:g}", f"{1e3 * r['latency_s']:g}", thm1,
                     _ms_or_dash(r["continuous_h_allowed_s"]), *cells])
    k = f"K1 = {rows[0]['k1']}, K2 = {rows[0]['k2']}" if rows else ""
    head = (f"{k}; Theorem 1 and the continuous-delay margin read as h + d ≤ bound; sampled: exact region (true M, "
            "payload 0, M̂ = R × nominal); sim: nonlinear breakdown (growth or > 1 % saturated periods)")
    return head + "\n" + (markdown_table if markdown else table)(headers, body)


def format_readings_table(rows: list[dict[str, Any]], markdown: bool = False) -> str:
    """``tarc-hil theory --theorem2-readings``: h_max per reading and window ς (0 = no certificate)."""
    windows = sorted({r["varsigma_s"] for r in rows})
    readings = list(dict.fromkeys(r["reading"] for r in rows))
    by = {(r["reading"], r["varsigma_s"]): r for r in rows}

    def cell(r: dict[str, Any] | None) -> str:
        if r is None:
            return "-"
        return "0 (none)" if r["h_max_s"] <= 0.0 else f"{1e3 * r['h_max_s']:.4g}"

    def wtxt(w: float) -> str:
        return "ς = ∞" if math.isinf(w) else f"ς = {w:g} s"

    headers = ["reading (h_max, ms)", *(wtxt(w) for w in windows)]
    body = [[rd, *(cell(by.get((rd, w))) for w in windows)] for rd in readings]
    k = rows[0] if rows else {"k1": "-", "k2": "-", "lam": "-"}
    kbar = ", ".join(f"{wtxt(w)}: {by[(readings[0], w)]['kbar']:.4g}" for w in windows) if rows else ""
    head = f"Theorem 2 of Roy & Kar, K1 = {k['k1']}, K2 = {k['k2']}, Λ = {k['lam']}; κ̄ per window: {kbar}"
    return head + "\n" + (markdown_table if markdown else table)(headers, body)




def format_sweep_markdown(rows: list[dict[str, Any]]) -> str:
    """Markdown table of ``theory_sweep`` rows (for the README)."""
    laws: list[str] = []
    for r in rows:
        for law in r["empirical_margin_s"] or {}:
            if law not in laws:
                laws.append(law)
    head = ["ω (rad/s)", "K1", "K2", "Thm 1 h_max (s)", "Thm 2 h_max (s)", "continuous-delay margin (s)",
            "continuous/Thm 1", "continuous/Thm 2"]
    head += [f"empirical {law} (s)" for law in laws] + [f"empirical {law}/Thm 1" for law in laws]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        emp = r["empirical_margin_s"] or {}
        er = r["empirical_over_theorem1"] or {}
        cells = [
            f"{r['omega']:.4g}",
            f"{r['k1']:.4g}",
            f"{r['k2']:.4g}",
            _g(r["theorem1_h_max_s"]),
            "0 (infeasible)" if not r["theorem2_h_max_s"] else _g(r["theorem2_h_max_s"]),
            _g(r["exact_delay_margin_s"]),
            _g(r["exact_over_theorem1"]),
            _g(r["exact_over_theorem2"]),
        ]
        cells += [_g(emp.get(law)) for law in laws] + [_g(er.get(law)) for law in laws]
        out.append("| " + " | ".join(cells) + " |")
    out.append("")
    out.append("The continuous-delay margin is that of ë = −K2 ė(t−h) − K1 e(t−h), not of the sampled loop: its ratio "
               "to Theorem 1 is no measure of the theorem's conservatism (the sampled loop's region: tarc-hil theory "
               "--sampled).")
    return "\n".join(out)


# ============================================================================ benchmarks
TEXT_COLUMNS = ("n", "p50_us", "p99_us", "mean_us", "p50_vs_pd", "lost", "deadline_misses", "verdict")
"""Columns of the text table (when a row has them); every other figure is in the --json output."""


def format_bench(res: dict[str, Any]) -> str:
    """Text table of a benchmark result with a 'rows' list."""
    rows = res.get("rows", [])
    present = {k for r in rows for k in r}
    keys = [k for k in TEXT_COLUMNS if k in present]  # the rest is in --json
    head = ", ".join(f"{k}={v}" for k, v in res.items() if k not in ("rows", "notes") and not isinstance(v, (list, dict)))
    return head + "\n" + table(["name", *keys], [[r["name"], *(r.get(k) for k in keys)] for r in rows])


def cpu_cell(s: RunSummary, node: str) -> str:
    """A node's CPU use (``stalls.cpu_use``) in the process table: ``0.24``, or ``-``."""
    cpus = s.stalls.cpu_use.get(node) if s.stalls is not None else None
    return "-" if cpus is None else f"{cpus:.2f}"


def cpu_note(s: RunSummary) -> str | None:
    """What the process table's CPU column means, with how busy the machine was (None: not measured)."""
    if s.host is None or s.host.cpu_busy_fraction is None:
        return None
    busy, cpus = s.host.cpu_busy_fraction, s.host.cpus
    return (f"the machine's {cpus or '?'} CPU(s) were {busy * 100:.0f} % busy over the run window; a node's CPU is "
            "what its process used over it (1.00: one CPU the whole time)")


def _scheduling_cell(sched: Scheduling | None) -> str:
    """``SCHED_FIFO 50, mlocked[, CPU latency 0 us]`` / ``SCHED_OTHER`` / ``-`` (not reported)."""
    if sched is None:
        return "-"
    text = sched.policy + (f" {sched.priority}" if sched.priority else "")
    return (text + (", mlocked" if sched.mlocked else "")
            + ("" if sched.cpu_latency_us is None else f", CPU latency {sched.cpu_latency_us} us"))
