"""The recorder node on simulated time (lockstep, in-memory transport): what it writes, what it counts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harness.nodes.recorder import RECORDING_FILE, can_frame_fields
from harness.record import open_recording
from harness.run.lockstep import run_lockstep
from harness.scenario import Scenario
from harness.wire.plan import standard_plan


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    d = tmp_path_factory.mktemp("recorder")
    sc = Scenario(rig="rec0", duration_s=0.6)
    old = Path.cwd()
    import os

    os.chdir(d)  # lockstep gives the nodes no run directory: the recorder writes ./run.mcap
    try:
        res = run_lockstep(sc, plan=standard_plan("rec0", record=True))
    finally:
        os.chdir(old)
    return res, d / RECORDING_FILE


def test_the_recorder_writes_every_message_it_was_sent(recorded) -> None:  # type: ignore[no-untyped-def]
    res, path = recorded
    assert res.node_errors == {}
    rec = open_recording(path)
    assert rec.rig == "rec0" and rec.undecodable == {}
    got = {}
    for r in rec.messages():
        got.setdefault(r.stream, []).append((r.msg, r.t_recv_ns))
    # lockstep's own copy of the bus, up to the recorder's shutdown (it stops with the other nodes
    # in lockstep, before run_end): the recorded messages are exactly those, with the same receive times
    t_end = max(t for v in got.values() for _, t in v)
    for stream in ("sensors/wheels", "plant/truth", "plant/applied", "cmd/wheel_torque", "controller/telemetry"):
        mine = [(r.msg, r.t_recv_ns) for r in res.source.items if r.stream == stream and r.t_recv_ns <= t_end]
        assert got[stream] == mine, stream
    assert len(got["sensors/wheels"]) > 100


def test_metadata_attachments_and_the_desired_path(recorded) -> None:  # type: ignore[no-untyped-def]
    _, path = recorded
    rec = open_recording(path)
    meta = rec.run_metadata
    assert meta is not None and meta.scenario["rig"] == "rec0" and meta.run_id == "lockstep"
    assert meta.packages["mcap"] not in ("", "not installed")
    assert "hostname" in meta.host
    assert meta.git_commit is None or len(meta.git_commit) == 40
    names = {a.name for a in rec.attachments()}
    assert {"scenario.toml", "tarc_pioneer.dbc"} <= names
    dbc = next(a for a in rec.attachments() if a.name == "tarc_pioneer.dbc")
    assert b"BO_ " in dbc.data
    assert rec.per_stream["foxglove/desired_path"] == 1
    assert rec.per_stream["foxglove/pose"] == rec.per_stream["plant/truth"]
    end = rec.metadata["tarc_hil.recorder"]
    assert end["finished"] == "true" and end["dropped"] == "0"
    assert int(end["messages"]) == sum(rec.per_topic.values())


def test_its_own_final_stats_are_in_the_file(recorded) -> None:  # type: ignore[no-untyped-def]
    _, path = recorded
    rec = open_recording(path)
    finals = [r.msg for r in rec.messages() if r.stream == "stats/recorder" and r.msg.final]
    assert len(finals) == 1
    st = finals[0]
    assert st.received["sensors/wheels"] == rec.per_stream["sensors/wheels"]
    assert st.counters["recorded"] >= rec.per_stream["sensors/wheels"]


def test_can_frame_payloads() -> None:
    ok = can_frame_fields(json.dumps({"arbitration_id": 0x2E, "data": "0102ff", "direction": "tx",
                                      "t_bus_ns": 5, "channel": "vcan0", "seq": 3}).encode())
    assert ok == {"arbitration_id": 0x2E, "data": b"\x01\x02\xff", "direction": "tx", "is_extended_id": False,
                  "t_bus_ns": 5, "channel": "vcan0"}
    assert can_frame_fields(b'{"arbitration_id": 1, "data": [1, 2]}')["data"] == b"\x01\x02"
    sent = can_frame_fields(b'{"arbitration_id": 272, "data": "00", "direction": "tx", "frame_index": 4, "cmd_seq": 9}')
    assert (sent["frame_index"], sent["cmd_seq"]) == (4, 9)
    assert "frame_index" not in can_frame_fields(b'{"arbitration_id": 1, "data": [], "frame_index": null}')
    for bad, rule in ((b'{"arbitration_id": 1, "data": [], "frame_index": -1}', "frame_index=-1"),
                      (b'{"arbitration_id": 1, "data": [], "cmd_seq": true}', "cmd_seq=True"),
                      (b"[1]", "JSON object"), (b'{"arbitration_id": "x", "data": []}', "arbitration_id"),
                      (b'{"arbitration_id": 1, "data": [256]}', "data="), (b'{"arbitration_id": 1, "data": "zz"}', "hex"),
                      (b'{"arbitration_id": 1, "data": [], "direction": "up"}', "direction"), (b"\xff", "not JSON")):
        with pytest.raises(ValueError, match=rule):
            can_frame_fields(bad)


def test_can_frames_are_recorded_with_their_signals(tmp_path: Path) -> None:
    from harness.nodes.recorder import dbc_decoder
    from harness.record import RecordingWriter

    path = tmp_path / "run.mcap"
    with RecordingWriter(path, rig="r", can_decoder=dbc_decoder()) as w:
        payload = json.dumps({"arbitration_id": 0x29, "data": "0700e80300000000", "direction": "rx"}).encode()
        w.add_can_frame(t_recv_ns=10, **can_frame_fields(payload))
    frames = list(open_recording(path).can_frames())
    assert len(frames) == 1 and frames[0].frame.message == "SampleTime"
    sig = {s.name: s.value for s in frames[0].frame.signals}
    assert sig["SampleCounter"] == 7.0 and sig["RobotTime"] == 1000.0
