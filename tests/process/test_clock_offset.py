"""A whole run whose plant process reads a clock shifted by 7 s (``tests.process.shifted_node``), as a
plant on another host would: with ``transport.clock_offset_ns = "auto"`` the clock exchange measures
the offset before start, the controller and the plant use it, and the evaluation maps the plant's
time stamps into the controller's clock — the run passes and its cross-clock figures are the loop's,
not the shift's."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.run.orchestrator import RunOptions, run_hil
from harness.scenario import load_scenario

from tests.conftest import unique_rig

pytestmark = pytest.mark.process

SHIFT_NS = 7_000_000_000


def test_the_exchange_recovers_a_shifted_plant_clock_within_half_the_round_trip(tmp_path: Path) -> None:
    scenario = load_scenario(None, {"rig": unique_rig("clk"), "duration_s": 3.0, "transport.clock_offset_ns": "auto"})
    opts = RunOptions(theory=False, handle_signals=False, report=False, node_module="tests.process.shifted_node",
                      extra_node_args={"plant": ("--test-clock-shift-ns", str(SHIFT_NS))})
    s = run_hil(scenario, tmp_path / "run", opts)
    sync = s.clock_sync
    # at least the 8 rounds asked for: echoes that arrive in one batch are all counted (10 of 11 probes, seen in a
    # suite run beside other tests)
    assert sync is not None and sync.used and 8 <= sync.rounds <= sync.probes, sync
    assert sync.round_trip_ns is not None and sync.offset_ns is not None
    # controller clock − plant clock = −shift, recovered within half the round trip (NTP's bound)
    assert abs(sync.offset_ns - (-SHIFT_NS)) <= sync.round_trip_ns // 2, sync
    assert sync.mapped_by_ns == sync.applied_offset_ns == sync.offset_ns
    assert s.verdict == "pass", s.reasons
    # cross-clock figures compare mapped time stamps: unmapped they would be ±7 s
    assert s.measurement_age_s is not None and s.command_path_s is not None
    assert abs(s.measurement_age_s.p50) < SHIFT_NS / 2e9 and abs(s.command_path_s.p50) < SHIFT_NS / 2e9
