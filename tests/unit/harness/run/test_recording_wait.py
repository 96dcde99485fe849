"""harness.run.recording.finish_recording: a recorder still writing its file after the stop (a backlog
the real-time loop left it) is waited for while the file grows, and stopped once it no longer does."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

import harness.run.recording as recording


class FakeRecorder:
    """A recorder process: exits (code 0) when told to; ``stopped`` says whether it was signalled."""

    pid = 4242

    def __init__(self) -> None:
        self.code: int | None = None
        self.stopped = threading.Event()

    def exit_code(self) -> int | None:
        return self.code


@pytest.fixture
def recorder(monkeypatch: pytest.MonkeyPatch) -> FakeRecorder:
    proc = FakeRecorder()

    def stop(procs: list[FakeRecorder], grace_s: float, first_signal: object = None) -> None:
        for p in procs:
            p.stopped.set()
            p.code = 0

    monkeypatch.setattr(recording, "stop_processes", stop)
    monkeypatch.setattr(recording, "log_tail", lambda proc: "")
    return proc


def test_a_recorder_writing_its_backlog_is_waited_for_while_the_file_grows(tmp_path: Path, recorder: FakeRecorder,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / recording.RECORDING_FILE
    path.write_bytes(b"x")
    done = threading.Event()
    monkeypatch.setattr(recording, "GROWTH_WINDOW_S", 5.0)  # a test process starved a moment still sees growth

    def write_backlog() -> None:  # 30 writes 0.1 s apart, then exit: three times the usual wait of grace_s + 1 s
        for _ in range(30):
            if done.wait(0.1):
                return
            with path.open("ab") as f:
                f.write(b"chunk")
        recorder.code = 0

    said: list[str] = []
    t = threading.Thread(target=write_backlog)
    t.start()
    try:
        out = recording.finish_recording(recorder, tmp_path, grace_s=0.0, say=said.append, report=False)  # type: ignore[arg-type]
    finally:
        done.set()
        t.join()
    assert not recorder.stopped.is_set() and recorder.code == 0
    assert any("still writing" in m for m in said), said
    assert out.error is not None and "does not give a report" in out.error  # the fake file is no MCAP: said so


def test_a_recorder_whose_file_stopped_growing_is_stopped(tmp_path: Path, recorder: FakeRecorder) -> None:
    (tmp_path / recording.RECORDING_FILE).write_bytes(b"x")
    recording.finish_recording(recorder, tmp_path, grace_s=0.0, report=False)  # type: ignore[arg-type]
    assert recorder.stopped.is_set()


def test_a_recorder_that_never_reached_the_run_is_not_waited_for_while_its_file_grows(
        tmp_path: Path, recorder: FakeRecorder, monkeypatch: pytest.MonkeyPatch) -> None:
    """No catch-up for a recorder the run never saw ready: it writes only its own messages and never hears
    run_end, so it is stopped after the usual wait however its file grows."""
    path = tmp_path / recording.RECORDING_FILE
    path.write_bytes(b"x")
    done = threading.Event()
    monkeypatch.setattr(recording, "GROWTH_WINDOW_S", 5.0)

    def keep_writing() -> None:
        while not done.wait(0.05) and not recorder.stopped.is_set():
            with path.open("ab") as f:
                f.write(b"own stats")

    said: list[str] = []
    t = threading.Thread(target=keep_writing)
    t.start()
    try:
        recording.finish_recording(recorder, tmp_path, grace_s=0.0, say=said.append, report=False,  # type: ignore[arg-type]
                                   catch_up_s=0.0)
    finally:
        done.set()
        t.join()
    assert recorder.stopped.is_set()  # stopped, not waited for
    assert any("SIGINT" in m for m in said) and not any("still writing" in m for m in said), said
