"""The fair law comparison (issue 8, item 7): every row a mean ± std over seeds, the laws at equal
K1, K2 and also at matched RMS torque, each distinct scenario counted once, and TARC's ĉ drift
predicted beside the measured one.

Commands (``harness.cli.sim``):

- ``tarc-hil sim --compare --seeds N [--match torque] [--law-gains LAW=K1,K2 …] [--markdown]``:
  one row per *entry* (a law, or a law with other gains): TARC as printed (``tarc``), TARC with the
  σ-modification (``tarc-sigma``, ``controller.tarc.variant = "sigma"``: reported beside the
  paper's law, never replacing it), F-TDC, TDC, ASMC at the scenario's gains; ``--law-gains
  ftdc=100,20`` adds F-TDC at K1 = 100, K2 = 20; ``--match torque`` adds TDC and F-TDC with
  K1 = ω², K2 = 2ζω (ζ of the scenario's scalar gains) at the ω whose mean RMS torque equals
  TARC's (bisection on ω to 0.5 %). ASMC is never matched: its gains are Λ_s, c̄, ε, not K1, K2.
- ``tarc-hil sim --sweep KEY=V1,… [--sweep KEY=…] --seeds N``: one row per *distinct* scenario
  over all the sweeps (a value equal to the base scenario's is the base scenario, counted once),
  mean RMS errors per entry, and the tally of lowest means over those distinct scenarios.

Seeds are scenario.seed, scenario.seed + 1, … (the disturbance phases). std is the sample standard
deviation (ddof = 1). ``growth`` is the sim's last-over-middle-third peak ratio
(``harness.theory_sampled.judge_sim``), reported as its maximum over the seeds.

**ĉ drift.** For t >= sim.transient_s, the measured rate is (ĉ(T) − ĉ(t_a))/(T − t_a). The
prediction follows from (ATRC) itself: while ĉ > γ a sample raises ĉ by h·x_k·sgn(x_k − x_{k−1})
with x = ‖s‖; writing x_k = m_k + Δx_k/2 (m_k the midpoint of x_k and x_{k−1}) this is
h·(m_k·sgn Δx_k + |Δx_k|/2). When x only fluctuates (a stationary, time-reversible x: the pair
(x_{k−1}, x_k) is as likely as (x_k, x_{k−1})) the first term has mean zero, so ĉ rises on average
by |Δx|/2 per sample of length h, i.e. by E|Δ‖s‖|/2 per second (Δ the change between samples).
Predicted rate = mean over the window's samples of |Δ‖s‖|/2 (per second); for the σ variant the
leak −σ·mean(ĉ − γ) is added. The printed midpoint term (mean of m_k·sgn Δx_k) is what the
prediction neglects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from controller.errors import ConfigError
from harness.scenario import Scenario
from harness.sim import SimResult, run_sim

SIGMA_ENTRY = "tarc-sigma"
MATCH_TOL = 0.005
"""Relative tolerance on ω of the torque matching."""
MATCH_OMEGA_MAX_FACTOR = 8.0
"""The torque matching searches ω up to this times the scenario's ω."""


@dataclass(frozen=True)
class Entry:
    """One row of the comparison: a label, the scenario overrides that make it, and a note."""

    label: str
    overrides: dict[str, Any] = field(default_factory=dict)
    note: str = ""

    @property
    def kind(self) -> str:
        return str(self.overrides.get("controller.kind", "tarc"))


def default_entries() -> list[Entry]:
    """TARC (paper), TARC (σ-modification), F-TDC, TDC, ASMC at the scenario's gains."""
    return [Entry("tarc", {"controller.kind": "tarc", "controller.tarc.variant": "paper"}, "eq. (ATRC) as printed"),
            Entry(SIGMA_ENTRY, {"controller.kind": "tarc", "controller.tarc.variant": "sigma"},
                  "(ATRC) − σ(ĉ − γ): not the paper's law"),
            Entry("ftdc", {"controller.kind": "ftdc"}), Entry("tdc", {"controller.kind": "tdc"}),
            Entry("asmc", {"controller.kind": "asmc"}, "gains Λ_s, c̄, ε (K1, K2 unused)")]


