"""Pure control laws of Roy & Kar, Section II: TDC, F-TDC, TARC and the ASMC of Plestan et al.

Every law: frozen config in, explicit state, ``step(t_s, q_measured, ref) -> torque_nm`` called
once per sample with the time passed in (no clocks, no I/O), ``reset()`` and ``telemetry``.
Common conventions:

- e1 = q − q^d (measured q); the output is clipped per axis to ``torque_limit_nm`` when set, and the
  *applied* (clipped) torque is kept as τ_h for the next time-delayed estimate N̂ (eq. approx).
- Backward differences use the actual time stamps: q̇ ≈ (q_k − q_{k−1})/Δt_k and
  q̈ ≈ 2[(q_k − q_{k−1})/Δt_k − (q_{k−1} − q_{k−2})/Δt_{k−1}]/(Δt_k + Δt_{k−1}) (the second
  divided difference; equals (q_k − 2q_{k−1} + q_{k−2})/h² for uniform h).
- Sample times must be strictly increasing and positions finite, otherwise ``EstimationError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import ceil, isfinite, sqrt
from typing import Callable, Sequence

import numpy as np

from controller.config import AnyLawConfig, AsmcConfig, FtdcConfig, LawConfig, TarcConfig, TdcConfig
from controller.errors import ConfigError, EstimationError
from controller.estimator import AlgebraicDerivativeEstimator, SampleWindow
from controller.types import ControlLaw, FloatArray, LawTelemetry, RefSample

SwitchFn = Callable[[FloatArray, FloatArray], float]
"""f(e) of eq. (ATRC), called as f(s, s_h) with s_h the sliding variable of the previous sample."""


def default_f(s: FloatArray, s_h: FloatArray) -> float:
    """f(e) = ‖s‖ − ‖s_h‖ (paper, after eq. (ATRC))."""
    return float(np.linalg.norm(s) - np.linalg.norm(s_h))


def _norm(v: FloatArray) -> float:
    """‖v‖ as np.linalg.norm computes it (sqrt of ``v.dot(v)``), without its overhead: for two
    axes the dot product's own sum v0·v0 + v1·v1 on floats (the same two roundings)."""
    if v.shape == (2,):
        a, b = v.tolist()
        return sqrt(a * a + b * b)
    return sqrt(float(v.dot(v)))


@dataclass(frozen=True)
class LinearStructure:
    """A law's output as a linear map of its inputs at one sample, reference q^d = 0:

        τ_k = Σ_i q_coeffs[i] q_{k−i} + Σ_j tau_coeffs[j−1] τ_{k−j}

    q_coeffs: (P, n, n), i = 0 … P−1 (newest sample first; P = samples the law used);
    tau_coeffs: (R, n, n), j = 1 … R: the law's *own* previous outputs (what it sent, τ_h), not
    what a plant applied; s_coeffs: (P, n, n) for s_k = Σ_i s_coeffs[i] q_{k−i} (TARC's s, ASMC's
    s̄; None for TDC/F-TDC); regime: where the map holds ("linear": everywhere; "boundary_layer":
    while ‖s‖ < ε, at the given ĉ); derivative: "backward", "lemma1" or "backward_fallback";
    c_hat: the linearisation point (None for laws without ĉ). The torque limit is not modelled.
    """

    q_coeffs: FloatArray
    tau_coeffs: FloatArray
    s_coeffs: FloatArray | None
    regime: str
    derivative: str
    c_hat: float | None = None


def _backward_coefficients(t: FloatArray) -> tuple[FloatArray, FloatArray, bool]:
    """Coefficients of ``_LawBase._backward`` over the samples newest first: (d1 (P,), d2 (P,), valid)
    with q̇ = Σ d1[i] q_{k−i}, q̈ = Σ d2[i] q_{k−i}; the same divided differences, same time stamps."""
    k = t.shape[0]
    if k < 2:
        return np.zeros(1), np.zeros(1), False
    dt1 = t[-1] - t[-2]
    v1 = np.array([1.0 / dt1, -1.0 / dt1, 0.0])
    if k < 3:
        return v1[:2], np.zeros(2), False
    dt0 = t[-2] - t[-3]
    v0 = np.array([0.0, 1.0 / dt0, -1.0 / dt0])
    return v1, 2.0 * (v1 - v0) / (dt1 + dt0), True


def _window_len(lam: int, window_s: float, h_s: float) -> int:
    """Sample-window capacity: twice the nominal samples in ς (faster/jittered sampling), >= Λ+1."""
    return max(lam + 1, 2 * ceil(window_s / h_s) + 4)


