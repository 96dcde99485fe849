"""Recorded distributed runs with real processes and Zenoh: the recorder, the report, SIGKILL, replay.

No wall-clock assertion: waits are on conditions with generous timeouts. Each run has its own rig
and out dir. The MCAP file is also read with mcap's own reader (``make_reader``), independently of
``harness.record``.
"""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader

from harness.evaluate.data import RunData
from harness.record import open_recording, recover
from harness.report.build import build_report
from harness.run.orchestrator import Orchestrator, RunOptions
from harness.scenario import Scenario
from harness.wire.enums import Role
from harness.wire.messages import NodeStats
from tests.conftest import REPO, unique_rig, wait_for

pytestmark = [pytest.mark.process, pytest.mark.slow]
RUN_TIMEOUT_S = 180.0


def _orchestrator(tmp: Path, duration_s: float, **opts: object) -> Orchestrator:
    sc = Scenario(rig=unique_rig("rec"), duration_s=duration_s)
    return Orchestrator(sc, tmp / "run", RunOptions(progress=None, handle_signals=False, theory=False, **opts))  # type: ignore[arg-type]


def _raw_counts(path: Path) -> dict[str, list[tuple[int, int]]]:
    """topic -> [(sequence, log_time)] read with mcap's own reader."""
    out: dict[str, list[tuple[int, int]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((message.sequence, message.log_time))
    return out


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    orch = _orchestrator(tmp_path_factory.mktemp("recorded"), 3.0, foxglove_port=0)
    summary = orch.run()
    return orch, summary


def test_a_recorded_run_fills_its_artifacts(recorded_run) -> None:  # type: ignore[no-untyped-def]
    orch, summary = recorded_run
    assert summary.processes[Role.RECORDER].exit_code == 0, summary.reasons
    art = summary.artifacts
    assert art["mcap"] == str((orch.out_dir / "run.mcap").resolve())
    assert art["report"] == str((orch.out_dir / "report" / "report.html").resolve())
    assert Path(art["report"]).is_file() and (orch.out_dir / "report" / "summary.json").is_file()
    assert [n.name for n in orch.plan.nodes] == ["plant", "controller", "recorder"]
    assert orch.foxglove is not None and orch.foxglove.published > 0  # --foxglove served the live topics
    log = (orch.out_dir / "recorder.log").read_text()
    assert "finished" in log and "0 dropped" in log


def test_report_on_the_runs_mcap_reproduces_its_summary_exactly(recorded_run) -> None:  # type: ignore[no-untyped-def]
    import json

    orch, summary = recorded_run
    written = json.loads((orch.out_dir / "summary.json").read_text())
    rep = build_report(summary.artifacts["mcap"], theory=False)  # default --out: the run's report/
    again = rep.summary.to_json()
    assert again.keys() == written.keys()
    for k in written:
        assert again[k] == written[k], k
    assert written["verdict"] == summary.verdict and written["messages"]["sensors/wheels"]["sent"] > 0


def test_message_counts_in_the_recording_equal_the_summarys(recorded_run) -> None:  # type: ignore[no-untyped-def]
    """Streams the run's collector consumes: received = recorded messages published in the window
    (after the publisher's start snapshot), counted with mcap's own reader."""
    orch, summary = recorded_run
    assert summary.artifacts["report"] is not None, summary.reasons  # the summary was built from the recording
    path = Path(summary.artifacts["mcap"])
    raw = _raw_counts(path)
    data = RunData.of(open_recording(path))
    starts = {m.node: m for m in data.of_type(NodeStats) if m.start}
    checked = 0
    for stream, counts in summary.messages.items():
        if counts.consumer != "orchestrator" or stream.startswith("stats/") or stream == "events":
            continue
        pub = orch.plan.publisher_of(stream)
        assert pub is not None
        boundary = starts[pub].last_seq.get(stream, -1)
        in_window = [s for s, _ in raw[f"hil/{orch.rig}/{stream}"] if s > boundary]
        assert counts.received == len(in_window), stream
        assert counts.rejected == 0
        checked += 1
    assert checked == 3  # plant/truth, plant/applied, controller/telemetry
    total = sum(len(v) for v in raw.values())
    assert total == sum(open_recording(path).per_topic.values())


def _run_in_background(orch):  # type: ignore[no-untyped-def]
    """Start ``orch.run()`` on a thread; the returned function waits for it (bounded) and gives its summary."""
    result: dict[str, object] = {}
    t = threading.Thread(target=lambda: result.setdefault("summary", orch.run()), daemon=True)
    t.start()

    def ended():  # type: ignore[no-untyped-def]
        t.join(RUN_TIMEOUT_S)
        assert not t.is_alive(), "the run did not end"
        return result["summary"]

    return ended


def test_sigkill_of_the_recorder_fails_the_run_and_recover_keeps_every_flushed_message(tmp_path: Path) -> None:
    orch = _orchestrator(tmp_path, 30.0)
    ended = _run_in_background(orch)

    def flushed() -> int:
        col = orch.collector
        if col is None or Role.RECORDER not in orch.procs:
            return 0
        marks = [r.msg.counters.get("recorder_flushed", 0) for r in list(col.items)
                 if isinstance(r.msg, NodeStats) and r.msg.node == Role.RECORDER]
        return max(marks, default=0)

    mark = wait_for(lambda: flushed() if flushed() > 1500 else 0, RUN_TIMEOUT_S, "the recorder to report flushes")
    os.kill(orch.procs[Role.RECORDER].pid, signal.SIGKILL)
    summary = ended()
    assert summary.verdict == "fail"  # type: ignore[attr-defined]
    reasons = " | ".join(summary.reasons)  # type: ignore[attr-defined]
    assert "node recorder" in reasons and "SIGKILL" in reasons, reasons
    path = orch.out_dir / "run.mcap"
    assert summary.artifacts["mcap"] == str(path.resolve())  # type: ignore[attr-defined]
    with pytest.raises(Exception, match="truncated"):
        open_recording(path)
    rep = recover(path, tmp_path / "recovered.mcap")
    assert not rep.complete
    assert rep.total_messages >= mark, (rep.total_messages, mark)  # everything up to the last flush it reported
    back = open_recording(tmp_path / "recovered.mcap")
    assert back.per_stream["sensors/wheels"] > 0 and sum(back.per_topic.values()) == rep.total_messages


def test_sigterm_of_the_recorder_fails_the_run_naming_it_with_the_collectors_summary(tmp_path: Path) -> None:
    """A recorder stopped cleanly mid-run (exit 0, a valid file without run_end): the summary names the
    recorder and comes from the collector (the file's knew neither the run's end nor its failures)."""
    orch = _orchestrator(tmp_path, 30.0)
    ended = _run_in_background(orch)
    wait_for(lambda: orch.t_start_ns is not None and Role.RECORDER in orch.procs, RUN_TIMEOUT_S, "the run to start")
    os.kill(orch.procs[Role.RECORDER].pid, signal.SIGTERM)
    summary = ended()
    assert summary.verdict == "fail"  # type: ignore[attr-defined]
    reasons = " | ".join(summary.reasons)  # type: ignore[attr-defined]
    assert "node recorder" in reasons and "did not record the run's end" in reasons, reasons
    assert set(summary.processes) == {"plant", "controller", "recorder"}, summary.processes  # type: ignore[attr-defined]
    assert summary.processes["recorder"].exit_code == 0  # type: ignore[attr-defined]
    path = orch.out_dir / "run.mcap"
    assert summary.artifacts["mcap"] == str(path.resolve())  # type: ignore[attr-defined]
    assert open_recording(path).per_stream["sensors/wheels"] > 0  # what it recorded up to the stop is kept


def test_a_recorder_hung_mid_run_fails_the_run_and_the_summary_comes_from_the_collector(tmp_path: Path) -> None:
    """SIGSTOP of the recorder until supervision fails it, then SIGCONT: it finishes a valid file that missed
    what the other nodes sent meanwhile (their stopping events, final stats, the zero torque): not the summary's."""
    orch = _orchestrator(tmp_path, 30.0)
    ended = _run_in_background(orch)
    wait_for(lambda: orch.t_start_ns is not None and Role.RECORDER in orch.procs, RUN_TIMEOUT_S, "the run to start")
    pid = orch.procs[Role.RECORDER].pid
    os.kill(pid, signal.SIGSTOP)
    try:
        wait_for(lambda: orch.failures, RUN_TIMEOUT_S, "supervision to fail the hung recorder")
    finally:
        os.kill(pid, signal.SIGCONT)
    summary = ended()
    reasons = " | ".join(summary.reasons)  # type: ignore[attr-defined]
    assert summary.verdict == "fail" and "node recorder hung" in reasons, reasons  # type: ignore[attr-defined]
    assert "may miss what was sent while the recorder failed" in reasons, reasons
    assert summary.safe_stop.final_tau_applied_nm == [0.0, 0.0], summary.safe_stop  # type: ignore[attr-defined]
    assert summary.artifacts["mcap"] == str((orch.out_dir / "run.mcap").resolve())  # type: ignore[attr-defined]


def test_an_unwritable_recording_fails_the_run_loudly(tmp_path: Path) -> None:
    orch = _orchestrator(tmp_path, 2.0)
    (orch.out_dir / "run.mcap").mkdir(parents=True)  # the recorder cannot create its file
    summary = orch.run()
    assert summary.verdict == "fail"
    reasons = " | ".join(summary.reasons)
    assert "node recorder" in reasons and "run.mcap" in reasons, reasons
    assert summary.commands_applied == 0  # the run never started: the recorder was not ready


def test_replay_drives_a_zenoh_subscriber_in_recorded_order(recorded_run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from harness.run.processes import ManagedProcess, launcher_argv, stop_processes
    from harness.transport.zenoh_backend import ZenohArgs, ZenohTransport, on_free_port
    from harness.wire import decode
    from harness.wire.messages import WheelSensors

    _, summary = recorded_run
    path = summary.artifacts["mcap"]
    rig = unique_rig("rp")
    got: list[tuple[bytes, int]] = []
    tr, ep = on_free_port(lambda e: ZenohTransport(ZenohArgs(listen=[e], mode="peer")))
    with tr:
        tr.subscribe(f"hil/{rig}/sensors/wheels", lambda s: got.append((s.payload, s.t_recv_ns)))
        token = tr.declare_token(f"hil/{rig}/alive/probe")
        argv = launcher_argv("harness.cli", ["replay", str(path), "--rig", rig, "--speed", "4", "--wait-for", "probe",
                                             "--connect", ep])
        proc = ManagedProcess("replay", argv, tmp_path / "replay.log", cwd=REPO).start()
        try:
            wait_for(lambda: proc.exit_code() is not None, RUN_TIMEOUT_S, "replay to finish")
        finally:
            stop_processes([proc], 2.0)
        token.close()
    assert proc.exit_code() == 0, (tmp_path / "replay.log").read_text()
    recorded = [r.msg for r in open_recording(path).messages() if r.stream == "sensors/wheels"]
    msgs = [decode(WheelSensors, p) for p, _ in got]
    # CONTROL QoS drops under congestion (a clean-clone CI run on a slow phase of this machine lost 7 of 624
    # at --speed 4): most must arrive, and what arrives comes in the recorded order, never reordered
    assert len(msgs) >= 0.95 * len(recorded), (len(msgs), len(recorded))
    seqs = [m.seq for m in msgs]
    assert seqs == sorted(seqs) and set(seqs) <= {m.seq for m in recorded}
    assert all(a <= b for (_, a), (_, b) in zip(got, got[1:]))
