"""`tarc-hil bench lockstep` on a short scenario: every row measured, the plant core of each named."""

from __future__ import annotations

import math
import os

import pytest

import plant_emulator.plant as plant_mod
from controller.errors import ConfigError
from harness.bench.lockstep import bench_lockstep, format_lockstep_bench, message_floor


def test_bench_lockstep_rows_and_the_python_core_beside_the_c_core() -> None:
    before = os.environ.get(plant_mod.PLANT_CORE_ENV)
    res = bench_lockstep(duration_s=1.0, repeats=1)
    assert os.environ.get(plant_mod.PLANT_CORE_ENV) == before  # the A/B rows restore the choice
    rows = {r["name"]: r for r in res["rows"]}
    base = ["sim", "lockstep", "lockstep+link0", "lockstep+link", "lockstep+hook"]
    built = plant_mod._native is not None
    assert list(rows) == base + (["sim/python", "lockstep/python"] if built else [])
    assert res["plant_core"] == ("c" if built else "python")
    for name, r in rows.items():
        assert r["cpu_s"] > 0 and r["speed_cpu"] == pytest.approx(1.0 / r["cpu_s"], rel=0.01)
        assert r["plant_core"] == ("python" if name.endswith("/python") else res["plant_core"])
    assert rows["sim"]["verdict"] == "bounded" and rows["lockstep"]["verdict"] == "pass"
    if built:  # the same physics bit for bit: the same outcome
        assert rows["sim/python"]["verdict"] == "bounded" and rows["lockstep/python"]["verdict"] == "pass"
    assert res["goal_met"] is (rows["lockstep"]["speed_cpu"] >= res["goal_speed_cpu"])
    floor = res["floor"]  # sim's time plus the lockstep run's messages built and encoded again
    assert floor["sim_cpu_s"] == rows["sim"]["cpu_s"]
    assert floor["cpu_s"] == pytest.approx(rows["sim"]["cpu_s"] + floor["messages"]["cpu_s"], abs=1e-3)
    models = floor["messages"]["models"]
    assert sum(m["count"] for m in models.values()) == floor["messages"]["messages"] > 0
    assert {"WheelSensors", "TorqueCommand", "PlantTruth", "ControllerTelemetry", "CommandApplied"} <= set(models)
    assert res["goal_reachable"] is (floor["speed_cpu"] >= res["goal_speed_cpu"])
    text = format_lockstep_bench(res)
    assert f"plant core {res['plant_core']}" in text and "lockstep+hook" in text
    assert f"run's {floor['messages']['messages']} messages" in text and "WheelSensors" in text


def test_message_floor_builds_and_encodes_each_message_once_per_repeat() -> None:
    """Every message of a lockstep run is built again from its fields and encoded: counted by model."""
    from harness.run.lockstep import run_lockstep
    from harness.scenario import Scenario

    items = run_lockstep(Scenario(duration_s=0.2)).source.items
    res = message_floor(items, repeats=2)
    assert res["messages"] == len(items)
    for name, m in res["models"].items():
        assert m["count"] == sum(type(r.msg).__name__ == name for r in items) and m["us_per_message"] > 0
    assert res["cpu_s"] >= 0


def test_bench_lockstep_refuses_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="--duration"):
        bench_lockstep(duration_s=0.5)
    with pytest.raises(ConfigError, match="--repeats"):
        bench_lockstep(duration_s=1.0, repeats=0)
    with pytest.raises(ConfigError, match=r"--duration=1000000000\.0: is 100000000000 steps of h_s = 0\.01 s"):
        bench_lockstep(duration_s=1e9)  # refused before the warm-up run, naming the flag
    with pytest.raises(ConfigError, match=r"^--duration=inf: run length must be a finite number > 0 s"):
        bench_lockstep(duration_s=math.inf)  # named duration_s=inf (the scenario field), not the flag given
