"""harness.run.host: the machine's idle time read from /proc/stat, and the busy share between two readings."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from harness.run.host import CpuTimes, busy_fraction, cpu_times

# user nice system idle iowait irq softirq steal guest guest_nice (clock ticks), then two CPUs
STAT = ("cpu  100 5 40 800 20 3 2 30 7 0\ncpu0 50 2 20 400 10 1 1 15 3 0\ncpu1 50 3 20 400 10 2 1 15 4 0\n"
        "intr 12345\nctxt 99\n")


def test_cpu_times_read_idle_and_iowait_as_the_idle_time_of_every_cpu(tmp_path: Path) -> None:
    p = tmp_path / "stat"
    p.write_text(STAT)
    t0 = time.monotonic_ns()
    got = cpu_times(p)
    assert got is not None and got.cpus == 2 and t0 <= got.t_ns <= time.monotonic_ns()
    assert got.idle_s == pytest.approx((800 + 20) / os.sysconf("SC_CLK_TCK"))


@pytest.mark.parametrize("text", ["", "intr 1 2 3\n", "cpu  1 2\n", "cpu  a b c d e f\n", "cpu  1 2 3 4 5 6\nintr 1\n"])
def test_cpu_times_of_a_file_that_does_not_parse_is_none(tmp_path: Path, text: str) -> None:
    p = tmp_path / "stat"
    p.write_text(text)
    assert cpu_times(p) is None  # the last: no cpuN line says how many CPUs
    assert cpu_times(tmp_path / "missing") is None


def test_busy_fraction_is_what_the_idle_time_leaves_of_the_wall_time_of_every_cpu() -> None:
    s = 1_000_000_000
    a = CpuTimes(idle_s=10.0, t_ns=5 * s, cpus=2)
    assert busy_fraction(a, CpuTimes(idle_s=13.0, t_ns=7 * s, cpus=2)) == pytest.approx(0.25)  # 3 of 4 CPU-s idle
    assert busy_fraction(a, CpuTimes(idle_s=14.0, t_ns=7 * s, cpus=2)) == 0.0
    assert busy_fraction(a, CpuTimes(idle_s=10.0, t_ns=7 * s, cpus=2)) == 1.0
    assert busy_fraction(a, CpuTimes(idle_s=14.5, t_ns=7 * s, cpus=2)) == 0.0  # tick rounding: clamped
    assert busy_fraction(None, a) is None and busy_fraction(a, None) is None
    assert busy_fraction(a, CpuTimes(idle_s=11.0, t_ns=5 * s, cpus=2)) is None  # no time passed
    assert busy_fraction(a, CpuTimes(idle_s=11.0, t_ns=7 * s, cpus=3)) is None  # a CPU came online


def test_a_busy_process_shows_in_the_machine_busy_share() -> None:
    """One CPU spun for 0.5 s of a 0.5 s window: at least about 1/CPUs of the machine was busy."""
    a = cpu_times()
    if a is None:
        pytest.skip("no /proc/stat here")
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        pass
    f = busy_fraction(a, cpu_times())
    assert f is not None and 0.8 / a.cpus <= f <= 1.0, (f, a.cpus)
