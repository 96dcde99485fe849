"""Scenario model: TOML loading, overrides, and errors that name the value and the rule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.config import AsmcConfig, TarcConfig, TdcConfig
from controller.errors import ConfigError
from harness.scenario import Scenario, load_scenario

from tests.conftest import REPO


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


def test_a_dotted_key_into_a_list_names_the_key_instead_of_replacing_the_list(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('[[links]]\nname = "wan"\ndelay_s = 0.01\n', encoding="utf-8")
    for key in ("links.0.delay_s", "links.wan.delay_s"):
        with pytest.raises(ConfigError) as info:
            load_scenario(f, {key: 0.02})
        assert info.value.name == key and info.value.value == 0.02
        assert "links is a list (1 entries" in info.value.rule and "cannot reach into it" in info.value.rule
    assert load_scenario(f, {"links": [{"name": "lan", "delay_s": 0.002}]}).links[0].name == "lan"  # the whole list
    with pytest.raises(ConfigError, match=r"links is a list \(0 entries"):  # a scenario without [[links]]
        load_scenario(overrides={"links.0.delay_s": 0.02})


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


def test_one_set_of_law_defaults() -> None:
    """Regression: the scenario's law defaults and the control core's were two different sets."""
    from controller.config import AsmcParams, TarcParams

    tarc = Scenario().law_config(np.eye(2))
    for name in TarcParams.model_fields:
        assert getattr(tarc, name) == getattr(TarcConfig(), name), name
    asmc = Scenario(controller={"kind": "asmc"}).law_config(np.eye(2))
    for name in AsmcParams.model_fields:
        assert getattr(asmc, name) == getattr(AsmcConfig(), name), name
    assert TarcConfig().q_lyap == 100.0 and AsmcConfig().lambda_s == 40.0 and AsmcConfig().epsilon == 1.0
    assert tarc.estimator_window_s == TarcConfig(h_s=0.01).estimator_window_s == pytest.approx(0.025)


AUTO_FIELDS = ("transport.controller_phase_s", "transport.watchdog_s", "transport.max_measurement_age_s",
               "controller.estimator.window_s", "verdict.max_effective_delay_s", "controller.torque_limit_nm")


def _get(s: Scenario, dotted: str):
    node = s
    for part in dotted.split("."):
        node = getattr(node, part)
    return node


def test_resolved_writes_every_auto_value_once() -> None:
    s = Scenario()
    assert all(_get(s, f) is None for f in AUTO_FIELDS)
    r = s.resolved()
    assert r.is_resolved and r.resolved() == r
    assert [_get(r, f) for f in AUTO_FIELDS] == [0.001, 0.1, 0.05, pytest.approx(0.025), 0.1, 6.0]
    # overrides apply to the user's model: a new h re-derives the auto values
    r2 = s.with_overrides({"h_s": 0.04}).resolved()
    assert [_get(r2, f) for f in AUTO_FIELDS] == [0.001, pytest.approx(0.2), pytest.approx(0.2), pytest.approx(0.1),
                                                  pytest.approx(0.4), 6.0]


def test_duration_must_be_finite_and_every_problem_is_reported() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={"duration_s": float("inf"), "h_s": -1.0})
    text = str(info.value)
    assert "duration_s=inf" in text and "h_s=-1.0" in text
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={"controller.k1": "x", "pioneer3dx.payload_kg": -1.0})
    assert "controller.k1='x'" in str(info.value) and "pioneer3dx.payload_kg=-1.0" in str(info.value)
    assert ".float" not in str(info.value)


@pytest.mark.parametrize("key", ["pioneer3dx.payload_kg", "pioneer3dx.friction.coulomb_nm", "arm2.payload_kg",
                                 "path.speed_mps", "path.ramp_s", "controller.asmc.lambda_s", "controller.tarc.c_hat0",
                                 "controller.torque_limit_nm", "sim.transient_s", "transport.start_timeout_s",
                                 "transport.watchdog_s"])
@pytest.mark.parametrize("value", [float("inf"), float("nan")])
def test_physical_parameters_gains_and_times_must_be_finite(key: str, value: float) -> None:
    """inf and NaN in a plant parameter, a gain or a time are refused, naming the value (an inf path
    speed or ramp crashed the reference, an inf start timeout the nodes, a NaN λ ran); the verdict's
    thresholds may be inf (no limit)."""
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={key: value})
    assert f"{key}={value}" in str(info.value) and "finite" in str(info.value)
    assert load_scenario(overrides={"verdict.max_cross_track_m": float("inf")}).verdict.max_cross_track_m == float("inf")


@pytest.mark.parametrize("key", ["verdict.max_cross_track_m", "verdict.heartbeat_timeout_s",
                                 "verdict.max_saturated_fraction", "verdict.max_effective_delay_s"])
def test_a_nan_verdict_threshold_is_refused_as_nan(key: str) -> None:
    """nan is no threshold: refused as such, not as breaking a bound ("greater than 0", "less than or
    equal to 1": nan compares false with every bound)."""
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={key: float("nan")})
    assert str(info.value).endswith(f"{key}=nan: must be a number, not nan"), str(info.value)


