"""The bridge's side of the CAN link, as a pure object (no I/O, no clock: times are passed in).

- Commands out: :meth:`HostCanFront.torque_frame` turns the controller's torque (floats, any
  value at all) and the robot sample it answers into a TorqueCmd frame, **saturated to
  ±torque_limit_nm whatever is asked** (±inf → ±limit, NaN → 0, both flagged), quantised to
  0.001 N·m toward the limit's inside, with the next rolling counter and the CRC.
  :meth:`estop_frame` / :meth:`clear_frame` build the e-stop frames, :meth:`velocity_frame` a
  VEL2-like command (which the emulator does not honour).
- Feedback in: :meth:`receive` ``(frame, t_rx_ns)`` checks every frame (``can_bridge.checks``:
  unknown IDs, bad DLC, and the host's own echoed command frames are counted and dropped; a
  frame with our transmit IDs that we did not send is ``foreign_tx``) and returns what it
  carried: an :class:`EncoderSample` (ticks unwrapped from 24 bits, q = ticks·2π/ticks_per_rev,
  the robot's sample counter and — from the SampleTime frame of the same counter — its clock),
  a Status or a Heartbeat.
- Sample counter rule: a step of 0 is ``counter_repeat`` (a duplicated frame, dropped), a step
  of 1..max_sample_gap is accepted (step − 1 samples counted lost), a larger step (or a
  backwards one: the robot restarted, or frames were reordered) is ``counter_jump``: dropped;
  when the next frame is the sample right after it (its counter + 1, and a jump from the last
  accepted one: a restarted robot) the counter and tick unwrapping re-synchronise on it, so a
  stray, foreign or overtaken frame moves neither the counter nor ``sample_index`` (feedback
  frames carry no CRC: a foreign frame within ``max_sample_gap`` of the counter passes as a
  sample).

``EncoderSample.sample_index`` is the sample counter unwrapped (increasing, and ≡ the counter
mod 2^16), so a bridge can publish it as the sensor message's ``seq`` and answer a command's
``meas_seq`` with ``torque_frame(..., meas_counter=meas_seq)`` (taken mod 2^16).
Unwrapping assumes |ticks| < 2^23 at the first frame and < 2^23 ticks between frames.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from pydantic import Field

from can_bridge.checks import FrameChecker
from can_bridge.frames import (
    E2E_COUNTER_MODULUS,
    HOST_TX,
    ROBOT_TX,
    SAMPLE_COUNTER_MODULUS,
    TORQUE_MAX_NM,
    TORQUE_STEP_NM,
    VELOCITY_MAX_RAD_S,
    VELOCITY_STEP_RAD_S,
    AnyFrame,
    CanFrame,
    CmdId,
    EncoderCount,
    Estop,
    EstopAction,
    FrameCodec,
    Heartbeat,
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

_TWO_PI = 2.0 * math.pi


class HostConfig(ValidatedModel):
    """The host side's limits and checks (times integer ns)."""

    node_id: int = Field(1, ge=0, le=63, description="CAN node id of the robot (IDs node_id << 5 | cmd_id)")
    torque_limit_nm: float = Field(6.0, gt=0.0, le=TORQUE_MAX_NM, description="per-wheel torque limit, N·m")
    velocity_limit_rad_s: float = Field(25.0, gt=0.0, le=VELOCITY_MAX_RAD_S, description="per-wheel rate limit, rad/s")
    ticks_per_rev: int = Field(19150, ge=1, description="encoder ticks per wheel revolution")
    max_sample_gap: int = Field(1000, ge=1, le=SAMPLE_COUNTER_MODULUS // 2 - 1,
                                description="largest accepted sample-counter step (larger: counter_jump)")
    echo_memory: int = Field(256, ge=1, description="own frames remembered to recognise their echoes")
    robot_timeout_ns: int = Field(500_000_000, gt=0, description="robot lost after this long without a valid frame, ns")


@dataclass(frozen=True)
class EncoderSample:
    """One encoder reading received from the robot."""

    sample_counter: int
    """The robot's 16-bit sample counter."""
    sample_index: int
    """The counter unwrapped: increasing, ≡ sample_counter (mod 2^16)."""
    ticks: tuple[int, int]
    """Encoder counts (right, left), unwrapped from the frame's 24 bits."""
    q_rad: tuple[float, float]
    """ticks · 2π / ticks_per_rev."""
    robot_time_ns: int | None
    """The robot's clock at the sensing instant (µs resolution) from SampleTime; None if that frame was missing."""
    t_rx_ns: int
    """When the EncoderCount frame was received (the caller's clock)."""
    samples_lost: int = 0
    """Samples missing between the previous accepted one and this one."""
    resynced: bool = False
    """The counter re-synchronised on the jumped frame before this one (a restarted robot: its clock too)."""


