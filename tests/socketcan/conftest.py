"""The ``vcan_results`` and ``vcan_nodes`` fixtures: the SocketCAN checks (the CAN fronts) and the node
run (the bridge and the emulator's CAN front, real node classes), run natively where vcan0 exists,
in one qemu guest otherwise (``programs.py``; ``TARC_VCAN=auto|native|guest``).

The programs run in the process that sees every test's report, started once the serial tests that
judge a run's timing are done (tests/conftest.py), beside the remaining tests; these fixtures read
their outcome (in a single pytest process with nothing started yet, they run them themselves). The tests are skipped — with the reason — only where neither is possible (no vcan0,
and no qemu / busybox-static / kernel package). A guest that boots but gives no result fails the
tests, it does not skip them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import SHARED_ENV
from tests.socketcan.programs import (LINES_FILE, OUTCOME_FILE, STARTED_FILE, WANTED_FILE, Outcome, run_programs,
                                     wait_outcome)

RESULT_WAIT_S = 870.0
"""The fixture waits this long for the programs' outcome: under the 900 s timeout of the first test
that asks (test_vcan.py), so programs that never answer fail with this fixture's message."""


def _parse(stdout: str, stderr: str, where: str, prefix: str = "VCAN-CHECKS") -> dict[str, Any]:
    for line in stdout.splitlines():
        if line.startswith(prefix + " "):
            return json.loads(line[len(prefix) + 1:])
    pytest.fail(f"the SocketCAN run ({where}) printed no {prefix} result\nstdout:\n{stdout[-2000:]}\n"
                f"stderr:\n{stderr[-3000:]}")


def _shared_dir() -> Path | None:
    """The session's shared directory (tests/conftest.py), if this process has one."""
    shared = os.environ.get(SHARED_ENV)
    return Path(shared) if shared and Path(shared).is_dir() else None


def _shared() -> Path | None:
    """The shared directory where the reporting process announced it runs the programs."""
    shared = _shared_dir()
    return shared if shared is not None and (shared / WANTED_FILE).exists() else None


def _summary_line(line: str) -> None:
    shared = _shared_dir()
    if shared is not None:
        with open(shared / LINES_FILE, "a", encoding="utf-8") as f:
            f.write(line + "\n")


@pytest.fixture(scope="session")
def vcan_outputs(request: pytest.FixtureRequest) -> tuple[str, str, str]:
    """(where, stdout, stderr) of both SocketCAN programs (started by the reporting process, or now)."""
    shared = _shared()
    alone = not hasattr(request.config, "workerinput")  # no xdist: nobody else can start them while this waits
    if shared is None or (alone and not (shared / STARTED_FILE).exists() and not (shared / OUTCOME_FILE).exists()):
        if shared is not None:
            (shared / STARTED_FILE).touch()  # the reporting process then starts no second run
        res: Outcome = run_programs()
    else:
        res = wait_outcome(shared, RESULT_WAIT_S)
    if res.skip is not None:
        pytest.skip(res.skip)
    if res.fail is not None:
        pytest.fail(res.fail)
    if res.rc != 0:
        pytest.fail(f"the SocketCAN programs ({res.where}) exited {res.rc}\nstdout:\n{res.out[-2000:]}\n"
                    f"stderr:\n{res.err[-3000:]}")
    _summary_line(f"socketcan checks and node run ran {res.where}: {res.wall_s:.1f} s wall (boot + both)")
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
    _summary_line(f"vcan node run {where}: a lockstep HIL run of 3 s over vcan0 took {run.get('wall_s', float('nan')):.1f} s "
                 f"wall ({run.get('messages')} messages, verdict {run.get('verdict')}); node program "
                 f"{results.get('wall_s', float('nan')):.1f} s wall")
    return results