class _LawBase:
    """Shared state and helpers: gains copied out of the config, sample window, τ_h, telemetry."""

    name: str = "law"
    _config_type: type[LawConfig] = LawConfig

    @classmethod
    def _require(cls, config: object) -> None:
        if not isinstance(config, cls._config_type):
            raise ConfigError("config", type(config).__name__, f"{cls.__name__} needs a {cls._config_type.__name__}")

    def __init__(self, config: LawConfig, window_len: int = 3) -> None:
        self._require(config)
        self.config = config
        self.n: int = int(config.n)
        self.h_s: float = float(config.h_s)
        self._k1 = np.array(config.k1_matrix, dtype=float)
        self._k2 = np.array(config.k2_matrix, dtype=float)
        self._m_hat = np.array(config.m_hat_matrix, dtype=float)
        self._limit_nm: float | None = None if config.torque_limit_nm is None else float(config.torque_limit_nm)
        self._win = SampleWindow(window_len, self.n)
        self._zeros = np.zeros(self.n)
        est = getattr(self, "_est", None)
        self._cache_est: AlgebraicDerivativeEstimator | None = est if isinstance(est, AlgebraicDerivativeEstimator) else None
        self._steps = 0  # steps begun (``checkpoint`` takes back at most one)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all history: empty window, τ_h = 0, telemetry zeroed."""
        self._win.clear()
        z = self._zeros
        self._tau_h = z.copy()
        self._t_prev: float | None = None
        self._e = z.copy()
        self._edot = z.copy()
        self._qdot = z.copy()
        self._qddot = z.copy()
        self._n_hat = z.copy()
        self._fallback = True
        self._reset_extra()

    def _reset_extra(self) -> None:
        """Law-specific state (overridden)."""

    def checkpoint(self) -> Callable[[], None]:
        """Calling the result puts the law back in the state it has now, taking back the one step
        taken since (a step run ahead of time): every attribute's binding, the contents of every
        array the law holds (in-place buffers and the views into them included), its sample window,
        and the estimator's weight cache (that step's cache writes wait until the next step begins,
        ``AlgebraicDerivativeEstimator.defer_next_step``). Raises EstimationError when more than one
        step was taken since. A custom switching function ``f`` must keep no state of its own."""
        bindings = dict(vars(self))
        arrays: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for v in bindings.values():
            if isinstance(v, np.ndarray):
                base = v if not isinstance(v.base, np.ndarray) else v.base
                if id(base) not in arrays:
                    arrays[id(base)] = (base, base.copy())
        window = self._win.checkpoint()
        est = self._cache_est
        if est is not None:
            est.defer_next_step()

        steps = self._steps

        def restore() -> None:
            if self._steps > steps + 1:
                raise EstimationError(f"checkpoint: {self._steps - steps} steps taken since it, only the one "
                                      "step after a checkpoint can be taken back")
            vars(self).clear()  # attributes made since go too
            vars(self).update(bindings)
            for base, saved in arrays.values():
                np.copyto(base, saved)
            window()
            if est is not None:
                est.drop_deferred()

        return restore

    # ---------------------------------------------------------------- helpers
    def _push(self, t_s: float, q: FloatArray) -> float:
        """Append the sample; return Δt since the previous one (0.0 on the first step)."""
        if q.shape != (self.n,) or not all(map(isfinite, q.tolist())):
            raise EstimationError(
                f"q_measured={np.asarray(q).tolist()!r}: must be {self.n} finite positions (rad)"
            )
        if not isfinite(t_s):
            raise EstimationError(f"t_s={t_s!r}: sample time must be finite")
        self._steps += 1
        est = self._cache_est
        if est is not None:
            est.begin_step()
        self._win.push(t_s, q)  # raises EstimationError unless strictly increasing
        dt = 0.0 if self._t_prev is None else t_s - self._t_prev
        self._t_prev = t_s
        return dt

    def _backward(self) -> tuple[FloatArray, FloatArray, bool]:
        """(q̇, q̈, q̈ valid) from backward differences of the last 3 samples (zeros when too few)."""
        k = len(self._win)
        if k < 2:
            return self._zeros, self._zeros, False
        t = self._win.times()
        q = self._win.positions()
        dt1 = t[-1] - t[-2]
        v1 = (q[-1] - q[-2]) / dt1
        if k < 3:
            return v1, self._zeros, False
        dt0 = t[-2] - t[-3]
        v0 = (q[-2] - q[-3]) / dt0
        return v1, 2.0 * (v1 - v0) / (dt1 + dt0), True

    def _lemma1_or_backward(self, est: AlgebraicDerivativeEstimator | None) -> tuple[FloatArray, FloatArray, bool]:
        """(q̇̂, q̈̂, q̈̂ valid) at the newest sample: Lemma 1 when ``est`` is given and the window
        holds Λ+1 samples, else backward differences (start-up, data gaps, no estimator)."""
        if est is not None:
            d = est.derivatives_window(*self._win.window())
            if d is not None:
                self._fallback = False
                return d[0], d[1], True
        self._fallback = True
        return self._backward()

    # ------------------------------------------------------- linear structure
    def _window_times(self, t_s: Sequence[float] | None) -> FloatArray:
        """Sample times as this law's window would hold them (the last ``maxlen``); None = a full
        window sampled uniformly at the configured h."""
        if t_s is None:
            t = self.h_s * np.arange(-(self._win.maxlen - 1), 1, dtype=float)
        else:
            t = np.asarray(t_s, dtype=float)
            if t.ndim != 1 or t.shape[0] < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0.0):
                raise EstimationError(f"t_s={np.asarray(t_s).tolist()!r}: sample times must be a non-empty, "
                                      "finite, strictly increasing 1-D sequence")
        return t[-self._win.maxlen:]

    def _derivative_coefficients(
        self, t: FloatArray, est: AlgebraicDerivativeEstimator | None
    ) -> tuple[FloatArray, FloatArray, bool, str]:
        """Mirror of ``_lemma1_or_backward`` as coefficients over the samples newest first:
        (d1, d2, valid, kind) with q̇̂ = Σ d1[i] q_{k−i}, q̈̂ = Σ d2[i] q_{k−i}. The Lemma-1 weights come
        from an estimator with the same Λ and ς (the same ``weights`` function); the law's own
        estimator (and its cache) is not touched. Σ_i w_i (q_i − q_N) puts w_i on q_i (i < N) and
        w_N − Σ_i w_i on q_N."""
        if est is not None:
            start = est.first_in_window(t)
            if t.shape[0] - start >= est.lam + 1:
                scratch = self._linear_estimator(est)
                w = scratch.weights(t[start:] - t[-1])  # (N, 2), oldest first
                coef = w.copy()
                coef[-1] -= w.sum(axis=0)
                coef = coef[::-1]  # newest first
                return coef[:, 0].copy(), coef[:, 1].copy(), True, "lemma1"
            d1, d2, valid = _backward_coefficients(t)
            return d1, d2, valid, "backward_fallback"
        d1, d2, valid = _backward_coefficients(t)
        return d1, d2, valid, "backward"

    def _linear_estimator(self, est: AlgebraicDerivativeEstimator) -> AlgebraicDerivativeEstimator:
        scratch = getattr(self, "_est_linear", None)
        if scratch is None:
            scratch = AlgebraicDerivativeEstimator(est.lam, est.window_s)
            self._est_linear = scratch
        return scratch

    def _tde_structure(
        self, t: FloatArray, est: AlgebraicDerivativeEstimator | None
    ) -> tuple[FloatArray, FloatArray, FloatArray, str]:
        """TDC / F-TDC nominal part τ = M̂(−K1 q − K2 q̇̂) + (τ_h − M̂ q̈̂ if valid else 0):
        (q_coeffs, tau_coeffs, d1, derivative kind)."""
        d1, d2, valid, kind = self._derivative_coefficients(t, est)
        n = self.n
        p = d1.shape[0]
        mh = self._m_hat
        qc = np.zeros((p, n, n))
        for i in range(p):
            qc[i] = -(mh @ self._k2) * d1[i]
            if valid:
                qc[i] -= mh * d2[i]
        qc[0] -= mh @ self._k1
        tc = np.eye(n)[None, :, :].copy() if valid else np.zeros((1, n, n))
        return qc, tc, d1, kind

    def _apply_limit(self, tau: FloatArray) -> FloatArray:
        """Clip ``tau`` in place to ±torque_limit_nm (np.clip's values, NaN kept, without its overhead)."""
        limit = self._limit_nm
        if limit is not None:
            np.minimum(np.maximum(tau, -limit, out=tau), limit, out=tau)
        return tau

    def _telemetry_extra(self) -> tuple[FloatArray | None, float | None, FloatArray | None]:
        """(s, ĉ, Δu) for telemetry (overridden by laws that have them)."""
        return None, None, None

    @property
    def telemetry(self) -> LawTelemetry:
        """Snapshot (copies) of the last step's signals."""
        s, c_hat, du = self._telemetry_extra()
        extra = {f"n_hat_{i}": float(v) for i, v in enumerate(self._n_hat)}
        extra["fallback"] = 1.0 if self._fallback else 0.0
        return LawTelemetry(
            e=self._e.copy(),
            edot_hat=self._edot.copy(),
            qdot_hat=self._qdot.copy(),
            qddot_hat=self._qddot.copy(),
            tau_nm=self._tau_h.copy(),
            s=None if s is None else s.copy(),
            c_hat=c_hat,
            du=None if du is None else du.copy(),
            extra=extra,
        )


