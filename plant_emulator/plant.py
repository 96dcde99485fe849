"""Pure plant dynamics: the Pioneer-3 DX in wheel coordinates and a planar 2-link arm.

Both are Euler-Lagrange systems of the paper's eq. (sys), M(q) q̈ + N(q, q̇) = τ, with N made of
the model terms, friction F(q̇) and a bounded external disturbance d(t):

    M(q) q̈ + C(q, q̇) q̇ + g(q) + F(q̇) + d(t) = τ_applied,
    F_i(q̇) = b_v q̇_i + b_c tanh(q̇_i / ε)                      (FrictionConfig)
    d_i(t) = A Σ_k w_k sin(2π f_k t + φ_{i,k}),  w_k = 1/K      (DisturbanceConfig)

so |d_i(t)| <= A; the phases φ_{i,k} are drawn uniformly from [0, 2π) with
``numpy.random.default_rng(seed)`` at ``reset``. τ_applied is the commanded torque saturated at
±``torque_limit_nm`` per axis and held constant over ``advance`` (zero-order hold).

Integration: fixed-step classical RK4 with ``ceil(dt_s / substep_s)`` equal substeps per
``advance``; the disturbance is evaluated at the stage times (it is a known function of time).
The RK4 stages are written out on Python floats: for n = 2 this measured ~10 ms of wall time
per simulated second at 0.5 ms substeps, against ~117 ms for the same RK4 on small numpy arrays.

Core. ``plant_emulator/_rk4.c`` repeats ``_rk4_step`` and ``_Disturbance.pair`` term for term in C
(an optional extension, built by ``pip install`` where a C compiler is found): one call integrates
every substep of an ``advance``, with results bit for bit those of the Python code (same operations
in the same order, no fused multiply-adds, the same libm; tests/unit/plant_emulator/test_plant_core.py). A plant
uses it when it is built and agrees with the Python code bit for bit (checked once per process,
``_native_agrees``), the Python code otherwise; ``core=`` or ``TARC_HIL_PLANT_CORE=python`` (or
``c``) chooses at construction (``PLANT_CORE_ENV``; ``Plant.core`` says which one a plant runs). A
source checkout ahead of the installed package on sys.path uses the installed package's build.

No I/O, no clocks: time only moves by ``advance``.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import math
import os
import struct
import sys
from array import array
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Protocol, Sequence

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError, PlantInputError
from plant_emulator.config import Arm2Config, DisturbanceConfig, FrictionConfig, Pioneer3DXConfig

FloatArray = NDArray[np.float64]

_TWO_PI = 2.0 * math.pi

def _native_from_path(paths: Sequence[str], here: Path) -> ModuleType | None:
    """The build of ``plant_emulator._rk4`` in another ``plant_emulator`` directory on ``paths``: a
    source checkout ahead of the installed package on sys.path (``python -m`` or the test suite run
    from the repository) has no build of its own, the installed package has one."""
    for entry in paths:
        d = (Path(entry) if entry else Path.cwd()) / "plant_emulator"
        try:
            if not d.is_dir() or d.resolve() == here:
                continue
        except OSError:
            continue
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            f = d / f"_rk4{suffix}"
            spec = importlib.util.spec_from_file_location("plant_emulator._rk4", f) if f.is_file() else None
            if spec is not None and spec.loader is not None:
                mod = importlib.util.module_from_spec(spec)
                try:
                    spec.loader.exec_module(mod)
                except ImportError:
                    continue
                return mod
    return None


try:
    import plant_emulator._rk4 as _native
except ImportError:  # not built here (no C compiler at install, or a source checkout): look further
    _native = _native_from_path(sys.path, Path(__file__).resolve().parent)

PLANT_CORE_ENV = "TARC_HIL_PLANT_CORE"
PLANT_CORES = ("c", "python")
_native_verdict: bool | None = None
"""Whether the C core agrees with the Python substeps bit for bit (``_native_agrees``; None: not checked)."""


def _native_agrees() -> bool:
    """Run both cores on the same random holds, both plants, default configs: identical states?

    Checked once per process before the C core is first used, so a build that does not match this
    Python code (a stale build of an older _rk4.c, another compiler or libm) is never used."""
    global _native_verdict
    if _native_verdict is None:
        rng = np.random.default_rng(20261224)
        same = True
        for make in (lambda: Pioneer3DX(Pioneer3DXConfig(), core="python"), lambda: Arm2(Arm2Config(), core="python")):
            ref, fast = make(), make()
            fast.core = "c"  # both built the Python way; this one integrates in C from here
            for p in (ref, fast):
                p.reset(seed=3, q0=[0.2, -0.3], qdot0=[1.0, -0.5])
            for _ in range(40):
                tau, dt = rng.uniform(-8.0, 8.0, 2), float(rng.choice([0.0005, 0.0013, 0.005, 0.01]))
                ref.advance(tau, dt)
                fast.advance(tau, dt)
            a, b = ref.state, fast.state
            same = same and a.t_s == b.t_s and a.pose == b.pose and all(
                np.array_equal(x, y) for x, y in ((a.q, b.q), (a.qdot, b.qdot), (a.qddot, b.qddot)))
        _native_verdict = same
    return _native_verdict


def plant_core(requested: str | None = None) -> str:
    """The RK4 core a plant built now runs: ``requested``, else $TARC_HIL_PLANT_CORE, else "c" where
    the extension is built and agrees with the Python substeps (``_native_agrees``), "python"
    otherwise. Asking for "c" where it is not built or does not agree is an error."""
    name = requested if requested is not None else os.environ.get(PLANT_CORE_ENV, "")
    if name not in ("", *PLANT_CORES):
        raise ConfigError(PLANT_CORE_ENV, name, f"must be one of {PLANT_CORES} (or unset: c where built)")
    if name == "python":
        return name
    if _native is None:
        if name == "c":
            raise ConfigError(PLANT_CORE_ENV, name, "the C core plant_emulator._rk4 is not built (no C compiler at "
                              "install?): unset it or use python")
        return "python"
    if not _native_agrees():
        if name == "c":
            raise ConfigError(PLANT_CORE_ENV, name, f"the C core {_native.__file__} does not give the Python "
                              "substeps' results bit for bit (a stale or foreign build): reinstall, or use python")
        return "python"
    return "c"

__all__ = [
    "Arm2",
    "Pioneer3DX",
    "Plant",
    "PlantState",
    "PioneerInertia",
    "PLANT_KINDS",
    "make_plant",
    "plant_core",
    "PLANT_CORE_ENV",
    "nominal_mass_matrix",
    "arm2_mass_matrix",
    "pioneer_mass_matrix",
    "pioneer_inertial_parameters",
]


def _frozen(values: Sequence[float] | Sequence[bool], dtype: type) -> NDArray:
    arr = np.array(values, dtype=dtype)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class PlantState:
    """Ground truth of a plant at one instant (arrays shape n, read-only).

    t_s: plant time, s; q: positions, rad; qdot: rates, rad/s; qddot: accelerations, rad/s²,
    evaluated from the equations of motion at (t_s, q, qdot) with the held torque;
    tau_applied_nm: torque actually applied (after saturation), N·m; saturated: True where the
    actuator is at its limit (|τ_cmd| >= limit: clipped here, or already clipped by the law); pose: (x_m, y_m, phi_rad) of the axle midpoint for the WMR, None for the
    arm; disturbance_nm: d(t_s), N·m.
    """

    t_s: float
    q: FloatArray
    qdot: FloatArray
    qddot: FloatArray
    tau_applied_nm: FloatArray
    saturated: NDArray[np.bool_]
    pose: tuple[float, float, float] | None
    disturbance_nm: FloatArray


class Plant(Protocol):
    """Common shape of an emulated plant (pure dynamics, time moves only through ``advance``)."""

    n: int

    def reset(self, t0_s: float = 0.0, q0: Sequence[float] | None = None, seed: int = 0) -> None: ...

    def advance(self, tau_nm: FloatArray, dt_s: float) -> None: ...

    def measure(self) -> FloatArray: ...

    @property
    def state(self) -> PlantState: ...

    def nominal_mass_matrix(self) -> FloatArray: ...

    def mass_matrix(self, q: Sequence[float] | None = None) -> FloatArray: ...


class _Disturbance:
    """d_i(t) = A Σ_k (1/K) sin(2π f_k t + φ_{i,k}) for n axes; phases seeded."""

    def __init__(self, config: DisturbanceConfig, n: int, seed: int) -> None:
        freqs = [float(f) for f in config.frequencies_hz]
        self.active = config.amplitude_nm > 0.0 and len(freqs) > 0
        rng = np.random.default_rng(seed)
        phases = rng.uniform(0.0, _TWO_PI, size=(n, max(len(freqs), 1)))
        weight = config.amplitude_nm / max(len(freqs), 1)
        # per axis: tuple of (weight·A, 2πf, phase)
        self.terms: list[tuple[tuple[float, float, float], ...]] = [
            tuple((weight, _TWO_PI * f, float(phases[i, k])) for k, f in enumerate(freqs)) for i in range(n)
        ]
        # the terms for the C core: float64 (weight, 2πf, phase) of axis 0, then axis 1; none when inactive
        self.packed = array("d", [v for axis in self.terms for term in axis for v in term]).tobytes() \
            if self.active else b""

    def pair(self, t_s: float) -> tuple[float, float]:
        if not self.active:
            return 0.0, 0.0
        sin = math.sin
        d0 = 0.0
        for a, w, p in self.terms[0]:
            d0 += a * sin(w * t_s + p)
        d1 = 0.0
        for a, w, p in self.terms[1]:
            d1 += a * sin(w * t_s + p)
        return d0, d1


class _TwoAxisPlant:
    """Shared bookkeeping for the n = 2 plants: input checks, saturation, substepping, encoders."""

    n: int = 2
    kind: str = ""

    def __init__(self, friction: FrictionConfig, disturbance: DisturbanceConfig, torque_limit_nm: float,
                 ticks_per_rev: int, substep_s: float, core: str | None = None) -> None:
        self._bv = float(friction.viscous_nms_per_rad)
        self._bc = float(friction.coulomb_nm)
        self._inv_eps = 1.0 / float(friction.smoothing_rad_s)
        self._dist_cfg = disturbance
        self._limit = float(torque_limit_nm)
        self._ticks = int(ticks_per_rev)
        self._rad_per_tick = _TWO_PI / self._ticks
        self._substep = float(substep_s)
        self._t = 0.0
        self._q0 = 0.0
        self._q1 = 0.0
        self._w0 = 0.0
        self._w1 = 0.0
        self._tau0 = 0.0
        self._tau1 = 0.0
        self._sat = (False, False)
        self._dist = _Disturbance(disturbance, 2, 0)
        self.core = plant_core(core)
        """The RK4 core this plant runs: "c" (plant_emulator._rk4) or "python" (module docstring)."""

    # ---- inputs --------------------------------------------------------------------------
    @staticmethod
    def _pair(name: str, value: object, default: tuple[float, float]) -> tuple[float, float]:
        if value is None:
            return default
        if type(value) is np.ndarray and value.shape == (2,) and value.dtype == np.float64:  # the usual input, fast
            a, b = value.tolist()
            if math.isfinite(a) and math.isfinite(b):
                return a, b
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PlantInputError(f"{name}={value!r}: must be 2 finite numbers ({exc})") from None
        if arr.shape != (2,):
            raise PlantInputError(f"{name}={value!r}: must have shape (2,), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise PlantInputError(f"{name}={value!r}: all entries must be finite")
        return float(arr[0]), float(arr[1])

    def _reset_common(self, t0_s: float, q0: Sequence[float] | None, seed: int,
                      qdot0: Sequence[float] | None) -> None:
        if not math.isfinite(float(t0_s)):
            raise PlantInputError(f"t0_s={t0_s!r}: must be finite")
        self._t = float(t0_s)
        self._q0, self._q1 = self._pair("q0", q0, (0.0, 0.0))
        self._w0, self._w1 = self._pair("qdot0", qdot0, (0.0, 0.0))
        self._tau0 = self._tau1 = 0.0
        self._sat = (False, False)
        self._dist = _Disturbance(self._dist_cfg, 2, int(seed))

    def advance(self, tau_nm: FloatArray, dt_s: float) -> None:
        """Hold τ (saturated at ±torque_limit_nm) for dt_s and integrate with RK4 substeps.

        Raises PlantInputError if τ is not 2 finite numbers or dt_s is negative / non-finite.
        dt_s = 0 only latches the new applied torque.
        """
        if tau_nm is None:
            raise PlantInputError("tau_nm=None: must be 2 finite numbers")
        t0, t1 = self._pair("tau_nm", tau_nm, (0.0, 0.0))
        dt = float(dt_s)
        if not (math.isfinite(dt) and dt >= 0.0):
            raise PlantInputError(f"dt_s={dt_s!r}: must be finite and >= 0")
        lim = self._limit
        s0 = abs(t0) >= lim  # at the limit (a law clipping to it exactly) counts as saturated
        s1 = abs(t1) >= lim
        if s0:
            t0 = math.copysign(lim, t0)
        if s1:
            t1 = math.copysign(lim, t1)
        self._tau0, self._tau1 = t0, t1
        self._sat = (s0, s1)
        if dt == 0.0:
            return
        n_sub = max(1, math.ceil(dt / self._substep * (1.0 - 1e-12)))
        h = dt / n_sub
        t_start = self._t
        if self.core == "c":
            self._native_substeps(t_start, h, n_sub, t0, t1)
        else:
            for k in range(n_sub):
                self._rk4_step(t_start + k * h, h, t0, t1)
        self._t = t_start + dt

    def _rk4_step(self, t_s: float, h: float, tau0: float, tau1: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def _native_substeps(self, t_start_s: float, h: float, n_sub: int, tau0: float,
                         tau1: float) -> None:  # pragma: no cover
        """The same ``n_sub`` substeps as ``_rk4_step`` at t_start_s + k·h, in the C core."""
        raise NotImplementedError

    def _accel(self, t_s: float) -> tuple[float, float]:  # pragma: no cover
        raise NotImplementedError

    # ---- outputs -------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Plant time, s."""
        return self._t

    @property
    def rad_per_tick(self) -> float:
        """Encoder resolution 2π/ticks_per_rev, rad."""
        return self._rad_per_tick

    def measure_ticks(self) -> NDArray[np.int64]:
        """Encoder counts floor(q·ticks/2π) (what an ARCOS-like encoder frame carries)."""
        k = self._ticks / _TWO_PI
        return np.array([math.floor(self._q0 * k), math.floor(self._q1 * k)], dtype=np.int64)

    def measure(self) -> FloatArray:
        """Quantised positions floor(q·ticks/2π)·2π/ticks, rad (the encoder reading)."""
        return self.ticks_to_rad(self.measure_ticks())

    def ticks_to_rad(self, ticks: NDArray[np.int64]) -> FloatArray:
        """Encoder counts as positions, rad (``measure`` of counts already read)."""
        return ticks.astype(float) * self._rad_per_tick

    def _pose(self) -> tuple[float, float, float] | None:
        return None

    def truth_lists(self) -> tuple[list[float], list[float], list[float], list[bool], list[float] | None]:
        """(q, q̇, τ applied, saturated, pose) now, as lists: ``state``'s values without the
        accelerations and disturbance it derives (the plant node's truth at every sensing instant)."""
        pose = self._pose()
        return ([float(self._q0), float(self._q1)], [float(self._w0), float(self._w1)],
                [float(self._tau0), float(self._tau1)], [bool(b) for b in self._sat],
                None if pose is None else [float(v) for v in pose])

    @property
    def state(self) -> PlantState:
        a0, a1 = self._accel(self._t)
        d0, d1 = self._dist.pair(self._t)
        return PlantState(
            t_s=self._t,
            q=_frozen((self._q0, self._q1), float),
            qdot=_frozen((self._w0, self._w1), float),
            qddot=_frozen((a0, a1), float),
            tau_applied_nm=_frozen((self._tau0, self._tau1), float),
            saturated=_frozen(self._sat, bool),
            pose=self._pose(),
            disturbance_nm=_frozen((d0, d1), float),
        )

    def disturbance_nm(self, t_s: float) -> FloatArray:
        """d(t_s) with the phases of the current seed, N·m."""
        return np.array(self._dist.pair(float(t_s)))


