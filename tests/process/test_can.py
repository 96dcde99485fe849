"""`tarc-hil run` over CAN with real OS processes, real Zenoh sessions and a real python-can bus
(udp_multicast: this kernel has no AF_CAN; SocketCAN is tested in tests/socketcan/).

No wall-clock assertion except the safety rule the issue states (zero torque on the bus within the
bridge's timeout of the controller's death): every other wait is on a condition with a generous
timeout. Each run uses its own rig and udp_multicast port.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from can_bridge.bus import open_bus, recv_frame, send_frame, socketcan_support
from can_bridge.frames import CanFrame, CmdId, FrameCodec, TorqueCmd
from harness.run.processes import pids_alive
from harness.transport.zenoh_backend import ZenohArgs, ZenohTransport
from harness.wire import decode, encode
from harness.wire.enums import EventKind
from harness.wire.messages import Event, NodeStats
from harness.wire.topics import Qos
from tests.conftest import REPO, wait_for
from tests.process.test_run import Orch, assert_no_orphans

pytestmark = pytest.mark.process

CODEC = FrameCodec()
TQ, EST, ENC = (CODEC.frame_id(c) for c in (CmdId.TORQUE_CMD, CmdId.ESTOP, CmdId.ENCODER_COUNT))
LINE = re.compile(r"^\((?P<t>[0-9.]+)\) (?P<ch>\S+) (?P<id>[0-9A-F]+)#(?P<data>[0-9A-F]*) (?P<dir>[TR])$")
NATIVE_CAN = socketcan_support("vcan0")[0]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


def read_log(path: Path) -> list[tuple[float, int, bytes, str]]:
    """(t_s, id, data, 'T'|'R') of every line of a candump log (an unparseable line fails the test)."""
    out = []
    for line in path.read_text().splitlines():
        m = LINE.match(line)
        assert m, f"not a candump -L line: {line!r}"
        out.append((float(m["t"]), int(m["id"], 16), bytes.fromhex(m["data"]), m["dir"]))
    return out


def endpoint_of(o: Orch) -> str:
    line = wait_for(lambda: next((x for x in o.stderr if "orchestrator listening on" in x), None), 60.0,
                    "the orchestrator's endpoint")
    return line.split("listening on ", 1)[1].split(";", 1)[0].split(",")[0].strip()


def zenoh_client(o: Orch) -> ZenohTransport:
    return ZenohTransport(ZenohArgs(connect=[endpoint_of(o)], mode="peer"))


class BridgeStats:
    """The bridge's NodeStats as a test session receives them: proof of a data path with the bridge
    (a put from a session that has not yet heard from its peers may reach the router only)."""

    def __init__(self, tr: ZenohTransport, rig: str) -> None:
        self.last: NodeStats | None = None
        tr.subscribe(f"hil/{rig}/stats/bridge", lambda s: setattr(self, "last", decode(NodeStats, s.payload)))

    def rejected(self, stream: str) -> int:
        return sum(self.last.rejected.get(stream, {}).values()) if self.last is not None else -1


# ------------------------------------------------------------------------------ the default run over CAN
def test_a_run_over_can_passes_with_can_in_its_summary_and_a_replayable_candump_log(tmp_path: Path,
                                                                                     default_run) -> None:
    o, code, log = default_run.orch, default_run.code, default_run.can_log
    assert code == 0, "".join(o.stderr) + o.stdout
    s = o.summary()
    assert s.verdict == "pass" and set(s.processes) == {"plant", "bridge", "controller", "recorder"}
    assert any(m.startswith("CAN path: bus ") for m in o.stderr), o.stderr
    c = s.can
    assert c is not None and c.interface == ("socketcan" if NATIVE_CAN else "udp_multicast")
    raw = json.loads((o.out / "summary.json").read_text())["can"]
    assert {"interface", "channel", "frames_tx", "frames_rx", "malformed", "watchdog_trips"} <= set(raw)
    assert c.malformed == 0 and c.watchdog_trips == 0 and c.estops == 0 and c.controller_lost == 0
    # one frame per command, plus the bridge's own zero-torque frames at the end: the completed stop's, and one
    # more when the controller's token vanished first (zero at once, harness/nodes/bridge.py; seen in CI: 603
    # frames for 601 commands, the last three frames zero torque)
    assert s.commands_applied <= c.frames_tx <= s.messages["cmd/wheel_torque"].received + 2
    assert c.frames_rx > 2 * s.messages["sensors/wheels"].sent * 0.9  # SampleTime + EncoderCount per sample
    assert s.messages["sensors/wheels"].publishers == ["bridge"] and s.messages["cmd/wheel_torque"].consumer == "bridge"
    assert s.loop_latency_s is not None and s.command_path_s is not None
    assert s.command_path_s.n > 0.9 * s.commands_applied
    # the log: every frame the bridge sent (T) or received (R), candump -L format, the bridge's own counts
    lines = read_log(log)
    sent = [x for x in lines if x[3] == "T"]
    bridge = s.node_counters["bridge"]
    # every frame sent; every frame received until the bus closed (the bridge stops handling them a little earlier)
    assert len(sent) == bridge["can_frames_tx"] and len(lines) - len(sent) >= bridge["can_frames_rx"]
    assert {x[1] for x in sent} == {TQ} and {ENC} <= {x[1] for x in lines if x[3] == "R"}
    assert [x[0] for x in lines] == sorted(x[0] for x in lines)
    # replayable with python-can's player: the first 300 frames arrive on another bus as logged
    part = tmp_path / "part.log"
    part.write_text("\n".join(log.read_text().splitlines()[:300]) + "\n")
    port = free_udp_port()
    with open_bus(f"udp_multicast:{port}") as rx:  # read while the player sends: a full socket buffer drops
        play = subprocess.Popen([sys.executable, "-m", "can.player", "-i", "udp_multicast", "-c", "239.74.163.2",
                                 "--bus-kwargs", f"port={port}", "hop_limit=0", "--ignore-timestamps", "-g", "0.001",
                                 str(part)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=REPO)
        got: list[CanFrame] = []
        deadline = time.monotonic() + 60.0
        while len(got) < 300 and time.monotonic() < deadline:
            f = recv_frame(rx, 0.05)
            if f is not None:
                got.append(f)
        _, err = play.communicate(timeout=60)
        assert play.returncode == 0, err
    assert [(f.arbitration_id, f.data) for f in got] == [(x[1], x[2]) for x in read_log(part)]


def test_the_controllers_death_puts_zero_torque_and_an_estop_on_the_bus_within_the_timeout(tmp_path: Path,
                                                                                           orchs) -> None:
    log = tmp_path / "can.log"
    o = Orch(tmp_path, "--can-log", str(log), duration_s=60.0)
    orchs.append(o)
    o.wait_line("start: run for")
    pids = o.node_pids()
    wait_for(lambda: log.exists() and log.read_text().count(f"{TQ:03X}#") >= 30, 60.0, "commands on the bus")
    t_kill = time.monotonic()
    os.kill(pids["controller"], signal.SIGKILL)
    code = o.finish()
    assert code == 1, "".join(o.stderr)
    s = o.summary()
    assert any(r.startswith("node controller") and "SIGKILL" in r for r in s.reasons), s.reasons
    after = [x for x in read_log(log) if x[0] > t_kill and x[3] == "T"]
    zero = [x for x in after if x[1] == TQ and CODEC.decode(CanFrame(x[1], x[2])).torque_r_nm == 0.0
            and CODEC.decode(CanFrame(x[1], x[2])).torque_l_nm == 0.0]
    stops = [x for x in after if x[1] == EST]
    assert zero and stops, after[:5]
    timeout_s = json.loads((o.out / "plan.json").read_text())["can"]["controller_timeout_ns"] / 1e9
    assert zero[0][0] - t_kill <= timeout_s and stops[0][0] - t_kill <= timeout_s, (zero[0][0] - t_kill, timeout_s)
    assert zero[0][0] <= stops[0][0]  # zero torque first, then the latch
    assert s.can is not None and s.can.estops >= 1 and s.can.controller_lost + s.can.estops >= 2
    kinds = {(e.node, e.kind) for e in s.events}
    assert ("bridge", "estop") in kinds
    # the plant's own estop event needs the ESTOP frame to reach it before the orchestrator's stop, which
    # follows its estop event at once (a loaded run saw the plant stop 1 ms after the bridge sent the
    # frame, and no plant estop event): the bus log above shows the frame; the plant must end at zero torque
    assert s.safe_stop is not None and s.safe_stop.final_tau_applied_nm == [0.0, 0.0], s.safe_stop
    assert s.processes["plant"].exit_code == 0 and s.processes["bridge"].exit_code == 0
    assert_no_orphans(o, pids)


def test_fuzzed_frames_at_both_fronts_and_garbage_commands_are_counted_and_crash_no_node(tmp_path: Path,
                                                                                         orchs) -> None:
    port = free_udp_port()
    o = Orch(tmp_path, "--can", f"udp_multicast:{port}", duration_s=8.0)
    orchs.append(o)
    o.wait_line("start: run for")
    for node in ("plant", "bridge"):  # activated: the counts of the run window start at their activation
        wait_for(lambda: "start: t0_ns=" in (o.out / f"{node}.log").read_text(), 30.0, f"{node} activated")
    good = CODEC.encode(TorqueCmd(1.0, 1.0, 3, 5))
    known = ([CanFrame(TQ, bytes([good.data[0] ^ 0x10]) + good.data[1:])] * 7  # robot: bad_crc; bridge: foreign_tx
             + [CanFrame(TQ, good.data[:5])] * 5  # robot: bad_dlc; bridge: foreign_tx
             + [CanFrame(ENC, b"\x01\x02\x03")] * 4  # bridge: bad_dlc; robot: foreign_tx
             + [CanFrame(0x20 | 0x07, bytes(8))] * 3  # unknown_id at both
             + [CanFrame(0x1ABCDEF, bytes(8), is_extended_id=True)] * 2)  # unsupported_frame at both
    rng = np.random.default_rng(11)
    noise = [CanFrame(int(i), bytes(rng.integers(0, 256, int(n), dtype=np.uint8)))  # other nodes' IDs: ignored
             for i, n in zip(rng.integers(0x100, 0x7FF, 80), rng.integers(0, 9, 80))]
    with open_bus(f"udp_multicast:{port}") as rogue:
        for f in known + noise:
            send_frame(rogue, f)
            time.sleep(0.002)  # paced like a busy bus, so no receive buffer overflows
    garbage = [b"{not json", b'{"seq": 1}', b"[]", b'{"seq":0,"t_sample_ns":1,"t_pub_ns":1,"tau_nm":[1.0],'
               b'"meas_seq":0,"meas_t_sample_ns":0}']
    with zenoh_client(o) as tr:
        stats = BridgeStats(tr, o.rig)
        wait_for(lambda: stats.last is not None, 30.0, "the bridge's heartbeat in the test's session")
        pub = tr.publisher(f"hil/{o.rig}/cmd/wheel_torque", Qos.RELIABLE)
        for g in garbage:
            pub.put(g)
        wait_for(lambda: stats.rejected("cmd/wheel_torque") == len(garbage), 30.0, "the bridge to count the garbage")
    code = o.finish()
    assert code == 0, "".join(o.stderr)
    s = o.summary()
    assert all(p.exit_code == 0 for p in s.processes.values()), s.processes
    c = s.can
    assert c is not None and c.robot is not None and c.bridge is not None
    assert (c.robot["bad_crc"], c.robot["bad_dlc"], c.robot["foreign_tx"]) == (7, 5, 4), c.robot
    assert (c.bridge["foreign_tx"], c.bridge["bad_dlc"]) == (12, 4), c.bridge
    for side in (c.robot, c.bridge):
        assert side["unknown_id"] == 3 and side["unsupported_frame"] == 2 and side["other_node"] == 80
    assert c.malformed == (7 + 5 + 4 + 3 + 2) + (12 + 4 + 3 + 2)
    at_bridge = {k: v for k, v in s.rejections["cmd/wheel_torque"].items() if k != "undecodable"}  # (collector's)
    assert at_bridge == {"invalid_json": 1, "schema": 2, "dimension": 1}, s.rejections
    assert s.commands_applied > 0 and s.verdict == "pass", s.reasons


def test_an_estop_event_stops_the_robot_and_sigterm_to_the_bridge_sends_another(tmp_path: Path, orchs) -> None:
    log = tmp_path / "can.log"
    o = Orch(tmp_path, "--can-log", str(log), duration_s=60.0)
    orchs.append(o)
    o.wait_line("start: run for")
    pids = o.node_pids()
    with zenoh_client(o) as tr:
        stats = BridgeStats(tr, o.rig)
        wait_for(lambda: stats.last is not None, 30.0, "the bridge's heartbeat in the test's session")
        pub = tr.publisher(f"hil/{o.rig}/events", Qos.RELIABLE)
        now = time.monotonic_ns()
        pub.put(encode(Event(seq=0, t_sample_ns=now, t_pub_ns=now, node="operator", kind=EventKind.ESTOP,
                             detail="big red button")))
        bridge_log = o.out / "bridge.log"
        wait_for(lambda: "e-stop sent: estop event from operator" in bridge_log.read_text(), 30.0, "the e-stop")
    os.kill(pids["bridge"], signal.SIGTERM)
    code = o.finish()
    assert code == 1
    s = o.summary()
    assert s.processes["bridge"].exit_code == 0  # a clean stop, but a node leaving mid-run fails the run
    estop_events = [e for e in s.events if e.node == "bridge" and e.kind == "estop"]
    assert "big red button" in estop_events[0].detail and any("SIGTERM" in e.detail for e in estop_events)
    assert any(e.node == "plant" and e.kind == "estop" and "latched" in e.detail for e in s.events)
    stops = [x for x in read_log(log) if x[1] == EST and x[3] == "T"]
    assert len(stops) >= 2
    assert_no_orphans(o, pids)


def test_without_an_emulator_the_bridge_drives_a_robot_process_on_the_bus(tmp_path: Path, orchs) -> None:
    port = free_udp_port()
    bus = f"udp_multicast:{port}"
    robot = subprocess.Popen([sys.executable, "-m", "tests.unit.can_bridge.udp_robot_peer", bus, "120"], cwd=REPO,
                             stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert robot.stdout is not None and robot.stdout.readline().strip() == "ready"
        o = Orch(tmp_path, "--can", bus, "--no-emulator", duration_s=4.0)
        orchs.append(o)
        code = o.finish()
        assert code == 0, "".join(o.stderr)
        s = o.summary()
        assert set(s.processes) == {"bridge", "controller", "recorder"}
        c = s.can
        assert c is not None and not c.emulator and c.robot_motors_enabled and c.robot_motors_enabled > 0
        assert c.watchdog_trips == 0 and c.frames_tx > 100 and "no emulator" in (c.note or "")
        assert s.rms_tracking_error_rad is None and s.commands_applied == 0 and s.verdict == "pass"
    finally:
        robot.send_signal(signal.SIGTERM)
        out, _ = robot.communicate(timeout=30)
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["applied"] > 100 and stats["stats"]["malformed"] == 0
    assert stats["max_torque_nm"][0] <= 6.0 + 1e-9  # the bridge's saturation held
    assert pids_alive([robot.pid]) == []
