"""harness.compare and `tarc-hil sim --compare/--sweep --seeds`: mean ± std over seeds, the σ variant
beside the paper's TARC, law gains, torque matching, distinct scenarios counted once."""

from __future__ import annotations

import json

import pytest

from controller.errors import ConfigError
from harness.cli import main
from harness.compare import (Stat, compare_seeds, distinct_scenarios, match_torque, parse_law_gains, sweep_seeds,
                             tarc_vs_baselines)
from harness.scenario import Scenario

SHORT = Scenario(duration_s=4.0)


def test_stat_is_mean_and_sample_std() -> None:
    s = Stat.of([1.0, 2.0, 3.0, None])
    assert (s.mean, s.std, s.n) == (2.0, 1.0, 3)
    assert Stat.of([]).mean is None and Stat.of([4.0]).std == 0.0


def test_compare_seeds_rows(capsys: pytest.CaptureFixture[str]) -> None:
    rows = compare_seeds(SHORT, seeds=2, extra=[parse_law_gains("ftdc=100,20")])
    labels = [r["label"] for r in rows]
    assert labels == ["tarc", "tarc-sigma", "ftdc", "tdc", "asmc", "ftdc K=(100, 20)"]
    for r in rows:
        assert r["seeds"] == [0, 1] and r["rms_e_rad"].n == 2 and r["rms_e_rad"].std is not None
    assert rows[-1]["k1"] == 100.0 and rows[-1]["k2"] == 20.0
    tarc = rows[0]
    assert tarc["c_rate_measured"].mean is not None and tarc["c_rate_predicted"].mean is not None
    assert rows[2]["c_rate_measured"].mean is None  # F-TDC has no ĉ
    assert main(["sim", "--compare", "--seeds", "2", "--duration", "4", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert "mean ± std over 2 seeds [0, 1]" in out and "| tarc-sigma |" in out and " ± " in out


def test_torque_matching_reaches_tarcs_torque() -> None:
    target = compare_seeds(SHORT, seeds=1)[0]["rms_torque_nm"].mean
    entry, row = match_torque(SHORT, "ftdc", target, [0])
    assert entry.overrides["controller.k1"] > 25.0
    assert row["rms_torque_nm"].mean == pytest.approx(target, rel=0.01)


def test_distinct_scenarios_are_counted_once() -> None:
    scen = distinct_scenarios(Scenario(), [("h_s", [0.005, 0.01]), ("pioneer3dx.payload_kg", [0.0, 5.0])])
    assert [s for s, _ in scen] == ["base = h_s=0.01 = pioneer3dx.payload_kg=5.0", "h_s=0.005", "pioneer3dx.payload_kg=0.0"]
    res = sweep_seeds(SHORT, [("h_s", [0.005, 0.01])], seeds=1)
    assert res["distinct_scenarios"] == 2 and sum(res["lowest_mean"]["rms_e_rad"].values()) == 2


def test_tarc_is_counted_against_the_papers_baselines_not_the_runner_up() -> None:
    """The runner-up tally compares the best with the second best, often TARC's own σ-variant; this one
    compares the paper's TARC with the best of F-TDC, TDC and ASMC (a diverged baseline: scenario left out)."""
    def row(tarc: tuple[float, float], sigma: tuple[float, float], base: tuple[float, float], diverged: int = 0):
        def res(label: str, ms: tuple[float, float], div: int = 0) -> dict:
            return {"label": label, "diverged": div, "rms_e_rad": Stat(ms[0], ms[1], 5),
                    "rms_xtrack_m": Stat(ms[0], ms[1], 5)}
        return {"scenario": "s", "results": [res("tarc", tarc), res("tarc-sigma", sigma), res("ftdc", base),
                                             res("tdc", (base[0] * 2, base[1])), res("asmc", (9.0, 0.1), diverged)]}

    rows = [row((1.0, 0.1), (0.95, 0.1), (2.0, 0.1)),  # lower by 1.0 > 0.2, though the σ-variant is lower still
            row((1.0, 0.3), (1.5, 0.1), (1.2, 0.3)),  # lower, within the spread
            row((3.0, 0.1), (1.5, 0.1), (2.0, 0.1)),  # higher
            row((1.0, 0.1), (1.5, 0.1), (2.0, 0.1), diverged=1)]  # ASMC diverged: not counted
    assert tarc_vs_baselines(rows)["rms_e_rad"] == {"of": 3, "lower": 2, "clearly_lower": 1}


def test_cli_flags(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--sweep", "h_s=0.005,0.01", "--seeds", "1", "--duration", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["distinct_scenarios"] == 2 and res["rows"][0]["results"][0]["rms_e_rad"]["n"] == 1
    for bad, needle in ((["--seeds", "0", "--compare"], "--seeds=0"), (["--seeds", "2"], "--seeds=2: belongs to --compare"),
                        (["--compare", "--law-gains", "pid=1,2"], "--law-gains='pid=1,2'"),
                        (["--compare", "--law-gains", "ftdc=1"], "two numbers"),
                        (["--compare", "--match", "torque", "--set", "controller.k1=[25.0, 30.0]"], "scalar gains"),
                        (["--compare", "--match", "torque", "--duration", "2"], "sim.transient_s=2.0: must be < duration_s"),
                        (["--sweep", "h_s=0.01", "--match", "torque"], "not with --sweep")):
        assert main(["sim", *bad]) == 2, bad
        assert needle in capsys.readouterr().err, bad
    with pytest.raises(ConfigError):
        parse_law_gains("ftdc=0,1")
