"""Reference trajectories q^d(t), q̇^d(t), q̈^d(t) for the emulated plants (``Reference`` protocol).

WMR (``WheelPathReference``): a planar path p(u) with analytic p', p'', p''' and a time law u(t)
whose rate u̇ rises from 0 to the nominal rate u̇₀ with a quintic smoothstep over ramp_s T:

    τ = t/T < 1:  u̇ = u̇₀ S(τ),  S(τ) = 10τ³ − 15τ⁴ + 6τ⁵,
                  u = u̇₀ T (2.5τ⁴ − 3τ⁵ + τ⁶),  ü = (u̇₀/T)(30τ² − 60τ³ + 30τ⁴);
    t >= T:       u = u̇₀ T/2 + u̇₀ (t − T),  u̇ = u̇₀,  ü = 0;   t < 0: u = u̇ = ü = 0,

so q̇^d(0) = q̈^d(0) = 0 (the robot starts at rest). Along the path

    v = |p'| u̇,  ω = κ_u u̇,  κ_u = (p' × p'')/|p'|²,
    θ_{R,L} = G_±(u),  G_±(u) = ∫₀ᵘ (|p'| ± L κ_u)/R du' = (s(u) ± L Φ(u))/R,
    θ̇_{R,L} = G'_±(u) u̇ = (v ± L ω)/R,  θ̈_{R,L} = G''_±(u) u̇² + G'_±(u) ü,
    G''_± = ((p'·p'')/|p'| ± L κ_u')/R,  κ_u' = (p' × p''')/|p'|² − 2(p' × p'')(p'·p'')/|p'|⁴,

with s(u) the arc length and Φ(u) the heading change. Desired pose: (p(u), φ₀ + Φ(u)), φ₀ the
heading of p'(0). s and Φ are closed form for the line and circle; for the figure eight they are
tabulated over one period on a uniform grid (8-point Gauss–Legendre per cell) and evaluated with
cubic Hermite interpolation using the exact derivatives |p'| and κ_u (error ~1e-12 rad).

Arm (``JointSineReference``): q^d = q₀ + s(t) A sin(2πft), s the quintic smoothstep fade-in.
"""

from __future__ import annotations

import math
import threading
from types import ModuleType
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.types import RefSample, Reference, on_release, sharing
from plant_emulator.config import Arm2Config, ArmTrajectoryConfig, PathConfig, Pioneer3DXConfig

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]

__all__ = [
    "CrossTrack",
    "JointSineReference",
    "WheelPathReference",
    "cross_track_m",
    "make_reference",
    "path_derivatives",
    "smoothstep5",
]

_TWO_PI = 2.0 * math.pi


class _SampleMemo:
    """The last ``size`` samples of a reference by time, kept only inside a lockstep run
    (``controller.types``): there every consumer in the process (the nodes and the evaluation
    share one reference, ``make_reference``) samples the same instants. In a node's own process each
    instant is sampled once: nothing is kept (kept samples fed the controller's cyclic GC, 0.8 ms
    collections at 1 kHz). The arrays are read-only: a sample is shared."""

    def __init__(self, size: int = 8192) -> None:
        self.size = size
        self._by_t: dict[float, RefSample] = {}

    def get(self, t_s: float) -> RefSample | None:
        return self._by_t.get(t_s)

    def put(self, t_s: float, q: list[float], qd: list[float], qdd: list[float]) -> RefSample:
        arrays = np.array((q, qd, qdd), dtype=float)
        arrays.setflags(write=False)
        sample = RefSample(q=arrays[0], qd=arrays[1], qdd=arrays[2])
        if sharing():
            if len(self._by_t) >= self.size:
                self._by_t.clear()
            self._by_t[t_s] = sample
        return sample

    def clear(self) -> None:
        self._by_t.clear()


