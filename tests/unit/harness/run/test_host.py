"""harness.run.host: the CPU time of the machine's tasks read from /proc (schedstat; SCHED_IDLE tasks
left out), and the busy share between two readings."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from harness.run.host import SCHED_IDLE, CpuTimes, busy_fraction, cpu_times

S = 1_000_000_000


def stat_line(tid: int, start_ticks: int, policy: int = 0, comm: str = "py thon") -> str:
    fields = ["S"] + ["0"] * 49  # fields 3 … 52 of proc(5)
    fields[19] = str(start_ticks)  # field 22: starttime
    fields[38] = str(policy)  # field 41: policy
    return f"{tid} ({comm}) " + " ".join(fields) + "\n"


def fake_proc(root: Path, tasks: dict[tuple[int, int], tuple[str, str]], cpu_line: str = "cpu  1 2 3 4 5 60 40 0\n") -> Path:
    for (pid, tid), (stat, schedstat) in tasks.items():
        d = root / str(pid) / "task" / str(tid)
        d.mkdir(parents=True, exist_ok=True)
        (d / "stat").write_text(stat)
        (d / "schedstat").write_text(schedstat)
    (root / "self").mkdir(parents=True, exist_ok=True)  # not a pid: skipped
    (root / "stat").write_text(cpu_line)
    return root


def test_cpu_times_read_every_thread_but_the_idle_class_and_skip_what_does_not_parse(tmp_path: Path) -> None:
    proc = fake_proc(tmp_path, {(10, 10): (stat_line(10, 7), "5000 7 3\n"), (10, 11): (stat_line(11, 8), "2500 1 1\n"),
                                (20, 20): (stat_line(20, 9, comm="a) b"), "900 0 0\n"),
                                (21, 21): (stat_line(21, 9, policy=SCHED_IDLE), "777 0 0\n"),  # the theory job's kind
                                (30, 30): (stat_line(30, 9), "garbage\n"), (40, 40): ("40 (x) S\n", "100 0 0\n")})
    (tmp_path / "50").mkdir()  # a process that ended between the listing and the read: no task directory
    t0 = time.monotonic_ns()
    got = cpu_times(proc)
    assert got is not None and t0 <= got.t_ns <= time.monotonic_ns() and got.cpus == (os.cpu_count() or 1)
    assert dict(got.runtime_ns) == {(10, 7): 5000, (11, 8): 2500, (20, 9): 900}
    assert got.irq_s == pytest.approx(100 / os.sysconf("SC_CLK_TCK"))  # irq 60 + softirq 40 ticks
    assert cpu_times(tmp_path / "missing") is None
    assert cpu_times(fake_proc(tmp_path / "empty", {})) is None
    # a kernel that counts nothing in schedstat ("0 0 0"): no reading rather than an idle machine
    assert cpu_times(fake_proc(tmp_path / "zeros", {(1, 1): (stat_line(1, 1), "0 0 0\n")})) is None


def reading(runtime: dict[tuple[int, int], int], t_s: float, irq_s: float = 0.0, boot_ticks: int = 1000) -> CpuTimes:
    return CpuTimes(runtime_ns=runtime, irq_s=irq_s, t_ns=int(t_s * S), boot_ticks=boot_ticks, cpus=2)


def test_busy_fraction_is_the_cpu_time_the_tasks_and_interrupts_gained_over_wall_time_times_cpus() -> None:
    a = reading({(1, 5): 1 * S, (2, 5): 2 * S, (3, 5): 5 * S}, 10.0, irq_s=3.0)
    # over 2 s of 2 CPUs: task 1 ran 0.5 s, task 2 0.25 s, task 3 ended (missed), task 4 started after
    # the first reading (start tick 1200) and ran 0.125 s, task 5 was there before it (tick 900: one the
    # first reading could not read) and is not counted whole; interrupts 0.125 s
    b = reading({(1, 5): 1 * S + S // 2, (2, 5): 2 * S + S // 4, (4, 1200): S // 8, (5, 900): 9 * S}, 12.0, irq_s=3.125)
    assert busy_fraction(a, b) == pytest.approx(0.25)
    assert busy_fraction(a, reading({(1, 5): 9 * S}, 12.0)) == 1.0  # clamped
    # a thread id used again by a task started later is a new task, not a counter that went back
    assert busy_fraction(a, reading({(1, 1500): S // 2}, 12.0)) == pytest.approx(0.125)
    assert busy_fraction(None, a) is None and busy_fraction(a, None) is None
    assert busy_fraction(a, reading({(1, 5): 2 * S}, 10.0)) is None  # no time passed


def test_this_threads_cpu_time_is_what_the_scheduler_counts_for_it() -> None:
    """The reading of this thread's own task grows by the CPU time the thread used meanwhile
    (time.thread_time_ns, the same count; schedstat's is brought up to date at the scheduler's
    events, so each reading of a running thread lags by up to a tick: 25 ms allowed). The suite's
    background workers run at SCHED_IDLE, which a reading leaves out: the thread leaves it meanwhile."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    if policy == SCHED_IDLE:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pytest.skip("at SCHED_IDLE, and not allowed to leave it")
    try:
        tid = threading.get_native_id()
        a = cpu_times()
        if a is None:
            pytest.skip("no /proc/<pid>/task/<tid>/schedstat here")
        c0 = time.thread_time_ns()
        while time.thread_time_ns() - c0 < 100_000_000:  # 0.1 s of this thread's CPU time
            sum(i * i for i in range(10_000))
        b = cpu_times()
        used = time.thread_time_ns() - c0
        if policy == SCHED_IDLE:
            os.sched_setscheduler(0, policy, param)
            idle = cpu_times()
            assert idle is not None and not [k for k in idle.runtime_ns if k[0] == tid]  # left out at SCHED_IDLE
    finally:
        if os.sched_getscheduler(0) != policy:
            os.sched_setscheduler(0, policy, param)
    assert b is not None
    mine = [k for k in b.runtime_ns if k[0] == tid]
    assert len(mine) == 1 and mine[0] in a.runtime_ns
    gained = b.runtime_ns[mine[0]] - a.runtime_ns[mine[0]]
    assert used - 25_000_000 <= gained <= used + 200_000_000  # + the second scan's own CPU
    assert busy_fraction(a, b) is not None
