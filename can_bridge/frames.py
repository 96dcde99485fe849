"""The tarc-hil CAN frame set: typed frames, encoded and decoded with cantools from ``tarc_pioneer.dbc``.

IDs follow ODrive "CAN Simple": ``arbitration_id = node_id << 5 | cmd_id`` (11-bit standard IDs,
node_id 0..63, cmd_id 0..31), all signals little-endian. The DBC lists node_id 1 (IDs 0x021..0x02E);
another node_id shifts the IDs and keeps the layouts. See ``FRAMES.md`` for the table
(``python -m can_bridge.frames`` prints it from the DBC).

End-to-end protection of the host → robot frames (``E2EProtected = Yes`` in the DBC) is AUTOSAR
E2E Profile 2: byte 0 is CRC-8/AUTOSAR (polynomial 0x2F, init 0xFF, xorout 0xFF) over bytes
1..DLC-1 followed by the Data ID byte, computed with ``cantools.autosar.compute_profile2_crc``;
the low nibble of byte 1 is a rolling counter 0..15 (+1 per frame of that ID). The Data ID is
``arbitration_id & 0xFF`` for every counter value (Profile 2 allows a list of 16; one suffices
here), so a frame cannot pass for another cmd_id. Why this CRC: over our 8-byte frames it has
Hamming distance 4 — every 1-, 2- and 3-bit error is detected (an exhaustive test checks it),
where CRC-8/SAE-J1850 (0x1D, AUTOSAR Profile 1) misses some 3-bit errors — and it costs one byte.

Physical values are SI with units in names; encoding quantises them (``round(v / step)``) and
raises :class:`FrameValueError` for values the frame cannot carry (non-finite, beyond the raw
range). Decoding raises :class:`FrameDecodeError` carrying a :class:`FrameOutcome` (bad DLC, bad
CRC, out of range, unknown ID); ``can_bridge.checks`` turns that into an outcome without raising.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from enum import IntEnum
from pathlib import Path
from typing import Any, ClassVar

import cantools
from cantools.autosar import compute_profile2_crc

from can_bridge.outcomes import FrameOutcome
from controller.errors import BusError

DBC_PATH = Path(__file__).with_name("tarc_pioneer.dbc")
DEFAULT_NODE_ID = 1
MAX_NODE_ID = 63
MAX_STANDARD_ID = 0x7FF

TORQUE_STEP_NM = 0.001
VELOCITY_STEP_RAD_S = 0.001
RAW16_MAX = 32767
"""Largest |raw| of a torque or velocity signal (−32768 is out of range: the ranges are symmetric)."""
TORQUE_MAX_NM = RAW16_MAX * TORQUE_STEP_NM
VELOCITY_MAX_RAD_S = RAW16_MAX * VELOCITY_STEP_RAD_S
TICKS_BITS = 24
SAMPLE_COUNTER_MODULUS = 1 << 16
E2E_COUNTER_MODULUS = 16
ROBOT_TIME_MAX_US = (1 << 48) - 1
BATTERY_STEP_V = 0.001


class CmdId(IntEnum):
    """cmd_id of each frame (the low 5 bits of its ID); ODrive CAN Simple's number where the meaning matches."""

    HEARTBEAT = 0x01
    ESTOP = 0x02
    STATUS = 0x03
    SAMPLE_TIME = 0x09
    ENCODER_COUNT = 0x0A
    VELOCITY_CMD = 0x0D
    TORQUE_CMD = 0x0E


HOST_TX: frozenset[CmdId] = frozenset({CmdId.ESTOP, CmdId.VELOCITY_CMD, CmdId.TORQUE_CMD})
"""Frames the host (bridge) sends and the robot receives."""
ROBOT_TX: frozenset[CmdId] = frozenset({CmdId.HEARTBEAT, CmdId.STATUS, CmdId.SAMPLE_TIME, CmdId.ENCODER_COUNT})
"""Frames the robot sends and the host receives."""
E2E_PROTECTED: frozenset[CmdId] = HOST_TX
"""Frames carrying CRC (byte 0) and rolling counter (byte 1, low nibble): the commands."""


class RobotState(IntEnum):
    """Heartbeat ``State``."""

    BOOT = 0
    IDLE = 1
    ACTIVE = 2
    WATCHDOG = 3
    ESTOP = 4