# ================================================================================================
# Pioneer-3 DX
# ================================================================================================


@dataclass(frozen=True)
class PioneerInertia:
    """Lumped inertial parameters of the WMR (see ``pioneer_inertial_parameters``)."""

    m_kg: float  # total mass m = m_c' + 2 m_w
    body_mass_kg: float  # m_c' = m_c + m_p (body with payload)
    com_offset_m: float  # d' (body+payload CoM ahead of the axle midpoint)
    body_inertia_kgm2: float  # I_c' about the body+payload CoM
    yaw_inertia_kgm2: float  # I = I_c' + m_c' d'² + 2 m_w L² + 2 I_m (about the axle midpoint)
    wheel_spin_inertia_kgm2: float  # I_w = m_w R²/2
    wheel_diam_inertia_kgm2: float  # I_m = m_w R²/4


def pioneer_inertial_parameters(config: Pioneer3DXConfig, with_payload: bool = True) -> PioneerInertia:
    """Lumped parameters; the payload (mass m_p, disc radius r_p, at d_p ahead of the axle) gives

    m_c' = m_c + m_p,  d' = (m_c d + m_p d_p)/m_c',
    I_c' = I_c + m_c (d − d')² + ½ m_p r_p² + m_p (d_p − d')²   (parallel-axis theorem),
    so I_c' + m_c' d'² = I_c + m_c d² + ½ m_p r_p² + m_p d_p².
    """
    R = config.wheel_radius_m
    L = config.half_track_m
    mc = config.body_mass_kg
    mw = config.wheel_mass_kg
    d = config.com_offset_m
    Ic = config.body_inertia_kgm2
    mp = config.payload_kg if with_payload else 0.0
    dp = config.payload_offset_m
    rp = config.payload_radius_m
    mc2 = mc + mp
    d2 = (mc * d + mp * dp) / mc2
    Ic2 = Ic + mc * (d - d2) ** 2 + 0.5 * mp * rp**2 + mp * (dp - d2) ** 2
    Iw = 0.5 * mw * R**2
    Im = 0.25 * mw * R**2
    I_yaw = Ic2 + mc2 * d2**2 + 2.0 * mw * L**2 + 2.0 * Im
    return PioneerInertia(
        m_kg=mc2 + 2.0 * mw,
        body_mass_kg=mc2,
        com_offset_m=d2,
        body_inertia_kgm2=Ic2,
        yaw_inertia_kgm2=I_yaw,
        wheel_spin_inertia_kgm2=Iw,
        wheel_diam_inertia_kgm2=Im,
    )


