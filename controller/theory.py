"""Delay bounds of Roy & Kar, Section II: Theorem 1 (TDC), Theorem 2 (F-TDC/TARC), exact margin.

Pure numerics, no I/O. Notation of the paper (eq. error dyn delayed, new err dyn 1):
e = [e1; ė1] (2n), A1 = [[0, I], [0, 0]], B1 = [[0, 0], [-K1, -K2]], A = A1 + B1, B = [0; I],
P > 0 solves AᵀP + PA = -Q.

Theorem 1 (eq. delay value). Ψ = diag(Q − E − (1+ξ)h²/β·D, (ξ−1)h²/β·D) > 0 with
E = β·P B1 (A1 D⁻¹ A1ᵀ + B1 D⁻¹ B1ᵀ + D⁻¹) B1ᵀ P. The (2,2) block is positive for any ξ > 1,
so ξ → 1⁺ (``XI_THEOREM1`` = 1 + 1e-6) and the binding block is Ψ11. Write G = P B1 S B1ᵀ P.
Homogeneity: (Q, β) → (cQ, β/c) and (D, β) → (dD, βd) leave the condition unchanged, so Q and D
are normalised (first Cholesky entry fixed to 1). For fixed (Q, D):

    h²(β) = β·μ(β)/(1+ξ),   μ(β) = λ_min(D^{-1/2}(Q − βG)D^{-1/2})   (a generalised eigenvalue)

μ is concave and decreasing, so log h²(β) is concave: one maximiser, which lies in
[β₀/4, β₀] with β₀ = 1/λ_max(Q^{-1/2} G Q^{-1/2}) (μ(β₀) = 0). A bounded Brent search finds it.
Q and D are then searched (Nelder–Mead, several starts, one restart each), and the final
certificate is fixed and h bisected so that it passes at ``h_max_s`` and fails just above.

Theorem 2 (eq. delay value 1). With κ̄ = ς∫_{-ς}^{0}Ω_1(ς,ψ)²dψ (``kernel_ad2_integral``·ς),
F̄ = (h²/β·D + L)κ̄, B̄ = B[K2 0], B̆ = B[0 K2], τ = h²/β and L = τM:
Θ22 = τ((ξ−1−κ̄)D − κ̄M) =: τW, and by the Schur complement Θ > 0 iff
Q − βḠ − τ(1+ξ)D − Y/τ > 0 with Y = P B̆ W⁻¹ B̆ᵀP + P B̄ M⁻¹ B̄ᵀP, Ḡ = P B1 S̄ B1ᵀ P.
The feasible set in (β, τ) is convex and log(βτ) concave, so for fixed (Q, W, M, γ = ξ−1−κ̄),
with D = (W + κ̄M)/γ, the best h² = max_τ τ/λ_max(Ḡ; Q − τX − Y/τ) is again a 1-D search.

Finding (proved in ``theorem2_obstruction``): Θ > 0 is infeasible for *every* K1, K2, h, ς, Λ.
Testing Θ with the vector (x, −x, 0) gives xᵀ(Q − PB̆ − B̆ᵀP − 2h²/β·D)x > 0, i.e.
−((A+B̆)ᵀP + P(A+B̆)) > 0 with P > 0, which requires A + B̆ = [[0, I], [−K1, 0]] to be Hurwitz;
its trace is 0, so it never is. ``theorem2_h_max`` still runs the search (it finds nothing) and
returns h_max_s = 0.0 with the reason.

The exact delay margin of ë = −K2 ė(t−h) − K1 e(t−h) (commuting symmetric gains) is in
``exact_delay_margin``. The independent checkers ``check_certificate1/2`` share no builder with
the search (P from a Kronecker-product linear solve, matrices rebuilt from scratch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from math import factorial
from typing import Callable

import numpy as np
from numpy.polynomial import Polynomial
from scipy.optimize import minimize, minimize_scalar

from controller.errors import ConfigError
from controller.matrices import FloatArray, error_system_matrix, lyapunov_p, require_hurwitz, require_positive_definite

XI_THEOREM1 = 1.0 + 1e-6
"""ξ used for Theorem 1: any ξ > 1 makes Ψ22 > 0; ξ → 1⁺ is best for Ψ11."""

FEASIBILITY_REL = 1e-10
"""A certificate 'passes' in the bisection when the binding block's λ_min > this·‖Q‖₂ (roundoff guard)."""

BISECTION_REL_TOL = 1e-10
"""Relative width of the final h bracket."""

AGREE_REL = 0.01
"""Starts whose h is within 1 % of the best are counted as agreeing."""

_BETA_BACKOFF = 1e-6
"""Theorem 2 certificate: β = (1 − this)·β_max(τ*) so the point is strictly inside the feasible set."""


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Certificate1:
    """Theorem 1 certificate (2n x 2n matrices; P from AᵀP + PA = −Q)."""

    Q: FloatArray
    D: FloatArray
    beta: float
    xi: float
    P: FloatArray


@dataclass(frozen=True)
class Theorem1Result:
    """Largest h (s) for which the certificate gives Ψ > 0.

    h_max_s: the bisection's lower bracket — Ψ(h_max_s) > 0 with ``certificate`` (its binding
    block has λ_min > FEASIBILITY_REL·‖Q‖), while at h_fail_s = h_max_s·(1 + ~1e-10) it fails.
    lambda_min: λ_min(Ψ) at exactly h_max_s (tiny: Ψ22 carries the factor ξ − 1 = 1e-6 and Ψ11
    is at its boundary); lambda_min_binding: λ_min(Ψ11) at h_max_s.
    starts: number of search starts; agreeing_starts: those whose h is within 1 % of the best.
    """

    h_max_s: float
    lambda_min: float
    certificate: Certificate1
    starts: int
    agreeing_starts: int
    lambda_min_binding: float = 0.0
    h_fail_s: float = 0.0
    method: str = ""


