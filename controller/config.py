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
from pydantic import BaseModel, ConfigDict, Field, model_validator

from controller.errors import ConfigError
from controller.matrices import (
    FloatArray,
    MatrixSpec,
    as_matrix,
    error_system_matrix,
    lyapunov_p,
    require_hurwitz,
    require_positive_definite,
)

_FROZEN = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=False)


class LawConfig(BaseModel):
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


class EstimatorParams(BaseModel):
    """Lemma-1 algebraic derivative estimator: polynomial degree Λ and window ς."""

    model_config = _FROZEN

    lam: int = Field(2, description="Λ: degree of the local polynomial model (>= 2, the highest derivative used)")
    window_s: float = Field(0.03, description="ς: estimation window, s (> 0)")

    @model_validator(mode="after")
    def _check(self) -> "EstimatorParams":
        if self.lam < 2:
            raise ConfigError("lam", self.lam, "Λ must be >= 2, the derivative order F-TDC/TARC need (q̈)")
        if not (self.window_s > 0.0 and np.isfinite(self.window_s)):
            raise ConfigError("window_s", self.window_s, "estimation window ς must be a finite number > 0 s")
        return self


class FtdcConfig(LawConfig):
    """F-TDC of eqs. (u hat), (h hat new); q̇̂, q̈̂ from Lemma 1 (eqs. lemma 2, omega)."""

    kind: Literal["ftdc"] = "ftdc"
    estimator: EstimatorParams = EstimatorParams()

    @model_validator(mode="after")
    def _check_window(self) -> "FtdcConfig":
        if self.estimator.window_s < self.estimator.lam * self.h_s:
            raise ConfigError(
                "estimator.window_s",
                self.estimator.window_s,
                f"window ς must hold at least Λ+1 = {self.estimator.lam + 1} samples, i.e. ς >= Λ·h = {self.estimator.lam * self.h_s:.6g} s",
            )
        return self


class TarcConfig(FtdcConfig):
    """TARC of eqs. (tarc input), (delta u), (ATRC).

    alpha: α > 0 of eq. (delta u); epsilon: ε > 0 boundary-layer width on ‖s‖;
    gamma: γ > 0 floor of the adaptive gain ĉ; c_hat0: initial ĉ (>= γ);
    q_lyap: Q > 0 of A^T P + P A = -Q, which defines s = B^T P [e1; ė̂1].
    """

    kind: Literal["tarc"] = "tarc"  # type: ignore[assignment]
    alpha: float = Field(2.0, description="α of eq. (delta u), > 0")
    epsilon: float = Field(0.05, description="ε boundary layer on ‖s‖, > 0")
    gamma: float = Field(0.01, description="γ floor of ĉ, > 0")
    c_hat0: float = Field(0.01, description="initial ĉ, >= γ")
    q_lyap: MatrixSpec = Field(1.0, description="Q of the Lyapunov equation (2n x 2n, or scalar times I)")

    @model_validator(mode="after")
    def _check_tarc(self) -> "TarcConfig":
        for name in ("alpha", "epsilon", "gamma"):
            v = getattr(self, name)
            if not (v > 0.0 and np.isfinite(v)):
                raise ConfigError(name, v, "must be a finite number > 0")
        if not self.c_hat0 >= self.gamma:
            raise ConfigError("c_hat0", self.c_hat0, f"initial ĉ must be >= γ = {self.gamma}")
        require_positive_definite(self.q_lyap_matrix, "q_lyap")
        return self

    @cached_property
    def q_lyap_matrix(self) -> FloatArray:
        return as_matrix(self.q_lyap, 2 * self.n, "q_lyap")

    @cached_property
    def p_matrix(self) -> FloatArray:
        """P of A^T P + P A = -Q."""
        return lyapunov_p(error_system_matrix(self.k1_matrix, self.k2_matrix), self.q_lyap_matrix)

    @cached_property
    def bt_p(self) -> FloatArray:
        """B^T P (n x 2n): s = B^T P [e1; ė̂1]."""
        n = self.n
        b = np.vstack([np.zeros((n, n)), np.eye(n)])
        return b.T @ self.p_matrix


class AsmcConfig(LawConfig):
    """ASMC of Plestan et al., eqs. (input asmc), (s asmc), (delta u asmc), (ASMC), (ASMC 1|2).

    Sliding surface s̄ = ė1 + Λ_s e1 (lambda_s, 1/s). k1/k2 are unused by ASMC except for the
    shared validation. c_bar: adaptation gain c̄; gamma: floor γ of ĉ; threshold 'fixed' is
    eq. (ASMC 1), ρ = ϱ (rho); 'sampling' is eq. (ASMC 2), ρ(t) = 4 ĉ(t) t_s.
    epsilon: boundary layer on ‖s̄‖ (same role as TARC's ε, so the comparison is like for like).
    derivative: how ė1 is obtained from positions ('backward' differences or Lemma-1 'algebraic').
    """

    kind: Literal["asmc"] = "asmc"
    lambda_s: MatrixSpec = Field(2.5, description="Λ_s slope of s̄ = ė + Λ_s e, 1/s (positive definite)")
    c_bar: float = Field(5.0, description="c̄ adaptation gain of eq. (ASMC), > 0")
    gamma: float = Field(0.01, description="γ floor of ĉ, > 0")
    c_hat0: float = Field(0.01, description="initial ĉ, >= γ")
    threshold: Literal["fixed", "sampling"] = Field("fixed", description="eq. (ASMC 1) 'fixed' or (ASMC 2) 'sampling'")
    rho: float = Field(0.05, description="ϱ of eq. (ASMC 1), > 0")
    epsilon: float = Field(0.05, description="boundary layer on ‖s̄‖, > 0")
    derivative: Literal["backward", "algebraic"] = "backward"
    estimator: EstimatorParams = EstimatorParams()

    @model_validator(mode="after")
    def _check_asmc(self) -> "AsmcConfig":
        for name in ("c_bar", "gamma", "rho", "epsilon"):
            v = getattr(self, name)
            if not (v > 0.0 and np.isfinite(v)):
                raise ConfigError(name, v, "must be a finite number > 0")
        if not self.c_hat0 >= self.gamma:
            raise ConfigError("c_hat0", self.c_hat0, f"initial ĉ must be >= γ = {self.gamma}")
        require_positive_definite(self.lambda_s_matrix, "lambda_s")
        if self.derivative == "algebraic" and self.estimator.window_s < self.estimator.lam * self.h_s:
            raise ConfigError(
                "estimator.window_s",
                self.estimator.window_s,
                f"window ς must hold at least Λ+1 = {self.estimator.lam + 1} samples, i.e. ς >= Λ·h = {self.estimator.lam * self.h_s:.6g} s",
            )
        return self

    @cached_property
    def lambda_s_matrix(self) -> FloatArray:
        return as_matrix(self.lambda_s, self.n, "lambda_s")


AnyLawConfig = TdcConfig | FtdcConfig | TarcConfig | AsmcConfig
LAW_KINDS: tuple[str, ...] = ("tarc", "ftdc", "tdc", "asmc")
