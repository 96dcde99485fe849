"""Matrix specifications in configs and the checks every law and theorem relies on.

A matrix in a config may be written as a scalar (that value times the identity), a list of n
numbers (a diagonal) or an n x n nested list. ``as_matrix`` turns any of them into an array of
the plant's dimension and names the field in its error.
"""

from __future__ import annotations

import math
from typing import Union

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError

MatrixSpec = Union[float, list[float], list[list[float]]]
"""Scalar (times identity), diagonal list, or full nested list."""

FloatArray = NDArray[np.float64]


def as_matrix(spec: MatrixSpec, n: int, name: str) -> FloatArray:
    """Return ``spec`` as an n x n float array; scalar -> s*I, list of n -> diag, n x n -> itself."""
    try:
        arr = np.asarray(spec, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(name, spec, "must be a scalar, a diagonal list or a square nested list of numbers") from None
    if not np.all(np.isfinite(arr)):
        raise ConfigError(name, spec, "all entries must be finite")
    if arr.ndim == 0:
        out = float(arr) * np.eye(n)
    elif arr.ndim == 1:
        if arr.shape[0] != n:
            raise ConfigError(name, spec, f"a diagonal must have {n} entries (plant dimension), got {arr.shape[0]}")
        out = np.diag(arr)
    elif arr.ndim == 2:
        if arr.shape != (n, n):
            raise ConfigError(name, spec, f"must be {n}x{n} (plant dimension), got {arr.shape[0]}x{arr.shape[1]}")
        out = arr.copy()
    else:
        raise ConfigError(name, spec, "must be a scalar, a diagonal list or a square nested list")
    if not np.all(np.isfinite(out)):
        raise ConfigError(name, spec, "all entries must be finite")
    return out


def require_positive_definite(m: FloatArray, name: str) -> FloatArray:
    """Raise ConfigError unless ``m`` is symmetric (to 1e-9 relative) and positive definite."""
    scale = max(1.0, float(np.max(np.abs(m))))
    if not np.allclose(m, m.T, atol=1e-9 * scale, rtol=0.0):
        raise ConfigError(name, m.tolist(), "must be symmetric positive definite (it is not symmetric)")
    eig_min = float(np.min(np.linalg.eigvalsh(0.5 * (m + m.T))))
    if eig_min <= 0.0:
        raise ConfigError(name, m.tolist(), f"must be positive definite (smallest eigenvalue {eig_min:.6g} <= 0)")
    return m


def error_system_matrix(k1: FloatArray, k2: FloatArray) -> FloatArray:
    """A = A1 + B1 = [[0, I], [-K1, -K2]] of eq. (error dyn delayed)."""
    n = k1.shape[0]
    return np.block([[np.zeros((n, n)), np.eye(n)], [-k1, -k2]])


def require_hurwitz(a: FloatArray, name: str) -> FloatArray:
    """Raise ConfigError unless every eigenvalue of ``a`` has a strictly negative real part."""
    re_max = float(np.max(np.linalg.eigvals(a).real))
    if re_max >= 0.0:
        raise ConfigError(name, a.tolist(), f"A = [[0, I], [-K1, -K2]] must be Hurwitz (max real part of eigenvalues {re_max:.6g} >= 0)")
    return a


def lyapunov_p(a: FloatArray, q: FloatArray) -> FloatArray:
    """P > 0 solving A^T P + P A = -Q (Theorem 1, eq. delay value).

    2x2 (the per-axis problems of the theorem searches, thousands of solves per search): the three
    unknowns of the symmetric P = [[x, y], [y, z]] from the 3x3 linear system
    [[2a11, 2a21, 0], [a12, a11+a22, a21], [0, 2a12, 2a22]] (x, y, z) = −(q11, q12, q22) by Cramer's
    rule; it is singular exactly when A has eigenvalues λ, μ with λ + μ = 0 (no unique solution). Nearly
    singular systems (|det| <= 1e-12·max|a_ij|³), non-finite input and larger sizes go to scipy
    (Bartels–Stewart), which warns or raises for them."""
    if a.shape == (2, 2) and q.shape == (2, 2) and np.all(np.isfinite(a)) and np.all(np.isfinite(q)):
        a11, a12, a21, a22 = float(a[0, 0]), float(a[0, 1]), float(a[1, 0]), float(a[1, 1])
        q1, q2, q3 = -float(q[0, 0]), -0.5 * float(q[0, 1] + q[1, 0]), -float(q[1, 1])
        t = a11 + a22
        det = 4.0 * t * (a11 * a22 - a12 * a21)  # det of the 3x3 system
        scale = max(abs(a11), abs(a12), abs(a21), abs(a22))
        if math.isfinite(det) and abs(det) > 1e-12 * scale**3:  # else nearly singular: scipy says so
            # Cramer's rule on M = [[2a11, 2a21, 0], [a12, t, a21], [0, 2a12, 2a22]]
            x = (q1 * (t * 2.0 * a22 - a21 * 2.0 * a12) - 2.0 * a21 * (q2 * 2.0 * a22 - a21 * q3)) / det
            y = (2.0 * a11 * (q2 * 2.0 * a22 - a21 * q3) - q1 * (a12 * 2.0 * a22)) / det
            z = (2.0 * a11 * (t * q3 - q2 * 2.0 * a12) - 2.0 * a21 * (a12 * q3) + q1 * (a12 * 2.0 * a12)) / det
            return np.array([[x, y], [y, z]])
    from scipy.linalg import solve_continuous_lyapunov  # here: scipy.linalg costs every node ~0.3 s to import

    p = solve_continuous_lyapunov(a.T, -q)
    return 0.5 * (p + p.T)
