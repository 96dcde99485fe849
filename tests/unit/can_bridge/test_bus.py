"""Buses by name: real python-can buses (virtual in-process, udp_multicast between processes)."""

from __future__ import annotations

import json
import logging
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from can_bridge.bus import (
    BusNameError,
    default_bus_name,
    from_message,
    open_bus,
    parse_bus_name,
    recv_frame,
    send_frame,
    socketcan_support,
    to_message,
)
from can_bridge.frames import CanFrame, CmdId, RobotState
from can_bridge.host import HostCanFront, HostConfig
from can_bridge.outcomes import FrameOutcome
from can_bridge.robot import RobotCanFront, RobotConfig
from controller.errors import BusError, ConfigError

ROOT = Path(__file__).resolve().parents[3]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


def recv_until(bus: can.BusABC, want, timeout_s: float = 5.0) -> list[CanFrame]:
    """Frames received until ``want(frames)`` holds (or the timeout: then the caller's assert fails)."""
    frames: list[CanFrame] = []
    deadline = time.monotonic() + timeout_s
    while not want(frames) and time.monotonic() < deadline:
        f = recv_frame(bus, 0.05)
        if f is not None:
            frames.append(f)
    return frames


@pytest.mark.parametrize("name, canonical", [
    ("udp_multicast", "udp_multicast:239.74.163.2:43113"),
    ("udp_multicast:45000", "udp_multicast:239.74.163.2:45000"),
    ("udp_multicast:239.1.2.3:45000?ttl=1", "udp_multicast:239.1.2.3:45000?ttl=1"),
    ("udp_multicast?ttl=1", "udp_multicast:239.74.163.2:43113?ttl=1"),  # options straight after the kind
    ("udp_multicast:[ff15::1]:4500", "udp_multicast:[ff15::1]:4500"),
    ("virtual", "virtual:tarc-hil"), ("virtual:a", "virtual:a"), ("socketcan:can0", "socketcan:can0"),
])
def test_bus_names_parse_and_print_back(name, canonical) -> None:
    spec = parse_bus_name(name)
    assert spec.name == canonical and parse_bus_name(spec.name) == spec


@pytest.mark.parametrize("name, words", [
    ("foo", "unknown interface"), ("socketcan:", "interface name"), ("udp_multicast:10.0.0.1:5", "not a multicast"),
    ("udp_multicast:x", "not an IP"), ("udp_multicast:70000", "1..65535"), ("udp_multicast:5000?ttl=300", "ttl"),
    ("", "bus name"),
    # digits str.isdigit takes but int refuses: a ConfigError, not a ValueError from int()
    ("udp_multicast:239.1.2.3:²", "1..65535"), ("udp_multicast?ttl=²", "ttl"), ("udp_multicast:²", "not an IP"),
    # a ':' with no port after it ran on the default port
    ("udp_multicast:239.1.2.3:", "nothing after the ':'"), ("udp_multicast:[ff15::1]:", "nothing after the ':'"),
    ("udp_multicast:239.1.2.3:?ttl=1", "nothing after the ':'"),
])
def test_bad_bus_names_are_config_errors_naming_the_value(name, words) -> None:
    with pytest.raises(BusNameError) as info:
        parse_bus_name(name)
    assert isinstance(info.value, ConfigError) and isinstance(info.value, BusError)
    assert words in str(info.value) and repr(name) in str(info.value)


def test_auto_picks_socketcan_only_where_the_kernel_has_it(caplog) -> None:
    ok, reason = socketcan_support("vcan0")
    with caplog.at_level(logging.INFO, logger="can_bridge.bus"):
        name = default_bus_name()
    assert name == ("socketcan:vcan0" if ok else "udp_multicast")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and reason in lines[0]


@pytest.mark.skipif(socketcan_support("vcan0")[0], reason="this kernel has SocketCAN")
def test_socketcan_where_the_kernel_has_none_is_a_bus_error_naming_the_bus() -> None:
    with pytest.raises(BusError) as info:
        open_bus("socketcan:vcan0")
    assert "socketcan:vcan0" in str(info.value)


def test_messages_convert_both_ways() -> None:
    for frame in (CanFrame(0x2E, bytes(range(8))), CanFrame(0x1ABCDE, b"\x01", is_extended_id=True),
                  CanFrame(0x22, b"", is_remote_frame=True)):
        assert from_message(to_message(frame)) == frame


def test_virtual_bus_in_process_host_and_robot_both_ways() -> None:
    channel = f"test-{os.getpid()}-{time.monotonic_ns()}"
    t0 = time.monotonic_ns()
    robot = RobotCanFront(RobotConfig(), t0)
    host = HostCanFront(HostConfig(torque_limit_nm=2.0), t0)
    with open_bus(f"virtual:{channel}") as robot_bus, open_bus(f"virtual:{channel}") as host_bus:
        for f in robot.sense(t0 + 1, 100, 200):
            send_frame(robot_bus, f)
        frames = recv_until(host_bus, lambda fs: len(fs) >= 2)
        samples = [rx.sample for rx in (host.receive(f, t0 + 2) for f in frames) if rx.sample]
        assert samples and samples[0].ticks == (100, 200)
        send_frame(host_bus, host.torque_frame(5.0, -1.0, samples[0].sample_index).frame)
        got = recv_until(robot_bus, lambda fs: len(fs) >= 1)
        assert robot.receive(got[0], t0 + 3).applied and robot.torque_nm(t0 + 3) == (2.0, -1.0)
        assert recv_frame(host_bus, 0.05) is None  # the virtual bus does not echo
    robot_bus.shutdown()  # a second shutdown is harmless
    host_bus.shutdown()


