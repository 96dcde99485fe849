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
    """A reading of what every task of the machine has run: runtime_ns, thread id -> CPU time so far
    (ns, ``/proc/<pid>/task/<tid>/schedstat``), at t_ns (CLOCK_MONOTONIC), on ``cpus`` CPUs."""

    runtime_ns: Mapping[int, int]
    t_ns: int
    cpus: int


def cpu_times(proc: Path = PROC) -> CpuTimes | None:
    """Every task's CPU time now (None where no task's schedstat can be read).

    The scheduler's own count, in ns, of every thread (kernel threads included). Not /proc/stat: its
    user and system times are samples taken at the clock tick, and so is its idle time while a CPU
    idles with the tick running (a CPU latency limit, or idle stretches shorter than a tick) — a
    loop woken in step with the tick is missed or counted every time: beside the nodes' own CPU
    times it read both low and high here. A task that started in between counts whole; one that ended
    in between is missed (busy_fraction)."""
    runtime: dict[int, int] = {}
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
            try:
                with open(proc / pid / "task" / tid / "schedstat", "rb") as f:
                    runtime[int(tid)] = int(f.read().split()[0])
            except (OSError, ValueError, IndexError):
                continue
    t_ns = time.monotonic_ns()
    return CpuTimes(runtime_ns=runtime, t_ns=t_ns, cpus=os.cpu_count() or 1) if runtime else None


def busy_fraction(start: CpuTimes | None, end: CpuTimes | None) -> float | None:
    """The share of the machine's CPU time that its tasks ran between two ``cpu_times`` readings:
    their CPU time gained (a task new at the end: all of it) over wall time × CPUs, in 0..1 (None
    when either reading is missing or no time passed between them)."""
    if start is None or end is None or end.t_ns <= start.t_ns:
        return None
    before = start.runtime_ns
    ran_ns = sum(max(0, ns - before.get(tid, 0)) for tid, ns in end.runtime_ns.items())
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
