"""The process tests' fixtures: ``orchs`` (orchestrators a test starts, and every process of their runs,
killed at teardown) and the shared default run: one ``tarc-hil run`` of the default scenario (6 s, over CAN,
with a candump log and the report), read by every test that only reads what a healthy default run
leaves behind (its exit code, summary, logs, recording, report and CAN log). The serial tests run on
one worker (tests/conftest.py), so the session holds one such run."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import pytest

from tests.process.test_run import Orch


@dataclass(frozen=True)
class DefaultRun:
    """The finished run: the orchestrator's exit code, its candump log and the processes of the run
    still alive just after the orchestrator exited (none expected; they are killed then)."""

    orch: Orch
    code: int
    can_log: Path
    left_alive: list[int]


@pytest.fixture
def orchs() -> Iterator[list[Orch]]:
    started: list[Orch] = []
    yield started
    for o in started:
        o.kill_all()


@pytest.fixture(scope="session")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DefaultRun]:
    tmp = tmp_path_factory.mktemp("default-run")
    log = tmp / "frames" / "can.log"
    o = Orch(tmp, "--can-log", str(log), duration_s=6.0, report=True)
    try:
        code = o.finish()
        yield DefaultRun(o, code, log, o.kill_all())
    finally:
        o.kill_all()
