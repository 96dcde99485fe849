"""A sweep stopped by SIGINT or SIGTERM, through the real command line: the finished cells' rows are kept."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.process

CELLS = 40


@pytest.mark.parametrize("sig, jobs, group", [(signal.SIGINT, "2", False), (signal.SIGTERM, "1", False),
                                              (signal.SIGINT, "2", True)])
def test_a_signalled_sweep_writes_the_rows_it_has_and_exits_1(tmp_path: Path, sig: signal.Signals, jobs: str,
                                                              group: bool) -> None:
    """``group``: the signal goes to the whole process group, as a terminal's Ctrl-C does: the pool's
    workers (which ignore SIGINT) end their cells quietly and the sweep keeps its rows."""
    out = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "sweep", "--controller", "tdc", "--duration", "3",
                             "--h", "0.01:0.02:4", "--delay-ms", f"0:8:{CELLS // 4}", "--jobs", jobs, "--out", str(out)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=group)
    lines: queue.Queue[str] = queue.Queue()
    err: list[str] = []

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            err.append(line)
            lines.put(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        while True:  # the progress bar's first line: one cell done
            line = lines.get(timeout=120)
            if f"/{CELLS} cells" in line:
                break
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=10)
    text = "".join(err)
    assert proc.returncode == 1, text
    assert "Traceback" not in text and "interrupted after" in text, text
    doc = json.loads((out / "sweep.json").read_text())
    finished = doc["interrupted"]["finished"]
    assert doc["interrupted"]["cells"] == CELLS and 1 <= finished < CELLS == len(doc["rows"]) + CELLS - finished
    assert f"interrupted after {finished} of {CELLS} cells" in text
    assert not (out / "stability_map.png").exists()
