"""The theorem searches' own numerics: the bounded scalar minimiser and the 2x2 Lyapunov solve,
each against the scipy routine it stands in for."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov
from scipy.optimize import minimize_scalar

from controller.matrices import lyapunov_p
from controller.theory.scalar import fminbound


def test_fminbound_takes_scipys_bounded_steps_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    for _ in range(500):
        c = rng.normal(size=5)
        lo = float(rng.uniform(-3.0, 0.0))
        hi = lo + float(rng.uniform(0.01, 4.0))
        tol = 10 ** float(rng.uniform(-12, -4))

        def f(x: float, c: np.ndarray = c) -> float:
            return float(c[0] * x**4 + c[1] * x**3 + c[2] * x * x + c[3] * x + math.sin(3.0 * c[4] * x))

        ref = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": tol})
        assert fminbound(f, lo, hi, xatol=tol) == (float(ref.x), float(ref.fun))


def test_fminbound_finds_the_minimum_and_refuses_bad_bounds() -> None:
    x, fx = fminbound(lambda u: (u - 0.3) ** 2 + 1.0, -1.0, 2.0, xatol=1e-10)
    assert x == pytest.approx(0.3, abs=1e-8) and fx == pytest.approx(1.0, abs=1e-14)
    with pytest.raises(ValueError, match="lower bound exceeds"):
        fminbound(abs, 1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        fminbound(abs, 0.0, math.inf)


def test_lyapunov_2x2_closed_form_solves_the_equation_and_agrees_with_scipy() -> None:
    rng = np.random.default_rng(1)
    for _ in range(2000):
        a = rng.normal(size=(2, 2)) * rng.uniform(0.1, 100.0)
        if abs(np.trace(a)) < 1e-3 * np.max(np.abs(a)):
            continue  # eigenvalues near λ + μ = 0: no unique solution (scipy's path, tested below)
        m = rng.normal(size=(2, 2))
        q = m @ m.T + 0.1 * np.eye(2)
        p = lyapunov_p(a, q)
        ref = solve_continuous_lyapunov(a.T, -q)
        assert np.array_equal(p, p.T)
        np.testing.assert_allclose(a.T @ p + p @ a, -q, atol=1e-9 * np.max(np.abs(p)) * np.max(np.abs(a)) + 1e-12)
        np.testing.assert_allclose(p, 0.5 * (ref + ref.T), rtol=1e-8, atol=1e-10 * np.max(np.abs(ref)))
    # the error system of K1 = 25, K2 = 10, Q = I: P by hand
    np.testing.assert_allclose(lyapunov_p(np.array([[0.0, 1.0], [-25.0, -10.0]]), np.eye(2)),
                               [[1.5, 0.02], [0.02, 0.052]], rtol=1e-14)
    # trace 0 (eigenvalues ±iω or ±λ): no unique solution; the closed form steps aside and scipy's
    # solver says so
    with pytest.warns(RuntimeWarning, match="sum is very close to or exactly zero"):
        lyapunov_p(np.array([[0.0, 1.0], [-25.0, 0.0]]), np.eye(2))
    # non-finite input is scipy's to refuse, not a silent NaN from the closed form
    with pytest.raises(ValueError):
        lyapunov_p(np.array([[0.0, 1.0], [-25.0, -10.0]]), np.array([[np.nan, 0.0], [0.0, 1.0]]))
    # nearly singular (trace ~ 1e-14 of the entries): scipy's solver and its warning
    with pytest.warns(RuntimeWarning):
        lyapunov_p(np.array([[1e-14, 1.0], [-25.0, 0.0]]), np.eye(2))
