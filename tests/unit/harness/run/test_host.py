"""harness.run.host: every task's CPU time read from /proc/<pid>/task/<tid>/schedstat, and the busy share
between two readings."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from harness.run.host import CpuTimes, busy_fraction, cpu_times


def fake_proc(root: Path, tasks: dict[tuple[int, int], str]) -> Path:
    for (pid, tid), text in tasks.items():
        d = root / str(pid) / "task" / str(tid)
        d.mkdir(parents=True, exist_ok=True)
        (d / "schedstat").write_text(text)
    (root / "self").mkdir(parents=True, exist_ok=True)  # not a pid: skipped
    (root / "stat").write_text("cpu  1 2 3\n")
    return root


def test_cpu_times_read_every_thread_of_every_process_and_skip_what_does_not_parse(tmp_path: Path) -> None:
    proc = fake_proc(tmp_path, {(10, 10): "5000 7 3\n", (10, 11): "2500 1 1\n", (20, 20): "900 0 0\n",
                                (30, 30): "garbage\n", (40, 40): ""})
    (tmp_path / "50").mkdir()  # a process that ended between the listing and the read: no task directory
    t0 = time.monotonic_ns()
    got = cpu_times(proc)
    assert got is not None and t0 <= got.t_ns <= time.monotonic_ns() and got.cpus == (os.cpu_count() or 1)
    assert dict(got.runtime_ns) == {10: 5000, 11: 2500, 20: 900}
    assert cpu_times(tmp_path / "missing") is None
    assert cpu_times(fake_proc(tmp_path / "empty", {})) is None


def test_busy_fraction_is_the_cpu_time_the_tasks_gained_over_wall_time_times_cpus() -> None:
    s = 1_000_000_000
    a = CpuTimes(runtime_ns={1: 1 * s, 2: 2 * s, 3: 5 * s}, t_ns=10 * s, cpus=2)
    # over 2 s of 2 CPUs: task 1 ran 0.5 s, task 2 0.25 s, task 3 ended (missed), task 4 started and ran 0.25 s
    b = CpuTimes(runtime_ns={1: 1 * s + s // 2, 2: 2 * s + s // 4, 4: s // 4}, t_ns=12 * s, cpus=2)
    assert busy_fraction(a, b) == pytest.approx(0.25)
    assert busy_fraction(a, CpuTimes(runtime_ns={1: 9 * s}, t_ns=12 * s, cpus=2)) == 1.0  # clamped
    assert busy_fraction(a, CpuTimes(runtime_ns={1: 0}, t_ns=12 * s, cpus=2)) == 0.0  # a reused id counts nothing back
    assert busy_fraction(None, a) is None and busy_fraction(a, None) is None
    assert busy_fraction(a, CpuTimes(runtime_ns={1: 2 * s}, t_ns=10 * s, cpus=2)) is None  # no time passed


def test_a_busy_thread_shows_in_the_machine_busy_share() -> None:
    """One thread spun for 0.3 s of a 0.3 s window: at least about 1/CPUs of the machine was busy."""
    a = cpu_times()
    if a is None:
        pytest.skip("no /proc/<pid>/task/<tid>/schedstat here")
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        pass
    f = busy_fraction(a, cpu_times())
    assert f is not None and 0.8 / a.cpus <= f <= 1.0, (f, a.cpus)
