"""Theorem 1 of Roy & Kar (TDC, eq. delay value): the largest h with Ψ > 0 and its certificate.

Ψ = diag(Q − E − (1+ξ)h²/β·D, (ξ−1)h²/β·D) > 0 with
E = β·P B1 (A1 D⁻¹ A1ᵀ + B1 D⁻¹ B1ᵀ + D⁻¹) B1ᵀ P. The (2,2) block is positive for any ξ > 1,
so ξ → 1⁺ (``XI_THEOREM1`` = 1 + 1e-6) and the binding block is Ψ11. Write G = P B1 S B1ᵀ P.
Homogeneity: (Q, β) → (cQ, β/c) and (D, β) → (dD, βd) leave the condition unchanged, so Q and D
are normalised (first Cholesky entry fixed to 1). For fixed (Q, D):

    h²(β) = β·μ(β)/(1+ξ),   μ(β) = λ_min(D^{-1/2}(Q − βG)D^{-1/2})   (a generalised eigenvalue)

μ is concave and decreasing, so log h²(β) is concave: one maximiser, which lies in
[β₀/4, β₀] with β₀ = 1/λ_max(Q^{-1/2} G Q^{-1/2}) (μ(β₀) = 0). A bounded Brent search finds it.
Q and D are then searched (Nelder–Mead, several starts, one restart each), and the final
certificate is fixed and h bisected so that it passes at ``h_max_s`` and fails just above.

Scope (see the README's *Theory*): the theorem treats σ1, which contains (M̂⁻¹M̂_h − I)u_h, as
bounded, so its h_max depends on K1, K2 only: not on M̂/M, the input latency or the estimator.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from controller.errors import ConfigError
from controller.matrices import FloatArray, lyapunov_p
from controller.theory.lmi import (
    FEASIBILITY_REL,
    CholParam,
    SysMatrices,
    agreeing,
    bisect_h,
    inv_chol,
    nelder_mead,
    random_starts,
    reduce_axes,
    sym,
    sys_matrices,
    validate_gains,
)
from controller.theory.scalar import fminbound

XI_THEOREM1 = 1.0 + 1e-6
"""ξ used for Theorem 1: any ξ > 1 makes Ψ22 > 0; ξ → 1⁺ is best for Ψ11."""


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


def psi_matrix(k1: FloatArray, k2: FloatArray, h_s: float, cert: Certificate1) -> FloatArray:
    """Ψ of eq. (delay value) for the certificate (search-side builder; P recomputed from Q)."""
    s = sys_matrices(k1, k2)
    p = lyapunov_p(s.a, cert.Q)
    di = np.linalg.inv(cert.D)
    e = cert.beta * p @ s.b1 @ (s.a1 @ di @ s.a1.T + s.b1 @ di @ s.b1.T + di) @ s.b1.T @ p
    t = h_s * h_s / cert.beta
    z = np.zeros_like(cert.Q)
    return sym(np.block([[cert.Q - e - (1 + cert.xi) * t * cert.D, z], [z, (cert.xi - 1) * t * cert.D]]))


def _t1_inner(s: SysMatrices, q: FloatArray, d: FloatArray, xi: float) -> tuple[float, float]:
    """(h², β*) maximising h²(β) = β μ(β)/(1+ξ) for fixed Q, D (0, nan if degenerate)."""
    try:
        p = lyapunov_p(s.a, q)
        di = np.linalg.inv(d)
        g = sym(p @ s.b1 @ (s.a1 @ di @ s.a1.T + s.b1 @ di @ s.b1.T + di) @ s.b1.T @ p)
        lq = inv_chol(q)
        lam_g = float(np.linalg.eigvalsh(sym(lq @ g @ lq.T))[-1])
        ld = inv_chol(d)
    except np.linalg.LinAlgError:
        return 0.0, math.nan
    if not lam_g > 0.0 or not math.isfinite(lam_g):
        return 0.0, math.nan
    beta0 = 1.0 / lam_g
    qd = sym(ld @ q @ ld.T)
    gd = sym(ld @ g @ ld.T)

    if qd.shape == (2, 2):  # the axis problems: λ_min of a symmetric 2x2 in closed form (~40x faster)
        qa, qb, qc = float(qd[0, 0]), float(qd[0, 1]), float(qd[1, 1])
        ga, gb, gc = float(gd[0, 0]), float(gd[0, 1]), float(gd[1, 1])

        def neg(u: float) -> float:
            b = beta0 * math.exp(u)
            a, off, c = qa - b * ga, qb - b * gb, qc - b * gc
            return -b * (0.5 * (a + c) - math.hypot(0.5 * (a - c), off))
    else:
        def neg(u: float) -> float:
            b = beta0 * math.exp(u)
            return -b * float(np.linalg.eigvalsh(qd - b * gd)[0])

    u_best, f_best = fminbound(neg, math.log(0.25) - 1e-3, 0.0, xatol=1e-9)
    return max(0.0, -float(f_best)) / (1.0 + xi), beta0 * math.exp(float(u_best))


def _t1_objective(s: SysMatrices, cq: CholParam, cd: CholParam, xi: float) -> Callable[[FloatArray], float]:
    def f(x: FloatArray) -> float:
        h2, _ = _t1_inner(s, cq.matrix(x[: cq.size]), cd.matrix(x[cq.size :]), xi)
        return -math.log(h2) if h2 > 0.0 else 1e3

    return f


def _t1_search(
    k1: FloatArray, k2: FloatArray, kind: str, starts: int, seed: int, xi: float, max_evals: int | None
) -> tuple[FloatArray, FloatArray, float, FloatArray]:
    """Multi-start search for one (sub)problem: (Q, D, β, h per start), Q and D normalised."""
    m = k1.shape[0]
    s = sys_matrices(k1, k2)
    cq, cd = CholParam(m, kind, True), CholParam(m, kind, True)
    evals = max_evals if max_evals is not None else 400 * (cq.size + cd.size) + 400
    obj = _t1_objective(s, cq, cd, xi)
    results = [nelder_mead(obj, x0, evals) for x0 in random_starts(cq.size + cd.size, starts, seed)]
    hs = np.array([math.sqrt(math.exp(-f)) if f < 1e3 else 0.0 for _, f in results])
    xb = results[int(np.argmax(hs))][0]
    q, d = cq.matrix(xb[: cq.size]), cd.matrix(xb[cq.size :])
    q, d = q / np.linalg.norm(q, 2), d / np.linalg.norm(d, 2)
    _, beta = _t1_inner(s, q, d, xi)
    return q, d, beta, hs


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
    Pure and deterministic, so results are memoised per process (a copy is returned): the CLI,
    the run's theory job and the reports ask for the same gains many times.
    """
    k1a, k2a = validate_gains(k1, k2)
    key = (k1a.shape, k1a.tobytes(), k2a.tobytes(), starts, seed, xi, refine_full, max_evals)
    if key not in _T1_MEMO:
        _T1_MEMO[key] = _theorem1_h_max(k1a, k2a, starts=starts, seed=seed, xi=xi, refine_full=refine_full,
                                        max_evals=max_evals)
    return copy.deepcopy(_T1_MEMO[key])


