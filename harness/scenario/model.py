"""The scenario: one typed model (pydantic) for a whole run, loaded from TOML, overridable.

A scenario names the plant and its parameters, the reference path, the control law and its
gains, the sampling interval h, the duration, and (for distributed runs) the transport and the
verdict thresholds. Every field has a unit in its name or description and a default;
``tarc-hil sim`` and ``tarc-hil run`` take ``--scenario FILE.toml`` plus flags that override
single fields.

Fields whose default depends on h are ``None`` ("auto") in the model the user writes, and are
written out by ``Scenario.resolved()`` — once, in one place (``_resolved_values``) — before
anything runs: the scenario handed to nodes, written to DIR/scenario.toml and stored in
summary.json is always the resolved one, so a reader sees what a run used. Overrides apply to
the user's model, so changing h re-derives every auto value.

The law parameters (``controller.estimator``, ``controller.tarc``, ``controller.asmc``) are the
control core's own models (``controller.config``): one set of defaults for ``make_law`` and for
scenarios. Our choices for the default scenario (the paper's experimental section is missing) are
documented in the README: Pioneer-3 DX following a figure-eight at 0.4 m/s after a 2 s smooth
start, an unknown 5 kg payload, viscous + Coulomb friction, bounded disturbance of 0.3 N·m,
h = 10 ms, K1 = 25, K2 = 10, M̂ = nominal (unloaded) inertia.
"""

from __future__ import annotations

import math
import types
import typing
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from controller.config import (
    AnyLawConfig,
    AsmcConfig,
    AsmcParams,
    EstimatorParams,
    FtdcConfig,
    TarcConfig,
    TarcParams,
    TdcConfig,
)
from controller.errors import ConfigError, config_error_from_validation
from controller.matrices import MatrixSpec, as_matrix
from controller.types import ValidatedModel
from harness.impairment.config import LinkConfig
from plant_emulator.config import Arm2Config, ArmTrajectoryConfig, PathConfig, Pioneer3DXConfig

_FROZEN = ConfigDict(frozen=True, extra="forbid")
_FINITE = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
"""Sections whose numbers are all finite (the verdict's thresholds may be inf: no limit)."""

LawKind = Literal["tarc", "ftdc", "tdc", "asmc"]
PlantKind = Literal["pioneer3dx", "arm2"]
RIG_PATTERN = r"^[A-Za-z0-9_\-]+$"
"""A rig name: one Zenoh key segment (``hil/<rig>/…``)."""
LAW_KINDS: tuple[LawKind, ...] = ("tarc", "ftdc", "tdc", "asmc")
PLANT_KINDS: tuple[PlantKind, ...] = ("pioneer3dx", "arm2")


class ControllerSection(ValidatedModel):
    """Which law runs and its gains. m_hat = "nominal" uses the plant's unloaded inertia."""

    model_config = _FINITE
    kind: LawKind = "tarc"
    k1: MatrixSpec = Field(25.0, description="K1, 1/s²")
    k2: MatrixSpec = Field(10.0, description="K2, 1/s")
    m_hat: MatrixSpec | Literal["nominal"] = "nominal"
    m_hat_scale: float = Field(1.0, gt=0.0, description="M̂ = m_hat_scale · (nominal or given M̂); TDC practice: M̂ below M")
    torque_limit_nm: float | None = Field(None, description="law-side limit, N·m; None = the plant's actuator limit")
    estimator: EstimatorParams = EstimatorParams()
    tarc: TarcParams = TarcParams()
    asmc: AsmcParams = AsmcParams()


class SimSection(ValidatedModel):
    """Evaluation settings shared by the in-process loop and distributed runs."""

    model_config = _FINITE
    transient_s: float = Field(2.0, ge=0.0, description="metrics use t >= transient_s")
    divergence_error_rad: float = Field(20.0, gt=0.0, description="‖e1‖ beyond this (or non-finite) = diverged")
    initial_error_rad: float = Field(0.0, description="offset added to every axis of q(0) (tests convergence)")
    latency_s: float = Field(0.0, ge=0.0, allow_inf_nan=False,
                             description="in-process sim only: the torque computed at t_k acts from t_k + latency_s "
                             "(zero-order hold; the previous command is held until then), s (finite, >= 0)")


