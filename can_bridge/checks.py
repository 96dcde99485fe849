"""Validation of received CAN frames: one :class:`FrameOutcome` per frame, never an exception.

A :class:`FrameChecker` belongs to one side (host or robot). For every received frame it decides,
in this order (the first rule that fails names the outcome):

1. ``unsupported_frame`` — extended ID, remote, error or CAN FD frame, or no frame at all
   (:class:`UndecodableFrame`: a datagram the bus could not unpack);
2. ``other_node``       — an ID of another node_id (normal traffic on a shared bus, not malformed);
3. ``unknown_id``       — our node_id, but a cmd_id the frame set does not define;
4. ``own_echo`` / ``foreign_tx`` — one of the IDs *this side transmits*: a copy of a frame we sent
   recently (udp_multicast delivers every frame back to its sender) is an echo, ignored; anything
   else is a second sender using our IDs (a misconfigured bus: two bridges, or two robots);
5. ``bad_dlc``, ``bad_crc``, ``out_of_range`` — from :meth:`FrameCodec.decode`;
6. E2E counter (command frames only): ``counter_repeat`` (same counter as the previous frame of
   that ID: a stuck or replayed sender) or ``counter_jump`` (a step of more than
   ``max_counter_delta``, including any backwards step: dropped, and the counter re-synchronises
   on it so the next in-order frame passes — AUTOSAR's re-synchronisation). Steps of 2..max are
   accepted and the frames in between counted as ``frames_lost``. The first frame of an ID
   synchronises.

The checker records each frame's outcome in ``counts`` (a :class:`FrameCounts`); a later stage
that refuses a frame the checker passed calls ``counts.reclassify(OK, reason)``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from can_bridge.frames import (
    E2E_COUNTER_MODULUS,
    E2E_PROTECTED,
    AnyFrame,
    CanFrame,
    CmdId,
    FrameCodec,
    FrameDecodeError,
    UndecodableFrame,
    split_id,
)
from can_bridge.outcomes import MALFORMED, REJECTED, FrameCounts, FrameOutcome
from controller.errors import ConfigError

__all__ = ["MALFORMED", "REJECTED", "CheckResult", "FrameChecker", "FrameCounts", "FrameOutcome"]


@dataclass(frozen=True)
class CheckResult:
    """The outcome of one frame; ``frame`` is the decoded frame when the outcome is ``ok``."""

    outcome: FrameOutcome
    cmd: CmdId | None
    frame: AnyFrame | None = None
    detail: str = ""
    lost: int = 0
    """E2E frames missing before this one (counter step − 1), for accepted frames."""

    @property
    def ok(self) -> bool:
        return self.outcome is FrameOutcome.OK


class FrameChecker:
    """Frame-level checks for one side; ``rx`` are the cmd_ids it expects, ``tx`` those it sends."""

    def __init__(self, codec: FrameCodec, rx: frozenset[CmdId], tx: frozenset[CmdId], *,
                 max_counter_delta: int = 4, echo_memory: int = 256) -> None:
        if not 1 <= max_counter_delta < E2E_COUNTER_MODULUS - 1:
            raise ConfigError("max_counter_delta", max_counter_delta, f"must be in 1..{E2E_COUNTER_MODULUS - 2}")
        if echo_memory < 1:
            raise ConfigError("echo_memory", echo_memory, "must be >= 1")
        self.codec = codec
        self.rx = rx
        self.tx = tx
        self.max_counter_delta = max_counter_delta
        self.counts = FrameCounts()
        self.frames_lost = 0
        self._sent: deque[tuple[int, bytes]] = deque(maxlen=echo_memory)
        self._last_counter: dict[CmdId, int] = {}

    def reset(self) -> None:
        self.counts.reset()
        self.frames_lost = 0
        self._sent.clear()
        self._last_counter.clear()

    def note_sent(self, frame: CanFrame) -> None:
        """Remember a frame this side sends, so that its echo is recognised."""
        self._sent.append((frame.arbitration_id, bytes(frame.data)))

    def check(self, frame: CanFrame) -> CheckResult:
        """The outcome of ``frame`` (recorded in ``counts``); never raises on any frame content."""
        result = self._check(frame)
        self.counts.record(result.outcome)
        if result.ok:
            self.frames_lost += result.lost
        return result

    def _check(self, frame: CanFrame) -> CheckResult:
        if isinstance(frame, UndecodableFrame):
            return CheckResult(FrameOutcome.UNSUPPORTED_FRAME, None, detail=f"not a CAN frame: {frame.reason}")
        try:
            fid = int(frame.arbitration_id)
            data = bytes(frame.data)
        except (TypeError, ValueError) as exc:
            return CheckResult(FrameOutcome.UNSUPPORTED_FRAME, None, detail=f"not a CAN frame: {exc}")
        if frame.is_extended_id or frame.is_remote_frame or frame.is_error_frame or frame.is_fd:
            kind = ("extended-ID" if frame.is_extended_id else "remote" if frame.is_remote_frame
                    else "error" if frame.is_error_frame else "CAN FD")
            return CheckResult(FrameOutcome.UNSUPPORTED_FRAME, None,
                               detail=f"0x{fid:X}: {kind} frame; the frame set is classic CAN with 11-bit IDs")
        if not 0 <= fid <= 0x7FF:
            return CheckResult(FrameOutcome.UNSUPPORTED_FRAME, None, detail=f"0x{fid:X}: not an 11-bit ID")
        node, cmd_id = split_id(fid)
        if node != self.codec.node_id:
            return CheckResult(FrameOutcome.OTHER_NODE, None, detail=f"0x{fid:03X}: node {node}, we are {self.codec.node_id}")
        cmd = self.codec.cmd_of(fid)
        if cmd is None or (cmd not in self.rx and cmd not in self.tx):
            return CheckResult(FrameOutcome.UNKNOWN_ID, cmd, detail=f"0x{fid:03X}: cmd_id 0x{cmd_id:02X} is not in the frame set")
        if cmd in self.tx:
            key = (fid, data)
            if key in self._sent:
                self._sent.remove(key)
                return CheckResult(FrameOutcome.OWN_ECHO, cmd, detail=f"0x{fid:03X}: our own frame, echoed")
            return CheckResult(FrameOutcome.FOREIGN_TX, cmd,
                               detail=f"0x{fid:03X} ({cmd.name}) is one of our transmit IDs but we did not send "
                                      f"[{data.hex()}]: another sender on the bus")
        try:
            decoded = self.codec.decode(CanFrame(fid, data))
        except FrameDecodeError as exc:
            return CheckResult(exc.outcome, cmd, detail=str(exc))
        except Exception as exc:  # noqa: BLE001 - garbage must never escape as an exception
            return CheckResult(FrameOutcome.OUT_OF_RANGE, cmd, detail=f"0x{fid:03X}: undecodable: {exc!r}")
        lost = 0
        if cmd in E2E_PROTECTED:
            counter = data[1] & 0x0F
            last = self._last_counter.get(cmd)
            self._last_counter[cmd] = counter
            if last is not None:
                step = (counter - last) % E2E_COUNTER_MODULUS
                if step == 0:
                    return CheckResult(FrameOutcome.COUNTER_REPEAT, cmd, detail=f"0x{fid:03X}: counter {counter} repeated")
                if step > self.max_counter_delta:
                    return CheckResult(FrameOutcome.COUNTER_JUMP, cmd,
                                       detail=f"0x{fid:03X}: counter {last} -> {counter} (step {step} > "
                                              f"max {self.max_counter_delta}); re-synchronised")
                lost = step - 1
        return CheckResult(FrameOutcome.OK, cmd, frame=decoded, lost=lost)
