"""Frozen, validated configs of the control laws (pydantic).

Every matrix field accepts a scalar (times the identity of the plant's dimension ``n``), a
diagonal list or a full n x n list. Validation happens at construction; each failure raises
``ConfigError`` naming the field, its value and the rule. Derived arrays are exposed as cached
properties (``k1_matrix`` …) so laws never re-parse their config.
"""

from __future__ import annotations

from functools import cached_property
from typing import Literal

import numpy as np
from pydantic import ConfigDict, Field, model_validator

from controller.errors import ConfigError
from controller.types import ValidatedModel
from controller.matrices import (
    FloatArray,
    MatrixSpec,
    as_matrix,
    error_system_matrix,
    lyapunov_p,
    require_hurwitz,
    require_positive_definite,
)

_FROZEN = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=False, allow_inf_nan=False)
"""allow_inf_nan=False: gains and limits are finite numbers (a NaN λ or an inf ĉ(0) passed before)."""


class LawConfig(ValidatedModel):
    """Fields every law shares.

    n: plant dimension (degrees of freedom); h_s: sampling interval = delay h of the
    time-delayed estimate, s; k1, k2: PD gain matrices of eq. (aux) / (u hat), A = [[0, I], [-K1, -K2]]
    must be Hurwitz; m_hat: constant nominal inertia M̂ of eq. (input), kg·m²;
    torque_limit_nm: symmetric per-axis limit applied to the law's own output (None = unlimited).
    """

    model_config = _FROZEN

    n: int = Field(2, ge=1, description="plant degrees of freedom")
    h_s: float = Field(0.01, description="sampling interval h, s (> 0)")
    k1: MatrixSpec = Field(25.0, description="position gain K1, 1/s² (positive definite)")
    k2: MatrixSpec = Field(10.0, description="velocity gain K2, 1/s (positive definite)")
    m_hat: MatrixSpec = Field(1.0, description="nominal inertia M̂, kg·m² (positive definite)")
    torque_limit_nm: float | None = Field(None, description="per-axis torque limit of the law's output, N·m")

    @model_validator(mode="after")
    def _check_common(self) -> "LawConfig":
        if not (self.h_s > 0.0 and np.isfinite(self.h_s)):
            raise ConfigError("h_s", self.h_s, "sampling interval must be a finite number > 0 s")
        if self.torque_limit_nm is not None and not self.torque_limit_nm > 0.0:
            raise ConfigError("torque_limit_nm", self.torque_limit_nm, "torque limit must be > 0 N·m or omitted")
        require_positive_definite(self.k1_matrix, "k1")
        require_positive_definite(self.k2_matrix, "k2")
        require_positive_definite(self.m_hat_matrix, "m_hat")
        require_hurwitz(error_system_matrix(self.k1_matrix, self.k2_matrix), "k1,k2")
        return self

    @cached_property
    def k1_matrix(self) -> FloatArray:
        return as_matrix(self.k1, self.n, "k1")

    @cached_property
    def k2_matrix(self) -> FloatArray:
        return as_matrix(self.k2, self.n, "k2")

    @cached_property
    def m_hat_matrix(self) -> FloatArray:
        return as_matrix(self.m_hat, self.n, "m_hat")


class TdcConfig(LawConfig):
    """TDC of eqs. (input), (approx), (aux); q̇, q̈ from backward differences of measured q."""

    kind: Literal["tdc"] = "tdc"


def default_window_s(lam: int, h_s: float) -> float:
    """The default Lemma-1 window ς = (Λ + ½)·h: Λ+1 samples plus half a sample of slack for jitter.

    With exactly Λ+1 samples the moment conditions fix the weights, so the estimate is the exact
    finite-difference one (no smoothing); longer windows smooth, but their lag destabilises the
    time-delay estimate N̂ = τ_h − M̂ q̈̂ at M̂ = nominal (README, *Scenario choices*).
    """
    return (lam + 0.5) * h_s


class EstimatorParams(ValidatedModel):
    """Lemma-1 algebraic derivative estimator: polynomial degree Λ and window ς.

    window_s None means the default ``default_window_s(Λ, h)`` = (Λ + ½)·h, resolved by the law
    config that holds these parameters (``FtdcConfig.estimator_window_s``).
    """

    model_config = _FROZEN

    lam: int = Field(2, description="Λ: degree of the local polynomial model (>= 2, the highest derivative used)")
    window_s: float | None = Field(None, description="ς: estimation window, s (> 0); None = (Λ + ½)·h")

    @model_validator(mode="after")
    def _check(self) -> "EstimatorParams":
        if self.lam < 2:
            raise ConfigError("lam", self.lam, "Λ must be >= 2, the derivative order F-TDC/TARC need (q̈)")
        if self.window_s is not None and not (self.window_s > 0.0 and np.isfinite(self.window_s)):
            raise ConfigError("window_s", self.window_s, "estimation window ς must be a finite number > 0 s")
        return self

    def window_for(self, h_s: float) -> float:
        """ς in s: ``window_s``, or (Λ + ½)·h when it is None."""
        return self.window_s if self.window_s is not None else default_window_s(self.lam, h_s)

    def resolved(self, h_s: float) -> "EstimatorParams":
        """A copy with the window written out for sampling interval h_s."""
        return EstimatorParams(lam=self.lam, window_s=self.window_for(h_s))