_SECURITY = "use transport.security (it writes every session's credentials and access control)"
HARNESS_ZENOH_KEYS: dict[tuple[str, ...], str] = {
    ("mode",): "use transport.mode",
    ("connect",): "use transport.connect",
    ("listen",): "use transport.listen",
    ("scouting",): "the harness sets it (multicast off, so that runs on one network never meet; gossip finds the peers)",
    ("id",): "each session needs its own (Zenoh draws one)",
    ("access_control",): _SECURITY,
    ("transport", "auth"): _SECURITY,
    ("transport", "link", "tls"): _SECURITY,
    ("transport", "link", "protocols"): _SECURITY,
    ("adminspace",): "the admin space stays off: it would let any session read and change the others' configs",
}
"""Zenoh config paths (by leading segments) that ``transport.zenoh_cfg`` may not set, and what to use instead."""


CLOCK_OFFSET_RULE = ('must be an integer number of ns (controller clock − plant clock; 0 on one host) or "auto" '
                     '(measured by the clock exchange)')


class TransportSection(ValidatedModel):
    """Timing and Zenoh set-up of distributed runs: peer mode, scouting off, explicit endpoints.

    sampling: "timer" — the controller samples on its own clock, φ after each sensing instant;
    "on_sensor" — it runs on each arriving measurement (as the Pioneer's host client runs on each
    status packet), at most once per h; None (default) — ``on_sensor`` on runs over a CAN path
    (``Scenario.with_can_path_defaults``: there it measured better on the theory check),
    ``timer`` otherwise (``Scenario.resolved``). Its times and rates are finite (None says "none"
    or "default" where a field allows it; an inf would overflow the integer ns of the nodes).
    """

    model_config = _FINITE
    mode: Literal["peer", "client"] = "peer"
    connect: list[str] = Field(default_factory=list, description="extra Zenoh endpoints to connect to")
    listen: list[str] = Field(default_factory=list, description="extra Zenoh endpoints to listen on")
    sensing_rate_hz: float = Field(200.0, gt=0.0, description="plant emulator sensor publication rate, Hz")
    sampling: Literal["timer", "on_sensor"] | None = Field(
        None, description="controller sampling mode; None = on_sensor over a CAN path, timer otherwise")
    controller_phase_s: float | None = Field(
        None, ge=0.0, description="controller samples this long after each sensing instant (< h), s; "
        "None = min(1 ms, h/4); 0 aligns both clocks (the controller then uses the previous sample in real "
        "time, the current one in lockstep)")
    watchdog_s: float | None = Field(None, gt=0.0, description="plant command watchdog, s; None = max(0.1 s, 5·h)")
    heartbeat_s: float = Field(0.2, gt=0.0, description="NodeStats heartbeat period of every node, s")
    start_timeout_s: float | None = Field(600.0, gt=0.0, description="a node waits this long for `start`, s; None = forever")
    max_catch_up_s: float = Field(0.05, gt=0.0, description="plant integrates at most this much late wall time per "
                                  "wake-up, s (the rest is dropped and counted)")
    max_measurement_age_s: float | None = Field(
        None, gt=0.0, description="the controller sends zero torque once its freshest measurement is older than this, "
        "s; None = max(0.05 s, 5·h)")
    clock_offset_ns: int | Literal["auto"] = Field(
        0, description="controller clock minus plant clock, ns: the controller adds it to plant timestamps, the "
        "plant subtracts it from controller timestamps. 0: one machine or network namespaces sharing "
        "CLOCK_MONOTONIC; \"auto\": measured before start by the clock exchange (separate hosts)")
    clock_sync_rounds: int = Field(
        8, ge=0, description="rounds of the NTP-style clock exchange between the controller and the sensor publisher (the "
        "plant; over CAN the bridge) before start (the one with "
        "the smallest round trip gives the offset, reported in summary.json clock_sync); 0 = no exchange")
    clock_sync_interval_s: float = Field(0.002, gt=0.0, le=1.0, description="between two clock probes, s")
    run_ahead: bool | None = Field(
        None, description="timer sampling: the law runs as the measurement the next instant will sample arrives "
        "and the instant only builds and puts the command (the same commands; the law's work off the command "
        "path); None = on in real-time runs, off in lockstep (simulated time: nothing to gain)")
    delivery: Literal["inline", "queue"] = Field(
        "inline", description="how a sample reaches the plant, controller and bridge: inline — on the transport's "
        "receive thread when the node is idle (no thread wake-up; node code still runs one piece at a time), else "
        "queued; queue — always through the node's executor thread. The recorder and link nodes always queue")
    realtime_priority: int = Field(
        50, strict=True,
        description="SCHED_FIFO priority of the plant, controller and bridge processes (1..99; with mlockall), "
        "where the kernel permits it (else they run as they are and summary.json processes.<node>.scheduling says "
        "why); 0 = off. The orchestrator and the recorder never run at a real-time priority")
    cpu_latency_us: int | None = Field(
        None, ge=0, le=2_000_000_000, strict=True,
        description="a CPU wake-up latency limit (µs) the plant, controller and bridge processes hold while they "
        "run (PM QoS /dev/cpu_dma_latency, as cyclictest holds one; root only, else summary.json "
        "processes.<node>.scheduling says why): 0 keeps idle CPUs polling instead of halting, so a "
        "message wakes its receiver without the wake-up of a halted CPU (README Benchmarks: the Zenoh round trip and "
        "the command path it shortens). The whole machine's idle CPUs spin while a run holds it; None = off")
    security: Literal["off", "acl", "tls"] = Field(
        "off", description="off: plain TCP; acl: user/password authentication + Zenoh access control (only the "
        "controller may put on cmd/**, only the plant on sensors/**, …); tls: mutual TLS (a certificate per node) "
        "+ the same access control by certificate common name (docs/security.md)")
    security_dir: str | None = Field(
        None, description="directory with the credentials to use (a bundle from `python -m harness.run.security`); "
        "None = fresh credentials generated in the run directory for every run")
    zenoh_cfg: list[str] = Field(
        default_factory=list,
        description="Zenoh config items KEY:VALUE (KEY a config path, VALUE JSON5) applied to every session of the "
        "run, the orchestrator's router included, after the harness's own settings (README Limits: Zenoh's "
        "low-latency transport, measured). Endpoints, mode and scouting stay the harness's (transport.connect, "
        "transport.listen, transport.mode)")

    @field_validator("clock_offset_ns", mode="before")
    @classmethod
    def _offset_word(cls, v: Any) -> Any:
        if isinstance(v, str) and v != "auto" or isinstance(v, float) and not (math.isfinite(v) and v.is_integer()):
            raise ValueError(CLOCK_OFFSET_RULE)
        return v

    @field_validator("clock_offset_ns", mode="after")
    @classmethod
    def _offset_range(cls, v: int | Literal["auto"]) -> int | Literal["auto"]:
        if isinstance(v, int) and not -(2**63) < v < 2**63:
            raise ValueError("must be within ±2⁶³ ns, a time stamp's range (two hosts' monotonic clocks differ by "
                             "at most their uptimes)")
        return v

    @model_validator(mode="after")
    def _check_priority(self) -> "TransportSection":
        p = self.realtime_priority
        if isinstance(p, bool) or not 0 <= p <= 99:
            raise ConfigError("realtime_priority", p, "must be 0 (off) or a SCHED_FIFO priority 1..99")
        return self

    @model_validator(mode="after")
    def _check_zenoh_cfg(self) -> "TransportSection":
        for item in self.zenoh_cfg:
            path, sep, value = item.partition(":")
            if not sep or not path.strip() or not value.strip():
                raise ConfigError("transport.zenoh_cfg", item, "each item must be KEY:VALUE (a Zenoh config path "
                                  "and a JSON5 value), e.g. transport/link/tx/lease:12000")
            segments = tuple(p.strip() for p in path.split("/") if p.strip())
            for prefix, instead in HARNESS_ZENOH_KEYS.items():
                if segments[:len(prefix)] == prefix:
                    raise ConfigError("transport.zenoh_cfg", item, f"{'/'.join(prefix)!r} is not for zenoh_cfg: {instead}")
        return self


