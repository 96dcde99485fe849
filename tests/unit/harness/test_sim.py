"""The in-process closed loop: every law on both plants, nominal and perturbed; CLI output."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.cli import main
from harness.scenario import Scenario, load_scenario
from harness.sim import compare, run_sim

LAWS = ("tarc", "ftdc", "tdc", "asmc")
from tests.conftest import REPO

ARM_SCENARIO = REPO / "scenarios" / "arm2.toml"


def scenario_for(plant: str, overrides: dict) -> Scenario:
    """The default scenario for the WMR, scenarios/arm2.toml (its gains and h) for the arm."""
    return load_scenario(ARM_SCENARIO if plant == "arm2" else None, {"plant": plant, **overrides})


def nominal(plant: str, law: str) -> Scenario:
    """No payload, friction or disturbance; start 0.2 rad off the reference on every axis."""
    plant_nominal = {"payload_kg": 0.0, "friction": {"viscous_nms_per_rad": 0.0, "coulomb_nm": 0.0},
                     "disturbance": {"amplitude_nm": 0.0}}
    ov = {"controller.kind": law, plant: plant_nominal, "duration_s": 8.0, "sim.initial_error_rad": 0.2}
    return scenario_for(plant, ov)


@pytest.mark.parametrize("plant", ["pioneer3dx", "arm2"])
@pytest.mark.parametrize("law", LAWS)
def test_every_law_converges_nominal(plant: str, law: str) -> None:
    r = run_sim(nominal(plant, law), keep_trace=True)
    assert not r.diverged
    assert r.trace is not None
    e = np.linalg.norm(r.trace.e_rad, axis=1)
    assert e[0] == pytest.approx(0.2 * np.sqrt(2), rel=1e-6)
    last_second = r.trace.t_s >= r.trace.t_s[-1] - 1.0
    assert np.max(e[last_second]) < 0.05 * e[0], f"{law} on {plant} did not converge: {np.max(e[last_second])}"


@pytest.mark.parametrize("plant", ["pioneer3dx", "arm2"])
@pytest.mark.parametrize("law", LAWS)
def test_every_law_bounded_under_payload_friction_disturbance(plant: str, law: str) -> None:
    # +10 kg on the 9 kg robot; +2 kg at the tip of the 3.5 kg arm (its joint-1 torque limit
    # holds about 3 kg against gravity, so 10 kg there would test the actuator, not the law)
    payload = 10.0 if plant == "pioneer3dx" else 2.0
    ov = {"controller.kind": law, f"{plant}.payload_kg": payload, "duration_s": 10.0,
          f"{plant}.disturbance.amplitude_nm": 0.5, f"{plant}.friction.coulomb_nm": 0.2}
    r = run_sim(scenario_for(plant, ov))
    assert not r.diverged
    assert r.max_tracking_error_rad is not None and r.max_tracking_error_rad < 1.0


def test_default_scenario_bounded_for_all_laws_and_cross_track_reported() -> None:
    results = compare(load_scenario(overrides={"duration_s": 10.0}))
    assert [r.controller for r in results] == list(LAWS)
    for r in results:
        assert not r.diverged
        assert r.rms_cross_track_m is not None and r.max_cross_track_m is not None
        assert 0.0 <= r.rms_cross_track_m <= r.max_cross_track_m < 0.5
    by = {r.controller: r for r in results}
    assert by["tarc"].final_c_hat is not None and by["asmc"].final_c_hat is not None
    assert by["tdc"].final_c_hat is None and by["ftdc"].final_c_hat is None


def test_saturated_fraction_counts_torque_at_the_limit() -> None:
    r = run_sim(load_scenario(overrides={"duration_s": 3.0, "sim.initial_error_rad": 6.0}), keep_trace=True)
    assert r.trace is not None
    limit = load_scenario().pioneer3dx.torque_limit_nm
    at_limit = np.any(np.abs(r.trace.tau_nm) >= limit, axis=1)
    assert at_limit.any() and r.saturated_fraction == pytest.approx(at_limit.mean())
    assert run_sim(load_scenario(overrides={"duration_s": 3.0})).saturated_fraction == 0.0


def test_same_seed_same_result_other_seed_differs() -> None:
    sc = load_scenario(overrides={"duration_s": 4.0})
    a, b = run_sim(sc), run_sim(sc)
    c = run_sim(sc.with_overrides({"seed": 7}))
    assert a.rms_tracking_error_rad == b.rms_tracking_error_rad
    assert a.rms_tracking_error_rad != c.rms_tracking_error_rad


REQUIRED_KEYS = {
    "controller", "plant", "h_s", "duration_s", "steps", "diverged", "rms_tracking_error_rad",
    "max_tracking_error_rad", "rms_cross_track_m", "max_cross_track_m", "rms_torque_nm",
    "max_abs_torque_nm", "final_c_hat", "wall_time_s",
}


def test_cli_sim_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--json", "--duration", "3", "--controller", "tdc", "--payload-kg", "2", "--seed", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert REQUIRED_KEYS <= set(out)
    assert out["controller"] == "tdc" and out["steps"] == 300 and out["final_c_hat"] is None


def test_cli_compare_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--compare", "--json", "--duration", "3"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["controller"] for r in rows] == list(LAWS)
    assert all(REQUIRED_KEYS <= set(r) for r in rows)


def test_cli_config_error_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--h", "-1"]) == 2
    assert "h_s=-1.0" in capsys.readouterr().err
    assert main(["sim", "--set", "controller.k2=-4"]) == 2
    assert "positive definite" in capsys.readouterr().err


def test_too_many_steps_refused_before_any_array_is_allocated(capsys: pytest.CaptureFixture[str]) -> None:
    """`sim --duration 1e9` died in a numpy MemoryError traceback (exit 1) allocating 1e11 steps of logs;
    a swept value past the bound is refused before the first run."""
    from controller.errors import ConfigError
    from harness.sim import MAX_SIM_STEPS

    with pytest.raises(ConfigError, match=r"duration_s=1000000000.0: is 100000000000 steps of h_s = 0.01 s"):
        run_sim(Scenario(duration_s=1e9))
    assert main(["sim", "--duration", "1e9"]) == 2
    err = capsys.readouterr().err
    assert f"runs at most {MAX_SIM_STEPS} steps (duration_s <= 100000 s at this h)" in err and "Traceback" not in err
    assert main(["sim", "--sweep", "duration_s=2,1e6"]) == 2
    captured = capsys.readouterr()
    assert "duration_s=1000000.0: is 100000000 steps" in captured.err and captured.out == ""


def test_cli_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert "tarc-hil" in capsys.readouterr().out
