"""The robot's motor controller on CAN, as a pure object (the emulator's CAN front).

Time is passed in (integer ns, never decreasing across calls); no I/O, no clock. The caller —
the emulator node, or a real robot's firmware loop — feeds it three things and acts on what
it returns:

- :meth:`RobotCanFront.receive` ``(frame, t_ns)`` for every received frame → :class:`RobotRx`
  (the frame's outcome; whether a torque command is now held; whether the e-stop latched);
- :meth:`RobotCanFront.sense` ``(t_ns, ticks_r, ticks_l)`` at every sensing instant → the
  SampleTime and EncoderCount frames to send (the sample counter +1 per call, from 0);
- :meth:`RobotCanFront.step` ``(t_ns)`` whenever the caller wants the torque to apply →
  :class:`RobotOutput` (torque per wheel in N·m, state, and the Status / Heartbeat frames due).

Rules (the emulator node's rules, carried onto CAN):

- **Frame checks** (``can_bridge.checks``): DLC, CRC, E2E counter, range; bad frames are counted
  and ignored. A torque beyond ``torque_limit_nm`` is ``out_of_range`` (the host saturates, so
  such a frame means a broken or foreign host): refused, not clipped.
- **A command must answer a sample this robot published recently**: its MeasCounter must name
  one of the last ``sample_memory`` samples (``unknown_measurement`` otherwise), its data must
  not be older than the held command's (``stale_measurement``), nor older than the watchdog
  timeout (``expired_measurement``: now − t_meas > timeout).
- **Data-age watchdog**: the held torque is applied while ``t_ns <= t_meas + timeout``, where
  t_meas is the sensing time of the sample the held command answers (before any command: the
  start time). Past that the torque is zero, state Watchdog, FaultWatchdog set, one trip counted;
  the next valid command recovers. :attr:`RobotCanFront.watchdog_expiry_ns` gives the instant
  so a caller integrating physics can split its step there.
- **E-stop latching**: any frame on the Estop ID that is not a valid CLEAR latches the stop
  (fail-safe: a STOP with a bad CRC or DLC still stops; an error frame is on no ID, whatever
  error class its ID field holds: ``unsupported_frame``, no latch). While latched the torque is zero and
  commands are refused (``estop_latched``). A CLEAR is valid only with a good CRC and counter
  and a MeasCounter naming a sample sensed *after* the latch and within the timeout (so a
  replayed old CLEAR cannot release a stop). After it the robot is Idle with zero torque and
  applies only commands answering data not older than the CLEAR's sample; the watchdog runs
  from that sample's time.
- **Velocity commands are not honoured** (the emulator is a torque-level plant): checked,
  counted as ``not_honoured``, never applied, and they do not feed the watchdog.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

from pydantic import Field

from can_bridge.checks import FrameChecker
from can_bridge.frames import (
    HOST_TX,
    ROBOT_TIME_MAX_US,
    ROBOT_TX,
    SAMPLE_COUNTER_MODULUS,
    TORQUE_MAX_NM,
    TORQUE_STEP_NM,
    VELOCITY_MAX_RAD_S,
    VELOCITY_STEP_RAD_S,
    CanFrame,
    CmdId,
    EncoderCount,
    Estop,
    EstopAction,
    FrameCodec,
    Heartbeat,
    RobotState,
    SampleTime,
    Status,
    TorqueCmd,
    VelocityCmd,
    limit_raw,
    wrap_ticks,
)
from can_bridge.outcomes import FrameCounts, FrameOutcome
from controller.errors import BusError
from controller.types import ValidatedModel

CMD_AGE_NONE_MS = 65535


class RobotConfig(ValidatedModel):
    """The robot side's rules (all times integer ns)."""

    node_id: int = Field(1, ge=0, le=63, description="CAN node id (IDs node_id << 5 | cmd_id)")
    torque_limit_nm: float = Field(6.0, gt=0.0, le=TORQUE_MAX_NM, description="per-wheel torque limit, N·m")
    velocity_limit_rad_s: float = Field(25.0, gt=0.0, le=VELOCITY_MAX_RAD_S, description="per-wheel rate limit, rad/s")
    watchdog_timeout_ns: int = Field(100_000_000, gt=0, description="data-age watchdog, ns")
    status_period_ns: int = Field(100_000_000, gt=0, description="Status frame period, ns")
    heartbeat_period_ns: int = Field(200_000_000, gt=0, description="Heartbeat frame period, ns")
    sample_memory: int = Field(1024, ge=1, le=SAMPLE_COUNTER_MODULUS // 2,
                               description="published samples a command may answer (< half the counter range)")
    max_counter_delta: int = Field(4, ge=1, le=14, description="largest accepted E2E counter step")
    echo_memory: int = Field(256, ge=1, description="own frames remembered to recognise their echoes")
    battery_v: float = Field(12.0, ge=0.0, le=65.535, description="battery voltage reported when the caller gives none, V")


