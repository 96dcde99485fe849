"""harness.run.host: the CPUs' idle time read from cpuidle's residencies, the background processes'
CPU time from /proc, and the busy share between two readings."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from harness.run.host import CpuTimes, busy_fraction, cpu_times

S = 1_000_000_000


def fake_cpu_sys(root: Path, residencies_us: dict[int, list[int]]) -> Path:
    for cpu, times in residencies_us.items():
        for k, t in enumerate(times):
            d = root / f"cpu{cpu}" / "cpuidle" / f"state{k}"
            d.mkdir(parents=True)
            (d / "time").write_text(f"{t}\n")
            (d / "name").write_text("POLL\n")
    (root / "cpufreq").mkdir(parents=True, exist_ok=True)  # not a CPU: skipped
    return root


def fake_proc(root: Path, tasks: dict[tuple[int, int], str]) -> Path:
    for (pid, tid), text in tasks.items():
        d = root / str(pid) / "task" / str(tid)
        d.mkdir(parents=True, exist_ok=True)
        (d / "schedstat").write_text(text)
    return root


def test_cpu_times_sum_every_idle_state_of_every_cpu_and_the_background_processes_threads(tmp_path: Path) -> None:
    cpu_sys = fake_cpu_sys(tmp_path / "cpu", {0: [1_000_000, 2_500_000], 1: [500_000, 0]})
    (tmp_path / "cpu" / "cpu2").mkdir()  # a CPU without cpuidle (offline): not counted
    proc = fake_proc(tmp_path / "proc", {(7, 7): "5000 1 1\n", (7, 8): "2500 0 0\n", (9, 9): "garbage\n"})
    t0 = time.monotonic_ns()
    got = cpu_times([7, 9, 11], cpu_sys=cpu_sys, proc=proc)  # 9 unreadable, 11 gone: missing
    assert got is not None and t0 <= got.t_ns <= time.monotonic_ns()
    assert got.cpus == 2 and got.idle_s == pytest.approx(4.0) and dict(got.background_ns) == {7: 7500}
    assert cpu_times(cpu_sys=tmp_path / "none") is None  # no cpuidle: not measured
    (tmp_path / "cpu" / "cpu0" / "cpuidle" / "state0" / "time").write_text("x\n")
    assert cpu_times(cpu_sys=cpu_sys) is None


def reading(idle_s: float, t_s: float, background: dict[int, int] | None = None, cpus: int = 2) -> CpuTimes:
    return CpuTimes(idle_s=idle_s, background_ns=background or {}, t_ns=int(t_s * S), cpus=cpus)


def test_busy_fraction_is_what_idle_and_background_time_leave_of_wall_time_times_cpus() -> None:
    a = reading(10.0, 10.0, {5: 1 * S, 6: 3 * S})
    assert busy_fraction(a, reading(13.0, 12.0)) == pytest.approx(0.25)  # 3 of 4 CPU-s idle
    # the theory job (pid 5) ran 0.5 s at idle priority: the loop's for the taking; pid 6 ended meanwhile: busy
    assert busy_fraction(a, reading(12.0, 12.0, {5: 1 * S + S // 2})) == pytest.approx(0.375)
    assert busy_fraction(a, reading(10.0, 12.0)) == 1.0
    assert busy_fraction(a, reading(14.5, 12.0)) == 0.0  # clamped
    assert busy_fraction(None, a) is None and busy_fraction(a, None) is None
    assert busy_fraction(a, reading(11.0, 10.0)) is None  # no time passed
    assert busy_fraction(a, reading(11.0, 12.0, cpus=3)) is None  # a CPU came online


def test_a_spinning_thread_shows_in_the_machine_busy_share() -> None:
    """0.2 s of this thread's CPU time (its own clock, not the wall's) is at least that much busy time."""
    a = cpu_times()
    if a is None:
        pytest.skip("no cpuidle here")
    c0 = time.thread_time_ns()
    while time.thread_time_ns() - c0 < 200_000_000:
        sum(i * i for i in range(10_000))
    b = cpu_times()
    used_s = (time.thread_time_ns() - c0) / 1e9
    f = busy_fraction(a, b)
    assert b is not None and f is not None
    wall_cpu_s = (b.t_ns - a.t_ns) / 1e9 * b.cpus
    assert f * wall_cpu_s >= 0.9 * used_s, (f, used_s, wall_cpu_s)  # the idle stretch in progress may be missed
    assert os.cpu_count() is None or b.cpus <= os.cpu_count()  # type: ignore[operator]