def pioneer_mass_matrix(config: Pioneer3DXConfig, with_payload: bool = True) -> FloatArray:
    """M = [[I_w + R²(mL² + I)/(4L²), R²(mL² − I)/(4L²)], [same, I_w + R²(mL² + I)/(4L²)]] (constant)."""
    p = pioneer_inertial_parameters(config, with_payload)
    R = config.wheel_radius_m
    L = config.half_track_m
    k = R**2 / (4.0 * L**2)
    m11 = p.wheel_spin_inertia_kgm2 + k * (p.m_kg * L**2 + p.yaw_inertia_kgm2)
    m12 = k * (p.m_kg * L**2 - p.yaw_inertia_kgm2)
    return np.array([[m11, m12], [m12, m11]])


class Pioneer3DX(_TwoAxisPlant):
    """Pioneer-3 DX differential-drive robot in wheel coordinates q = [θ_R, θ_L] (DESIGN §6).

    Equations (Fierro-Lewis form with the CoM a distance d ahead of the axle):

        M q̈ + V(q̇) q̇ + F(q̇) + d(t) = τ,
        m = m_c + 2 m_w,  I = I_c + m_c d² + 2 m_w L² + 2 I_m,
        M₁₁ = M₂₂ = I_w + R²(mL² + I)/(4L²),  M₁₂ = M₂₁ = R²(mL² − I)/(4L²)  (constant),
        V = [[0, (R²/2L) m_c d φ̇], [−(R²/2L) m_c d φ̇, 0]],  φ̇ = R(θ̇_R − θ̇_L)/(2L),

    V is skew-symmetric, so q̇ᵀVq̇ = 0: with F = d = τ = 0 the kinetic energy ½ q̇ᵀMq̇ is
    conserved. Pose of the axle midpoint, integrated in the same RK4 state
    [θ_R, θ_L, θ̇_R, θ̇_L, x, y, φ]:

        ẋ = v cos φ,  ẏ = v sin φ,  φ̇ = ω,  v = R(θ̇_R + θ̇_L)/2,  ω = R(θ̇_R − θ̇_L)/(2L).

    Payload (mass m_p, a disc of radius r_p centred d_p ahead of the axle; unknown to the
    controller): m_c → m_c + m_p, m_c d → m_c d + m_p d_p, and I_c + m_c d² → I_c + m_c d² +
    ½ m_p r_p² + m_p d_p² (see ``pioneer_inertial_parameters``).

    Parameters (``Pioneer3DXConfig``) and sources:
      R = wheel_radius_m 0.0975 m and 2L = 0.33 m axle track: Webots P3-DX proto (DESIGN §6;
        p2os URDF has R = 0.09 m, ARIA's effective track is 0.357 m);
      m_c + 2 m_w = 9 kg total: Webots docs; the 8 kg body + 2 × 0.5 kg wheel split is OURS;
      I_c = 0.231 kg·m²: OURS, a uniform 8 kg, 0.45 × 0.38 m box;
      d = 0.05 m CoM offset: OURS (assumed);
      I_w = m_w R²/2 (wheel as a uniform disc about its axle) and I_m = m_w R²/4 (the same disc
        about a diameter): OURS, standard thin-disc formulas;
      ticks_per_rev = 500 × 38.3 = 19150: Pioneer docs (500-tick motor encoder, 38.3:1 gear);
      friction, disturbance, torque_limit_nm = 6 N·m: OURS (the real firmware takes velocities
        only, DESIGN §6).
    """

    kind = "pioneer3dx"

    def __init__(self, config: Pioneer3DXConfig, *, core: str | None = None) -> None:
        if not isinstance(config, Pioneer3DXConfig):
            raise ConfigError("config", type(config).__name__, "Pioneer3DX needs a Pioneer3DXConfig")
        super().__init__(config.friction, config.disturbance, config.torque_limit_nm, config.ticks_per_rev,
                         config.substep_s, core)
        self.config = config
        R = config.wheel_radius_m
        L = config.half_track_m
        self._M = pioneer_mass_matrix(config, with_payload=True)
        self._M_nominal = pioneer_mass_matrix(config, with_payload=False)
        Minv = np.linalg.inv(self._M)
        self._mi11 = float(Minv[0, 0])
        self._mi12 = float(Minv[0, 1])
        self._mi22 = float(Minv[1, 1])
        p = pioneer_inertial_parameters(config, with_payload=True)
        self._cV = R**2 / (2.0 * L) * p.body_mass_kg * p.com_offset_m  # (R²/2L) m_c d
        self._kphi = R / (2.0 * L)
        self._kv = R / 2.0
        self._core_params = struct.pack("9d", self._mi11, self._mi12, self._mi22, self._cV, self._kphi, self._kv,
                                        self._bv, self._bc, self._inv_eps)
        self._x = 0.0
        self._y = 0.0
        self._phi = 0.0
        self.reset()

    def reset(self, t0_s: float = 0.0, q0: Sequence[float] | None = None, seed: int = 0, *,
              qdot0: Sequence[float] | None = None,
              pose0: tuple[float, float, float] | None = None) -> None:
        """Rest (or qdot0) at wheel angles q0 (default 0) and pose0 = (x_m, y_m, phi_rad) (default 0)."""
        self._reset_common(t0_s, q0, seed, qdot0)
        if pose0 is None:
            self._x = self._y = self._phi = 0.0
        else:
            vals = tuple(float(v) for v in pose0)
            if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
                raise PlantInputError(f"pose0={pose0!r}: must be 3 finite numbers (x_m, y_m, phi_rad)")
            self._x, self._y, self._phi = vals

    def nominal_mass_matrix(self) -> FloatArray:
        """M from the config without payload (what a controller may know as M̂), kg·m²."""
        return self._M_nominal.copy()

    def mass_matrix(self, q: Sequence[float] | None = None) -> FloatArray:
        """True M (with payload); constant in wheel coordinates, q is ignored."""
        return self._M.copy()

    def kinetic_energy_j(self) -> float:
        """½ q̇ᵀ M q̇, J."""
        w = np.array([self._w0, self._w1])
        return 0.5 * float(w @ self._M @ w)

    def energy_j(self) -> float:
        """Total mechanical energy (kinetic only on flat ground), J."""
        return self.kinetic_energy_j()

    def _pose(self) -> tuple[float, float, float]:
        return (self._x, self._y, self._phi)

    def _acc(self, wR: float, wL: float, tR: float, tL: float, dR: float, dL: float) -> tuple[float, float]:
        phid = self._kphi * (wR - wL)
        cphi = self._cV * phid
        bv = self._bv
        bc = self._bc
        ie = self._inv_eps
        tanh = math.tanh
        rR = tR - cphi * wL - bv * wR - bc * tanh(wR * ie) - dR
        rL = tL + cphi * wR - bv * wL - bc * tanh(wL * ie) - dL
        return self._mi11 * rR + self._mi12 * rL, self._mi12 * rR + self._mi22 * rL

    def _accel(self, t_s: float) -> tuple[float, float]:
        dR, dL = self._dist.pair(t_s)
        return self._acc(self._w0, self._w1, self._tau0, self._tau1, dR, dL)

    def _native_substeps(self, t_start_s: float, h: float, n_sub: int, tR: float, tL: float) -> None:
        (self._q0, self._q1, self._w0, self._w1, self._x, self._y, self._phi) = _native.pioneer_advance(
            self._core_params, self._dist.packed, self._q0, self._q1, self._w0, self._w1, self._x, self._y,
            self._phi, tR, tL, t_start_s, h, n_sub)

    def _rk4_step(self, t_s: float, h: float, tR: float, tL: float) -> None:
        acc = self._acc
        dist = self._dist.pair
        kphi = self._kphi
        kv = self._kv
        cos = math.cos
        sin = math.sin
        hh = 0.5 * h
        wR, wL, phi = self._w0, self._w1, self._phi
        d0R, d0L = dist(t_s)
        dmR, dmL = dist(t_s + hh)
        d1R, d1L = dist(t_s + h)
        # stage 1
        a1R, a1L = acc(wR, wL, tR, tL, d0R, d0L)
        p1 = kphi * (wR - wL)
        v1 = kv * (wR + wL)
        x1 = v1 * cos(phi)
        y1 = v1 * sin(phi)
        # stage 2
        w2R = wR + hh * a1R
        w2L = wL + hh * a1L
        f2 = phi + hh * p1
        a2R, a2L = acc(w2R, w2L, tR, tL, dmR, dmL)
        p2 = kphi * (w2R - w2L)
        v2 = kv * (w2R + w2L)
        x2 = v2 * cos(f2)
        y2 = v2 * sin(f2)
        # stage 3
        w3R = wR + hh * a2R
        w3L = wL + hh * a2L
        f3 = phi + hh * p2
        a3R, a3L = acc(w3R, w3L, tR, tL, dmR, dmL)
        p3 = kphi * (w3R - w3L)
        v3 = kv * (w3R + w3L)
        x3 = v3 * cos(f3)
        y3 = v3 * sin(f3)
        # stage 4
        w4R = wR + h * a3R
        w4L = wL + h * a3L
        f4 = phi + h * p3
        a4R, a4L = acc(w4R, w4L, tR, tL, d1R, d1L)
        p4 = kphi * (w4R - w4L)
        v4 = kv * (w4R + w4L)
        x4 = v4 * cos(f4)
        y4 = v4 * sin(f4)
        h6 = h / 6.0
        self._q0 += h6 * (wR + 2.0 * (w2R + w3R) + w4R)
        self._q1 += h6 * (wL + 2.0 * (w2L + w3L) + w4L)
        self._w0 = wR + h6 * (a1R + 2.0 * (a2R + a3R) + a4R)
        self._w1 = wL + h6 * (a1L + 2.0 * (a2L + a3L) + a4L)
        self._x += h6 * (x1 + 2.0 * (x2 + x3) + x4)
        self._y += h6 * (y1 + 2.0 * (y2 + y3) + y4)
        self._phi = phi + h6 * (p1 + 2.0 * (p2 + p3) + p4)


