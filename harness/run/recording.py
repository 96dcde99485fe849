"""The end of a recorded run: let the recorder finish DIR/run.mcap, then build the report from it.

The recorder stops by itself shortly after it recorded the orchestrator's ``run_end`` event
(``harness.nodes.recorder``); ``finish_recording`` waits for that (``grace_s`` + 1 s — longer while
the file still grows: a recorder the real-time loop starved writes its backlog after the stop, up
to ``CATCH_UP_MAX_S``), then SIGINT, SIGTERM, SIGKILL (``stop_processes``). A recorder that did
not exit with code 0, or a file that does not read back, is an error naming the recorder, its
exit code and the file, and so is a file without the orchestrator's ``run_end`` (a recorder that
stopped cleanly before the run ended, e.g. on SIGTERM: the file's summary would know neither the
run's end nor its failures): the run fails loudly with it (the summary then comes from the
orchestrator's collector). Otherwise the summary and the report are built from the file
(``harness.report.build.build_report``), the same code as ``tarc-hil report``.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from controller.errors import TarcHilError
from harness.evaluate.summary import RunSummary
from harness.run.processes import ManagedProcess, log_tail, stop_processes

RECORDING_FILE = "run.mcap"

CATCH_UP_MAX_S = 120.0
"""How long past the usual wait a recorder still writing its file (it grew within the last
``GROWTH_WINDOW_S``) is left to finish before it is stopped."""
GROWTH_WINDOW_S = 1.0
"""A file that grew within this long is still being written (the recorder flushes every 0.5 s)."""


@dataclass(frozen=True)
class RecordingOutcome:
    """mcap: the file (None if it was never created); summary: built from it (None on error);
    error: why the recording failed (None: it did not); report: DIR/report/report.html or None."""

    mcap: str | None
    summary: RunSummary | None
    error: str | None
    report: str | None = None


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return -1


def desired_path_of(scenario: Any) -> list[tuple[float, float, float]] | None:
    from harness.record.foxglove import desired_path

    return desired_path(scenario)


def finish_recording(proc: ManagedProcess, out_dir: Path, grace_s: float,
                     say: Callable[[str], None] = lambda _m: None, theory: bool = True,
                     report: bool = True, catch_up_s: float = CATCH_UP_MAX_S) -> RecordingOutcome:
    """Wait for the recorder to finish the file, check it, build summary and report (module docstring).

    report False: the summary only, from the file all the same (no plots, no HTML; ``tarc-hil report
    DIR/run.mcap`` builds them later, with the same summary). ``catch_up_s``: how long past the usual
    wait a file still growing is waited for (0 for a recorder that never reached the run: it has no
    backlog of the run to write and never hears run_end)."""
    path = out_dir / RECORDING_FILE
    now = time.monotonic()
    deadline, cap = now + grace_s + 1.0, now + grace_s + 1.0 + max(0.0, catch_up_s)
    size, told = _size(path), False
    while proc.exit_code() is None and time.monotonic() < deadline:
        time.sleep(0.02)
        grown = _size(path)
        if grown != size:  # still writing (a backlog after the stop): wait on while it grows, to the cap
            size = grown
            now = time.monotonic()
            if now + GROWTH_WINDOW_S > deadline and not told and cap > deadline:
                say(f"recorder (pid {proc.pid}) still writing {path} (a backlog after the stop): waiting while it grows")
                told = True
            deadline = min(cap, max(deadline, now + GROWTH_WINDOW_S))
    if proc.exit_code() is None:
        say(f"recorder (pid {proc.pid}) did not stop after run_end: SIGINT")
        stop_processes([proc], grace_s, first_signal=signal.SIGINT)
    code = proc.exit_code()
    mcap = str(path.resolve()) if path.exists() else None
    if code != 0:
        how = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
        return RecordingOutcome(mcap, None, f"recorder (pid {proc.pid}) failed ({how}): the recording {path} is "
                                            f"incomplete{log_tail(proc)}"
                                            + (f"; `tarc-hil recover {path}` salvages what it holds" if mcap else ""))
    from harness.record import open_recording
    from harness.report.build import RECORDER_RECORD, build_report, summary_from_recording

    try:
        rec = open_recording(path)
        ended = rec.metadata.get(RECORDER_RECORD, {})
        if ended.get("run_end_recorded") != "true":  # a clean exit before the run ended (SIGTERM, …): the
            # file's summary would know neither the run's end nor its failures; the collector's does
            return RecordingOutcome(mcap, None, f"recorder (pid {proc.pid}) did not record the run's end (it "
                                                f"stopped: {ended.get('stop_cause') or 'cause unknown'}): the "
                                                f"recording {path} holds no run_end event")
        if not report:
            summary = summary_from_recording(rec, {"mcap": mcap, "report": None})
            say(f"recording {path}; no report (--no-report: `tarc-hil report {path}` builds it)")
            return RecordingOutcome(mcap, summary, None)
        built = build_report(path, out_dir / "report", theory=theory, recording=rec)
    except TarcHilError as exc:
        return RecordingOutcome(mcap, None, f"the recording {path} does not give a report: {exc}")
    say(f"recording {path}; report {built.html_path}")
    return RecordingOutcome(mcap, built.summary, None, str(built.html_path))
