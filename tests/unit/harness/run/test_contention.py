"""A CPU burner's settings are checked before it starts: duty, period and the core it is pinned to."""

from __future__ import annotations

import os

import pytest

from controller.errors import ConfigError
from harness.run.contention import CpuBurn, main


def test_a_core_this_process_cannot_run_on_is_a_config_error_naming_the_cores(
        capsys: pytest.CaptureFixture[str]) -> None:
    cores = sorted(os.sched_getaffinity(0))
    missing = max(cores) + 1
    with pytest.raises(ConfigError) as info:
        CpuBurn(0.5, cpu=missing).check()
    assert info.value.name == "cpu_burn[0].cpu" and info.value.value == missing
    assert ", ".join(map(str, cores)) in info.value.rule
    assert main(["--duty", "0.5", "--cpu", str(missing)]) == 2  # the module: exit 2, not sched_setaffinity's OSError
    assert "cpu_burn[0].cpu" in capsys.readouterr().err
    CpuBurn(0.5, cpu=cores[0]).check()


@pytest.mark.parametrize("burn, name", [(CpuBurn(0.0), "--cpu-burn[0]"), (CpuBurn(float("nan")), "--cpu-burn[0]"),
                                        (CpuBurn(0.5, 0.0), "cpu_burn[0].period_s"), (CpuBurn(0.5, cpu=-1), "cpu_burn[0].cpu")])
def test_bad_burner_settings_name_the_value(burn: CpuBurn, name: str) -> None:
    with pytest.raises(ConfigError) as info:
        burn.check()
    assert info.value.name == name