def _check_window(est: EstimatorParams, h_s: float) -> None:
    window = est.window_for(h_s)
    if window < est.lam * h_s:
        raise ConfigError(
            "estimator.window_s",
            window,
            f"window ς must hold at least Λ+1 = {est.lam + 1} samples, i.e. ς >= Λ·h = {est.lam * h_s:.6g} s",
        )


class FtdcConfig(LawConfig):
    """F-TDC of eqs. (u hat), (h hat new); q̇̂, q̈̂ from Lemma 1 (eqs. lemma 2, omega)."""

    kind: Literal["ftdc"] = "ftdc"
    estimator: EstimatorParams = EstimatorParams()

    @model_validator(mode="after")
    def _check_estimator_window(self) -> "FtdcConfig":
        _check_window(self.estimator, self.h_s)
        return self

    @property
    def estimator_window_s(self) -> float:
        """ς in s, the default (Λ + ½)·h resolved."""
        return self.estimator.window_for(self.h_s)


def _require_positive(model: ValidatedModel, *names: str) -> None:
    bad = [ConfigError(name, getattr(model, name), "must be a finite number > 0")
           for name in names if not (getattr(model, name) > 0.0 and np.isfinite(getattr(model, name)))]
    if bad:
        raise ConfigError.collect(bad)


class TarcParams(ValidatedModel):
    """TARC's own parameters, eqs. (delta u), (ATRC); the defaults are the documented scenario's.

    alpha: α > 0 of eq. (delta u); epsilon: ε > 0 boundary-layer width on ‖s‖;
    gamma: γ > 0 floor of the adaptive gain ĉ; c_hat0: initial ĉ (>= γ);
    q_lyap: Q > 0 of AᵀP + PA = −Q, which defines s = BᵀP [e1; ė̂1]. Q = 100·I (our choice, README
    *Scenario choices*) makes s large enough for ĉ to adapt within seconds.

    variant: "paper" is eq. (ATRC) as printed (the default, and what every TARC result means unless
    it says otherwise). It drifts: with f = ‖s‖ − ‖s_h‖ a step of the discrete law raises ĉ by
    h·‖s_k‖·sgn(Δ‖s‖_k) = h·(m_k·sgn(Δ‖s‖_k) + |Δ‖s‖_k|/2), m_k the midpoint (‖s_k‖ + ‖s_{k−1}‖)/2; when
    ‖s‖ merely fluctuates the first term averages out and ĉ rises by E|Δ‖s‖|/2 per second
    (docs/theory.md). "sigma" is the σ-modification of robust adaptive control, a leak towards γ:
    ċ = (ATRC) − σ(ĉ − γ) while ĉ > γ, so ĉ stays below max(ĉ₀, γ + sup‖s‖/σ) whatever ‖s‖ does
    (with the forward-Euler step, for h·σ < 1; ``sigma``, 1/s; reported beside the paper's law,
    never replacing it).
    """

    model_config = _FROZEN

    alpha: float = Field(2.0, description="α of eq. (delta u), > 0")
    epsilon: float = Field(0.05, description="ε boundary layer on ‖s‖, > 0")
    gamma: float = Field(0.01, description="γ floor of ĉ, > 0")
    c_hat0: float = Field(0.01, description="initial ĉ, >= γ")
    q_lyap: MatrixSpec = Field(100.0, description="Q of AᵀP + PA = −Q (2n x 2n, or scalar times I); "
                               "scales s and so the adaptation speed")
    variant: Literal["paper", "sigma"] = Field("paper", description="adaptive law: 'paper' = eq. (ATRC) as printed; "
                                               "'sigma' = (ATRC) with the σ-modification −σ(ĉ − γ)")
    sigma: float = Field(0.1, description="σ of the 'sigma' variant, 1/s (> 0; unused by 'paper')")

    @model_validator(mode="after")
    def _check_tarc_params(self) -> "TarcParams":
        _require_positive(self, "alpha", "epsilon", "gamma", "sigma")
        if not self.c_hat0 >= self.gamma:
            raise ConfigError("c_hat0", self.c_hat0, f"initial ĉ must be >= γ = {self.gamma}")
        return self