class Tdc(_LawBase):
    """Time-delayed control, eqs. (input), (approx), (aux).

        τ = M̂ u + N̂                         (input)
        N̂ = τ_h − M̂ q̈_h                     (approx), τ_h = torque applied at the previous sample
        u = q̈^d − K2 ė1 − K1 e1             (aux)

    q̇ ≈ first backward difference of the measured q, q̈_h ≈ second divided difference of the last
    three samples (centred on the previous sample, i.e. the delayed acceleration), both with the
    actual time stamps. Start-up: with one sample q̇ = 0; with fewer than three samples q̈_h is
    unavailable and N̂ = 0.
    """

    name = "tdc"
    _config_type = TdcConfig

    def __init__(self, config: TdcConfig) -> None:
        super().__init__(config, window_len=3)

    def step(self, t_s: float, q_measured: FloatArray, ref: RefSample) -> FloatArray:
        q = np.asarray(q_measured, dtype=float)
        self._push(t_s, q)
        qdot, qddot_h, valid = self._backward()
        self._fallback = not valid
        e = q - ref.q
        edot = qdot - ref.qd
        u = ref.qdd - self._k2 @ edot - self._k1 @ e
        n_hat = self._tau_h - self._m_hat @ qddot_h if valid else self._zeros
        tau = self._apply_limit(self._m_hat @ u + n_hat)
        self._e, self._edot, self._qdot, self._qddot, self._n_hat = e, edot, qdot, qddot_h, n_hat
        self._tau_h = tau
        return tau.copy()

    def linear_structure(self, t_s: Sequence[float] | None = None, c_hat: float | None = None) -> LinearStructure:
        """``step`` as a linear map at q^d = 0 for samples at times ``t_s`` (oldest→newest; None = a
        full window at the configured h): the coefficients of the backward differences above,
        τ_k = M̂(−K1 q_k − K2 q̇_k) + τ_{k−1} − M̂ q̈_h (eqs. input, approx, aux). ``c_hat`` unused."""
        qc, tc, _, kind = self._tde_structure(self._window_times(t_s), None)
        return LinearStructure(q_coeffs=qc, tau_coeffs=tc, s_coeffs=None, regime="linear", derivative=kind)


