"""Search machinery shared by the Theorem 1 and Theorem 2 calculators (pure numerics, no I/O).

Notation of the paper (eq. error dyn delayed, new err dyn 1): e = [e1; ė1] (2n),
A1 = [[0, I], [0, 0]], B1 = [[0, 0], [-K1, -K2]], A = A1 + B1, B = [0; I], B̄ = B[K2 0],
B̆ = B[0 K2]; P > 0 solves AᵀP + PA = −Q. Gains are validated here (``validate_gains``), symmetric
commuting gains are decoupled into axes (``reduce_axes``), PD matrices are searched as normalised
Cholesky factors (``CholParam``) by Nelder–Mead with restarts (``nelder_mead``), and a final
certificate's h is bisected (``bisect_h``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from controller.errors import ConfigError
from controller.matrices import FloatArray, error_system_matrix, require_hurwitz, require_positive_definite

FEASIBILITY_REL = 1e-10
"""A certificate 'passes' in the bisection when the binding block's λ_min > this·‖Q‖₂ (roundoff guard)."""


BISECTION_REL_TOL = 1e-10
"""Relative width of the final h bracket."""


AGREE_REL = 0.01
"""Starts whose h is within 1 % of the best are counted as agreeing."""


def validate_gains(k1: object, k2: object) -> tuple[FloatArray, FloatArray]:
    """K1, K2 as float n x n arrays; ConfigError unless square, same shape, finite, PD and A Hurwitz."""
    mats = []
    for name, k in (("k1", k1), ("k2", k2)):
        arr = np.asarray(k, dtype=float)
        if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] == 0:
            raise ConfigError(name, np.asarray(k).tolist(), f"gain must be a square n x n matrix, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(name, arr.tolist(), "all entries must be finite")
        mats.append(arr)
    if mats[0].shape != mats[1].shape:
        raise ConfigError("k1,k2", [mats[0].shape, mats[1].shape], "K1 and K2 must have the same shape n x n")
    require_positive_definite(mats[0], "k1")
    require_positive_definite(mats[1], "k2")
    require_hurwitz(error_system_matrix(mats[0], mats[1]), "k1,k2")
    return mats[0], mats[1]


def common_axes(k1: FloatArray, k2: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """(U, λ1, λ2) with K1 = U diag(λ1) Uᵀ, K2 = U diag(λ2) Uᵀ, U orthogonal; None if not possible."""
    scale = max(1.0, float(np.max(np.abs(k1))), float(np.max(np.abs(k2))))
    tol = 1e-9 * scale
    if not (np.allclose(k1, k1.T, atol=tol, rtol=0) and np.allclose(k2, k2.T, atol=tol, rtol=0)):
        return None
    if not np.allclose(k1 @ k2, k2 @ k1, atol=tol * scale, rtol=0):
        return None
    s1 = max(1e-300, float(np.max(np.abs(k1))))
    s2 = max(1e-300, float(np.max(np.abs(k2))))
    for c in (math.sqrt(2.0), math.pi / 3.0, math.e, 0.1234567):
        _, u = np.linalg.eigh(0.5 * (k1 + k1.T) / s1 + c * 0.5 * (k2 + k2.T) / s2)
        d1 = u.T @ k1 @ u
        d2 = u.T @ k2 @ u
        if np.allclose(d1, np.diag(np.diag(d1)), atol=tol, rtol=0) and np.allclose(d2, np.diag(np.diag(d2)), atol=tol, rtol=0):
            return u, np.diag(d1).copy(), np.diag(d2).copy()
    return None


@dataclass(frozen=True)
class SysMatrices:
    a: FloatArray
    a1: FloatArray
    b1: FloatArray
    bbar: FloatArray
    bbrv: FloatArray


def sys_matrices(k1: FloatArray, k2: FloatArray) -> SysMatrices:
    n = k1.shape[0]
    z, i = np.zeros((n, n)), np.eye(n)
    a1 = np.block([[z, i], [z, z]])
    b1 = np.block([[z, z], [-k1, -k2]])
    bbar = np.block([[z, z], [k2, z]])
    bbrv = np.block([[z, z], [z, k2]])
    return SysMatrices(a1 + b1, a1, b1, bbar, bbrv)


def sym(m: FloatArray) -> FloatArray:
    return 0.5 * (m + m.T)


def inv_chol(m: FloatArray) -> FloatArray:
    return np.linalg.inv(np.linalg.cholesky(m))


class CholParam:
    """x -> C Cᵀ with C lower triangular on a pattern; diagonal entries exp(x), others x.

    kind 'axis': per axis u the 2x2 block on indices (u, m+u) (block-diagonal in the decoupled
    coordinates); kind 'full': every lower-triangular entry. fix_first: C[0,0] = 1 (scale removed).
    """

    def __init__(self, m: int, kind: str, fix_first: bool) -> None:
        nn = 2 * m
        if kind == "full":
            entries = [(i, j) for i in range(nn) for j in range(i + 1)]
        else:
            entries = []
            for u in range(m):
                entries += [(u, u), (m + u, u), (m + u, m + u)]
        if fix_first:
            entries = [e for e in entries if e != (0, 0)]
        self.nn = nn
        self.entries = entries
        self.fix_first = fix_first
        self.size = len(entries)
        self._rows = np.array([e[0] for e in entries], dtype=int)
        self._cols = np.array([e[1] for e in entries], dtype=int)
        self._diag = self._rows == self._cols

    def matrix(self, x: FloatArray) -> FloatArray:
        c = np.zeros((self.nn, self.nn))
        vals = np.where(self._diag, np.exp(np.clip(x, -30.0, 30.0)), x)
        c[self._rows, self._cols] = vals
        if self.fix_first:
            c[0, 0] = 1.0
        return c @ c.T

    def encode(self, mat: FloatArray) -> FloatArray:
        """Inverse of ``matrix`` for a PD matrix with the pattern (scaled so C[0,0] = 1 if fixed)."""
        m = mat / mat[0, 0] if self.fix_first else mat
        c = np.linalg.cholesky(sym(m))
        vals = c[self._rows, self._cols].copy()
        vals[self._diag] = np.log(np.abs(vals[self._diag]))
        return vals


def nelder_mead(fun: Callable[[FloatArray], float], x0: FloatArray, max_evals: int) -> tuple[FloatArray, float]:
    """Nelder–Mead with one restart from its own result (escapes collapsed simplices)."""
    from scipy.optimize import minimize  # here: validate_gains (every run checks its gains) needs no scipy

    x, f = np.asarray(x0, float), float(fun(np.asarray(x0, float)))
    for _ in range(2):
        r = minimize(
            fun,
            x,
            method="Nelder-Mead",
            options={"maxfev": max_evals, "xatol": 1e-8, "fatol": 1e-12, "adaptive": x.size > 4},
        )
        if float(r.fun) <= f:
            x, f = np.asarray(r.x, float), float(r.fun)
    return x, f


def random_starts(size: int, count: int, seed: int) -> list[FloatArray]:
    rng = np.random.default_rng(seed)
    out = [np.zeros(size)]
    out += [rng.normal(0.0, 1.0, size) for _ in range(max(0, count - 1))]
    return out


def bisect_h(passes: Callable[[float], bool], h_ok: float, h_bad: float) -> tuple[float, float]:
    """Largest passing h: passes(h_ok) True, passes(h_bad) False; returns (lo, hi)."""
    lo, hi = h_ok, h_bad
    while (hi - lo) > BISECTION_REL_TOL * hi:
        mid = 0.5 * (lo + hi)
        if passes(mid):
            lo = mid
        else:
            hi = mid
    return lo, hi


@dataclass(frozen=True)
class Reduced:
    """Search problem after decoupling.

    kind 'axis' (commuting symmetric gains): z = blockdiag(Uᵀ, Uᵀ)e decouples the axes; ``pairs``
    holds one (k1_i, k2_i) per distinct axis and ``index[i]`` the pair of axis i. Certificates are
    searched per pair (2x2) and lifted block-diagonally. kind 'full': one problem in the original
    coordinates with full matrices.
    """

    kind: str
    pairs: tuple[tuple[float, float], ...]
    index: tuple[int, ...]
    u: FloatArray

    def lift(self, blocks: list[FloatArray]) -> FloatArray:
        """2n x 2n matrix in original coordinates from one 2x2 block per pair (axis kind)."""
        n = len(self.index)
        z = np.zeros((2 * n, 2 * n))
        for i, j in enumerate(self.index):
            z[np.ix_([i, n + i], [i, n + i])] = blocks[j]
        t = np.kron(np.eye(2), self.u.T)  # z = T e
        return sym(t.T @ z @ t)


def reduce_axes(k1: FloatArray, k2: FloatArray) -> Reduced:
    n = k1.shape[0]
    axes = common_axes(k1, k2)
    if axes is None:
        return Reduced("full", (), (), np.eye(n))
    u, l1, l2 = axes
    pairs: list[tuple[float, float]] = []
    index: list[int] = []
    for a, b in zip(l1, l2):
        for j, (pa, pb) in enumerate(pairs):
            if abs(a - pa) <= 1e-12 * max(1.0, abs(pa)) and abs(b - pb) <= 1e-12 * max(1.0, abs(pb)):
                index.append(j)
                break
        else:
            pairs.append((float(a), float(b)))
            index.append(len(pairs) - 1)
    return Reduced("axis", tuple(pairs), tuple(index), u)


def agreeing(hs: FloatArray) -> int:
    return int(np.sum(hs >= (1.0 - AGREE_REL) * float(np.max(hs))))
