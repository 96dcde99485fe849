"""The scenario: one typed model (pydantic) for a whole run, loaded from TOML, overridable.

A scenario names the plant and its parameters, the reference path, the control law and its
gains, the sampling interval h, the duration, and (for distributed runs) the transport. Every
field has a unit in its name or description and a default; ``tarc-hil sim`` and
``tarc-hil run`` take ``--scenario FILE.toml`` plus flags that override single fields.

Our choices for the default scenario (the paper's experimental section is missing, so these
are ours, documented in the README): Pioneer-3 DX following a figure-eight at 0.4 m/s after a
2 s smooth start, an unknown 5 kg payload, viscous + Coulomb friction, bounded disturbance of
0.3 N·m, h = 10 ms, K1 = 25, K2 = 10, M̂ = nominal (unloaded) inertia.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from controller.config import AnyLawConfig, AsmcConfig, EstimatorParams, FtdcConfig, TarcConfig, TdcConfig
from controller.errors import ConfigError, config_error_from_validation
from controller.matrices import MatrixSpec, as_matrix
from plant_emulator.config import Arm2Config, ArmTrajectoryConfig, PathConfig, Pioneer3DXConfig

_FROZEN = ConfigDict(frozen=True, extra="forbid")

LawKind = Literal["tarc", "ftdc", "tdc", "asmc"]
PlantKind = Literal["pioneer3dx", "arm2"]


class TarcParams(BaseModel):
    """TARC-only parameters (see controller.config.TarcConfig)."""

    model_config = _FROZEN
    alpha: float = 2.0
    epsilon: float = 0.05
    gamma: float = 0.01
    c_hat0: float = 0.01
    q_lyap: MatrixSpec = Field(100.0, description="Q of AᵀP + PA = −Q; scales s and so the adaptation speed")


class AsmcParams(BaseModel):
    """ASMC-only parameters (see controller.config.AsmcConfig)."""

    model_config = _FROZEN
    lambda_s: MatrixSpec = 40.0
    c_bar: float = 50.0
    gamma: float = 0.01
    c_hat0: float = 0.01
    threshold: Literal["fixed", "sampling"] = "fixed"
    rho: float = 0.05
    epsilon: float = 1.0
    derivative: Literal["backward", "algebraic"] = "backward"


class EstimatorSection(BaseModel):
    """Lemma-1 estimator of F-TDC/TARC: Λ and ς. window_s None = (Λ + ½)·h (auto).

    The auto window holds Λ+1 samples with half a sample of slack for jitter. With exactly Λ+1
    samples the moment conditions fix the weights, so the estimate is the exact finite-difference
    one (no smoothing). Measured on our emulator (README): windows of 3.5·h or more smooth the
    estimate, but their lag destabilises the time-delay estimate N̂ = τ_h − M̂ q̈̂ at M̂ = nominal.
    """

    model_config = _FROZEN
    lam: int = Field(2, description="Λ, polynomial degree (>= 2)")
    window_s: float | None = Field(None, description="ς, s; None = (Λ + ½)·h")

    def resolve(self, h_s: float) -> EstimatorParams:
        window = self.window_s if self.window_s is not None else (self.lam + 0.5) * h_s
        return EstimatorParams(lam=self.lam, window_s=window)


class ControllerSection(BaseModel):
    """Which law runs and its gains. m_hat = "nominal" uses the plant's unloaded inertia."""

    model_config = _FROZEN
    kind: LawKind = "tarc"
    k1: MatrixSpec = Field(25.0, description="K1, 1/s²")
    k2: MatrixSpec = Field(10.0, description="K2, 1/s")
    m_hat: MatrixSpec | Literal["nominal"] = "nominal"
    m_hat_scale: float = Field(1.0, gt=0.0, description="M̂ = m_hat_scale · (nominal or given M̂); TDC practice: M̂ below M")
    torque_limit_nm: float | None = Field(None, description="law-side limit; None = the plant's actuator limit")
    estimator: EstimatorSection = EstimatorSection()
    tarc: TarcParams = TarcParams()
    asmc: AsmcParams = AsmcParams()


class SimSection(BaseModel):
    """Evaluation settings of the in-process closed loop."""

    model_config = _FROZEN
    transient_s: float = Field(2.0, ge=0.0, description="metrics use t >= transient_s")
    divergence_error_rad: float = Field(20.0, gt=0.0, description="‖e1‖ beyond this (or non-finite) = diverged")
    initial_error_rad: float = Field(0.0, description="offset added to every axis of q(0) (tests convergence)")