class Ftdc(_LawBase):
    """Filtered TDC, eqs. (u hat), (h hat new), with q̇̂, q̈̂ from Lemma 1 (eqs. lemma 2, omega).

        τ = M̂ u + N̂                         (input)
        u = q̈^d − K1 e1 − K2 ė̂1, ė̂1 = q̇̂ − q̇^d      (u hat)
        N̂ = τ_h − M̂ q̈̂_h                     (h hat new)

    The paper prints u_h in (h hat new); following (approx) and DESIGN §4 we use the applied torque
    τ_h. Sampled-data reading of q̈̂_h: τ_h is held over [t−h, t) (zero-order hold), so the
    acceleration estimate that contains its effect is the Lemma-1 estimate computed from the
    samples up to q(t), i.e. at the current sample (with Λ+1 = 3 samples it is the second divided
    difference centred at t−h, exactly TDC's q̈_h). The literal alternative, the estimate computed
    at the previous sample, sees none of τ_h's effect and adds a sample of delay: with it F-TDC and
    TARC diverged on a double integrator with M̂ = M (tests/unit/controller/test_laws.py::
    test_lemma1_laws_converge_with_exact_inertia_and_longer_windows checks that they now converge
    there). The estimator uses the samples of the last ς = ``estimator.window_s`` seconds (default (Λ + ½)·h).
    Fallback: while that window holds fewer than Λ+1 samples (start-up, or a gap in the data)
    q̇̂, q̈̂ come from backward differences as in :class:`Tdc`; N̂ = 0 until a q̈ estimate exists.
    """

    name = "ftdc"
    _config_type = FtdcConfig

    def __init__(self, config: FtdcConfig) -> None:
        self._require(config)
        est = config.estimator
        window_s = config.estimator_window_s
        self._est = AlgebraicDerivativeEstimator(est.lam, window_s)
        super().__init__(config, window_len=_window_len(est.lam, window_s, config.h_s))

    def _estimate(self) -> tuple[FloatArray, FloatArray, bool]:
        return self._lemma1_or_backward(self._est)

    def _nominal(self, t_s: float, q_measured: FloatArray, ref: RefSample) -> tuple[FloatArray, float]:
        """Shared F-TDC part: returns (M̂ û + N̂, Δt) and stores e1, ė̂1, q̇̂, q̈̂, N̂."""
        q = np.asarray(q_measured, dtype=float)
        dt = self._push(t_s, q)
        qdot, qddot, valid = self._estimate()
        e = q - ref.q
        edot = qdot - ref.qd
        u = ref.qdd - self._k1 @ e - self._k2 @ edot
        n_hat = self._tau_h - self._m_hat @ qddot if valid else self._zeros
        self._e, self._edot, self._qdot, self._qddot, self._n_hat = e, edot, qdot, qddot, n_hat
        return self._m_hat @ u + n_hat, dt

    def step(self, t_s: float, q_measured: FloatArray, ref: RefSample) -> FloatArray:
        tau, _ = self._nominal(t_s, q_measured, ref)
        self._tau_h = self._apply_limit(tau)
        return self._tau_h.copy()

    def linear_structure(self, t_s: Sequence[float] | None = None, c_hat: float | None = None) -> LinearStructure:
        """``step`` as a linear map at q^d = 0 for samples at times ``t_s`` (oldest→newest; None = a
        full window at the configured h): τ_k = M̂(−K1 q_k − K2 q̇̂_k) + τ_{k−1} − M̂ q̈̂_k with the
        Lemma-1 weights at the actual offsets of the samples in ς (backward differences while the
        window holds fewer than Λ+1 samples, as ``step``). ``c_hat`` unused."""
        qc, tc, _, kind = self._tde_structure(self._window_times(t_s), self._est)
        return LinearStructure(q_coeffs=qc, tau_coeffs=tc, s_coeffs=None, regime="linear", derivative=kind)


