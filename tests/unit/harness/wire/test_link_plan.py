"""Links in the plan (re-keying), the topic registry's link streams, and [[links]] in the scenario."""

from __future__ import annotations

import pytest

from controller.errors import ConfigError
from harness.run.links import absolute_trace_paths, flag_link, with_flag_link
from harness.run.plan import build_plan
from harness.scenario import Scenario, dumps_scenario, load_scenario
from harness.wire import CMD, LINK_STATS, LINK_TIMES, SENSORS, STATS
from harness.wire.plan import RunPlan, standard_plan, with_links
from harness.wire.topics import topic_of_stream


def test_a_link_re_keys_the_port_it_impairs_and_the_consumers_keep_their_keys() -> None:
    plan = with_links(standard_plan("r"), [("wan", ["sensors", "commands"])])
    assert plan.published_by("plant", SENSORS.name) == "link/wan/raw/sensors/wheels"
    assert plan.consumed_by("link", SENSORS.name) == "link/wan/raw/sensors/wheels"
    assert plan.consumed_by("controller", SENSORS.name) == "sensors/wheels"
    assert plan.publisher_of("sensors/wheels") == "link" and plan.origin_of("sensors/wheels") == "plant"
    assert plan.published_by("controller", CMD.name) == "link/wan/raw/cmd/wheel_torque"
    assert plan.consumer_of("cmd/wheel_torque") == "plant" and plan.origin_of("cmd/wheel_torque") == "controller"
    assert {p.stream for p in plan.ports} >= {"link/wan/times", "link/wan/stats"}
    assert [n.name for n in plan.nodes] == ["plant", "controller", "link"]
    assert RunPlan.model_validate_json(plan.model_dump_json()) == plan
    assert "link wan (sensors): hil/r/link/wan/raw/sensors/wheels -> [link] -> hil/r/sensors/wheels" in plan.describe()


@pytest.mark.parametrize("record", [False, True])
def test_the_plan_listing_names_the_events_and_stats_keys_and_what_the_recorder_takes(record: bool) -> None:
    lines = standard_plan("r", record=record).describe().splitlines()
    assert "  and hil/r/events: every node and the orchestrator -> every node, orchestrator; hil/r/stats/<node>: each " \
           "node -> orchestrator" in lines
    assert ("  recorder: records every key of hil/r/**" in lines) is record


def test_two_links_on_one_direction_chain_in_order() -> None:
    plan = with_links(standard_plan("r"), [("a", ["sensors"]), ("b", ["sensors"])])
    hops = {h.link: h for h in plan.links}
    assert hops["a"].raw_stream == "link/a/raw/sensors/wheels" and hops["a"].out_stream == "link/b/raw/sensors/wheels"
    assert hops["b"].raw_stream == "link/b/raw/sensors/wheels" and hops["b"].out_stream == "sensors/wheels"
    assert plan.origin_of("sensors/wheels") == "plant"
    with pytest.raises(ValueError, match="direction 'truth'"):
        with_links(standard_plan("r"), [("x", ["truth"])])


def test_build_plan_takes_the_scenarios_links_and_external_link() -> None:
    sc = Scenario(links=[{"name": "wan", "direction": "commands"}])
    plan = build_plan(sc, external=("link",))
    assert plan.node("link").spawned is False and [h.direction for h in plan.links] == ["commands"]
    assert build_plan(Scenario()).links == []


def test_the_registry_knows_the_link_streams() -> None:
    assert topic_of_stream("link/wan/times") is LINK_TIMES and topic_of_stream("link/wan/stats") is LINK_STATS
    assert topic_of_stream("link/wan/raw/sensors/wheels") is SENSORS
    assert topic_of_stream("link/wan/raw/cmd/wheel_torque") is CMD
    assert topic_of_stream("link/wan/raw/plant/truth") is None  # links impair sensors and commands only
    assert topic_of_stream("stats/plant") is STATS and topic_of_stream("link//times") is None
    assert LINK_TIMES.stream("wan") == "link/wan/times" and STATS.stream("plant") == "stats/plant"


def test_links_in_the_scenario_toml_round_trip_and_bad_ones_name_the_field(tmp_path) -> None:
    text = """
[[links]]
name = "wan"
direction = "sensors"
delay_s = 0.01
jitter_s = 0.002
jitter_dist = "pareto"
[links.loss_model]
kind = "gilbert_elliott"
p_pct = 1
r_pct = 25
[[links.outages]]
start_s = 5.0
duration_s = 0.5

[[links]]
name = "up"
direction = "commands"
duplicate_pct = 1
"""
    f = tmp_path / "s.toml"
    f.write_text(text)
    sc = load_scenario(f)
    assert [link.name for link in sc.links] == ["wan", "up"] and sc.links[0].loss_model.r_pct == 25
    back = tmp_path / "back.toml"
    back.write_text(dumps_scenario(sc))
    assert load_scenario(back) == sc
    f.write_text(text.replace("delay_s = 0.01", "delay_s = -1").replace("duplicate_pct = 1", "duplicate_pct = 101"))
    with pytest.raises(ConfigError) as info:
        load_scenario(f)
    assert "links.0.delay_s" in str(info.value) and "links.1.duplicate_pct" in str(info.value)
    with pytest.raises(ConfigError, match=r"links\[1\].name='wan': link names must be unique"):
        Scenario(links=[{"name": "wan"}, {"name": "wan"}])


def test_the_run_flags_make_one_link_and_name_bad_values() -> None:
    assert flag_link() is None
    link = flag_link(delay_ms=5, jitter_ms=1, jitter_dist="normal", loss_pct=2, direction="commands")
    assert (link.name, link.direction, link.delay_s, link.jitter_s, link.loss_pct) == ("cli", "commands", 0.005, 0.001, 2)
    assert flag_link(delay_ms=3).direction == "both"
    with pytest.raises(ConfigError) as info:
        flag_link(delay_ms=-1, loss_pct=float("nan"), direction="up")
    text = str(info.value)
    assert "--delay-ms=-1" in text and "--loss-pct=nan" in text and "--link='up'" in text
    sc = with_flag_link(Scenario(), link)
    assert [x.name for x in sc.links] == ["cli"]
    with pytest.raises(ConfigError, match="already"):
        with_flag_link(sc, link)


def test_relative_trace_paths_are_made_absolute_against_the_scenario_folder(tmp_path) -> None:
    (tmp_path / "d.csv").write_text("delay_s\n0.001\n0.002\n")
    sc = Scenario(links=[{"name": "t", "direction": "sensors", "trace": {"csv_path": "d.csv"}}])
    out = absolute_trace_paths(sc, tmp_path)
    assert out.links[0].trace.csv_path == str(tmp_path.resolve() / "d.csv")
    assert absolute_trace_paths(out, "/elsewhere") == out