@dataclass(frozen=True)
class HeldCommand:
    """The torque command being applied and the sample it answers."""

    torque_r_nm: float
    torque_l_nm: float
    meas_counter: int
    meas_t_ns: int
    t_rx_ns: int


@dataclass(frozen=True)
class RobotRx:
    """What one received frame did."""

    outcome: FrameOutcome
    cmd: CmdId | None
    detail: str = ""
    applied: bool = False
    """A torque command from this frame is now held (applied from ``t_ns`` on)."""
    estop_latched: bool = False
    """This frame latched the e-stop (it was not latched before)."""
    estop_cleared: bool = False


@dataclass(frozen=True)
class RobotOutput:
    """The torque to apply now, the state, and the frames to send."""

    torque_nm: tuple[float, float]
    state: RobotState
    frames: tuple[CanFrame, ...]
    watchdog_expiry_ns: int | None


class RobotCanFront:
    """The robot's motor controller: frames in, torque and frames out (see the module docstring)."""

    def __init__(self, config: RobotConfig, t_start_ns: int) -> None:
        self.config = config
        self.codec = FrameCodec(config.node_id)
        self._estop_id = self.codec.frame_id(CmdId.ESTOP)
        self._torque_limit_raw = limit_raw(config.torque_limit_nm, TORQUE_STEP_NM)
        self._velocity_limit_raw = limit_raw(config.velocity_limit_rad_s, VELOCITY_STEP_RAD_S)
        self.checker = FrameChecker(self.codec, rx=HOST_TX, tx=ROBOT_TX, max_counter_delta=config.max_counter_delta,
                                    echo_memory=config.echo_memory)
        self.reset(t_start_ns)

    # ------------------------------------------------------------------ state
    def reset(self, t_start_ns: int) -> None:
        """Back to Idle at ``t_start_ns``: no command, counters and memory cleared, watchdog from now."""
        _check_time(t_start_ns)
        self.checker.reset()
        self._t_last = int(t_start_ns)
        self.t_start_ns = int(t_start_ns)
        self._state = RobotState.IDLE
        self.held: HeldCommand | None = None
        self._watchdog_base_ns = int(t_start_ns)
        self._meas_floor_ns = -1
        self._latched_ns: int | None = None
        self._published: OrderedDict[int, int] = OrderedDict()
        self._next_counter = 0
        self._next_status_ns = int(t_start_ns)
        self._next_heartbeat_ns = int(t_start_ns)
        self._heartbeat_counter = 0
        self._rejected_at_status = 0
        self.watchdog_trips = 0
        self.watchdog_recoveries = 0
        self.estops = 0
        self.estop_clears = 0
        self.frames_tx = 0

    def start(self, t_ns: int) -> None:
        """A run starts at ``t_ns`` (the emulator's ``start``): with no command held and no e-stop
        latched the robot is Idle and its watchdog counts from ``t_ns``, as the plant actuator's does
        (``plant_emulator.actuator.Actuator.start``); a held command keeps its data's age. Without it
        the watchdog of a robot idle since its construction expires at a moment set by how long the
        run took to start, sometimes just after the start (a trip counted in the run; CI saw one)."""
        self._advance(t_ns)
        if self.held is None and not self.estop_latched:
            self._state = RobotState.IDLE
            self._watchdog_base_ns = int(t_ns)

    @property
    def state(self) -> RobotState:
        return self._state

    @property
    def counts(self) -> FrameCounts:
        return self.checker.counts

    @property
    def estop_latched(self) -> bool:
        return self._latched_ns is not None

    @property
    def watchdog_expiry_ns(self) -> int | None:
        """When the torque goes to zero unless a valid command arrives (None while e-stopped or tripped)."""
        if self._state in (RobotState.IDLE, RobotState.ACTIVE):
            return self._watchdog_base_ns + self.config.watchdog_timeout_ns
        return None

    def torque_nm(self, t_ns: int) -> tuple[float, float]:
        """The torque to apply at ``t_ns`` (a query: it changes no state; zero past the watchdog expiry)."""
        expiry = self.watchdog_expiry_ns
        if self._state is RobotState.ACTIVE and self.held is not None and expiry is not None and t_ns <= expiry:
            return (self.held.torque_r_nm, self.held.torque_l_nm)
        return (0.0, 0.0)

    def stats(self) -> dict[str, int]:
        """Frame outcomes by name plus the robot's own counters (for NodeStats)."""
        out = self.counts.as_dict()
        out.update(frames_tx=self.frames_tx, frames_lost=self.checker.frames_lost, watchdog_trips=self.watchdog_trips,
                   watchdog_recoveries=self.watchdog_recoveries, estops=self.estops, estop_clears=self.estop_clears)
        return out

    # ------------------------------------------------------------------ inputs
    def receive(self, frame: CanFrame, t_ns: int) -> RobotRx:
        """Check and act on one received frame (received at ``t_ns``); never raises on frame content."""
        self._advance(t_ns)
        # an error frame is on no ID: its ID field holds the error class (SocketCAN), which can read as the Estop ID
        on_estop_id = not (frame.is_extended_id or frame.is_error_frame) and frame.arbitration_id == self._estop_id
        result = self.checker.check(frame)
        counts = self.counts
        if on_estop_id:
            return self._on_estop(result.outcome, result.frame, result.detail, t_ns)
        if not result.ok:
            return RobotRx(result.outcome, result.cmd, result.detail)
        decoded = result.frame
        if isinstance(decoded, TorqueCmd):
            refusal = self._refuse_torque(decoded, t_ns)
            if refusal is not None:
                counts.reclassify(FrameOutcome.OK, refusal[0])
                return RobotRx(refusal[0], result.cmd, refusal[1])
            self._apply(decoded, t_ns)
            return RobotRx(FrameOutcome.OK, result.cmd, applied=True)
        if isinstance(decoded, VelocityCmd):
            raws = (round(decoded.velocity_r_rad_s / VELOCITY_STEP_RAD_S), round(decoded.velocity_l_rad_s / VELOCITY_STEP_RAD_S))
            if max(abs(r) for r in raws) > self._velocity_limit_raw:
                counts.reclassify(FrameOutcome.OK, FrameOutcome.OUT_OF_RANGE)
                return RobotRx(FrameOutcome.OUT_OF_RANGE, result.cmd,
                               f"velocity {decoded.velocity_r_rad_s}, {decoded.velocity_l_rad_s} rad/s beyond the "
                               f"limit ±{self.config.velocity_limit_rad_s} rad/s")
            counts.reclassify(FrameOutcome.OK, FrameOutcome.NOT_HONOURED)
            return RobotRx(FrameOutcome.NOT_HONOURED, result.cmd,
                           "velocity commands are not honoured by this robot (torque-level plant)")
        # a valid frame of the host set that this robot does not act on (none today)
        counts.reclassify(FrameOutcome.OK, FrameOutcome.NOT_HONOURED)
        return RobotRx(FrameOutcome.NOT_HONOURED, result.cmd, f"{type(decoded).__name__} is not acted on")

    def sense(self, t_ns: int, ticks_r: int, ticks_l: int) -> tuple[CanFrame, CanFrame]:
        """A sensing instant: the SampleTime and EncoderCount frames to send (in that order)."""
        self._advance(t_ns)
        if t_ns // 1000 > ROBOT_TIME_MAX_US:
            raise BusError(f"t_ns={t_ns}: beyond the 48-bit microsecond robot clock")
        counter = self._next_counter
        self._next_counter = (counter + 1) % SAMPLE_COUNTER_MODULUS
        self._published.pop(counter, None)
        self._published[counter] = int(t_ns)
        while len(self._published) > self.config.sample_memory:
            self._published.popitem(last=False)
        frames = (self._send(SampleTime(counter, int(t_ns) // 1000)),
                  self._send(EncoderCount(counter, wrap_ticks(ticks_r), wrap_ticks(ticks_l))))
        return frames

    def step(self, t_ns: int, *, stall_r: bool = False, stall_l: bool = False,
             battery_v: float | None = None) -> RobotOutput:
        """Advance to ``t_ns``: watchdog, the torque to apply, and the Status/Heartbeat frames now due."""
        self._advance(t_ns)
        frames: list[CanFrame] = []
        if t_ns >= self._next_heartbeat_ns:
            frames.append(self._send(Heartbeat(self._state, self._heartbeat_counter, int(t_ns) // 1000)))
            self._heartbeat_counter = (self._heartbeat_counter + 1) % 256
            self._next_heartbeat_ns = _next_grid(self._next_heartbeat_ns, self.config.heartbeat_period_ns, t_ns)
        if t_ns >= self._next_status_ns:
            rejected = self.counts.rejected
            age = CMD_AGE_NONE_MS
            if self._state is RobotState.ACTIVE and self.held is not None:
                age = min(CMD_AGE_NONE_MS, (int(t_ns) - self.held.meas_t_ns) // 1_000_000)
            frames.append(self._send(Status(
                motors_enabled=self._state is RobotState.ACTIVE,
                fault_watchdog=self._state is RobotState.WATCHDOG,
                fault_estop=self.estop_latched,
                fault_bad_frame=rejected > self._rejected_at_status,
                battery_v=self.config.battery_v if battery_v is None else float(battery_v),
                bad_frames=rejected % 65536, cmd_age_ms=int(age), stall_r=bool(stall_r), stall_l=bool(stall_l))))
            self._rejected_at_status = rejected
            self._next_status_ns = _next_grid(self._next_status_ns, self.config.status_period_ns, t_ns)
        return RobotOutput(self.torque_nm(t_ns), self._state, tuple(frames), self.watchdog_expiry_ns)

    # ------------------------------------------------------------------ internals
    def _advance(self, t_ns: int) -> None:
        _check_time(t_ns)
        if t_ns < self._t_last:
            raise BusError(f"t_ns={t_ns} is before the previous call's {self._t_last}: time must not go backwards")
        self._t_last = int(t_ns)
        expiry = self.watchdog_expiry_ns
        if expiry is not None and t_ns > expiry:
            self._state = RobotState.WATCHDOG
            self.held = None
            self.watchdog_trips += 1

    def _send(self, frame: TorqueCmd | Status | SampleTime | EncoderCount | Heartbeat) -> CanFrame:
        out = self.codec.encode(frame)
        self.checker.note_sent(out)
        self.frames_tx += 1
        return out

    def _refuse_torque(self, cmd: TorqueCmd, t_ns: int) -> tuple[FrameOutcome, str] | None:
        if self.estop_latched:
            return FrameOutcome.ESTOP_LATCHED, "e-stop latched: commands are refused until a valid CLEAR"
        raws = (round(cmd.torque_r_nm / TORQUE_STEP_NM), round(cmd.torque_l_nm / TORQUE_STEP_NM))
        if max(abs(r) for r in raws) > self._torque_limit_raw:
            return (FrameOutcome.OUT_OF_RANGE, (f"torque {cmd.torque_r_nm}, {cmd.torque_l_nm} N·m beyond the limit "
                                                f"±{self._torque_limit_raw * TORQUE_STEP_NM:g} N·m"))
        t_meas = self._published.get(cmd.meas_counter)
        if t_meas is None:
            return (FrameOutcome.UNKNOWN_MEASUREMENT, (f"MeasCounter {cmd.meas_counter} is not one of the last "
                                                       f"{self.config.sample_memory} samples this robot published"))
        floor = max(self._meas_floor_ns, self.held.meas_t_ns if self.held is not None else -1)
        if t_meas < floor:
            return FrameOutcome.STALE_MEASUREMENT, f"answers data sensed at {t_meas} ns, older than {floor} ns"
        if t_ns - t_meas > self.config.watchdog_timeout_ns:
            return (FrameOutcome.EXPIRED_MEASUREMENT, (f"answers data {t_ns - t_meas} ns old > watchdog "
                                                       f"{self.config.watchdog_timeout_ns} ns"))
        return None

    def _apply(self, cmd: TorqueCmd, t_ns: int) -> None:
        t_meas = self._published[cmd.meas_counter]
        self.held = HeldCommand(cmd.torque_r_nm, cmd.torque_l_nm, cmd.meas_counter, t_meas, int(t_ns))
        self._meas_floor_ns = t_meas
        self._watchdog_base_ns = t_meas
        if self._state is RobotState.WATCHDOG:
            self.watchdog_recoveries += 1
        self._state = RobotState.ACTIVE

    def _on_estop(self, outcome: FrameOutcome, decoded: object, detail: str, t_ns: int) -> RobotRx:
        cmd = CmdId.ESTOP
        if outcome is FrameOutcome.OK and isinstance(decoded, Estop) and decoded.action is EstopAction.CLEAR:
            if not self.estop_latched:
                return RobotRx(FrameOutcome.OK, cmd, "CLEAR while not latched: nothing to do")
            t_meas = self._published.get(decoded.meas_counter)
            refusal: tuple[FrameOutcome, str] | None = None
            if t_meas is None:
                refusal = (FrameOutcome.UNKNOWN_MEASUREMENT,
                           f"CLEAR names MeasCounter {decoded.meas_counter}, not a sample this robot published recently")
            elif self._latched_ns is not None and t_meas <= self._latched_ns:
                refusal = (FrameOutcome.STALE_MEASUREMENT,
                           f"CLEAR names a sample sensed at {t_meas} ns, not after the latch at {self._latched_ns} ns")
            elif t_ns - t_meas > self.config.watchdog_timeout_ns:
                refusal = (FrameOutcome.EXPIRED_MEASUREMENT,
                           f"CLEAR names data {t_ns - t_meas} ns old > watchdog {self.config.watchdog_timeout_ns} ns")
            if refusal is not None:
                self.counts.reclassify(FrameOutcome.OK, refusal[0])
                return RobotRx(refusal[0], cmd, refusal[1] + "; the stop stays latched")
            self._latched_ns = None
            self._state = RobotState.IDLE
            self._meas_floor_ns = t_meas
            self._watchdog_base_ns = t_meas
            self.estop_clears += 1
            return RobotRx(FrameOutcome.OK, cmd, "e-stop cleared", estop_cleared=True)
        newly = not self.estop_latched
        if newly:
            self._latched_ns = int(t_ns)
            self.estops += 1
        self._state = RobotState.ESTOP
        self.held = None
        why = "STOP" if outcome is FrameOutcome.OK else f"{outcome.value} frame on the Estop ID ({detail})"
        return RobotRx(outcome, cmd, f"e-stop latched by {why}" if newly else f"e-stop already latched ({why})",
                       estop_latched=newly)


def _check_time(t_ns: int) -> None:
    if isinstance(t_ns, bool) or not isinstance(t_ns, int) or t_ns < 0:
        raise BusError(f"t_ns={t_ns!r}: times are integer nanoseconds >= 0")


def _next_grid(next_ns: int, period_ns: int, t_ns: int) -> int:
    """The first grid instant after ``t_ns`` on the grid next_ns + k·period (skips missed ones)."""
    if t_ns < next_ns:
        return next_ns
    return next_ns + ((t_ns - next_ns) // period_ns + 1) * period_ns


__all__ = ["HeldCommand", "RobotCanFront", "RobotConfig", "RobotOutput", "RobotRx"]