_T1_MEMO: dict[tuple[object, ...], Theorem1Result] = {}


def _theorem1_h_max(k1a: FloatArray, k2a: FloatArray, *, starts: int, seed: int, xi: float, refine_full: bool,
                    max_evals: int | None) -> Theorem1Result:
    if not (xi > 1.0 and math.isfinite(xi)):
        raise ConfigError("xi", xi, "Theorem 1 needs a finite ξ > 1")
    if not (isinstance(starts, int) and starts >= 1):
        raise ConfigError("starts", starts, "need at least one search start")
    red = reduce_axes(k1a, k2a)
    s_full = sys_matrices(k1a, k2a)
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
        fq, fd = CholParam(n, "full", True), CholParam(n, "full", True)
        x0 = np.concatenate([fq.encode(q_full), fd.encode(d_full)])
        xr, fr = nelder_mead(_t1_objective(s_full, fq, fd, xi), x0, 400 * (fq.size + fd.size) + 400)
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
    lo, hi = bisect_h(lambda h: binding(h) > thr, lo, hi)
    return Theorem1Result(
        h_max_s=float(lo),
        lambda_min=float(np.linalg.eigvalsh(psi_matrix(k1a, k2a, lo, cert))[0]),
        certificate=cert,
        starts=len(hs),
        agreeing_starts=agreeing(hs),
        lambda_min_binding=binding(lo),
        h_fail_s=float(hi),
        method=method,
    )
