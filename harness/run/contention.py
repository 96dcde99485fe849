"""CPU contention for a run: processes that burn a core at a set duty, for scheduling jitter.

``python -m harness.run.contention --duty D [--period-ms P] [--cpu N]`` busy-loops for D·P of
every period P (default 10 ms) and sleeps the rest, until SIGINT/SIGTERM; ``--cpu N`` pins it to
core N. The orchestrator starts one per ``RunOptions.cpu_burn`` entry through the same launcher as
the nodes (own process group, killed with the orchestrator: PR_SET_PDEATHSIG), before the nodes,
and stops them after the nodes; the run's topology names them. The burner reports the duty it
achieved (its CPU time over its wall time) in its log, DIR/burn-<i>.log, when it stops.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from controller.errors import ConfigError
from harness.run.processes import ManagedProcess, launcher_argv

DEFAULT_PERIOD_S = 0.010


@dataclass(frozen=True)
class CpuBurn:
    """One burner: busy for ``duty`` of every ``period_s``; ``cpu``: the core to pin it to (None: any)."""

    duty: float
    period_s: float = DEFAULT_PERIOD_S
    cpu: int | None = None

    def check(self, index: int = 0) -> None:
        if not (math.isfinite(self.duty) and 0.0 < self.duty <= 1.0):
            raise ConfigError(f"--cpu-burn[{index}]", self.duty, "duty must be a fraction in (0, 1]")
        if not (math.isfinite(self.period_s) and 0.0005 <= self.period_s <= 1.0):
            raise ConfigError(f"cpu_burn[{index}].period_s", self.period_s, "must be between 0.5 ms and 1 s")
        if self.cpu is not None and self.cpu < 0:
            raise ConfigError(f"cpu_burn[{index}].cpu", self.cpu, "must be a core number >= 0")
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        if self.cpu is not None and cores is not None and self.cpu not in cores:
            raise ConfigError(f"cpu_burn[{index}].cpu", self.cpu,
                              f"must be a core this process may run on ({', '.join(map(str, cores))})")

    def argv(self, python: str | None = None) -> list[str]:
        args = ["--duty", repr(self.duty), "--period-ms", repr(self.period_s * 1e3)]
        if self.cpu is not None:
            args += ["--cpu", str(self.cpu)]
        return launcher_argv("harness.run.contention", args, python)

    def describe(self) -> str:
        pin = f" on core {self.cpu}" if self.cpu is not None else ""
        return f"duty {self.duty:g} of {self.period_s * 1e3:g} ms{pin}"


def start_burners(burns: Sequence[CpuBurn], out_dir: Path, python: str | None = None) -> list[ManagedProcess]:
    """Start one process per burner (log DIR/burn-<i>.log)."""
    procs = []
    for i, b in enumerate(burns):
        procs.append(ManagedProcess(f"burn-{i}", b.argv(python), out_dir / f"burn-{i}.log").start())
    return procs


def burn(duty: float, period_s: float, stop: list[bool]) -> tuple[float, float]:
    """Busy for duty·period of each period until ``stop[0]``; returns (cpu s, wall s)."""
    wall0, cpu0 = time.monotonic(), time.process_time()
    busy = duty * period_s
    t = wall0
    while not stop[0]:
        end_busy = t + busy
        while time.monotonic() < end_busy and not stop[0]:
            pass
        t += period_s
        rest = t - time.monotonic()
        if rest > 0:
            time.sleep(rest)
        else:
            t = time.monotonic()  # fell behind (the machine is loaded): keep the duty, not the phase
    return time.process_time() - cpu0, time.monotonic() - wall0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.run.contention", description=__doc__)
    p.add_argument("--duty", type=float, required=True, help="fraction of each period spent busy, (0, 1]")
    p.add_argument("--period-ms", type=float, default=DEFAULT_PERIOD_S * 1e3, help="period, ms")
    p.add_argument("--cpu", type=int, default=None, help="pin to this core")
    a = p.parse_args(argv)
    spec = CpuBurn(a.duty, a.period_ms / 1e3, a.cpu)
    try:
        spec.check()
    except ConfigError as exc:
        print(f"contention: configuration error: {exc}", file=sys.stderr)
        return 2
    if spec.cpu is not None:
        os.sched_setaffinity(0, {spec.cpu})
    stop = [False]

    def on_signal(signum: int, frame: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f"contention: burning {spec.describe()}", flush=True)
    cpu_s, wall_s = burn(spec.duty, spec.period_s, stop)
    print(f"contention: stopped after {wall_s:.2f} s; achieved duty {cpu_s / max(wall_s, 1e-9):.3f} "
          f"(cpu {cpu_s:.2f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
