"""`tarc-hil theory --sampled | --validate | --theorem2-readings`: JSON keys, the map, bad values
(exit 2 before any computation), the Theorem 2 sentence."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from harness.cli import main

from tests.conftest import REPO


def test_sampled_json_has_the_issue_keys(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["theory", "--sampled", "--controller", "tdc", "--h", "0.01", "--latency-ms", "2", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)["sampled"]
    for key in ("controller", "m_inv_m_hat_eigenvalues", "latency_s", "stable_h_intervals_s", "h_min_s", "h_max_s",
                "spectral_radius_at_h"):
        assert key in rep, key
    assert rep["controller"] == "tdc" and rep["latency_s"] == pytest.approx(0.002)
    lo, hi = rep["stable_h_intervals_s"][0]
    assert (rep["h_min_s"], rep["h_max_s"]) == (lo, hi) and lo < 0.01 < hi and rep["spectral_radius_at_h"] < 1.0
    # ratio mode names the ratio; no --h: no spectral radius at h
    assert main(["theory", "--sampled", "--controller", "ftdc", "--m-hat-ratio", "1.6", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)["sampled"]
    assert rep["m_hat_ratio"] == 1.6 and rep["mode"] == "ratio" and "spectral_radius_at_h" not in rep
    assert main(["theory", "--sampled", "--h", "0.01"]) == 0  # TARC: its F-TDC loop beside the boundary layer's
    assert "F-TDC loop (ĉ = 0, bounds TARC in every regime)" in capsys.readouterr().out


def test_sampled_text_and_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "sub" / "map.png"
    assert main(["theory", "--sampled", "--controller", "tdc", "--h", "0.01", "--map", str(png)]) == 0
    out = capsys.readouterr().out
    assert "exact sampled-data stability of TDC" in out and "at h = 10 ms: spectral radius" in out
    assert f"map: {png}" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the interval reaching the scan's floor has h_min at most that floor; without --h, how to get ρ
    assert "stable h-intervals (ms): [≤0.5, " in out and "h_min ≤ 0.5 ms, h_max = " in out
    assert "--h S adds the spectral radius" not in out
    assert main(["theory", "--sampled", "--controller", "tdc"]) == 0
    assert "(--h S adds the spectral radius at that h)" in capsys.readouterr().out


@pytest.mark.parametrize("args, needle", [
    (["--sampled", "--h", "-1"], "--h=-1.0"),
    (["--sampled", "--h", "inf"], "--h=inf"),
    (["--sampled", "--latency-ms", "-2"], "--latency-ms='-2'"),
    (["--sampled", "--latency-ms", "100000"], "--latency-ms='100000': must be below 100000 ms"),
    (["--n", "-3"], "--n=-3: plant dimension must be an integer from 1 to 64"),
    (["--n", "1000"], "--n=1000: plant dimension must be an integer from 1 to 64: scalar gains give every joint"),
    (["--k1", "30", "--gains-file", "g.json"], "--gains-file='g.json': sets K1 and K2: give it or --k1/--k2, not both"),
    (["--sampled", "--latency-ms", "1,2"], "one latency"),
    (["--sampled", "--m-hat-ratio", "0"], "--m-hat-ratio='0'"),
    (["--sampled", "--m-hat-ratio", "1,x"], "--m-hat-ratio='1,x'"),
    (["--sampled", "--c-hat", "-0.5"], "--c-hat=-0.5"),
    (["--sampled", "--controller", "tdc", "--c-hat", "1"], "not to --controller tdc"),
    (["--sampled", "--k1", "-3"], "controller.k1"),
    (["--sampled", "--k2", "nan"], "k2=nan"),
    (["--sampled", "--h", "0.001", "--varsigma", "0.001", "--controller", "ftdc"], "controller.estimator.window_s=0.001"),
    (["--sampled", "--map", "m.svg"], "--map='m.svg'"),
    (["--map", "m.png"], "use it with --sampled"),
    (["--sampled", "--validate"], "cannot be combined"),
    (["--sampled", "--empirical"], "--empirical"),
    (["--validate", "--sim-duration", "0"], "--sim-duration=0.0"),
    (["--markdown"], "--markdown=True: applies to the --validate and --theorem2-readings tables, not to the Theorem 1/2"),
    (["--sampled", "--markdown"], "not to --sampled"),
    (["--omega-sweep", "3,5", "--markdown"], "its table is Markdown already"),
    (["--validate", "--markdown", "--json"], "cannot be combined with --json"),
    # flags the chosen mode would ignore
    (["--latency-ms", "5"], "--latency-ms='5': belongs to the sampled-data analysis: use it with --sampled or --validate"),
    (["--controller", "tdc"], "--controller='tdc': belongs to the sampled-data analysis"),
    (["--m-hat-ratio", "1.6"], "--m-hat-ratio='1.6': belongs to the sampled-data analysis"),
    (["--c-hat", "0.5"], "--c-hat=0.5: belongs to the sampled-data analysis"),
    (["--theorem2-readings", "--latency-ms", "5"], "(not used by --theorem2-readings)"),
    (["--omega-sweep", "5", "--controller", "ftdc"], "(not used by --omega-sweep)"),
    (["--sim-duration", "5"], "--sim-duration=5.0: is the length of --validate's sim runs"),
    (["--sampled", "--sim-duration", "5"], "--sim-duration=5.0: is the length of --validate's sim runs"),
    (["--validate", "--c-hat", "0.5"], "--c-hat=0.5: applies to --sampled only"),
    (["--omega-sweep", "5", "--k1", "100"], "--k1=100.0: is not used by --omega-sweep"),
    (["--omega-sweep", "5", "--gains-file", "g.json"], "--gains-file='g.json': is not used by --omega-sweep"),
    (["--theorem2-readings", "--gains-file", "g.json"], "--gains-file='g.json': is not used by --theorem2-readings"),
])
def test_bad_values_exit_2_naming_the_value(args: list[str], needle: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import harness.theory_sampled as ts

    def never(*a: object, **k: object) -> None:
        raise AssertionError("computation started before the flags were checked")

    monkeypatch.setattr(ts, "sampled_theory", never)
    monkeypatch.setattr(ts, "validation_rows", never)
    monkeypatch.chdir(tmp_path)
    assert main(["theory", *args]) == 2
    err = capsys.readouterr().err
    assert "configuration error" in err and needle in err, err
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_gains_file_of_more_joints_than_the_bound_is_refused_before_computing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """--n is bounded, and so is the dimension a gains file sets (theory_report's rule: 64 diagonal
    joints took 58 s without a line); from 16 joints the CLI says it takes a while."""
    import controller.theory.theorem1 as t1

    def never(*a: object, **k: object) -> None:
        raise AssertionError("Theorem 1 started")

    monkeypatch.setattr(t1, "theorem1_h_max", never)
    f = tmp_path / "g.json"
    f.write_text(json.dumps({"k1": [25.0] * 65, "k2": [10.0] * 65}), encoding="utf-8")
    assert main(["theory", "--gains-file", str(f)]) == 2
    err = capsys.readouterr().err
    assert "n=65: plant dimension (of K1, K2) must be at most 64" in err, err
    f.write_text(json.dumps({"k1": [25.0] * 16, "k2": [10.0] * 16}), encoding="utf-8")
    with pytest.raises(AssertionError, match="Theorem 1 started"):
        main(["theory", "--gains-file", str(f)])
    assert "note: n = 16: Theorem 1's search grows with the plant dimension" in capsys.readouterr().err


def test_map_in_an_unwritable_place_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "a-file"
    f.write_text("x")
    assert main(["theory", "--sampled", "--map", str(f / "map.png")]) == 2
    assert "--map" in capsys.readouterr().err


@pytest.mark.slow
def test_validate_prints_the_bounds_beside_the_sim(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["theory", "--validate", "--controller", "tdc", "--m-hat-ratio", "1", "--latency-ms", "0",
                 "--sim-duration", "4", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 1
    r = rows[0]
    assert r["controller"] == "tdc" and r["m_hat_ratio"] == 1.0 and r["latency_s"] == 0.0
    assert r["theorem1_h_max_s"] == pytest.approx(0.0539, abs=5e-4) and r["theorem1_h_allowed_s"] == r["theorem1_h_max_s"]
    assert r["continuous_delay_margin_s"] == pytest.approx(0.1295, abs=1e-3)
    assert r["predicted_h_max_s"] is not None and r["sim_h_high_s"] is not None
    assert main(["theory", "--validate", "--controller", "ftdc", "--m-hat-ratio", "1", "--latency-ms", "5",
                 "--sim-duration", "4", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert "| ftdc | 1 | 5 | — (Thm 2: none) |" in out and "Thm 1: h ≤ ms" in out


@pytest.mark.parametrize("flags", [["--k1", "100", "--k2", "20"], ["--gains-file", "g.json"]])
def test_validate_analyses_the_gains_given(flags: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    import harness.theory_sampled as ts

    (tmp_path / "g.json").write_text(json.dumps({"k1": [[100, 0], [0, 100]], "k2": [[20, 0], [0, 20]]}))
    monkeypatch.chdir(tmp_path)
    seen = []

    def rows(laws: object, ratios: object, lats: object, duration_s: float, base: object) -> list[dict[str, object]]:
        seen.append(base)
        return []  # the sims are not the point: which gains they would run

    monkeypatch.setattr(ts, "validation_rows", rows)
    assert main(["theory", "--validate", "--controller", "tdc", "--m-hat-ratio", "1", "--latency-ms", "0",
                 *flags, "--json"]) == 0
    from harness.scenario.build import law_config

    cfg = law_config(seen[0])
    assert cfg.k1_matrix.tolist() == [[100.0, 0.0], [0.0, 100.0]] and cfg.k2_matrix.tolist() == [[20.0, 0.0], [0.0, 20.0]]


def test_the_theorem_1_2_report_explains_theorem_2_in_one_sentence(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["theory", "--k1", "25", "--k2", "10", "--n", "1"]) == 0
    out = capsys.readouterr().out
    status = [line for line in out.splitlines() if line.startswith("Theorem 2 status: ")]
    assert len(status) == 1 and status[0].count(". ") == 0 and status[0].endswith("instead.")
    assert "with these gains the sampling interval must not exceed" in out


@pytest.mark.slow
def test_theorem2_readings_search() -> None:
    """As printed (and with its signs flipped) no window admits an h; dropping the P B̆ coupling
    removes the obstruction at long windows (the table: tarc-hil theory --theorem2-readings)."""
    from harness.theory_tables import theorem2_h_max_reading

    assert theorem2_h_max_reading(25, 10, 2, math.inf, "printed", starts=1)["h_max_s"] == 0.0
    assert theorem2_h_max_reading(25, 10, 2, math.inf, "signs flipped", starts=1)["h_max_s"] == 0.0
    dropped = theorem2_h_max_reading(25, 10, 2, math.inf, "P B̆ coupling dropped", starts=1)
    assert dropped["h_max_s"] > 0.0 and dropped["kbar"] == 0.0
    with pytest.raises(Exception, match="reading"):
        theorem2_h_max_reading(25, 10, 2, 1.0, "mine")


def test_sampled_analyses_the_scenario_given_by_set_and_payload(capsys: pytest.CaptureFixture[str]) -> None:
    """The review's case in scenario mode: payload 0, M̂ = 1.6 × nominal: stable only up to ~23 ms."""
    assert main(["theory", "--sampled", "--controller", "tdc", "--payload-kg", "0", "--set", "controller.m_hat_scale=1.6",
                 "--h", "0.03", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)["sampled"]
    assert rep["payload_kg"] == 0.0 and rep["m_hat_scale"] == 1.6
    assert rep["m_inv_m_hat_eigenvalues"] == pytest.approx([1.6, 1.6])
    assert 0.015 < rep["h_max_s"] < 0.03 and rep["spectral_radius_at_h"] > 1.0
    assert main(["theory", "--sampled", "--set", "controller.k1=-1"]) == 2
    assert "controller.k1" in capsys.readouterr().err
    assert main(["theory", "--set", "h_s=1"]) == 2
    assert "use them with --sampled or --validate" in capsys.readouterr().err


def test_the_empirical_breakdown_says_what_it_counts_as_bounded() -> None:
    from harness.report.text import format_theory_report
    from harness.theory import theory_report

    text = format_theory_report(theory_report(25.0, 10.0, n=2, lam=2, varsigma=0.025, empirical=True,
                                              empirical_fn=lambda k1, k2, law: 0.137))
    assert "empirical breakdown (ftdc)" in text and "max ‖e1‖ < 2 rad (a saturated limit cycle counts)" in text
    assert "can lie above the exact region" in text
    assert "empirical breakdown" not in format_theory_report(theory_report(25.0, 10.0, n=2, lam=2, varsigma=0.025))


def test_validate_notes_a_short_sim_and_the_laws_judged_on_their_linear_loop() -> None:
    from harness.cli.theory import validate_notes
    from harness.scenario import Scenario

    sc = Scenario()
    assert validate_notes(("tdc", "ftdc"), None, sc) == []
    short = validate_notes(("tdc",), 5.0, sc)
    assert len(short) == 1 and short[0].startswith("--sim-duration 5 s is below the default")
    assert any("linear loop" in n for n in validate_notes(("asmc",), None, sc))
    assert any("linear loop" in n for n in validate_notes(("tarc",), None, sc))


def test_tarcs_f_tdc_loop_marks_an_interval_open_at_the_scans_floor(capsys: pytest.CaptureFixture[str]) -> None:
    from harness.cli.main import main

    assert main(["theory", "--sampled", "--h", "0.01"]) == 0
    out = capsys.readouterr().out
    assert "stable h-intervals (ms): [≤0.5, " in out  # TARC's own line
    assert "F-TDC loop (ĉ = 0, bounds TARC in every regime): stable h-intervals (ms) [≤0.5, " in out  # and its loop's


def _keys(value: object, prefix: str = "") -> set[str]:
    """Every key of a JSON document, nested ones included (rows of a list: the first row's)."""
    if isinstance(value, list) and value and isinstance(value[0], dict):
        return _keys(value[0], prefix)
    if not isinstance(value, dict):
        return set()
    out = set()
    for k, v in value.items():
        out.add(k)
        if k not in ("certificate", "plant", "gains"):  # matrices and certificate parts, named by their parent
            out |= _keys(v)
    return out


@pytest.mark.parametrize("args", [[], ["--sampled", "--h", "0.01", "--map", "MAP"], ["--omega-sweep", "5"],
                                  ["--sampled", "--controller", "tdc", "--m-hat-ratio", "1.6"]])
def test_every_json_key_is_documented(args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = (REPO / "docs" / "theory.md").read_text(encoding="utf-8")
    section = doc.split("### `--json`: the keys", 1)[1].split("\n## ", 1)[0]
    args = [str(tmp_path / "m.png") if a == "MAP" else a for a in args]
    assert main(["theory", *args, "--json"]) == 0
    missing = sorted(k for k in _keys(json.loads(capsys.readouterr().out)) if not re.search(rf"\b{re.escape(k)}\b", section))
    assert missing == [], f"keys of theory {' '.join(args)} --json not in docs/theory.md: {missing}"