def parse_law_gains(spec: str) -> Entry:
    """'ftdc=100,20' → F-TDC at K1 = 100, K2 = 20 (scalar gains)."""
    law, sep, raw = spec.partition("=")
    law = law.strip()
    if not sep or law not in ("tarc", "ftdc", "tdc", SIGMA_ENTRY):
        raise ConfigError("--law-gains", spec, "must be LAW=K1,K2 with LAW one of tarc, tarc-sigma, ftdc, tdc")
    try:
        k1, k2 = (float(x) for x in raw.split(","))
    except ValueError:
        raise ConfigError("--law-gains", spec, "must be LAW=K1,K2 with two numbers") from None
    if not (k1 > 0.0 and k2 > 0.0 and math.isfinite(k1) and math.isfinite(k2)):
        raise ConfigError("--law-gains", spec, "K1 and K2 must be finite numbers > 0")
    base = {"controller.kind": "tarc", "controller.tarc.variant": "sigma"} if law == SIGMA_ENTRY else \
        {"controller.kind": law}
    return Entry(f"{law} K=({k1:g}, {k2:g})", {**base, "controller.k1": k1, "controller.k2": k2})


@dataclass(frozen=True)
class Stat:
    """mean ± std (sample, ddof = 1) of n values (std 0 for n = 1); None values are left out."""

    mean: float | None
    std: float | None
    n: int

    @classmethod
    def of(cls, values: Sequence[float | None]) -> "Stat":
        v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
        if v.size == 0:
            return cls(None, None, 0)
        return cls(float(np.mean(v)), float(np.std(v, ddof=1)) if v.size > 1 else 0.0, int(v.size))

    def to_json(self) -> dict[str, Any]:
        return {"mean": self.mean, "std": self.std, "n": self.n}


def c_hat_drift(result: SimResult, scenario: Scenario) -> dict[str, float | None]:
    """Measured and predicted rates of ĉ over t >= sim.transient_s (module docstring), per second."""
    tr = result.trace
    none = {"measured_per_s": None, "predicted_per_s": None, "midpoint_term_per_s": None, "mean_c_hat": None}
    if tr is None or result.controller != "tarc" or result.diverged:
        return none
    w = tr.t_s >= scenario.sim.transient_s
    t, c, x = tr.t_s[w], tr.c_hat[w], tr.s_norm[w]
    if t.size < 3 or not np.all(np.isfinite(c)) or not np.all(np.isfinite(x)):
        return none
    cfg = scenario.resolved().controller.tarc
    gamma = float(cfg.gamma)
    dx = np.diff(x)
    active = c[:-1] > gamma  # steps where (ATRC)'s ±‖s‖ branch applies
    if not np.any(active):
        return none
    pred = float(np.mean(np.abs(dx[active]))) / 2.0
    mid = float(np.mean(((x[1:] + x[:-1]) / 2.0 * np.sign(dx))[active]))
    if cfg.variant == "sigma":
        pred -= float(cfg.sigma) * float(np.mean(c[:-1][active] - gamma))
    return {"measured_per_s": float((c[-1] - c[0]) / (t[-1] - t[0])), "predicted_per_s": pred,
            "midpoint_term_per_s": mid, "mean_c_hat": float(np.mean(c))}


def seeds_of(scenario: Scenario, n: int) -> list[int]:
    if n < 1:
        raise ConfigError("--seeds", n, "need at least 1 seed")
    return [int(scenario.seed) + i for i in range(n)]


