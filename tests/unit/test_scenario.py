"""Scenario model: TOML loading, overrides, and errors that name the value and the rule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.config import AsmcConfig, TarcConfig, TdcConfig
from controller.errors import ConfigError
from harness.scenario import Scenario, load_scenario

REPO = Path(__file__).resolve().parents[2]


def test_defaults_are_the_documented_scenario() -> None:
    s = load_scenario()
    assert s.plant == "pioneer3dx" and s.controller.kind == "tarc"
    assert s.h_s == 0.01 and s.pioneer3dx.payload_kg == 5.0
    assert isinstance(s.law_config(np.eye(2)), TarcConfig)


def test_shipped_scenario_files_load() -> None:
    files = sorted((REPO / "scenarios").glob("*.toml"))
    assert files, "scenarios/*.toml must exist"
    for f in files:
        load_scenario(f)


def test_toml_then_overrides(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('h_s = 0.02\n[controller]\nkind = "tdc"\nk1 = [16.0, 36.0]\n', encoding="utf-8")
    s = load_scenario(f, {"controller.kind": "asmc", "duration_s": 3.0})
    assert s.h_s == 0.02 and s.duration_s == 3.0 and s.controller.kind == "asmc"
    cfg = s.law_config(np.eye(2))
    assert isinstance(cfg, AsmcConfig)
    np.testing.assert_allclose(cfg.k1_matrix, np.diag([16.0, 36.0]))
    assert isinstance(load_scenario(f).law_config(np.eye(2)), TdcConfig)


def test_auto_estimator_window_follows_h() -> None:
    s = load_scenario(overrides={"h_s": 0.05})
    assert s.law_config(np.eye(2)).estimator.window_s == pytest.approx(0.125)
    assert load_scenario().law_config(np.eye(2)).estimator.window_s == pytest.approx(0.025)


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"h_s": -0.01}, "h_s=-0.01"),
        ({"h_s": 50.0}, "must not exceed duration_s"),
        ({"controller.k1": -3.0}, "positive definite"),
        ({"controller.k1": [[1.0, 2.0], [0.0, 1.0]]}, "symmetric"),
        ({"controller.kind": "pid"}, "controller.kind"),
        ({"controller.estimator.window_s": 0.001}, "window"),
        ({"controller.estimator.lam": 1}, "lam=1"),
        ({"no_such_field": 1}, "no_such_field"),
        ({"rig": "bad rig!"}, "rig"),
    ],
)
def test_invalid_values_name_value_and_rule(overrides: dict, needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides=overrides)
    assert needle in str(info.value)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="readable"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("h_s = = 1", encoding="utf-8")
    with pytest.raises(ConfigError, match="valid TOML"):
        load_scenario(bad)


def test_frozen() -> None:
    s = Scenario()
    with pytest.raises(Exception):
        s.h_s = 0.5  # type: ignore[misc]