def test_messages_show_zero_not_minus_zero() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={"controller.k1": [[-3.0, -0.0], [-0.0, -3.0]]})
    assert "-0.0" not in str(info.value) and "controller.k1=[[-3.0, 0.0], [0.0, -3.0]]" in str(info.value)


@pytest.mark.parametrize("priority", [-1, 100])
def test_realtime_priority_outside_0_to_99_is_refused_naming_value_and_rule(priority: int) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={"transport.realtime_priority": priority})
    assert str(info.value) == f"transport.realtime_priority={priority}: must be 0 (off) or a SCHED_FIFO priority 1..99"


@pytest.mark.parametrize("limit", [-1, 2_000_000_001, True, "5", 1.0])
def test_a_cpu_latency_limit_outside_its_range_or_not_an_integer_is_refused_naming_the_value(limit: object) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={"transport.cpu_latency_us": limit})
    assert f"transport.cpu_latency_us={limit!r}" in str(info.value)


@pytest.mark.parametrize("priority", [True, "5", 1.0])
def test_a_realtime_priority_that_is_not_an_integer_is_refused_not_converted(priority: object) -> None:
    rule = ("not a boolean" if isinstance(priority, bool) else "not a string" if isinstance(priority, str)
            else "Input should be a valid integer")
    with pytest.raises(ConfigError, match=rule) as info:
        load_scenario(overrides={"transport.realtime_priority": priority})
    assert f"transport.realtime_priority={priority!r}" in str(info.value)


@pytest.mark.parametrize("key, value", [("h_s", True), ("seed", False), ("duration_s", True), ("controller.k1", [True, 1.0]),
                                        ("pioneer3dx.payload_kg", True), ("transport.clock_sync_rounds", True)])
def test_a_boolean_where_a_number_goes_is_refused_not_read_as_1_or_0(key: str, value: object) -> None:
    with pytest.raises(ConfigError, match="must be a number \\(or numbers\\), not a boolean") as info:
        load_scenario(overrides={key: value})
    assert f"{key}={value!r}" in str(info.value)


@pytest.mark.parametrize("key, value", [("h_s", "0.01"), ("seed", "3"), ("controller.k1", "25"),
                                        ("controller.k1", ["25", 16.0]), ("pioneer3dx.payload_kg", "5"),
                                        ("controller.tarc.alpha", "2")])
def test_a_string_where_a_number_goes_is_refused_not_read_as_that_number(key: str, value: object) -> None:
    """A quoted number (k1 = "25" in the TOML) was read as 25.0 without a word."""
    with pytest.raises(ConfigError, match="must be a number \\(or numbers\\), not a string") as info:
        load_scenario(overrides={key: value})
    assert f"{key}={value!r}" in str(info.value)


