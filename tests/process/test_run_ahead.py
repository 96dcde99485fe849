"""Timer mode's run ahead in a real-time run of separate processes: the law runs as the instant's
measurement arrives and the instant only releases the command (``precomputed``).

The bench's 100 Hz row samples 1 ms after each sensing instant (the direct default), so whether a
measurement arrives in time to run ahead depends on the machine's load: one CI run beside the qemu
guest's boot counted none. Here the controller samples 4 ms after the instant (still within half a
sensing period, the rule of ``ControllerNode._for_next_instant``), time enough for a loaded machine;
the lockstep tests check the commands are those of runs at the instants."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.run.orchestrator import RunOptions, run_hil
from harness.scenario import load_scenario
from harness.wire.enums import Counter, Role

from tests.conftest import unique_rig

pytestmark = pytest.mark.process


def test_timer_mode_runs_the_law_ahead_when_the_measurement_arrives_in_time(tmp_path: Path) -> None:
    scenario = load_scenario(None, {"rig": unique_rig("ahead"), "duration_s": 2.0, "h_s": 0.01,
                                    "transport.sensing_rate_hz": 100.0, "transport.controller_phase_s": 0.004,
                                    "sim.transient_s": 1.0})
    s = run_hil(scenario, tmp_path / "run", RunOptions(progress=None, theory=False, handle_signals=False,
                                                       record=False, report=False, can="none"))
    counters = s.node_counters[Role.CONTROLLER]
    assert s.scenario["transport"]["sampling"] == "timer" and s.commands_applied > 0, s.reasons
    assert counters.get(Counter.PRECOMPUTED, 0) > 0, counters
    # a sample is released once: precomputed ones are among the commands sent
    assert counters[Counter.PRECOMPUTED] <= s.messages["cmd/wheel_torque"].sent
