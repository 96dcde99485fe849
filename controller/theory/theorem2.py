"""Theorem 2 of Roy & Kar (F-TDC/TARC, eq. delay value 1), and why it admits no h as printed.

With κ̄ = ς∫_{-ς}^{0}Ω_1(ς,ψ)²dψ (``controller.theory.kernel.kbar_of``), F̄ = (h²/β·D + L)κ̄,
B̄ = B[K2 0], B̆ = B[0 K2], τ = h²/β and L = τM: Θ22 = τ((ξ−1−κ̄)D − κ̄M) =: τW, and by the Schur
complement Θ > 0 iff Q − βḠ − τ(1+ξ)D − Y/τ > 0 with Y = P B̆ W⁻¹ B̆ᵀP + P B̄ M⁻¹ B̄ᵀP,
Ḡ = P B1 S̄ B1ᵀ P. The feasible set in (β, τ) is convex and log(βτ) concave, so for fixed
(Q, W, M, γ = ξ−1−κ̄), with D = (W + κ̄M)/γ, the best h² = max_τ τ/λ_max(Ḡ; Q − τX − Y/τ) is again
a 1-D search.

Finding (proved in ``theorem2_obstruction``): Θ > 0 is infeasible for *every* K1, K2, h, ς, Λ.
Testing Θ with the vector (x, −x, 0) gives xᵀ(Q − PB̆ − B̆ᵀP − 2h²/β·D)x > 0, i.e.
−((A+B̆)ᵀP + P(A+B̆)) > 0 with P > 0, which requires A + B̆ = [[0, I], [−K1, 0]] to be Hurwitz;
its trace is 0, so it never is. ``theorem2_h_max`` returns h_max_s = 0.0 with that reason (and can
run the search anyway, which finds nothing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.errors import ConfigError
from controller.matrices import FloatArray, lyapunov_p
from controller.theory.kernel import kbar_of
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

_BETA_BACKOFF = 1e-6
"""Theorem 2 certificate: β = (1 − this)·β_max(τ*) so the point is strictly inside the feasible set."""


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


def theta_matrix(k1: FloatArray, k2: FloatArray, kbar: float, h_s: float, cert: Certificate2) -> FloatArray:
    """Θ of eq. (delay value 1) (search-side builder; P recomputed from Q; κ̄ = ς∫A_d²)."""
    s = sys_matrices(k1, k2)
    p = lyapunov_p(s.a, cert.Q)
    di = np.linalg.inv(cert.D)
    ebar = cert.beta * p @ s.b1 @ (s.a1 @ di @ s.a1.T + s.b1 @ di @ s.b1.T + di + s.bbar @ di @ s.bbar.T) @ s.b1.T @ p
    t = h_s * h_s / cert.beta
    fbar = (t * cert.D + cert.L) * kbar
    z = np.zeros_like(cert.Q)
    return sym(
        np.block(
            [
                [cert.Q - ebar - (1 + cert.xi) * t * cert.D, p @ s.bbrv, p @ s.bbar],
                [s.bbrv.T @ p, (cert.xi - 1) * t * cert.D - fbar, z],
                [s.bbar.T @ p, z, cert.L],
            ]
        )
    )


def _obstructed(k1a: FloatArray, k2a: FloatArray) -> bool:
    """True when A + B̆ is not Hurwitz, so no Θ > 0 exists (see ``theorem2_obstruction``)."""
    s = sys_matrices(k1a, k2a)
    return bool(np.max(np.linalg.eigvals(s.a + s.bbrv).real) >= -1e-12)


def theorem2_obstruction(k1: object, k2: object) -> str:
    """Why Θ > 0 has no solution, for any h, ς, Λ, Q, D, L, β, ξ (a proof, checked numerically).

    With v = (x, −x, 0): vᵀΘv = xᵀ(Θ11 − 2PB̆ + Θ22)x ≤ xᵀ(Q − PB̆ − B̆ᵀP − 2h²/β·D)x, because
    Ē ≥ 0, F̄ ≥ 0. So Θ > 0 ⇒ R := −((A+B̆)ᵀP + P(A+B̆)) > 0 with P > 0. Then
    tr(P⁻¹R) = −2 tr(A+B̆) must be > 0, but A + B̆ = [[0, I], [−K1, 0]] has trace 0.
    """
    k1a, k2a = validate_gains(k1, k2)
    s = sys_matrices(k1a, k2a)
    abr = s.a + s.bbrv
    return (
        "Theorem 2 as printed is infeasible for every K1, K2, h, ς and Λ: testing Θ with (x, -x, 0) "
        "shows Θ > 0 implies -((A+B̆)ᵀP + P(A+B̆)) > 0 with P > 0, i.e. A + B̆ = [[0, I], [-K1, 0]] "
        f"would have to be Hurwitz, but its trace is {float(np.trace(abr)):.3g} "
        f"(eigenvalues' largest real part {float(np.max(np.linalg.eigvals(abr).real)):.3g}); "
        "no h > 0 is admissible"
    )


def _t2_inner(s: SysMatrices, q: FloatArray, w: FloatArray, mm: FloatArray, gam: float, kbar: float) -> tuple[float, float, float, float]:
    """(h², β*, τ*, necessary margin) for fixed Q, W, M, γ (D = (W + κ̄M)/γ, ξ = 1 + κ̄ + γ).

    necessary margin: max_τ λ_min(Q^{-1/2}(Q − τX − Y/τ)Q^{-1/2}); h² = 0 when it is <= 0.
    """
    d = (w + kbar * mm) / gam
    xi = 1.0 + kbar + gam
    try:
        p = lyapunov_p(s.a, q)
        di = np.linalg.inv(d)
        sb = s.a1 @ di @ s.a1.T + s.b1 @ di @ s.b1.T + di + s.bbar @ di @ s.bbar.T
        g = sym(p @ s.b1 @ sb @ s.b1.T @ p)
        x = (1.0 + xi) * d
        y = sym(p @ s.bbrv @ np.linalg.inv(w) @ s.bbrv.T @ p + p @ s.bbar @ np.linalg.inv(mm) @ s.bbar.T @ p)
        lq = inv_chol(q)
    except np.linalg.LinAlgError:
        return 0.0, math.nan, math.nan, -math.inf
    xq, yq, gq = sym(lq @ x @ lq.T), sym(lq @ y @ lq.T), sym(lq @ g @ lq.T)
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
        try:
            li = inv_chol(r)
        except np.linalg.LinAlgError:
            # eigvalsh calls r positive definite by a rounding error's margin, Cholesky does not: r is
            # singular to working precision, where −t/λ_max(L⁻¹GL⁻ᵀ) tends to 0 — the boundary
            return 0.0
        return -t / float(np.linalg.eigvalsh(sym(li @ gq @ li.T))[-1])

    res_x, res_fun = fminbound(ext, a, b, xatol=1e-10)
    tau = math.exp(float(res_x))
    if float(res_fun) < 0.0:
        r = eye - tau * xq - yq / tau
        li = inv_chol(r)
        beta = 1.0 / float(np.linalg.eigvalsh(sym(li @ gq @ li.T))[-1])
        return -float(res_fun), beta, tau, float(np.linalg.eigvalsh(r)[0])
    return 0.0, math.nan, tau, -float(res_fun)


class _T2Problem:
    """Theorem 2 search in m-axis ('axis') or full coordinates: x = [Q, W, M Cholesky, log γ]."""

    def __init__(self, k1: FloatArray, k2: FloatArray, kind: str, kbar: float) -> None:
        m = k1.shape[0]
        self.s = sys_matrices(k1, k2)
        self.kbar = kbar
        self.cq, self.cw, self.cm = CholParam(m, kind, True), CholParam(m, kind, True), CholParam(m, kind, False)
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
        return [nelder_mead(self.objective, x0, evals) for x0 in x_starts]


def _t2_random_starts(dim: int, starts: int, seed: int, kbar: float) -> list[FloatArray]:
    xs = random_starts(dim, starts, seed)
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
    red = reduce_axes(k1a, k2a)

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
        Q=q_full, D=d_full, L=tau * m_full, beta=float(beta), xi=float(1.0 + kbar + gam), P=lyapunov_p(sys_matrices(k1a, k2a).a, q_full)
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
    lo, _ = bisect_h(lambda h: lam_min(h) > thr, h_ok, hi)
    return Theorem2Result(
        h_max_s=float(lo),
        lambda_min=lam_min(lo),
        certificate=cert,
        starts=len(results),
        agreeing_starts=agreeing(hs),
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