@dataclass(frozen=True)
class Certificate2:
    """Theorem 2 certificate (2n x 2n matrices)."""

    Q: FloatArray
    D: FloatArray
    L: FloatArray
    beta: float
    xi: float
    P: FloatArray


@dataclass(frozen=True)
class Theorem2Result:
    """Largest h (s) with Θ > 0, or h_max_s = 0.0, certificate None and a ``reason``.

    best_necessary_margin: the largest value found, over all starts, of
    λ_min(Q^{-1/2}(Q − τ(1+ξ)D − Y/τ)Q^{-1/2}) maximised over τ — a necessary condition for Θ > 0
    (it drops −βḠ); ≤ 0 means no β, h can work for that (Q, D, L, ξ).
    """

    h_max_s: float
    lambda_min: float | None
    certificate: Certificate2 | None
    starts: int
    agreeing_starts: int
    reason: str | None = None
    best_necessary_margin: float | None = None
    kbar: float = 0.0
    tau: float = math.nan
    """τ* = h²/β of the search optimum (L = τ*·M); used to re-certify smaller h."""


# --------------------------------------------------------------------------- validation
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


def _common_axes(k1: FloatArray, k2: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray] | None:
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


# --------------------------------------------------------------------------- Lemma 1 kernel
def omega_poly(j: int, lam: int) -> tuple[float, Polynomial]:
    """(C, p) with Ω_j(ς, ψ) = C/ς^(j+1)·p(−ψ/ς), eq. (omega)."""
    if not (isinstance(lam, (int, np.integer)) and 0 <= j <= lam):
        raise ConfigError("lam", lam, f"Λ must be an integer >= j = {j}")
    c = factorial(lam + 1 + j) / (factorial(j) * factorial(lam - j))
    coef = [(-1) ** k * factorial(lam + 1 + k) / ((j + k + 1) * factorial(lam - k) * factorial(k) ** 2) for k in range(lam + 1)]
    return float(c), Polynomial(coef)


def ad2_integral(lam: int, varsigma: float) -> float:
    """∫_{-ς}^{0} Ω_1(ς, ψ)² dψ = C²/ς³ ∫_0^1 p(x)² dx, integrated exactly in rational arithmetic.

    (The alternating coefficients of p cancel heavily for larger Λ; exact fractions avoid the
    ~1e-11 relative roundoff of a floating-point polynomial product.)
    """
    if not (varsigma > 0.0 and math.isfinite(varsigma)):
        raise ConfigError("varsigma", varsigma, "estimation window ς must be a finite number > 0 s")
    omega_poly(1, lam)  # validates Λ
    c = Fraction(factorial(lam + 2), factorial(lam - 1))
    a = [Fraction((-1) ** k * factorial(lam + 1 + k), (k + 2) * factorial(lam - k) * factorial(k) ** 2) for k in range(lam + 1)]
    integral01 = sum(a[i] * a[j] / (i + j + 1) for i in range(lam + 1) for j in range(lam + 1))
    return float(c * c * integral01) / varsigma**3


def kbar_of(lam: int, varsigma: float) -> float:
    """κ̄ = ς∫A_d² (so F̄ = (h²/β D + L)κ̄); κ̄ ∝ 1/ς² (192/ς² for Λ = 2); 0 for ς = inf."""
    if varsigma == math.inf:
        omega_poly(1, lam)
        return 0.0
    return varsigma * ad2_integral(lam, varsigma)


# --------------------------------------------------------------------------- system matrices (search side)
@dataclass(frozen=True)
class _Sys:
    a: FloatArray
    a1: FloatArray
    b1: FloatArray
    bbar: FloatArray
    bbrv: FloatArray


def _sys(k1: FloatArray, k2: FloatArray) -> _Sys:
    n = k1.shape[0]
    z, i = np.zeros((n, n)), np.eye(n)
    a1 = np.block([[z, i], [z, z]])
    b1 = np.block([[z, z], [-k1, -k2]])
    bbar = np.block([[z, z], [k2, z]])
    bbrv = np.block([[z, z], [z, k2]])
    return _Sys(a1 + b1, a1, b1, bbar, bbrv)


def _sym(m: FloatArray) -> FloatArray:
    return 0.5 * (m + m.T)


def _inv_chol(m: FloatArray) -> FloatArray:
    return np.linalg.inv(np.linalg.cholesky(m))


def psi_matrix(k1: FloatArray, k2: FloatArray, h_s: float, cert: Certificate1) -> FloatArray:
    """Ψ of eq. (delay value) for the certificate (search-side builder; P recomputed from Q)."""
    s = _sys(k1, k2)
    p = lyapunov_p(s.a, cert.Q)
    di = np.linalg.inv(cert.D)
    e = cert.beta * p @ s.b1 @ (s.a1 @ di @ s.a1.T + s.b1 @ di @ s.b1.T + di) @ s.b1.T @ p
    t = h_s * h_s / cert.beta
    z = np.zeros_like(cert.Q)
    return _sym(np.block([[cert.Q - e - (1 + cert.xi) * t * cert.D, z], [z, (cert.xi - 1) * t * cert.D]]))