class TarcConfig(FtdcConfig, TarcParams):
    """TARC of eqs. (tarc input), (delta u), (ATRC): F-TDC's fields plus ``TarcParams``."""

    kind: Literal["tarc"] = "tarc"  # type: ignore[assignment]

    @model_validator(mode="after")
    def _check_tarc(self) -> "TarcConfig":
        require_positive_definite(self.q_lyap_matrix, "q_lyap")
        return self

    @cached_property
    def q_lyap_matrix(self) -> FloatArray:
        return as_matrix(self.q_lyap, 2 * self.n, "q_lyap")

    @cached_property
    def p_matrix(self) -> FloatArray:
        """P of AᵀP + PA = −Q."""
        return lyapunov_p(error_system_matrix(self.k1_matrix, self.k2_matrix), self.q_lyap_matrix)

    @cached_property
    def bt_p(self) -> FloatArray:
        """BᵀP (n x 2n): s = BᵀP [e1; ė̂1]."""
        n = self.n
        b = np.vstack([np.zeros((n, n)), np.eye(n)])
        return b.T @ self.p_matrix


class AsmcParams(ValidatedModel):
    """ASMC's own parameters (Plestan et al.); the defaults are the documented scenario's.

    lambda_s: Λ_s of s̄ = ė1 + Λ_s e1, 1/s; c_bar: adaptation gain c̄; gamma: floor γ of ĉ;
    c_hat0: initial ĉ; threshold 'fixed' is eq. (ASMC 1), ρ = ϱ (rho); 'sampling' is eq. (ASMC 2),
    ρ(t) = 4 ĉ(t) t_s; epsilon: boundary layer on ‖s̄‖ (TARC's ε role); derivative: ė1 from
    'backward' differences or Lemma-1 'algebraic'. Defaults Λ_s = 40, c̄ = 50, ε = 1.0: the best RMS
    error of a grid sweep among settings that also converge in the nominal test (README).
    """

    model_config = _FROZEN

    lambda_s: MatrixSpec = Field(40.0, description="Λ_s slope of s̄ = ė + Λ_s e, 1/s (positive definite)")
    c_bar: float = Field(50.0, description="c̄ adaptation gain of eq. (ASMC), > 0")
    gamma: float = Field(0.01, description="γ floor of ĉ, > 0")
    c_hat0: float = Field(0.01, description="initial ĉ, >= γ")
    threshold: Literal["fixed", "sampling"] = Field("fixed", description="eq. (ASMC 1) 'fixed' or (ASMC 2) 'sampling'")
    rho: float = Field(0.05, description="ϱ of eq. (ASMC 1), > 0")
    epsilon: float = Field(1.0, description="boundary layer on ‖s̄‖, > 0")
    derivative: Literal["backward", "algebraic"] = Field("backward", description="how ė1 is obtained from positions")

    @model_validator(mode="after")
    def _check_asmc_params(self) -> "AsmcParams":
        _require_positive(self, "c_bar", "gamma", "rho", "epsilon")
        if not self.c_hat0 >= self.gamma:
            raise ConfigError("c_hat0", self.c_hat0, f"initial ĉ must be >= γ = {self.gamma}")
        return self


class AsmcConfig(LawConfig, AsmcParams):
    """ASMC of Plestan et al., eqs. (input asmc), (s asmc), (delta u asmc), (ASMC), (ASMC 1|2).

    ``AsmcParams`` plus the shared fields; k1/k2 are unused by ASMC except for the shared
    validation; ``estimator`` is used only with derivative = 'algebraic'.
    """

    kind: Literal["asmc"] = "asmc"
    estimator: EstimatorParams = EstimatorParams()

    @model_validator(mode="after")
    def _check_asmc(self) -> "AsmcConfig":
        require_positive_definite(self.lambda_s_matrix, "lambda_s")
        if self.derivative == "algebraic":
            _check_window(self.estimator, self.h_s)
        return self

    @property
    def estimator_window_s(self) -> float:
        """ς in s, the default (Λ + ½)·h resolved."""
        return self.estimator.window_for(self.h_s)

    @cached_property
    def lambda_s_matrix(self) -> FloatArray:
        return as_matrix(self.lambda_s, self.n, "lambda_s")


AnyLawConfig = TdcConfig | FtdcConfig | TarcConfig | AsmcConfig
LAW_KINDS: tuple[str, ...] = ("tarc", "ftdc", "tdc", "asmc")
