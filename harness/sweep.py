"""`tarc-hil sweep`: a grid of runs over h × link delay (or jitter) × seeds, and the stability map.

Each cell is the base scenario with ``h_s`` = h, ``seed`` = base seed + k (k < seeds: it seeds the
disturbance and every link model) and one more link, ``sweep``, on ``direction`` (default both)
with the cell's delay and jitter (``jitter_dist``). Modes:

- ``lockstep`` (default): ``harness.run.lockstep.run_lockstep`` with the links applied by the
  MemoryBus delay hook (the same models as the link node, in simulated time; the same truth as
  with the link node in the loop) — deterministic: the same grid and seeds give byte-identical
  rows. Cells run on a local process pool (``jobs``), or on an existing Dask cluster
  (``executor="dask://HOST:PORT"``, dask.distributed; its workers need this package importable).
- ``realtime``: ``harness.run.orchestrator`` — the real processes over Zenoh, the link as its own
  process; cells run one at a time unless the machine has cores to spare (at most cpus // 4 at
  once: a run keeps about three processes busy), each in DIR/runs/<cell>/ (run.mcap and summary.json;
  no plots: `tarc-hil report DIR/runs/<cell>/run.mcap` draws them).

A row per cell and seed (``ROW_KEYS`` first, then the extra figures): verdict and reasons of the
run's summary; ``uub`` — from the summary's ``theory_check`` when it has one, else computed here
with the rule of ``harness.theory_sampled.judge_sim``: not diverged and the peak ‖e1‖ of the last
third of the window t ≥ transient_s not above ``UUB_MAX_GROWTH`` × the middle third's, or below
``UUB_FLOOR_RAD`` (``uub_source`` says which); ``within_sampled_region`` — ``harness.theory_sampled.theory_check`` at
the measured sampling-interval p99 and loop-latency p99 (the latency the exact region is drawn
over: sample → torque applied, both link directions included); ``within_paper_bound`` — TDC only:
max interval + max loop latency <= Theorem 1's h_max (None for the other laws: the paper gives them
no bound); ``rms_tracking_error_rad``, ``interval_p99_s``, ``effective_delay_p99_s``,
``latency_p99_s`` from the summary; ``saturated_fraction`` (truth samples after the transient with
an axis at the torque limit) and ``stable`` = uub and saturated_fraction <= ``MAX_SATURATED_FRACTION``
(the sim validation's rule: a saturated limit cycle is bounded, not stable).

``DIR/sweep.json``: ``{"rows": [...], "sweep": the grid, "theory": the lines, "breakdown": per axis
value the largest h whose every seed stayed stable below the first one that did not, beside the
exact boundary and Theorem 1 at that latency, "breakdown_latency": per h the measured loop latency
of the last stable run below the first unstable one, beside the exact boundary's latency at that h,
Theorem 1's h_max − h and the continuous-delay margin − h}``; ``DIR/stability_map.png``
(``harness.report.sweep_map``).

Interrupted (SIGINT/SIGTERM, ``KeyboardInterrupt``): the cells not started are cancelled, those
running are left to end (a pool worker ignores SIGINT) but their rows are not kept;
``DIR/sweep.json`` then holds the finished cells' rows, in grid order, with ``"interrupted":
{"cells": N, "finished": K, …}`` and no breakdown, and no map is drawn (an earlier one is removed);
``run_sweep`` raises ``SweepInterrupted`` naming the file. Interrupted while the map is drawn:
sweep.json is complete, no map is left (a TarcHilError says so).
``interrupted`` also lists the finished cells' indices and the base scenario's sha256: ``resume``
(``--resume``, lockstep only) runs the other cells of the same grid and scenario and writes the
whole sweep, its rows the same as an uninterrupted sweep's (lockstep rows are deterministic).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import (
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    as_completed,
)
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TextIO

import numpy as np

from controller.errors import ConfigError, TarcHilError
from harness.impairment.config import DIRECTIONS, JITTER_DISTRIBUTIONS
from harness.scenario import Scenario, build_reference, scenario_from_dict

ROW_KEYS = ("h_s", "delay_s", "jitter_s", "controller", "seed", "verdict", "uub", "within_paper_bound",
            "within_sampled_region", "rms_tracking_error_rad", "interval_p99_s", "effective_delay_p99_s")
"""The keys every row has, in this order (issue 9)."""

UUB_MAX_GROWTH = 1.2
"""uub rule: the last third's peak ‖e1‖ may exceed the middle third's by at most this factor (as
``harness.theory_sampled.SIM_MAX_GROWTH``, the sim validation's breakdown rule)."""

UUB_FLOOR_RAD = 0.05
"""uub rule: a last-third peak ‖e1‖ below this is bounded whatever its growth. A tracking run's error
follows the path (the figure-8's turns): at a few mrad its peaks vary by more than 1.2× from third
to third with nothing unstable (seen in a 6 s lockstep run at h = 5 ms, RMS 1.7 mrad); 0.05 rad is
0.25 % of the divergence limit and about 5 mm at the Pioneer's wheel rim."""

MAX_SATURATED_FRACTION = 0.01
"""``stable`` = uub and at most this fraction of the truth samples after the transient at the torque
limit (``harness.theory_sampled.SIM_MAX_SATURATED_FRACTION``): a saturated limit cycle is bounded
but is not stable — the measured breakdown and the map use ``stable``."""

SWEEP_LINK = "sweep"
"""The name of the link each cell adds (its topics: hil/<rig>/link/sweep/… in realtime)."""

Mode = Literal["lockstep", "realtime"]


MAX_RUNS = 10_000
"""The most runs (cells × seeds) one sweep takes, and so the most steps N of one range A:B:N: a
typo such as N = 100000 would otherwise start a sweep of days (split a larger grid into sweeps)."""


def parse_range(spec: str, flag: str, scale: float = 1.0, *, positive: bool = False) -> tuple[float, ...]:
    """'A:B:N' -> N evenly spaced values from A to B (N = 1: A alone), or 'X' -> (X,); times ``scale``.

    Values must be finite and >= 0 (``positive``: > 0); N an integer from 1 to ``MAX_RUNS`` (1 only with
    A = B)."""
    parts = str(spec).split(":")
    shape = "must be A:B:N (from A to B in N steps) or a single number"
    if len(parts) not in (1, 3):
        raise ConfigError(flag, spec, shape)
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(flag, spec, shape) from None
    a, b, n = (nums[0], nums[0], 1.0) if len(nums) == 1 else nums
    if not (n >= 1 and float(n).is_integer()):
        raise ConfigError(flag, spec, "N in A:B:N must be an integer >= 1")
    if n > MAX_RUNS:
        raise ConfigError(flag, spec, f"N in A:B:N must be <= {MAX_RUNS} (a sweep takes at most {MAX_RUNS} runs)")
    if not all(math.isfinite(v) and (v > 0.0 if positive else v >= 0.0) for v in (a, b)):  # before linspace (inf)
        raise ConfigError(flag, spec, "values must be finite and > 0" if positive else "values must be finite and >= 0")
    if b < a:
        raise ConfigError(flag, spec, "A:B:N needs A <= B")
    if int(n) == 1 and b != a:  # one step from A never reaches B: B would be dropped without a word
        raise ConfigError(flag, spec, "A:B:1 is A alone, so B must equal A (give one value, or N >= 2 to reach B)")
    values = [a] if int(n) == 1 else list(np.linspace(a, b, int(n)))
    return tuple(float(v) * scale for v in values)


def is_range(spec: str | None) -> bool:
    return spec is not None and str(spec).count(":") == 2


def grid_problems(h_values_s: Sequence[float] | None, axis_count: int | None, seeds: int, direction: str,
                  jitter_dist: str, mode: str, axis: str = "axis") -> list[ConfigError]:
    """The grid's rules, each value on its own (``None``: not known, e.g. refused while parsing, so
    not checked): every h > 0; seeds >= 1; a known link direction, jitter distribution and mode; at
    most ``MAX_RUNS`` runs (checked when the h and axis counts are both known)."""
    problems: list[ConfigError] = []
    if h_values_s is not None and (not h_values_s or any(not (h > 0.0) for h in h_values_s)):
        problems.append(ConfigError("--h", list(h_values_s), "every h must be > 0 s"))
    if seeds < 1:
        problems.append(ConfigError("--seeds", seeds, "must be an integer >= 1"))
    if direction not in DIRECTIONS:
        problems.append(ConfigError("--link", direction, f"must be one of {', '.join(DIRECTIONS)}"))
    if jitter_dist not in JITTER_DISTRIBUTIONS:
        problems.append(ConfigError("--jitter-dist", jitter_dist, f"must be one of {', '.join(JITTER_DISTRIBUTIONS)}"))
    if mode not in ("lockstep", "realtime"):
        problems.append(ConfigError("--mode", mode, "must be lockstep or realtime"))
    if h_values_s is not None and axis_count is not None and seeds >= 1:
        runs = len(h_values_s) * axis_count * seeds
        if runs > MAX_RUNS:
            problems.append(ConfigError("runs", runs, f"{len(h_values_s)} h × {axis_count} {axis} × {seeds} "
                                                      f"seed(s) = {runs} runs; a sweep takes at most {MAX_RUNS} "
                                                      "(fewer steps or seeds, or split the grid into sweeps)"))
    return problems


def _dask_address_ok(address: str) -> bool:
    """HOST:PORT as a Dask scheduler address: a host without ':' (or [IPv6] in brackets), PORT in 1..65535."""
    host, sep, port = address.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        return False
    return (bool(sep) and bool(host) and not any(c.isspace() or c in "/[]" for c in host)
            and port.isascii() and port.isdigit() and 1 <= int(port) <= 65535)


def run_problems(jobs: int, executor: str, mode: str) -> list[ConfigError]:
    """How the cells run: jobs >= 1; executor 'local' or dask://HOST:PORT (a Dask cluster: lockstep only)."""
    problems: list[ConfigError] = []
    if jobs < 1:
        problems.append(ConfigError("--jobs", jobs, "must be an integer >= 1"))
    if executor.startswith("dask://"):
        if not _dask_address_ok(executor[len("dask://"):]):
            problems.append(ConfigError("--executor", executor, "must be dask://HOST:PORT (the scheduler's address; "
                                                                "PORT an integer in 1..65535, an IPv6 HOST in brackets)"))
        elif mode != "lockstep":
            problems.append(ConfigError("--executor", executor, "a Dask cluster runs lockstep cells only (--mode lockstep)"))
    elif executor != "local":
        problems.append(ConfigError("--executor", executor, "must be 'local' or dask://HOST:PORT"))
    return problems


@dataclass(frozen=True)
class SweepSpec:
    """The grid: h values × axis values × seeds over ``base`` (module docstring).

    ``base`` should be the scenario as written (not ``resolved()``): every cell re-derives the
    h-dependent defaults (watchdog, Lemma-1 window, …) at its own h."""

    base: Scenario
    h_values_s: tuple[float, ...]
    axis: Literal["delay", "jitter"]
    axis_values_s: tuple[float, ...]
    fixed_delay_s: float = 0.0
    fixed_jitter_s: float = 0.0
    seeds: int = 1
    direction: str = "both"
    jitter_dist: str = "uniform"
    mode: Mode = "lockstep"

    def problems(self) -> list[ConfigError]:
        """Every rule the grid breaks (``grid_problems``; and the scenario must not have a link named ``SWEEP_LINK``)."""
        problems = grid_problems(self.h_values_s, len(self.axis_values_s), self.seeds, self.direction,
                                 self.jitter_dist, self.mode, self.axis)
        if any(link.name == SWEEP_LINK for link in self.base.links):
            problems.append(ConfigError("links", SWEEP_LINK, "the sweep adds a link of that name: rename the scenario's"))
        if self.mode == "lockstep":  # the delay hook (run_cell) cannot chain the sweep's link after a scenario link
            swept = {"sensors", "commands"} if self.direction == "both" else {self.direction}
            for link in self.base.links:
                shared = [d for d in link.directions() if d in swept]
                if shared:
                    problems.append(ConfigError(
                        f"links[{link.name!r}].direction", link.direction,
                        f"--mode lockstep applies the links with the delay hook, which cannot chain the sweep's link "
                        f"(--link {self.direction}) after this one on {' and '.join(shared)}: sweep another --link, "
                        "use --mode realtime (the link node chains them) or remove the scenario's link"))
        return problems

    def check(self) -> None:
        problems = self.problems()
        if problems:
            raise ConfigError.collect(problems)
        for cell in self.cells()[:1] + self.cells()[-1:]:  # every h and link value validates (h vs window, …)
            cell_scenario(self, cell)

    def cells(self) -> list[Cell]:
        out = []
        for h in self.h_values_s:
            for v in self.axis_values_s:
                for k in range(self.seeds):
                    delay, jitter = (v, self.fixed_jitter_s) if self.axis == "delay" else (self.fixed_delay_s, v)
                    out.append(Cell(len(out), h, delay, jitter, self.base.seed + k))
        return out

    def describe(self) -> dict[str, Any]:
        return {"controller": self.base.controller.kind, "scenario": self.base.name, "mode": self.mode,
                "h_s": list(self.h_values_s), "axis": self.axis, f"{self.axis}_s": list(self.axis_values_s),
                "fixed_delay_s": self.fixed_delay_s, "fixed_jitter_s": self.fixed_jitter_s, "seeds": self.seeds,
                "direction": self.direction, "jitter_dist": self.jitter_dist, "duration_s": self.base.duration_s,
                "m_hat_scale": self.base.controller.m_hat_scale, "payload_kg": self.base.plant_config.payload_kg}


@dataclass(frozen=True)
class Cell:
    index: int
    h_s: float
    delay_s: float
    jitter_s: float
    seed: int

    @property
    def name(self) -> str:
        return f"cell-{self.index:04d}"


def cell_scenario(spec: SweepSpec, cell: Cell) -> Scenario:
    link = {"name": SWEEP_LINK, "direction": spec.direction, "delay_s": cell.delay_s, "jitter_s": cell.jitter_s,
            "jitter_dist": spec.jitter_dist}
    links = [existing.model_dump() for existing in spec.base.links] + [link]
    rig = f"{spec.base.rig}-{cell.name}" if spec.mode == "realtime" else spec.base.rig
    return spec.base.with_overrides({"h_s": cell.h_s, "seed": cell.seed, "links": links, "rig": rig})


# ----------------------------------------------------------------------------- one cell
def uub_of_truth(scenario: Scenario, t_s: np.ndarray, e_rad: np.ndarray, diverged: bool) -> tuple[bool, float | None]:
    """(uub, growth): the rule of the module docstring on ‖e1‖ samples at run times t_s."""
    if diverged or e_rad.size == 0 or not np.all(np.isfinite(e_rad)):
        return False, None
    e = e_rad[t_s >= scenario.sim.transient_s]
    third = e.size // 3
    if third < 1:
        return False, None
    mid, last = float(np.max(e[third:2 * third])), float(np.max(e[2 * third:]))
    growth = last / mid if mid > 0.0 else (1.0 if last == 0.0 else math.inf)
    return bool(growth <= UUB_MAX_GROWTH or last < UUB_FLOOR_RAD), float(growth)


def _truth_errors(scenario: Scenario, items: Iterable[Any],
                  t0_ns: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run times, ‖e1‖ and 'some axis at the torque limit' of the truth samples at or after t0."""
    from harness.wire.messages import PlantTruth

    if t0_ns is None:
        return np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
    ref = build_reference(scenario)
    by_seq: dict[int, Any] = {}
    for r in items:
        if isinstance(r.msg, PlantTruth) and r.msg.t_sample_ns >= t0_ns:
            by_seq.setdefault(r.msg.seq, r.msg)
    rows = sorted(by_seq.values(), key=lambda m: m.t_sample_ns)
    t = np.array([(m.t_sample_ns - t0_ns) / 1e9 for m in rows])
    e = np.array([float(np.linalg.norm(np.asarray(m.q_rad) - ref.sample(float(ti)).q)) for m, ti in zip(rows, t)])
    sat = np.array([any(m.saturated) for m in rows], dtype=bool)
    return t, e, sat


def _row(cell: Cell, scenario: Scenario, summary: Any, items: Iterable[Any]) -> dict[str, Any]:
    from harness.theory_sampled import theory_check

    s = summary.to_json()
    interval = s.get("sampling_interval_s") or {}
    latency = s.get("loop_latency_s") or {}
    eff = s.get("effective_delay_s") or {}
    tc = s.get("theory_check")
    t, e, sat = _truth_errors(scenario, items, s.get("t0_ns"))
    window = t >= scenario.sim.transient_s
    saturated = float(np.mean(sat[window])) if np.any(window) else None
    if isinstance(tc, dict) and tc.get("uub") is not None:
        uub, growth, uub_source = bool(tc["uub"]), tc.get("growth"), "summary theory_check"
    else:
        uub, growth = uub_of_truth(scenario, t, e, bool(s.get("diverged")))
        uub_source = (f"sweep: last third's peak <= {UUB_MAX_GROWTH:g} x the middle third's, or "
                      f"< {UUB_FLOOR_RAD:g} rad")
    region: dict[str, Any] = {}
    if isinstance(tc, dict) and tc.get("within_sampled_region") is not None:
        region = {"within_sampled_region": tc["within_sampled_region"], "boundary_high_s": tc.get("boundary_high_s")}
    elif interval.get("p99") and latency.get("p99") is not None:
        chk = theory_check(scenario, float(interval["p99"]), float(latency["p99"]))
        region = {"within_sampled_region": bool(chk["within_sampled_region"]), "boundary_high_s": chk["boundary_high_s"],
                  "spectral_radius": chk["spectral_radius"]}
    row = {
        "h_s": cell.h_s, "delay_s": cell.delay_s, "jitter_s": cell.jitter_s, "controller": scenario.controller.kind,
        "seed": cell.seed, "verdict": s["verdict"], "uub": uub, "within_paper_bound": None,
        "within_sampled_region": region.get("within_sampled_region"),
        "rms_tracking_error_rad": s.get("rms_tracking_error_rad"), "interval_p99_s": interval.get("p99"),
        "effective_delay_p99_s": eff.get("p99"),
        # extras
        "latency_p99_s": latency.get("p99"), "latency_p50_s": latency.get("p50"), "interval_max_s": interval.get("max"),
        "latency_max_s": latency.get("max"), "growth": growth, "uub_source": uub_source,
        "saturated_fraction": saturated,
        "stable": bool(uub and saturated is not None and saturated <= MAX_SATURATED_FRACTION),
        "diverged": bool(s.get("diverged")), "max_tracking_error_rad": s.get("max_tracking_error_rad"),
        "watchdog_trips": s.get("watchdog_trips"), "sampled_boundary_h_s": region.get("boundary_high_s"),
        "spectral_radius": region.get("spectral_radius"), "reasons": s.get("reasons", []), "cell": cell.name,
    }
    return row


def run_cell(spec: SweepSpec, cell: Cell, out_dir: str | None = None) -> dict[str, Any]:
    """Run one cell (in this process) and return its row (module docstring)."""
    sc = cell_scenario(spec, cell)
    if spec.mode == "lockstep":
        from harness.run.lockstep import run_lockstep

        res = run_lockstep(sc, run_id=f"sweep-{cell.name}", links="hook")
        return _row(cell, sc, res.summary, res.source.messages())
    from harness.run.orchestrator import Orchestrator, RunOptions

    assert out_dir is not None
    orch = Orchestrator(sc, Path(out_dir) / "runs" / cell.name,
                        RunOptions(theory=False, handle_signals=False, run_id=f"sweep-{cell.name}",
                                   report=False))
    summary = orch.run()
    assert orch.collector is not None
    return _row(cell, sc, summary, orch.collector.items)


def _run_cell_payload(payload: tuple[dict[str, Any], dict[str, Any], str | None]) -> dict[str, Any]:
    """Process-pool / Dask entry point: everything as plain data (picklable, version-proof)."""
    spec_data, cell_data, out_dir = payload
    spec_data = dict(spec_data)
    spec = SweepSpec(base=scenario_from_dict(spec_data.pop("base")), **spec_data)
    return run_cell(spec, Cell(**cell_data), out_dir)


def _payload(spec: SweepSpec, cell: Cell, out_dir: str | None) -> tuple[dict[str, Any], dict[str, Any], str | None]:
    data = {k: getattr(spec, k) for k in spec.__dataclass_fields__ if k != "base"}
    data["base"] = spec.base.model_dump(mode="json")
    return data, cell.__dict__.copy(), out_dir


# ----------------------------------------------------------------------------- progress
class ProgressBar:
    """``[#####.....] 12/40 cells, 3.1 s/cell, ETA 87 s`` on stderr: rewritten on a TTY, a line per 10 % otherwise."""

    def __init__(self, total: int, stream: TextIO | None, label: str = "cells") -> None:
        self.total, self.stream, self.label = total, stream, label
        self.done = 0
        self.resumed = 0  # done before this bar started (a resumed sweep): not in the time per cell
        self.t0 = time.monotonic()
        self.tty = bool(stream is not None and hasattr(stream, "isatty") and stream.isatty())
        self._last_decile = -1

    def advance(self, k: int = 1) -> None:
        self.done += k
        if self.stream is None:
            return
        elapsed = time.monotonic() - self.t0
        ran = self.done - self.resumed
        per = elapsed / ran if ran > 0 else 0.0
        eta = per * (self.total - self.done)
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        text = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} {self.label}, {per:.2f} s/{self.label[:-1]}, "
                f"ETA {eta:.0f} s")
        if self.tty:
            self.stream.write("\r\x1b[K" + text + ("\n" if self.done >= self.total else ""))
            self.stream.flush()
        else:
            decile = (10 * self.done) // max(self.total, 1)
            if decile != self._last_decile or self.done >= self.total:
                self._last_decile = decile
                self.stream.write(text + "\n")
                self.stream.flush()


# ----------------------------------------------------------------------------- executors
def _dask_client(executor: str) -> Any:
    address = executor[len("dask://"):]
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--executor", executor, "needs dask.distributed (pip install 'dask[distributed]')") from None
    try:  # the address is not empty: run_problems checked it
        return Client(f"tcp://{address}", timeout=10)  # the default client while the sweep runs (as_completed needs it)
    except (OSError, TimeoutError) as exc:
        raise ConfigError("--executor", executor, f"no Dask scheduler answers there ({exc})") from None


def realtime_parallelism(jobs: int, cpus: int | None = None) -> int:
    """Realtime cells at once: at most cpus // 4 (a run keeps about three processes busy), at least 1."""
    cpus = cpus if cpus is not None else (os.cpu_count() or 1)
    return max(1, min(jobs, cpus // 4))


def realtime_jobs_note(jobs: int, cpus: int | None = None) -> str | None:
    """The line saying why a realtime sweep runs fewer cells at once than ``jobs`` (None when it does not)."""
    cpus = cpus if cpus is not None else (os.cpu_count() or 1)
    workers = realtime_parallelism(jobs, cpus)
    if workers >= jobs:
        return None
    return (f"--jobs {jobs} clamped to {workers}: a realtime run keeps about three processes busy, so {cpus} CPU(s) "
            f"run at most max(1, cpus // 4) = {workers} at once")


def _ignore_sigint() -> None:
    """A pool worker's initializer: Ctrl-C (sent to the whole process group) stops the sweep in its
    parent, which keeps the rows; a worker finishes its cell quietly instead of dying with a traceback."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def execute(spec: SweepSpec, cells: Sequence[Cell], out_dir: Path, jobs: int, executor: str,
            on_row: Callable[[int, dict[str, Any]], None]) -> None:
    """Run every cell on the chosen executor; ``on_row(cell index, row)`` is called as each row arrives
    (the rows are the caller's: it keeps them). An exception here (KeyboardInterrupt included) cancels
    the cells not started and returns at once."""
    payloads = [_payload(spec, c, str(out_dir)) for c in cells]
    problems = run_problems(jobs, executor, spec.mode)
    if problems:
        raise ConfigError.collect(problems)
    if executor.startswith("dask://"):
        client = _dask_client(executor)
        try:
            futures = client.map(_run_cell_payload, payloads, pure=False)
            index = {f.key: c.index for f, c in zip(futures, cells)}
            from distributed import as_completed as dask_completed

            for fut in dask_completed(futures):
                on_row(index[fut.key], fut.result())
        finally:
            client.close()
    else:
        workers = jobs if spec.mode == "lockstep" else realtime_parallelism(jobs)
        if workers <= 1:
            for c, p in zip(cells, payloads):
                on_row(c.index, _run_cell_payload(p))
        else:
            pool: ProcessPoolExecutor | ThreadPoolExecutor = (
                ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint) if spec.mode == "lockstep"
                else ThreadPoolExecutor(max_workers=workers))
            futs: dict[Future[dict[str, Any]], int] = {}  # filled in the try: an interrupt may come mid-submit
            try:
                for c, p in zip(cells, payloads):
                    futs[pool.submit(_run_cell_payload, p)] = c.index
                for fut in as_completed(futs):
                    on_row(futs[fut], fut.result())
            except BaseException:
                # cancelled here, not only by shutdown(cancel_futures=True): that leaves it to the pool's
                # manager thread, which skips it when the executor is collected first (as it is once this
                # exception unwinds), and then ran every remaining cell in the background
                for f in futs:
                    f.cancel()  # False for the cells running or already in the call queue: they end theirs
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown()


# ----------------------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    rows: list[dict[str, Any]]
    theory: dict[str, Any]
    breakdown: list[dict[str, Any]]
    sweep_json: Path
    map_png: Path | None
    wall_time_s: float
    extra: dict[str, Any] = field(default_factory=dict)
    removed_map: Path | None = None
    """A stability_map.png of an earlier sweep removed from DIR (``draw_map=False``: it would not match sweep.json)."""

    def to_json(self) -> dict[str, Any]:
        return {"rows": self.rows, "theory": self.theory, "breakdown": self.breakdown}


def theory_lines(base: Scenario) -> dict[str, Any]:
    """Theorem 1's h_max and the continuous-delay margin for the base gains (they do not depend on h)."""
    from controller.theory.margin import exact_delay_margin
    from controller.theory.theorem1 import theorem1_h_max
    from harness.scenario.build import law_config

    cfg = law_config(base)
    k1, k2 = np.asarray(cfg.k1_matrix), np.asarray(cfg.k2_matrix)
    t1 = theorem1_h_max(k1, k2).h_max_s
    try:
        margin = exact_delay_margin(k1, k2)
    except ConfigError:
        margin = None
    return {"theorem1_h_max_s": t1, "continuous_delay_margin_s": margin,
            "paper_bound_rule": "TDC: max sampling interval + max loop latency <= Theorem 1's h_max "
                                "(the paper gives F-TDC, TARC and ASMC no bound: within_paper_bound = null)"}


def breakdown(rows: Sequence[dict[str, Any]], axis: str, theorem1_h_max_s: float | None) -> list[dict[str, Any]]:
    """Per axis value: the largest h whose every seed stayed stable below the first h that did not."""
    key = "delay_s" if axis == "delay" else "jitter_s"
    out = []
    for v in sorted({r[key] for r in rows}):
        at = [r for r in rows if r[key] == v]
        hs = sorted({r["h_s"] for r in at})
        stable_max = unstable_min = None
        for h in hs:
            ok = all(r["stable"] for r in at if r["h_s"] == h)
            if ok and unstable_min is None:
                stable_max = h
            elif not ok and stable_max is not None and unstable_min is None:
                unstable_min = h
        lat = [r["latency_p50_s"] for r in at if r.get("latency_p50_s") is not None and r["h_s"] in (stable_max, unstable_min)]
        lat_m = float(np.median(lat)) if lat else None
        bnd = [r["sampled_boundary_h_s"] for r in at if r.get("sampled_boundary_h_s") is not None]
        out.append({key: v, "measured_h_stable_max_s": stable_max, "measured_h_unstable_min_s": unstable_min,
                    "latency_p50_s_there": lat_m,
                    "sampled_boundary_h_s": float(np.median(bnd)) if bnd else None,
                    "theorem1_h_s": None if (theorem1_h_max_s is None or lat_m is None) else theorem1_h_max_s - lat_m})
    return out


def basis_spec(base: Scenario) -> Any:
    """The exact loop the map and the latency boundary use (TARC: its F-TDC loop, as theory_check)."""
    from harness.theory_sampled import loop_spec, scenario_with_flags

    sc = scenario_with_flags(base, controller="ftdc") if base.controller.kind == "tarc" else base
    return loop_spec(sc, latency_s=0.0)[0]


def exact_latency_boundary(base: Scenario, h_s: float, d_hi_s: float = 0.2, rel_tol: float = 0.005) -> float | None:
    """The largest loop latency at which the exact loop at h is stable (ρ < 1 from d = 0 up to it),
    by bisection; None when unstable at d = 0, d_hi_s when stable up to it."""
    from controller.theory.sampled import spectral_radius

    spec = basis_spec(base)

    def stable(d: float) -> bool:
        return spectral_radius(spec, h_s, d) < 1.0

    if not stable(0.0):
        return None
    grid = list(np.linspace(0.0, d_hi_s, 81))
    for a, b in zip(grid, grid[1:]):
        if not stable(b):
            lo, hi = a, b
            while hi - lo > rel_tol * max(hi, 1e-4):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if stable(mid) else (lo, mid)
            return float(lo)
    return d_hi_s


def latency_breakdown(rows: Sequence[dict[str, Any]], base: Scenario, theory: dict[str, Any]) -> list[dict[str, Any]]:
    """Per h: the measured loop latency (p99) of the last stable run below the first unstable one, in
    order of link delay (or jitter), beside the exact boundary latency and Theorem 1's h_max − h."""
    out = []
    t1, margin = theory.get("theorem1_h_max_s"), theory.get("continuous_delay_margin_s")
    for h in sorted({r["h_s"] for r in rows}):
        at = sorted((r for r in rows if r["h_s"] == h), key=lambda r: (r["delay_s"], r["jitter_s"], r["seed"]))
        last_ok = first_bad = None
        for r in at:
            if r["stable"] and first_bad is None:
                last_ok = r
            elif not r["stable"] and first_bad is None:
                first_bad = r
        exact = exact_latency_boundary(base.with_overrides({"h_s": h}), h)
        out.append({"h_s": h,
                    "measured_stable_latency_p99_s": None if last_ok is None else last_ok["latency_p99_s"],
                    "measured_unstable_latency_p99_s": None if first_bad is None else first_bad["latency_p99_s"],
                    "exact_boundary_latency_s": exact,
                    "theorem1_latency_s": None if t1 is None else t1 - h,
                    "continuous_margin_latency_s": None if margin is None else margin - h})
    return out


def check_sweep(spec: SweepSpec, out_dir: str | Path) -> None:
    """Everything ``run_sweep`` refuses of the grid and of DIR before it starts (ConfigError): the
    spec (``SweepSpec.check``), the links' trace files and, in realtime, runs of this grid's cells
    already in DIR/runs (a run never overwrites one). Reads DIR only."""
    from harness.run.links import check_trace_files
    from harness.run.orchestrator import earlier_run_files

    spec.check()
    check_trace_files(spec.base)  # as `run` and its --plan read them: each problem under its link's name
    if spec.mode == "realtime":
        runs = Path(out_dir).resolve() / "runs"
        earlier = [c.name for c in spec.cells() if earlier_run_files(runs / c.name)]
        if earlier:
            raise ConfigError("--out", str(Path(out_dir).resolve()), f"holds the runs of an earlier realtime sweep "
                                                                     f"({len(earlier)} of this grid's cells, e.g. "
                                                                     f"runs/{earlier[0]}): a run never overwrites one; "
                                                                     f"choose another --out or remove {runs}")


class SweepInterrupted(TarcHilError):
    """A sweep stopped by SIGINT/SIGTERM: the rows of the cells that finished are in ``path``."""

    def __init__(self, path: Path, finished: int, cells: int, removed_map: Path | None = None) -> None:
        self.path, self.finished, self.cells = path, finished, cells
        super().__init__(f"interrupted after {finished} of {cells} cells: their rows are in {path} (\"interrupted\": "
                         "the grid is incomplete, so it has no breakdown and no map"
                         + (f"; the earlier sweep's {removed_map.name} was removed" if removed_map else "")
                         + "); the same command with --resume runs the rest (lockstep)")


def scenario_digest(base: Scenario) -> str:
    """sha256 of the sweep's base scenario (its JSON, keys sorted): a resumed sweep must have the same."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(base.model_dump(mode="json"), sort_keys=True).encode("utf-8")).hexdigest()


def resumed_rows(spec: SweepSpec, path: Path) -> dict[int, dict[str, Any]]:
    """Cell index -> row of the cells an interrupted sweep of this very grid finished (``path``: its
    sweep.json); ConfigError when there is none to resume, or it was another grid or scenario."""
    import json

    flag = "--resume"
    if spec.mode != "lockstep":
        raise ConfigError(flag, spec.mode, "resumes lockstep sweeps only (a realtime cell cut short left a run "
                                           "directory of its own: start the realtime sweep again in a fresh --out)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(flag, str(path), "no sweep.json there to resume") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(flag, str(path), f"cannot read it as a sweep: {exc}") from None
    partial = doc.get("interrupted") if isinstance(doc, dict) else None
    if not isinstance(partial, dict):
        raise ConfigError(flag, str(path), "holds no interrupted sweep (a complete one, or none): nothing to resume")
    differs = sorted(k for k, v in spec.describe().items() if doc.get("sweep", {}).get(k) != v)
    if partial.get("scenario_sha256") != scenario_digest(spec.base):
        differs.append("scenario")
    if differs:
        raise ConfigError(flag, str(path), f"was made by another sweep (differs in: {', '.join(differs)}): resume "
                                           "with the flags and scenario it was started with")
    indices, rows, n_cells = partial.get("finished_cells"), doc.get("rows"), len(spec.cells())
    if not (isinstance(indices, list) and isinstance(rows, list) and len(indices) == len(rows)
            and all(isinstance(i, int) and 0 <= i < n_cells for i in indices)):
        raise ConfigError(flag, str(path), "its interrupted.finished_cells do not match its rows: not resumable")
    return dict(zip(indices, rows))


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    """``path`` replaced whole (a temporary file renamed over it): a signal while writing leaves the old
    file or the new one, never half of one."""
    import json

    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # gone once renamed; a write cut short leaves none behind


def _with_paper_bound(rows: list[dict[str, Any]], h_max: float | None) -> list[dict[str, Any]]:
    """TDC rows: within_paper_bound = max interval + max loop latency <= Theorem 1's h_max."""
    for r in rows:
        if r["controller"] == "tdc" and h_max is not None and r["interval_max_s"] is not None \
                and r["latency_max_s"] is not None:
            r["within_paper_bound"] = bool(r["interval_max_s"] + r["latency_max_s"] <= h_max)
    return rows


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, jobs: int = 1, executor: str = "local",
              progress: TextIO | None = None, draw_map: bool = True, resume: bool = False) -> SweepResult:
    """Run the grid, write DIR/sweep.json and DIR/stability_map.png (module docstring).

    ``draw_map=False`` removes a stability_map.png already in DIR once sweep.json is written (it
    belonged to an earlier sweep): ``SweepResult.removed_map`` names it. ``resume``: DIR/sweep.json
    holds an interrupted sweep of this grid (``resumed_rows``); only the cells it did not finish run."""
    from harness.run.orchestrator import prepare_out_dir

    problems = spec.problems() + run_problems(jobs, executor, spec.mode)
    if problems:
        raise ConfigError.collect(problems)
    finished = resumed_rows(spec, Path(out_dir) / "sweep.json") if resume else {}  # refused before DIR is touched
    check_sweep(spec, out_dir)
    out = prepare_out_dir(Path(out_dir))
    wall0 = time.monotonic()
    cells = spec.cells()
    path = out / "sweep.json"
    map_path = out / "stability_map.png"
    theory = theory_lines(spec.base)
    bar = ProgressBar(len(cells), progress)
    bar.done = bar.resumed = len(finished)

    def on_row(index: int, row: dict[str, Any]) -> None:
        finished[index] = row
        bar.advance()

    h_max = theory["theorem1_h_max_s"]
    written = earlier_map_gone = False
    png = removed = None
    try:
        execute(spec, [c for c in cells if c.index not in finished], out, jobs, executor, on_row)
        rows = _with_paper_bound([finished[c.index] for c in cells], h_max)
        br = breakdown(rows, spec.axis, h_max)
        doc = {"rows": rows, "sweep": spec.describe(), "theory": theory, "breakdown": br,
               "breakdown_latency": latency_breakdown(rows, spec.base, theory)}
        if map_path.exists():  # an earlier sweep's map would not match the new sweep.json: gone first
            map_path.unlink()
            earlier_map_gone = True
            removed = None if draw_map else map_path
        _write_json(path, doc)
        written = True
        if draw_map:
            from harness.report.sweep_map import draw_sweep_map

            png = draw_sweep_map(spec, rows, theory, map_path)
    except KeyboardInterrupt:
        if written:
            map_path.unlink(missing_ok=True)  # half drawn: it would not match sweep.json
            raise TarcHilError(f"interrupted while drawing {map_path}: {path} is complete ({len(cells)} rows); no map "
                               "was drawn") from None
        kept = [c.index for c in cells if c.index in finished]  # every cell, when only the writing was cut short
        done = _with_paper_bound([finished[i] for i in kept], h_max)
        partial = {"rows": done, "sweep": spec.describe(), "theory": theory,
                   "interrupted": {"cells": len(cells), "finished": len(done), "finished_cells": kept,
                                   "scenario_sha256": scenario_digest(spec.base)}}
        _write_json(path, partial)
        stale = map_path.exists()
        if stale:
            map_path.unlink()
        raise SweepInterrupted(path, len(done), len(cells), map_path if stale or earlier_map_gone else None) from None
    return SweepResult(rows, theory, br, path, png, time.monotonic() - wall0, removed_map=removed)


def sweep_table(result: SweepResult, axis: str) -> str:
    """Text table of the rows (one line per cell and seed)."""
    key = "delay_s" if axis == "delay" else "jitter_s"
    head = f"{'h ms':>7} {axis + ' ms':>9} {'seed':>4}  {'verdict':<7} {'uub':<5} {'region':<6} {'paper':<5} " \
           f"{'rms e rad':>10} {'lat p99 ms':>10}"
    lines = [head]
    for r in result.rows:
        def b(v: Any) -> str:
            return "-" if v is None else ("yes" if v else "no")
        rms = "-" if r["rms_tracking_error_rad"] is None else f"{r['rms_tracking_error_rad']:.4g}"
        lat = "-" if r["latency_p99_s"] is None else f"{1e3 * r['latency_p99_s']:.2f}"
        lines.append(f"{1e3 * r['h_s']:>7.2f} {1e3 * r[key]:>9.2f} {r['seed']:>4}  {r['verdict']:<7} {b(r['uub']):<5} "
                     f"{b(r['within_sampled_region']):<6} {b(r['within_paper_bound']):<5} {rms:>10} {lat:>10}")
    return "\n".join(lines)