def theta_matrix(k1: FloatArray, k2: FloatArray, kbar: float, h_s: float, cert: Certificate2) -> FloatArray:
    """Θ of eq. (delay value 1) (search-side builder; P recomputed from Q; κ̄ = ς∫A_d²)."""
    s = _sys(k1, k2)
    p = lyapunov_p(s.a, cert.Q)
    di = np.linalg.inv(cert.D)
    ebar = cert.beta * p @ s.b1 @ (s.a1 @ di @ s.a1.T + s.b1 @ di @ s.b1.T + di + s.bbar @ di @ s.bbar.T) @ s.b1.T @ p
    t = h_s * h_s / cert.beta
    fbar = (t * cert.D + cert.L) * kbar
    z = np.zeros_like(cert.Q)
    return _sym(
        np.block(
            [
                [cert.Q - ebar - (1 + cert.xi) * t * cert.D, p @ s.bbrv, p @ s.bbar],
                [s.bbrv.T @ p, (cert.xi - 1) * t * cert.D - fbar, z],
                [s.bbar.T @ p, z, cert.L],
            ]
        )
    )


# --------------------------------------------------------------------------- parameterisation
class _Chol:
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
        c = np.linalg.cholesky(_sym(m))
        vals = c[self._rows, self._cols].copy()
        vals[self._diag] = np.log(np.abs(vals[self._diag]))
        return vals


# --------------------------------------------------------------------------- Theorem 1 search
def _t1_inner(s: _Sys, q: FloatArray, d: FloatArray, xi: float) -> tuple[float, float]:
    """(h², β*) maximising h²(β) = β μ(β)/(1+ξ) for fixed Q, D (0, nan if degenerate)."""
    try:
        p = lyapunov_p(s.a, q)
        di = np.linalg.inv(d)
        g = _sym(p @ s.b1 @ (s.a1 @ di @ s.a1.T + s.b1 @ di @ s.b1.T + di) @ s.b1.T @ p)
        lq = _inv_chol(q)
        lam_g = float(np.linalg.eigvalsh(_sym(lq @ g @ lq.T))[-1])
        ld = _inv_chol(d)
    except np.linalg.LinAlgError:
        return 0.0, math.nan
    if not lam_g > 0.0 or not math.isfinite(lam_g):
        return 0.0, math.nan
    beta0 = 1.0 / lam_g
    qd = _sym(ld @ q @ ld.T)
    gd = _sym(ld @ g @ ld.T)

    def neg(u: float) -> float:
        b = beta0 * math.exp(u)
        return -b * float(np.linalg.eigvalsh(qd - b * gd)[0])

    r = minimize_scalar(neg, bounds=(math.log(0.25) - 1e-3, 0.0), method="bounded", options={"xatol": 1e-9})
    return max(0.0, -float(r.fun)) / (1.0 + xi), beta0 * math.exp(float(r.x))


def _nelder_mead(fun: Callable[[FloatArray], float], x0: FloatArray, max_evals: int) -> tuple[FloatArray, float]:
    """Nelder–Mead with one restart from its own result (escapes collapsed simplices)."""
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


def _starts(size: int, count: int, seed: int) -> list[FloatArray]:
    rng = np.random.default_rng(seed)
    out = [np.zeros(size)]
    out += [rng.normal(0.0, 1.0, size) for _ in range(max(0, count - 1))]
    return out


def _bisect_h(passes: Callable[[float], bool], h_ok: float, h_bad: float) -> tuple[float, float]:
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
class _Reduced:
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
        return _sym(t.T @ z @ t)


def _reduce(k1: FloatArray, k2: FloatArray) -> _Reduced:
    n = k1.shape[0]
    axes = _common_axes(k1, k2)
    if axes is None:
        return _Reduced("full", (), (), np.eye(n))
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
    return _Reduced("axis", tuple(pairs), tuple(index), u)


def _t1_objective(s: _Sys, cq: _Chol, cd: _Chol, xi: float) -> Callable[[FloatArray], float]:
    def f(x: FloatArray) -> float:
        h2, _ = _t1_inner(s, cq.matrix(x[: cq.size]), cd.matrix(x[cq.size :]), xi)
        return -math.log(h2) if h2 > 0.0 else 1e3

    return f


def _t1_search(
    k1: FloatArray, k2: FloatArray, kind: str, starts: int, seed: int, xi: float, max_evals: int | None
) -> tuple[FloatArray, FloatArray, float, FloatArray]:
    """Multi-start search for one (sub)problem: (Q, D, β, h per start), Q and D normalised."""
    m = k1.shape[0]
    s = _sys(k1, k2)
    cq, cd = _Chol(m, kind, True), _Chol(m, kind, True)
    evals = max_evals if max_evals is not None else 400 * (cq.size + cd.size) + 400
    obj = _t1_objective(s, cq, cd, xi)
    results = [_nelder_mead(obj, x0, evals) for x0 in _starts(cq.size + cd.size, starts, seed)]
    hs = np.array([math.sqrt(math.exp(-f)) if f < 1e3 else 0.0 for _, f in results])
    xb = results[int(np.argmax(hs))][0]
    q, d = cq.matrix(xb[: cq.size]), cd.matrix(xb[cq.size :])
    q, d = q / np.linalg.norm(q, 2), d / np.linalg.norm(d, 2)
    _, beta = _t1_inner(s, q, d, xi)
    return q, d, beta, hs


def _agreeing(hs: FloatArray) -> int:
    return int(np.sum(hs >= (1.0 - AGREE_REL) * float(np.max(hs))))