def smoothstep5(tau: float) -> tuple[float, float, float]:
    """Quintic smoothstep S(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1] (0 before, 1 after) and S', S''."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    return (t3 * (10.0 - 15.0 * tau + 6.0 * t2),
            t2 * (30.0 - 60.0 * tau + 30.0 * t2),
            tau * (60.0 - 180.0 * tau + 120.0 * t2))


# ------------------------------------------------------------------------------------------------
# paths
# ------------------------------------------------------------------------------------------------


def path_derivatives(path: PathConfig, u: Any, xp: ModuleType = np) -> tuple[Any, ...]:
    """(x, y, x', y', x'', y'', x''', y''') of the path at parameter u (``xp``: math or numpy).

    line: p = (u, 0); circle: p = (r sin(u/r), r(1 − cos(u/r))) (u = arc length, centre (0, r));
    figure8: p = (a sin u, (a/2) sin 2u) (lemniscate of Gerono, a = size_m, period 2π).
    """
    if path.kind == "line":
        z = u * 0.0
        return u, z, z + 1.0, z, z, z, z, z
    if path.kind == "circle":
        r = path.radius_m
        s = xp.sin(u / r)
        c = xp.cos(u / r)
        return r * s, r * (1.0 - c), c, s, -s / r, c / r, -c / (r * r), -s / (r * r)
    a = path.size_m
    s1 = xp.sin(u)
    c1 = xp.cos(u)
    s2 = xp.sin(2.0 * u)
    c2 = xp.cos(2.0 * u)
    return a * s1, 0.5 * a * s2, a * c1, a * c2, -a * s1, -2.0 * a * s2, -a * c1, -4.0 * a * c2


def _speed_curv(path: PathConfig, u: Any, xp: ModuleType) -> tuple[Any, Any, Any, Any]:
    """|p'|, κ_u, d|p'|/du, dκ_u/du at u."""
    _, _, x1, y1, x2, y2, x3, y3 = path_derivatives(path, u, xp)
    sp2 = x1 * x1 + y1 * y1
    sp = xp.sqrt(sp2)
    cr = x1 * y2 - y1 * x2
    dt = x1 * x2 + y1 * y2
    kappa = cr / sp2
    dkappa = (x1 * y3 - y1 * x3) / sp2 - 2.0 * cr * dt / (sp2 * sp2)
    return sp, kappa, dt / sp, dkappa


def _period(path: PathConfig) -> float | None:
    if path.kind == "circle":
        return _TWO_PI * path.radius_m
    if path.kind == "figure8":
        return _TWO_PI
    return None


def _max_speed(path: PathConfig) -> float:
    """max_u |p'(u)| (bounds the polyline spacing)."""
    return math.sqrt(2.0) * path.size_m if path.kind == "figure8" else 1.0


class _HermiteTable:
    """Periodic table of F(u) = ∫₀ᵘ f, exact at the nodes up to quadrature, cubic Hermite between."""

    _GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)

    def __init__(self, f: Any, period: float, cells: int) -> None:
        h = period / cells
        nodes = np.linspace(0.0, period, cells + 1)
        mid = 0.5 * (nodes[:-1] + nodes[1:])
        pts = mid[:, None] + 0.5 * h * self._GL_NODES[None, :]
        cell_int = 0.5 * h * (f(pts) @ self._GL_WEIGHTS)
        values = np.concatenate(([0.0], np.cumsum(cell_int)))
        self.h = h
        self.period = period
        self.cells = cells
        self.per_period = float(values[-1])
        self.y = values.tolist()
        self.m = f(nodes).tolist()

    def __call__(self, u: float) -> float:
        k = math.floor(u / self.period)
        r = u - k * self.period
        x = r / self.h
        i = int(x)
        if i >= self.cells:
            i = self.cells - 1
        s = x - i
        s2 = s * s
        s3 = s2 * s
        h = self.h
        val = ((2.0 * s3 - 3.0 * s2 + 1.0) * self.y[i] + (s3 - 2.0 * s2 + s) * h * self.m[i]
               + (3.0 * s2 - 2.0 * s3) * self.y[i + 1] + (s3 - s2) * h * self.m[i + 1])
        return k * self.per_period + val


