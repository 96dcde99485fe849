"""What a run records about the machine it ran on (summary.json ``host``)."""

from __future__ import annotations

import os
import platform
import socket
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Mapping

from harness.wire.messages import HostInfo

PACKAGES = ("tarc-hil", "eclipse-zenoh", "numpy", "scipy", "pydantic", "python-can", "cantools", "mcap")


def load_average() -> list[float] | None:
    try:
        return [round(x, 3) for x in os.getloadavg()]
    except OSError:
        return None


PROC = Path("/proc")


@dataclass(frozen=True)
class CpuTimes:
    """A reading of what the machine's tasks have run: runtime_ns, (thread id, its start time in clock
    ticks since boot) -> CPU time so far (ns, ``/proc/<pid>/task/<tid>/schedstat``; tasks at
    SCHED_IDLE left out: their time was the loop's to take); irq_s, the CPUs' interrupt and softirq
    time (s, /proc/stat: taken out of the tasks' time where the kernel accounts it apart); at t_ns
    (CLOCK_MONOTONIC, the middle of the reading) and boot_ticks (CLOCK_BOOTTIME in clock ticks, at its
    start), on ``cpus`` CPUs."""

    runtime_ns: Mapping[tuple[int, int], int]
    irq_s: float
    t_ns: int
    boot_ticks: int
    cpus: int


def cpu_times(proc: Path = PROC) -> CpuTimes | None:
    """The CPU time the machine's tasks have run so far (None where no task's can be read).

    The scheduler's own count, in ns, of every thread (kernel threads included), not /proc/stat's
    user and system times: those are samples taken at the clock tick, and so is its idle time while a
    CPU idles with the tick running (a CPU latency limit, idle stretches shorter than a tick) — a
    loop woken in step with the tick is missed or counted every time: beside the nodes' own CPU times
    it read both low and high here. Only what this process can see: in a PID namespace or under
    hidepid the other tasks are missing (and the CPUs counted are the machine's)."""
    tck = os.sysconf("SC_CLK_TCK")
    boot_ticks = int(time.clock_gettime(time.CLOCK_BOOTTIME) * tck)
    t0_ns = time.monotonic_ns()
    runtime: dict[tuple[int, int], int] = {}
    try:
        pids = [d for d in os.listdir(proc) if d.isdigit()]
    except OSError:
        return None
    for pid in pids:
        try:
            tids = os.listdir(proc / pid / "task")
        except OSError:  # exited meanwhile
            continue
        for tid in tids:
            task = proc / pid / "task" / tid
            try:
                stat = (task / "stat").read_bytes()
                fields = stat[stat.rindex(b")") + 2:].split()  # fields 3 … of proc(5); comm may hold spaces
                if int(fields[38]) == SCHED_IDLE:
                    continue
                runtime[(int(tid), int(fields[19]))] = int((task / "schedstat").read_bytes().split()[0])
            except (OSError, ValueError, IndexError):
                continue
    irq_s = 0.0
    try:
        cpu = (proc / "stat").read_bytes().split(b"\n", 1)[0].split()
        if cpu[:1] == [b"cpu"]:
            irq_s = (int(cpu[6]) + int(cpu[7])) / tck
    except (OSError, ValueError, IndexError):
        pass
    t_ns = (t0_ns + time.monotonic_ns()) // 2
    if not any(runtime.values()):  # none readable, or a kernel that counts nothing there (all "0 0 0")
        return None
    return CpuTimes(runtime_ns=runtime, irq_s=irq_s, t_ns=t_ns, boot_ticks=boot_ticks, cpus=os.cpu_count() or 1)


SCHED_IDLE = 5
"""The policy number of SCHED_IDLE (field 41 of /proc/<pid>/task/<tid>/stat)."""


def busy_fraction(start: CpuTimes | None, end: CpuTimes | None) -> float | None:
    """The share of the machine's CPU time that its tasks ran between two ``cpu_times`` readings:
    their CPU time gained (a task started after the first reading: all of it; one that ended in
    between is missed) and the interrupt time, over wall time × CPUs, in 0..1 (None when either
    reading is missing or no time passed between them)."""
    if start is None or end is None or end.t_ns <= start.t_ns:
        return None
    before = start.runtime_ns
    ran_ns = 0
    for key, ns in end.runtime_ns.items():
        if key in before:
            ran_ns += max(0, ns - before[key])
        elif key[1] >= start.boot_ticks:  # new since the first reading (not one it failed to read)
            ran_ns += ns
    ran_ns += max(0.0, end.irq_s - start.irq_s) * 1e9
    return round(min(1.0, ran_ns / ((end.t_ns - start.t_ns) * end.cpus)), 4)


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