class TransportSection(BaseModel):
    """Zenoh set-up of distributed runs (issue 4): peer mode, scouting off, explicit endpoints."""

    model_config = _FROZEN
    mode: Literal["peer", "client"] = "peer"
    connect: list[str] = Field(default_factory=list, description="extra Zenoh endpoints to connect to")
    listen: list[str] = Field(default_factory=list, description="extra Zenoh endpoints to listen on")
    sensing_rate_hz: float = Field(200.0, gt=0.0, description="plant emulator sensor publication rate, Hz")
    controller_phase_s: float | None = Field(
        None, ge=0.0, description="controller samples this long after each sensing instant (< h), s; "
        "None = min(1 ms, h/4); 0 aligns both clocks and the controller then uses the previous sample")
    watchdog_s: float | None = Field(None, gt=0.0, description="plant command watchdog, s; None = max(0.1 s, 5·h)")
    heartbeat_s: float = Field(0.2, gt=0.0, description="NodeStats heartbeat period of every node, s")
    start_timeout_s: float | None = Field(600.0, gt=0.0, description="a node waits this long for `start`, s; None = forever")
    max_catch_up_s: float = Field(0.05, gt=0.0, description="plant integrates at most this much late wall time per wake-up, s (the rest is dropped and counted)")
    max_measurement_age_s: float | None = Field(
        None, gt=0.0, description="the controller sends zero torque once its freshest measurement is older than this, s; "
        "None = max(0.05 s, 5·h)")
    clock_offset_ns: int = Field(
        0, description="controller clock minus plant clock, ns (0 on one machine or network namespaces sharing "
        "CLOCK_MONOTONIC; measure it for real multi-host runs): the controller adds it to plant timestamps, "
        "the plant subtracts it from controller timestamps")

    def phase_for(self, h_s: float) -> float:
        """The effective controller phase, s: controller_phase_s or min(1 ms, h/4)."""
        return self.controller_phase_s if self.controller_phase_s is not None else min(0.001, h_s / 4.0)

    def watchdog_for(self, h_s: float) -> float:
        """The effective watchdog timeout, s: watchdog_s or max(0.1 s, 5·h)."""
        return self.watchdog_s if self.watchdog_s is not None else max(0.1, 5.0 * h_s)

    def measurement_age_for(self, h_s: float) -> float:
        """The effective controller measurement-age limit, s: max_measurement_age_s or max(0.05 s, 5·h)."""
        return self.max_measurement_age_s if self.max_measurement_age_s is not None else max(0.05, 5.0 * h_s)


class VerdictSection(BaseModel):
    """Pass/fail thresholds of a distributed run (``tarc-hil run``, issue 4; see harness/summary.py).

    A run fails if a node died, hung (no heartbeat for ``heartbeat_timeout_s``) or was not ready
    within ``readiness_timeout_s``; if it was interrupted (a SIGINT/SIGTERM or the caller's stop
    event at any time before summary.json is written); if max ‖e1‖ > sim.divergence_error_rad;
    if the max cross-track distance (t >= sim.transient_s) exceeds ``max_cross_track_m``; if the
    plant applied no command; and, on the actuator safety path: if the plant's command watchdog
    tripped inside the run window (zero torque for want of a fresh command; the count is the
    largest of the plant's ``watchdog`` events, its NodeStats ``watchdog_trips`` counter increase
    and the PlantTruth ``watchdog_tripped`` rising edges; only when ``fail_on_watchdog_trip``); or
    if the max effective delay (PlantTruth: age of the measurement behind the torque acting)
    exceeds ``effective_delay_limit_for(h)`` = ``max_effective_delay_s``, default max(0.1 s, 10·h)
    — a healthy loop holds each command about h plus a few ms of latency, so ten samples old
    means the torque acts on stale data (beyond that the watchdog, max(0.1 s, 5·h), would
    normally trip). Default 0.05 m: the in-process sim of the default scenario stays within
    ~1 mm of the path (max 0.4–1.3 mm over the four laws at h = 10 ms, `tarc-hil sim --compare`)
    and the Pioneer-3 DX is ~0.38 m wide, so 5 cm off the path is a loop clearly degraded by the
    transport, while a healthy distributed run (a few ms of extra delay) stays one to two orders
    of magnitude inside it.
    """

    model_config = _FROZEN
    max_cross_track_m: float = Field(0.05, gt=0.0, description="max distance of the robot to the path, m (WMR only)")
    heartbeat_timeout_s: float = Field(0.75, gt=0.0, description="no NodeStats heartbeat for this long = node hung, s")
    readiness_timeout_s: float = Field(30.0, gt=0.0, description="every node must declare its liveliness token within this, s")
    fail_on_watchdog_trip: bool = Field(True, description="fail the run if the plant's command watchdog tripped during it")
    max_effective_delay_s: float | None = Field(
        None, gt=0.0, description="max effective delay (age of the data behind the applied torque), s; "
        "None = max(0.1 s, 10·h)")

    def effective_delay_limit_for(self, h_s: float) -> float:
        """The effective-delay limit, s: max_effective_delay_s or max(0.1 s, 10·h)."""
        return self.max_effective_delay_s if self.max_effective_delay_s is not None else max(0.1, 10.0 * h_s)


