"""`tarc-hil bench lockstep`: lockstep speed beside the in-process ``sim``, measured in the same run.

Speed = simulated seconds per second of CPU time of this process (one core: a lockstep run is
single-threaded) and per wall second, best of ``repeats``, for the default scenario:

- ``sim``: ``harness.sim.run_sim`` (plant, law and reference in one loop: the baseline);
- ``lockstep``: ``harness.run.lockstep.run_lockstep`` — the plant and controller node classes over
  the in-memory transport, judged by the same summary as a real run;
- ``lockstep+link0``: the same with the link node in the loop on both directions, no impairment;
- ``lockstep+link``: the link impairing both directions (5 ms ± 1 ms normal jitter, 1 % loss);
- ``lockstep+hook``: the same impairment by the MemoryBus delay hook (no link node: what sweeps run);
- ``sim/python``, ``lockstep/python``: ``sim`` and ``lockstep`` with the plant's Python RK4 substeps
  (``TARC_HIL_PLANT_CORE=python``) where the C core is built and used by the rows above: what the
  compiled core buys, in the same run.

The floor: what no lockstep run of this design can go below — sim's CPU time (the same plant, law
and reference) plus building each message of the lockstep run again with its wire model
(validated, as a node builds it) and encoding it (the bytes a put carries); nothing else (no
transport, node logic, decoding or evaluation). Its speed bounds the lockstep rows from above.

``profile=True`` adds where the lockstep run's time goes: the self time of every function (cProfile)
summed by part of the code (plant physics, law, codec and validation, transport and scheduler,
node logic, evaluation, numpy, other).
"""

from __future__ import annotations

import contextlib
import cProfile
import os
import platform
import pstats
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from controller.errors import ConfigError
from harness.evaluate.source import Received
from harness.scenario import Scenario
from harness.wire.codec import encode, forget_decoded
from plant_emulator.plant import PLANT_CORE_ENV, plant_core
from plant_emulator.reference import forget_references

GOAL_SPEED = 100.0
"""The goal (issue 9): lockstep at >= 100 simulated seconds per second of one core."""

LINK_ZERO = {"name": "bench0", "direction": "both"}
LINK_IMPAIRED = {"name": "bench", "direction": "both", "delay_s": 0.005, "jitter_s": 0.001, "jitter_dist": "normal",
                 "loss_pct": 1.0}

_PARTS = (
    ("plant physics", ("plant_emulator/",)),
    ("law", ("controller/",)),
    ("codec + validation", ("harness/wire/", "json/", "pydantic", "<method 'validate_python'", "<method 'to_json'",
                            "<built-in method loads>", "<built-in method dumps>")),
    ("transport + scheduler", ("harness/transport/",)),
    ("link node + models", ("harness/nodes/link.py", "harness/impairment/")),
    ("node logic", ("harness/nodes/",)),
    ("evaluation", ("harness/evaluate/", "harness/run/lockstep.py")),
    ("numpy", ("numpy",)),
)


PYTHON_CORE = "python"


@contextlib.contextmanager
def _core(name: str | None) -> Iterator[None]:
    """Plants built inside run the RK4 core ``name`` (None: the default), as TARC_HIL_PLANT_CORE says."""
    if name is None:
        yield
        return
    before = os.environ.get(PLANT_CORE_ENV)
    os.environ[PLANT_CORE_ENV] = name
    try:
        yield
    finally:
        if before is None:
            del os.environ[PLANT_CORE_ENV]
        else:
            os.environ[PLANT_CORE_ENV] = before


def _cold() -> None:
    """What a run in a fresh process would not find: the kept references (and their samples) and the
    kept decoded messages of the runs before."""
    forget_references()
    forget_decoded()