def test_strings_still_go_where_a_field_takes_them() -> None:
    sc = load_scenario(overrides={"controller.m_hat": "nominal", "transport.clock_offset_ns": "auto",
                                  "path.kind": "circle", "controller.kind": "tdc"})
    assert sc.controller.m_hat == "nominal" and sc.transport.clock_offset_ns == "auto"


def test_booleans_still_go_where_a_field_takes_them() -> None:
    sc = load_scenario(overrides={"verdict.fail_on_watchdog_trip": False, "transport.run_ahead": True})
    assert sc.verdict.fail_on_watchdog_trip is False and sc.transport.run_ahead is True


def test_the_cpu_latency_limit_is_off_by_default_and_0_asks_for_polling_idle_cpus() -> None:
    assert load_scenario().transport.cpu_latency_us is None
    assert load_scenario(overrides={"transport.cpu_latency_us": 0}).transport.cpu_latency_us == 0


def test_realtime_priority_is_on_by_default_and_0_turns_it_off() -> None:
    assert load_scenario().transport.realtime_priority == 50
    assert load_scenario(overrides={"transport.realtime_priority": 0}).transport.realtime_priority == 0


@pytest.mark.parametrize("key, where_keys", [
    ("nosuch", ["controller", "duration_s", "h_s", "transport"]),
    ("controller.kk1", ["k1", "k2", "kind", "tarc"]),
    ("controller.tarc.zz", ["alpha", "c_hat0", "gamma"]),
    ("transport.zenohcfg", ["zenoh_cfg", "sampling"]),
])
def test_an_unknown_key_is_named_with_the_keys_that_go_there(key: str, where_keys: list[str]) -> None:
    with pytest.raises(ConfigError, match="unknown key: the keys here are") as info:
        load_scenario(overrides={key: 1})
    text = str(info.value)
    assert text.startswith(f"{key}=1: unknown key")
    listed = text.split("the keys here are ", 1)[1].split(", ")
    assert set(where_keys) <= set(listed) and key.rsplit(".", 1)[-1] not in listed


def test_a_link_key_unknown_is_named_with_the_link_keys() -> None:
    with pytest.raises(ConfigError, match=r"links\.0\.delay_ms=3: unknown key: the keys here are .*delay_s"):
        load_scenario(overrides={"links": [{"name": "a", "direction": "both", "delay_ms": 3}]})


def test_a_single_value_where_a_section_goes_says_so() -> None:
    with pytest.raises(ConfigError, match="controller=1: must be a table of settings"):
        load_scenario(overrides={"controller": 1})


def test_a_boolean_for_a_number_is_named_beside_every_other_problem() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={"h_s": True, "plant": "bogus", "seed": "x", "transport.realtime_priority": False,
                                 "transport.bogus": 1})
    names = [n for n, _, _ in info.value.problems]
    assert {"h_s", "plant", "seed", "transport.realtime_priority", "transport.bogus"} <= set(names), names
    assert len(names) == len(set(names))  # each once


@pytest.mark.parametrize("offset", ["AUTO", "auto ", "123", "5ms", 1.5, float("nan"), 2**63, -(2**63)])
def test_a_clock_offset_that_is_neither_ns_nor_auto_is_refused_naming_both(offset: object) -> None:
    """Pydantic said 'unable to parse string as an integer' (never naming "auto"), read "123" as 123,
    and took offsets beyond any time stamp's range."""
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={"transport.clock_offset_ns": offset})
    msg = str(info.value)
    assert msg.startswith(f"transport.clock_offset_ns={offset!r}: must be"), msg
    assert ('or "auto"' in msg) if not isinstance(offset, int) else ("±2⁶³ ns" in msg)


@pytest.mark.parametrize("offset", [0, -7_000_000_000, 2**63 - 1, 1000.0, "auto"])
def test_a_clock_offset_of_integer_ns_or_auto_loads(offset: object) -> None:
    got = load_scenario(overrides={"transport.clock_offset_ns": offset}).transport.clock_offset_ns
    assert got == offset and type(got) is (str if offset == "auto" else int)