class VerdictSection(ValidatedModel):
    """Pass/fail thresholds of a distributed run (rules in ``harness.evaluate.verdict``).

    A run fails if a node died, hung (no heartbeat for ``heartbeat_timeout_s``) or was not ready
    within ``readiness_timeout_s``; if it was interrupted (a SIGINT/SIGTERM or the caller's stop
    event at any time before summary.json is written); if max ‖e1‖ > sim.divergence_error_rad;
    if the max cross-track distance (t >= sim.transient_s) exceeds ``max_cross_track_m``; if the
    plant applied no command; and, on the actuator safety path: if the plant's command watchdog
    tripped inside the run window (only when ``fail_on_watchdog_trip``); or if the max effective
    delay (age of the measurement behind the torque acting) exceeds ``max_effective_delay_s``,
    default max(0.1 s, 10·h) — a healthy loop holds each command about h plus a few ms of
    latency, so ten samples old means the torque acts on stale data. Default cross-track limit
    0.05 m: the in-process sim of the default scenario stays within ~1 mm of the path and the
    Pioneer-3 DX is ~0.38 m wide, so 5 cm off the path is a loop clearly degraded by the transport.

    Against theory (``harness.evaluate.theory_check``; issue 8) a run also fails if the error is
    not ultimately bounded (the peak ‖e1‖ of the last third of t >= sim.transient_s is more than
    ``uub_max_growth`` times the middle third's), if its RMS ‖e1‖ after the transient exceeds
    ``max_rms_error_rad``, if the plant's torque was saturated in more than
    ``max_saturated_fraction`` of its samples after the transient (a saturated limit cycle is
    bounded, but it is not a pass), if the plant skipped physics time (``dropped_ns`` > 0; with
    ``fail_on_dropped_time`` false it is a warning instead) and, only with
    ``require_within_theory``, if the measured timing (interval p99, latency p99) lies outside the
    exact sampled-data stability region of the run's law (or could not be checked). Defaults:

    - ``max_rms_error_rad`` = 0.03 rad: the default scenario's RMS error is 0.0017 rad in
      ``tarc-hil sim`` and 0.0031-0.0073 rad in distributed 20 s ``tarc-hil run``s (latency p99
      7-9 ms and TARC's drifting ĉ make it worse than the sim): 4x or more below the bound. The
      review's saturated limit cycle (``tarc-hil sim --controller tdc --payload-kg 0 --set
      controller.m_hat_scale=1.6 --h 0.03``) has 0.109 rad in the sim (3.6x above) and 0.26-0.27
      rad distributed. 0.03 is close to the geometric mean of 0.0073 and 0.109 (0.028): about 4x
      from both.
    - ``max_saturated_fraction`` = 0.05: no default-scenario sim or run saturates after the
      transient (fraction 0); the limit cycle above saturates in 25.8 % of its periods (54-67 % of
      the plant's samples distributed). The emulator
      validation uses 1 % (``harness.theory_sampled.SIM_MAX_SATURATED_FRACTION``) because there it
      marks the onset of breakdown in a noise-free loop; a run verdict must tolerate the brief
      saturation after a transport hiccup, which the other rules report on their own.
    - ``uub_max_growth`` = 2.5: healthy loops are not monotone. With the figure-eight's curvature
      and the disturbance's sinusoids the last-over-middle peak ratio of healthy sims reaches 1.5
      (default scenario, max over 4 laws and 5 seeds, 6 s), 1.42 (20 s), 1.64 (60 s) and 1.8
      (arm scenario, 10 s); the paper's TARC, whose ĉ drifts, 1.85 (30 s); ASMC at 30 s, whose
      overestimated gain saturates 16.8 % of its periods, 4.27 (``tarc-hil sim --compare --seeds 5
      --duration D``, column "growth (max)"; docs/theory.md). 2.5 is 1.35x above the largest
      healthy value and well below the degrading loop's.
    - ``uub_floor_rad`` = 0.025 rad: an ultimate bound below which no ratio counts as growth. A
      stall on a loaded machine puts one spike into a short run (a 6 s run at load 5: last-third
      peak 0.0143 rad, 2.57x a quiet middle third) without anything growing, and a healthy 20 s
      run at low load showed 2.09 (peaks 0.0105 against 0.0050 rad); healthy 20 s distributed runs
      of the default scenario peak at 0.0105-0.023 rad. A growing mode crosses 0.025 rad (1.4° of
      wheel angle) on its way.
    - ``uub_min_window_s`` = 3 s: each third then spans >= 1 s, two periods of the disturbance's
      fastest component (1.9 Hz); shorter windows compare noise (a 2.5 s run leaves 0.5 s after the
      transient: ratio 2.33 in a healthy lockstep run). A run too short is not judged on UUB and
      says so in its warnings.
    """

    model_config = _FROZEN
    max_cross_track_m: float = Field(0.05, gt=0.0, description="max distance of the robot to the path, m (WMR only)")
    heartbeat_timeout_s: float = Field(2.0, gt=0.0, description="no NodeStats heartbeat for this long = node hung, s "
                                       "(10 heartbeats: the recorder, not real-time, can pause ~1 s on a loaded 2-core host)")
    readiness_timeout_s: float = Field(30.0, gt=0.0, description="every node must declare its liveliness token "
                                       "within this, s")
    fail_on_watchdog_trip: bool = Field(True, description="fail the run if the plant's command watchdog tripped during it")
    max_effective_delay_s: float | None = Field(
        None, gt=0.0, description="max effective delay (age of the data behind the applied torque), s; "
        "None = max(0.1 s, 10·h)")
    max_rms_error_rad: float = Field(0.03, gt=0.0, allow_inf_nan=False,
                                     description="max RMS ‖e1‖ over t >= sim.transient_s, rad")
    max_saturated_fraction: float = Field(0.05, ge=0.0, le=1.0, description="max fraction of the plant's samples "
                                          "(t >= sim.transient_s) with the torque saturated on some axis")
    uub_max_growth: float = Field(2.5, ge=1.0, allow_inf_nan=False, description="UUB: the last third's peak ‖e1‖ "
                                  "may exceed the middle third's by at most this factor")
    uub_floor_rad: float = Field(0.025, ge=0.0, allow_inf_nan=False, description="UUB: a last third whose peak "
                                 "‖e1‖ stays at or below this is bounded whatever its ratio to the middle third's, rad")
    uub_min_window_s: float = Field(3.0, gt=0.0, allow_inf_nan=False, description="UUB is judged only when "
                                    "t >= sim.transient_s spans at least this long, s (else a warning)")
    require_within_theory: bool = Field(False, description="fail the run if the measured timing is outside the "
                                        "exact sampled stability region of its law (or cannot be checked)")
    fail_on_dropped_time: bool = Field(True, description="fail the run if the plant skipped physics time "
                                       "(dropped_ns > 0); false makes it a warning")

    @field_validator("*", mode="before")
    @classmethod
    def _not_nan(cls, v: Any) -> Any:
        """nan is no threshold (its comparisons are all false: the range rules would name a bound it
        does not break); inf stays allowed where a field says so (no limit)."""
        if isinstance(v, float) and math.isnan(v):
            raise ValueError("must be a number, not nan")
        return v