def theorem1_h_max(
    k1: object,
    k2: object,
    *,
    starts: int = 6,
    seed: int = 0,
    xi: float = XI_THEOREM1,
    refine_full: bool = False,
    max_evals: int | None = None,
) -> Theorem1Result:
    """Largest h with Ψ > 0 (Theorem 1) and its certificate.

    Search: Q, D as normalised Cholesky factors, β by the 1-D concave inner problem, ``starts``
    Nelder–Mead starts (identity + seeded random), each restarted once. Commuting symmetric gains
    are decoupled into axes: each distinct axis is a 2x2 problem, h_max is the smallest axis value
    and the certificate is block-diagonal in the axis coordinates, with each axis's D rescaled by
    β/β_axis so that one β serves all axes (exact: (D, β) → (dD, βd) leaves Ψ unchanged).
    Otherwise full 2n x 2n Q, D are searched. refine_full: afterwards search full 2n x 2n Q, D
    from the best certificate (kept only if it improves). starts/agreeing_starts refer to the
    binding axis (or the full problem).
    """
    k1a, k2a = validate_gains(k1, k2)
    if not (xi > 1.0 and math.isfinite(xi)):
        raise ConfigError("xi", xi, "Theorem 1 needs a finite ξ > 1")
    if not (isinstance(starts, int) and starts >= 1):
        raise ConfigError("starts", starts, "need at least one search start")
    red = _reduce(k1a, k2a)
    s_full = _sys(k1a, k2a)
    if red.kind == "axis":
        per = [_t1_search(np.array([[a]]), np.array([[b]]), "axis", starts, seed, xi, max_evals) for a, b in red.pairs]
        hb = [float(np.max(r[3])) for r in per]
        j = int(np.argmin(hb))
        beta_c = per[j][2]
        q_full = red.lift([r[0] for r in per])
        d_full = red.lift([r[1] * (beta_c / r[2]) for r in per])
        hs = per[j][3]
        method = f"decoupled into {len(red.pairs)} distinct axis problem(s), 2x2 Q, D (4 parameters each), Nelder-Mead x{starts}"
    else:
        q_full, d_full, _, hs = _t1_search(k1a, k2a, "full", starts, seed, xi, max_evals)
        method = f"full {2 * k1a.shape[0]}x{2 * k1a.shape[0]} Cholesky Q, D, Nelder-Mead x{starts}"
    h_best = float(np.max(hs))
    if not h_best > 0.0:  # pragma: no cover - A Hurwitz always admits a small h
        raise ConfigError("k1,k2", [k1a.tolist(), k2a.tolist()], "Theorem 1 search found no admissible h > 0")
    if refine_full:
        n = k1a.shape[0]
        fq, fd = _Chol(n, "full", True), _Chol(n, "full", True)
        x0 = np.concatenate([fq.encode(q_full), fd.encode(d_full)])
        xr, fr = _nelder_mead(_t1_objective(s_full, fq, fd, xi), x0, 400 * (fq.size + fd.size) + 400)
        h_ref = math.sqrt(math.exp(-fr)) if fr < 1e3 else 0.0
        method += f"; full {2 * n}x{2 * n} refinement: h {h_best:.9g} -> {h_ref:.9g}"
        if h_ref > h_best * (1.0 + 1e-9):
            q_full, d_full = fq.matrix(xr[: fq.size]), fd.matrix(xr[fq.size :])
            h_best = h_ref
    q_full = q_full / np.linalg.norm(q_full, 2)
    d_full = d_full / np.linalg.norm(d_full, 2)
    h2, beta = _t1_inner(s_full, q_full, d_full, xi)
    cert = Certificate1(Q=q_full, D=d_full, beta=float(beta), xi=float(xi), P=lyapunov_p(s_full.a, q_full))
    thr = FEASIBILITY_REL * float(np.linalg.norm(q_full, 2))
    nn = q_full.shape[0]

    def binding(h: float) -> float:
        return float(np.linalg.eigvalsh(psi_matrix(k1a, k2a, h, cert)[:nn, :nn])[0])

    h_star = math.sqrt(h2)
    lo, hi = 0.5 * h_star, 1.5 * h_star
    while not binding(lo) > thr:
        lo *= 0.5
    while binding(hi) > thr:
        hi *= 1.5
    lo, hi = _bisect_h(lambda h: binding(h) > thr, lo, hi)
    return Theorem1Result(
        h_max_s=float(lo),
        lambda_min=float(np.linalg.eigvalsh(psi_matrix(k1a, k2a, lo, cert))[0]),
        certificate=cert,
        starts=len(hs),
        agreeing_starts=_agreeing(hs),
        lambda_min_binding=binding(lo),
        h_fail_s=float(hi),
        method=method,
    )


# --------------------------------------------------------------------------- Theorem 2 search
def _obstructed(k1a: FloatArray, k2a: FloatArray) -> bool:
    """True when A + B̆ is not Hurwitz, so no Θ > 0 exists (see ``theorem2_obstruction``)."""
    s = _sys(k1a, k2a)
    return bool(np.max(np.linalg.eigvals(s.a + s.bbrv).real) >= -1e-12)


