"""The closed loop in one process: plant, law and reference, sampled at h with zero-order hold.

At every sampling instant t_k = k·h the law sees the encoder reading (quantised positions
only), computes a torque, and the plant integrates with that torque held for h (RK4 substeps).
With ``sim.latency_s`` = d > 0 the torque computed at t_k acts from t_k + d: each period is split
exactly at the arrival of the commands that land inside it (the plant's ``advance`` over each
piece), the previous command held until then (zero-order hold); before the first arrival the
plant holds zero torque. d = 0 is the plain loop above.
Metrics are computed from the true (unquantised) state against the reference, over the window
t >= transient_s, and documented field by field in ``SimResult``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from controller.errors import ConfigError
from harness.evaluate.tracking import tracking_metrics
from harness.scenario import LawKind, Scenario
from harness.scenario.build import build_loop


@dataclass(frozen=True)
class SimTrace:
    """Per-sample time series of one run (arrays; not part of the JSON summary)."""

    t_s: np.ndarray
    e_rad: np.ndarray  # (K, n) true tracking error q - q^d
    tau_nm: np.ndarray  # (K, n) commanded torque
    c_hat: np.ndarray  # (K,) adaptive gain (nan for laws without one)
    s_norm: np.ndarray  # (K,) ‖s‖ (nan for laws without one)
    pose: np.ndarray | None  # (K, 3) x, y, phi for the WMR


@dataclass(frozen=True)
class SimResult:
    """Summary of one closed-loop run.

    rms/max_tracking_error_rad, rms/max_cross_track_m: as defined in ``harness.evaluate.tracking``
    (the one definition shared with distributed runs): over samples with t >= transient_s, ‖e1‖₂ of
    the true position error and the distance of the true robot position to the path traversed up
    to the last sample (WMR only, else None).
    rms_torque_nm: RMS over the window of ‖τ‖₂ (commanded); max_abs_torque_nm: max |τ_i| over the whole run.
    saturated_fraction: fraction of periods in which the applied torque was at the actuator limit on
    some axis (during any part of the period). latency_s: the input latency the run used.
    diverged: ‖e1‖ exceeded sim.divergence_error_rad or a value became non-finite (the run stops there).
    """

    controller: str
    plant: str
    h_s: float
    duration_s: float
    transient_s: float
    steps: int
    diverged: bool
    rms_tracking_error_rad: float | None
    max_tracking_error_rad: float | None
    rms_cross_track_m: float | None
    max_cross_track_m: float | None
    rms_torque_nm: float | None
    max_abs_torque_nm: float | None
    final_c_hat: float | None
    saturated_fraction: float
    wall_time_s: float
    latency_s: float = 0.0
    trace: SimTrace | None = field(default=None, repr=False)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("trace")
        return {k: _finite_or_none(v) for k, v in d.items()}


def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


MAX_SIM_STEPS = 10_000_000  # ~0.8 GB of per-step logs (WMR), ~1 h of CPU per law here


def sim_steps(scenario: Scenario) -> int:
    """The sampling instants of ``scenario``'s run (duration_s / h_s, rounded); ConfigError past
    MAX_SIM_STEPS: the loop logs every step in arrays allocated up front."""
    steps = round(scenario.duration_s / scenario.h_s)
    if steps > MAX_SIM_STEPS:
        raise ConfigError("duration_s", scenario.duration_s,
                          f"is {steps} steps of h_s = {scenario.h_s:g} s: the in-process sim keeps every step's log in "
                          f"memory and runs at most {MAX_SIM_STEPS} steps (duration_s <= "
                          f"{MAX_SIM_STEPS * scenario.h_s:g} s at this h)")
    return steps


def run_sim(scenario: Scenario, keep_trace: bool = False) -> SimResult:
    """Run the closed loop of ``scenario`` for duration_s; see SimResult for every metric."""
    wall0 = time.perf_counter()
    steps = sim_steps(scenario)
    plant, reference, law = build_loop(scenario)
    h_s = scenario.h_s
    n = scenario.n
    t_log = np.full(steps, np.nan)
    e_log = np.full((steps, n), np.nan)
    tau_log = np.full((steps, n), np.nan)
    c_log = np.full(steps, np.nan)
    s_log = np.full(steps, np.nan)
    is_wmr = scenario.plant == "pioneer3dx"
    pose_log = np.full((steps, 3), np.nan) if is_wmr else None
    saturated = 0
    limit = scenario.sim.divergence_error_rad
    latency_s = float(scenario.sim.latency_s)
    pending: deque[tuple[int, np.ndarray]] = deque()  # (k issued, τ) not yet acting
    applied = np.zeros(n)
    diverged = False
    done = 0
    for k in range(steps):
        t_s = k * h_s
        ref = reference.sample(t_s)
        state = plant.state
        e = state.q - ref.q
        tau = law.step(t_s, plant.measure(), ref)
        tel = law.telemetry
        t_log[k] = t_s
        e_log[k] = e
        tau_log[k] = tau
        if tel.c_hat is not None:
            c_log[k] = tel.c_hat
        if tel.s is not None:
            s_log[k] = float(np.linalg.norm(tel.s))
        if pose_log is not None:
            pose_log[k] = state.pose
        done = k + 1
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(tau))) or float(np.linalg.norm(e)) > limit:
            diverged = True
            break
        if latency_s == 0.0:
            plant.advance(tau, h_s)
            saturated += int(np.any(plant.state.saturated))
            continue
        pending.append((k, tau))
        elapsed = 0.0
        sat = False
        while pending:
            offset = latency_s - (k - pending[0][0]) * h_s  # arrival of the oldest pending, from t_k
            if offset >= h_s:
                break
            if offset > elapsed:
                plant.advance(applied, offset - elapsed)
                sat = sat or bool(np.any(plant.state.saturated))
                elapsed = offset
            applied = pending.popleft()[1]
        plant.advance(applied, h_s - elapsed)
        sat = sat or bool(np.any(plant.state.saturated))
        saturated += int(sat)
    t_log, e_log, tau_log, c_log, s_log = t_log[:done], e_log[:done], tau_log[:done], c_log[:done], s_log[:done]
    if pose_log is not None:
        pose_log = pose_log[:done]
    window = t_log >= scenario.sim.transient_s
    tracking = tracking_metrics(scenario, t_log, np.linalg.norm(e_log, axis=1), pose_log, reference)
    rms_tau = None
    if np.any(window):
        rms_tau = float(np.sqrt(np.mean(np.sum(tau_log[window] ** 2, axis=1))))
    rms_e, max_e = tracking.rms_tracking_error_rad, tracking.max_tracking_error_rad
    rms_ct, max_ct = tracking.rms_cross_track_m, tracking.max_cross_track_m
    final_c = law.telemetry.c_hat
    return SimResult(
        controller=law.name,
        plant=scenario.plant,
        h_s=h_s,
        duration_s=scenario.duration_s,
        transient_s=scenario.sim.transient_s,
        steps=done,
        diverged=diverged,
        rms_tracking_error_rad=rms_e,
        max_tracking_error_rad=max_e,
        rms_cross_track_m=rms_ct,
        max_cross_track_m=max_ct,
        rms_torque_nm=rms_tau,
        max_abs_torque_nm=float(np.max(np.abs(tau_log))) if done else None,
        final_c_hat=None if final_c is None else float(final_c),
        saturated_fraction=saturated / max(done, 1),
        wall_time_s=time.perf_counter() - wall0,
        latency_s=latency_s,
        trace=SimTrace(t_log, e_log, tau_log, c_log, s_log, pose_log) if keep_trace else None,
    )


COMPARE_ORDER: tuple[LawKind, ...] = ("tarc", "ftdc", "tdc", "asmc")


def compare(scenario: Scenario) -> list[SimResult]:
    """Run every law on the same scenario (same plant, path, payload, seed)."""
    return [run_sim(scenario.with_overrides({"controller.kind": kind})) for kind in COMPARE_ORDER]


def empirical_margin(
    k1: Any,
    k2: Any,
    law: str,
    scenario: Scenario | None = None,
    h_lo_s: float = 0.002,
    h_hi_s: float = 0.25,
    tol_s: float = 0.002,
    bound_rad: float = 2.0,
) -> float:
    """Largest h at which ``law`` with gains K1, K2 stays bounded in the sim (breakdown above it).

    Bounded: the run does not diverge and max ‖e1‖ over t >= transient_s stays below
    ``bound_rad``. The stable set need not start at h = 0: at very small h the backward
    differences amplify encoder quantisation (∝ 1/h²) and TDC saturates. So h is first scanned
    upwards on a geometric grid (×1.5 from h_lo_s) to the first bounded h, then up to the first
    unbounded grid point, and the breakdown is bisected between those two to ``tol_s``.
    Returns 0.0 if no grid point is bounded and h_hi_s if every point above the first bounded one
    is. The scenario defaults to the documented default one with a 10 s duration.
    """
    from harness.theory import empirical_margin_bisect

    base = scenario if scenario is not None else Scenario(duration_s=10.0)
    k1_spec = np.asarray(k1, dtype=float).tolist()
    k2_spec = np.asarray(k2, dtype=float).tolist()

    def bounded(h_s: float) -> bool:
        sc = base.with_overrides({"controller.kind": law, "controller.k1": k1_spec, "controller.k2": k2_spec, "h_s": h_s})
        r = run_sim(sc)
        return (not r.diverged) and r.max_tracking_error_rad is not None and r.max_tracking_error_rad < bound_rad

    grid = [h_lo_s]
    while grid[-1] * 1.5 < h_hi_s:
        grid.append(grid[-1] * 1.5)
    grid.append(h_hi_s)
    first_ok: float | None = None
    for h_s in grid:
        ok = bounded(h_s)
        if first_ok is None:
            if ok:
                first_ok = h_s
            continue
        if not ok:
            return empirical_margin_bisect(bounded, first_ok, h_s, tol_s)
        first_ok = h_s
    return 0.0 if first_ok is None else h_hi_s


def compare_sweep(scenario: Scenario, key: str, values: list[Any]) -> list[tuple[Any, list[SimResult]]]:
    """``compare`` at each value of one dotted scenario key (e.g. pioneer3dx.payload_kg).

    Every value's scenario is built (and so checked: ConfigError) before the first run, so a bad value
    late in the list refuses the sweep at once rather than after the runs before it."""
    scenarios = [(v, scenario.with_overrides({key: v})) for v in values]
    return [(v, compare(sc)) for v, sc in scenarios]
