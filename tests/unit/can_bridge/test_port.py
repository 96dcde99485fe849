"""A node's CAN bus (can_bridge.port): real python-can buses (virtual, udp_multicast), a real candump log."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import can
import pytest

from can_bridge.bus import open_bus, parse_bus_name, udp_port_in_use
from can_bridge.checks import FrameChecker, FrameOutcome
from can_bridge.frames import HOST_TX, ROBOT_TX, CanFrame, FrameCodec, TorqueCmd, UndecodableFrame
from can_bridge.port import FrameLog, PolledPort, ThreadedPort, log_channel
from controller.errors import BusError
from tests.conftest import unique_rig, wait_for


def _frames(n: int) -> list[CanFrame]:
    codec = FrameCodec()
    return [codec.encode(TorqueCmd(0.001 * k, -0.002 * k, k, k % 16)) for k in range(n)]


def test_the_reader_thread_hands_every_frame_over_with_the_callers_clock() -> None:
    channel = unique_rig("vc")
    got: list[tuple[CanFrame, int, str]] = []
    clock = iter(range(1_000, 10**9, 7))  # a fake clock: the port must use it, never python-can's stamp
    lock = threading.Lock()

    def now_ns() -> int:
        with lock:
            return next(clock)

    port = ThreadedPort(f"virtual:{channel}", lambda f, t: got.append((f, t, threading.current_thread().name)),
                        now_ns, poll_s=0.02).start()
    sender = open_bus(f"virtual:{channel}")
    try:
        sent = _frames(20)
        for f in sent:
            sender.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
        wait_for(lambda: len(got) == 20, 10.0, "20 frames through the reader thread")
        assert [g[0] for g in got] == sent
        assert [g[1] for g in got] == sorted(g[1] for g in got) and got[0][1] >= 1_000 and got[0][1] < 10**6
        assert all(name.startswith("can-reader") for _, _, name in got)
        assert port.frames_rx == 20 and port.running
    finally:
        sender.shutdown()
        port.close()
        port.close()  # idempotent
    assert not port.running and port.closed
    with pytest.raises(BusError, match="closed"):
        port.send(sent[0])


def test_send_counts_and_a_polled_port_reads_without_blocking() -> None:
    channel = unique_rig("vc")
    with PolledPort(f"virtual:{channel}") as a, PolledPort(f"virtual:{channel}") as b:
        assert b.poll() == []
        frames = _frames(5)
        for f in frames:
            a.send(f)
        assert a.frames_tx == 5 and b.poll() == frames and b.frames_rx == 5
        assert a.poll() == []  # python-can's virtual bus does not echo to the sender


def test_a_receive_error_is_reported_once_and_ends_the_thread() -> None:
    errors: list[BusError] = []
    port = ThreadedPort(f"virtual:{unique_rig('vc')}", lambda f, t: None, time.monotonic_ns, errors.append, poll_s=0.02)

    def broken_recv(timeout=None):  # type: ignore[no-untyped-def]
        raise can.CanOperationError("device went away")

    port.bus.recv = broken_recv  # type: ignore[method-assign]
    port.start()
    wait_for(lambda: not port.running, 5.0, "the reader thread to end")
    assert len(errors) == 1 and "device went away" in str(errors[0]) and port.name in str(errors[0])
    port.close()


def test_a_datagram_that_is_no_frame_is_handed_over_as_undecodable_and_the_reading_goes_on() -> None:
    """udp_multicast: anything on the port that python-can cannot unpack (not msgpack; a message its own check
    refuses) used to end the reader thread as a bus error, and with it the node (one datagram stopped a run)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port_no = s.getsockname()[1]
    name = f"udp_multicast:{port_no}"
    got: list[CanFrame] = []
    errors: list[BusError] = []
    port = ThreadedPort(name, lambda f, t: got.append(f), time.monotonic_ns, errors.append, poll_s=0.02).start()
    sender = open_bus(name)
    spec = parse_bus_name(name)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            raw.sendto(b"hello, not msgpack", (spec.channel, port_no))
        sender.send(can.Message(arbitration_id=0x900, is_extended_id=False, data=bytes(8), check=False))
        good = _frames(1)[0]
        sender.send(can.Message(arbitration_id=good.arbitration_id, data=good.data, is_extended_id=False))
        wait_for(lambda: len(got) == 3, 10.0, "two undecodable datagrams and a frame through the reader thread")
        assert port.running and errors == []
        assert all(isinstance(f, UndecodableFrame) for f in got[:2]) and got[2] == good
        assert "could not unpack" in got[0].reason and "2^11" in got[1].reason
        assert port.frames_rx == 3
    finally:
        sender.shutdown()
        port.close()
    checker = FrameChecker(FrameCodec(), rx=ROBOT_TX, tx=HOST_TX)
    result = checker.check(got[0])
    assert result.outcome is FrameOutcome.UNSUPPORTED_FRAME and "not a CAN frame" in result.detail
    assert checker.counts.malformed == 1


def test_the_candump_log_reads_back_with_python_cans_reader(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "can.log"
    log = FrameLog(path, "vcan0")
    frames = _frames(4)
    for k, f in enumerate(frames):
        log.write(f, 5_000_000_000 + k * 1_000_000, rx=bool(k % 2))
    log.flush()
    log.close()
    log.close()
    lines = path.read_text().splitlines()
    assert lines[0] == f"(5.000000) vcan0 {frames[0].arbitration_id:03X}#{frames[0].data.hex().upper()} T"
    assert lines[1].endswith(" R") and len(lines) == 4 and log.lines == 4
    back = list(can.LogReader(str(path)))
    assert [bytes(m.data) for m in back] == [f.data for f in frames]
    assert [m.is_rx for m in back] == [False, True, False, True]
    assert [round(m.timestamp, 6) for m in back] == [5.0, 5.001, 5.002, 5.003]


def test_an_unwritable_log_is_a_bus_error_naming_the_path(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(BusError, match="file"):
        FrameLog(tmp_path / "file" / "can.log", "vcan0")


def test_log_channel_names_are_candump_friendly() -> None:
    assert log_channel("socketcan:can0") == "can0"
    assert log_channel("udp_multicast:239.1.2.3:4000") == "udp_multicast"
    assert log_channel("virtual:x") == "virtual"


def test_udp_port_in_use_sees_a_bound_multicast_bus() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        free = s.getsockname()[1]
    assert not udp_port_in_use(free)
    bus = open_bus(f"udp_multicast:{free}")
    try:
        assert udp_port_in_use(free)
    finally:
        bus.shutdown()
    assert parse_bus_name(f"udp_multicast:{free}").port == free


def test_the_robot_clock_maps_by_the_least_delay_and_follows_a_drift() -> None:
    from can_bridge.host import RobotClock

    rc = RobotClock(window=50)
    rng = __import__("numpy").random.default_rng(3)
    offset = 7_000_000_000  # receiver clock − robot clock
    out = []
    for k in range(400):
        robot_t = k * 5_000_000 + (k * 5_000_000) // 20_000  # 50 ppm fast robot clock
        delay = 100_000 + int(rng.exponential(400_000))  # one-way delay: at least 100 µs, jittered
        t_rx = robot_t - (k * 5_000_000) // 20_000 + offset + delay
        t = rc.map(robot_t, t_rx)
        assert t <= t_rx  # never later than the receipt
        out.append(t)
    steps = [b - a for a, b in zip(out[100:], out[101:])]
    assert max(steps) - min(steps) < 60_000  # regular as sampled, where the receive times jitter by ~ms
    assert rc.offset_ns is not None
    rc.reset()
    assert rc.offset_ns is None