class Scenario(BaseModel):
    """A whole run. Load with ``load_scenario(path, overrides)``."""

    model_config = _FROZEN
    name: str = "default"
    rig: str = Field("rig0", pattern=r"^[A-Za-z0-9_\-]+$", description="namespaces Zenoh keys hil/<rig>/…")
    plant: PlantKind = "pioneer3dx"
    pioneer3dx: Pioneer3DXConfig = Pioneer3DXConfig(payload_kg=5.0)
    arm2: Arm2Config = Arm2Config(payload_kg=1.0)
    path: PathConfig = PathConfig()
    arm_trajectory: ArmTrajectoryConfig = ArmTrajectoryConfig()
    controller: ControllerSection = ControllerSection()
    h_s: float = Field(0.01, description="sampling interval h, s")
    duration_s: float = Field(20.0, gt=0.0, description="run length, s")
    seed: int = Field(0, ge=0, description="seeds the disturbance phases (and any randomness)")
    sim: SimSection = SimSection()
    transport: TransportSection = TransportSection()
    verdict: VerdictSection = VerdictSection()

    @model_validator(mode="after")
    def _check(self) -> "Scenario":
        if not (self.h_s > 0.0 and np.isfinite(self.h_s)):
            raise ConfigError("h_s", self.h_s, "sampling interval must be a finite number > 0 s")
        if self.h_s > self.duration_s:
            raise ConfigError("h_s", self.h_s, f"sampling interval must not exceed duration_s = {self.duration_s} s")
        if self.transport.phase_for(self.h_s) >= self.h_s:
            raise ConfigError("transport.controller_phase_s", self.transport.controller_phase_s, f"must be < h_s = {self.h_s} s")
        substep = self.plant_config.substep_s
        if substep > self.h_s:
            raise ConfigError(f"{self.plant}.substep_s", substep, f"integration step must be <= h_s = {self.h_s} s")
        # Building the law config validates gains, M̂, estimator window against h.
        self.law_config(m_hat_nominal=np.eye(self.n))
        return self

    @property
    def n(self) -> int:
        return 2

    @property
    def plant_config(self) -> Pioneer3DXConfig | Arm2Config:
        return self.pioneer3dx if self.plant == "pioneer3dx" else self.arm2

    @property
    def reference_config(self) -> PathConfig | ArmTrajectoryConfig:
        return self.path if self.plant == "pioneer3dx" else self.arm_trajectory

    def law_config(self, m_hat_nominal: np.ndarray) -> AnyLawConfig:
        """The controller config of this scenario; ``m_hat_nominal`` replaces m_hat = "nominal"."""
        c = self.controller
        base = m_hat_nominal if c.m_hat == "nominal" else as_matrix(c.m_hat, self.n, "controller.m_hat")
        m_hat: Any = (c.m_hat_scale * np.asarray(base)).tolist()
        limit = c.torque_limit_nm if c.torque_limit_nm is not None else self.plant_config.torque_limit_nm
        common: dict[str, Any] = dict(n=self.n, h_s=self.h_s, k1=c.k1, k2=c.k2, m_hat=m_hat, torque_limit_nm=limit)
        estimator = c.estimator.resolve(self.h_s)
        if c.kind == "tdc":
            return TdcConfig(**common)
        if c.kind == "ftdc":
            return FtdcConfig(**common, estimator=estimator)
        if c.kind == "tarc":
            return TarcConfig(**common, estimator=estimator, **c.tarc.model_dump())
        return AsmcConfig(**common, estimator=estimator, **c.asmc.model_dump())

    def with_overrides(self, overrides: dict[str, Any]) -> "Scenario":
        """A copy with dotted-key overrides applied, e.g. {"controller.kind": "tdc", "h_s": 0.02}."""
        return scenario_from_dict(apply_overrides(self.model_dump(mode="python"), overrides))


def apply_overrides(data: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Set dotted keys in a nested dict (copying the path), creating tables as needed."""
    out = _deep_copy(data)
    for dotted, value in overrides.items():
        if value is None:
            continue
        keys = dotted.split(".")
        node = out
        for key in keys[:-1]:
            child = node.get(key)
            if not isinstance(child, dict):
                child = {}
                node[key] = child
            node = child
        node[keys[-1]] = value
    return out


def _deep_copy(d: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in d.items()}


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Validate a nested dict into a Scenario; any failure is a ConfigError naming field and rule."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise config_error_from_validation(exc, "scenario") from None


def load_scenario(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> Scenario:
    """Load a scenario TOML file (None = the defaults) and apply dotted-key overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError("scenario", str(p), f"scenario file must be readable ({exc.strerror})") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("scenario", str(p), f"must be valid TOML ({exc})") from None
    return scenario_from_dict(apply_overrides(data, overrides or {}))
