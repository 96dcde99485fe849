"""Exact stability of the sampled loop we actually run (issue 8, item 1).

The loop: the linear plant of ``controller.theory.zoh`` (M q̈ + C q̇ = τ, exact ZOH), sampled at
t_k; at t_k the law (its own code, through ``linear_structure``) computes τ_k from the measured
positions q_k, q_{k−1}, … and *its own* previous outputs τ_{k−1}, … (τ_h is what it sent, not what
the plant applied); τ_k reaches the plant after the input latency d and is held until a newer
command arrives. With uniform sampling t_k = k·h and d = m·h + δ (m whole samples, 0 <= δ < h),
the plant holds τ_{k−m−1} over [t_k, t_k + δ) and τ_{k−m} over [t_k + δ, t_{k+1}):

    x_{k+1} = Φ(h−δ)[Φ(δ) x_k + Γ(δ) τ_{k−m−1}] + Γ(h−δ) τ_{k−m}
    τ_k     = Σ_i F_i q_{k−i} + Σ_j G_j τ_{k−j}             (F_i, G_j: the law's linear structure)

Reference q^d = 0, so the loop is linear in (q, τ). The closed-loop state is

    z_k = [x_k; q_{k−1}; …; q_{k−P+1}; τ_{k−1}; …; τ_{k−R}]      (x_k = [q_k; q̇_k] at t_k)

and z_{k+1} = A z_k. Stability = spectral radius ρ(A) < 1 (exponential stability of the linear
loop; with the bounded inputs left out of the model, bounded error). TARC and ASMC are linear only
inside their boundary layers (‖s‖ < ε), at a fixed ĉ: their map is that regime's; outside it
they switch (a term of norm αĉ, resp. ĉ) and this map does not describe them.

"ratio" mode: with M̂ = R·M the loop in the coordinates v = M⁻¹τ is q̈ = v with M̂ = R·I, for any
gains: only R matters, and with no friction the plant is the unit inertia. For a general M̂ only the
eigenvalues of M⁻¹M̂ matter when the gains commute with it (scalar gains): ``ratio_spec`` takes
either one R or those eigenvalues.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from controller.config import AnyLawConfig, AsmcConfig, FtdcConfig, TarcConfig, TdcConfig
from controller.errors import ConfigError
from controller.laws import LinearStructure, make_law
from controller.matrices import FloatArray
from controller.theory.zoh import LinearPlant

H_LO_S = 5e-4
"""Default lower end of the h scan, s."""
H_HI_S = 0.25
"""Default upper end of the h scan, s."""
SCAN_POINTS = 120
"""Default number of geometric grid points of the h scan (ratio (H_HI/H_LO)^(1/119) ≈ 1.054)."""
REL_TOL = 1e-6
"""Default relative bisection tolerance on every boundary."""
MAX_DELAY_SAMPLES = 400
"""Latency of more than this many samples is not analysed (the scan starts above latency/400)."""


# ---------------------------------------------------------------------------------------- timing
@dataclass(frozen=True)
class Segment:
    """Part of one sampling period during which the plant holds τ_{k−lag}."""

    duration_s: float
    lag: int


def uniform_segments(h_s: float, latency_s: float) -> tuple[Segment, ...]:
    """The hold segments of one period for uniform sampling at h and latency d = m·h + δ."""
    if not (h_s > 0.0 and math.isfinite(h_s)):
        raise ConfigError("h_s", h_s, "sampling interval must be a finite number > 0 s")
    if not (latency_s >= 0.0 and math.isfinite(latency_s)):
        raise ConfigError("latency_s", latency_s, "input latency must be a finite number >= 0 s")
    m = int(math.floor(latency_s / h_s + 1e-12))
    delta = max(0.0, latency_s - m * h_s)
    if delta <= 1e-12 * h_s:
        return (Segment(h_s, m),)
    return (Segment(delta, m + 1), Segment(h_s - delta, m))


def arrival_segments(t_k: float, t_next: float, arrivals: Sequence[tuple[int, float]]) -> tuple[Segment, ...]:
    """Hold segments of [t_k, t_next) when command τ_{k−lag} arrives at the plant at time a.

    ``arrivals``: (lag, a) for the commands issued at t_{k−lag} (lag >= 0). The plant holds the
    newest-issued command that has arrived (an older one arriving later is rejected, as the
    actuator's sequence guard does): at time t the active command has the smallest lag with a <= t.
    """
    ordered = sorted(arrivals)
    active = next((lag for lag, a in ordered if a <= t_k), None)
    if active is None:
        raise ConfigError("arrivals", list(arrivals), f"no command has arrived by t_k = {t_k!r}: track more history")
    events = sorted((a, lag) for lag, a in ordered if t_k < a < t_next and lag < active)
    segs: list[Segment] = []
    t = t_k
    for a, lag in events:
        if lag >= active:
            continue
        if a > t:
            segs.append(Segment(a - t, active))
            t = a
        active = lag
    segs.append(Segment(t_next - t, active))
    return tuple(s for s in segs if s.duration_s > 0.0)


# -------------------------------------------------------------------------------- the loop map
def step_matrix(plant: LinearPlant, structure: LinearStructure, segments: Sequence[Segment], p: int, r: int) -> FloatArray:
    """A with z_{k+1} = A z_k for one period (layout in the module docstring; P = p, R = r).

    p must be >= the samples the law used and r >= both the law's τ history and every lag in
    ``segments`` (lag 0 is τ_k itself, computed from z_k).
    """
    n = plant.n
    qc, tc = structure.q_coeffs, structure.tau_coeffs
    if qc.shape[0] > p or tc.shape[0] > r or any(s.lag > r for s in segments):
        raise ConfigError("p,r", (p, r), f"state too short for {qc.shape[0]} samples, {tc.shape[0]} outputs and "
                          f"lags {[s.lag for s in segments]}")
    nx = 2 * n
    q0 = nx + (p - 1) * n  # first τ block
    dim = q0 + r * n
    k = np.zeros((n, dim))
    k[:, :n] = qc[0]
    for i in range(1, qc.shape[0]):
        k[:, nx + (i - 1) * n: nx + i * n] = qc[i]
    for j in range(1, tc.shape[0] + 1):
        k[:, q0 + (j - 1) * n: q0 + j * n] += tc[j - 1]

    def selector(lag: int) -> FloatArray:
        if lag == 0:
            return k
        e = np.zeros((n, dim))
        e[:, q0 + (lag - 1) * n: q0 + lag * n] = np.eye(n)
        return e

    x = np.zeros((nx, dim))
    x[:, :nx] = np.eye(nx)
    for seg in segments:
        phi, gam = plant.segment(seg.duration_s)
        x = phi @ x + gam @ selector(seg.lag)
    a = np.zeros((dim, dim))
    a[:nx] = x
    if p > 1:
        a[nx: nx + n, :n] = np.eye(n)  # q_k becomes q_{(k+1)−1}
        for i in range(1, p - 1):
            a[nx + i * n: nx + (i + 1) * n, nx + (i - 1) * n: nx + i * n] = np.eye(n)
    if r > 0:
        a[q0: q0 + n] = k
        for j in range(1, r):
            a[q0 + j * n: q0 + (j + 1) * n, q0 + (j - 1) * n: q0 + j * n] = np.eye(n)
    return a


def spectral_radius_of(a: FloatArray) -> float:
    """max |eig(A)|."""
    return float(np.max(np.abs(np.linalg.eigvals(a)))) if a.size else 0.0


# --------------------------------------------------------------------------------- the spec
def law_config_at(config: AnyLawConfig, h_s: float) -> AnyLawConfig:
    """``config`` re-validated with h_s = h (a ``None`` estimator window follows the (Λ + ½)·h rule)."""
    data = config.model_dump()
    data["h_s"] = float(h_s)
    return type(config)(**data)


@dataclass(frozen=True, eq=False)
class LoopSpec:
    """What is analysed: a law config, the linear plant, the input latency, ĉ, and the h rule.

    retune True: at each analysed h the law is configured with h_s = h (as ``--h`` does: a ``None``
    Lemma-1 window follows (Λ + ½)·h; a fixed window stays fixed). retune False: the one
    configured law is sampled at other intervals (what a run with timing errors does; its window
    ς is what the config says). c_hat: TARC/ASMC linearisation point (None = the config's c_hat0).
    """

    law: AnyLawConfig
    plant: LinearPlant
    latency_s: float = 0.0
    c_hat: float | None = None
    retune: bool = True

    def __post_init__(self) -> None:
        problems: list[ConfigError] = []
        if not isinstance(self.law, (TdcConfig, FtdcConfig, TarcConfig, AsmcConfig)):
            problems.append(ConfigError("law", type(self.law).__name__, "must be a TDC, F-TDC, TARC or ASMC config"))
        elif self.plant.n != self.law.n:
            problems.append(ConfigError("plant.n", self.plant.n, f"must equal the law's n = {self.law.n}"))
        if not (self.latency_s >= 0.0 and math.isfinite(self.latency_s)):
            problems.append(ConfigError("latency_s", self.latency_s, "input latency must be a finite number >= 0 s"))
        if self.c_hat is not None and not (self.c_hat >= 0.0 and math.isfinite(self.c_hat)):
            problems.append(ConfigError("c_hat", self.c_hat, "ĉ must be a finite number >= 0"))
        if problems:
            raise ConfigError.collect(problems)

    @property
    def kind(self) -> str:
        return str(self.law.kind)

    @property
    def c_hat_used(self) -> float | None:
        if self.kind not in ("tarc", "asmc"):
            return None
        return float(self.c_hat) if self.c_hat is not None else float(self.law.c_hat0)  # type: ignore[union-attr]

    def with_(self, **changes: Any) -> "LoopSpec":
        data = dict(law=self.law, plant=self.plant, latency_s=self.latency_s, c_hat=self.c_hat, retune=self.retune)
        data.update(changes)
        return LoopSpec(**data)

    def law_at(self, h_s: float) -> Any:
        """The law object analysed at interval h (fresh state)."""
        return make_law(law_config_at(self.law, h_s) if self.retune else self.law)

    def structure_at(self, h_s: float) -> LinearStructure:
        """The law's linear structure for uniform samples at h."""
        law = self.law_at(h_s)
        maxlen = law._win.maxlen  # noqa: SLF001 - the window capacity the law itself uses
        times = h_s * np.arange(-(maxlen - 1), 1, dtype=float)
        return law.linear_structure(times, c_hat=self.c_hat_used)


def ratio_spec(law: AnyLawConfig, ratios: float | Sequence[float], latency_s: float = 0.0,
               c_hat: float | None = None, retune: bool = True) -> LoopSpec:
    """The 'ratio' mode: unit inertia, no friction, M̂ = R·I (one ratio) or diag(eigenvalues of M⁻¹M̂).

    One R is exact for any gains (see the module docstring); a list of eigenvalues is exact when
    K1, K2 (and TARC's Q) commute with M⁻¹M̂, e.g. scalar gains.
    """
    r = np.atleast_1d(np.asarray(ratios, dtype=float))
    if r.ndim != 1 or r.size not in (1, law.n) or not np.all(np.isfinite(r)) or np.any(r <= 0.0):
        raise ConfigError("m_hat_ratio", np.asarray(ratios).tolist(),
                          f"must be one finite ratio > 0 or {law.n} eigenvalues > 0 of M⁻¹M̂")
    m_hat = float(r[0]) if r.size == 1 else np.diag(r).tolist()
    data = law.model_dump()
    data["m_hat"] = m_hat
    return LoopSpec(law=type(law)(**data), plant=LinearPlant.inertia(law.n), latency_s=latency_s,
                    c_hat=c_hat, retune=retune)


@dataclass(frozen=True)
class ClosedLoop:
    """The closed-loop map at one h and latency, with what built it."""

    matrix: FloatArray
    spectral_radius: float
    structure: LinearStructure
    segments: tuple[Segment, ...]
    p: int
    r: int


def closed_loop(spec: LoopSpec, h_s: float, latency_s: float | None = None) -> ClosedLoop:
    """The map z_{k+1} = A z_k for uniform sampling at h and latency d (default: the spec's)."""
    d = spec.latency_s if latency_s is None else latency_s
    segs = uniform_segments(h_s, d)
    st = spec.structure_at(h_s)
    p = max(1, st.q_coeffs.shape[0])
    r = max(st.tau_coeffs.shape[0], max(s.lag for s in segs))
    a = step_matrix(spec.plant, st, segs, p, r)
    return ClosedLoop(matrix=a, spectral_radius=spectral_radius_of(a), structure=st, segments=segs, p=p, r=r)


def spectral_radius(spec: LoopSpec, h_s: float, latency_s: float | None = None) -> float:
    """ρ of the closed-loop map at h (and latency); inf where the law cannot be configured at h
    (retune with a fixed Lemma-1 window shorter than Λ·h)."""
    if spec.retune:
        try:
            law_config_at(spec.law, h_s)
        except ConfigError:
            return math.inf
    return closed_loop(spec, h_s, latency_s).spectral_radius


# ------------------------------------------------------------------------------ scan + bisection
@dataclass(frozen=True)
class StabilityScan:
    """Stable h-intervals of a predicate over [h_lo_s, h_hi_s] (geometric grid, every boundary bisected).

    intervals_s: [[lo, hi], …]; h_min_s, h_max_s: ends of the interval holding the smallest stable h
    (None if none); open_low/open_high: the first/last interval touches the scan's end (the set may
    go on beyond it); grid_points, rel_tol: the scan's resolution (intervals narrower than one grid
    step can be missed).
    """

    intervals_s: list[list[float]]
    h_min_s: float | None
    h_max_s: float | None
    h_lo_s: float
    h_hi_s: float
    grid_points: int
    rel_tol: float
    open_low: bool
    open_high: bool

    def contains(self, h_s: float) -> bool:
        return any(lo <= h_s <= hi for lo, hi in self.intervals_s)

    def interval_of(self, h_s: float) -> list[float] | None:
        return next((iv for iv in self.intervals_s if iv[0] <= h_s <= iv[1]), None)


def bisect_boundary(stable: Callable[[float], bool], h_a: float, h_b: float, rel_tol: float) -> tuple[float, float]:
    """(last h with stable(h) == stable(h_a), first with the other value) between h_a < h_b, to rel_tol."""
    sa = stable(h_a)
    lo, hi = h_a, h_b
    while hi - lo > rel_tol * hi:
        mid = math.sqrt(lo * hi)
        if stable(mid) == sa:
            lo = mid
        else:
            hi = mid
    return lo, hi


def scan_intervals(stable: Callable[[float], bool], h_lo_s: float, h_hi_s: float, points: int,
                   rel_tol: float) -> StabilityScan:
    """Scan ``stable`` on a geometric grid and bisect every change (the generic part of the scan)."""
    if not (0.0 < h_lo_s < h_hi_s and math.isfinite(h_hi_s)):
        raise ConfigError("h_lo_s,h_hi_s", (h_lo_s, h_hi_s), "need 0 < h_lo_s < h_hi_s, finite")
    if points < 2:
        raise ConfigError("points", points, "need at least 2 grid points")
    if not (0.0 < rel_tol < 0.5):
        raise ConfigError("rel_tol", rel_tol, "relative tolerance must be in (0, 0.5)")
    grid = np.geomspace(h_lo_s, h_hi_s, points)
    flags = [bool(stable(float(h))) for h in grid]
    intervals: list[list[float]] = []
    start: float | None = float(grid[0]) if flags[0] else None
    for i in range(1, points):
        if flags[i] == flags[i - 1]:
            continue
        lo, hi = bisect_boundary(stable, float(grid[i - 1]), float(grid[i]), rel_tol)
        if flags[i]:  # entering a stable interval at hi
            start = hi
        else:  # leaving at lo
            intervals.append([float(start), lo])  # type: ignore[arg-type]
            start = None
    if start is not None:
        intervals.append([float(start), float(grid[-1])])
    h_min = intervals[0][0] if intervals else None
    h_max = intervals[0][1] if intervals else None
    return StabilityScan(
        intervals_s=intervals, h_min_s=h_min, h_max_s=h_max, h_lo_s=float(h_lo_s), h_hi_s=float(h_hi_s),
        grid_points=int(points), rel_tol=float(rel_tol), open_low=bool(flags[0]), open_high=bool(flags[-1]),
    )


def stable_h_intervals(spec: LoopSpec, h_lo_s: float = H_LO_S, h_hi_s: float = H_HI_S, points: int = SCAN_POINTS,
                       rel_tol: float = REL_TOL, latency_s: float | None = None) -> StabilityScan:
    """Stable h-intervals of the loop (ρ < 1) at the spec's latency (or ``latency_s``).

    The scan starts at max(h_lo_s, latency/MAX_DELAY_SAMPLES). h where the law cannot be
    configured (a fixed Lemma-1 window shorter than Λ·h) count as not stable.
    """
    d = spec.latency_s if latency_s is None else latency_s
    lo = max(h_lo_s, d / MAX_DELAY_SAMPLES)
    if lo >= h_hi_s and h_lo_s < h_hi_s:
        raise ConfigError("latency_s", d, f"must be below {MAX_DELAY_SAMPLES} samples of the scan's largest h "
                                          f"({h_hi_s * 1e3:g} ms): {MAX_DELAY_SAMPLES * h_hi_s:g} s")

    def stable(h: float) -> bool:
        return spectral_radius(spec, h, d) < 1.0

    return scan_intervals(stable, lo, h_hi_s, points, rel_tol)


# --------------------------------------------------------------------------------- margin check
@dataclass(frozen=True)
class MarginCheck:
    """Is a measured timing point (interval h_m, latency d_m) inside the sampled region?

    inside: ρ(h_m, d_m) < 1 with the law as configured (retune False: a run's law is configured
    once); boundary_low_s/high_s: ends of the stable interval along h at latency d_m that holds
    the configured h (None if the configured h is itself unstable at d_m); margin_ratio: h_m over
    boundary_high_s (< 1 inside, > 1 beyond the upper boundary; None without a boundary or when the
    interval runs to the end of the scan).
    """

    inside: bool
    spectral_radius: float
    interval_s: float
    latency_s: float
    boundary_low_s: float | None
    boundary_high_s: float | None
    margin_ratio: float | None
    below_lower_boundary: bool


def margin_check(spec: LoopSpec, interval_s: float, latency_s: float, h_hi_s: float = H_HI_S,
                 rel_tol: float = 1e-4) -> MarginCheck:
    """The run verdict's fast check: ρ at the measured (interval p99, latency p99) and the boundary.

    The law is used as configured (spec.retune is ignored: a run's law is configured once, at its
    h), sampled uniformly at ``interval_s``. The boundary is searched along h at the measured
    latency from the configured h: doubling steps outward, then bisection to ``rel_tol``.
    """
    fixed = spec.with_(retune=False)
    h_cfg = float(spec.law.h_s)
    rho = spectral_radius(fixed, interval_s, latency_s)

    def stable(h: float) -> bool:
        return spectral_radius(fixed, h, latency_s) < 1.0

    lo_b = hi_b = None
    if stable(h_cfg):
        h = h_cfg
        while h < h_hi_s and stable(min(2.0 * h, h_hi_s)):
            h = min(2.0 * h, h_hi_s)
        if h < h_hi_s:
            hi_b = bisect_boundary(stable, h, min(2.0 * h, h_hi_s), rel_tol)[0]
        h = h_cfg
        floor = max(1e-5, latency_s / MAX_DELAY_SAMPLES)
        while h > floor and stable(max(0.5 * h, floor)):
            h = max(0.5 * h, floor)
        if h > floor:
            lo_b = bisect_boundary(stable, max(0.5 * h, floor), h, rel_tol)[1]
    inside = rho < 1.0
    ratio = None if hi_b is None else interval_s / hi_b
    return MarginCheck(
        inside=bool(inside), spectral_radius=rho, interval_s=float(interval_s), latency_s=float(latency_s),
        boundary_low_s=lo_b, boundary_high_s=hi_b, margin_ratio=ratio,
        below_lower_boundary=bool(lo_b is not None and interval_s < lo_b),
    )


# ---------------------------------------------------------------------------------- the report
def _regime_notes(spec: LoopSpec, h_s: float | None) -> list[str]:
    notes = [
        "linear model: M q̈ + C q̇ = τ, exact ZOH with the input latency; not modelled: Coulomb friction, the "
        "disturbance, encoder quantisation, the torque limit (a saturated limit cycle is outside this analysis)",
    ]
    if spec.kind == "tarc":
        notes.append(
            "TARC linearised inside its boundary layer (‖s‖ < ε) at the given ĉ, held fixed (the adaptation "
            "(ATRC) is not part of the map): Δu = −αĉ s/ε. Outside it Δu = −αĉ s/‖s‖ switches and this map does "
            "not apply. In every regime ‖Δu‖ <= αĉ, so TARC is the F-TDC loop (ĉ = 0, see base_ftdc) driven by a "
            "bounded input: its error stays bounded, for bounded ĉ, whenever that loop is stable")
    if spec.kind == "asmc":
        notes.append(
            "ASMC linearised inside its boundary layer (‖s̄‖ < ε) at the given ĉ, held fixed: Δu_s = −ĉ s̄/ε (the position "
            "feedback is ĉΛ_s/ε: at ĉ → 0 the loop keeps no position and is only marginally stable). Outside "
            "it Δu_s = −ĉ s̄/‖s̄‖ switches and this map does not apply")
    if spec.kind in ("ftdc", "tarc") or (spec.kind == "asmc" and getattr(spec.law, "derivative", "") == "algebraic"):
        est = spec.law.estimator  # type: ignore[union-attr]
        if spec.retune and est.window_s is None:
            rule = "(Λ + ½)·h at each analysed h"
        else:
            rule = f"fixed at {spec.law.estimator_window_s:.6g} s"  # type: ignore[union-attr]
        notes.append(f"Lemma-1 weights at the actual sample offsets (Λ = {est.lam}), window ς {rule}; with fewer "
                     "than Λ+1 samples in ς the law (and this map) uses backward differences")
    return notes


def _f(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def sampled_report(spec: LoopSpec, h_s: float | None = None, *, h_lo_s: float = H_LO_S, h_hi_s: float = H_HI_S,
                   points: int = SCAN_POINTS, rel_tol: float = REL_TOL, mode: str = "scenario",
                   m_hat_ratio: float | Sequence[float] | None = None) -> dict[str, Any]:
    """The JSON-ready dict of ``tarc-hil theory --sampled`` under the key ``sampled``.

    {controller, mode, m_hat_ratio or m_inv_m_hat_eigenvalues, latency_s, stable_h_intervals_s,
    h_min_s, h_max_s, spectral_radius_at_h (when h is given), h_s, c_hat, regime, window, scan,
    plant, notes}; TARC also gets ``base_ftdc`` (the F-TDC loop, ĉ = 0: what bounds the switching
    regime) with its own intervals.
    """
    scan = stable_h_intervals(spec, h_lo_s, h_hi_s, points, rel_tol)
    law = spec.law
    eig = np.sort(np.linalg.eigvals(np.linalg.solve(spec.plant.mass, np.asarray(law.m_hat_matrix))).real)
    out: dict[str, Any] = {
        "controller": spec.kind,
        "mode": mode,
        "latency_s": float(spec.latency_s),
        "stable_h_intervals_s": scan.intervals_s,
        "h_min_s": scan.h_min_s,
        "h_max_s": scan.h_max_s,
        "k1": np.asarray(law.k1_matrix).tolist(),
        "k2": np.asarray(law.k2_matrix).tolist(),
        "m_inv_m_hat_eigenvalues": eig.tolist(),
        "c_hat": spec.c_hat_used,
        "regime": "boundary_layer" if spec.kind in ("tarc", "asmc") else "linear",
        "scan": {"h_lo_s": scan.h_lo_s, "h_hi_s": scan.h_hi_s, "grid_points": scan.grid_points,
                 "rel_tol": scan.rel_tol, "open_low": scan.open_low, "open_high": scan.open_high},
        "plant": {"mass": spec.plant.mass.tolist(), "damping": spec.plant.damping.tolist()},
        "retune": spec.retune,
        "notes": _regime_notes(spec, h_s),
    }
    if m_hat_ratio is not None:
        out["m_hat_ratio"] = np.atleast_1d(np.asarray(m_hat_ratio, dtype=float)).tolist() if np.ndim(m_hat_ratio) \
            else float(m_hat_ratio)  # type: ignore[arg-type]
    if isinstance(law, (FtdcConfig, AsmcConfig)) and (law.kind != "asmc" or law.derivative == "algebraic"):
        out["window"] = {"lam": int(law.estimator.lam),
                         "window_s": None if (spec.retune and law.estimator.window_s is None) else float(law.estimator_window_s),
                         "rule": "(lam + 1/2)*h" if (spec.retune and law.estimator.window_s is None) else "fixed"}
    if h_s is not None:
        cl = closed_loop(spec, h_s)
        out["h_s"] = float(h_s)
        out["spectral_radius_at_h"] = cl.spectral_radius
        out["stable_at_h"] = cl.spectral_radius < 1.0
        out["derivative_at_h"] = cl.structure.derivative
    if spec.kind == "tarc":
        base = spec.with_(law=FtdcConfig(**{k: v for k, v in law.model_dump().items()
                                            if k in FtdcConfig.model_fields and k != "kind"}))
        bscan = stable_h_intervals(base, h_lo_s, h_hi_s, points, rel_tol)
        out["base_ftdc"] = {"stable_h_intervals_s": bscan.intervals_s, "h_min_s": bscan.h_min_s,
                            "h_max_s": bscan.h_max_s, "open_low": bscan.open_low}
        if h_s is not None:
            out["base_ftdc"]["spectral_radius_at_h"] = closed_loop(base, h_s).spectral_radius
    return out


@dataclass(frozen=True)
class RegionMap:
    """ρ over a grid of (h, latency): rho[i, j] at latency_s[i], h_s[j] (inf: not configurable)."""

    h_s: FloatArray
    latency_s: FloatArray
    rho: FloatArray = field(repr=False)


def region_map(spec: LoopSpec, h_s: Sequence[float], latency_s: Sequence[float]) -> RegionMap:
    """Spectral radius on the (latency, h) grid (for the stability map)."""
    hs = np.asarray(h_s, dtype=float)
    ds = np.asarray(latency_s, dtype=float)
    rho = np.empty((ds.size, hs.size))
    for i, d in enumerate(ds):
        for j, h in enumerate(hs):
            rho[i, j] = spectral_radius(spec, float(h), float(d)) if d / h <= MAX_DELAY_SAMPLES else math.nan
    return RegionMap(h_s=hs, latency_s=ds, rho=rho)