class Scenario(ValidatedModel):
    """A whole run. Load with ``load_scenario(path, overrides)``; run with ``resolved()``."""

    model_config = _FROZEN
    name: str = "default"
    rig: str = Field("rig0", pattern=RIG_PATTERN, description="namespaces Zenoh keys hil/<rig>/…")
    plant: PlantKind = "pioneer3dx"
    pioneer3dx: Pioneer3DXConfig = Pioneer3DXConfig(payload_kg=5.0)
    arm2: Arm2Config = Arm2Config(payload_kg=1.0)
    path: PathConfig = PathConfig()
    arm_trajectory: ArmTrajectoryConfig = ArmTrajectoryConfig()
    controller: ControllerSection = ControllerSection()
    h_s: float = Field(0.01, description="sampling interval h, s")
    duration_s: float = Field(20.0, description="run length, s (finite, > 0)")
    seed: int = Field(0, ge=0, description="seeds the disturbance phases (and any randomness)")
    sim: SimSection = SimSection()
    transport: TransportSection = TransportSection()
    verdict: VerdictSection = VerdictSection()
    links: list[LinkConfig] = Field(
        default_factory=list, description="impaired links between the nodes ([[links]]: harness.impairment.LinkConfig); "
        "several on one direction chain in this order")

    @model_validator(mode="after")
    def _check(self) -> "Scenario":
        problems: list[ConfigError] = []
        names = [link.name for link in self.links]
        for i, name in enumerate(names):
            if name in names[:i]:
                problems.append(ConfigError(f"links[{i}].name", name, "link names must be unique (they key hil/<rig>/link/<name>/…)"))
        if not (self.h_s > 0.0 and math.isfinite(self.h_s)):
            problems.append(ConfigError("h_s", self.h_s, "sampling interval must be a finite number > 0 s"))
        if not (self.duration_s > 0.0 and math.isfinite(self.duration_s)):
            problems.append(ConfigError("duration_s", self.duration_s, "run length must be a finite number > 0 s"))
        if problems:
            raise ConfigError.collect(problems)
        if self.h_s > self.duration_s:
            problems.append(ConfigError("h_s", self.h_s, f"sampling interval must not exceed duration_s = {self.duration_s} s"))
        for i, link in enumerate(self.links):  # outage windows count from the run's start
            for j, window in enumerate(link.outages):
                if window.start_s >= self.duration_s:
                    problems.append(ConfigError(f"links[{i}].outages[{j}].start_s", window.start_s,
                                                f"an outage must start before the run ends (duration_s = "
                                                f"{self.duration_s} s): this one would never happen"))
        values = _resolved_values(self)
        if self.transport.clock_offset_ns == "auto" and self.transport.clock_sync_rounds < 1:
            problems.append(ConfigError("transport.clock_sync_rounds", self.transport.clock_sync_rounds,
                                        'must be >= 1 when transport.clock_offset_ns = "auto" (the offset is measured)'))
        if values["transport.controller_phase_s"] >= self.h_s:
            problems.append(ConfigError("transport.controller_phase_s", self.transport.controller_phase_s,
                                        f"must be < h_s = {self.h_s} s"))
        substep = self.plant_config.substep_s
        if substep > self.h_s:
            problems.append(ConfigError(f"{self.plant}.substep_s", substep, f"integration step must be <= h_s = {self.h_s} s"))
        try:  # building the law config validates gains, M̂, the estimator window against h
            self.law_config(m_hat_nominal=np.eye(self.n))
        except ConfigError as exc:
            problems.append(exc)
        if problems:
            raise ConfigError.collect(problems)
        return self

    @property
    def n(self) -> int:
        """Plant dimension (both plants have two axes)."""
        return 2

    @property
    def plant_config(self) -> Pioneer3DXConfig | Arm2Config:
        return self.pioneer3dx if self.plant == "pioneer3dx" else self.arm2

    @property
    def reference_config(self) -> PathConfig | ArmTrajectoryConfig:
        return self.path if self.plant == "pioneer3dx" else self.arm_trajectory

    def resolved(self) -> "Scenario":
        """This scenario with every h-dependent auto value written out (idempotent)."""
        return scenario_from_dict(apply_overrides(self.model_dump(mode="python"), _resolved_values(self)))

    @property
    def is_resolved(self) -> bool:
        """True when no auto (None) value is left."""
        return all(_lookup(self, k) is not None for k in _resolved_values(self))

    def law_config(self, m_hat_nominal: np.ndarray) -> AnyLawConfig:
        """The controller config of this scenario; ``m_hat_nominal`` replaces m_hat = "nominal"."""
        c = self.controller
        base = m_hat_nominal if c.m_hat == "nominal" else as_matrix(c.m_hat, self.n, "controller.m_hat")
        m_hat: Any = (c.m_hat_scale * np.asarray(base)).tolist()
        limit = c.torque_limit_nm if c.torque_limit_nm is not None else self.plant_config.torque_limit_nm
        common: dict[str, Any] = dict(n=self.n, h_s=self.h_s, k1=c.k1, k2=c.k2, m_hat=m_hat, torque_limit_nm=limit)
        estimator = c.estimator.resolved(self.h_s)
        try:
            if c.kind == "tdc":
                return TdcConfig(**common)
            if c.kind == "ftdc":
                return FtdcConfig(**common, estimator=estimator)
            if c.kind == "tarc":
                return TarcConfig(**common, estimator=estimator, **c.tarc.model_dump())
            return AsmcConfig(**common, estimator=estimator, **c.asmc.model_dump())
        except ConfigError as exc:
            raise _prefixed(exc, "controller") from None

    def with_overrides(self, overrides: dict[str, Any]) -> "Scenario":
        """A copy with dotted-key overrides applied, e.g. {"controller.kind": "tdc", "h_s": 0.02}."""
        return scenario_from_dict(apply_overrides(self.model_dump(mode="python"), overrides))

    def with_can_path_defaults(self) -> "Scenario":
        """This scenario as a run over a CAN path takes it: what it leaves automatic of the sampling mode
        becomes ``CAN_SAMPLING`` and of the timer's phase ``min(CAN_CONTROLLER_PHASE_S, h/4)`` (unchanged
        where set). The orchestrator applies it to a run it gives a CAN link, and a node process to a
        plan with one (``harness.nodes.runner``), so a node started by hand from the plan and the
        original scenario resolves the same way as the orchestrator's own nodes."""
        tr = self.transport
        overrides: dict[str, object] = {}
        if tr.sampling is None:
            overrides["transport.sampling"] = CAN_SAMPLING
        if tr.controller_phase_s is None:
            overrides["transport.controller_phase_s"] = min(CAN_CONTROLLER_PHASE_S, self.h_s / 4)
        return self.with_overrides(overrides) if overrides else self