@dataclass(frozen=True)
class HostTx:
    """A command frame to send, and what it carries after saturation and quantisation."""

    frame: CanFrame
    values: tuple[float, float]
    """Per-wheel value the frame carries (N·m for torque, rad/s for velocity)."""
    saturated: tuple[bool, bool]
    """The request was beyond the limit (or ±inf) and was clipped."""
    non_finite: tuple[bool, bool]
    """The request was NaN (sent as 0) or ±inf (sent as ±limit)."""


@dataclass(frozen=True)
class HostRx:
    """What one received frame carried (at most one of sample / status / heartbeat is set)."""

    outcome: FrameOutcome
    cmd: CmdId | None
    detail: str = ""
    sample: EncoderSample | None = None
    status: Status | None = None
    heartbeat: Heartbeat | None = None
    decoded: AnyFrame | None = None
    """The frame's decoded values when its outcome is ok (what the bridge records)."""


class HostCanFront:
    """The bridge's CAN side: commands → frames, feedback frames → samples (module docstring)."""

    def __init__(self, config: HostConfig, t_start_ns: int = 0) -> None:
        self.config = config
        self.codec = FrameCodec(config.node_id)
        self._torque_limit_raw = limit_raw(config.torque_limit_nm, TORQUE_STEP_NM)
        self._velocity_limit_raw = limit_raw(config.velocity_limit_rad_s, VELOCITY_STEP_RAD_S)
        self.checker = FrameChecker(self.codec, rx=ROBOT_TX, tx=HOST_TX, echo_memory=config.echo_memory)
        self.reset(t_start_ns)

    def reset(self, t_start_ns: int = 0) -> None:
        """Forget every counter, sample and count; robot-lost timing from ``t_start_ns``."""
        self.checker.reset()
        self._tx_counter = {cmd: 0 for cmd in HOST_TX}
        self._last_counter: int | None = None
        self._jumped: tuple[EncoderCount, int] | None = None  # the last frame dropped as a jump, its step
        self._index = -1
        self._last_raw_ticks = (0, 0)
        self._ticks = (0, 0)
        self._sample_time: SampleTime | None = None
        self._t_start_ns = int(t_start_ns)
        self.last_robot_rx_ns: int | None = None
        self.last_status: Status | None = None
        self.last_heartbeat: Heartbeat | None = None
        self.frames_tx = 0
        self.saturated_commands = 0
        self.non_finite_commands = 0
        self.samples_lost = 0
        self.samples_without_time = 0

    @property
    def counts(self) -> FrameCounts:
        return self.checker.counts

    def stats(self) -> dict[str, int]:
        """Frame outcomes by name plus the host's own counters (for NodeStats / summary.json)."""
        out = self.counts.as_dict()
        out.update(frames_tx=self.frames_tx, saturated_commands=self.saturated_commands,
                   non_finite_commands=self.non_finite_commands, samples_lost=self.samples_lost,
                   samples_without_time=self.samples_without_time)
        return out

    # ------------------------------------------------------------------ commands out
    def torque_frame(self, torque_r_nm: float, torque_l_nm: float, meas_counter: int) -> HostTx:
        """TorqueCmd answering sample ``meas_counter`` (mod 2^16), saturated to ±torque_limit_nm."""
        (r, l), sat, nonfinite = self._saturate((torque_r_nm, torque_l_nm), self._torque_limit_raw)
        frame = self._send(TorqueCmd(r * TORQUE_STEP_NM, l * TORQUE_STEP_NM, _counter16(meas_counter),
                                     self._next_counter(CmdId.TORQUE_CMD)))
        return HostTx(frame, (r * TORQUE_STEP_NM, l * TORQUE_STEP_NM), sat, nonfinite)

    def velocity_frame(self, velocity_r_rad_s: float, velocity_l_rad_s: float, meas_counter: int) -> HostTx:
        """VelocityCmd (VEL2-like) answering ``meas_counter``, saturated to ±velocity_limit_rad_s."""
        (r, l), sat, nonfinite = self._saturate((velocity_r_rad_s, velocity_l_rad_s), self._velocity_limit_raw,
                                                VELOCITY_STEP_RAD_S)
        frame = self._send(VelocityCmd(r * VELOCITY_STEP_RAD_S, l * VELOCITY_STEP_RAD_S, _counter16(meas_counter),
                                       self._next_counter(CmdId.VELOCITY_CMD)))
        return HostTx(frame, (r * VELOCITY_STEP_RAD_S, l * VELOCITY_STEP_RAD_S), sat, nonfinite)

    def estop_frame(self) -> CanFrame:
        """An e-stop STOP frame (the robot latches zero torque)."""
        return self._send(Estop(EstopAction.STOP, 0, self._next_counter(CmdId.ESTOP)))

    def clear_frame(self, meas_counter: int) -> CanFrame:
        """An e-stop CLEAR naming a robot sample received after the stop (mod 2^16)."""
        return self._send(Estop(EstopAction.CLEAR, _counter16(meas_counter), self._next_counter(CmdId.ESTOP)))

    def _saturate(self, values: tuple[float, float], lim: int, step: float = TORQUE_STEP_NM
                  ) -> tuple[tuple[int, int], tuple[bool, bool], tuple[bool, bool]]:
        raws, sat, nonfinite = [], [], []
        for v in values:
            try:
                x = float(v)
            except (TypeError, ValueError) as exc:
                raise BusError(f"command value {v!r}: must be a number") from exc
            bad = not math.isfinite(x)
            if math.isnan(x):
                raw, clipped = 0, False
            elif math.isinf(x):
                raw, clipped = (lim if x > 0 else -lim), True
            else:
                bound = (lim + 1) * step  # clamp first: a huge x / step would overflow round()
                want = round(max(-bound, min(bound, x)) / step)
                raw = max(-lim, min(lim, want))
                clipped = raw != want
            raws.append(int(raw))
            sat.append(clipped)
            nonfinite.append(bad)
        if any(sat):
            self.saturated_commands += 1
        if any(nonfinite):
            self.non_finite_commands += 1
        return (raws[0], raws[1]), (sat[0], sat[1]), (nonfinite[0], nonfinite[1])

    def _next_counter(self, cmd: CmdId) -> int:
        c = self._tx_counter[cmd]
        self._tx_counter[cmd] = (c + 1) % E2E_COUNTER_MODULUS
        return c

    def _send(self, frame: TorqueCmd | VelocityCmd | Estop) -> CanFrame:
        out = self.codec.encode(frame)
        self.checker.note_sent(out)
        self.frames_tx += 1
        return out

    # ------------------------------------------------------------------ feedback in
    def receive(self, frame: CanFrame, t_rx_ns: int) -> HostRx:
        """Check one received frame (received at ``t_rx_ns``) and return what it carried; never raises."""
        result = self.checker.check(frame)
        if not result.ok or result.frame is None:
            return HostRx(result.outcome, result.cmd, result.detail)
        return self._carried(result.frame, result.cmd, t_rx_ns)

    def _carried(self, decoded: AnyFrame, cmd: CmdId | None, t_rx_ns: int) -> HostRx:
        """What a frame that passed the checks carries for the host."""
        self.last_robot_rx_ns = int(t_rx_ns)
        if isinstance(decoded, SampleTime):
            self._sample_time = decoded
            return HostRx(FrameOutcome.OK, cmd, decoded=decoded)
        if isinstance(decoded, EncoderCount):
            return self._on_encoder(decoded, int(t_rx_ns))
        if isinstance(decoded, Status):
            self.last_status = decoded
            return HostRx(FrameOutcome.OK, cmd, status=decoded, decoded=decoded)
        if isinstance(decoded, Heartbeat):
            self.last_heartbeat = decoded
            return HostRx(FrameOutcome.OK, cmd, heartbeat=decoded, decoded=decoded)
        return HostRx(FrameOutcome.OK, cmd, f"{type(decoded).__name__} carries nothing for the host", decoded=decoded)

    def robot_lost(self, t_ns: int) -> bool:
        """No valid robot frame for longer than robot_timeout_ns (counted from the start if none yet)."""
        last = self._t_start_ns if self.last_robot_rx_ns is None else self.last_robot_rx_ns
        return t_ns - last > self.config.robot_timeout_ns

    def _on_encoder(self, enc: EncoderCount, t_rx_ns: int) -> HostRx:
        counts = self.counts
        c = enc.sample_counter
        lost = 0
        resynced = False
        if self._last_counter is not None:
            gap = self.config.max_sample_gap
            step = (c - self._last_counter) % SAMPLE_COUNTER_MODULUS
            jumped, self._jumped = self._jumped, None
            if step > gap and jumped is not None and (c - jumped[0].sample_counter) % SAMPLE_COUNTER_MODULUS == 1:
                self._resync(*jumped)  # the sample right after the jumped one: the robot's counter did move
                resynced = True
                step = (c - self._last_counter) % SAMPLE_COUNTER_MODULUS
            if step == 0:
                counts.reclassify(FrameOutcome.OK, FrameOutcome.COUNTER_REPEAT)
                return HostRx(FrameOutcome.COUNTER_REPEAT, CmdId.ENCODER_COUNT, f"sample counter {c} repeated")
            if step > gap:
                counts.reclassify(FrameOutcome.OK, FrameOutcome.COUNTER_JUMP)
                self._jumped = (enc, step)
                return HostRx(FrameOutcome.COUNTER_JUMP, CmdId.ENCODER_COUNT,
                              f"sample counter {self._last_counter} -> {c} (step {step} > max {gap}); dropped, "
                              f"re-synchronised on it if the next frame is the sample right after it")
            lost = step - 1
            self._index += step
            self._ticks = (self._ticks[0] + wrap_ticks(enc.ticks_r - self._last_raw_ticks[0]),
                           self._ticks[1] + wrap_ticks(enc.ticks_l - self._last_raw_ticks[1]))
        else:
            self._index = c
            self._ticks = (enc.ticks_r, enc.ticks_l)
        self._last_counter = c
        self._last_raw_ticks = (enc.ticks_r, enc.ticks_l)
        self.samples_lost += lost
        st = self._sample_time
        robot_time_ns = st.robot_time_us * 1000 if st is not None and st.sample_counter == c else None
        if robot_time_ns is None:
            self.samples_without_time += 1
        self._sample_time = None
        k = _TWO_PI / self.config.ticks_per_rev
        sample = EncoderSample(sample_counter=c, sample_index=self._index, ticks=self._ticks,
                               q_rad=(self._ticks[0] * k, self._ticks[1] * k), robot_time_ns=robot_time_ns,
                               t_rx_ns=t_rx_ns, samples_lost=lost, resynced=resynced)
        return HostRx(FrameOutcome.OK, CmdId.ENCODER_COUNT, sample=sample, decoded=enc)

    def _resync(self, enc: EncoderCount, step: int) -> None:
        """Counter and tick unwrapping from the jumped frame ``enc`` on (``step`` from the last accepted one)."""
        self._last_counter = enc.sample_counter
        self._index += step
        self._last_raw_ticks = (enc.ticks_r, enc.ticks_l)
        self._ticks = (enc.ticks_r, enc.ticks_l)