def test_udp_multicast_echoes_every_frame_to_its_sender_and_the_fronts_ignore_echoes() -> None:
    """The finding: a udp_multicast bus receives the frames it sends; only content tells them apart."""
    name = f"udp_multicast:{free_udp_port()}"
    host = HostCanFront(HostConfig(), 0)
    with open_bus(name) as a, open_bus(name) as b:
        sent = [host.torque_frame(1.0, 1.0, k).frame for k in range(5)]
        for f in sent:
            send_frame(a, f)
        echoed = recv_until(a, lambda fs: len(fs) >= 5)
        heard = recv_until(b, lambda fs: len(fs) >= 5)
        assert echoed == sent and heard == sent
        assert [host.receive(f, 1).outcome for f in echoed] == [FrameOutcome.OWN_ECHO] * 5
        # python-can's udp_multicast drops the sender address; the echo even looks received
        send_frame(a, sent[0])
        msg = a.recv(timeout=5.0)
        assert msg is not None and msg.is_rx
    a.shutdown()


def test_udp_multicast_between_two_processes_frames_both_ways_and_estop() -> None:
    name = f"udp_multicast:{free_udp_port()}"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.monotonic_ns()
    host = HostCanFront(HostConfig(torque_limit_nm=3.0, robot_timeout_ns=2_000_000_000), t0)
    with open_bus(name) as bus:
        proc = subprocess.Popen([sys.executable, "-m", "tests.unit.can_bridge.udp_robot_peer", name, "30"],
                                cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            ready, _, _ = select.select([proc.stdout], [], [], 20.0)
            assert ready and proc.stdout.readline().strip() == "ready", proc.stderr.read() if proc.poll() else ""
            seen_enabled = seen_estop = False
            samples = 0
            estop_sent = False
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and not seen_estop:
                frame = recv_frame(bus, 0.05)
                if frame is None:
                    continue
                rx = host.receive(frame, time.monotonic_ns())
                if rx.sample is not None:
                    samples += 1
                    if not estop_sent:
                        send_frame(bus, host.torque_frame(100.0, -0.5, rx.sample.sample_index).frame)
                if rx.status is not None and rx.status.motors_enabled:
                    seen_enabled = True
                if seen_enabled and samples >= 20 and not estop_sent:
                    send_frame(bus, host.estop_frame())
                    estop_sent = True
                if rx.status is not None and rx.status.fault_estop:
                    seen_estop = True
            out, err = proc.communicate(timeout=20.0)
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout=10)
    assert proc.returncode == 0, err
    peer = json.loads(out.strip().splitlines()[-1])
    assert seen_enabled and seen_estop and samples >= 20
    assert peer["state"] == RobotState.ESTOP.name and peer["stats"]["estops"] == 1
    assert peer["applied"] >= 1 and peer["max_torque_nm"] == [3.0, 0.5]  # saturated by the host, applied by the robot
    assert peer["stats"]["malformed"] == 0 and host.counts.malformed == 0
    assert peer["stats"]["own_echo"] > 0 and host.counts[FrameOutcome.OWN_ECHO] > 0  # both heard themselves
    assert host.last_heartbeat is not None and CmdId.HEARTBEAT


def test_a_held_port_reads_as_in_use_yet_a_bus_binds_it_and_the_hold_receives_nothing() -> None:
    """``hold_udp_port``: the orchestrator's reservation of its run's port until the nodes open their buses."""
    import socket as socket_

    import can

    from can_bridge.bus import hold_udp_port, open_bus, udp_port_in_use

    with socket_.socket(socket_.AF_INET, socket_.SOCK_DGRAM) as probe:
        probe.bind(("", 0))
        port = probe.getsockname()[1]
    hold = hold_udp_port(port)
    try:
        assert udp_port_in_use(port)
        a, b = open_bus(f"udp_multicast:{port}"), open_bus(f"udp_multicast:{port}")
        try:
            a.send(can.Message(arbitration_id=0x21, data=bytes(8), is_extended_id=False))
            got = b.recv(timeout=5.0)
            assert got is not None and got.arbitration_id == 0x21
        finally:
            a.shutdown()
            b.shutdown()
        hold.setblocking(False)
        with pytest.raises(BlockingIOError):
            hold.recv(65536)  # joined no group, IP_MULTICAST_ALL off: the bus traffic never reached it
    finally:
        hold.close()
    assert not udp_port_in_use(port)