def run_entry(scenario: Scenario, entry: Entry, seeds: Sequence[int]) -> dict[str, Any]:
    """One row: every seed's run of the entry, summarised as Stat per metric."""
    from harness.theory_sampled import judge_sim

    runs = []
    for seed in seeds:
        sc = scenario.with_overrides({**entry.overrides, "seed": seed})
        r = run_sim(sc, keep_trace=True)
        runs.append((sc, r, judge_sim(r), c_hat_drift(r, sc)))
    sc0 = runs[0][0]
    growth = [v.growth for _, _, v, _ in runs]
    return {
        "label": entry.label, "controller": entry.kind, "note": entry.note, "overrides": dict(entry.overrides),
        "k1": sc0.controller.k1, "k2": sc0.controller.k2, "seeds": list(seeds),
        "diverged": sum(1 for _, r, _, _ in runs if r.diverged),
        "rms_e_rad": Stat.of([r.rms_tracking_error_rad for _, r, _, _ in runs]),
        "max_e_rad": Stat.of([r.max_tracking_error_rad for _, r, _, _ in runs]),
        "rms_xtrack_m": Stat.of([r.rms_cross_track_m for _, r, _, _ in runs]),
        "max_xtrack_m": Stat.of([r.max_cross_track_m for _, r, _, _ in runs]),
        "rms_torque_nm": Stat.of([r.rms_torque_nm for _, r, _, _ in runs]),
        "saturated_fraction": Stat.of([r.saturated_fraction for _, r, _, _ in runs]),
        "final_c_hat": Stat.of([r.final_c_hat for _, r, _, _ in runs]),
        "growth_max": max(growth) if all(math.isfinite(g) for g in growth) else math.inf,
        "c_rate_measured": Stat.of([d["measured_per_s"] for *_, d in runs]),
        "c_rate_predicted": Stat.of([d["predicted_per_s"] for *_, d in runs]),
        "c_rate_midpoint": Stat.of([d["midpoint_term_per_s"] for *_, d in runs]),
    }


def scalar_gains(scenario: Scenario) -> tuple[float, float]:
    """(K1, K2) of the scenario when both are scalars (the torque matching needs ζ = K2/(2√K1))."""
    k1, k2 = scenario.controller.k1, scenario.controller.k2
    if not (isinstance(k1, (int, float)) and isinstance(k2, (int, float))):
        raise ConfigError("controller.k1,k2", (k1, k2), "--match torque needs scalar gains (K1 = ω², K2 = 2ζω)")
    return float(k1), float(k2)


def match_torque(scenario: Scenario, kind: str, target_nm: float, seeds: Sequence[int]) -> tuple[Entry, dict[str, Any]]:
    """The entry of ``kind`` with K1 = ω², K2 = 2ζω at the ω where its mean RMS torque equals
    target_nm (bisection on ω between the scenario's ω and MATCH_OMEGA_MAX_FACTOR times it), and its row."""
    k1, k2 = scalar_gains(scenario)
    w0 = math.sqrt(k1)
    zeta = k2 / (2.0 * w0)

    def entry(w: float) -> Entry:
        return Entry(f"{kind} torque-matched ω={w:.3g}", {"controller.kind": kind, "controller.k1": w * w,
                                                          "controller.k2": 2.0 * zeta * w},
                     f"K1 = ω², K2 = 2ζω, ζ = {zeta:g}: mean RMS torque = TARC's {target_nm:.4g} N·m")

    def torque(w: float) -> tuple[float, dict[str, Any]]:
        row = run_entry(scenario, entry(w), seeds)
        m = row["rms_torque_nm"].mean
        return (math.inf if m is None else m), row

    lo, hi = w0, MATCH_OMEGA_MAX_FACTOR * w0
    t_lo, row_lo = torque(lo)
    if t_lo >= target_nm:
        return entry(lo), row_lo
    t_hi, row_hi = torque(hi)
    if t_hi < target_nm:
        e = entry(hi)
        row_hi["note"] = f"torque {t_hi:.4g} N·m still below TARC's {target_nm:.4g} N·m at ω = {hi:g}"
        return e, row_hi
    best = row_hi
    while hi - lo > MATCH_TOL * hi:
        mid = math.sqrt(lo * hi)
        t_mid, row_mid = torque(mid)
        if t_mid < target_nm:
            lo = mid
        else:
            hi, best = mid, row_mid
    return entry(hi), best


def compare_seeds(scenario: Scenario, seeds: int = 5, match: str | None = None,
                  extra: Sequence[Entry] = ()) -> list[dict[str, Any]]:
    """The rows of ``tarc-hil sim --compare --seeds N`` (module docstring)."""
    if match not in (None, "torque"):
        raise ConfigError("--match", match, "must be 'torque'")
    if match is not None:
        scalar_gains(scenario)
        if scenario.sim.transient_s >= scenario.duration_s:
            raise ConfigError("sim.transient_s", scenario.sim.transient_s,
                              f"must be < duration_s = {scenario.duration_s:g} s for --match torque (the RMS torque "
                              "it matches is measured after the transient)")
    ss = seeds_of(scenario, seeds)
    rows = [run_entry(scenario, e, ss) for e in [*default_entries(), *extra]]
    if match == "torque":
        target = rows[0]["rms_torque_nm"].mean
        for kind in ("ftdc", "tdc"):
            rows.append(match_torque(scenario, kind, float(target), ss)[1])
    return rows