class WheelPathReference:
    """Desired wheel angles q^d = [θ_R, θ_L] (rad) that make a differential-drive robot trace a path.

    See the module docstring for the equations. ``n`` = 2. Wheel angles start at 0 at t = 0 and
    the robot should start at ``initial_pose()`` (path start, heading of p'(0)).
    Nominal parameter rate u̇₀: speed_mps for the line and circle (u is arc length); for the
    figure eight speed_mps·2π/perimeter, so the *mean* path speed after the ramp is speed_mps
    (the instantaneous speed |p'|u̇₀ varies by about ±40 %).
    """

    n = 2

    def __init__(self, path: PathConfig, wheel_radius_m: float, half_track_m: float,
                 table_cells: int = 4096) -> None:
        if not (wheel_radius_m > 0.0 and half_track_m > 0.0):
            raise ConfigError("wheel_radius_m/half_track_m", (wheel_radius_m, half_track_m), "must be > 0")
        self.path = path
        self.R = float(wheel_radius_m)
        self.L = float(half_track_m)
        self._memo = _SampleMemo()
        self._s_table: _HermiteTable | None = None
        self._phi_table: _HermiteTable | None = None
        if path.kind == "figure8":
            self._s_table = _HermiteTable(lambda u: _speed_curv(path, u, np)[0], _TWO_PI, table_cells)
            self._phi_table = _HermiteTable(lambda u: _speed_curv(path, u, np)[1], _TWO_PI, table_cells)
            self.perimeter_m = self._s_table.per_period
            self.u_rate = path.speed_mps * _TWO_PI / self.perimeter_m
        else:
            self.perimeter_m = _TWO_PI * path.radius_m if path.kind == "circle" else math.inf
            self.u_rate = path.speed_mps
        _, _, x1, y1, *_ = path_derivatives(path, 0.0, math)
        self.phi0_rad = math.atan2(y1, x1)

    # ---- time law -------------------------------------------------------------------------
    def time_law(self, t_s: float) -> tuple[float, float, float]:
        """(u, u̇, ü) at t_s (quintic-smoothstep ramp of the rate over ramp_s)."""
        T = self.path.ramp_s
        r = self.u_rate
        if t_s <= 0.0:
            return 0.0, 0.0, 0.0
        if t_s >= T:
            return 0.5 * r * T + r * (t_s - T), r, 0.0
        tau = t_s / T
        t2 = tau * tau
        t4 = t2 * t2
        S, dS, _ = smoothstep5(tau)
        return r * T * t4 * (2.5 - 3.0 * tau + t2), r * S, r / T * dS

    def path_parameter(self, t_s: float) -> float:
        """u(t_s); pass ``path_parameter(t_end)`` as u_max to ``CrossTrack``."""
        return self.time_law(t_s)[0]

    # ---- path integrals -------------------------------------------------------------------
    def arc_length_m(self, u: float) -> float:
        """s(u) = ∫₀ᵘ |p'| du', m."""
        if self._s_table is not None:
            return self._s_table(u)
        return u

    def heading_change_rad(self, u: float) -> float:
        """Φ(u) = ∫₀ᵘ κ_u du' (unwrapped heading change), rad."""
        if self._phi_table is not None:
            return self._phi_table(u)
        if self.path.kind == "circle":
            return u / self.path.radius_m
        return 0.0

    def wheel_angles(self, u: float) -> tuple[float, float]:
        """(G_+(u), G_-(u)) = ((s ± LΦ)/R): desired (θ_R, θ_L) at path parameter u, rad."""
        s = self.arc_length_m(u)
        lphi = self.L * self.heading_change_rad(u)
        return (s + lphi) / self.R, (s - lphi) / self.R

    # ---- Reference protocol ---------------------------------------------------------------
    def sample(self, t_s: float) -> RefSample:
        """q^d, q̇^d, q̈^d at t_s (wheel angles [θ_R, θ_L], rad, rad/s, rad/s²; read-only arrays)."""
        t_s = float(t_s)
        kept = self._memo.get(t_s)
        if kept is not None:
            return kept
        u, ud, udd = self.time_law(t_s)
        sp, kap, dsp, dkap = _speed_curv(self.path, u, math)
        R, L = self.R, self.L
        g1p = (sp + L * kap) / R
        g1m = (sp - L * kap) / R
        g2p = (dsp + L * dkap) / R
        g2m = (dsp - L * dkap) / R
        thR, thL = self.wheel_angles(u)
        ud2 = ud * ud
        return self._memo.put(t_s, [thR, thL], [g1p * ud, g1m * ud], [g2p * ud2 + g1p * udd, g2m * ud2 + g1m * udd])

    def unicycle(self, t_s: float) -> tuple[float, float]:
        """Desired (v_mps, omega_rad_s) of the axle midpoint at t_s."""
        u, ud, _ = self.time_law(float(t_s))
        sp, kap, _, _ = _speed_curv(self.path, u, math)
        return sp * ud, kap * ud

    def pose(self, t_s: float) -> tuple[float, float, float]:
        """Desired pose (x_m, y_m, phi_rad) = (p(u(t)), φ₀ + Φ(u(t))) (heading unwrapped)."""
        u = self.time_law(float(t_s))[0]
        x, y, *_ = path_derivatives(self.path, u, math)
        return float(x), float(y), self.phi0_rad + self.heading_change_rad(u)

    def initial_pose(self) -> tuple[float, float, float]:
        """Path start p(0) with the heading of p'(0): where the robot should be reset."""
        return self.pose(0.0)


