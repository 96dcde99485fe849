"""What a run records about the machine it ran on (summary.json ``host``)."""

from __future__ import annotations

import os
import platform
import socket
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from harness.wire.messages import HostInfo

PACKAGES = ("tarc-hil", "eclipse-zenoh", "numpy", "scipy", "pydantic", "python-can", "cantools", "mcap")


def load_average() -> list[float] | None:
    try:
        return [round(x, 3) for x in os.getloadavg()]
    except OSError:
        return None


PROC_STAT = Path("/proc/stat")


@dataclass(frozen=True)
class CpuTimes:
    """A reading of the machine's idle time: idle_s, every CPU's idle and iowait time together (s,
    from /proc/stat), at t_ns (CLOCK_MONOTONIC), of ``cpus`` CPUs (its ``cpuN`` lines)."""

    idle_s: float
    t_ns: int
    cpus: int


def cpu_times(path: Path = PROC_STAT) -> CpuTimes | None:
    """The machine's idle time now (None where /proc/stat cannot be read or does not parse).

    Idle time only: the kernel measures it at each entry to and exit from idle, whereas its user and
    system times are samples taken at the clock tick, which a loop woken in step with the tick (a
    1 kHz timer) can fall between or on every time (a loop woken every 5 ms showed them well over its
    process's own CPU time here). Busy is then what the idle time leaves of the wall time
    (``busy_fraction``)."""
    try:
        with path.open("rb") as f:
            lines = f.read().split(b"\n")
        t_ns = time.monotonic_ns()
        fields = lines[0].split()
        if fields[:1] != [b"cpu"] or len(fields) < 6:
            return None
        idle_ticks = int(fields[4]) + int(fields[5])
    except (OSError, ValueError):
        return None
    cpus = sum(1 for line in lines[1:] if line.startswith(b"cpu"))
    return CpuTimes(idle_s=idle_ticks / os.sysconf("SC_CLK_TCK"), t_ns=t_ns, cpus=cpus) if cpus else None


def busy_fraction(start: CpuTimes | None, end: CpuTimes | None) -> float | None:
    """The share of the machine's CPU time that was busy between two ``cpu_times`` readings: 1 − idle
    time / (wall time × CPUs), in 0..1 (None when either reading is missing, the CPUs changed or no
    time passed between them)."""
    if start is None or end is None or end.cpus != start.cpus or end.t_ns <= start.t_ns:
        return None
    wall_s = (end.t_ns - start.t_ns) / 1e9 * end.cpus
    return round(min(1.0, max(0.0, 1.0 - (end.idle_s - start.idle_s) / wall_s)), 4)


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