class EstopAction(IntEnum):
    """Estop ``Action``."""

    STOP = 1
    CLEAR = 2


class FrameValueError(BusError, ValueError):
    """A value cannot be carried by its frame (non-finite, out of the raw range)."""

    def __init__(self, frame: str, field: str, value: object, rule: str) -> None:
        self.frame, self.field, self.value, self.rule = frame, field, value, rule
        super().__init__(f"{frame}.{field}={value!r}: {rule}")


class FrameDecodeError(BusError):
    """A received frame cannot be decoded; ``outcome`` says why (bad_dlc, bad_crc, ...)."""

    def __init__(self, outcome: FrameOutcome, arbitration_id: int, data: bytes, rule: str) -> None:
        self.outcome, self.arbitration_id, self.data, self.rule = outcome, arbitration_id, bytes(data), rule
        super().__init__(f"frame 0x{arbitration_id:03X} [{bytes(data).hex()}]: {outcome.value}: {rule}")


@dataclass(frozen=True)
class CanFrame:
    """A CAN frame as the pure objects see it (python-can Messages are converted in ``can_bridge.bus``)."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False
    is_fd: bool = False

    @property
    def dlc(self) -> int:
        return len(self.data)

    def __str__(self) -> str:
        return f"0x{self.arbitration_id:03X} [{len(self.data)}] {self.data.hex(' ')}"


@dataclass(frozen=True)
class UndecodableFrame(CanFrame):
    """What a bus received that is no CAN frame: a datagram on a udp_multicast port that python-can cannot
    unpack into a Message (not msgpack, or a message its own check refuses: an 11-bit ID above 0x7FF, a DLC
    above 8, a remote frame with data, …). It carries no ID and no data (0, none); ``reason`` says what was
    wrong. The frame checks name it ``unsupported_frame``; it is never sent, nor written to a candump log."""

    arbitration_id: int = 0
    data: bytes = b""
    reason: str = ""

    def __str__(self) -> str:
        return f"not a CAN frame ({self.reason})"


# ------------------------------------------------------------------------------------------ helpers

def frame_id(node_id: int, cmd: CmdId) -> int:
    """``node_id << 5 | cmd_id``."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise FrameValueError("CanId", "node_id", node_id, f"must be an integer in 0..{MAX_NODE_ID}")
    return (node_id << 5) | int(cmd)


def split_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit ID."""
    return arbitration_id >> 5, arbitration_id & 0x1F


def data_id(arbitration_id: int) -> int:
    """The E2E Data ID of a frame: the low byte of its arbitration ID."""
    return arbitration_id & 0xFF


def limit_raw(limit: float, step: float) -> int:
    """The largest raw value within ``limit`` (floor(limit / step), tolerant of float noise)."""
    return min(RAW16_MAX, math.floor(limit / step + 1e-9))


def _raw_int(frame: str, name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise FrameValueError(frame, name, value, "must be an integer")
    if not lo <= value <= hi:
        raise FrameValueError(frame, name, value, f"must be in {lo}..{hi}")
    return value


def _raw_scaled(frame: str, name: str, value: object, step: float, max_raw: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FrameValueError(frame, name, value, "must be a finite number")
    raw = round(value / step)
    if abs(raw) > max_raw:
        raise FrameValueError(frame, name, value, f"must be within ±{max_raw * step:g} (steps of {step:g})")
    return int(raw)


def wrap_ticks(ticks: int) -> int:
    """Encoder count modulo 2^24 as a signed 24-bit value (what EncoderCount carries)."""
    half = 1 << (TICKS_BITS - 1)
    return ((int(ticks) + half) % (1 << TICKS_BITS)) - half


# ------------------------------------------------------------------------------------------ frames

@dataclass(frozen=True)
class TorqueCmd:
    """Per-wheel torque command (host → robot), answering the robot's sample ``meas_counter``."""

    CMD: ClassVar[CmdId] = CmdId.TORQUE_CMD
    torque_r_nm: float
    torque_l_nm: float
    meas_counter: int
    counter: int = 0

    def to_raw(self) -> dict[str, int]:
        n = "TorqueCmd"
        return {"Counter": _raw_int(n, "counter", self.counter, 0, E2E_COUNTER_MODULUS - 1), "Reserved": 0,
                "TorqueR": _raw_scaled(n, "torque_r_nm", self.torque_r_nm, TORQUE_STEP_NM, RAW16_MAX),
                "TorqueL": _raw_scaled(n, "torque_l_nm", self.torque_l_nm, TORQUE_STEP_NM, RAW16_MAX),
                "MeasCounter": _raw_int(n, "meas_counter", self.meas_counter, 0, SAMPLE_COUNTER_MODULUS - 1)}

    @classmethod
    def from_raw(cls, raw: dict[str, int]) -> TorqueCmd:
        return cls(torque_r_nm=raw["TorqueR"] * TORQUE_STEP_NM, torque_l_nm=raw["TorqueL"] * TORQUE_STEP_NM,
                   meas_counter=raw["MeasCounter"], counter=raw["Counter"])


