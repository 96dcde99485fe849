"""Plain-text tables for the terminal (no dependency: fixed-width columns)."""

from __future__ import annotations

from typing import Any, Sequence

from harness.scenario import Scenario
from harness.sim import SimResult


def fmt(v: Any, digits: int = 4) -> str:
    """A number with `digits` significant digits, '-' for None, yes/no for booleans."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A fixed-width table with a rule under the header."""
    cells = [[fmt(c) for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    line = lambda items: "  ".join(s.rjust(w) if i else s.ljust(w) for i, (s, w) in enumerate(zip(items, widths)))  # noqa: E731
    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in cells)])


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """The same rows as a GitHub-flavoured Markdown table."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(fmt(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def sim_table(r: SimResult) -> str:
    """Key/value table of one run."""
    rows = [(k, v) for k, v in r.to_json().items()]
    return table(["metric", "value"], rows)


COMPARE_HEADERS = (
    "controller", "diverged", "rms e (rad)", "max e (rad)", "rms xtrack (m)", "max xtrack (m)",
    "rms tau (N·m)", "max |tau| (N·m)", "sat. frac", "final c_hat",
)


def compare_rows(results: Sequence[SimResult]) -> list[list[Any]]:
    return [
        [r.controller, r.diverged, r.rms_tracking_error_rad, r.max_tracking_error_rad, r.rms_cross_track_m,
         r.max_cross_track_m, r.rms_torque_nm, r.max_abs_torque_nm, r.saturated_fraction, r.final_c_hat]
        for r in results
    ]


def compare_table(scenario: Scenario, results: Sequence[SimResult], markdown: bool = False) -> str:
    """All laws side by side, with the scenario line that produced them."""
    pc = scenario.plant_config
    head = (f"plant={scenario.plant} payload={pc.payload_kg} kg h={scenario.h_s} s duration={scenario.duration_s} s "
            f"seed={scenario.seed} metrics over t >= {scenario.sim.transient_s} s")
    body = (markdown_table if markdown else table)(COMPARE_HEADERS, compare_rows(results))
    return head + "\n" + body
