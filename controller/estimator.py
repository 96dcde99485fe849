"""Lemma-1 algebraic derivative estimator on sampled data (paper eqs. (lemma 2), (omega); DESIGN §4).

Continuous time (Lemma 1): q̂^(j)(t) = ∫_{-ς}^{0} Ω_j(ς, ψ) q(t+ψ) dψ is exact for polynomials q of
degree <= Λ, because ∫_{-ς}^{0} Ω_j(ς, ψ) ψ^m dψ = j! δ_{mj} for m = 0..Λ.

Sampled data: the integral becomes q̂^(j)(t_N) = Σ_i w_ij (q_i − q_N) over the samples t_i in the
window. The weights are

1. the trapezoid quadrature of Ω_j at the actual offsets ψ_i = t_i − t_N (N = newest sample), with
   ς = t_N − t_1, the span of the samples actually used (so the trapezoid covers the kernel's
   support [−ς, 0] exactly; the configured ``window_s`` only selects which samples are used);
2. minimally corrected (least-norm correction, i.e. the orthogonal projection onto the affine set of
   exact weights) so that the discrete moment conditions Σ_i w_ij ψ_i^m = j! δ_{mj}, m = 0..Λ,
   hold exactly for the actual (possibly jittered) times. The computation is done in normalised time
   x = ψ/ς ∈ [−1, 0] for conditioning.

Because Σ_i w_ij = 0 for j >= 1, the estimate is applied to q_i − q_N, so large offsets
(wheel angles of 10³ rad) do not cancel catastrophically. Weights are cached keyed on the offset
vector rounded to integer nanoseconds, so uniform sampling does not recompute them every call. The
hot path (``derivatives_window``) builds that key and finds the window with plain float arithmetic
on the sample times (the same values and the same rounding as the array arithmetic, a fraction of
its cost on a window of a few dozen samples).
"""

from __future__ import annotations

from bisect import bisect_left
from collections import OrderedDict
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from controller.config import EstimatorParams
from controller.errors import ConfigError, EstimationError
from controller.theory.kernel import omega_coefficients

FloatArray = NDArray[np.float64]

_CACHE_SIZE = 512
"""Number of distinct offset vectors whose weights are kept (LRU)."""