@dataclass(frozen=True)
class VelocityCmd:
    """Per-wheel angular-rate command, VEL2-like (host → robot); not honoured by the emulator."""

    CMD: ClassVar[CmdId] = CmdId.VELOCITY_CMD
    velocity_r_rad_s: float
    velocity_l_rad_s: float
    meas_counter: int
    counter: int = 0

    def to_raw(self) -> dict[str, int]:
        n = "VelocityCmd"
        return {"Counter": _raw_int(n, "counter", self.counter, 0, E2E_COUNTER_MODULUS - 1), "Reserved": 0,
                "VelocityR": _raw_scaled(n, "velocity_r_rad_s", self.velocity_r_rad_s, VELOCITY_STEP_RAD_S, RAW16_MAX),
                "VelocityL": _raw_scaled(n, "velocity_l_rad_s", self.velocity_l_rad_s, VELOCITY_STEP_RAD_S, RAW16_MAX),
                "MeasCounter": _raw_int(n, "meas_counter", self.meas_counter, 0, SAMPLE_COUNTER_MODULUS - 1)}

    @classmethod
    def from_raw(cls, raw: dict[str, int]) -> VelocityCmd:
        return cls(velocity_r_rad_s=raw["VelocityR"] * VELOCITY_STEP_RAD_S,
                   velocity_l_rad_s=raw["VelocityL"] * VELOCITY_STEP_RAD_S,
                   meas_counter=raw["MeasCounter"], counter=raw["Counter"])


@dataclass(frozen=True)
class Estop:
    """E-stop request (host → robot): STOP latches; CLEAR names a sample taken after the latch."""

    CMD: ClassVar[CmdId] = CmdId.ESTOP
    action: EstopAction
    meas_counter: int = 0
    counter: int = 0

    def to_raw(self) -> dict[str, int]:
        n = "Estop"
        action = int(self.action) if isinstance(self.action, EstopAction) else self.action
        if action not in (EstopAction.STOP, EstopAction.CLEAR):
            raise FrameValueError(n, "action", self.action, "must be EstopAction.STOP (1) or CLEAR (2)")
        return {"Counter": _raw_int(n, "counter", self.counter, 0, E2E_COUNTER_MODULUS - 1), "Action": int(action),
                "MeasCounter": _raw_int(n, "meas_counter", self.meas_counter, 0, SAMPLE_COUNTER_MODULUS - 1)}

    @classmethod
    def from_raw(cls, raw: dict[str, int]) -> Estop:
        return cls(action=EstopAction(raw["Action"]), meas_counter=raw["MeasCounter"], counter=raw["Counter"])