class Tarc(Ftdc):
    """Time-delayed adaptive robust control, eqs. (tarc input), (delta u), (ATRC).

        τ = M̂ (û + Δu) + N̂, û as (u hat), N̂ as (h hat new) (see :class:`Ftdc`)   (tarc input)
        s = Bᵀ P [e1; ė̂1]   (P from AᵀP + PA = −Q)
        Δu = −α ĉ s/‖s‖ if ‖s‖ >= ε,  −α ĉ s/ε otherwise                          (delta u)
        ċ = +‖s‖ if ĉ > γ and f > 0;  −‖s‖ if ĉ > γ and f <= 0;  +γ if ĉ <= γ      (ATRC)

    f(e) = f(s, s_h), default ‖s‖ − ‖s_h‖ with s_h = s at the previous sample (pluggable).
    ``variant = "sigma"`` (not the paper's law; see ``TarcParams``) adds the σ-modification
    −σ(ĉ − γ) to ċ while ĉ > γ: ĉ stays below max(ĉ₀, γ + sup‖s‖/σ) (for h·σ < 1) where (ATRC)
    drifts upwards.
    Discrete time (our choice): at each step the rate ċ is evaluated with the current s and the
    previous ĉ and integrated by forward Euler over the actual Δt since the previous step, then ĉ
    is projected onto ĉ >= γ (so it never drops below γ); the updated ĉ is used in Δu. No update at
    the first step (no Δt, s_h := s).
    """

    name = "tarc"
    _config_type = TarcConfig

    def __init__(self, config: TarcConfig, f: SwitchFn | None = None) -> None:
        self._require(config)
        self._f: SwitchFn = default_f if f is None else f
        self._alpha = float(config.alpha)
        self._epsilon = float(config.epsilon)
        self._gamma = float(config.gamma)
        self._c_hat0 = float(config.c_hat0)
        self._sigma = float(config.sigma) if config.variant == "sigma" else 0.0
        bt_p = np.array(config.bt_p, dtype=float)
        n = config.n
        self._btp_e = bt_p[:, :n].copy()
        self._btp_edot = bt_p[:, n:].copy()
        super().__init__(config)
        # Work arrays of ``step``: its seven 2×2 products in two batched matmul calls. A batched
        # matmul computes each product exactly as the single one (the same gemv per item), so the
        # results are those of the one-product-per-line form, bit for bit.
        self._a1 = np.array([[self._k1, self._btp_e], [self._k2, self._btp_edot]])  # (2, 2, n, n)
        self._v1 = np.zeros((2, 1, n, 1))  # [e1], [ė̂1]
        self._r1 = np.zeros((2, 2, n, 1))  # [K1 e1, BᵀP_e e1], [K2 ė̂1, BᵀP_ė ė̂1]
        self._v2 = np.zeros((3, n, 1))  # q̈̂, û, Δu
        self._r2 = np.zeros((3, n, 1))  # M̂ q̈̂, M̂ û, M̂ Δu
        self._e_buf, self._edot_buf = self._v1[0, 0, :, 0], self._v1[1, 0, :, 0]
        self._k1e, self._btpe_e = self._r1[0, 0, :, 0], self._r1[0, 1, :, 0]
        self._k2edot, self._btpedot_edot = self._r1[1, 0, :, 0], self._r1[1, 1, :, 0]
        self._qddot_buf, self._u_buf, self._du_buf = self._v2[0, :, 0], self._v2[1, :, 0], self._v2[2, :, 0]
        self._m_qddot, self._m_u, self._m_du = self._r2[0, :, 0], self._r2[1, :, 0], self._r2[2, :, 0]
        self._v1_flat, self._r1_flat = self._v1.reshape(-1), self._r1.reshape(-1)
        self._v2_flat, self._r2_flat = self._v2.reshape(-1), self._r2.reshape(-1)
        self._two_axis = n == 2
        """Both plants have two axes: ``step`` then does the element-wise part on floats (``_step_2``)."""

    def _reset_extra(self) -> None:
        self._c_hat = self._c_hat0
        self._s = self._zeros.copy()
        self._s_h: FloatArray | None = None
        self._ns_h = 0.0  # ‖s_h‖
        self._du = self._zeros.copy()

    def _adapt(self, s: FloatArray, ns: float, dt: float) -> None:
        """(ATRC): ĉ̇ = ‖s‖ if f > 0 else −‖s‖ while ĉ > γ, else γ (σ variant: − σ(ĉ − γ)); ĉ >= γ."""
        if self._s_h is None:
            return
        c = self._c_hat
        if c > self._gamma:
            # f = ‖s‖ − ‖s_h‖ (default_f: the norms are those of this step and the previous one)
            f = ns - self._ns_h if self._f is default_f else self._f(s, self._s_h)
            c_dot = ns if f > 0.0 else -ns
            if self._sigma:  # variant "sigma": the leak towards γ
                c_dot -= self._sigma * (c - self._gamma)
        else:
            c_dot = self._gamma
        self._c_hat = max(c + dt * c_dot, self._gamma)

    def step(self, t_s: float, q_measured: FloatArray, ref: RefSample) -> FloatArray:
        # F-TDC's nominal part (Ftdc._nominal) and Δu, with the products batched (see __init__)
        if self._two_axis:
            return self._step_2(t_s, q_measured, ref)
        q = np.asarray(q_measured, dtype=float)
        dt = self._push(t_s, q)
        qdot, qddot, valid = self._lemma1_or_backward(self._est)
        e, edot = self._e_buf, self._edot_buf
        np.subtract(q, ref.q, out=e)  # e1
        np.subtract(qdot, ref.qd, out=edot)  # ė̂1
        np.matmul(self._a1, self._v1, out=self._r1)
        u = self._u_buf
        np.subtract(ref.qdd, self._k1e, out=u)
        np.subtract(u, self._k2edot, out=u)  # û = q̈^d − K1 e1 − K2 ė̂1
        s = self._btpe_e + self._btpedot_edot  # s = BᵀP [e1; ė̂1]
        ns = _norm(s)
        self._adapt(s, ns, dt)
        du = self._du_buf
        np.multiply(s, -self._alpha * self._c_hat / max(ns, self._epsilon), out=du)  # Δu
        self._qddot_buf[:] = qddot
        np.matmul(self._m_hat, self._v2, out=self._r2)
        n_hat = self._tau_h - self._m_qddot if valid else self._zeros  # N̂ = τ_h − M̂ q̈̂
        tau = self._m_u + n_hat
        np.add(tau, self._m_du, out=tau)  # τ = (M̂ û + N̂) + M̂ Δu
        self._e, self._edot, self._qdot, self._qddot, self._n_hat = e, edot, qdot, qddot, n_hat
        self._s_h = s
        self._ns_h = ns
        self._s = s
        self._du = du
        self._tau_h = self._apply_limit(tau)
        return self._tau_h.copy()

    def _step_2(self, t_s: float, q_measured: FloatArray, ref: RefSample) -> FloatArray:
        """``step`` for two axes: the same operations in the same order, the element-wise ones on
        floats (IEEE double, as the arrays'), the products in the same two batched matmul calls;
        the results are those of the array form bit for bit (tests/unit/controller/test_tarc_fast.py)."""
        q = np.asarray(q_measured, dtype=float)
        dt = self._push(t_s, q)
        qdot, qddot, valid = self._lemma1_or_backward(self._est)
        q0, q1 = q.tolist()
        qd0, qd1 = qdot.tolist()
        r0, r1 = ref.q.tolist()
        rd0, rd1 = ref.qd.tolist()
        rdd0, rdd1 = ref.qdd.tolist()
        self._v1_flat[:] = (q0 - r0, q1 - r1, qd0 - rd0, qd1 - rd1)  # e1, ė̂1
        np.matmul(self._a1, self._v1, out=self._r1)
        k1e0, k1e1, be0, be1, k2e0, k2e1, bd0, bd1 = self._r1_flat.tolist()
        s0, s1 = be0 + bd0, be1 + bd1  # s = BᵀP [e1; ė̂1]
        s = np.array((s0, s1))
        ns = sqrt(s0 * s0 + s1 * s1)  # = _norm(s)
        self._adapt(s, ns, dt)
        k = -self._alpha * self._c_hat / max(ns, self._epsilon)
        a0, a1 = qddot.tolist()
        # q̈̂, û = q̈^d − K1 e1 − K2 ė̂1, Δu
        self._v2_flat[:] = (a0, a1, rdd0 - k1e0 - k2e0, rdd1 - k1e1 - k2e1, s0 * k, s1 * k)
        np.matmul(self._m_hat, self._v2, out=self._r2)
        mq0, mq1, mu0, mu1, md0, md1 = self._r2_flat.tolist()
        if valid:
            th0, th1 = self._tau_h.tolist()
            n0, n1 = th0 - mq0, th1 - mq1  # N̂ = τ_h − M̂ q̈̂
            n_hat = np.array((n0, n1))
        else:
            n_hat, n0, n1 = self._zeros, 0.0, 0.0
        t0, t1 = mu0 + n0 + md0, mu1 + n1 + md1  # τ = (M̂ û + N̂) + M̂ Δu
        limit = self._limit_nm
        if limit is not None:  # np.clip's values (a NaN stays NaN)
            t0, t1 = min(max(t0, -limit), limit), min(max(t1, -limit), limit)
        self._e, self._edot, self._qdot, self._qddot, self._n_hat = self._e_buf, self._edot_buf, qdot, qddot, n_hat
        self._s_h = s
        self._ns_h = ns
        self._s = s
        self._du = self._du_buf
        self._tau_h = np.array((t0, t1))
        return np.array((t0, t1))

    def _telemetry_extra(self) -> tuple[FloatArray | None, float | None, FloatArray | None]:
        return self._s, self._c_hat, self._du

    def linear_structure(self, t_s: Sequence[float] | None = None, c_hat: float | None = None) -> LinearStructure:
        """``step`` inside the boundary layer (‖s‖ < ε) at a fixed ĉ (None = the law's current ĉ),
        q^d = 0: F-TDC's map (see :meth:`Ftdc.linear_structure`) plus M̂Δu, Δu = −αĉ s/ε,
        s = BᵀP[e1; ė̂1] = Σ_i s_coeffs[i] q_{k−i} (eqs. tarc input, delta u). Outside the layer
        Δu = −αĉ s/‖s‖ is a switching term of norm αĉ: not linear, not covered by this map."""
        c = self._c_hat if c_hat is None else float(c_hat)
        if not (c >= 0.0 and np.isfinite(c)):
            raise ConfigError("c_hat", c_hat, "ĉ must be a finite number >= 0")
        qc, tc, d1, kind = self._tde_structure(self._window_times(t_s), self._est)
        p = d1.shape[0]
        sc = np.zeros((p, self.n, self.n))
        for i in range(p):
            sc[i] = self._btp_edot * d1[i]
        sc[0] += self._btp_e
        gain = -self._alpha * c / self._epsilon
        for i in range(p):
            qc[i] += gain * (self._m_hat @ sc[i])
        return LinearStructure(q_coeffs=qc, tau_coeffs=tc, s_coeffs=sc, regime="boundary_layer",
                               derivative=kind, c_hat=c)


