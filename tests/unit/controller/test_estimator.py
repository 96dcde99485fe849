"""Lemma-1 algebraic derivative estimator (eqs. lemma 2, omega; DESIGN §4)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from controller import AlgebraicDerivativeEstimator
from controller.errors import ConfigError, EstimationError
from controller.estimator import SampleWindow
from controller.theory.kernel import ad2_integral as kernel_ad2_integral, omega_kernel

T_END_S = 123.456


def _sample_times(window_s: float, h_s: float, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """Times ending at T_END_S: samples spanning the window (edges pinned, interior jittered by up to
    ±jitter·h), preceded by a few older samples the estimator must ignore."""
    m = int(round(window_s / h_s))
    off = -window_s + np.arange(m + 1) * h_s
    if jitter:
        off[1:-1] += rng.uniform(-jitter, jitter, m - 1) * h_s
    off[0], off[-1] = -window_s, 0.0
    older = -window_s - np.arange(3, 0, -1) * h_s * 1.1
    return T_END_S + np.concatenate([older, off])


def _poly(coef: np.ndarray, t: np.ndarray, t_c: float) -> np.ndarray:
    x = (t - t_c)[:, None]
    return sum(coef[k] * x**k for k in range(coef.shape[0]))


@pytest.mark.parametrize("offset_rad", [0.0, 1e3])
@pytest.mark.parametrize("jitter", [0.0, 0.3], ids=["uniform", "jittered"])
@pytest.mark.parametrize("h_s", [0.001, 0.005])
@pytest.mark.parametrize("window_s", [0.02, 0.05])
@pytest.mark.parametrize("lam", [2, 3, 4])
def test_exact_on_polynomials(lam: int, window_s: float, h_s: float, jitter: float, offset_rad: float) -> None:
    rng = np.random.default_rng(1000 * lam + int(window_s * 1e3) + int(h_s * 1e4) + int(jitter * 10))
    est = AlgebraicDerivativeEstimator(lam=lam, window_s=window_s)
    for _ in range(3):
        t = _sample_times(window_s, h_s, jitter, rng)
        deg = int(rng.integers(0, lam + 1))
        coef = np.zeros((lam + 1, 2))
        coef[: deg + 1] = rng.normal(scale=5.0, size=(deg + 1, 2))
        coef[0] += offset_rad
        # expand about a point away from t_N so every coefficient matters
        t_c = T_END_S - 0.7 * window_s
        q = _poly(coef, t, t_c)
        x = T_END_S - t_c
        qd_true = sum(k * coef[k] * x ** (k - 1) for k in range(1, lam + 1))
        qdd_true = sum(k * (k - 1) * coef[k] * x ** (k - 2) for k in range(2, lam + 1))
        qd, qdd = est.derivatives(t, q)
        assert qd.shape == (2,) and qdd.shape == (2,)
        assert np.all(np.abs(qd - qd_true) <= 1e-6 * np.maximum(1.0, np.abs(qd_true)))
        assert np.all(np.abs(qdd - qdd_true) <= 1e-6 * np.maximum(1.0, np.abs(qdd_true)))


def test_naive_trapezoid_is_not_exact_with_offset_and_jitter() -> None:
    """The uncorrected trapezoid of eq. (lemma 2) fails the same check: the test can fail."""
    rng = np.random.default_rng(7)
    lam, window_s, h_s = 2, 0.02, 0.001
    t = _sample_times(window_s, h_s, 0.3, rng)
    t = t[t >= T_END_S - window_s - 1e-12]
    coef = np.array([[1e3], [0.5], [-2.0]])
    q = _poly(coef, t, T_END_S)[:, 0]
    psi = t - t[-1]
    qd_naive = np.trapezoid(omega_kernel(1, lam, window_s, psi) * q, psi)
    qdd_naive = np.trapezoid(omega_kernel(2, lam, window_s, psi) * q, psi)
    err_naive = max(abs(qd_naive - 0.5) / 1.0, abs(qdd_naive + 4.0) / 4.0)
    assert err_naive > 1e-3
    qd, qdd = AlgebraicDerivativeEstimator(lam, window_s).derivatives(t, q[:, None])
    assert abs(qd[0] - 0.5) <= 1e-6 and abs(qdd[0] + 4.0) <= 4e-6


@pytest.mark.parametrize("lam", [2, 3, 5])
def test_kernel_moments_and_ad2_integral(lam: int) -> None:
    vs = 0.04
    nodes, wts = np.polynomial.legendre.leggauss(lam + 2)  # exact for degree <= 2Λ+3
    psi, wts = 0.5 * vs * (nodes - 1.0), 0.5 * vs * wts
    for j in range(lam + 1):
        for m in range(lam + 1):
            terms = wts * omega_kernel(j, lam, vs, psi) * psi**m
            target = float(np.prod(np.arange(1, j + 1))) if m == j else 0.0
            assert float(np.sum(terms)) == pytest.approx(target, abs=1e-12 * float(np.sum(np.abs(terms))))
    ref = quad(lambda p: float(omega_kernel(1, lam, vs, p)) ** 2, -vs, 0.0)[0]
    assert kernel_ad2_integral(lam, vs) == pytest.approx(ref, rel=1e-9)


def test_uniform_sampling_reuses_cached_weights() -> None:
    est = AlgebraicDerivativeEstimator(2, 0.01)
    t = np.arange(11) * 0.001
    for k in range(50):
        est.derivatives(t + 1000.0 + k * 0.001, np.zeros((11, 1)))
    assert len(est._cache) == 1


def test_sample_window_ring_order() -> None:
    w = SampleWindow(4, 2)
    for k in range(7):
        w.push(0.1 * k, np.array([k, -k], dtype=float))
    assert len(w) == 4
    np.testing.assert_allclose(w.times(), [0.3, 0.4, 0.5, 0.6])
    np.testing.assert_allclose(w.positions()[:, 0], [3, 4, 5, 6])
    with pytest.raises(EstimationError, match="strictly increasing"):
        w.push(0.6, np.zeros(2))


# ---------------------------------------------------------------- errors
def _good() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(11) * 0.001
    return t, np.zeros((11, 2))


def test_error_non_increasing_times_names_index() -> None:
    t, q = _good()
    t[5] = t[4]
    with pytest.raises(EstimationError, match=r"t_s\[5\].*strictly increasing"):
        AlgebraicDerivativeEstimator(2, 0.01).derivatives(t, q)


def test_error_too_few_samples() -> None:
    t, q = _good()
    with pytest.raises(EstimationError, match=r"samples in window=3.*Λ\+1 = 4"):
        AlgebraicDerivativeEstimator(3, 0.0025).derivatives(t, q)


def test_error_bad_shapes() -> None:
    t, q = _good()
    est = AlgebraicDerivativeEstimator(2, 0.01)
    with pytest.raises(EstimationError, match=r"t_s.shape=\(11, 1\).*1-D"):
        est.derivatives(t[:, None], q)
    with pytest.raises(EstimationError, match=r"q.shape=\(10, 2\).*N = len\(t_s\) = 11"):
        est.derivatives(t, q[:10])


def test_error_non_finite() -> None:
    t, q = _good()
    est = AlgebraicDerivativeEstimator(2, 0.01)
    q[3, 1] = np.nan
    with pytest.raises(EstimationError, match=r"q\[3\].*finite"):
        est.derivatives(t, q)
    t2, q2 = _good()
    t2[2] = np.inf
    with pytest.raises(EstimationError, match=r"t_s\[2\]=inf.*finite"):
        est.derivatives(t2, q2)


@pytest.mark.parametrize(("kwargs", "pattern"), [
    ({"lam": 1, "window_s": 0.03}, r"lam=1.*>= 2"),
    ({"lam": 2, "window_s": 0.0}, r"window_s=0.0.*> 0"),
    ({"lam": 2, "window_s": -0.01}, r"window_s=-0.01.*> 0"),
    ({"lam": 2, "window_s": None}, r"window_s=None.*explicit window"),
])
def test_constructor_config_errors(kwargs: dict[str, float], pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        AlgebraicDerivativeEstimator(**kwargs)  # type: ignore[arg-type]


def test_three_sample_weights_are_the_projection_and_exact_on_quadratics() -> None:
    """Λ = 2 on exactly 3 samples takes the closed form (the moment system is square): it equals the
    general trapezoid-plus-projection weights to rounding, and differentiates quadratics exactly."""
    rng = np.random.default_rng(7)
    for _ in range(500):
        h_s = 10 ** rng.uniform(-4, -1)
        est = AlgebraicDerivativeEstimator(lam=2, window_s=2.5 * h_s)  # the default ς = (Λ+½)h
        psi = np.array([-2 * h_s + rng.uniform(-0.45, 0.45) * h_s, -h_s + rng.uniform(-0.45, 0.45) * h_s, 0.0])
        fast = est._compute_weights(psi)
        general = est._projected_weights(psi)
        np.testing.assert_allclose(fast, general, rtol=1e-9, atol=1e-9 * np.max(np.abs(general)))
        c0, c1, c2 = rng.normal(size=3)
        t = 50.0 + psi
        q = (c0 + c1 * psi + c2 * psi**2)[:, None] + 1e3
        qd, qdd = est.derivatives(t, q)
        assert qd[0] == pytest.approx(c1, rel=1e-6, abs=1e-6)
        assert qdd[0] == pytest.approx(2 * c2, rel=1e-6, abs=1e-3)