@dataclass(frozen=True)
class Status:
    """Robot status (robot → host), every 100 ms by default."""

    CMD: ClassVar[CmdId] = CmdId.STATUS
    motors_enabled: bool
    fault_watchdog: bool
    fault_estop: bool
    fault_bad_frame: bool
    battery_v: float
    bad_frames: int
    cmd_age_ms: int
    stall_r: bool = False
    stall_l: bool = False

    def to_raw(self) -> dict[str, int]:
        n = "Status"
        bits = {}
        for name, sig in (("motors_enabled", "MotorsEnabled"), ("stall_r", "StallR"), ("stall_l", "StallL"),
                          ("fault_watchdog", "FaultWatchdog"), ("fault_estop", "FaultEstop"),
                          ("fault_bad_frame", "FaultBadFrame")):
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise FrameValueError(n, name, value, "must be a bool")
            bits[sig] = int(value)
        return {**bits, "Reserved": 0,
                "Battery": _raw_int(n, "battery_v", _raw_scaled(n, "battery_v", self.battery_v, BATTERY_STEP_V, 65535),
                                    0, 65535),
                "BadFrames": _raw_int(n, "bad_frames", self.bad_frames, 0, 65535),
                "CmdAge": _raw_int(n, "cmd_age_ms", self.cmd_age_ms, 0, 65535)}

    @classmethod
    def from_raw(cls, raw: dict[str, int]) -> Status:
        return cls(motors_enabled=bool(raw["MotorsEnabled"]), fault_watchdog=bool(raw["FaultWatchdog"]),
                   fault_estop=bool(raw["FaultEstop"]), fault_bad_frame=bool(raw["FaultBadFrame"]),
                   battery_v=raw["Battery"] * BATTERY_STEP_V, bad_frames=raw["BadFrames"], cmd_age_ms=raw["CmdAge"],
                   stall_r=bool(raw["StallR"]), stall_l=bool(raw["StallL"]))


@dataclass(frozen=True)
class SampleTime:
    """The robot's sample counter and clock (µs) at a sensing instant (robot → host)."""

    CMD: ClassVar[CmdId] = CmdId.SAMPLE_TIME
    sample_counter: int
    robot_time_us: int

    def to_raw(self) -> dict[str, int]:
        n = "SampleTime"
        return {"SampleCounter": _raw_int(n, "sample_counter", self.sample_counter, 0, SAMPLE_COUNTER_MODULUS - 1),
                "RobotTime": _raw_int(n, "robot_time_us", self.robot_time_us, 0, ROBOT_TIME_MAX_US)}

    @classmethod
    def from_raw(cls, raw: dict[str, int]) -> SampleTime:
        return cls(sample_counter=raw["SampleCounter"], robot_time_us=raw["RobotTime"])


@dataclass(frozen=True)
class EncoderCount:
    """Encoder counts modulo 2^24 (signed) at a sensing instant (robot → host)."""

    CMD: ClassVar[CmdId] = CmdId.ENCODER_COUNT
    sample_counter: int
    ticks_r: int
    ticks_l: int

    def to_raw(self) -> dict[str, int]:
        n, half = "EncoderCount", 1 << (TICKS_BITS - 1)
        return {"SampleCounter": _raw_int(n, "sample_counter", self.sample_counter, 0, SAMPLE_COUNTER_MODULUS - 1),
                "TicksR": _raw_int(n, "ticks_r", self.ticks_r, -half, half - 1),
                "TicksL": _raw_int(n, "ticks_l", self.ticks_l, -half, half - 1)}

    @classmethod
    def from_raw(cls, raw: dict[str, int]) -> EncoderCount:
        return cls(sample_counter=raw["SampleCounter"], ticks_r=raw["TicksR"], ticks_l=raw["TicksL"])


@dataclass(frozen=True)
class Heartbeat:
    """Robot heartbeat (robot → host): its state and clock."""

    CMD: ClassVar[CmdId] = CmdId.HEARTBEAT
    state: RobotState
    heartbeat_counter: int
    robot_time_us: int

    def to_raw(self) -> dict[str, int]:
        n = "Heartbeat"
        state = int(self.state) if isinstance(self.state, RobotState) else self.state
        if state not in set(RobotState):
            raise FrameValueError(n, "state", self.state, f"must be a RobotState (0..{max(RobotState)})")
        return {"State": int(state), "HeartbeatCounter": _raw_int(n, "heartbeat_counter", self.heartbeat_counter, 0, 255),
                "RobotTime": _raw_int(n, "robot_time_us", self.robot_time_us, 0, ROBOT_TIME_MAX_US)}

    @classmethod
    def from_raw(cls, raw: dict[str, int]) -> Heartbeat:
        return cls(state=RobotState(raw["State"]), heartbeat_counter=raw["HeartbeatCounter"],
                   robot_time_us=raw["RobotTime"])


AnyFrame = TorqueCmd | VelocityCmd | Estop | Status | SampleTime | EncoderCount | Heartbeat
FRAME_TYPES: dict[CmdId, type] = {t.CMD: t for t in (TorqueCmd, VelocityCmd, Estop, Status, SampleTime,
                                                     EncoderCount, Heartbeat)}


