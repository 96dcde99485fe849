"""Control laws of Roy & Kar Section II on a trivial double integrator q̈ = M⁻¹(τ − d)."""

from __future__ import annotations

from typing import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller import (
    Asmc,
    AsmcConfig,
    EstimatorParams,
    Ftdc,
    FtdcConfig,
    LAW_CLASSES,
    RefSample,
    Tarc,
    TarcConfig,
    Tdc,
    TdcConfig,
    make_law,
)
from controller.errors import ConfigError, EstimationError
from controller.matrices import error_system_matrix, require_hurwitz

M_PLANT = np.diag([1.5, 0.8])
H_S = 0.01


def sine_ref(t: float) -> RefSample:
    return RefSample(
        q=np.array([np.sin(t), 0.5 * np.cos(t)]),
        qd=np.array([np.cos(t), -0.5 * np.sin(t)]),
        qdd=np.array([-np.sin(t), -0.5 * np.cos(t)]),
    )


def zero_ref(n: int = 2) -> Callable[[float], RefSample]:
    z = np.zeros(n)
    return lambda t: RefSample(q=z, qd=z, qdd=z)


def simulate(
    law, m: np.ndarray = M_PLANT, d: np.ndarray | None = None, t_end_s: float = 6.0, h_s: float = H_S,
    ref: Callable[[float], RefSample] = sine_ref, q0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold torque, RK4 on each interval; returns (|e| after each step, torques)."""
    n = m.shape[0]
    d = np.zeros(n) if d is None else d
    minv = np.linalg.inv(m)
    x = np.array([0.3, -0.2] + [0.1] * (n - 2)) if q0 is None else q0.copy()
    v = np.zeros(n)
    errs, taus = [], []
    for k in range(int(round(t_end_s / h_s))):
        t = k * h_s
        tau = law.step(t, x.copy(), ref(t))
        taus.append(tau)
        acc = minv @ (tau - d)  # constant over the interval: RK4 on (x, v)
        k1x, k1v = v, acc
        k2x, k2v = v + 0.5 * h_s * k1v, acc
        k3x, k3v = v + 0.5 * h_s * k2v, acc
        k4x, k4v = v + h_s * k3v, acc
        x = x + h_s / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v = v + h_s / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        errs.append(float(np.linalg.norm(x - ref(t + h_s).q)))
    return np.array(errs), np.array(taus)


# M̂ = M for every law: with q̈̂ estimated at the current sample (see Ftdc's docstring) the
# time-delay estimate of F-TDC/TARC is as well-behaved as TDC's.
M_HAT_FTDC = [1.5, 0.8]
EST = EstimatorParams(lam=2, window_s=0.02)
# The unit tests' own ASMC/TARC settings for the unit-inertia double integrator (the scenario
# defaults, Λ_s = 40, c̄ = 50, ε = 1 and Q = 100, are tuned for the Pioneer).
ASMC_UNIT = {"lambda_s": 2.5, "c_bar": 5.0, "epsilon": 0.05}


def nominal_laws() -> list:
    return [
        Tdc(TdcConfig(h_s=H_S, m_hat=[1.5, 0.8])),
        Ftdc(FtdcConfig(h_s=H_S, m_hat=M_HAT_FTDC, estimator=EST)),
        Tarc(TarcConfig(h_s=H_S, m_hat=M_HAT_FTDC, estimator=EST, q_lyap=1.0)),
        Asmc(AsmcConfig(h_s=H_S, m_hat=[1.5, 0.8], threshold="fixed", **ASMC_UNIT)),
        Asmc(AsmcConfig(h_s=H_S, m_hat=[1.5, 0.8], threshold="sampling", derivative="algebraic", estimator=EST,
                        **ASMC_UNIT)),
    ]


@pytest.mark.parametrize("law", nominal_laws(), ids=lambda law: law.name)
def test_each_law_converges_nominally(law) -> None:
    errs, _ = simulate(law)
    assert errs[0] > 0.1
    assert errs[-100:].max() < 2e-2
    tel = law.telemetry
    assert tel.tau_nm.shape == (2,) and tel.e.shape == (2,)


@pytest.mark.parametrize("window_s", [0.02, 0.03])
@pytest.mark.parametrize("cls,cfg_cls", [(Ftdc, FtdcConfig), (Tarc, TarcConfig)], ids=["ftdc", "tarc"])
def test_lemma1_laws_converge_with_exact_inertia_and_longer_windows(cls, cfg_cls, window_s) -> None:
    """Regression: with the previous sample's q̈̂ in N̂ these diverged (‖e‖ ~ 1e26) at M̂ = M."""
    law = cls(cfg_cls(h_s=H_S, m_hat=[1.5, 0.8], estimator=EstimatorParams(lam=2, window_s=window_s)))
    errs, _ = simulate(law)
    assert errs[-100:].max() < 2e-2


def test_laws_generic_dimension_three() -> None:
    m = np.diag([1.0, 2.0, 0.5])
    for law in (
        Tdc(TdcConfig(n=3, h_s=H_S, m_hat=[1.0, 2.0, 0.5])),
        Tarc(TarcConfig(n=3, h_s=H_S, m_hat=[0.5, 1.0, 0.25], estimator=EST, q_lyap=1.0)),
    ):
        errs, _ = simulate(law, m=m, ref=zero_ref(3))
        assert errs[-100:].max() < 1e-2


def test_tdc_cancels_constant_unknown_disturbance() -> None:
    d = np.array([2.0, -1.0])
    law = Tdc(TdcConfig(h_s=H_S, m_hat=[1.5, 0.8]))
    errs, _ = simulate(law, d=d, t_end_s=8.0)
    tel = law.telemetry
    n_hat = np.array([tel.extra["n_hat_0"], tel.extra["n_hat_1"]])
    np.testing.assert_allclose(n_hat, d, atol=2e-2)  # N̂ = τ_h − M̂ q̈_h → d
    assert errs[-100:].max() < 5e-3
    # PD + feed-forward alone (N̂ = 0) would settle at the offset K1⁻¹ M̂⁻¹ d; TDC removes it
    offset_pd = float(np.linalg.norm(np.linalg.solve(25.0 * np.diag([1.5, 0.8]), d)))
    assert errs[-100:].max() < 0.1 * offset_pd


def test_law_rejects_non_increasing_time_and_bad_q() -> None:
    law = Tdc(TdcConfig())
    r = zero_ref()(0.0)
    law.step(0.0, np.zeros(2), r)
    with pytest.raises(EstimationError, match=r"t_s=0.0.*strictly increasing"):
        law.step(0.0, np.zeros(2), r)
    with pytest.raises(EstimationError, match=r"q_measured=\[nan, 0.0\].*finite"):
        law.step(0.01, np.array([np.nan, 0.0]), r)


# ------------------------------------------------------------------ TARC adaptation
def _tarc_synthetic(law: Tarc, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Drive TARC with measurements: growing error for 1 s, then decaying. Returns (dt, ‖s‖, ĉ)."""
    r = zero_ref()
    out = []
    t = 0.0
    t_prev = None
    while t < 3.5:
        g = 0.05 + 0.4 * t**2 if t < 1.0 else 0.45 * np.exp(-1.5 * (t - 1.0))
        law.step(t, np.array([g, -0.5 * g]), r(t))
        tel = law.telemetry
        out.append((0.0 if t_prev is None else t - t_prev, float(np.linalg.norm(tel.s)), float(tel.c_hat)))
        t_prev = t
        t += H_S * (1.0 + rng.uniform(-0.3, 0.3))
    return out


def test_tarc_c_hat_follows_atrc_law() -> None:
    cfg = TarcConfig(h_s=H_S, estimator=EST, gamma=0.01, c_hat0=0.05, q_lyap=100.0)
    law = Tarc(cfg)
    seq = _tarc_synthetic(law, np.random.default_rng(3))
    gamma = cfg.gamma
    rises = falls = 0
    for (_, ns_prev, c_prev), (dt, ns, c) in zip(seq, seq[1:]):
        assert c >= gamma  # projection: never below γ
        if c_prev > gamma:
            if ns > ns_prev:  # f = ‖s‖ − ‖s_h‖ > 0: ċ = +‖s‖ (forward Euler over the actual dt)
                assert c == pytest.approx(c_prev + dt * ns, rel=1e-12)
                rises += 1
            else:  # f <= 0: ċ = −‖s‖, then clamp at γ
                assert c == pytest.approx(max(c_prev - dt * ns, gamma), rel=1e-12)
                falls += 1
        else:  # ĉ <= γ: ċ = γ
            assert c == pytest.approx(c_prev + dt * gamma, rel=1e-12)
    assert rises > 50 and falls > 50
    t_break = next(i for i, _ in enumerate(seq) if sum(s[0] for s in seq[: i + 1]) >= 1.0)
    assert seq[t_break - 5][2] > seq[10][2]  # ĉ rose while ‖s‖ grew
    assert seq[-1][2] < seq[t_break][2]  # and fell while it shrank


def test_tarc_c_hat_floor_projection() -> None:
    """While ‖s‖ shrinks ĉ falls to γ and then stays within one γ·dt step of it (clamp + ċ = γ)."""
    gamma = 0.01
    law = Tarc(TarcConfig(h_s=H_S, estimator=EST, gamma=gamma, c_hat0=0.05, q_lyap=100.0))
    r = zero_ref()
    c = []
    for k in range(300):
        t = k * H_S
        g = 0.45 * np.exp(-2.0 * t)
        law.step(t, np.array([g, -0.5 * g]), r(t))
        c.append(float(law.telemetry.c_hat))
    assert min(c) == gamma
    first = c.index(gamma)
    assert first < 100
    assert all(gamma <= x <= gamma * (1 + 1.01 * H_S) for x in c[first:])


def test_tarc_custom_f_is_used() -> None:
    calls: list[tuple[np.ndarray, np.ndarray]] = []

    def always_grow(s: np.ndarray, s_h: np.ndarray) -> float:
        calls.append((s.copy(), s_h.copy()))
        return 1.0

    law = Tarc(TarcConfig(h_s=H_S, estimator=EST, c_hat0=0.2, q_lyap=1.0), f=always_grow)
    seq = _tarc_synthetic(law, np.random.default_rng(4))
    assert len(calls) == len(seq) - 1
    for (s_a, _), (_, s_h_b) in zip(calls, calls[1:]):
        np.testing.assert_array_equal(s_h_b, s_a)  # s_h is s of the previous sample
    c = [x[2] for x in seq]
    assert all(b > a for a, b in zip(c, c[1:]))  # ĉ only rises with f > 0 everywhere


def test_tarc_delta_u_boundary_layer() -> None:
    cfg = TarcConfig(h_s=H_S, estimator=EST, alpha=2.0, epsilon=0.05, c_hat0=0.3, q_lyap=100.0)
    law = Tarc(cfg)
    law.step(0.0, np.array([1.0, 0.0]), zero_ref()(0.0))
    tel = law.telemetry
    ns = np.linalg.norm(tel.s)
    assert ns >= cfg.epsilon
    np.testing.assert_allclose(tel.du, -cfg.alpha * tel.c_hat * tel.s / ns)
    law.reset()
    law.step(0.0, np.array([1e-3, 0.0]), zero_ref()(0.0))
    tel = law.telemetry
    assert np.linalg.norm(tel.s) < cfg.epsilon
    np.testing.assert_allclose(tel.du, -cfg.alpha * tel.c_hat * tel.s / cfg.epsilon)


# ------------------------------------------------------------------ limits and reset
ALL_CONFIGS = [
    TdcConfig(h_s=H_S, torque_limit_nm=0.5),
    FtdcConfig(h_s=H_S, estimator=EST, torque_limit_nm=0.5),
    TarcConfig(h_s=H_S, estimator=EST, torque_limit_nm=0.5, q_lyap=1.0),
    AsmcConfig(h_s=H_S, torque_limit_nm=0.5, **ASMC_UNIT),
]


@pytest.mark.parametrize("cfg", ALL_CONFIGS, ids=lambda c: c.kind)
def test_torque_limit_respected_and_applied_torque_kept(cfg) -> None:
    law = make_law(cfg)
    _, taus = simulate(law, t_end_s=1.0, q0=np.array([3.0, -3.0]))
    assert np.abs(taus).max() <= 0.5 + 1e-15
    assert np.abs(taus).max() == pytest.approx(0.5)  # the limit was active
    np.testing.assert_array_equal(law.telemetry.tau_nm, taus[-1])


def test_tdc_time_delayed_estimate_uses_clipped_torque() -> None:
    law = Tdc(TdcConfig(h_s=H_S, m_hat=1.0, torque_limit_nm=0.5))
    r = zero_ref()(0.0)
    qs = [np.array([1.0, -1.0]), np.array([1.01, -1.0]), np.array([1.03, -0.99])]
    taus = [law.step(k * H_S, q, r) for k, q in enumerate(qs)]
    qdd_h = (qs[2] - 2 * qs[1] + qs[0]) / H_S**2
    tel = law.telemetry
    n_hat = np.array([tel.extra["n_hat_0"], tel.extra["n_hat_1"]])
    np.testing.assert_allclose(n_hat, taus[1] - qdd_h, rtol=1e-9)
    assert np.all(np.abs(taus[1]) <= 0.5)


@pytest.mark.parametrize("kind", sorted(LAW_CLASSES))
def test_reset_restores_initial_state(kind: str) -> None:
    cfg = {c.kind: c for c in ALL_CONFIGS}[kind]
    law = make_law(cfg)
    _, taus_a = simulate(law, t_end_s=1.0)
    c_a = law.telemetry.c_hat
    law.reset()
    _, taus_b = simulate(law, t_end_s=1.0)
    np.testing.assert_array_equal(taus_a, taus_b)
    assert law.telemetry.c_hat == c_a
    fresh = make_law(cfg)
    _, taus_c = simulate(fresh, t_end_s=1.0)
    np.testing.assert_array_equal(taus_a, taus_c)


# ------------------------------------------------------------------ ASMC adaptation
@pytest.mark.parametrize("threshold", ["fixed", "sampling"])
def test_asmc_adapts_as_eq_asmc(threshold: str) -> None:
    cfg = AsmcConfig(h_s=H_S, threshold=threshold, rho=0.05, c_bar=5.0, gamma=0.01, c_hat0=0.5, lambda_s=2.0)
    law = Asmc(cfg)
    r = zero_ref()
    rng = np.random.default_rng(11)
    t, seq = 0.0, []
    while t < 2.0:
        g = 0.3 * np.exp(-3.0 * t) * (1.0 + 0.2 * np.sin(9.0 * t))
        law.step(t, np.array([g, 0.5 * g]), r(t))
        tel = law.telemetry
        seq.append((t, float(np.linalg.norm(tel.s)), float(tel.c_hat)))
        t += H_S * (1.0 + rng.uniform(-0.3, 0.3))
    ups = downs = 0
    for (t0, _, c0), (t1, ns, c1) in zip(seq, seq[1:]):
        dt = t1 - t0
        assert c1 >= cfg.gamma
        if c0 > cfg.gamma:
            rho = cfg.rho if threshold == "fixed" else 4.0 * c0 * cfg.h_s
            expected = max(c0 + dt * cfg.c_bar * ns * np.sign(ns - rho), cfg.gamma)
            assert c1 == pytest.approx(expected, rel=1e-12)
            ups += ns > rho
            downs += ns < rho
        else:
            assert c1 == pytest.approx(c0 + dt * cfg.gamma, rel=1e-12)
    assert ups > 0 and downs > 0


def test_asmc_sliding_surface_and_input() -> None:
    cfg = AsmcConfig(h_s=H_S, lambda_s=2.0, m_hat=[1.5, 0.8], c_hat0=0.4, epsilon=0.05, c_bar=5.0)
    law = Asmc(cfg)
    ref = sine_ref
    law.step(0.0, np.array([0.1, 0.2]), ref(0.0))
    tau = law.step(H_S, np.array([0.12, 0.19]), ref(H_S))
    tel = law.telemetry
    e = np.array([0.12, 0.19]) - ref(H_S).q
    edot = np.array([2.0, -1.0]) - ref(H_S).qd
    np.testing.assert_allclose(tel.s, edot + 2.0 * e)
    ns = np.linalg.norm(tel.s)
    du = -tel.c_hat * tel.s / max(ns, 0.05)
    np.testing.assert_allclose(tau, np.diag([1.5, 0.8]) @ (ref(H_S).qdd - 2.0 * edot + du))


# ------------------------------------------------------------------ invalid configs
@pytest.mark.parametrize(("make", "pattern"), [
    (lambda: TdcConfig(k1=-1.0), r"k1=.*positive definite"),
    (lambda: TdcConfig(k2=[[1.0, 0.5], [0.0, 1.0]]), r"k2=.*not symmetric"),
    (lambda: TdcConfig(m_hat=[1.0, 0.0]), r"m_hat=.*positive definite"),
    (lambda: TdcConfig(k1=[1.0, 2.0, 3.0]), r"k1=\[1.0, 2.0, 3.0\].*2 entries"),
    (lambda: TdcConfig(k1=[[1.0, 0.0, 0.0]] * 3), r"k1=.*must be 2x2"),
    (lambda: TdcConfig(h_s=0.0), r"h_s=0.0.*> 0"),
    (lambda: TdcConfig(torque_limit_nm=-1.0), r"torque_limit_nm=-1.0"),
    (lambda: FtdcConfig(estimator={"lam": 1}), r"lam=1.*>= 2"),
    (lambda: FtdcConfig(estimator={"window_s": 0.0}), r"window_s=0.0.*> 0"),
    (lambda: FtdcConfig(h_s=0.01, estimator={"lam": 2, "window_s": 0.015}), r"estimator.window_s=0.015.*Λ\+1 = 3"),
    (lambda: AsmcConfig(h_s=0.01, derivative="algebraic", estimator={"window_s": 0.01}), r"estimator.window_s=0.01"),
    (lambda: TarcConfig(gamma=0.0), r"gamma=0.0.*> 0"),
    (lambda: TarcConfig(gamma=0.1, c_hat0=0.05), r"c_hat0=0.05.*>= γ"),
    (lambda: TarcConfig(q_lyap=[[1.0, 2.0, 0, 0], [2.0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]), r"q_lyap=.*positive definite"),
    (lambda: AsmcConfig(lambda_s=-2.0), r"lambda_s=.*positive definite"),
])
def test_invalid_configs_raise_config_error(make, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        make()


def test_not_hurwitz_raises_config_error() -> None:
    a = error_system_matrix(-np.eye(2), np.eye(2))
    with pytest.raises(ConfigError, match=r"k1,k2=.*Hurwitz"):
        require_hurwitz(a, "k1,k2")


def test_law_rejects_wrong_config_type() -> None:
    with pytest.raises(ConfigError, match=r"config='TdcConfig'.*TarcConfig"):
        Tarc(TdcConfig())  # type: ignore[arg-type]


def _checkpoint_laws() -> list:
    return [*nominal_laws(),
            Tarc(TarcConfig(n=3, h_s=H_S, m_hat=[0.5, 1.0, 0.25], estimator=EST, q_lyap=1.0)),  # the array form
            Tarc(TarcConfig(h_s=H_S, estimator=EST, torque_limit_nm=0.5, q_lyap=1.0, variant="sigma", sigma=0.5))]


def _telemetry_values(law) -> list:
    tel = law.telemetry
    return [None if v is None else np.asarray(v).tolist()
            for v in (tel.e, tel.edot_hat, tel.qdot_hat, tel.qddot_hat, tel.tau_nm, tel.s, tel.c_hat, tel.du)] + [
        sorted(tel.extra.items())]


@pytest.mark.parametrize("i", range(len(_checkpoint_laws())))
def test_a_checkpoint_takes_steps_back_exactly(i: int) -> None:
    """Steps taken after a checkpoint and undone leave no trace: the law then runs on, bit for bit,
    as a twin that never took them (the controller node's compute-ahead relies on it)."""
    law, twin = _checkpoint_laws()[i], _checkpoint_laws()[i]
    n = law.n
    rng = np.random.default_rng(i)
    ref = lambda t: RefSample(q=np.sin(t + np.arange(n)), qd=np.cos(t + np.arange(n)), qdd=-np.sin(t + np.arange(n)))
    t = 0.0
    for _ in range(40):
        t += H_S * (1.0 + 0.2 * rng.uniform(-1, 1))
        q = rng.normal(0.0, 0.3, n)
        assert law.step(t, q, ref(t)).tolist() == twin.step(t, q.copy(), ref(t)).tolist()
    for dt in (H_S, 7 * H_S):  # a step ahead, and one across a data gap (the backward-difference fallback)
        undo = law.checkpoint()
        law.step(t + dt, rng.normal(0.0, 3.0, n), ref(t + dt))
        assert _telemetry_values(law) != _telemetry_values(twin)
        undo()
        assert _telemetry_values(law) == _telemetry_values(twin)
    for _ in range(40):
        t += H_S * (1.0 + 0.2 * rng.uniform(-1, 1))
        q = rng.normal(0.0, 0.3, n)
        assert law.step(t, q, ref(t)).tolist() == twin.step(t, q.copy(), ref(t)).tolist()
        assert _telemetry_values(law) == _telemetry_values(twin)
    est, est_twin = getattr(law, "_est", None), getattr(twin, "_est", None)
    if est is not None:
        assert list(est._cache) == list(est_twin._cache)  # the same keys, in the same LRU order


def test_a_step_taken_back_leaves_nothing_in_the_estimators_cache() -> None:
    """The weights cached for a key (ψ rounded to ns) are those of the offsets that first filled it:
    a step taken back that filled the key would change a later step's torque in its last bits."""
    z = RefSample(np.zeros(2), np.zeros(2), np.zeros(2))
    law, twin = Ftdc(FtdcConfig()), Ftdc(FtdcConfig())
    for t in (0.01, 0.02):
        law.step(t, np.zeros(2), z)
        twin.step(t, np.zeros(2), z)
    undo = law.checkpoint()
    law.step(0.029, np.zeros(2), z)  # window (10, 20, 29) ms: key (-19, -9, 0) ms
    undo()
    for t, q in ((0.03, np.ones(2)), (0.039, np.zeros(2))):  # window (20, 30, 39) ms: the same key, other offsets
        assert law.step(t, q, z).tobytes() == twin.step(t, q.copy(), z).tobytes()
    kept = Ftdc(FtdcConfig())  # a step kept after a checkpoint writes the cache as if none was taken
    for t in (0.01, 0.02):
        kept.step(t, np.zeros(2), z)
    kept.checkpoint()
    kept.step(0.029, np.zeros(2), z)
    kept.step(0.03, np.ones(2), z)
    ref_law = Ftdc(FtdcConfig())
    for t, q in ((0.01, np.zeros(2)), (0.02, np.zeros(2)), (0.029, np.zeros(2)), (0.03, np.ones(2))):
        ref_law.step(t, q, z)
    assert list(kept._est._cache) == list(ref_law._est._cache)
    assert kept.step(0.039, np.zeros(2), z).tobytes() == ref_law.step(0.039, np.zeros(2), z).tobytes()


def test_a_checkpoint_takes_back_one_step_only() -> None:
    law = Tarc(TarcConfig(h_s=H_S, estimator=EST, q_lyap=1.0))
    undo = law.checkpoint()
    for t in (0.01, 0.02):
        law.step(t, np.zeros(2), sine_ref(t))
    with pytest.raises(EstimationError, match="2 steps taken since it"):
        undo()


def _law_of(spec: tuple) -> object:
    kind, n, limit, lam, variant, derivative = spec
    kw = dict(n=n, h_s=H_S, torque_limit_nm=limit, **({"m_hat": [0.5, 1.0, 0.25]} if n == 3 else {}))
    est = EstimatorParams(lam=lam, window_s=0.045 if lam == 3 else None)
    if kind == "tdc":
        return Tdc(TdcConfig(**kw))
    if kind == "ftdc":
        return Ftdc(FtdcConfig(estimator=est, **kw))
    if kind == "tarc":
        return Tarc(TarcConfig(estimator=est, q_lyap=1.0, variant=variant, sigma=0.5, **kw))
    return Asmc(AsmcConfig(estimator=est, threshold="sampling", derivative=derivative, **kw))


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(spec=st.tuples(st.sampled_from(["tdc", "ftdc", "tarc", "asmc"]), st.sampled_from([2, 3]),
                      st.sampled_from([None, 0.5]), st.sampled_from([2, 3]), st.sampled_from(["paper", "sigma"]),
                      st.sampled_from(["backward", "algebraic"])),
       steps=st.lists(st.tuples(st.sampled_from(["plain", "kept", "undone"]),
                                st.sampled_from([10_000_000, 9_700_000, 10_400_000, 5_000_000, 3_000_000, 70_000_000]),
                                st.floats(-2.0, 2.0)), min_size=1, max_size=50),
       seed=st.integers(0, 2**31))
def test_steps_taken_back_leave_no_trace_whatever_comes_between(spec: tuple, steps: list, seed: int) -> None:
    """Plain steps, steps run ahead and kept, steps run ahead and taken back, in any order (the
    controller node's pattern: a checkpoint before each step run ahead): the law equals, bit for bit,
    a twin that took only the steps kept — outputs, telemetry and the estimator cache's keys."""
    law, twin = _law_of(spec), _law_of(spec)
    rng = np.random.default_rng(seed)
    n = law.n
    t_ns = 0
    for kind, dt_ns, scale in steps:
        t = (t_ns + dt_ns) / 1e9
        q = rng.normal(0.0, 1.0, n) * scale
        ref = RefSample(q=np.sin(t + np.arange(n)), qd=np.cos(t + np.arange(n)), qdd=-np.sin(t + np.arange(n)))
        undo = law.checkpoint() if kind != "plain" else None
        out = law.step(t, q, ref)
        if kind == "undone":
            assert undo is not None
            undo()
            continue
        t_ns += dt_ns
        assert out.tobytes() == twin.step(t, q.copy(), ref).tobytes()
        assert _telemetry_values(law) == _telemetry_values(twin)
    est = getattr(law, "_est", None)
    if est is not None:
        est.begin_step()  # what a next step would apply first
        twin._est.begin_step()
        assert list(est._cache) == list(twin._est._cache)