def _timed(fn: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    best_wall, best_cpu, out = float("inf"), float("inf"), None
    for _ in range(repeats):
        _cold()
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu, out


def time_parts(fn: Callable[[], Any]) -> list[dict[str, Any]]:
    """Self time of ``fn``'s functions by part of the code (module docstring), largest first."""
    prof = cProfile.Profile()
    _cold()
    prof.runcall(fn)
    stats = pstats.Stats(prof)
    totals: dict[str, float] = {}
    grand = 0.0
    for (filename, _line, name), (_cc, _nc, tottime, _ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        where = f"{filename}:{name}"
        part = next((p for p, marks in _PARTS if any(m in where for m in marks)), "other")
        totals[part] = totals.get(part, 0.0) + tottime
        grand += tottime
    return [{"part": p, "self_s": round(t, 4), "share": round(t / grand, 4) if grand else None}
            for p, t in sorted(totals.items(), key=lambda kv: -kv[1])]


def message_floor(items: Sequence[Received], repeats: int = 3) -> dict[str, Any]:
    """CPU time of building every message of ``items`` again from its fields (its model's
    validation) and encoding it, best of ``repeats`` (each model's messages timed as one block: no
    timer call per message); per model: count and µs per message."""
    groups: dict[type, list[dict[str, Any]]] = {}
    for r in items:
        groups.setdefault(type(r.msg), []).append(dict(r.msg.__dict__))
    best: dict[str, float] = {}
    for _ in range(repeats):
        for model, fields in groups.items():
            c0 = time.process_time()
            for f in fields:
                encode(model(**f))
            spent = time.process_time() - c0
            best[model.__name__] = min(best.get(model.__name__, float("inf")), spent)
    ordered = sorted(groups.items(), key=lambda kv: -len(kv[1]))
    return {"messages": len(items), "cpu_s": round(sum(best.values()), 4),
            "models": {m.__name__: {"count": len(f), "us_per_message": round(1e6 * best[m.__name__] / len(f), 2)}
                       for m, f in ordered}}


def bench_lockstep(duration_s: float = 20.0, repeats: int = 3, profile: bool = False) -> dict[str, Any]:
    """The rows of the module docstring; ``speed_cpu`` = simulated s per CPU s, ``vs_sim`` its ratio to sim's."""
    from harness.run.lockstep import run_lockstep
    from harness.sim import run_sim, sim_steps

    if not (duration_s >= 1.0):
        raise ConfigError("--duration", duration_s, "must be >= 1 simulated second")
    if repeats < 1:
        raise ConfigError("--repeats", repeats, "must be >= 1")
    try:
        base = Scenario(duration_s=duration_s)  # inf: the scenario's rule, named by the flag
        sim_steps(base)  # the sim row's bound, checked before the warm-up run
    except ConfigError as exc:
        raise ConfigError("--duration", duration_s, exc.rule) from None
    run_lockstep(Scenario(duration_s=0.5, links=[LINK_IMPAIRED]))  # imports, caches (schemas, netem tables) untimed
    cases: list[tuple[str, Callable[[], Any]]] = [
        ("sim", lambda: run_sim(base)),
        ("lockstep", lambda: run_lockstep(base)),
        ("lockstep+link0", lambda: run_lockstep(base.with_overrides({"links": [LINK_ZERO]}))),
        ("lockstep+link", lambda: run_lockstep(base.with_overrides({"links": [LINK_IMPAIRED]}))),
        ("lockstep+hook", lambda: run_lockstep(base.with_overrides({"links": [LINK_IMPAIRED]}), links="hook")),
    ]
    core = plant_core()
    if core == "c":
        cases += [("sim/python", lambda: run_sim(base)), ("lockstep/python", lambda: run_lockstep(base))]
    rows: list[dict[str, Any]] = []
    lockstep_items: Sequence[Received] = ()
    for name, fn in cases:
        with _core(PYTHON_CORE if name.endswith("/python") else None):
            wall, cpu, out = _timed(fn, repeats)
        is_sim = name.startswith("sim")
        verdict = ("diverged" if out.diverged else "bounded") if is_sim else out.summary.verdict
        rows.append({"name": name, "simulated_s": duration_s, "wall_s": round(wall, 4), "cpu_s": round(cpu, 4),
                     "speed_wall": round(duration_s / wall, 2), "speed_cpu": round(duration_s / cpu, 2),
                     "verdict": verdict, "plant_core": PYTHON_CORE if name.endswith("/python") else core})
        if name == "lockstep":
            lockstep_items = out.source.items
    sim_speed = rows[0]["speed_cpu"]
    for r in rows:
        r["vs_sim"] = round(r["speed_cpu"] / sim_speed, 3) if sim_speed else None
    msgs = message_floor(lockstep_items, repeats)
    floor_cpu = rows[0]["cpu_s"] + msgs["cpu_s"]
    floor = {"sim_cpu_s": rows[0]["cpu_s"], "messages": msgs, "cpu_s": round(floor_cpu, 4),
             "speed_cpu": round(duration_s / floor_cpu, 2)}
    res: dict[str, Any] = {
        "benchmark": "lockstep", "scenario": "default (pioneer3dx figure-8, TARC, h = 10 ms, sensing 200 Hz)",
        "duration_s": duration_s, "repeats": repeats, "goal_speed_cpu": GOAL_SPEED, "plant_core": core,
        "goal_met": rows[1]["speed_cpu"] >= GOAL_SPEED,
        "python": platform.python_version(), "machine": platform.machine(), "rows": rows,
        "floor": floor, "goal_reachable": floor["speed_cpu"] >= GOAL_SPEED,
    }
    if profile:
        res["profile_lockstep"] = time_parts(lambda: run_lockstep(base))
        res["profile_sim"] = time_parts(lambda: run_sim(base))
    return res


def format_lockstep_bench(res: dict[str, Any]) -> str:
    """Text of ``bench_lockstep``'s result."""
    lines = [f"lockstep speed, {res['scenario']}, {res['duration_s']:g} simulated s, best of {res['repeats']} "
             f"(python {res['python']}, {res['machine']}, plant core {res['plant_core']})",
             f"{'case':<16} {'wall s':>8} {'cpu s':>8} {'sim s / wall s':>15} {'sim s / cpu s':>14} {'vs sim':>7}  verdict"]
    for r in res["rows"]:
        lines.append(f"{r['name']:<16} {r['wall_s']:>8.3f} {r['cpu_s']:>8.3f} {r['speed_wall']:>15.1f} "
                     f"{r['speed_cpu']:>14.1f} {r['vs_sim']:>7.3f}  {r['verdict']}")
    fl = res["floor"]
    msgs = fl["messages"]
    lines.append(f"floor: sim {fl['sim_cpu_s']:.3f} s + building and encoding the lockstep run's {msgs['messages']} "
                 f"messages again {msgs['cpu_s']:.3f} s = {fl['cpu_s']:.3f} s: at most {fl['speed_cpu']:.1f} "
                 f"simulated s per CPU s for a lockstep run with these messages")
    lines.append("  " + ", ".join(f"{name} {m['count']} x {m['us_per_message']:.1f} us"
                                  for name, m in msgs["models"].items()))
    lines.append(f"goal: lockstep >= {res['goal_speed_cpu']:g} simulated s per CPU s: "
                 f"{'met' if res['goal_met'] else 'not met'}"
                 f"{'' if res['goal_reachable'] else ' (above the floor: out of reach of these messages)'}")
    for key, title in (("profile_lockstep", "lockstep"), ("profile_sim", "sim")):
        if key in res:
            lines.append(f"where the time goes ({title}, self time by part):")
            for p in res[key]:
                lines.append(f"  {p['part']:<24} {p['self_s']:>8.3f} s  {100 * (p['share'] or 0):5.1f} %")
    return "\n".join(lines)