class Asmc(_LawBase):
    """Adaptive sliding-mode control of Plestan et al., eqs. (input asmc), (s asmc),
    (delta u asmc), (ASMC), (ASMC 1), (ASMC 2), mapped to the Euler–Lagrange plant M q̈ + N = τ.

        s̄ = ė1 + Λ_s e1,  ṡ̄ = M⁻¹(τ − N) − q̈^d + Λ_s ė1 = Σ + κ τ                (s asmc)
        Σ = −M⁻¹N − q̈^d + Λ_s ė1, κ = M⁻¹; nominal: κ_n = M̂⁻¹, Σ_n with N̂ = 0 (no
        nominal N is used), so (input asmc) becomes
        τ = κ_n⁻¹(−Σ_n + Δu_s) = M̂ (q̈^d − Λ_s ė1 + Δu_s)                       (input asmc)
        Δu_s = −ĉ s̄/‖s̄‖ if ‖s̄‖ >= ε, −ĉ s̄/ε otherwise                         (delta u asmc)

    Our reading of the print: the paper prints (input asmc) τ = Σ_n⁻¹(−κ_n + Δu_s) and (s asmc)
    ṡ̄ = Σ + κΔu_s, which taken literally do not fit together; we read Σ as the drift and κ as the
    gain of the input τ in (s asmc), which makes (input asmc) τ = κ_n⁻¹(−Σ_n + Δu_s) (so that
    ṡ̄ ≈ Δu_s at nominal values). (delta u asmc) is printed as the pure switch −ĉ s̄/‖s̄‖; the
    boundary layer ε (as TARC's) is our addition.
        ċ = c̄ ‖s̄‖ sgn(‖s̄‖ − ρ) if ĉ > γ, γ otherwise                           (ASMC)
        ρ = ϱ ('fixed', ASMC 1)  or  ρ = 4 ĉ t_s with t_s = h ('sampling', ASMC 2)

    ė1 = q̇̂ − q̇^d with q̇̂ from backward differences ('backward') or Lemma 1 ('algebraic', with
    the backward-difference fallback of :class:`Ftdc`). ĉ is integrated like TARC's: forward Euler
    over the actual Δt with the current s̄ and the previous ĉ (ρ uses the previous ĉ), then
    projected onto ĉ >= γ; no update at the first step.
    """

    name = "asmc"
    _config_type = AsmcConfig

    def __init__(self, config: AsmcConfig) -> None:
        self._require(config)
        self._lambda_s = np.array(config.lambda_s_matrix, dtype=float)
        self._c_bar = float(config.c_bar)
        self._gamma = float(config.gamma)
        self._c_hat0 = float(config.c_hat0)
        self._rho = float(config.rho)
        self._sampling_threshold = config.threshold == "sampling"
        self._epsilon = float(config.epsilon)
        self._est: AlgebraicDerivativeEstimator | None = None
        window_len = 3
        if config.derivative == "algebraic":
            est = config.estimator
            self._est = AlgebraicDerivativeEstimator(est.lam, config.estimator_window_s)
            window_len = _window_len(est.lam, config.estimator_window_s, config.h_s)
        super().__init__(config, window_len=window_len)

    def _reset_extra(self) -> None:
        self._c_hat = self._c_hat0
        self._s = self._zeros.copy()
        self._du = self._zeros.copy()
        self._started = False

    def _estimate(self) -> tuple[FloatArray, FloatArray, bool]:
        return self._lemma1_or_backward(self._est)

    def threshold(self) -> float:
        """ρ of eq. (ASMC 1) ('fixed') or (ASMC 2) ('sampling', 4 ĉ h) at the current ĉ."""
        return 4.0 * self._c_hat * self.h_s if self._sampling_threshold else self._rho

    def step(self, t_s: float, q_measured: FloatArray, ref: RefSample) -> FloatArray:
        q = np.asarray(q_measured, dtype=float)
        dt = self._push(t_s, q)
        qdot, qddot, _ = self._estimate()
        e = q - ref.q
        edot = qdot - ref.qd
        lam_edot = self._lambda_s @ edot
        s = edot + self._lambda_s @ e
        ns = _norm(s)
        if self._started:
            c = self._c_hat
            if c > self._gamma:
                c_dot = self._c_bar * ns * float(np.sign(ns - self.threshold()))
            else:
                c_dot = self._gamma
            self._c_hat = max(c + dt * c_dot, self._gamma)
        self._started = True
        du = (-self._c_hat / max(ns, self._epsilon)) * s
        tau = self._m_hat @ (ref.qdd - lam_edot + du)
        self._e, self._edot, self._qdot, self._qddot = e, edot, qdot, qddot
        self._s, self._du = s, du
        self._tau_h = self._apply_limit(tau)
        return self._tau_h.copy()

    def _telemetry_extra(self) -> tuple[FloatArray | None, float | None, FloatArray | None]:
        return self._s, self._c_hat, self._du

    def linear_structure(self, t_s: Sequence[float] | None = None, c_hat: float | None = None) -> LinearStructure:
        """``step`` inside the boundary layer (‖s̄‖ < ε) at a fixed ĉ (None = the law's current ĉ),
        q^d = 0: τ_k = M̂(−Λ_s ė_k − (ĉ/ε) s̄_k), s̄ = ė + Λ_s e, ė from backward differences or
        Lemma 1 as ``step`` (eqs. input asmc, s asmc, delta u asmc). No τ_h term (no tau_coeffs).
        Outside the layer Δu_s = −ĉ s̄/‖s̄‖ switches: not covered by this map."""
        c = self._c_hat if c_hat is None else float(c_hat)
        if not (c >= 0.0 and np.isfinite(c)):
            raise ConfigError("c_hat", c_hat, "ĉ must be a finite number >= 0")
        d1, _, _, kind = self._derivative_coefficients(self._window_times(t_s), self._est)
        n = self.n
        p = d1.shape[0]
        eye = np.eye(n)
        sc = np.zeros((p, n, n))
        qc = np.zeros((p, n, n))
        g = c / self._epsilon
        for i in range(p):
            sc[i] = eye * d1[i]
        sc[0] += self._lambda_s
        for i in range(p):
            qc[i] = -self._m_hat @ (self._lambda_s * d1[i] + g * sc[i])
        return LinearStructure(q_coeffs=qc, tau_coeffs=np.zeros((0, n, n)), s_coeffs=sc, regime="boundary_layer",
                               derivative=kind, c_hat=c)


LAW_CLASSES: dict[str, type[_LawBase]] = {"tdc": Tdc, "ftdc": Ftdc, "tarc": Tarc, "asmc": Asmc}
"""Law class by config ``kind``."""


def make_law(config: AnyLawConfig) -> ControlLaw:
    """Build the law named by ``config.kind`` (TARC with the default f(e))."""
    kind = getattr(config, "kind", None)
    cls = LAW_CLASSES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ConfigError("kind", kind, f"must be one of {sorted(LAW_CLASSES)}")
    return cls(config)  # type: ignore[arg-type]
