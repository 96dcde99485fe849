"""`tarc-hil bench controller`: per-law step time beside a plain numpy PD law, same run.

Every law (and the PD baseline) is fed the same synthetic measurement stream — the default
scenario's wheel reference plus a small sinusoidal tracking error, quantised like the encoder —
so the figures compare computation only. Times are perf_counter_ns around each ``step`` call.

``numpy-pd_idle10ms`` / ``tarc_idle10ms``: the same steps, each after 10 ms asleep (alternately PD
and TARC), as a 100 Hz loop runs them — a core left idle that long comes back slow (its caches and
predictors taken over, on a VM the vCPU halted): what a loop's law stage costs beside the figures
of steps run back to back. Their ``p50_vs_pd`` is against the idle PD row (``baseline``).
"""

from __future__ import annotations

import platform
import time
from typing import Any, Callable

import numpy as np

from controller.errors import ConfigError
from controller.types import RefSample
from harness.scenario import Scenario, build_law, build_reference
from plant_emulator import nominal_mass_matrix


class NumpyPd:
    """Baseline: τ = M̂(q̈^d − K2 ė − K1 e) with ė from a backward difference (no delay estimate)."""

    name = "numpy-pd"

    def __init__(self, k1: np.ndarray, k2: np.ndarray, m_hat: np.ndarray) -> None:
        self.k1, self.k2, self.m_hat = k1, k2, m_hat
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[float, np.ndarray] | None = None

    def step(self, t_s: float, q: np.ndarray, ref: RefSample) -> np.ndarray:
        qdot = np.zeros_like(q) if self._prev is None else (q - self._prev[1]) / (t_s - self._prev[0])
        self._prev = (t_s, q)
        e = q - ref.q
        return self.m_hat @ (ref.qdd - self.k2 @ (qdot - ref.qd) - self.k1 @ e)


def _percentiles_us(samples_ns: np.ndarray) -> dict[str, float]:
    return {
        "p50_us": float(np.percentile(samples_ns, 50) / 1e3),
        "p99_us": float(np.percentile(samples_ns, 99) / 1e3),
        "mean_us": float(np.mean(samples_ns) / 1e3),
    }


def _time_steps(step: Callable[[float, np.ndarray, RefSample], np.ndarray], ts: np.ndarray,
                qs: np.ndarray, refs: list[RefSample]) -> np.ndarray:
    out = np.empty(len(ts), dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(len(ts)):
        t0 = clock()
        step(float(ts[i]), qs[i], refs[i])
        out[i] = clock() - t0
    return out


IDLE_S = 0.010
"""The sleep before each step of the ``_idle10ms`` rows: one period of the default 100 Hz loop."""
MAX_STEPS = 1_000_000  # the stream (samples, reference samples) is built up front, before any step is timed


def _after_idle(pd: NumpyPd, tarc: Any, ts: np.ndarray, qs: np.ndarray, refs: list[RefSample],
                n: int) -> list[dict[str, Any]]:
    """``n`` steps of PD and of TARC, each after IDLE_S asleep, interleaved (the same conditions for both)."""
    pd.reset()
    tarc.reset()
    out = {"pd": np.empty(n, dtype=np.int64), "tarc": np.empty(n, dtype=np.int64)}
    clock = time.perf_counter_ns
    for i in range(n):
        for key, law in (("pd", pd), ("tarc", tarc)):
            time.sleep(IDLE_S)
            t0 = clock()
            law.step(float(ts[i]), qs[i], refs[i])
            out[key][i] = clock() - t0
    pd_name = f"{pd.name}_idle10ms"
    return [{"name": pd_name, "n": n, "idle_s": IDLE_S, "baseline": pd_name, **_percentiles_us(out["pd"])},
            {"name": "tarc_idle10ms", "n": n, "idle_s": IDLE_S, "baseline": pd_name, **_percentiles_us(out["tarc"])}]


def bench_controller(steps: int = 10_000, h_s: float = 0.001, idle_steps: int = 200) -> dict[str, Any]:
    """Median/p99 step time per law and the numpy PD baseline over ``steps`` samples at h; then
    ``idle_steps`` of PD and TARC each after 10 ms asleep (module docstring; 0: none)."""
    problems: list[ConfigError] = []
    if not 10_000 <= steps <= MAX_STEPS:
        problems.append(ConfigError("--steps", steps, "at least 10000 samples are needed for a meaningful p99, and "
                                    f"at most {MAX_STEPS} (the measurement stream is built in memory up front)"))
    if not 0 <= idle_steps <= (MAX_STEPS if problems else steps):  # a bad --steps is no bound for the idle steps
        problems.append(ConfigError("--idle-steps", idle_steps, f"must be >= 0 and at most --steps = {steps}: the idle "
                                    "steps replay the first samples of the same stream"))
    if problems:
        raise ConfigError.collect(problems)
    base = Scenario(h_s=h_s, duration_s=max(steps * h_s, 1.0))
    m_hat = nominal_mass_matrix(base.plant, base.plant_config)
    reference = build_reference(base)
    ts = np.arange(steps) * h_s
    refs = [reference.sample(float(t)) for t in ts]
    tick = 2.0 * np.pi / base.pioneer3dx.ticks_per_rev
    qs = np.array([np.floor((r.q + 0.01 * np.sin(3.0 * t)) / tick) * tick for r, t in zip(refs, ts)])
    rows: list[dict[str, Any]] = []
    pd = NumpyPd(np.eye(2) * 25.0, np.eye(2) * 10.0, m_hat)
    rows.append({"name": pd.name, "n": steps, **_percentiles_us(_time_steps(pd.step, ts, qs, refs))})
    for kind in ("tdc", "ftdc", "tarc", "asmc"):
        law = build_law(base.with_overrides({"controller.kind": kind}))
        rows.append({"name": kind, "n": steps, **_percentiles_us(_time_steps(law.step, ts, qs, refs))})
    # real-time sampling is jittered: every step's offsets miss the estimator's weight cache
    ts_jit = ts + np.random.default_rng(0).uniform(-0.05, 0.05, steps) * h_s
    law = build_law(base.with_overrides({"controller.kind": "tarc"}))
    rows.append({"name": "tarc_jittered", "n": steps, "jitter": "uniform ±5 % of h",
                 **_percentiles_us(_time_steps(law.step, ts_jit, qs, refs))})
    for r in rows:
        r["baseline"] = pd.name
    if idle_steps:
        rows += _after_idle(pd, build_law(base.with_overrides({"controller.kind": "tarc"})), ts, qs, refs, idle_steps)
    p50 = {r["name"]: r["p50_us"] for r in rows}
    for r in rows:
        base_p50 = p50[r["baseline"]]
        r["p50_vs_pd"] = r["p50_us"] / base_p50 if base_p50 > 0 else None
    return {
        "benchmark": "controller",
        "h_s": h_s,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "rows": rows,
    }