# ------------------------------------------------------------------------ sweeps over distinct scenarios
def distinct_scenarios(scenario: Scenario, sweeps: Sequence[tuple[str, Sequence[Any]]]) -> list[tuple[str, Scenario]]:
    """(label, scenario) for the base and every swept value, each distinct resolved scenario once."""
    out: list[tuple[str, Scenario]] = []
    seen: list[dict[str, Any]] = []

    def add(label: str, sc: Scenario) -> None:
        key = sc.resolved().model_dump(mode="json")
        for i, k in enumerate(seen):
            if k == key:
                if label != out[i][0] and "=" in label:
                    out[i] = (out[i][0] + f" = {label}", out[i][1])
                return
        seen.append(key)
        out.append((label, sc))

    add("base", scenario)
    for key, values in sweeps:
        for v in values:
            add(f"{key}={v}", scenario.with_overrides({key: v}))
    return out


def sweep_seeds(scenario: Scenario, sweeps: Sequence[tuple[str, Sequence[Any]]], seeds: int = 5,
                entries: Sequence[Entry] | None = None) -> dict[str, Any]:
    """Rows per distinct scenario (each: Stat per entry of RMS e and RMS cross-track) and the tally
    of lowest means over the distinct scenarios (module docstring)."""
    ents = list(entries) if entries is not None else default_entries()
    scen = distinct_scenarios(scenario, sweeps)
    rows = []
    for label, sc in scen:
        ss = seeds_of(sc, seeds)
        res = [run_entry(sc, e, ss) for e in ents]
        rows.append({"scenario": label, "results": res})
    tally: dict[str, dict[str, int]] = {"rms_e_rad": {}, "rms_xtrack_m": {}}
    clear: dict[str, dict[str, int]] = {"rms_e_rad": {}, "rms_xtrack_m": {}}
    for r in rows:
        for metric in tally:
            ok = [x for x in r["results"] if x[metric].mean is not None and not x["diverged"]]
            if not ok:
                continue
            ranked = sorted(ok, key=lambda x: x[metric].mean)
            best = ranked[0]
            tally[metric][best["label"]] = tally[metric].get(best["label"], 0) + 1
            if len(ranked) > 1:
                second = ranked[1]
                if second[metric].mean - best[metric].mean > (best[metric].std or 0.0) + (second[metric].std or 0.0):
                    clear[metric][best["label"]] = clear[metric].get(best["label"], 0) + 1
    return {"rows": rows, "distinct_scenarios": len(rows), "seeds": seeds, "lowest_mean": tally,
            "clear_lowest": clear, "tarc_vs_baselines": tarc_vs_baselines(rows)}


BASELINES: tuple[str, ...] = ("ftdc", "tdc", "asmc")
"""The paper's other laws at the scenario's gains (``default_entries``; ASMC at its own)."""


def tarc_vs_baselines(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Per metric, over the scenarios where the paper's TARC and every baseline ran without diverging:
    ``of`` (how many), ``lower`` (TARC's mean below the best baseline's) and ``clearly_lower`` (by more
    than both stds). Unlike ``clear_lowest`` (against the runner-up, often TARC's own σ-variant), this
    compares the paper's law with the paper's baselines only."""
    out: dict[str, dict[str, int]] = {}
    for metric in ("rms_e_rad", "rms_xtrack_m"):
        of = lower = clearly = 0
        for r in rows:
            by = {x["label"]: x for x in r["results"] if x[metric].mean is not None and not x["diverged"]}
            if "tarc" not in by or any(b not in by for b in BASELINES):
                continue
            t = by["tarc"][metric]
            b = min((by[k][metric] for k in BASELINES), key=lambda st: st.mean)
            of += 1
            if t.mean < b.mean:
                lower += 1
                clearly += int(b.mean - t.mean > (t.std or 0.0) + (b.std or 0.0))
        out[metric] = {"of": of, "lower": lower, "clearly_lower": clearly}
    return out


def to_json(obj: Any) -> Any:
    """Rows with their Stats as dicts (for --json)."""
    if isinstance(obj, Stat):
        return obj.to_json()
    if isinstance(obj, dict):
        return {k: to_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