def theorem2_obstruction(k1: object, k2: object) -> str:
    """Why Θ > 0 has no solution, for any h, ς, Λ, Q, D, L, β, ξ (a proof, checked numerically).

    With v = (x, −x, 0): vᵀΘv = xᵀ(Θ11 − 2PB̆ + Θ22)x ≤ xᵀ(Q − PB̆ − B̆ᵀP − 2h²/β·D)x, because
    Ē ≥ 0, F̄ ≥ 0. So Θ > 0 ⇒ R := −((A+B̆)ᵀP + P(A+B̆)) > 0 with P > 0. Then
    tr(P⁻¹R) = −2 tr(A+B̆) must be > 0, but A + B̆ = [[0, I], [−K1, 0]] has trace 0.
    """
    k1a, k2a = validate_gains(k1, k2)
    s = _sys(k1a, k2a)
    abr = s.a + s.bbrv
    return (
        "Theorem 2 as printed is infeasible for every K1, K2, h, ς and Λ: testing Θ with (x, -x, 0) "
        "shows Θ > 0 implies -((A+B̆)ᵀP + P(A+B̆)) > 0 with P > 0, i.e. A + B̆ = [[0, I], [-K1, 0]] "
        f"would have to be Hurwitz, but its trace is {float(np.trace(abr)):.3g} "
        f"(eigenvalues' largest real part {float(np.max(np.linalg.eigvals(abr).real)):.3g}); "
        "no h > 0 is admissible"
    )


def _t2_inner(s: _Sys, q: FloatArray, w: FloatArray, mm: FloatArray, gam: float, kbar: float) -> tuple[float, float, float, float]:
    """(h², β*, τ*, necessary margin) for fixed Q, W, M, γ (D = (W + κ̄M)/γ, ξ = 1 + κ̄ + γ).

    necessary margin: max_τ λ_min(Q^{-1/2}(Q − τX − Y/τ)Q^{-1/2}); h² = 0 when it is <= 0.
    """
    d = (w + kbar * mm) / gam
    xi = 1.0 + kbar + gam
    try:
        p = lyapunov_p(s.a, q)
        di = np.linalg.inv(d)
        sb = s.a1 @ di @ s.a1.T + s.b1 @ di @ s.b1.T + di + s.bbar @ di @ s.bbar.T
        g = _sym(p @ s.b1 @ sb @ s.b1.T @ p)
        x = (1.0 + xi) * d
        y = _sym(p @ s.bbrv @ np.linalg.inv(w) @ s.bbrv.T @ p + p @ s.bbar @ np.linalg.inv(mm) @ s.bbar.T @ p)
        lq = _inv_chol(q)
    except np.linalg.LinAlgError:
        return 0.0, math.nan, math.nan, -math.inf
    xq, yq, gq = _sym(lq @ x @ lq.T), _sym(lq @ y @ lq.T), _sym(lq @ g @ lq.T)
    t_lo = max(float(np.linalg.eigvalsh(yq)[-1]), 1e-300)
    t_hi = 1.0 / float(np.linalg.eigvalsh(xq)[-1])
    eye = np.eye(q.shape[0])
    a, b = math.log(min(t_lo, t_hi)) - 1.0, math.log(max(t_lo, t_hi)) + 1.0

    def ext(u: float) -> float:
        t = math.exp(u)
        r = eye - t * xq - yq / t
        gmin = float(np.linalg.eigvalsh(r)[0])
        if gmin <= 0.0:
            return -gmin
        li = _inv_chol(r)
        return -t / float(np.linalg.eigvalsh(_sym(li @ gq @ li.T))[-1])

    res = minimize_scalar(ext, bounds=(a, b), method="bounded", options={"xatol": 1e-10})
    tau = math.exp(float(res.x))
    if float(res.fun) < 0.0:
        r = eye - tau * xq - yq / tau
        li = _inv_chol(r)
        beta = 1.0 / float(np.linalg.eigvalsh(_sym(li @ gq @ li.T))[-1])
        return -float(res.fun), beta, tau, float(np.linalg.eigvalsh(r)[0])
    return 0.0, math.nan, tau, -float(res.fun)


