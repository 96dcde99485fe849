"""The C core of the plants' RK4 (plant_emulator/_rk4.c) against the Python substeps: bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import plant_emulator.plant as plant_mod
from controller.errors import ConfigError
from plant_emulator.config import Arm2Config, DisturbanceConfig, FrictionConfig, Pioneer3DXConfig
from plant_emulator.plant import PLANT_CORE_ENV, Arm2, Pioneer3DX, plant_core

built = pytest.mark.skipif(plant_mod._native is None, reason="plant_emulator._rk4 not built (no C compiler at install)")

CONFIGS = {
    "pioneer3dx": lambda dist: Pioneer3DX(Pioneer3DXConfig(disturbance=dist)),
    "arm2": lambda dist: Arm2(Arm2Config(disturbance=dist)),
}
DISTURBANCES = {
    "default": DisturbanceConfig(),
    "none": DisturbanceConfig(amplitude_nm=0.0),
    "five_terms": DisturbanceConfig(amplitude_nm=1.3, frequencies_hz=[0.1, 0.5, 2.0, 7.5, 11.0]),
}


def _pair(kind: str, dist: DisturbanceConfig, monkeypatch: pytest.MonkeyPatch) -> tuple:
    monkeypatch.setenv(PLANT_CORE_ENV, "c")
    fast = CONFIGS[kind](dist)
    monkeypatch.setenv(PLANT_CORE_ENV, "python")
    ref = CONFIGS[kind](dist)
    assert (fast.core, ref.core) == ("c", "python")
    return fast, ref


def _same(a: plant_mod.PlantState, b: plant_mod.PlantState) -> bool:
    return (a.t_s == b.t_s and np.array_equal(a.q, b.q) and np.array_equal(a.qdot, b.qdot)
            and np.array_equal(a.qddot, b.qddot) and a.pose == b.pose
            and np.array_equal(a.tau_applied_nm, b.tau_applied_nm) and np.array_equal(a.saturated, b.saturated))


@built
@pytest.mark.parametrize("dist", sorted(DISTURBANCES))
@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_c_core_is_bit_for_bit_the_python_substeps(kind: str, dist: str, monkeypatch: pytest.MonkeyPatch) -> None:
    fast, ref = _pair(kind, DISTURBANCES[dist], monkeypatch)
    rng = np.random.default_rng(7)
    for p in (fast, ref):
        p.reset(t0_s=0.25, q0=[0.1, -0.4], seed=11, qdot0=[1.5, -2.0])
    # torques inside and beyond the limit, holds of zero, one and many substeps (and not multiples of one)
    for i in range(1500):
        tau = rng.uniform(-9.0, 9.0, 2)
        dt = float(rng.choice([0.0, 0.0004, 0.0005, 0.00123, 0.005, 0.01, 0.0371]))
        fast.advance(tau, dt)
        ref.advance(tau, dt)
        if i % 100 == 0:
            assert _same(fast.state, ref.state), f"step {i}: {fast.state} != {ref.state}"
    assert _same(fast.state, ref.state)
    assert np.array_equal(fast.measure_ticks(), ref.measure_ticks())
    assert not np.array_equal(fast.state.q, [0.1, -0.4])  # it moved


def test_core_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PLANT_CORE_ENV, raising=False)
    assert plant_core() == ("python" if plant_mod._native is None else "c")
    assert plant_core("python") == "python"
    with pytest.raises(ConfigError, match="TARC_HIL_PLANT_CORE.*'fortran'.*must be one of"):
        plant_core("fortran")
    monkeypatch.setenv(PLANT_CORE_ENV, "fortran")
    with pytest.raises(ConfigError, match="must be one of"):
        Pioneer3DX(Pioneer3DXConfig())
    monkeypatch.setattr(plant_mod, "_native", None)
    monkeypatch.setenv(PLANT_CORE_ENV, "c")
    with pytest.raises(ConfigError, match="not built"):
        Arm2(Arm2Config())
    monkeypatch.delenv(PLANT_CORE_ENV)
    assert Pioneer3DX(Pioneer3DXConfig(friction=FrictionConfig())).core == "python"  # not built: Python substeps


@built
def test_a_source_checkout_without_a_build_finds_the_installed_one(tmp_path: pytest.TempPathFactory) -> None:
    """python -m from the repository puts the checkout first on sys.path: its plant_emulator has no
    build, the installed package's has; that one is found (and a directory without one is passed by)."""
    import shutil
    from pathlib import Path

    installed = tmp_path / "site" / "plant_emulator"  # type: ignore[operator]
    installed.mkdir(parents=True)
    shutil.copy(plant_mod._native.__file__, installed / Path(plant_mod._native.__file__).name)
    empty = tmp_path / "checkout"  # type: ignore[operator]
    (empty / "plant_emulator").mkdir(parents=True)
    here = (empty / "plant_emulator").resolve()
    mod = plant_mod._native_from_path([str(empty), str(tmp_path / "nowhere"), str(installed.parent)], here)  # type: ignore[operator]
    assert mod is not None and Path(mod.__file__).parent == installed
    assert mod.pioneer_advance is not None
    assert plant_mod._native_from_path([str(empty)], here) is None


@built
def test_a_build_that_disagrees_with_the_python_substeps_is_not_used(monkeypatch: pytest.MonkeyPatch) -> None:
    real = plant_mod._native

    class Stale:  # an older build: its results differ in the last bit
        __file__ = "/stale/_rk4.so"

        @staticmethod
        def pioneer_advance(*args: object) -> tuple[float, ...]:
            out = real.pioneer_advance(*args)
            return (np.nextafter(out[0], np.inf), *out[1:])

        arm2_advance = staticmethod(real.arm2_advance)

    monkeypatch.setattr(plant_mod, "_native", Stale)
    monkeypatch.setattr(plant_mod, "_native_verdict", None)
    monkeypatch.delenv(PLANT_CORE_ENV, raising=False)
    assert plant_core() == "python" and plant_mod._native_verdict is False
    assert Pioneer3DX(Pioneer3DXConfig()).core == "python"
    with pytest.raises(ConfigError, match="does not give the Python substeps' results bit for bit"):
        plant_core("c")
    monkeypatch.setattr(plant_mod, "_native", real)
    monkeypatch.setattr(plant_mod, "_native_verdict", None)
    assert plant_core() == "c" and plant_mod._native_verdict is True