# ------------------------------------------------------------------------------------------------
# cross-track error
# ------------------------------------------------------------------------------------------------


class CrossTrack:
    """Distance from points to the path p([0, u_max]) (m), vectorised.

    ``u_max``: a path parameter (e.g. ``reference.path_parameter(t_end)``); None — or the
    ``WheelPathReference`` of this path — means the whole path (one period of a closed path,
    the whole ray for the line). Closed paths repeat, so at most one period is sampled.
    Line: exact, distance to the segment [0, u_max] of the +x axis. Circle, figure8: the path
    is sampled into a polyline with spacing <= spacing_m (default 1 mm); nearest vertices come
    from a ``scipy.spatial.cKDTree`` and the distance is refined to the exact point-to-segment
    distance over the segments adjacent to the k nearest vertices (error ~1e-7 m).
    """

    def __init__(self, path: PathConfig, u_max: "float | WheelPathReference | None" = None,
                 spacing_m: float = 1e-3) -> None:
        if isinstance(u_max, WheelPathReference):
            if u_max.path != path:
                raise ConfigError("u_max", u_max.path, f"reference follows another path than {path!r}")
            u_max = None
        period = _period(path)
        if u_max is None:
            u_max = period if period is not None else math.inf
        u_max = float(u_max)
        if math.isnan(u_max) or u_max < 0.0:
            raise ConfigError("u_max", u_max, "must be >= 0")
        if period is not None:
            u_max = min(u_max, period)
        self.path = path
        self.u_max = u_max
        self.vertices: FloatArray | None = None
        self._tree: cKDTree | None = None
        if path.kind != "line":
            segments = max(1, math.ceil(u_max * _max_speed(path) / spacing_m))
            u = np.linspace(0.0, u_max, segments + 1)
            x, y, *_ = path_derivatives(path, u, np)
            self.vertices = np.column_stack((np.asarray(x, float), np.asarray(y, float)))
            from scipy.spatial import cKDTree  # here: only evaluation needs it (~0.2 s to import)

            self._tree = cKDTree(self.vertices)

    def distance_m(self, x_m: Any, y_m: Any, k: int = 3) -> FloatArray:
        """Distance (m) from each point (x_m[i], y_m[i]) to the path; shape of the broadcast inputs."""
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        shape = np.broadcast(x, y).shape
        if self.vertices is None or self._tree is None:  # line: exact
            return np.hypot(x - np.clip(x, 0.0, self.u_max), y) * np.ones(shape)
        pts = np.column_stack((np.broadcast_to(x, shape).ravel(), np.broadcast_to(y, shape).ravel()))
        nv = self.vertices.shape[0]
        kk = min(k, nv)
        _, idx = self._tree.query(pts, k=kk)
        idx = np.asarray(idx).reshape(len(pts), kk)
        # candidate segments: the one ending at and the one starting at each nearest vertex
        seg = np.concatenate((idx - 1, idx), axis=1).clip(0, nv - 2)
        a = self.vertices[seg]  # (P, 2k, 2)
        ab = self.vertices[seg + 1] - a
        ap = pts[:, None, :] - a
        den = np.einsum("pkj,pkj->pk", ab, ab)
        safe = np.where(den > 0.0, den, 1.0)
        tt = np.where(den > 0.0, np.einsum("pkj,pkj->pk", ap, ab) / safe, 0.0).clip(0.0, 1.0)
        diff = ap - tt[..., None] * ab
        dist = np.sqrt(np.einsum("pkj,pkj->pk", diff, diff)).min(axis=1)
        return dist.reshape(shape)

    __call__ = distance_m


def cross_track_m(path: PathConfig, x_m: Any, y_m: Any, u_max: float | None = None) -> FloatArray:
    """Distance (m) from points to the path up to u_max (None: the whole path, see ``CrossTrack``).
    Builds a ``CrossTrack``; reuse one for repeated queries."""
    return CrossTrack(path, u_max).distance_m(x_m, y_m)


# ------------------------------------------------------------------------------------------------
# arm
# ------------------------------------------------------------------------------------------------


