"""What a run records about the machine it ran on (summary.json ``host``)."""

from __future__ import annotations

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
    """A reading of the machine's CPU time: idle_s, the time every CPU spent in its idle states so far
    (s, cpuidle's residencies); background_ns, pid -> CPU time so far of each background process asked
    for (ns, its threads' schedstat; a process gone is missing); at t_ns (CLOCK_MONOTONIC, the middle of
    the reading), of ``cpus`` CPUs (those with cpuidle states)."""

    idle_s: float
    background_ns: Mapping[int, int]
    t_ns: int
    cpus: int


def cpu_times(background: Sequence[int] = (), cpu_sys: Path = CPU_SYS, proc: Path = PROC) -> CpuTimes | None:
    """The machine's idle time now, and the CPU time of the ``background`` processes (the run's own at
    idle priority: the theory job, whose time the loop could have had); None where cpuidle is missing.

    cpuidle's residency of each idle state (µs, ``cpuN/cpuidle/stateK/time``) is measured at each entry
    to and exit from idle; /proc/stat is not: its user, system and idle times are samples taken at the
    clock tick (idle too while a CPU idles with the tick running), and beside the nodes' own CPU times
    they read both low and high here. Nor is a scan of every task's schedstat: the orchestrator that
    reads it is an ordinary task, and beside SCHED_FIFO nodes that keep the CPUs busy one scan took over
    a second, reading some tasks a second later than others. The idle stretch in progress at a reading
    is missed (a few ms in a run, whose nodes wake the CPUs)."""
    t0_ns = time.monotonic_ns()
    idle_us = 0
    cpus = 0
    try:
        for cpu in sorted(cpu_sys.glob("cpu[0-9]*")):
            states = sorted((cpu / "cpuidle").glob("state[0-9]*"))
            if not states:
                continue
            cpus += 1
            for state in states:
                idle_us += int((state / "time").read_bytes())
    except (OSError, ValueError):
        return None
    if cpus == 0:
        return None
    background_ns: dict[int, int] = {}
    for pid in background:
        try:
            tids = os.listdir(proc / str(pid) / "task")
            background_ns[pid] = sum(int((proc / str(pid) / "task" / t / "schedstat").read_bytes().split()[0]) for t in tids)
        except (OSError, ValueError, IndexError):  # gone (or never there)
            continue
    t_ns = (t0_ns + time.monotonic_ns()) // 2
    return CpuTimes(idle_s=idle_us / 1e6, background_ns=background_ns, t_ns=t_ns, cpus=cpus)


def busy_fraction(start: CpuTimes | None, end: CpuTimes | None) -> float | None:
    """The share of the machine's CPU time that was busy between two ``cpu_times`` readings: 1 − idle
    time / (wall time × CPUs), less the time of the background processes alive at both readings (one
    that ended in between counts as busy up to its end); in 0..1 (None when either reading is missing,
    the CPUs changed or no time passed between them)."""
    if start is None or end is None or end.cpus != start.cpus or end.t_ns <= start.t_ns:
        return None
    wall_s = (end.t_ns - start.t_ns) / 1e9 * end.cpus
    background_s = sum(max(0, ns - start.background_ns[pid]) for pid, ns in end.background_ns.items()
                       if pid in start.background_ns) / 1e9
    return round(min(1.0, max(0.0, 1.0 - (end.idle_s - start.idle_s + background_s) / wall_s)), 4)


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str]:
    out = {}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def host_info() -> HostInfo:
    """Host name, cpus, load average now, Python, platform and package versions."""
    return HostInfo(hostname=socket.gethostname(), cpus=os.cpu_count(), load_average_start=load_average(),
                    python=platform.python_version(), platform=platform.platform(), packages=package_versions())
