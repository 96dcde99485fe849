"""`tarc-hil sweep`: grids, rows, files, determinism, the local pool and a Dask LocalCluster."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError
from harness.cli.main import main
from harness.scenario import Scenario
from harness.sweep import ROW_KEYS, parse_range, realtime_parallelism, uub_of_truth

GRID = ["--controller", "tdc", "--duration", "3", "--h", "0.01:0.02:2", "--delay-ms", "0:8:2", "--quiet"]


def run_cli(out: Path, *extra: str) -> tuple[int, dict]:
    code = main(["sweep", *GRID, "--out", str(out), *extra])
    return code, json.loads((out / "sweep.json").read_text())


def test_parse_range() -> None:
    assert parse_range("0:10:3", "--x") == (0.0, 5.0, 10.0)
    assert parse_range("4", "--x", 1e-3) == (0.004,)
    assert parse_range("2:2:1", "--x") == (2.0,)
    for bad in ("a:b:c", "1:0:3", "0:1:0", "0:1:2.5", "1:2", "-1", "nan"):
        with pytest.raises(ConfigError):
            parse_range(bad, "--x")
    with pytest.raises(ConfigError, match="A:B:1 is A alone, so B must equal A"):
        parse_range("0.004:0.04:1", "--h")  # it gave (0.004,), the 0.04 dropped without a word


def test_the_sweep_writes_its_files_and_the_same_grid_gives_byte_identical_rows(tmp_path: Path) -> None:
    code, a = run_cli(tmp_path / "a", "--jobs", "2")
    assert code == 0
    assert (tmp_path / "a" / "stability_map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = a["rows"]
    assert len(rows) == 4 and all(list(r)[: len(ROW_KEYS)] == list(ROW_KEYS) for r in rows)
    assert {(r["h_s"], r["delay_s"]) for r in rows} == {(0.01, 0.0), (0.01, 0.008), (0.02, 0.0), (0.02, 0.008)}
    assert all(r["controller"] == "tdc" and r["seed"] == 0 and r["verdict"] in ("pass", "fail") for r in rows)
    assert all(isinstance(r["within_paper_bound"], bool) for r in rows)  # TDC: Theorem 1 applies
    assert a["theory"]["theorem1_h_max_s"] == pytest.approx(0.0539, abs=5e-4)
    by = {(r["h_s"], r["delay_s"]): r for r in rows}
    assert by[(0.01, 0.0)]["stable"] and by[(0.01, 0.0)]["within_sampled_region"]
    assert not by[(0.01, 0.008)]["stable"] and not by[(0.01, 0.008)]["within_sampled_region"]
    code, b = run_cli(tmp_path / "b", "--jobs", "1")
    assert code == 0
    assert json.dumps(a["rows"]) == json.dumps(b["rows"])


def test_seeds_and_the_jitter_axis(tmp_path: Path) -> None:
    code = main(["sweep", "--duration", "2.5", "--h", "0.01", "--jitter-ms", "0:2:2", "--delay-ms", "3",
                 "--jitter-dist", "normal", "--seeds", "2", "--quiet", "--no-map", "--out", str(tmp_path)])
    assert code == 0
    doc = json.loads((tmp_path / "sweep.json").read_text())
    rows = doc["rows"]
    assert [(r["jitter_s"], r["seed"]) for r in rows] == [(0.0, 0), (0.0, 1), (0.002, 0), (0.002, 1)]
    assert all(r["delay_s"] == 0.003 and r["controller"] == "tarc" and r["within_paper_bound"] is None for r in rows)
    assert rows[0]["rms_tracking_error_rad"] != rows[1]["rms_tracking_error_rad"]  # seeds differ
    assert not (tmp_path / "stability_map.png").exists()


def test_bad_sweep_flags_are_configuration_errors(tmp_path: Path, capsys) -> None:
    for argv in (["--h", "0.01:0.02:2", "--delay-ms", "0:1:2", "--jitter-ms", "0:1:2"],
                 ["--h", "0.01:0.02:2", "--delay-ms", "3"],
                 ["--h", "0:0.02:2", "--delay-ms", "0:1:2"],
                 ["--h", "0.01", "--delay-ms", "0:1:2", "--seeds", "0"],
                 ["--h", "0.01", "--delay-ms", "0:1:2", "--executor", "ray://x"]):
        assert main(["sweep", *argv, "--quiet", "--out", str(tmp_path / "x")]) == 2, argv
    assert "configuration error" in capsys.readouterr().err


def test_the_uub_rule() -> None:
    sc = Scenario()
    t = np.linspace(0.0, 20.0, 2001)
    assert uub_of_truth(sc, t, 0.1 + 0.0 * t, False)[0]
    assert not uub_of_truth(sc, t, 0.1 * np.exp(0.2 * t), False)[0]
    assert uub_of_truth(sc, t, 0.001 * np.exp(0.1 * t), False)[0]  # below the floor: not judged growing
    assert not uub_of_truth(sc, t, 0.1 + 0.0 * t, True)[0]
    assert realtime_parallelism(4, cpus=2) == 1 and realtime_parallelism(4, cpus=16) == 4


def test_the_sweep_runs_on_a_dask_cluster(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster:
        address = cluster.scheduler_address.removeprefix("tcp://")
        code, d = run_cli(tmp_path / "dask", "--executor", f"dask://{address}")
    assert code == 0 and (tmp_path / "dask" / "stability_map.png").exists()
    code, local = run_cli(tmp_path / "local")
    assert json.dumps(d["rows"]) == json.dumps(local["rows"])


# ----------------------------------------------------------------------------- flag checks (review findings)
def sweep_err(capsys: pytest.CaptureFixture[str], tmp_path: Path, *argv: str) -> str:
    """stderr of a sweep that must stop with exit code 2 before running anything."""
    assert main(["sweep", *argv, "--quiet", "--out", str(tmp_path / "x")]) == 2, argv
    assert not (tmp_path / "x").exists(), argv  # refused before the out dir is made
    return capsys.readouterr().err


def test_a_missing_or_doubled_axis_says_which_flag_is_needed(tmp_path: Path, capsys) -> None:
    err = sweep_err(capsys, tmp_path, "--h", "0.005:0.02:2", "--seeds", "1")
    assert "one of --delay-ms A:B:N or --jitter-ms A:B:N is required" in err and "None" not in err
    err = sweep_err(capsys, tmp_path, "--h", "0.005:0.02:2", "--delay-ms", "0:4:2", "--jitter-ms", "0:1:2")
    assert "both are ranges" in err and "None" not in err
    err = sweep_err(capsys, tmp_path, "--h", "0.005:0.02:2", "--delay-ms", "3")
    assert "--delay-ms='3': is one value, not a range" in err
    from harness.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices["sweep"]
    helps = {a.dest: a.help for a in sub._actions}
    assert "exactly one of --delay-ms / --jitter-ms must be a range" in helps["delay_ms"]
    assert "exactly one of --delay-ms / --jitter-ms must be a range" in helps["jitter_ms"]


@pytest.mark.parametrize(("extra", "expected"), [
    (["--seeds", "0"], "--seeds=0: must be an integer >= 1"),
    (["--jobs", "0"], "--jobs=0: must be an integer >= 1"),
    (["--executor", "bogus"], "--executor='bogus': must be 'local' or dask://HOST:PORT"),
    # no scheduler address (dask's own parser raised ValueError on these)
    (["--executor", "dask://host"], "--executor='dask://host': must be dask://HOST:PORT"),
    (["--executor", "dask://host:notaport"], "--executor='dask://host:notaport': must be dask://HOST:PORT"),
    (["--executor", "dask://a:b:c"], "--executor='dask://a:b:c': must be dask://HOST:PORT"),
    (["--executor", "dask://host:99999"], "PORT an integer in 1..65535"),
    (["--executor", "dask://:8786"], "--executor='dask://:8786': must be dask://HOST:PORT"),
    (["--h", "0:0.02:2"], "--h='0:0.02:2': values must be finite and > 0"),
    (["--h", "0.005:0.02:100000"], "--h='0.005:0.02:100000': N in A:B:N must be <= 10000"),
])
def test_each_flag_gets_its_own_error_even_without_an_axis(tmp_path: Path, capsys, extra: list[str],
                                                            expected: str) -> None:
    argv = ["--h", "0.005:0.02:2", *extra]
    err = sweep_err(capsys, tmp_path, *argv)
    assert expected in err
    err = sweep_err(capsys, tmp_path, *argv, "--delay-ms", "0:4:2")  # and alone once the axis is there
    assert expected in err and "--delay-ms/--jitter-ms" not in err


def test_every_problem_is_named_in_one_message(tmp_path: Path, capsys) -> None:
    err = sweep_err(capsys, tmp_path, "--h", "0:0.02:2", "--seeds", "0", "--jobs", "0", "--executor", "bogus")
    for part in ("--h='0:0.02:2'", "--delay-ms/--jitter-ms='<missing>'", "--seeds=0", "--jobs=0", "--executor='bogus'"):
        assert part in err


def test_the_runs_of_a_grid_are_capped(tmp_path: Path, capsys) -> None:
    err = sweep_err(capsys, tmp_path, "--h", "0.005:0.02:5000", "--delay-ms", "0:4:5000")
    assert "runs=25000000: 5000 h × 5000 delay × 1 seed(s)" in err and "at most 10000" in err


@pytest.mark.parametrize("flag", ["--delay-ms", "--jitter-ms"])
def test_a_bad_link_value_is_reported_alike_on_either_flag(tmp_path: Path, capsys, flag: str) -> None:
    for other in ([], ["--jitter-ms" if flag == "--delay-ms" else "--delay-ms", "0:1:2"]):
        err = sweep_err(capsys, tmp_path, "--h", "0.005:0.02:2", flag, "abc", *other)
        assert f"{flag}='abc': must be A:B:N (from A to B in N steps) or a single number" in err
        assert "required" not in err and "range A:B:N (the swept axis)" not in err


@pytest.mark.parametrize(("flag", "value", "rule"), [
    ("--h", "-0.01:0.02:2", "values must be finite and > 0"),
    ("--delay-ms", "-1:4:2", "values must be finite and >= 0"),
    ("--jitter-ms", "-1:4:2", "values must be finite and >= 0"),
])
def test_a_range_starting_with_a_minus_reaches_the_range_rule(tmp_path: Path, capsys, flag: str, value: str,
                                                              rule: str) -> None:
    argv = {"--h": "0.005:0.02:2", "--delay-ms": "0:4:2"}
    argv[flag] = value
    if flag == "--jitter-ms":
        argv["--delay-ms"] = "1"
    err = sweep_err(capsys, tmp_path, *[x for kv in argv.items() for x in kv])
    assert f"{flag}='{value}': {rule}" in err and "expected one argument" not in err


def test_join_dash_values_only_touches_the_sweeps_range_flags() -> None:
    from harness.cli.sweep import join_dash_values

    assert join_dash_values(["sweep", "--h", "-0.01:0.02:2", "--delay-ms", "-inf", "--out", "d"]) == \
        ["sweep", "--h=-0.01:0.02:2", "--delay-ms=-inf", "--out", "d"]
    assert join_dash_values(["sweep", "--h", "0.01", "--jitter-ms", "--quiet"]) == \
        ["sweep", "--h", "0.01", "--jitter-ms", "--quiet"]  # a following option stays an option
    assert join_dash_values(["sim", "--h", "-0.01:1"]) == ["sim", "--h", "-0.01:1"]


def test_an_infinite_range_end_is_refused_before_numpy_sees_it() -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "invalid value encountered in multiply" would fail here
        for bad in ("0.005:inf:2", "0:nan:3", "-inf:0:2"):
            with pytest.raises(ConfigError, match="values must be finite"):
                parse_range(bad, "--x")
        with pytest.raises(ConfigError, match="N in A:B:N must be an integer"):
            parse_range("0:1:inf", "--x")


def test_set_h_s_is_refused_since_h_sets_it(tmp_path: Path, capsys) -> None:
    err = sweep_err(capsys, tmp_path, "--h", "0.005:0.02:2", "--delay-ms", "0:4:2", "--set", "h_s=0.5")
    assert "--set='h_s=0.5'" in err and "--h" in err
    assert main(["sweep", "--h", "0.01", "--delay-ms", "0:0:1", "--duration", "2.5", "--set", "seed=3",
                 "--quiet", "--no-map", "--out", str(tmp_path / "ok")]) == 0  # other keys still go


# ----------------------------------------------------------------------------- the map, a stale map, jobs
def test_the_map_legend_is_outside_the_axes_and_names_lines_beyond_them() -> None:
    from matplotlib.transforms import Bbox

    from harness.report.sweep_map import line_label, sweep_map_figure
    from harness.sweep import SweepSpec

    spec = SweepSpec(base=Scenario(), h_values_s=(0.005, 0.02), axis="delay", axis_values_s=(0.0, 0.004))
    rows = [{"h_s": h, "latency_p99_s": d, "uub": True, "stable": True, "verdict": "pass"}
            for h in (0.005, 0.02) for d in (0.001, 0.01)]
    fig = sweep_map_figure(spec, rows, {"theorem1_h_max_s": 0.0539, "continuous_delay_margin_s": 0.1295}, (12, 9))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    assert ax.get_legend() is None and len(fig.legends) == 1
    legend_box = fig.legends[0].get_window_extent(renderer)
    assert not Bbox.intersection(legend_box, ax.get_window_extent(renderer))  # hides no marker
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any(t.startswith("Theorem 1: h + d = 53.9 ms (beyond the axes") for t in labels)
    assert any(t.startswith("continuous-delay margin: h + d = 129.5 ms (beyond the axes") for t in labels)
    assert line_label("Theorem 1", 0.02, (4.0, 26.0), 12.0) == "Theorem 1: h + d = 20.0 ms"  # crosses the axes
    assert "below the axes" in line_label("Theorem 1", 0.002, (4.0, 26.0), 12.0)


def test_no_map_removes_an_earlier_map_and_says_so(tmp_path: Path, capsys) -> None:
    old = tmp_path / "stability_map.png"
    old.write_bytes(b"\x89PNG old")
    assert main(["sweep", "--h", "0.01", "--delay-ms", "0:0:1", "--duration", "2.5", "--quiet", "--no-map",
                 "--out", str(tmp_path)]) == 0
    assert (tmp_path / "sweep.json").exists() and not old.exists()
    assert f"removed {old}" in capsys.readouterr().err


def test_clamped_realtime_jobs_are_said(tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    import harness.sweep as sweep_mod

    seen: dict[str, object] = {}

    def fake_run_sweep(spec: object, out_dir: str, *, jobs: int, executor: str, progress: object,
                       draw_map: bool, resume: bool) -> sweep_mod.SweepResult:
        seen["jobs"] = jobs
        path = Path(out_dir) / "sweep.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("{}")
        return sweep_mod.SweepResult([], {"theorem1_h_max_s": 0.05, "continuous_delay_margin_s": None}, [], path,
                                     None, 0.0)

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(sweep_mod, "run_sweep", fake_run_sweep)
    argv = ["sweep", "--mode", "realtime", "--h", "0.01", "--delay-ms", "1:2:2", "--quiet", "--out", str(tmp_path)]
    assert main([*argv, "--jobs", "4"]) == 0
    err = capsys.readouterr().err
    assert "--jobs 4 clamped to 1" in err and "2 CPU(s)" in err and err.count("clamped") == 1
    assert main([*argv, "--jobs", "1"]) == 0
    assert "clamped" not in capsys.readouterr().err
    assert sweep_mod.realtime_jobs_note(4, cpus=16) is None and "clamped to 2" in str(sweep_mod.realtime_jobs_note(4, cpus=8))


def test_a_realtime_sweep_over_earlier_runs_prints_only_its_refusal(tmp_path: Path, capsys,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import harness.sweep as sweep_mod

    def never(*a: object, **k: object) -> None:
        raise AssertionError("the sweep started")

    monkeypatch.setattr(sweep_mod, "run_sweep", never)
    from harness.scenario import Scenario

    argv = ["sweep", "--mode", "realtime", "--h", "0.01", "--delay-ms", "1:2:2", "--out", str(tmp_path)]
    cells = sweep_mod.SweepSpec(base=Scenario(), h_values_s=(0.01,), axis="delay", axis_values_s=(0.001, 0.002),
                                mode="realtime").cells()  # the grid of argv
    (tmp_path / "runs" / cells[1].name).mkdir(parents=True)
    (tmp_path / "runs" / cells[1].name / "summary.json").write_text("{}")  # an earlier run of one cell
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "holds the runs of an earlier realtime sweep (1 of this grid's cells" in err, err
    assert err.startswith("tarc-hil: configuration error: --out="), err  # no header line or note before it


@pytest.mark.parametrize("out", ["afile", "afile/sub"])
def test_a_sweep_whose_out_is_a_file_prints_only_its_refusal(tmp_path: Path, capsys, out: str) -> None:
    (tmp_path / "afile").write_text("mine")
    assert main(["sweep", "--h", "0.01", "--delay-ms", "0:2:2", "--duration", "2.5", "--out", str(tmp_path / out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tarc-hil: configuration error: --out='{tmp_path / out}': must be a directory"), err
    assert (tmp_path / "afile").read_text() == "mine"


def test_an_empty_out_is_refused_not_taken_for_the_current_directory(tmp_path: Path, capsys,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """`--out ""` (an unset "$OUT") wrote sweep.json into the current directory; run, report and recover
    refuse an empty --out."""
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", "--h", "0.01", "--delay-ms", "0:2:2", "--duration", "2.5", "--out", ""]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tarc-hil: configuration error: --out='': must name a directory (it is empty"), err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("address", ["localhost:8786", "10.0.0.7:8786", "sched.example.com:1", "[::1]:8786",
                                     "[fe80::1%eth0]:65535"])
def test_a_dask_scheduler_address_of_host_and_port_is_taken(address: str) -> None:
    """The address check refuses what dask cannot parse, never a HOST:PORT it can (an IPv6 host in brackets)."""
    from harness.sweep import run_problems

    assert run_problems(1, f"dask://{address}", "lockstep") == []


def test_an_interrupted_sweep_keeps_the_rows_of_the_cells_that_finished(tmp_path: Path, capsys,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C (KeyboardInterrupt) at the third of four cells: sweep.json holds the first two rows, says
    the grid is incomplete, and an earlier map (of another grid) is removed; exit 1, naming the file."""
    import harness.sweep as sweep_mod

    real = sweep_mod._run_cell_payload
    started: list[int] = []

    def third_interrupted(payload):  # type: ignore[no-untyped-def]
        started.append(1)
        if len(started) == 3:
            raise KeyboardInterrupt
        return real(payload)

    monkeypatch.setattr(sweep_mod, "_run_cell_payload", third_interrupted)
    old_map = tmp_path / "stability_map.png"
    old_map.write_bytes(b"\x89PNG an earlier sweep's")
    code = main(["sweep", *GRID, "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 1 and len(started) == 3  # the fourth cell never started
    assert f"interrupted after 2 of 4 cells: their rows are in {tmp_path / 'sweep.json'}" in err
    assert "stability_map.png was removed" in err and "Traceback" not in err
    doc = json.loads((tmp_path / "sweep.json").read_text())
    partial = doc["interrupted"]
    assert (partial["cells"], partial["finished"], partial["finished_cells"]) == (4, 2, [0, 1])
    assert len(partial["scenario_sha256"]) == 64 and "breakdown" not in doc
    assert [(r["h_s"], r["delay_s"]) for r in doc["rows"]] == [(0.01, 0.0), (0.01, 0.008)]  # grid order
    assert all(isinstance(r["within_paper_bound"], bool) for r in doc["rows"])  # TDC rows judged as in a full sweep
    assert not old_map.exists()


def test_resume_runs_only_the_cells_an_interrupted_sweep_did_not_finish(tmp_path: Path, capsys,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Interrupted at the third of four cells, then --resume: two cells run, and sweep.json is the
    uninterrupted sweep's, rows byte for byte (lockstep rows are deterministic)."""
    import harness.sweep as sweep_mod

    real = sweep_mod._run_cell_payload
    ran: list[str] = []

    def counted(payload, interrupt_at: int | None = 3):  # type: ignore[no-untyped-def]
        ran.append(payload[1]["index"])
        if interrupt_at is not None and len(ran) == interrupt_at:
            raise KeyboardInterrupt
        return real(payload)

    monkeypatch.setattr(sweep_mod, "_run_cell_payload", counted)
    assert main(["sweep", *GRID, "--out", str(tmp_path / "cut")]) == 1
    assert "the same command with --resume runs the rest" in capsys.readouterr().err
    ran.clear()
    monkeypatch.setattr(sweep_mod, "_run_cell_payload", lambda p: counted(p, None))
    assert main(["sweep", *GRID, "--out", str(tmp_path / "cut"), "--resume"]) == 0
    assert ran == [2, 3]  # the cell cut short and the one never started
    resumed = json.loads((tmp_path / "cut" / "sweep.json").read_text())
    assert "interrupted" not in resumed and resumed["breakdown"]
    assert (tmp_path / "cut" / "stability_map.png").exists()
    code, whole = run_cli(tmp_path / "whole")
    assert code == 0
    assert json.dumps(resumed["rows"]) == json.dumps(whole["rows"])
    assert resumed["breakdown"] == whole["breakdown"] and resumed["breakdown_latency"] == whole["breakdown_latency"]


def test_resume_refuses_what_it_cannot_resume(tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    import harness.sweep as sweep_mod

    def refuse(args: list[str], needle: str) -> None:
        assert main(["sweep", *args, "--out", str(tmp_path), "--resume"]) == 2
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err, err

    refuse(GRID, "no sweep.json there to resume")
    (tmp_path / "sweep.json").write_text("{not json")
    refuse(GRID, "cannot read it as a sweep")
    real = sweep_mod._run_cell_payload
    n = [0]

    def cut(payload):  # type: ignore[no-untyped-def]
        n[0] += 1
        if n[0] == 2:
            raise KeyboardInterrupt
        return real(payload)

    monkeypatch.setattr(sweep_mod, "_run_cell_payload", cut)
    assert main(["sweep", *GRID, "--out", str(tmp_path)]) == 1
    monkeypatch.setattr(sweep_mod, "_run_cell_payload", real)
    before = (tmp_path / "sweep.json").read_bytes()
    refuse([*GRID, "--seeds", "2"], "was made by another sweep (differs in: seeds)")
    refuse([*GRID, "--set", "controller.k1=30"], "was made by another sweep (differs in: scenario)")
    refuse([*GRID, "--mode", "realtime"], "--resume='realtime': resumes lockstep sweeps only")
    assert (tmp_path / "sweep.json").read_bytes() == before  # a refused resume leaves it as it was
    assert main(["sweep", *GRID, "--out", str(tmp_path), "--resume"]) == 0
    capsys.readouterr()
    refuse(GRID, "holds no interrupted sweep (a complete one, or none): nothing to resume")


def test_an_interrupt_while_the_map_is_drawn_keeps_the_complete_sweep_json(tmp_path: Path, capsys,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    import harness.report.sweep_map as sweep_map

    def interrupted(*args: object, **kwargs: object) -> None:
        (tmp_path / "stability_map.png").write_bytes(b"\x89PNG half")
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_map, "draw_sweep_map", interrupted)
    assert main(["sweep", *GRID, "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert f"interrupted while drawing {tmp_path / 'stability_map.png'}" in err and "is complete (4 rows)" in err
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert len(doc["rows"]) == 4 and "interrupted" not in doc and not (tmp_path / "stability_map.png").exists()


def test_the_progress_of_a_resumed_sweep_times_only_the_cells_it_runs() -> None:
    import io

    from harness.sweep import ProgressBar

    out = io.StringIO()
    bar = ProgressBar(10, out)
    bar.done = bar.resumed = 8
    bar.t0 -= 4.0  # 4 s for the one cell run below
    bar.advance()
    line = out.getvalue().strip()
    assert line.startswith("[") and "9/10 cells" in line
    per = float(line.split("cells, ")[1].split(" s/cell")[0])
    assert per >= 4.0  # not 4 s / 9 cells


_REAL_CELL = None


def _counted_cell(payload):  # type: ignore[no-untyped-def]
    """A pool worker's cell that first appends a line to $SWEEP_STARTS (module level: picklable); every
    cell but the first then waits 1 s, so none of those handed out ends while the interrupt the first
    one's row raises unwinds (a loaded machine let one end, and the pool hand out a seventh)."""
    import os
    import time

    index = payload[1]["index"]
    with open(os.environ["SWEEP_STARTS"], "a", encoding="utf-8") as f:
        f.write(f"{index}\n")
    if index > 0:
        time.sleep(1.0)
    assert _REAL_CELL is not None
    return _REAL_CELL(payload)


def test_an_interrupted_process_pool_starts_no_cell_after_the_ones_it_had_handed_out(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """KeyboardInterrupt at the first row of 40 cells on two workers: the cells still queued are
    cancelled. shutdown(cancel_futures=True) alone left that to the pool's manager thread, which
    skips it when the executor has been collected first (as it is once the exception unwinds
    execute): then every remaining cell ran in the background, rows discarded, before the process
    could exit."""
    import concurrent.futures.process as cfp

    import harness.sweep as sweep_mod
    from harness.sweep import SweepSpec, execute

    global _REAL_CELL
    _REAL_CELL = sweep_mod._run_cell_payload
    starts = tmp_path / "starts"
    starts.write_text("")
    monkeypatch.setenv("SWEEP_STARTS", str(starts))
    monkeypatch.setattr(sweep_mod, "_run_cell_payload", _counted_cell)
    spec = SweepSpec(base=Scenario(duration_s=2.5, controller={"kind": "tdc"}), h_values_s=(0.01, 0.02),
                     axis="delay", axis_values_s=tuple(i * 1e-3 for i in range(20)))
    cells = spec.cells()
    assert len(cells) == 40

    def interrupt(index: int, row: dict) -> None:
        raise KeyboardInterrupt

    for _ in range(3):  # the race lost most times: three tries make a pass by luck unlikely
        starts.write_text("")
        try:
            execute(spec, cells, tmp_path, 2, "local", interrupt)
        except KeyboardInterrupt:
            pass  # the exception, and with it the pool, dropped at once as run_sweep does
        for thread in list(cfp._threads_wakeups):  # the pool's manager thread ends once its work is done
            thread.join(timeout=120)
        started = len(starts.read_text().split())
        # at most the 2 running, the pool's call queue (workers + 1) and the one that finished
        assert started <= 6, f"{started} of 40 cells started after an interrupt at the first row"


def test_an_interrupt_while_the_complete_sweep_json_is_written_leaves_a_resumable_one(
        tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every cell done, the final write cut short: sweep.json is the interrupted form with every row (no
    temporary file left), the earlier map is gone, and --resume runs nothing and writes the whole."""
    import harness.sweep as sweep_mod

    real_write = sweep_mod._write_json
    calls: list[int] = []

    def cut_once(path: Path, doc: dict) -> None:  # type: ignore[type-arg]
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt  # the signal as the complete sweep.json is being written
        real_write(path, doc)

    monkeypatch.setattr(sweep_mod, "_write_json", cut_once)
    old_map = tmp_path / "stability_map.png"
    old_map.write_bytes(b"\x89PNG an earlier sweep's")
    assert main(["sweep", *GRID, "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "interrupted after 4 of 4 cells" in err and "stability_map.png was removed" in err
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["interrupted"]["finished_cells"] == [0, 1, 2, 3] and not old_map.exists()
    monkeypatch.setattr(sweep_mod, "_write_json", real_write)
    ran: list[int] = []
    real_cell = sweep_mod._run_cell_payload
    monkeypatch.setattr(sweep_mod, "_run_cell_payload", lambda p: ran.append(1) or real_cell(p))
    assert main(["sweep", *GRID, "--out", str(tmp_path), "--resume"]) == 0
    assert ran == [] and "interrupted" not in json.loads((tmp_path / "sweep.json").read_text())


def test_the_json_write_leaves_no_temporary_file_when_cut_short(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import harness.sweep as sweep_mod

    target = tmp_path / "sweep.json"
    target.write_text('{"old": 1}')

    def interrupted_replace(src: object, dst: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_mod.os, "replace", interrupted_replace)
    with pytest.raises(KeyboardInterrupt):
        sweep_mod._write_json(target, {"new": 2})
    assert json.loads(target.read_text()) == {"old": 1} and not (tmp_path / "sweep.json.tmp").exists()


def test_a_lockstep_sweep_refuses_a_scenario_link_on_its_direction_before_it_starts(tmp_path: Path, capsys) -> None:
    """The delay hook cannot chain the sweep's link after a scenario link on one direction: refused up front
    (naming the link and what to do from the command line), not by the first cell once --out is made."""
    scenario = tmp_path / "s.toml"
    scenario.write_text('[[links]]\nname = "up"\ndirection = "commands"\ndelay_s = 0.001\n')
    out = tmp_path / "out"
    assert main(["sweep", *GRID, "--scenario", str(scenario), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tarc-hil: configuration error: links['up'].direction='commands': --mode lockstep"), err
    assert "--mode realtime" in err and "run_lockstep" not in err, err
    assert not out.exists()
    assert main(["sweep", *GRID, "--scenario", str(scenario), "--link", "sensors", "--out", str(out)]) == 0


def test_a_sweep_reads_the_links_trace_files_before_it_starts(tmp_path: Path, capsys) -> None:
    """A trace file with bad rows is refused as `run` and `run --plan` refuse it (under the link's name),
    before --out is made, not by the first cell."""
    (tmp_path / "delays.csv").write_text("delay_s\n0.001\nabc\n", encoding="utf-8")
    scenario = tmp_path / "s.toml"
    scenario.write_text('[[links]]\nname = "up"\ndirection = "commands"\n[links.trace]\ncsv_path = "delays.csv"\n')
    out = tmp_path / "out"
    assert main(["sweep", *GRID, "--link", "sensors", "--scenario", str(scenario), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tarc-hil: configuration error: links['up'].trace delays.csv:3.delay_s='abc'"), err
    assert not out.exists()
