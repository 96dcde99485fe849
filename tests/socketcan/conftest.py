"""The ``vcan_results`` and ``vcan_nodes`` fixtures: the SocketCAN checks (the CAN fronts) and the node
run (the bridge and the emulator's CAN front, real node classes), run natively where vcan0 exists,
in one qemu guest otherwise.

``TARC_VCAN=auto`` (default) runs natively when this kernel has AF_CAN and a ``vcan0`` interface,
in the guest of ``vcan_guest.py`` otherwise; ``native`` or ``guest`` force one. The tests are
skipped — with the reason — only where neither is possible (no vcan0, and no qemu / busybox-static
/ kernel package). A guest that boots but gives no result fails the tests, it does not skip them.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from can_bridge.bus import socketcan_support
from tests.socketcan.vcan_guest import GuestError, GuestUnavailable, run_in_guest, stop_running_guests

ROOT = Path(__file__).resolve().parents[2]
CHECKS = [sys.executable, "-m", "tests.socketcan.vcan_checks", "socketcan:vcan0"]
NODES = [sys.executable, "-m", "tests.socketcan.vcan_nodes", "socketcan:vcan0"]
GUEST_TIMEOUT_S = 840.0
RESULT_WAIT_S = 870.0
"""The fixture waits this long for the background programs: under the 900 s timeout of the first test
that asks (test_vcan.py), so a guest that never answers fails with this fixture's message."""
_RUNS: list[str] = []


def _parse(stdout: str, stderr: str, where: str, prefix: str = "VCAN-CHECKS") -> dict[str, Any]:
    for line in stdout.splitlines():
        if line.startswith(prefix + " "):
            return json.loads(line[len(prefix) + 1:])
    pytest.fail(f"the SocketCAN run ({where}) printed no {prefix} result\nstdout:\n{stdout[-2000:]}\n"
                f"stderr:\n{stderr[-3000:]}")


@dataclass
class _Outcome:
    """What running both programs gave: (where, rc, stdout, stderr, wall) or a skip / failure reason."""

    where: str = ""
    rc: int = 0
    out: str = ""
    err: str = ""
    wall_s: float = 0.0
    skip: str | None = None
    fail: str | None = None


def _run_programs() -> _Outcome:
    """Both SocketCAN programs, one after the other (one guest boot): natively or in the qemu guest."""
    mode = os.environ.get("TARC_VCAN", "auto")
    if mode not in ("auto", "native", "guest"):
        return _Outcome(fail=f"TARC_VCAN={mode!r}: must be auto, native or guest")
    native, reason = socketcan_support("vcan0")
    env = {"PYTHONPATH": str(ROOT)}
    t0 = time.monotonic()
    if native and mode != "guest":
        out = err = ""
        rc = 0
        for cmd in (CHECKS, NODES):
            done = subprocess.run(cmd, cwd=ROOT, env={**os.environ, **env}, capture_output=True, text=True,
                                  timeout=GUEST_TIMEOUT_S, check=False)
            out, err, rc = out + done.stdout, err + done.stderr, rc or done.returncode
        return _Outcome("natively", rc, out, err, time.monotonic() - t0)
    if mode == "native":
        return _Outcome(skip=f"TARC_VCAN=native but no SocketCAN here: {reason}")
    try:
        result = run_in_guest(f"{shlex.join(CHECKS)}; rc=$?; {shlex.join(NODES)} || exit $?; exit $rc", cwd=ROOT,
                              env=env, timeout_s=GUEST_TIMEOUT_S)
    except GuestUnavailable as exc:
        return _Outcome(skip=f"no vcan0 on this kernel ({reason}) and no qemu guest: {exc}")
    except GuestError as exc:
        return _Outcome(fail=f"the qemu guest gave no result: {exc}")
    return _Outcome("in the qemu guest", result.returncode, result.stdout, result.stderr, time.monotonic() - t0)


class _Background:
    """The programs started in a thread while the unit tests run (``start_soon``), so the guest (one
    core for about two minutes under TCG) boots beside them rather than alone; the process tests,
    which are sensitive to load, run before (``testpaths``)."""

    def __init__(self) -> None:
        self.outcome: _Outcome | None = None
        self.thread = threading.Thread(target=self._run, name="vcan-programs", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.outcome = _run_programs()
        except Exception as exc:  # noqa: BLE001 - reported by the fixture as a failure
            self.outcome = _Outcome(fail=f"running the SocketCAN programs raised {exc!r}")

    def result(self) -> _Outcome:
        self.thread.join(RESULT_WAIT_S)
        return self.outcome or _Outcome(fail=f"the SocketCAN programs gave no result within {RESULT_WAIT_S} s")


_BACKGROUND: list[_Background] = []
_WANTED: list[bool] = []


def pytest_collection_finish(session) -> None:  # type: ignore[no-untyped-def]
    """After deselection (-k, -m): start the programs only if a selected test needs them."""
    if any("vcan_outputs" in getattr(item, "fixturenames", ()) for item in session.items):
        _WANTED.append(True)


def pytest_sessionfinish(session, exitstatus) -> None:  # type: ignore[no-untyped-def]
    """A session that ends before the fixture read the result (-x, Ctrl-C) leaves no guest running."""
    stop_running_guests()


def start_soon() -> None:
    """Start the programs now if the session runs a test that needs them (idempotent)."""
    if _WANTED and not _BACKGROUND:
        _BACKGROUND.append(_Background())


@pytest.fixture(scope="session")
def vcan_outputs() -> tuple[str, str, str]:
    """(where, stdout, stderr) of both SocketCAN programs (started beside the unit tests, or now)."""
    res = (_BACKGROUND[0] if _BACKGROUND else _Background()).result()
    if res.skip is not None:
        pytest.skip(res.skip)
    if res.fail is not None:
        pytest.fail(res.fail)
    if res.rc != 0:
        pytest.fail(f"the SocketCAN programs ({res.where}) exited {res.rc}\nstdout:\n{res.out[-2000:]}\n"
                    f"stderr:\n{res.err[-3000:]}")
    _RUNS.append(f"socketcan checks and node run ran {res.where}: {res.wall_s:.1f} s wall (boot + both)")
    return res.where, res.out, res.err


@pytest.fixture(scope="session")
def vcan_results(vcan_outputs: tuple[str, str, str]) -> dict[str, Any]:
    where, out, err = vcan_outputs
    results = _parse(out, err, where)
    results["_runner"] = {"where": where}
    return results


@pytest.fixture(scope="session")
def vcan_nodes(vcan_outputs: tuple[str, str, str]) -> dict[str, Any]:
    where, out, err = vcan_outputs
    results = _parse(out, err, where, "VCAN-NODES")
    results["_runner"] = {"where": where}
    run = results.get("run", {})
    _RUNS.append(f"vcan node run {where}: a lockstep HIL run of 3 s over vcan0 took {run.get('wall_s', float('nan')):.1f} s "
                 f"wall ({run.get('messages')} messages, verdict {run.get('verdict')}); node program "
                 f"{results.get('wall_s', float('nan')):.1f} s wall")
    return results


def pytest_terminal_summary(terminalreporter) -> None:  # type: ignore[no-untyped-def]
    for line in _RUNS:
        terminalreporter.write_line(line)