@pytest.mark.parametrize("key, rule", [
    ("transport.connect.0", "transport.connect is a list (0 entries by default)"),
    ("transport.zenoh_cfg.mode", "transport.zenoh_cfg is a list (0 entries by default)"),
    ("arm2.link_lengths_m.0", "arm2.link_lengths_m is a list (2 entries by default)"),
])
def test_a_dotted_key_into_a_nested_list_the_data_leaves_out_names_the_key(key: str, rule: str) -> None:
    """Only the top-level links was known as a list: transport.connect.0 became {'0': …} and pydantic said
    'transport.connect={'0': 'x'}: Input should be a valid list', naming a table nobody wrote."""
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={key: "x"})
    assert info.value.name == key and info.value.value == "x" and info.value.rule.startswith(rule), info.value.rule
    assert "cannot reach into it" in info.value.rule
    assert load_scenario(overrides={"pioneer3dx.friction.coulomb_nm": 0.2}).pioneer3dx.friction.coulomb_nm == 0.2


@pytest.mark.parametrize("key", ["controller..k1", ".h_s", "h_s.", "sim..transient_s"])
def test_a_dotted_key_with_an_empty_part_is_named_as_given(key: str) -> None:
    """An empty part set a table under '' and the error named a key nobody wrote
    ('controller.config={'k1': 1}: unknown key', 'h_s={'': 0.02}: Input should be a valid number')."""
    with pytest.raises(ConfigError) as info:
        load_scenario(overrides={key: 1})
    assert info.value.name == key and info.value.value == 1, str(info.value)
    assert "needs a name between every two dots" in info.value.rule


def test_the_arms_geometry_and_masses_are_physical_at_load() -> None:
    """Negative or zero link lengths and masses were accepted: the scenario loaded (and `run --plan` showed
    it), a zero-length arm even ran, and a negative one was refused only when the law was built, as
    controller.m_hat — a key the user never wrote."""
    with pytest.raises(ConfigError) as e:
        load_scenario(None, {"plant": "arm2", "arm2.link_lengths_m": [-0.5, 0.0], "arm2.link_masses_kg": [0.0, 1.5],
                             "arm2.link_inertias_kgm2": [0.04, -0.01]})
    names = {n for n, _, _ in e.value.problems}
    assert names == {"arm2.link_lengths_m.0", "arm2.link_lengths_m.1", "arm2.link_masses_kg.0",
                     "arm2.link_inertias_kgm2.1"}, e.value.problems
    assert "greater than 0" in str(e.value) and "greater than or equal to 0" in str(e.value)
    s = load_scenario(None, {"plant": "arm2", "arm2.link_inertias_kgm2": [0.0, 0.0]})  # point masses: physical
    assert s.arm2.link_inertias_kgm2 == (0.0, 0.0)


def test_an_outage_that_starts_after_the_run_ends_is_refused(tmp_path: Path) -> None:
    """Outage windows count from the run's start: one starting at or after duration_s never happens, and was
    accepted in silence (e.g. a TOML's outage at 5 s under --duration 3)."""
    f = tmp_path / "s.toml"
    f.write_text('[[links]]\nname = "cut"\ndirection = "commands"\n'
                 '[[links.outages]]\nstart_s = 1.0\nduration_s = 5.0\n'  # runs past the end: cut short, fine
                 '[[links.outages]]\nstart_s = 5.0\nduration_s = 0.5\n', encoding="utf-8")
    assert len(load_scenario(f).links[0].outages) == 2
    with pytest.raises(ConfigError) as e:
        load_scenario(f, {"duration_s": 3.0})
    assert [(n, v) for n, v, _ in e.value.problems] == [("links[0].outages[1].start_s", 5.0)], e.value.problems
    assert "before the run ends (duration_s = 3.0 s)" in str(e.value)
