"""CLI wiring of `theory`, `bench controller` and `sim --sweep` (the functions behind them are tested elsewhere)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harness.cli import main, parse_sweep
from controller.errors import ConfigError


def test_theory_json_shape_n1(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["theory", "--k1", "25", "--k2", "10", "--n", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"gains", "theorem1", "theorem2", "exact_delay_margin_s", "empirical_margin_s"}
    assert out["empirical_margin_s"] is None
    t1 = out["theorem1"]
    assert set(t1["certificate"]) >= {"Q", "D", "beta", "xi"}
    assert 1 <= t1["search"]["agreeing_starts"] <= t1["search"]["starts"]
    assert 0.0 < t1["h_max_s"] < out["exact_delay_margin_s"]
    assert set(out["theorem2"]) >= {"h_max_s", "lambda_min", "certificate"}


def test_theory_text_has_plain_sentence(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["theory", "--k1", "9", "--k2", "6", "--n", "1"]) == 0
    assert "with these gains the sampling interval must not exceed" in capsys.readouterr().out


def test_theory_gains_file_and_bad_gains(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "gains.json"
    f.write_text(json.dumps({"k1": [[25.0]], "k2": [[10.0]]}), encoding="utf-8")
    assert main(["theory", "--gains-file", str(f), "--n", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["gains"]["k1"] == [[25.0]]
    assert main(["theory", "--k1", "-1", "--k2", "10", "--n", "1"]) == 2
    assert "positive definite" in capsys.readouterr().err


def test_bench_controller_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "controller", "--json", "--idle-steps", "20"]) == 0
    res = json.loads(capsys.readouterr().out)
    names = [r["name"] for r in res["rows"]]
    assert names == ["numpy-pd", "tdc", "ftdc", "tarc", "asmc", "tarc_jittered", "numpy-pd_idle10ms", "tarc_idle10ms"]
    for r in res["rows"]:
        assert r["n"] == (20 if "idle" in r["name"] else 10_000) and 0.0 < r["p50_us"] <= r["p99_us"]
        assert r["p50_vs_pd"] == pytest.approx(r["p50_us"] / next(b["p50_us"] for b in res["rows"]
                                                                  if b["name"] == r["baseline"]))
    assert {r["name"]: r["baseline"] for r in res["rows"]}["tarc_idle10ms"] == "numpy-pd_idle10ms"
    assert main(["bench", "controller", "--steps", "100"]) == 2
    assert main(["bench", "controller", "--idle-steps", "-1"]) == 2


def test_sim_sweep(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--sweep", "pioneer3dx.payload_kg=0,10", "--duration", "3", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["value"] for r in rows] == [0, 10]
    assert all(len(r["results"]) == 4 for r in rows)


def test_sim_sweep_refuses_a_bad_value_before_any_run_or_note(capsys: pytest.CaptureFixture[str],
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import harness.sim

    ran: list[object] = []
    monkeypatch.setattr(harness.sim, "compare", lambda sc: ran.append(sc) or [])
    # a bad value after good ones: refused before the good ones ran (it used to run them, then refuse)
    assert main(["sim", "--sweep", "h_s=0.01,0.005,-1", "--duration", "2"]) == 2
    err = capsys.readouterr().err
    assert ran == [] and "h_s=-1.0: sampling interval must be a finite number > 0 s" in err
    assert "note:" not in err  # a refused command prints only its refusal
    assert main(["sim", "--sweep", "h_s=", "--duration", "2"]) == 2
    err = capsys.readouterr().err
    assert "--sweep='h_s=': must be KEY=V1,V2,…" in err and "note:" not in err


def test_sim_markdown_prints_the_metrics_as_a_markdown_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--duration", "1", "--set", "sim.transient_s=0.5", "--markdown"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[:3] == ["| metric | value |", "|---|---|", "| controller | tarc |"], lines
    assert main(["sim", "--duration", "1", "--markdown", "--json"]) == 2
    assert "--markdown=True: cannot be combined with --json" in capsys.readouterr().err


def test_parse_sweep_errors() -> None:
    assert parse_sweep('path.kind="circle","line"') == ("path.kind", ["circle", "line"])
    for bad in ("h_s", "=1,2", "h_s=", "h_s=1,,2"):
        with pytest.raises(ConfigError):
            parse_sweep(bad)
    with pytest.raises(ConfigError, match="ends with a comma: a value is missing after it"):
        parse_sweep("h_s=0.01,0.02,")
    with pytest.raises(ConfigError, match=r"each value once: 0\.01 given again"):
        parse_sweep("h_s=0.01,0.02,1e-2")  # the same number however written: its row would print twice
    assert parse_sweep("seed=1,true") == ("seed", [1, True])  # not the same value (the scenario judges it)


def test_theory_gains_file_sets_dimension(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "gains3.json"
    f.write_text(json.dumps({"k1": [25.0, 16.0, 9.0], "k2": [10.0, 8.0, 6.0]}), encoding="utf-8")
    assert main(["theory", "--gains-file", str(f), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["gains"]["k1"]) == 3 and len(out["theorem1"]["certificate"]["P"]) == 6


def test_bench_step_counts_bounded_before_anything_runs(capsys: pytest.CaptureFixture[str],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """`bench controller --idle-steps 20000` timed the whole bench, slept 200 s and then died in an
    IndexError (the idle steps replay the stream of --steps samples); `--steps 1e11` (controller or
    transport) in a numpy MemoryError traceback. Each is a configuration error naming the flag, first."""
    import harness.bench.controller as bench_controller
    import harness.bench.transport as bench_transport

    monkeypatch.setattr(bench_controller, "IDLE_S", 0.0)  # were the idle steps run, they would run fast

    def no_transport(*_: object) -> None:
        raise AssertionError("bench transport started")

    monkeypatch.setattr(bench_transport, "CpuLatencyRequest", no_transport)
    assert main(["bench", "controller", "--idle-steps", "10001"]) == 2
    assert "--idle-steps=10001: must be >= 0 and at most --steps = 10000" in capsys.readouterr().err
    for what, least in (("controller", 10000), ("transport", 1000)):
        assert main(["bench", what, "--steps", "100000000000"]) == 2
        err = capsys.readouterr().err
        assert f"--steps=100000000000: at least {least} " in err and "at most 1000000" in err, err
    assert main(["bench", "controller", "--steps", "5"]) == 2  # the default --idle-steps 200 is not the problem
    err = capsys.readouterr().err
    assert "--steps=5: at least 10000 " in err and "--idle-steps" not in err, err


def test_theory_bad_omega_sweep_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["theory", "--omega-sweep", "1,x"]) == 2
    assert "--omega-sweep='1,x'" in capsys.readouterr().err


def test_bench_refuses_the_lockstep_flags_for_the_other_benchmarks(capsys: pytest.CaptureFixture[str]) -> None:
    for what in ("controller", "transport"):
        assert main(["bench", what, "--repeats", "2", "--profile"]) == 2
        err = capsys.readouterr().err
        assert f"--repeats=2: belongs to `bench lockstep`, not `bench {what}`" in err and "--profile" in err


def test_bench_refuses_the_step_flags_where_they_would_be_ignored(capsys: pytest.CaptureFixture[str]) -> None:
    """`bench lockstep --steps 20000` ran the lockstep bench and dropped --steps unsaid (it had a default, so
    it could not tell it was given); --idle-steps likewise for lockstep and transport."""
    assert main(["bench", "lockstep", "--steps", "20000", "--idle-steps", "5"]) == 2
    err = capsys.readouterr().err
    assert "--steps=20000: belongs to `bench controller` and `bench transport`, not `bench lockstep`" in err
    assert "--idle-steps=5: belongs to `bench controller`, not `bench lockstep`" in err
    assert main(["bench", "transport", "--idle-steps", "5"]) == 2
    assert "--idle-steps=5: belongs to `bench controller`, not `bench transport`" in capsys.readouterr().err


def test_set_reads_numbers_toml_spells_otherwise_as_those_numbers() -> None:
    """--set h_s=.01 (no TOML float: it has no leading digit) was read as the string '.01', which the
    numeric field refuses since quoted numbers are refused; a word stays a string."""
    import argparse

    from harness.cli.common import scenario_overrides

    ov = scenario_overrides(argparse.Namespace(set=["h_s=.01", "duration_s=3.", "sim.transient_s=+.5e1",
                                                    "controller.m_hat=nominal", "controller.k1=25", "rig=007"]))
    assert ov["h_s"] == 0.01 and ov["duration_s"] == 3.0 and ov["sim.transient_s"] == 5.0
    assert ov["controller.m_hat"] == "nominal" and ov["controller.k1"] == 25
    assert ov["rig"] == "007"  # digits TOML refuses stay a string: a rig may be named so
    assert main(["sim", "--duration", "1", "--set", "h_s=.01", "--set", "sim.transient_s=.5"]) == 0


def test_run_help_lists_each_failure_once(capsys: pytest.CaptureFixture[str]) -> None:
    """`run --help`'s exit-code paragraph named "the tracking diverged" twice among the verdict's failures."""
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert out.count("the tracking diverged") == 1, out
