"""The two SocketCAN programs (``vcan_checks``: the CAN fronts; ``vcan_nodes``: the node run), run
natively where vcan0 exists, in one qemu guest otherwise, and their outcome handed over as a file.

The programs run in the process that sees every test's report (xdist's controller, or the only
pytest process), started once the load-sensitive serial tests are done (tests/conftest.py); the
``vcan_outputs`` fixture, in whichever worker runs a SocketCAN test, reads the outcome file.

``TARC_VCAN=auto`` (default) runs natively when this kernel has AF_CAN and a ``vcan0`` interface,
in the guest of ``vcan_guest.py`` otherwise; ``native`` or ``guest`` force one.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from can_bridge.bus import socketcan_support
from tests.socketcan.vcan_guest import GuestError, GuestUnavailable, run_in_guest

ROOT = Path(__file__).resolve().parents[2]
CHECKS = [sys.executable, "-m", "tests.socketcan.vcan_checks", "socketcan:vcan0"]
NODES = [sys.executable, "-m", "tests.socketcan.vcan_nodes", "socketcan:vcan0"]
GUEST_TIMEOUT_S = 840.0
WANTED_FILE = "vcan-wanted"
"""Written at collection by the process that will run the programs: a selected test needs them."""
STARTED_FILE = "vcan-started"
"""Written when the programs start."""
OUTCOME_FILE = "vcan-outcome.json"
LINES_FILE = "vcan-summary-lines.txt"
"""Lines for the terminal summary, appended by the fixtures (any process), printed by the reporter."""


@dataclass
class Outcome:
    """What running both programs gave: (where, rc, stdout, stderr, wall) or a skip / failure reason."""

    where: str = ""
    rc: int = 0
    out: str = ""
    err: str = ""
    wall_s: float = 0.0
    skip: str | None = None
    fail: str | None = None


def run_programs() -> Outcome:
    """Both SocketCAN programs, one after the other (one guest boot): natively or in the qemu guest."""
    mode = os.environ.get("TARC_VCAN", "auto")
    if mode not in ("auto", "native", "guest"):
        return Outcome(fail=f"TARC_VCAN={mode!r}: must be auto, native or guest")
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
        return Outcome("natively", rc, out, err, time.monotonic() - t0)
    if mode == "native":
        return Outcome(skip=f"TARC_VCAN=native but no SocketCAN here: {reason}")
    try:
        result = run_in_guest(f"{shlex.join(CHECKS)}; rc=$?; {shlex.join(NODES)} || exit $?; exit $rc", cwd=ROOT,
                              env=env, timeout_s=GUEST_TIMEOUT_S)
    except GuestUnavailable as exc:
        return Outcome(skip=f"no vcan0 on this kernel ({reason}) and no qemu guest: {exc}")
    except GuestError as exc:
        return Outcome(fail=f"the qemu guest gave no result: {exc}")
    return Outcome("in the qemu guest", result.returncode, result.stdout, result.stderr, time.monotonic() - t0)


def start_in_background(shared: Path) -> threading.Thread:
    """Run the programs in a daemon thread at normal scheduling; the outcome lands in ``OUTCOME_FILE``."""

    def _run() -> None:
        try:
            outcome = run_programs()
        except Exception as exc:  # noqa: BLE001 - reported by the fixture as a failure
            outcome = Outcome(fail=f"running the SocketCAN programs raised {exc!r}")
        write_outcome(shared, outcome)

    (shared / STARTED_FILE).touch()
    thread = threading.Thread(target=_run, name="vcan-programs", daemon=True)
    thread.start()
    return thread


def write_outcome(shared: Path, outcome: Outcome) -> None:
    """The outcome file, written at once (a reader never sees half a file)."""
    tmp = shared / (OUTCOME_FILE + ".tmp")
    tmp.write_text(json.dumps(dataclasses.asdict(outcome)))
    tmp.replace(shared / OUTCOME_FILE)


def wait_outcome(shared: Path, timeout_s: float) -> Outcome:
    """The outcome file's content, once it exists; a failure outcome after ``timeout_s``."""
    path = shared / OUTCOME_FILE
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            return Outcome(fail=f"the SocketCAN programs gave no result within {timeout_s} s (no {path})")
        time.sleep(0.5)
    return Outcome(**json.loads(path.read_text()))