CAN_CONTROLLER_PHASE_S = 0.003
"""Over CAN the controller samples min(3 ms, h/4) after each sensing instant unless the scenario sets
``transport.controller_phase_s`` (the direct default is min(1 ms, h/4)): the sample crosses the bus
and the bridge before Zenoh, and with 1 ms it missed the controller's instant for most samples on
this machine, which then used the one sensed 5 ms earlier (docs/can.md: the figures)."""

CAN_SAMPLING = "on_sensor"
"""Over CAN the controller runs on each arriving measurement unless the scenario sets
``transport.sampling``: with the timer's phase a sample that crossed the bus and the bridge late is
missed and the one sensed 5 ms earlier used. On the theory check (issue 12's rule for the default)
on_sensor measured better over CAN: ten alternating 10 s default runs (README, *Limits*), all inside
the sampled region, effective delay p99 12.7-13.0 ms against the timer's 13.6-13.9 ms, margin ratio
0.140-0.154 against 0.144-0.156."""

_LAW_FIELD_SECTIONS = {"alpha": "tarc", "epsilon": "tarc", "gamma": "tarc", "c_hat0": "tarc", "q_lyap": "tarc",
                       "variant": "tarc", "sigma": "tarc",
                       "lambda_s": "asmc", "c_bar": "asmc", "rho": "asmc", "threshold": "asmc", "derivative": "asmc"}