# ================================================================================================
# 2-link arm
# ================================================================================================


class Arm2(_TwoAxisPlant):
    """Planar 2-link arm in a vertical plane (Spong, Hutchinson & Vidyasagar, ch. 7 form).

    q = [q₁, q₂]: q₁ from the horizontal, q₂ relative to link 1. Each link i is a point mass m_i
    at its distal end plus an inertia I_i about that point (``Arm2Config``); the payload m_p is a
    point mass at the tip, so with m₂' = m₂ + m_p, l₁, l₂:

        M₁₁ = I₁ + I₂ + m₁l₁² + m₂'(l₁² + l₂² + 2l₁l₂ cos q₂)
        M₁₂ = M₂₁ = I₂ + m₂'(l₂² + l₁l₂ cos q₂),   M₂₂ = I₂ + m₂'l₂²
        C(q, q̇)q̇ = [−h(2q̇₁q̇₂ + q̇₂²), h q̇₁²],   h = m₂' l₁ l₂ sin q₂
        g(q) = [(m₁ + m₂') g₀ l₁ cos q₁ + m₂' g₀ l₂ cos(q₁+q₂), m₂' g₀ l₂ cos(q₁+q₂)]
        M q̈ + C q̇ + g + F(q̇) + d(t) = τ;  potential U = (m₁+m₂')g₀l₁ sin q₁ + m₂'g₀l₂ sin(q₁+q₂).

    All arm parameters are OURS (a generic lab arm), not from a datasheet. Pose is None.
    """

    kind = "arm2"

    def __init__(self, config: Arm2Config, *, core: str | None = None) -> None:
        if not isinstance(config, Arm2Config):
            raise ConfigError("config", type(config).__name__, "Arm2 needs an Arm2Config")
        super().__init__(config.friction, config.disturbance, config.torque_limit_nm, config.ticks_per_rev,
                         config.substep_s, core)
        self.config = config
        self._set_params(with_payload=True)
        self.reset()

    def _set_params(self, with_payload: bool) -> None:
        c = self.config
        l1, l2 = (float(v) for v in c.link_lengths_m)
        m1, m2 = (float(v) for v in c.link_masses_kg)
        i1, i2 = (float(v) for v in c.link_inertias_kgm2)
        m2p = m2 + (c.payload_kg if with_payload else 0.0)
        # M11 = a + 2b cos q2, M12 = c + b cos q2, M22 = c
        self._a = i1 + i2 + m1 * l1**2 + m2p * (l1**2 + l2**2)
        self._b = m2p * l1 * l2
        self._c = i2 + m2p * l2**2
        self._g1 = (m1 + m2p) * c.gravity_mps2 * l1
        self._g2 = m2p * c.gravity_mps2 * l2
        self._core_params = struct.pack("8d", self._a, self._b, self._c, self._g1, self._g2, self._bv, self._bc,
                                        self._inv_eps)

    def reset(self, t0_s: float = 0.0, q0: Sequence[float] | None = None, seed: int = 0, *,
              qdot0: Sequence[float] | None = None) -> None:
        """Rest (or qdot0) at joint angles q0 (default 0, i.e. arm stretched horizontally)."""
        self._reset_common(t0_s, q0, seed, qdot0)

    def _mass(self, q2: float, a: float, b: float, c: float) -> FloatArray:
        cb = b * math.cos(q2)
        return np.array([[a + 2.0 * cb, c + cb], [c + cb, c]])

    def mass_matrix(self, q: Sequence[float] | None = None) -> FloatArray:
        """True M(q) (with payload), kg·m²; q defaults to the current state."""
        q2 = self._q1 if q is None else float(np.asarray(q, dtype=float)[1])
        return self._mass(q2, self._a, self._b, self._c)

    def nominal_mass_matrix(self) -> FloatArray:
        """M(q = 0) without payload (what a controller may know as M̂), kg·m²."""
        return arm2_mass_matrix(self.config, 0.0, with_payload=False)

    def potential_energy_j(self) -> float:
        """U(q) = (m₁+m₂')g₀l₁ sin q₁ + m₂'g₀l₂ sin(q₁+q₂), J."""
        return self._g1 * math.sin(self._q0) + self._g2 * math.sin(self._q0 + self._q1)

    def kinetic_energy_j(self) -> float:
        """½ q̇ᵀ M(q) q̇, J."""
        w = np.array([self._w0, self._w1])
        return 0.5 * float(w @ self.mass_matrix() @ w)

    def energy_j(self) -> float:
        """Kinetic plus potential energy, J."""
        return self.kinetic_energy_j() + self.potential_energy_j()

    def _acc(self, q1: float, q2: float, w1: float, w2: float, t1: float, t2: float,
             d1: float, d2: float) -> tuple[float, float]:
        c2 = math.cos(q2)
        s2 = math.sin(q2)
        b = self._b
        bc2 = b * c2
        m11 = self._a + 2.0 * bc2
        m12 = self._c + bc2
        m22 = self._c
        hs = b * s2
        c12 = math.cos(q1 + q2)
        g2 = self._g2 * c12
        g1 = self._g1 * math.cos(q1) + g2
        bv = self._bv
        bc = self._bc
        ie = self._inv_eps
        tanh = math.tanh
        r1 = t1 + hs * (2.0 * w1 * w2 + w2 * w2) - g1 - bv * w1 - bc * tanh(w1 * ie) - d1
        r2 = t2 - hs * w1 * w1 - g2 - bv * w2 - bc * tanh(w2 * ie) - d2
        inv_det = 1.0 / (m11 * m22 - m12 * m12)
        return (m22 * r1 - m12 * r2) * inv_det, (m11 * r2 - m12 * r1) * inv_det

    def _accel(self, t_s: float) -> tuple[float, float]:
        d1, d2 = self._dist.pair(t_s)
        return self._acc(self._q0, self._q1, self._w0, self._w1, self._tau0, self._tau1, d1, d2)

    def _native_substeps(self, t_start_s: float, h: float, n_sub: int, t1: float, t2: float) -> None:
        self._q0, self._q1, self._w0, self._w1 = _native.arm2_advance(
            self._core_params, self._dist.packed, self._q0, self._q1, self._w0, self._w1, t1, t2, t_start_s, h, n_sub)

    def _rk4_step(self, t_s: float, h: float, t1: float, t2: float) -> None:
        acc = self._acc
        dist = self._dist.pair
        hh = 0.5 * h
        q1, q2, w1, w2 = self._q0, self._q1, self._w0, self._w1
        d01, d02 = dist(t_s)
        dm1, dm2 = dist(t_s + hh)
        d11, d12 = dist(t_s + h)
        a11, a12 = acc(q1, q2, w1, w2, t1, t2, d01, d02)
        q21 = q1 + hh * w1
        q22 = q2 + hh * w2
        w21 = w1 + hh * a11
        w22 = w2 + hh * a12
        a21, a22 = acc(q21, q22, w21, w22, t1, t2, dm1, dm2)
        q31 = q1 + hh * w21
        q32 = q2 + hh * w22
        w31 = w1 + hh * a21
        w32 = w2 + hh * a22
        a31, a32 = acc(q31, q32, w31, w32, t1, t2, dm1, dm2)
        q41 = q1 + h * w31
        q42 = q2 + h * w32
        w41 = w1 + h * a31
        w42 = w2 + h * a32
        a41, a42 = acc(q41, q42, w41, w42, t1, t2, d11, d12)
        h6 = h / 6.0
        self._q0 = q1 + h6 * (w1 + 2.0 * (w21 + w31) + w41)
        self._q1 = q2 + h6 * (w2 + 2.0 * (w22 + w32) + w42)
        self._w0 = w1 + h6 * (a11 + 2.0 * (a21 + a31) + a41)
        self._w1 = w2 + h6 * (a12 + 2.0 * (a22 + a32) + a42)


