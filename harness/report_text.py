"""Tables of sim results (compare, sweep) for the terminal and the README."""

from __future__ import annotations

from typing import Any, Sequence

from harness.scenario import Scenario
from harness.tables import markdown_table, table
from harness.sim import SimResult


def sim_table(r: SimResult) -> str:
    """Key/value table of one run."""
    rows = [(k, v) for k, v in r.to_json().items()]
    return table(["metric", "value"], rows)


COMPARE_HEADERS = (
    "controller", "diverged", "rms e (rad)", "max e (rad)", "rms xtrack (m)", "max xtrack (m)",
    "rms tau (N·m)", "max abs tau (N·m)", "sat. frac", "final c_hat",
)


def compare_rows(results: Sequence[SimResult]) -> list[list[Any]]:
    return [
        [r.controller, r.diverged, r.rms_tracking_error_rad, r.max_tracking_error_rad, r.rms_cross_track_m,
         r.max_cross_track_m, r.rms_torque_nm, r.max_abs_torque_nm, r.saturated_fraction, r.final_c_hat]
        for r in results
    ]


def scenario_line(scenario: Scenario) -> str:
    """One line naming what a table was computed on."""
    pc = scenario.plant_config
    return (f"plant={scenario.plant} payload={pc.payload_kg} kg h={scenario.h_s} s duration={scenario.duration_s} s "
            f"seed={scenario.seed} metrics over t >= {scenario.sim.transient_s} s")


def sweep_header(scenario: Scenario, key: str) -> str:
    return f"sweep of {key} on: {scenario_line(scenario)}"


def compare_table(scenario: Scenario, results: Sequence[SimResult], markdown: bool = False) -> str:
    """All laws side by side, with the scenario line that produced them."""
    head = scenario_line(scenario)
    body = (markdown_table if markdown else table)(COMPARE_HEADERS, compare_rows(results))
    return head + "\n" + body


def sweep_table(key: str, sweep: Sequence[tuple[Any, Sequence[SimResult]]], markdown: bool = False) -> str:
    """One row per swept value: RMS tracking error (rad) per law, then RMS cross-track (m) per law.

    A diverged run shows 'diverged' instead of its numbers.
    """
    laws = [r.controller for r in sweep[0][1]] if sweep else []
    headers = [key, *(f"rms e {law} (rad)" for law in laws), *(f"rms xtrack {law} (m)" for law in laws), "best rms e"]
    rows = []
    for value, results in sweep:
        e = ["diverged" if r.diverged else r.rms_tracking_error_rad for r in results]
        x = ["diverged" if r.diverged else r.rms_cross_track_m for r in results]
        ok = [r for r in results if not r.diverged and r.rms_tracking_error_rad is not None]
        best = min(ok, key=lambda r: r.rms_tracking_error_rad).controller if ok else "-"  # type: ignore[arg-type,return-value]
        rows.append([value, *e, *x, best])
    return (markdown_table if markdown else table)(headers, rows)