class JointSineReference:
    """q^d_i = q0_i + s(t) A_i sin(2π f_i t), s(t) = S(t/ramp_s) the quintic smoothstep; by the
    product rule q̇^d = s'A sin + s A w cos, q̈^d = s''A sin + 2 s' A w cos − s A w² sin (w = 2πf)."""

    def __init__(self, config: ArmTrajectoryConfig) -> None:
        n = len(config.q0_rad)
        if len(config.amplitude_rad) != n or len(config.frequency_hz) != n:
            raise ConfigError("arm_trajectory", config, "q0_rad, amplitude_rad, frequency_hz need equal lengths")
        self.config = config
        self.n = n
        self._q0 = [float(v) for v in config.q0_rad]
        self._amp = [float(v) for v in config.amplitude_rad]
        self._w = [_TWO_PI * float(v) for v in config.frequency_hz]
        self._memo = _SampleMemo()

    def sample(self, t_s: float) -> RefSample:
        """q^d, q̇^d, q̈^d at t_s (rad, rad/s, rad/s²; read-only arrays)."""
        t = float(t_s)
        kept = self._memo.get(t)
        if kept is not None:
            return kept
        T = self.config.ramp_s
        S, dS, ddS = smoothstep5(t / T)
        s1 = dS / T
        s2 = ddS / (T * T)
        q, qd, qdd = [], [], []
        for q0, a, w in zip(self._q0, self._amp, self._w):
            sn = a * math.sin(w * t)
            cs = a * w * math.cos(w * t)
            q.append(q0 + S * sn)
            qd.append(s1 * sn + S * cs)
            qdd.append(s2 * sn + 2.0 * s1 * cs - S * w * w * sn)
        return self._memo.put(t, q, qd, qdd)


_REFERENCES: dict[tuple[object, ...], WheelPathReference | JointSineReference] = {}
_REFERENCES_KEPT = 8
"""References kept (each with up to 8192 samples, ~5 MB): the oldest goes first."""
_REFERENCES_LOCK = threading.Lock()  # runs in threads (a Dask worker's sweep cells) share the cache


def make_reference(plant_kind: str, plant_config: Pioneer3DXConfig | Arm2Config,
                   reference_config: PathConfig | ArmTrajectoryConfig) -> Reference:
    """WheelPathReference for "pioneer3dx" (PathConfig), JointSineReference for "arm2".

    One object per distinct configuration in a process (references are pure: a sample depends on
    its time alone): the figure eight's tables are built once, and the nodes and the evaluation of
    a lockstep run share samples (``_SampleMemo``)."""
    key, build = _definition(plant_kind, plant_config, reference_config)
    with _REFERENCES_LOCK:
        ref = _REFERENCES.pop(key, None)
        if ref is None:
            ref = build()
        while len(_REFERENCES) >= _REFERENCES_KEPT:
            _REFERENCES.pop(next(iter(_REFERENCES)))
        _REFERENCES[key] = ref  # most recently used last
        return ref


def forget_references() -> None:
    """Drop the references ``make_reference`` keeps, and with them their kept samples (a benchmark's
    runs each start cold, as a run in a fresh process does)."""
    with _REFERENCES_LOCK:
        _REFERENCES.clear()


@on_release
def _forget_samples() -> None:
    """The last lockstep run of the process is over: the kept references keep no samples."""
    with _REFERENCES_LOCK:
        for ref in _REFERENCES.values():
            ref._memo.clear()


def _definition(plant_kind: str, plant_config: Pioneer3DXConfig | Arm2Config,
                reference_config: PathConfig | ArmTrajectoryConfig
                ) -> tuple[tuple[object, ...], Callable[[], WheelPathReference | JointSineReference]]:
    """(what defines the reference — the wheel geometry and the path, or the arm trajectory —, how to
    build it); ConfigError for a plant and reference that do not go together."""
    if plant_kind == "pioneer3dx":
        if not isinstance(plant_config, Pioneer3DXConfig) or not isinstance(reference_config, PathConfig):
            raise ConfigError("reference", type(reference_config).__name__,
                              "pioneer3dx needs a Pioneer3DXConfig and a PathConfig")
        path, radius_m, half_track_m = reference_config, plant_config.wheel_radius_m, plant_config.half_track_m
        return ((plant_kind, float(radius_m), float(half_track_m), path.model_dump_json()),
                lambda: WheelPathReference(path, radius_m, half_track_m))
    if plant_kind == "arm2":
        if not isinstance(reference_config, ArmTrajectoryConfig):
            raise ConfigError("reference", type(reference_config).__name__, "arm2 needs an ArmTrajectoryConfig")
        trajectory = reference_config
        return (plant_kind, trajectory.model_dump_json()), lambda: JointSineReference(trajectory)
    raise ConfigError("plant.kind", plant_kind, "must be one of ('pioneer3dx', 'arm2')")