# ------------------------------------------------------------------------------------------ database

@functools.cache
def load_database(path: Path = DBC_PATH) -> cantools.database.can.Database:
    """The DBC, checked against this module (IDs, DLCs, E2E flags); BusError if they disagree."""
    try:
        db = cantools.database.load_file(str(path))
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise BusError(f"CAN database {path}: cannot load: {exc}") from exc
    problems = []
    for cmd in CmdId:
        fid = (DEFAULT_NODE_ID << 5) | cmd
        try:
            msg = db.get_message_by_frame_id(fid)
        except KeyError:
            problems.append(f"no message with ID 0x{fid:03X} ({cmd.name})")
            continue
        attrs = msg.dbc.attributes if msg.dbc else {}
        e2e = attrs["E2EProtected"].value == 1 if "E2EProtected" in attrs else False
        if e2e != (cmd in E2E_PROTECTED):
            problems.append(f"{msg.name}: E2EProtected={e2e} but the code says {cmd in E2E_PROTECTED}")
        if "CmdId" not in attrs or attrs["CmdId"].value != int(cmd):
            problems.append(f"{msg.name}: CmdId attribute must be {int(cmd)}")
        senders = {"HOST"} if cmd in HOST_TX else {"ROBOT"}
        if set(msg.senders) != senders:
            problems.append(f"{msg.name}: senders {msg.senders} but the code says {sorted(senders)}")
    if len(db.messages) != len(CmdId):
        problems.append(f"{len(db.messages)} messages, the code knows {len(CmdId)}")
    if problems:
        raise BusError(f"CAN database {path} disagrees with can_bridge.frames: " + "; ".join(problems))
    return db


_CMD_BY_ID: dict[int, CmdId] = {int(c): c for c in CmdId}
_ESTOP_ACTIONS = frozenset(int(a) for a in EstopAction)
_ROBOT_STATES = frozenset(int(s) for s in RobotState)