class AlgebraicDerivativeEstimator:
    """q̇̂, q̈̂ at the newest sample from the samples of the last ``window_s`` seconds (Lemma 1).

    lam: Λ, degree of the local polynomial model (>= 2, since q̈ is needed); window_s: the
    selection window ς_max, s. Samples with t_i >= t_N − window_s (tolerance 1e-9·window_s) are
    used; the kernel's ς is the span t_N − t_1 of those samples (see the module docstring).
    """

    def __init__(self, lam: int, window_s: float) -> None:
        if window_s is None:
            raise ConfigError("window_s", window_s, "the estimator needs an explicit window ς > 0 s")
        params = EstimatorParams(lam=lam, window_s=window_s)  # raises ConfigError
        self.lam: int = int(params.lam)
        self.window_s: float = float(window_s)
        self._tol_s: float = 1e-9 * self.window_s
        self._cache: OrderedDict[tuple[int, ...], FloatArray] = OrderedDict()
        self._defer_armed = False  # the next step's cache writes wait (``defer_next_step``)
        self._deferred = False  # this step's writes wait
        self._pending: list[tuple[tuple[int, ...], FloatArray]] = []  # lookups whose writes wait, in order
        c1, a1 = omega_coefficients(1, self.lam)
        c2, a2 = omega_coefficients(2, self.lam)
        self._kern = ((1, c1, a1), (2, c2, a2))
        self._moments_exp = np.arange(self.lam + 1)[:, None]
        rhs = np.zeros((self.lam + 1, 2))
        rhs[1, 0] = 1.0  # 1! for j = 1
        rhs[2, 1] = 2.0  # 2! for j = 2
        self._rhs = rhs

    # ------------------------------------------------------------------ weights
    def weights(self, psi_s: FloatArray) -> FloatArray:
        """Weights (N, 2) for (q̇, q̈) at offsets ψ_i = t_i − t_N (last entry 0), cached on ns-rounded ψ."""
        return self._cached_weights(tuple(np.rint(psi_s * 1e9).astype(np.int64).tolist()), psi_s)

    def _cached_weights(self, key: tuple[int, ...], psi_s: FloatArray) -> FloatArray:
        """The LRU cache behind ``weights``: ``key`` is ψ in integer ns (rounded half to even)."""
        if self._deferred:
            return self._deferred_lookup(key, psi_s)
        w = self._cache.get(key)
        if w is not None:
            self._cache.move_to_end(key)
            return w
        w = self._compute_weights(psi_s)
        self._store(key, w)
        return w

    def _store(self, key: tuple[int, ...], w: FloatArray) -> None:
        self._cache[key] = w
        if len(self._cache) > _CACHE_SIZE:
            self._cache.popitem(last=False)

    # ------------------------------------------------------- deferred writes
    # The weights cached for a key are those of the exact offsets that first filled it (the key is
    # ψ rounded to ns), so a step taken back (ControlLaw.checkpoint: the one step after it) must
    # leave no key and no LRU order behind: its lookups read the cache without writing it, and
    # their writes wait until the next step begins (applied in order: the cache then holds what
    # it would have) or are dropped. A law makes one lookup per step.
    def defer_next_step(self) -> None:
        """The next step's cache writes wait (see above); a deferred step before it was kept."""
        self._apply_pending()
        self._deferred, self._defer_armed = False, True

    def begin_step(self) -> None:
        """A law's step begins: the armed step defers its writes; the next applies what waits (the
        deferred step was kept)."""
        if self._defer_armed:
            self._defer_armed, self._deferred = False, True
            return
        self._deferred = False
        self._apply_pending()

    def _apply_pending(self) -> None:
        for k, w in self._pending:
            if k in self._cache:
                self._cache.move_to_end(k)
            else:
                self._store(k, w)
        self._pending.clear()

    def drop_deferred(self) -> None:
        """The deferred step was taken back: forget its writes."""
        self._defer_armed = self._deferred = False
        self._pending.clear()

    def _deferred_lookup(self, key: tuple[int, ...], psi_s: FloatArray) -> FloatArray:
        w = next((w for k, w in reversed(self._pending) if k == key), None)
        if w is None:
            w = self._cache.get(key)
        if w is None:
            w = self._compute_weights(psi_s)
        self._pending.append((key, w))
        return w

    def _compute_weights(self, psi_s: FloatArray) -> FloatArray:
        if self.lam == 2 and psi_s.shape[0] == 3:
            return _three_point_weights(float(psi_s[0]), float(psi_s[1]))
        return self._projected_weights(psi_s)

    def _projected_weights(self, psi_s: FloatArray) -> FloatArray:
        """Trapezoid weights of Ω_j plus the least-norm correction to the moment conditions (any N >= Λ+1)."""
        varsigma = -float(psi_s[0])
        x = psi_s / varsigma  # normalised offsets in [-1, 0]
        # trapezoid weights on the (non-uniform) nodes, in normalised time
        half_dx = 0.5 * (x[1:] - x[:-1])
        trap = np.zeros_like(x)
        trap[:-1] += half_dx
        trap[1:] += half_dx
        vander = x[None, :] ** self._moments_exp  # (Λ+1, N): V[m, i] = x_i^m
        w0 = np.empty((x.shape[0], 2))
        scale = np.empty(2)
        for col, (j, c, a) in enumerate(self._kern):
            kern = np.full_like(x, a[-1])  # the kernel polynomial at −x (Horner)
            for coef in a[-2::-1]:
                kern = kern * -x + coef
            w0[:, col] = c * kern * trap
            scale[col] = varsigma**j
        # normalised weights ŵ = w·ς^j must satisfy Σ ŵ_i x_i^m = j! δ_mj: the least-norm correction
        # Vᵀ(VVᵀ)⁻¹(rhs − V w0) of both columns at once (V has full row rank: N >= Λ+1 distinct nodes)
        resid = self._rhs - vander @ w0
        corr = vander.T @ np.linalg.solve(vander @ vander.T, resid)
        return (w0 + corr) / scale

    # --------------------------------------------------------------- estimates
    def derivatives(self, t_s: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(q̇̂, q̈̂) at t_s[-1], each shape (n,); t_s (N,) strictly increasing, q (N, n) positions."""
        t = np.asarray(t_s, dtype=float)
        qa = np.asarray(q, dtype=float)
        if t.ndim != 1:
            raise EstimationError(f"t_s.shape={t.shape!r}: sample times must be a 1-D array")
        if qa.ndim == 1:
            qa = qa[:, None]
        if qa.ndim != 2 or qa.shape[0] != t.shape[0]:
            raise EstimationError(
                f"q.shape={np.shape(q)!r}: positions must be (N, n) with N = len(t_s) = {t.shape[0]}"
            )
        if not np.all(np.isfinite(t)):
            i = int(np.flatnonzero(~np.isfinite(t))[0])
            raise EstimationError(f"t_s[{i}]={float(t[i])!r}: sample times must be finite")
        if not np.all(np.isfinite(qa)):
            i = int(np.flatnonzero(~np.all(np.isfinite(qa), axis=1))[0])
            raise EstimationError(f"q[{i}]={qa[i].tolist()!r}: positions must be finite")
        if t.shape[0] >= 2:
            dt = np.diff(t)
            bad = np.flatnonzero(dt <= 0.0)
            if bad.size:
                i = int(bad[0]) + 1
                raise EstimationError(
                    f"t_s[{i}]={float(t[i])!r}: sample times must be strictly increasing (t_s[{i - 1}]={float(t[i - 1])!r})"
                )
        start = self.first_in_window(t)
        count = t.shape[0] - start
        if count < self.lam + 1:
            raise EstimationError(
                f"samples in window={count}: need at least Λ+1 = {self.lam + 1} samples with "
                f"t >= t_N − window_s ({self.window_s} s)"
            )
        return self.derivatives_trusted(t[start:], qa[start:])

    def first_in_window(self, t_s: FloatArray) -> int:
        """Index of the first sample with t >= t_N − window_s (tolerance 1e-9·window_s)."""
        return int(np.searchsorted(t_s, t_s[-1] - self.window_s - self._tol_s, side="left"))

    def derivatives_trusted(self, t_s: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Hot-path variant: all samples are used, no checks (caller guarantees the preconditions)."""
        w = self.weights(t_s - t_s[-1])
        d = w.T @ (q - q[-1])
        return d[0], d[1]

    def derivatives_window(self, t_s: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """The law's hot path: ``first_in_window`` then ``derivatives_trusted`` on the samples in the
        window, None when it holds fewer than Λ+1. Same results bit for bit: the window bound
        (t_N − window_s − tol, bisected) and the cache key (round((t_i − t_N)·1e9), half to even as
        ``np.rint``) are computed on Python floats, whose arithmetic is the arrays' (IEEE double)."""
        times = t_s.tolist()
        t_n = times[-1]
        start = bisect_left(times, t_n - self.window_s - self._tol_s)
        if len(times) - start < self.lam + 1:
            return None
        key = tuple([round((t - t_n) * 1e9) for t in times[start:]])
        w = None if self._deferred else self._cache.get(key)
        if w is not None:
            self._cache.move_to_end(key)
        else:
            t_in = t_s[start:]
            w = self._cached_weights(key, t_in - t_in[-1])
        q_in = q[start:]
        d = w.T @ (q_in - q_in[-1])
        return d[0], d[1]


def _three_point_weights(psi0: float, psi1: float) -> FloatArray:
    """The weights for Λ = 2 on exactly Λ+1 = 3 samples at offsets (ψ₀, ψ₁, 0), ψ₀ < ψ₁ < 0.

    With N = Λ+1 nodes the moment conditions Σ_i w_ij ψ_i^m = j! δ_mj (m = 0..2) are a square
    Vandermonde system: the affine set the general path projects onto is a single point, whatever
    the trapezoid start. That point is the derivative of the Lagrange basis at ψ = 0:

        q̇ weights:  −ψ₁/(ψ₀(ψ₀−ψ₁)),  −ψ₀/(ψ₁(ψ₁−ψ₀)),  −(ψ₀+ψ₁)/(ψ₀ψ₁)
        q̈ weights:   2/(ψ₀(ψ₀−ψ₁)),    2/(ψ₁(ψ₁−ψ₀)),    2/(ψ₀ψ₁)

    (the non-uniform 3-point finite differences). The default window ς = (Λ+½)h holds exactly these
    three samples, so jittered real-time sampling, which misses the cache at every step, pays a few
    float operations here instead of the projection's small dense solve.
    """
    d0 = psi0 * (psi0 - psi1)
    d1 = psi1 * (psi1 - psi0)
    d2 = psi0 * psi1
    return np.array([[-psi1 / d0, 2.0 / d0], [-psi0 / d1, 2.0 / d1], [-(psi0 + psi1) / d2, 2.0 / d2]])


class SampleWindow:
    """Ring buffer of the last ``maxlen`` samples (t, q), with contiguous oldest→newest views.

    Every sample is written twice (at i and i+maxlen) so ``times()``/``positions()`` are
    zero-copy slices; push is O(n), no allocation.
    """

    def __init__(self, maxlen: int, n: int) -> None:
        if maxlen < 1:
            raise EstimationError(f"maxlen={maxlen!r}: a sample window must hold at least 1 sample")
        self.maxlen = int(maxlen)
        self.n = int(n)
        self._t = np.zeros(2 * self.maxlen)
        self._q = np.zeros((2 * self.maxlen, self.n))
        self._head = 0  # index of the next write
        self._count = 0

    def clear(self) -> None:
        self._head = 0
        self._count = 0

    def checkpoint(self) -> Callable[[], None]:
        """Calling the result puts the window back as it is now (its samples and its place)."""
        t, q, head, count = self._t.copy(), self._q.copy(), self._head, self._count

        def restore() -> None:
            np.copyto(self._t, t)
            np.copyto(self._q, q)
            self._head, self._count = head, count

        return restore

    def __len__(self) -> int:
        return self._count

    @property
    def last_t_s(self) -> float:
        if self._count == 0:
            raise EstimationError("sample window is empty: no last time")
        return float(self._t[self._head - 1 + self.maxlen])

    def push(self, t_s: float, q: FloatArray) -> None:
        """Append a sample; times must be strictly increasing (raises EstimationError otherwise)."""
        if self._count and not t_s > self._t[self._head - 1 + self.maxlen]:
            raise EstimationError(
                f"t_s={float(t_s)!r}: sample times must be strictly increasing (previous {self.last_t_s!r})"
            )
        h = self._head
        self._t[h::self.maxlen] = t_s  # rows h and h + maxlen
        self._q[h::self.maxlen] = q
        self._head = (h + 1) % self.maxlen
        if self._count < self.maxlen:
            self._count += 1

    def _span(self) -> tuple[int, int]:
        end = self._head + self.maxlen
        return end - self._count, end

    def times(self) -> FloatArray:
        a, b = self._span()
        return self._t[a:b]

    def positions(self) -> FloatArray:
        a, b = self._span()
        return self._q[a:b]

    def window(self) -> tuple[FloatArray, FloatArray]:
        """(``times()``, ``positions()``) in one call."""
        a, b = self._span()
        return self._t[a:b], self._q[a:b]