class RobotClock:
    """The robot's sampling clock mapped onto the receiver's: ``t = robot_time + min(t_rx − robot_time)``
    over the last ``window`` samples (one-way minimum filter, as NTP's clock filter keeps the sample
    with the least delay).

    Why: a sample stamped with its receive time carries the bus and scheduling jitter in its time
    stamp, and a derivative estimator fed jittered sample times turns it into velocity and
    acceleration noise. The robot's own clock has the sampling instants' regularity; the minimum
    offset puts it on the receiver's clock, late by the least one-way delay seen (a constant), never
    later than the receipt (``map(...) <= t_rx_ns``). The window follows a drifting robot clock;
    ``reset()`` after the robot restarted (a sample-counter jump).
    """

    def __init__(self, window: int = 200) -> None:
        if window < 1:
            raise BusError(f"window={window!r}: must be >= 1 sample")
        self.window = int(window)
        self._k = 0
        self._mins: deque[tuple[int, int]] = deque()  # (k, offset), offsets increasing: the window's minimum first

    def reset(self) -> None:
        self._k = 0
        self._mins.clear()

    def map(self, robot_time_ns: int, t_rx_ns: int) -> int:
        """The receiver-clock time of a sample the robot took at ``robot_time_ns``, received at ``t_rx_ns``."""
        offset = int(t_rx_ns) - int(robot_time_ns)
        mins = self._mins
        while mins and mins[-1][1] >= offset:
            mins.pop()
        mins.append((self._k, offset))
        while mins[0][0] <= self._k - self.window:
            mins.popleft()
        self._k += 1
        return int(robot_time_ns) + mins[0][1]

    @property
    def offset_ns(self) -> int | None:
        """The offset in use (receiver clock − robot clock, least one-way delay included); None before any sample."""
        return self._mins[0][1] if self._mins else None


def _counter16(meas_counter: int) -> int:
    if isinstance(meas_counter, bool) or not isinstance(meas_counter, int) or meas_counter < 0:
        raise BusError(f"meas_counter={meas_counter!r}: must be an integer >= 0 (the robot's sample counter)")
    return meas_counter % SAMPLE_COUNTER_MODULUS


__all__ = ["EncoderSample", "HostCanFront", "HostConfig", "HostRx", "HostTx", "RobotClock"]