class FrameCodec:
    """Encode and decode the frame set for one node_id (pure; cantools does the bit layout)."""

    def __init__(self, node_id: int = DEFAULT_NODE_ID) -> None:
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= MAX_NODE_ID:
            raise FrameValueError("FrameCodec", "node_id", node_id, f"must be an integer in 0..{MAX_NODE_ID}")
        self.node_id = node_id
        db = load_database()
        self._messages = {cmd: db.get_message_by_frame_id((DEFAULT_NODE_ID << 5) | cmd) for cmd in CmdId}
        self._ids = {cmd: frame_id(node_id, cmd) for cmd in CmdId}

    def frame_id(self, cmd: CmdId) -> int:
        return self._ids[cmd]

    def dlc(self, cmd: CmdId) -> int:
        return int(self._messages[cmd].length)

    def cmd_of(self, arbitration_id: int) -> CmdId | None:
        """The cmd of one of this node's IDs, None for any other ID."""
        node, cmd = split_id(arbitration_id)
        if node != self.node_id or arbitration_id > MAX_STANDARD_ID:
            return None
        return _CMD_BY_ID.get(cmd)  # a dict lookup: CmdId(cmd) costs ~1 µs a frame, twice per frame received

    def encode(self, frame: AnyFrame) -> CanFrame:
        """The CAN frame carrying ``frame`` (CRC filled in for E2E frames); FrameValueError on bad values."""
        cmd = frame.CMD
        raw: dict[str, Any] = frame.to_raw()
        msg = self._messages[cmd]
        if cmd in E2E_PROTECTED:
            raw["CRC"] = 0
        payload = bytearray(msg.encode(raw, scaling=False, strict=False))
        fid = self._ids[cmd]
        if cmd in E2E_PROTECTED:
            payload[0] = compute_profile2_crc(bytes(payload), data_id(fid))
        return CanFrame(arbitration_id=fid, data=bytes(payload))

    def decode(self, can_frame: CanFrame) -> AnyFrame:
        """The typed frame; FrameDecodeError (unknown_id, bad_dlc, bad_crc, out_of_range) otherwise."""
        fid, data = can_frame.arbitration_id, bytes(can_frame.data)
        cmd = self.cmd_of(fid) if not can_frame.is_extended_id else None
        if cmd is None:
            raise FrameDecodeError(FrameOutcome.UNKNOWN_ID, fid, data,
                                   f"not a frame of node {self.node_id} (IDs node_id << 5 | cmd_id, "
                                   f"cmd_id in {sorted(int(c) for c in CmdId)})")
        msg = self._messages[cmd]
        if len(data) != msg.length:
            raise FrameDecodeError(FrameOutcome.BAD_DLC, fid, data, f"{msg.name} has DLC {msg.length}, got {len(data)}")
        if cmd in E2E_PROTECTED:
            expected = compute_profile2_crc(data, data_id(fid))
            if data[0] != expected:
                raise FrameDecodeError(FrameOutcome.BAD_CRC, fid, data,
                                       f"{msg.name} CRC byte 0x{data[0]:02X}, CRC-8/AUTOSAR of bytes 1..{len(data) - 1} "
                                       f"and Data ID 0x{data_id(fid):02X} is 0x{expected:02X}")
        raw = msg.decode(data, decode_choices=False, scaling=False)
        self._check_raw(cmd, msg.name, fid, data, raw)
        return FRAME_TYPES[cmd].from_raw(raw)

    @staticmethod
    def _check_raw(cmd: CmdId, name: str, fid: int, data: bytes, raw: dict[str, Any]) -> None:
        def bad(rule: str) -> FrameDecodeError:
            return FrameDecodeError(FrameOutcome.OUT_OF_RANGE, fid, data, f"{name}: {rule}")

        if raw.get("Reserved", 0) != 0:
            raise bad(f"reserved bits must be 0, got {raw['Reserved']}")
        for sig in ("TorqueR", "TorqueL", "VelocityR", "VelocityL"):
            if sig in raw and abs(raw[sig]) > RAW16_MAX:
                raise bad(f"{sig} raw {raw[sig]} outside ±{RAW16_MAX}")
        if cmd is CmdId.ESTOP and raw["Action"] not in _ESTOP_ACTIONS:
            raise bad(f"Action {raw['Action']} is not Stop (1) or Clear (2)")
        if cmd is CmdId.HEARTBEAT and raw["State"] not in _ROBOT_STATES:
            raise bad(f"State {raw['State']} is not a RobotState (0..{max(RobotState)})")


# ------------------------------------------------------------------------------------------ documentation

def frame_bits_worst_case(dlc: int) -> int:
    """Bits on the wire of a classic standard-ID data frame with worst-case bit stuffing.

    47 fixed bits (SOF, ID, RTR, IDE, r0, DLC, CRC-15, delimiters, ACK, EOF, IFS) + 8·dlc, plus
    one stuff bit per 4 bits of the 34 + 8·dlc stuffed bits after the first.
    """
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def bus_load(rates_hz: dict[CmdId, float], bitrate_bps: float, node_id: int = DEFAULT_NODE_ID) -> float:
    """Fraction of the bus used by the frames at ``rates_hz`` (worst-case stuffing)."""
    codec = FrameCodec(node_id)
    return sum(frame_bits_worst_case(codec.dlc(c)) * r for c, r in rates_hz.items()) / bitrate_bps


def default_rates_hz(sensing_rate_hz: float = 200.0, command_rate_hz: float = 100.0) -> dict[CmdId, float]:
    """Frame rates of a run: encoder + sample time at the sensing rate, torque at the controller's, plus status/heartbeat."""
    db = load_database()
    by_cmd = {c: db.get_message_by_frame_id((DEFAULT_NODE_ID << 5) | c) for c in CmdId}
    return {CmdId.SAMPLE_TIME: sensing_rate_hz, CmdId.ENCODER_COUNT: sensing_rate_hz,
            CmdId.TORQUE_CMD: command_rate_hz, CmdId.STATUS: 1000.0 / by_cmd[CmdId.STATUS].cycle_time,
            CmdId.HEARTBEAT: 1000.0 / by_cmd[CmdId.HEARTBEAT].cycle_time}