class _T2Problem:
    """Theorem 2 search in m-axis ('axis') or full coordinates: x = [Q, W, M Cholesky, log γ]."""

    def __init__(self, k1: FloatArray, k2: FloatArray, kind: str, kbar: float) -> None:
        m = k1.shape[0]
        self.s = _sys(k1, k2)
        self.kbar = kbar
        self.cq, self.cw, self.cm = _Chol(m, kind, True), _Chol(m, kind, True), _Chol(m, kind, False)
        self.sizes = np.cumsum([self.cq.size, self.cw.size, self.cm.size])
        self.dim = int(self.sizes[-1]) + 1

    def unpack(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        a, b, c = self.sizes
        return self.cq.matrix(x[:a]), self.cw.matrix(x[a:b]), self.cm.matrix(x[b:c]), math.exp(float(np.clip(x[-1], -60.0, 60.0)))

    def encode(self, q: FloatArray, w: FloatArray, mm: FloatArray, gam: float) -> FloatArray:
        return np.concatenate([self.cq.encode(q), self.cw.encode(w), self.cm.encode(mm), [math.log(gam)]])

    def objective(self, x: FloatArray) -> float:
        h2, _, _, marg = _t2_inner(self.s, *self.unpack(x), self.kbar)
        if h2 > 0.0:
            return -math.log(h2)
        return 1e3 - (marg if math.isfinite(marg) else -1e3)

    def run(self, x_starts: list[FloatArray], max_evals: int | None) -> list[tuple[FloatArray, float]]:
        evals = max_evals if max_evals is not None else 300 * self.dim + 400
        return [_nelder_mead(self.objective, x0, evals) for x0 in x_starts]


def _t2_random_starts(dim: int, starts: int, seed: int, kbar: float) -> list[FloatArray]:
    xs = _starts(dim, starts, seed)
    for x0 in xs:
        x0[-1] += math.log(max(1.0, kbar))  # γ = ξ − 1 − κ̄ on the scale of κ̄
    return xs


def _h_of(f: float) -> float:
    return math.sqrt(math.exp(-min(f, 700.0))) if f < 1e3 else 0.0


def theorem2_h_max(
    k1: object,
    k2: object,
    lam: int = 2,
    varsigma: float = 0.03,
    *,
    starts: int = 4,
    seed: int = 0,
    max_evals: int | None = None,
    search_when_obstructed: bool = False,
) -> Theorem2Result:
    """Largest h with Θ > 0 (Theorem 2), or h_max_s = 0.0 with a reason (never raises for that).

    When the analytic obstruction of ``theorem2_obstruction`` applies (A + B̆ not Hurwitz, which
    is every gain as printed) the result is returned at once with starts = 0, unless
    ``search_when_obstructed`` asks for the numerical search anyway (the tests do, to show the
    search agrees with the proof).

    varsigma may be math.inf (the F̄ → 0 limit). Search parameters: Q, W = (ξ−1−κ̄)D − κ̄M, M = L/τ
    (Cholesky factors) and γ = ξ − 1 − κ̄ > 0, so D = (W + κ̄M)/γ and every point satisfies
    Θ22 > 0; the inner 1-D problem in τ = h²/β gives the best β, h. Commuting symmetric gains
    are first searched per distinct axis (block-diagonal certificates); if every axis is feasible
    the axes are searched jointly (common ξ) from those solutions. When nothing is found the reason
    quotes the analytic obstruction of ``theorem2_obstruction``.
    """
    k1a, k2a = validate_gains(k1, k2)
    if not varsigma > 0.0:
        raise ConfigError("varsigma", varsigma, "estimation window ς must be > 0 s")
    if not (isinstance(starts, int) and starts >= 1):
        raise ConfigError("starts", starts, "need at least one search start")
    kbar = kbar_of(lam, varsigma)
    if not search_when_obstructed and _obstructed(k1a, k2a):
        return Theorem2Result(
            h_max_s=0.0, lambda_min=None, certificate=None, starts=0, agreeing_starts=0,
            reason=theorem2_obstruction(k1a, k2a), best_necessary_margin=None, kbar=kbar,
        )
    red = _reduce(k1a, k2a)

    def infeasible(results: list[tuple[FloatArray, float]], where: str) -> Theorem2Result:
        marg = max(1e3 - f for _, f in results)
        return Theorem2Result(
            h_max_s=0.0,
            lambda_min=None,
            certificate=None,
            starts=len(results),
            agreeing_starts=len(results),
            reason=f"the search ({where}, {len(results)} starts) found no Θ > 0; best necessary-condition margin "
            f"{marg:.3g} <= 0. " + theorem2_obstruction(k1a, k2a),
            best_necessary_margin=marg,
            kbar=kbar,
        )

    if red.kind == "axis":
        per = []
        for a, b in red.pairs:
            prob = _T2Problem(np.array([[a]]), np.array([[b]]), "axis", kbar)
            res = prob.run(_t2_random_starts(prob.dim, starts, seed, kbar), max_evals)
            if all(f >= 1e3 for _, f in res):
                return infeasible(res, f"axis k1={a:.6g}, k2={b:.6g}")
            per.append((prob, res))
        if len(per) == 1:
            prob, results = per[0]
            xb = min(results, key=lambda r: r[1])[0]
            q, w, mm, gam = prob.unpack(xb)
            lift = lambda mat: red.lift([mat])  # noqa: E731
        else:
            m = len(red.pairs)
            joint = _T2Problem(np.diag([p[0] for p in red.pairs]), np.diag([p[1] for p in red.pairs]), "axis", kbar)
            parts = [pr.unpack(min(rs, key=lambda r: r[1])[0]) for pr, rs in per]
            x0 = joint.encode(
                *(_block_diag_axes([pt[i] for pt in parts]) for i in range(3)),
                min(parts, key=lambda pt: pt[3])[3],
            )
            results = joint.run([x0] + _t2_random_starts(joint.dim, starts - 1, seed, kbar), max_evals)
            if all(f >= 1e3 for _, f in results):
                return infeasible(results, f"{m} axes jointly")
            q, w, mm, gam = joint.unpack(min(results, key=lambda r: r[1])[0])
            prob = joint

            def lift(mat: FloatArray) -> FloatArray:
                return red.lift([mat[np.ix_([j, m + j], [j, m + j])] for j in range(m)])

    else:
        prob = _T2Problem(k1a, k2a, "full", kbar)
        results = prob.run(_t2_random_starts(prob.dim, starts, seed, kbar), max_evals)
        if all(f >= 1e3 for _, f in results):
            return infeasible(results, "full matrices")
        q, w, mm, gam = prob.unpack(min(results, key=lambda r: r[1])[0])
        lift = lambda mat: mat  # noqa: E731
    hs = np.array([_h_of(f) for _, f in results])
    _, beta, tau, _ = _t2_inner(prob.s, q, w, mm, gam, kbar)
    beta *= 1.0 - _BETA_BACKOFF
    q_full, w_full, m_full = lift(q), lift(w), lift(mm)
    d_full = (w_full + kbar * m_full) / gam
    cert = Certificate2(
        Q=q_full, D=d_full, L=tau * m_full, beta=float(beta), xi=float(1.0 + kbar + gam), P=lyapunov_p(_sys(k1a, k2a).a, q_full)
    )
    thr = FEASIBILITY_REL * float(np.linalg.norm(q_full, 2))

    def lam_min(h: float) -> float:
        return float(np.linalg.eigvalsh(theta_matrix(k1a, k2a, kbar, h, cert))[0])

    h_ok = math.sqrt(beta * tau)
    if not lam_min(h_ok) > thr:  # pragma: no cover - numerical safety
        return Theorem2Result(0.0, None, None, len(results), 0, "the search optimum failed the Θ re-check", None, kbar)
    hi = h_ok * 1.01
    while lam_min(hi) > thr:
        hi *= 1.5
    lo, _ = _bisect_h(lambda h: lam_min(h) > thr, h_ok, hi)
    return Theorem2Result(
        h_max_s=float(lo),
        lambda_min=lam_min(lo),
        certificate=cert,
        starts=len(results),
        agreeing_starts=_agreeing(hs),
        best_necessary_margin=None,
        kbar=kbar,
        tau=tau,
    )


def _block_diag_axes(blocks: list[FloatArray]) -> FloatArray:
    """2m x 2m matrix in [positions; velocities] order from one 2x2 block per axis."""
    m = len(blocks)
    out = np.zeros((2 * m, 2 * m))
    for j, b in enumerate(blocks):
        out[np.ix_([j, m + j], [j, m + j])] = b
    return out


def theorem2_admissible(k1: object, k2: object, lam: int, varsigma: float, h_s: float, **search: object) -> tuple[bool, Certificate2 | None]:
    """Is h_s admissible for Theorem 2? (True, certificate valid at h_s) or (False, None).

    For fixed (Q, W, M, γ) the feasible (β, τ) set is convex and contains points with βτ → 0, so
    every h below the searched h_max is admissible: the certificate at h_s keeps τ* and sets
    β = h_s²/τ*, L = τ*M (strictly inside).
    """
    if not (h_s > 0.0 and math.isfinite(h_s)):
        raise ConfigError("h_s", h_s, "sampling interval must be a finite number > 0 s")
    res = theorem2_h_max(k1, k2, lam, varsigma, **search)  # type: ignore[arg-type]
    if res.certificate is None or h_s > res.h_max_s:
        return False, None
    c = res.certificate
    cert = Certificate2(Q=c.Q, D=c.D, L=c.L, beta=float(h_s * h_s / res.tau), xi=c.xi, P=c.P)
    k1a, k2a = validate_gains(k1, k2)
    ok = float(np.linalg.eigvalsh(theta_matrix(k1a, k2a, res.kbar, h_s, cert))[0]) > 0.0
    return (True, cert) if ok else (False, None)


def theorem2_best_varsigma(k1: object, k2: object, lam: int, h_s: float, *, varsigma_max: float = 1e3, **search: object) -> tuple[float, float]:
    """(ς, margin): the *smallest* window ς >= Λ·h_s for which h_s is admissible, margin = h_max(ς)/h_s − 1.

    h_max(ς) is non-decreasing in ς (F̄ ∝ κ̄ ∝ 1/ς² only ever shrinks Θ22), so maximising h_max
    or the feasibility margin over ς is degenerate (the supremum is ς → ∞); the useful answer is
    the shortest window — the least estimation lag — that the theorem still admits. If h_s is not
    admissible even for ς → ∞, returns (math.inf, h_max(∞)/h_s − 1), i.e. margin −1 when h_max = 0
    (always the case for Theorem 2 as printed, see ``theorem2_obstruction``).
    """
    if not (h_s > 0.0 and math.isfinite(h_s)):
        raise ConfigError("h_s", h_s, "sampling interval must be a finite number > 0 s")
    lim = theorem2_h_max(k1, k2, lam, math.inf, **search)  # type: ignore[arg-type]
    if lim.h_max_s < h_s:
        return math.inf, lim.h_max_s / h_s - 1.0
    def h_of(vs: float) -> float:
        return theorem2_h_max(k1, k2, lam, vs, **search).h_max_s  # type: ignore[arg-type]

    lo, hi = max(lam * h_s, 1e-9), varsigma_max
    h_lo = h_of(lo)
    if h_lo >= h_s:
        return lo, h_lo / h_s - 1.0
    h_hi = h_of(hi)
    if h_hi < h_s:
        return math.inf, lim.h_max_s / h_s - 1.0
    while hi / lo > 1.0 + 1e-4:
        mid = math.sqrt(lo * hi)
        h_mid = h_of(mid)
        if h_mid >= h_s:
            hi, h_hi = mid, h_mid
        else:
            lo = mid
    return hi, h_hi / h_s - 1.0


# --------------------------------------------------------------------------- exact delay margin
def axis_delay_margin(k1: float, k2: float) -> float:
    """Delay margin of s² + (k2 s + k1)e^{−sh} = 0 (k1, k2 > 0), s.

    At a crossing s = jω: e^{−jωh} = ω²/(k1 + j k2 ω); |·| = 1 gives ω⁴ = k2²ω² + k1², i.e.
    ω² = (k2² + √(k2⁴ + 4k1²))/2, the only crossing frequency, and the phase gives
    ωh = arg(k1 + j k2 ω) + 2πm, smallest positive: θ = atan2(k2 ω, k1) ∈ (0, π/2).
    With a single crossing frequency every crossing is from left to right, and at h = 0 the
    roots of s² + k2 s + k1 are stable, so h* = θ/ω.
    """
    if not (k1 > 0.0 and k2 > 0.0 and math.isfinite(k1) and math.isfinite(k2)):
        raise ConfigError("k1,k2", (k1, k2), "per-axis gains must be finite and > 0")
    w = math.sqrt(0.5 * (k2 * k2 + math.sqrt(k2**4 + 4.0 * k1 * k1)))
    return math.atan2(k2 * w, k1) / w


def exact_delay_margin(k1: object, k2: object) -> float:
    """Exact delay margin (s) of ë = −K2 ė(t−h) − K1 e(t−h): min over the common axes of K1, K2.

    Only for symmetric PD gains that commute (simultaneously diagonalisable); otherwise ConfigError.
    """
    k1a, k2a = validate_gains(k1, k2)
    axes = _common_axes(k1a, k2a)
    if axes is None:
        raise ConfigError(
            "k1,k2",
            [k1a.tolist(), k2a.tolist()],
            "exact delay margin is only computed for symmetric gains that commute (K1 K2 = K2 K1)",
        )
    _, l1, l2 = axes
    return min(axis_delay_margin(float(a), float(b)) for a, b in zip(l1, l2))


# --------------------------------------------------------------------------- independent checkers
def _lyap_kron(a: FloatArray, q: FloatArray) -> FloatArray:
    """P solving AᵀP + PA = −Q via vec: (I ⊗ Aᵀ + Aᵀ ⊗ I) vec(P) = −vec(Q) (column-major vec)."""
    nn = a.shape[0]
    eye = np.identity(nn)
    lhs = np.kron(eye, a.T) + np.kron(a.T, eye)
    vec_p = np.linalg.solve(lhs, -np.asarray(q, float).reshape(-1, order="F"))
    p = vec_p.reshape((nn, nn), order="F")
    return (p + p.T) / 2.0


def _check_parts(k1: object, k2: object) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    g1 = np.array(k1, dtype=float)
    g2 = np.array(k2, dtype=float)
    n = g1.shape[0]
    a1 = np.zeros((2 * n, 2 * n))
    a1[:n, n:] = np.identity(n)
    b1 = np.zeros((2 * n, 2 * n))
    b1[n:, :n] = -g1
    b1[n:, n:] = -g2
    bmat = np.vstack([np.zeros((n, n)), np.identity(n)])
    bbar = bmat @ np.hstack([g2, np.zeros((n, n))])
    bbrv = bmat @ np.hstack([np.zeros((n, n)), g2])
    return a1, b1, bbar, bbrv, a1 + b1


def check_certificate1(k1: object, k2: object, h_s: float, cert: Certificate1) -> float:
    """λ_min(Ψ) rebuilt from scratch (P from Q by a Kronecker solve; cert.P is not used)."""
    a1, b1, _, _, a = _check_parts(k1, k2)
    q = np.asarray(cert.Q, float)
    dm = np.asarray(cert.D, float)
    if min(np.linalg.eigvalsh((q + q.T) / 2)[0], np.linalg.eigvalsh((dm + dm.T) / 2)[0]) <= 0 or cert.beta <= 0 or cert.xi <= 1:
        return -math.inf
    p = _lyap_kron(a, q)
    dinv = np.linalg.solve(dm, np.identity(dm.shape[0]))
    mid = a1.dot(dinv).dot(a1.T) + b1.dot(dinv).dot(b1.T) + dinv
    e = cert.beta * p.dot(b1).dot(mid).dot(b1.T).dot(p)
    k = h_s**2 / cert.beta
    nn = q.shape[0]
    psi = np.zeros((2 * nn, 2 * nn))
    psi[:nn, :nn] = q - e - (1.0 + cert.xi) * k * dm
    psi[nn:, nn:] = (cert.xi - 1.0) * k * dm
    return float(np.linalg.eigvalsh((psi + psi.T) / 2.0).min())


def check_certificate2(k1: object, k2: object, lam: int, varsigma: float, h_s: float, cert: Certificate2) -> float:
    """λ_min(Θ) rebuilt from scratch (P by a Kronecker solve, ∫A_d² by Gauss–Legendre quadrature)."""
    a1, b1, bbar, bbrv, a = _check_parts(k1, k2)
    q, dm, lm = (np.asarray(x, float) for x in (cert.Q, cert.D, cert.L))
    if cert.beta <= 0 or cert.xi <= 1:
        return -math.inf
    if varsigma == math.inf:
        ad2 = 0.0
    else:
        nodes, wts = np.polynomial.legendre.leggauss(lam + 2)  # exact for degree 2Λ <= 2(Λ+2)−1
        psi = -0.5 * varsigma * (nodes + 1.0)  # [-ς, 0]
        c = factorial(lam + 2) / math.factorial(lam - 1)
        x = -psi / varsigma
        om = sum((-1) ** k * factorial(lam + 1 + k) / ((k + 2) * factorial(lam - k) * factorial(k) ** 2) * x**k for k in range(lam + 1))
        om = c / varsigma**2 * om
        ad2 = varsigma * float(np.sum(0.5 * varsigma * wts * om**2))
    p = _lyap_kron(a, q)
    dinv = np.linalg.solve(dm, np.identity(dm.shape[0]))
    mid = a1.dot(dinv).dot(a1.T) + b1.dot(dinv).dot(b1.T) + dinv + bbar.dot(dinv).dot(bbar.T)
    ebar = cert.beta * p.dot(b1).dot(mid).dot(b1.T).dot(p)
    k = h_s**2 / cert.beta
    fbar = (k * dm + lm) * ad2
    nn = q.shape[0]
    th = np.zeros((3 * nn, 3 * nn))
    th[:nn, :nn] = q - ebar - (1.0 + cert.xi) * k * dm
    th[:nn, nn : 2 * nn] = p.dot(bbrv)
    th[:nn, 2 * nn :] = p.dot(bbar)
    th[nn : 2 * nn, :nn] = bbrv.T.dot(p)
    th[nn : 2 * nn, nn : 2 * nn] = (cert.xi - 1.0) * k * dm - fbar
    th[2 * nn :, :nn] = bbar.T.dot(p)
    th[2 * nn :, 2 * nn :] = lm
    return float(np.linalg.eigvalsh((th + th.T) / 2.0).min())