PLANT_KINDS = ("pioneer3dx", "arm2")


def arm2_mass_matrix(config: Arm2Config, q2_rad: float, with_payload: bool = True) -> FloatArray:
    """M(q) of the arm at elbow angle q₂ (it does not depend on q₁), with or without the payload."""
    l1, l2 = (float(v) for v in config.link_lengths_m)
    m1, m2 = (float(v) for v in config.link_masses_kg)
    i1, i2 = (float(v) for v in config.link_inertias_kgm2)
    m2p = m2 + (config.payload_kg if with_payload else 0.0)
    a = i1 + i2 + m1 * l1**2 + m2p * (l1**2 + l2**2)
    b = m2p * l1 * l2
    c = i2 + m2p * l2**2
    cb = b * math.cos(q2_rad)
    return np.array([[a + 2.0 * cb, c + cb], [c + cb, c]])


def nominal_mass_matrix(kind: str, config: Pioneer3DXConfig | Arm2Config) -> FloatArray:
    """The inertia a controller may know as M̂: the plant's own without payload (the payload is
    unknown); constant for the Pioneer, M(q = 0) for the arm. No plant object is built."""
    if kind == "pioneer3dx" and isinstance(config, Pioneer3DXConfig):
        return pioneer_mass_matrix(config, with_payload=False)
    if kind == "arm2" and isinstance(config, Arm2Config):
        return arm2_mass_matrix(config, 0.0, with_payload=False)
    raise ConfigError("plant.kind", kind, f"must be one of {PLANT_KINDS} with its own config")


def make_plant(kind: str, config: Pioneer3DXConfig | Arm2Config) -> Pioneer3DX | Arm2:
    """Build a plant by name: "pioneer3dx" (Pioneer3DXConfig) or "arm2" (Arm2Config)."""
    if kind == "pioneer3dx":
        return Pioneer3DX(config)  # type: ignore[arg-type]
    if kind == "arm2":
        return Arm2(config)  # type: ignore[arg-type]
    raise ConfigError("plant.kind", kind, f"must be one of {PLANT_KINDS}")