def frame_table(node_id: int = DEFAULT_NODE_ID) -> str:
    """The frame set as Markdown tables, read from the DBC (what FRAMES.md shows)."""
    db = load_database()
    lines = ["| ID | cmd_id | frame | direction | DLC | cycle | E2E | signals (bits: start|length, scale, range, unit) |",
             "|---|---|---|---|---|---|---|---|"]
    for cmd in sorted(CmdId, key=int):
        msg = db.get_message_by_frame_id((DEFAULT_NODE_ID << 5) | cmd)
        direction = "host → robot" if cmd in HOST_TX else "robot → host"
        cycle = f"{msg.cycle_time} ms" if msg.cycle_time else "on event"
        if cmd in (CmdId.SAMPLE_TIME, CmdId.ENCODER_COUNT):
            cycle += " (sensing rate)"
        if cmd in (CmdId.TORQUE_CMD, CmdId.VELOCITY_CMD):
            cycle += " (h)"
        sigs = []
        for s in msg.signals:
            sign = "s" if s.is_signed else "u"
            rng = f"{_g(s.minimum)}..{_g(s.maximum)}" if s.minimum is not None else "0"
            unit = f" {s.unit}" if s.unit else ""
            sigs.append(f"{s.name} {s.start}\\|{s.length}{sign} ×{_g(s.scale)} [{rng}]{unit}")
        lines.append(f"| 0x{frame_id(node_id, cmd):03X} | 0x{int(cmd):02X} | {msg.name} | {direction} | {msg.length} "
                     f"| {cycle} | {'yes' if cmd in E2E_PROTECTED else 'no'} | {'; '.join(sigs)} |")
    lines += ["", "Bus load (worst-case bit stuffing), frames at the sensing rate / controller rate given:", "",
              "| sensing Hz | command Hz | bits/s | at 500 kbit/s | at 1 Mbit/s |", "|---|---|---|---|---|"]
    for sense, command in ((200.0, 100.0), (1000.0, 1000.0)):
        rates = default_rates_hz(sense, command)
        bits = bus_load(rates, 1.0, node_id)
        lines.append(f"| {sense:g} | {command:g} | {bits:.0f} | {100 * bits / 500e3:.1f} % | {100 * bits / 1e6:.1f} % |")
    return "\n".join(lines)


def _g(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def field_names(frame_type: type) -> list[str]:
    """The dataclass fields of a frame type (for tests and tables)."""
    return [f.name for f in fields(frame_type)]


def crc8(data: bytes, poly: int, init: int = 0xFF, xorout: int = 0xFF) -> int:
    """A plain bitwise CRC-8 (for comparing polynomials; the codec uses cantools' CRC-8/AUTOSAR)."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xorout


def undetected_bit_errors(poly: int, frame: CanFrame, max_bits: int = 3) -> dict[int, int]:
    """For k = 1..max_bits: how many k-bit flips of ``frame`` (CRC byte included) a CRC-8 ``poly`` misses."""
    import itertools

    did = bytes([data_id(frame.arbitration_id)])
    good = bytearray(frame.data)
    good[0] = crc8(bytes(good[1:]) + did, poly)
    nbits = 8 * len(good)
    out = {}
    for k in range(1, max_bits + 1):
        missed = 0
        for positions in itertools.combinations(range(nbits), k):
            bad = bytearray(good)
            for p in positions:
                bad[p // 8] ^= 1 << (p % 8)
            missed += bad[0] == crc8(bytes(bad[1:]) + did, poly)
        out[k] = missed
    return out


def crc_comparison() -> str:
    """Undetected 1-, 2-, 3-bit errors over an 8-byte TorqueCmd for AUTOSAR's two CRC-8 polynomials."""
    frame = FrameCodec().encode(TorqueCmd(1.5, -2.25, 1234, 7))
    lines = ["| CRC-8 | polynomial | frame bits | undetected 1-bit | 2-bit | 3-bit errors (of all) |", "|---|---|---|---|---|---|"]
    for name, poly in (("AUTOSAR (E2E Profile 2, used here)", 0x2F), ("SAE-J1850 (E2E Profile 1)", 0x1D)):
        counts = undetected_bit_errors(poly, frame)
        total3 = math.comb(64, 3)
        lines.append(f"| {name} | 0x{poly:02X} | 64 | {counts[1]} | {counts[2]} | {counts[3]} (of {total3}) |")
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    print(crc_comparison() if sys.argv[1:] == ["--crc"] else frame_table())
