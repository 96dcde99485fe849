"""Issue 12's targets as `tarc-hil bench transport` judges them, on rows written here (no run)."""

from __future__ import annotations

import pytest

from harness.bench.transport import cpu_latency_comparison, transport_targets


def rows(**khz: object) -> dict[str, dict[str, object]]:
    base = {"duration_s": 3.0, "h_s": 0.001, "deadline_misses": 0, "commands_applied": 3000, "commands_sent": 3000,
            "sampling_interval_p99_us": 1100.0}
    return {"zenoh_rtt": {"p50_us": 250.0},
            "loop_latency_100hz": {"command_path_p50_us": 300.0, "command_path_p99_us": 900.0},
            "loop_latency_100hz_on_sensor": {"measurement_age_p50_us": 240.0},
            "loop_latency_1khz": {**base, **khz}}


def by_name(r: dict[str, dict[str, object]]) -> dict[str, dict[str, object]]:
    return {t["name"]: t for t in transport_targets(r)}


def test_every_target_is_met_by_figures_inside_it() -> None:
    assert all(t["met"] is True for t in by_name(rows()).values())


def test_commands_applied_are_counted_against_the_commands_sent() -> None:
    """The controller re-sends its held torque when a measurement is late; those are commands too. A run
    that applied 3026 commands in 3 s at 1 kHz (a bench run did) is not 'more than all' applied."""
    t = by_name(rows(commands_applied=3026, commands_sent=3030))["1 kHz commands not applied"]
    assert 0.0 < t["value"] < 0.2 and t["met"] is False and "3030 commands sent" in t["rule"]
    assert by_name(rows(commands_applied=3028, commands_sent=3030))["1 kHz commands not applied"]["met"] is True
    assert by_name(rows(commands_sent=None))["1 kHz commands not applied"]["met"] is None  # not measured


def test_the_inline_round_trip_adds_the_stricter_pair_of_targets() -> None:
    r = rows()
    assert len(transport_targets(r)) == 6  # no inline row: the six of the issue
    r["zenoh_rtt_inline"] = {"p50_us": 190.0}
    t = by_name(r)
    assert len(t) == 8
    path, age = t["100 Hz command path p50 (inline round trip)"], t["100 Hz on_sensor measurement age p50 (inline round trip)"]
    assert path["limit"] == 285.0 and path["met"] is False  # 300 us > 1.5 x 190 (met against 1.5 x 250)
    assert age["limit"] == 190.0 and age["met"] is False and t["100 Hz on_sensor measurement age p50"]["met"] is True


def test_the_full_1khz_row_is_judged_on_its_own() -> None:
    r = rows()
    r["loop_latency_1khz_recorder_can"] = {"duration_s": 3.0, "h_s": 0.001, "deadline_misses": 5,
                                           "commands_applied": 3000, "commands_sent": 3000,
                                           "sampling_interval_p99_us": 1250.0}
    t = by_name(r)
    assert t["1 kHz deadline misses"]["met"] is True and t["1 kHz sampling interval p99"]["met"] is True
    full = "1 kHz with recorder and bridge"
    assert t[f"{full} deadline misses"]["value"] == pytest.approx(100 * 5 / 3000) and t[f"{full} deadline misses"]["met"] is False
    assert t[f"{full} sampling interval p99"]["met"] is False and t[f"{full} commands not applied"]["met"] is True


def test_commands_not_applied_are_matched_one_by_one_where_the_summary_has_them() -> None:
    """summary.json's commands_sampled / commands_not_applied (each command sampled in the window,
    applied at any time) replace the counts: a command still on its way when the window closed is
    not a command lost, and the controller's commands after the window are not in the population."""
    t = by_name(rows(commands_applied=3054, commands_sent=3058, commands_sampled=3055,
                     commands_not_applied=1))["1 kHz commands not applied"]
    assert t["value"] == pytest.approx(100 / 3055) and t["met"] is True and "3055 commands sampled" in t["rule"]
    t = by_name(rows(commands_sampled=3000, commands_not_applied=4))["1 kHz commands not applied"]
    assert t["met"] is False


def test_the_cpu_latency_rows_are_set_beside_the_default_ones_not_judged() -> None:
    r = rows()
    assert cpu_latency_comparison(r) is None  # not measured (not root, no PM QoS device)
    r["zenoh_rtt_cpu_latency0"] = {"p50_us": 50.0}
    r["loop_latency_100hz_cpu_latency0"] = {"command_path_p50_us": 150.0, "cpu_latency_us": 0}
    r["loop_latency_100hz_on_sensor_cpu_latency0"] = {"measurement_age_p50_us": 100.0, "cpu_latency_us": 0}
    got = cpu_latency_comparison(r)
    assert got is not None and got["held"] and got["zenoh_rtt_p50_us"] == 50.0 and got["default_zenoh_rtt_p50_us"] == 250.0
    line = got["text"]
    assert "(held by the loop nodes; by the bench for the round trip)" in line
    assert "round trip p50 50 us (250)" in line and "command path p50 150 us (300) = 3 x its round trip (1.2 x)" in line
    assert "on_sensor measurement age p50 100 us (240) = 2 x (0.96 x)" in line
    assert {t["name"] for t in transport_targets(r)} == {t["name"] for t in transport_targets(rows())}  # no target
    r["loop_latency_100hz_on_sensor_cpu_latency0"]["cpu_latency_us"] = None  # a node was refused the limit
    got = cpu_latency_comparison(r)
    assert got is not None and not got["held"] and "(NOT held by every loop node;" in got["text"]