def _prefixed(exc: ConfigError, section: str) -> ConfigError:
    """The law config's error with scenario names: k1 -> controller.k1, alpha -> controller.tarc.alpha."""
    out: list[ConfigError] = []
    for name, value, rule in exc.problems:
        head = name.split(".", 1)[0]
        sub = _LAW_FIELD_SECTIONS.get(head)
        if head in ("h_s", "n"):
            full = name
        else:
            full = f"{section}.{sub}.{name}" if sub else f"{section}.{name}"
        out.append(ConfigError(full, value, rule))
    return ConfigError.collect(out)


def _lookup(scenario: Scenario, dotted: str) -> Any:
    node: Any = scenario
    for part in dotted.split("."):
        node = getattr(node, part)
    return node


def _resolved_values(s: Scenario) -> dict[str, Any]:
    """Every h-dependent default, keyed by dotted field (the one place these rules live).

    sampling = timer; controller_phase_s = min(1 ms, h/4); watchdog_s = max(0.1 s, 5·h); max_measurement_age_s =
    max(0.05 s, 5·h); estimator.window_s = (Λ + ½)·h; max_effective_delay_s = max(0.1 s, 10·h);
    controller.torque_limit_nm = the plant's actuator limit. Values already set are kept.
    """
    h = s.h_s
    tr, v, c = s.transport, s.verdict, s.controller
    return {
        "transport.sampling": tr.sampling if tr.sampling is not None else "timer",
        "transport.controller_phase_s": tr.controller_phase_s if tr.controller_phase_s is not None else min(0.001, h / 4.0),
        "transport.watchdog_s": tr.watchdog_s if tr.watchdog_s is not None else max(0.1, 5.0 * h),
        "transport.max_measurement_age_s": tr.max_measurement_age_s if tr.max_measurement_age_s is not None
        else max(0.05, 5.0 * h),
        "controller.estimator.window_s": c.estimator.window_for(h),
        "controller.torque_limit_nm": c.torque_limit_nm if c.torque_limit_nm is not None
        else s.plant_config.torque_limit_nm,
        "verdict.max_effective_delay_s": v.max_effective_delay_s if v.max_effective_delay_s is not None
        else max(0.1, 10.0 * h),
    }


