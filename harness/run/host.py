"""What a run records about the machine it ran on (summary.json ``host``)."""

from __future__ import annotations

import functools
import os
import platform
import socket
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Mapping, Sequence

from harness.wire.messages import HostInfo

PACKAGES = ("tarc-hil", "eclipse-zenoh", "numpy", "scipy", "pydantic", "python-can", "cantools", "mcap")


def load_average() -> list[float] | None:
    try:
        return [round(x, 3) for x in os.getloadavg()]
    except OSError:
        return None


PROC = Path("/proc")
CPU_SYS = Path("/sys/devices/system/cpu")


@dataclass(frozen=True)
class CpuTimes:
    """A reading of the machine's CPU time: idle_us, online CPU -> the time it spent idle so far (µs:
    cpuidle's residencies, else /proc/stat's idle + iowait; ``source`` says which); background_s,
    pid -> CPU time so far of each background process asked for (s, its whole thread group's, from
    /proc/<pid>/stat; a process already reaped is missing); at t_ns (CLOCK_MONOTONIC, the middle of
    the reading)."""

    idle_us: Mapping[int, int]
    source: str
    background_s: Mapping[int, float]
    t_ns: int

    @property
    def cpus(self) -> int:
        return len(self.idle_us)


def cpu_times(background: Sequence[int] = (), cpu_sys: Path = CPU_SYS, proc: Path = PROC) -> CpuTimes | None:
    """The idle time of each online CPU now, and the CPU time of the ``background`` processes (the run's
    own at idle priority: the theory job, whose time the loop could have had); None where neither
    cpuidle nor /proc/stat can be read.

    cpuidle's residency of each idle state (µs, ``cpuN/cpuidle/stateK/time``, the polling state
    included: a CPU that polls is free for work) is added when each idle stretch ends: the stretch
    in progress at a reading is missing from it, so a reading is off by up to one idle stretch per CPU
    (a few ms in a run, whose nodes wake the CPUs), and interrupts handled on the way out of idle count
    as idle. Beside the nodes' own CPU times it read consistently here, where /proc/stat's idle gave
    a 100 Hz run over CAN less busy time than its three nodes used; /proc/stat is the fallback for a
    machine without cpuidle. Not a scan of every task's schedstat: the orchestrator reading it is an
    ordinary task, and beside SCHED_FIFO nodes that keep the CPUs busy one scan took over a second."""
    t0_ns = time.monotonic_ns()
    online = _online_cpus(cpu_sys)
    idle_us: dict[int, int] = {}
    source = "cpuidle"
    try:
        for cpu in online:
            states = sorted((cpu_sys / f"cpu{cpu}" / "cpuidle").glob("state[0-9]*"))
            if not states:
                break
            idle_us[cpu] = sum(int((state / "time").read_bytes()) for state in states)
    except (OSError, ValueError):
        idle_us = {}
    if not online or len(idle_us) != len(online):  # no cpuidle (or not on every online CPU): /proc/stat
        idle_us, source = _proc_stat_idle_us(proc), "proc_stat"
        if not idle_us:
            return None
    background_s: dict[int, float] = {}
    tck = os.sysconf("SC_CLK_TCK")
    for pid in background:
        try:
            stat = (proc / str(pid) / "stat").read_bytes()
            fields = stat[stat.rindex(b")") + 2:].split()
            background_s[pid] = (int(fields[11]) + int(fields[12])) / tck  # utime + stime, every thread's
        except (OSError, ValueError, IndexError):  # reaped (or never there)
            continue
    t_ns = (t0_ns + time.monotonic_ns()) // 2
    return CpuTimes(idle_us=idle_us, source=source, background_s=background_s, t_ns=t_ns)


def _online_cpus(cpu_sys: Path) -> list[int]:
    """The online CPUs (``online``: e.g. ``0-3,6``); empty where it cannot be read."""
    try:
        text = (cpu_sys / "online").read_text().strip()
        out: list[int] = []
        for part in filter(None, text.split(",")):
            lo, _, hi = part.partition("-")
            out.extend(range(int(lo), int(hi or lo) + 1))
        return out
    except (OSError, ValueError):
        return []


def _proc_stat_idle_us(proc: Path) -> dict[int, int]:
    """Per CPU, idle + iowait of /proc/stat's ``cpuN`` lines (µs); empty where it cannot be read."""
    tck = os.sysconf("SC_CLK_TCK")
    out: dict[int, int] = {}
    try:
        for line in (proc / "stat").read_bytes().split(b"\n"):
            f = line.split()
            if len(f) >= 6 and f[0].startswith(b"cpu") and f[0][3:].isdigit():
                out[int(f[0][3:])] = (int(f[4]) + int(f[5])) * 1_000_000 // tck
    except (OSError, ValueError):
        return {}
    return out


def busy_fraction(start: CpuTimes | None, end: CpuTimes | None) -> float | None:
    """The share of the machine's CPU time that was busy between two ``cpu_times`` readings: 1 − (idle
    time + the background processes' time) / (wall time × CPUs), in 0..1. A background process reaped
    in between counts as busy up to its end. None when either reading is missing, the online CPUs or
    the source changed, a CPU's idle time went back (a CPU taken offline and online again), or no time
    passed between them."""
    if start is None or end is None or end.t_ns <= start.t_ns or set(end.idle_us) != set(start.idle_us) \
            or end.source != start.source:
        return None
    gained = [end.idle_us[c] - start.idle_us[c] for c in end.idle_us]
    if min(gained) < 0:
        return None
    wall_s = (end.t_ns - start.t_ns) / 1e9 * end.cpus
    background_s = sum(max(0.0, v - start.background_s[pid]) for pid, v in end.background_s.items()
                       if pid in start.background_s)
    return round(min(1.0, max(0.0, 1.0 - (sum(gained) / 1e6 + background_s) / wall_s)), 4)


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str]:
    """Installed version of each package ("not installed" where none is)."""
    return {name: _installed_version(name) for name in names}


@functools.cache
def _installed_version(name: str) -> str:
    """Read once per process (the metadata scan took ~10 ms a run: a sweep's lockstep cells each paid
    it); the code a process imported does not change with a later install either."""
    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


def host_info() -> HostInfo:
    """Host name, cpus, load average now, Python, platform and package versions."""
    return HostInfo(hostname=socket.gethostname(), cpus=os.cpu_count(), load_average_start=load_average(),
                    python=platform.python_version(), platform=platform.platform(), packages=package_versions())
