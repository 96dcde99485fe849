"""The process tests' shared default run: one ``tarc-hil run`` of the default scenario (6 s, over CAN,
with a candump log and the report), read by every test that only reads what a healthy default run
leaves behind (its exit code, summary, logs, recording, report and CAN log). The serial tests run on
one worker (tests/conftest.py), so the session holds one such run."""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import pytest

from tests.process.test_run import Orch, run_processes


@dataclass(frozen=True)
class DefaultRun:
    """The finished run: the orchestrator's exit code, its candump log and the processes of the run
    still alive just after the orchestrator exited (none expected; they are killed then)."""

    orch: Orch
    code: int
    can_log: Path
    left_alive: list[int]


@pytest.fixture(scope="session")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DefaultRun]:
    tmp = tmp_path_factory.mktemp("default-run")
    log = tmp / "frames" / "can.log"
    o = Orch(tmp, "--can-log", str(log), duration_s=6.0, report=True)
    try:
        code = o.finish()
        left_alive = run_processes(str(o.out))
        for pid in left_alive:
            os.kill(pid, signal.SIGKILL)
        yield DefaultRun(o, code, log, left_alive)
    finally:
        o.kill()
        for pid in run_processes(str(o.out)):  # never leave anything behind, even on failure
            os.kill(pid, signal.SIGKILL)
