"""Replay: recorded messages republished in order with their recorded (scaled) timing; measured delays."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.errors import ConfigError
from harness.record import open_recording
from harness.record.replay import recorded_delays, replay, replay_plan
from harness.transport.executor import SimScheduler
from harness.transport.memory import MemoryBus
from harness.wire import decode
from harness.wire.messages import WheelSensors
from tests.unit.harness.report.helpers import lockstep_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    res, path = lockstep_recording(tmp_path_factory.mktemp("replay") / "run.mcap")
    return res, open_recording(path)


@pytest.mark.parametrize("speed", [1.0, 2.5])
def test_replay_drives_a_subscriber_with_the_recorded_timing(recording, speed: float) -> None:  # type: ignore[no-untyped-def]
    """On a simulated clock: every message arrives, in order, at its recorded offset / speed."""
    res, rec = recording
    items = replay_plan(rec, ["sensors/wheels", "events"], speed)
    sched = SimScheduler()
    bus = MemoryBus(sched)
    got: list[tuple[str, bytes, int]] = []
    bus.transport("sub").subscribe("hil/other/**", lambda s: got.append((s.key, s.payload, s.t_recv_ns)))
    t0 = sched.clock.now_ns()

    def sleep_until(t_ns: int) -> None:
        sched.run_until(max(t_ns, sched.clock.now_ns()))

    stats = replay(items, bus.transport("replay"), "other", now_ns=sched.clock.now_ns, sleep_until=sleep_until)
    sched.run_until(sched.clock.now_ns())
    assert stats.late == 0 and stats.total == len(items)
    recorded = [r for r in res.source.items if r.stream in ("sensors/wheels", "events")]
    recorded.sort(key=lambda r: r.t_recv_ns)
    assert [k.split("/", 2)[2] for k, _, _ in got] == [r.stream for r in recorded]
    first = recorded[0].t_recv_ns
    assert [t - t0 for _, _, t in got] == [round((r.t_recv_ns - first) / speed) for r in recorded]
    sensors = [decode(WheelSensors, p) for k, p, _ in got if k.endswith("sensors/wheels")]
    assert sensors == [r.msg for r in recorded if r.stream == "sensors/wheels"]  # byte for byte, same messages


def test_a_stop_while_replay_waits_for_a_far_message_ends_the_wait() -> None:
    """The wait for the next message did not look at ``stop``: `tarc-hil replay --speed 0.01` (or a sparse
    stream) ignored SIGINT/SIGTERM until that message was due, minutes later."""
    from harness.record.replay import ReplayItem

    sched = SimScheduler()
    bus = MemoryBus(sched)
    hour = 3600 * 10**9
    items = [ReplayItem(0, "events", b"{}", 0), ReplayItem(hour, "events", b"{}", hour)]
    t0 = sched.clock.now_ns()

    def sleep_until(t_ns: int) -> None:
        sched.run_until(max(t_ns, sched.clock.now_ns()))

    stats = replay(items, bus.transport("replay"), "other", now_ns=sched.clock.now_ns, sleep_until=sleep_until,
                   stop=lambda: sched.clock.now_ns() - t0 >= 10**9)  # the signal comes 1 s into the wait
    assert stats.total == 1
    assert sched.clock.now_ns() - t0 < 2 * 10**9


def test_replay_rejects_what_it_cannot_do(recording) -> None:  # type: ignore[no-untyped-def]
    _, rec = recording
    with pytest.raises(ConfigError, match="--speed"):
        replay_plan(rec, None, 0.0)
    with pytest.raises(ConfigError, match="--topics"):
        replay_plan(rec, ["no/such"], 1.0)
    with pytest.raises(ConfigError, match="must be '\\*' alone"):  # was "--topics=['*']: must be wire streams recorded"
        replay_plan(rec, ["*", "sensors/wheels"], 1.0)
    with pytest.raises(ConfigError, match="--speed.*is infinite at this speed"):  # was OverflowError (a traceback)
        replay_plan(rec, None, 1e-300)
    assert {i.stream for i in replay_plan(rec, None, 1.0)} == {"sensors/wheels"}
    assert {i.stream for i in replay_plan(rec, ["*"], 1.0)} >= {"sensors/wheels", "plant/truth", "events"}


def test_recorded_delays_are_the_measured_ones(recording) -> None:  # type: ignore[no-untyped-def]
    """Lockstep has no link delay: the recorder gets a sensor at its publication instant; a command
    is applied when the plant wakes on it (the controller publishes at its sample instant)."""
    res, rec = recording
    d = recorded_delays(rec)
    sensors = [r.msg for r in res.source.items if r.stream == "sensors/wheels"]
    assert len(d.sensors) == max(m.seq for m in sensors) - min(m.seq for m in sensors) + 1
    assert all(x == 0.0 for x in d.sensors)
    applied = [r.msg for r in res.source.items if r.stream == "plant/applied"]
    by_cmd = {m.cmd_seq: (m.t_sample_ns - m.cmd_t_pub_ns) / 1e9 for m in applied}
    assert [x for x in d.commands if x is not None] == [by_cmd[k] for k in sorted(by_cmd)]
    from harness.impairment.config import DelayTrace

    trace = DelayTrace.from_measured(d.of("commands"))
    assert len(trace.delays_s or ()) == len(d.commands)
    with pytest.raises(ConfigError):
        d.of("sideways")


def test_cli_replay_refuses_a_bad_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from harness.cli.main import main

    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"nope")
    assert main(["replay", str(bad), "--wait-for", ""]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


@pytest.mark.parametrize("rig", ["a/b", "*", ""])
def test_cli_replay_refuses_a_rig_that_is_no_key_segment(recording, rig: str,  # type: ignore[no-untyped-def]
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """--rig names hil/<rig>/…: the scenario's rule for a rig (one key segment); '' is no rig either."""
    from harness.cli.main import main

    _, rec = recording
    assert main(["replay", str(rec.path), "--rig", rig, "--wait-for", "", "--connect", "tcp/127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert f"--rig={rig!r}" in err and "rig name" in err


def test_replay_topics_says_why_a_recorded_record_stream_is_not_replayable(recording) -> None:  # type: ignore[no-untyped-def]
    _, rec = recording
    assert "foxglove/pose" in rec.per_stream
    with pytest.raises(ConfigError, match="foxglove/pose: recorded, but as the recorder's own records"):
        replay_plan(rec, ["foxglove/pose"], 1.0)


@pytest.mark.parametrize("zenoh", [["--cfg", "nocolon"], ["--connect", "bogus"], ["--zenoh-config", "/nonexistent.json5"]])
def test_cli_replay_refuses_a_bad_zenoh_flag_before_announcing_the_replay(recording, zenoh: list[str],  # type: ignore[no-untyped-def]
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """`replay RUN.mcap --cfg nocolon` printed "tarc-hil replay: 821 messages of sensors/wheels … at speed 1"
    and then the configuration error: a replay announced that never began."""
    from harness.cli.main import main

    _, rec = recording
    assert main(["replay", str(rec.path), "--wait-for", "", *zenoh]) == 2
    err = capsys.readouterr().err
    assert f"{zenoh[0]}" in err and "configuration error" in err and "messages of" not in err, err


def test_cli_replay_help_names_the_zenoh_mode_it_uses(capsys: pytest.CaptureFixture[str]) -> None:
    """`replay --help` said --zenoh-mode defaults to "the scenario's transport.mode"; a replay reads no
    scenario: without the flag its session is peer (or the --zenoh-config file's mode)."""
    from harness.cli.main import main

    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "scenario's transport.mode" not in out and "else peer" in out, out