def apply_overrides(data: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Set dotted keys in a nested dict (copying the path), creating tables as needed; None skips.

    A key cannot reach into a list (``links.0.delay_s``): ConfigError naming the key, where it used to
    replace the whole list with a table."""
    out = _deep_copy(data)
    for dotted, value in overrides.items():
        if value is None:
            continue
        keys = dotted.split(".")
        if not all(keys):  # 'controller..k1' set controller[''] and was named 'controller.config' in the error
            raise ConfigError(dotted, value, "a dotted key needs a name between every two dots and at its ends")
        node = out
        for i, key in enumerate(keys[:-1]):
            child = node.get(key)
            listed = _listed_field(keys[:i + 1]) if child is None else None
            if listed is not None:  # a list the data leaves out (no [[links]], no transport.connect): still a list
                tables, count = listed
                entries = f"{count} entries by default"
            elif isinstance(child, (list, tuple)):
                tables, entries = any(isinstance(c, dict) for c in child), f"{len(child)} entries"
            if listed is not None or isinstance(child, (list, tuple)):
                where = ".".join(keys[:i + 1])
                whole = f"{where} = [{{...}}, ...], or [[{where}]] tables" if tables else f"{where} = [...]"
                raise ConfigError(dotted, value, f"{where} is a list ({entries}): a dotted key cannot reach into it; "
                                                 f"set the whole list ({whole}) or edit the scenario file")
            if not isinstance(child, dict):
                child = {}
                node[key] = child
            node = child
        node[keys[-1]] = value
    return out


def _listed_field(keys: list[str]) -> tuple[bool, int] | None:
    """Whether the Scenario field at the dotted path ``keys`` lists tables (``links``) rather than values
    (``transport.connect``, ``arm2.link_lengths_m``), and its default's length; None when it is no list
    (or no field)."""
    model: Any = Scenario
    for i, key in enumerate(keys):
        field = model.model_fields.get(key) if isinstance(model, type) and issubclass(model, BaseModel) else None
        if field is None:
            return None
        ann = field.annotation
        arms = [a for a in (typing.get_args(ann) if typing.get_origin(ann) in (typing.Union, types.UnionType) else (ann,))
                if a is not type(None)]
        if i < len(keys) - 1:
            models = [a for a in arms if isinstance(a, type) and issubclass(a, BaseModel)]
            if len(models) != 1:
                return None
            model = models[0]
            continue
        if not arms or any(typing.get_origin(a) not in (list, tuple) for a in arms):
            return None  # not a list, or a list as one form of several (controller.k1: a number too)
        item = (typing.get_args(arms[0]) or (Any,))[0]
        default = field.get_default(call_default_factory=True)
        return (isinstance(item, type) and issubclass(item, BaseModel),
                len(default) if isinstance(default, (list, tuple)) else 0)
    return None


def _deep_copy(d: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in d.items()}


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Validate a nested dict into a Scenario; any failure is a ConfigError naming fields and rules."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise config_error_from_validation(exc) from None
