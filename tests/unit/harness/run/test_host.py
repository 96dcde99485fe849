"""harness.run.host: the idle time of each online CPU (cpuidle's residencies, else /proc/stat), the
background processes' CPU time, and the busy share between two readings."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from harness.run.host import CpuTimes, busy_fraction, cpu_times

S = 1_000_000_000
TCK = os.sysconf("SC_CLK_TCK")


def fake_cpu_sys(root: Path, online: str, residencies_us: dict[int, list[int]]) -> Path:
    root.mkdir(parents=True)
    (root / "online").write_text(online + "\n")
    for cpu, times in residencies_us.items():
        (root / f"cpu{cpu}" / "cpuidle").mkdir(parents=True)
        for k, t in enumerate(times):
            d = root / f"cpu{cpu}" / "cpuidle" / f"state{k}"
            d.mkdir()
            (d / "time").write_text(f"{t}\n")
    return root


def fake_proc(root: Path, stats: dict[int, str], proc_stat: str = "") -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for pid, text in stats.items():
        (root / str(pid)).mkdir()
        (root / str(pid) / "stat").write_text(text)
    (root / "stat").write_text(proc_stat)
    return root


def stat_line(pid: int, utime: int, stime: int) -> str:
    fields = ["S"] + ["0"] * 49  # fields 3 … of proc(5)
    fields[11], fields[12] = str(utime), str(stime)  # fields 14, 15
    return f"{pid} (a) b) " + " ".join(fields) + "\n"


def test_cpu_times_sum_the_idle_states_of_each_online_cpu_and_the_background_processes(tmp_path: Path) -> None:
    # cpu2 is offline: its states stay (frozen counters, as intel_idle leaves them), not counted
    cpu_sys = fake_cpu_sys(tmp_path / "cpu", "0-1", {0: [1_000_000, 2_500_000], 1: [500_000, 0], 2: [7, 7]})
    proc = fake_proc(tmp_path / "proc", {7: stat_line(7, 3 * TCK, TCK), 9: "garbage\n"})
    t0 = time.monotonic_ns()
    got = cpu_times([7, 9, 11], cpu_sys=cpu_sys, proc=proc)  # 9 unreadable, 11 reaped: missing
    assert got is not None and t0 <= got.t_ns <= time.monotonic_ns()
    assert got.source == "cpuidle" and dict(got.idle_us) == {0: 3_500_000, 1: 500_000} and got.cpus == 2
    assert dict(got.background_s) == {7: pytest.approx(4.0)}


def test_without_cpuidle_on_every_online_cpu_the_idle_time_is_proc_stats(tmp_path: Path) -> None:
    proc = fake_proc(tmp_path / "proc", {}, "cpu  9 9 9 9 9 9 9\ncpu0 1 2 3 400 100 0 0\ncpu1 1 2 3 50 0 0 0\nintr 5\n")
    for name, cpu_sys in (("none", fake_cpu_sys(tmp_path / "a", "0-1", {})),  # no cpuidle driver
                          ("half", fake_cpu_sys(tmp_path / "b", "0-1", {0: [5]})),  # states on cpu0 only
                          ("no online file", tmp_path / "missing")):
        got = cpu_times(cpu_sys=cpu_sys, proc=proc)
        assert got is not None and got.source == "proc_stat", name
        assert dict(got.idle_us) == {0: 500 * 1_000_000 // TCK, 1: 50 * 1_000_000 // TCK}, name
    assert cpu_times(cpu_sys=tmp_path / "missing", proc=tmp_path / "missing") is None


def reading(idle_s: dict[int, float], t_s: float, background: dict[int, float] | None = None,
            source: str = "cpuidle") -> CpuTimes:
    return CpuTimes(idle_us={c: int(v * 1e6) for c, v in idle_s.items()}, source=source,
                    background_s=background or {}, t_ns=int(t_s * S))


def test_busy_fraction_is_what_idle_and_background_time_leave_of_wall_time_times_cpus() -> None:
    a = reading({0: 5.0, 1: 5.0}, 10.0, {5: 1.0, 6: 3.0})
    assert busy_fraction(a, reading({0: 6.5, 1: 6.5}, 12.0)) == pytest.approx(0.25)  # 3 of 4 CPU-s idle
    # the theory job (pid 5) ran 0.5 s at idle priority: the loop's for the taking; pid 6 reaped meanwhile: busy
    assert busy_fraction(a, reading({0: 6.0, 1: 6.0}, 12.0, {5: 1.5})) == pytest.approx(0.375)
    assert busy_fraction(a, reading({0: 5.0, 1: 5.0}, 12.0)) == 1.0
    assert busy_fraction(a, reading({0: 7.5, 1: 7.25}, 12.0)) == 0.0  # clamped
    assert busy_fraction(None, a) is None and busy_fraction(a, None) is None
    assert busy_fraction(a, reading({0: 5.5, 1: 5.5}, 10.0)) is None  # no time passed
    assert busy_fraction(a, reading({0: 6.0, 2: 6.0}, 12.0)) is None  # another CPU online
    assert busy_fraction(a, reading({0: 6.0, 1: 1.0}, 12.0)) is None  # cpu1 offline and back: its counter restarted
    assert busy_fraction(a, reading({0: 6.0, 1: 6.0}, 12.0, source="proc_stat")) is None


def test_a_spinning_thread_shows_in_the_machine_busy_share() -> None:
    """1 s of this thread's CPU time (its own clock, not the wall's) shows as busy time, less at most
    the idle stretches in progress at the two readings."""
    a = cpu_times()
    if a is None:
        pytest.skip("neither cpuidle nor /proc/stat here")
    c0 = time.thread_time_ns()
    while time.thread_time_ns() - c0 < S:
        sum(i * i for i in range(10_000))
    b = cpu_times()
    used_s = (time.thread_time_ns() - c0) / 1e9
    f = busy_fraction(a, b)
    assert b is not None and f is not None
    wall_cpu_s = (b.t_ns - a.t_ns) / 1e9 * b.cpus
    assert f * wall_cpu_s >= 0.8 * used_s, (f, used_s, wall_cpu_s)


def test_package_versions_name_each_package_and_read_its_metadata_once(monkeypatch: pytest.MonkeyPatch) -> None:
    from importlib.metadata import version

    import harness.run.host as host

    host._installed_version.cache_clear()
    reads: list[str] = []

    def counting(name: str) -> str:
        reads.append(name)
        return version(name)

    monkeypatch.setattr(host, "version", counting)
    try:
        first = host.package_versions(("numpy", "no-such-package-tarc-hil"))
        assert first == {"numpy": version("numpy"), "no-such-package-tarc-hil": "not installed"}
        assert host.package_versions(("numpy", "no-such-package-tarc-hil")) == first
        assert reads == ["numpy", "no-such-package-tarc-hil"]  # the second call read nothing
    finally:
        host._installed_version.cache_clear()
