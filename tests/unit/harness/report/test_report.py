"""`tarc-hil report`: summary from the recording alone (equal to the run's), plots, HTML; bad files."""

from __future__ import annotations

import base64
import json
import re
import struct
from html import escape as html_escape
from pathlib import Path

import pytest

from controller.errors import RecordingError
from harness.cli.main import main
from harness.report.build import build_report
from harness.report.plots import PLOTS
from tests.unit.harness.report.helpers import lockstep_recording


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    d = tmp_path_factory.mktemp("report")
    res, path = lockstep_recording(d / "run.mcap")
    return res, path


def test_the_summary_from_the_recording_is_the_runs(run) -> None:  # type: ignore[no-untyped-def]
    res, path = run
    rep = build_report(path, theory=False)
    ours, theirs = rep.summary.to_json(), res.summary.to_json()
    assert ours["artifacts"] == {"mcap": str(path.resolve()), "report": str(rep.html_path)}
    ours.pop("artifacts"), theirs.pop("artifacts")
    assert ours.keys() == theirs.keys()
    for k in ours:
        assert ours[k] == theirs[k], k
    assert json.loads(rep.summary_path.read_text()) == rep.summary.to_json()


def test_over_can_the_summary_from_the_recording_is_the_runs_with_the_frames_commands(tmp_path: Path) -> None:
    """The recording keeps which command each TorqueCmd frame carried (CAN frame records' frame_index,
    cmd_seq): the rebuilt summary joins the robot's applications to the same commands as the live one."""
    from harness.record import open_recording
    from harness.run.plan import build_plan
    from harness.scenario import Scenario

    sc = Scenario(rig="rep1", duration_s=1.0)
    res, path = lockstep_recording(tmp_path / "run.mcap", sc, build_plan(sc, "virtual", in_process=True))
    live = {m.frame_index: m.cmd_seq for m in (r.msg for r in res.source.items if r.stream == "can/frames")
            if m.direction == "tx" and m.frame_index is not None}
    assert len(live) >= 99 and None in live.values() and open_recording(path).frame_commands() == live
    rep = build_report(path, tmp_path / "out", theory=False)
    ours, theirs = rep.summary.to_json(), res.summary.to_json()
    ours.pop("artifacts"), theirs.pop("artifacts")
    assert ours == theirs
    assert theirs["commands_not_applied"] == 0
    assert theirs["command_path_s"]["n"] == sum(1 for seq in live.values() if seq is not None)


def test_plots_and_html(run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, path = run
    rep = build_report(path, tmp_path / "out", theory=True)
    assert list(rep.plots) == list(PLOTS)
    for p in rep.plots.values():
        head = p.read_bytes()[:24]
        assert head[:8] == b"\x89PNG\r\n\x1a\n"
        w, h = struct.unpack(">II", head[16:24])
        assert w >= 600 and h >= 300
    html = rep.html_path.read_text(encoding="utf-8")
    imgs = re.findall(r'<img alt="[^"]*" src="data:image/png;base64,([A-Za-z0-9+/=]+)">', html)
    assert len(imgs) == len(PLOTS)
    assert [base64.b64decode(i) for i in imgs] == [p.read_bytes() for p in rep.plots.values()]
    assert "<script" not in html and "<link" not in html and 'src="http' not in html  # self-contained
    # a pass still shows what was not judged (the 1 s run ends within the transient) and the theory check
    assert rep.summary.verdict == "pass" and rep.summary.warnings
    assert "<h2>Warnings" in html and all(html_escape(w) in html for w in rep.summary.warnings)
    assert "<h2>Theory check</h2><pre>" in html and "within sampled region" in html
    b = rep.series.bounds
    assert b.h_s == 0.01 and b.sampled_h_high_s is not None and b.sampled_h_high_s > 0.01
    assert b.sampled_latency_max_s is not None and b.sampled_latency_max_s > 0.0
    assert rep.series.pose is not None and rep.series.error_rad.shape[1] == 2


def test_cli_report_prints_and_writes(run, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    _, path = run
    assert main(["report", str(path), "--out", str(tmp_path / "o"), "--no-theory"]) == 0
    out = capsys.readouterr().out
    assert "report.html" in out and "summary.json" in out and (tmp_path / "o" / "report.html").is_file()


@pytest.mark.parametrize("kind", ["foreign", "truncated", "corrupt", "missing", "empty"])
def test_a_bad_file_is_exit_2_with_a_clear_message(run, tmp_path: Path, kind: str,  # type: ignore[no-untyped-def]
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    _, path = run
    bad = tmp_path / "bad.mcap"
    data = path.read_bytes()
    if kind == "foreign":
        bad.write_bytes(b"PK\x03\x04 not an mcap file at all" * 10)
    elif kind == "truncated":
        bad.write_bytes(data[: len(data) // 2])
    elif kind == "corrupt":
        mid = len(data) // 3
        bad.write_bytes(data[:mid] + bytes(b ^ 0xFF for b in data[mid:mid + 64]) + data[mid + 64:])
    elif kind == "empty":
        bad.write_bytes(b"")
    assert main(["report", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err
    expect = {"foreign": "not an MCAP file", "truncated": "truncated", "corrupt": "corrupt", "missing": "cannot read",
              "empty": "empty file"}[kind]
    assert expect in err
    assert not (tmp_path / "o" / "summary.json").exists()
    with pytest.raises(RecordingError):
        build_report(bad, tmp_path / "o2")


def test_a_recording_that_is_not_a_runs_leaves_no_output_directory(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A valid recording without the orchestrator's run_info (a recorder started by hand, say) was refused
    with exit 2 after --out had been created: an empty directory was left behind."""
    from harness.record import RecordingWriter
    from harness.wire import encode
    from tests.unit.harness.record.samples import sensors

    path = tmp_path / "norun.mcap"
    with RecordingWriter(path, rig="rig0") as rec:
        rec.add_payload("sensors/wheels", encode(sensors(1)), 10)
    assert main(["report", str(path), "--out", str(tmp_path / "o"), "--no-theory"]) == 2
    assert "no run_info event" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_recover_cli_salvages_a_truncated_recording(run, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    _, path = run
    bad = tmp_path / "cut.mcap"
    data = path.read_bytes()
    bad.write_bytes(data[: int(len(data) * 0.8)])
    assert main(["recover", str(bad)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("recovered ") and "cut.recovered.mcap" in out
    assert (tmp_path / "cut.recovered.mcap").is_file()
    assert main(["recover", str(bad)]) == 2  # the output exists: named, not overwritten
    assert "already exists" in capsys.readouterr().err
    assert main(["recover", str(tmp_path / "nope.mcap")]) == 2


def test_a_recovered_recording_with_a_lost_chunk_fails_naming_the_gap(tmp_path: Path) -> None:
    """A damaged chunk in the middle: recover skips it and the report's verdict names the gap (its delays
    and counts across it are not the run's); a recovered file with nothing lost keeps the run's verdict."""
    from harness.record import recover
    from tests.unit.harness.record.samples import chunk_spans

    res, path = lockstep_recording(tmp_path / "run.mcap", chunk_size_bytes=20_000)
    whole = tmp_path / "whole.recovered.mcap"
    recover(path, whole)
    assert build_report(whole, tmp_path / "r0", theory=False).summary.verdict == res.summary.verdict == "pass"
    data = bytearray(path.read_bytes())
    spans = chunk_spans(bytes(data))
    assert len(spans) >= 4
    off, length = spans[2 * len(spans) // 3]  # neither the run's start nor its end
    data[off + length - 20] ^= 0x55
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    report = recover(bad, tmp_path / "bad.recovered.mcap")
    assert len(report.holes) == 1
    summary = build_report(tmp_path / "bad.recovered.mcap", tmp_path / "r1", theory=False).summary
    assert summary.verdict == "fail"
    assert any("recovered recording with gaps: 1 damaged part(s)" in r for r in summary.reasons), summary.reasons


def test_the_process_table_shows_the_scheduling_and_the_cpu_latency_limit_a_node_held() -> None:
    from harness.report.text import _scheduling_cell
    from harness.wire.messages import Scheduling

    fifo = Scheduling(policy="SCHED_FIFO", priority=50, requested_priority=50, mlocked=True)
    assert _scheduling_cell(fifo) == "SCHED_FIFO 50, mlocked"
    assert _scheduling_cell(fifo.model_copy(update={"cpu_latency_us": 0})) == "SCHED_FIFO 50, mlocked, CPU latency 0 us"
    assert _scheduling_cell(None) == "-"


def test_report_out_must_not_be_a_run_directory(run, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    """`--out DIR` of a run's own directory would replace the run's summary.json: exit 2, naming it."""
    _, path = run
    run_dir = tmp_path / "rundir"
    run_dir.mkdir()
    (run_dir / "run.mcap").write_bytes(path.read_bytes())
    (run_dir / "summary.json").write_text('{"the": "run\'s own"}')
    assert main(["report", str(run_dir / "run.mcap"), "--out", str(run_dir), "--no-theory"]) == 2
    err = capsys.readouterr().err
    assert f"--out='{run_dir}'" in err and "run directory" in err and "run.mcap" in err
    assert "the report's summary.json would replace the run's own" in err
    assert (run_dir / "summary.json").read_text() == '{"the": "run\'s own"}'
    (run_dir / "summary.json").unlink()  # a recording alone in its directory: no summary there to replace
    assert main(["report", str(run_dir / "run.mcap"), "--out", str(run_dir), "--no-theory"]) == 2
    err = capsys.readouterr().err
    assert "the run's summary.json belongs there; use" in err and "would replace" not in err, err
    assert not (run_dir / "summary.json").exists()
    assert main(["report", str(run_dir / "run.mcap"), "--out", "", "--no-theory"]) == 2
    assert "--out=''" in capsys.readouterr().err


@pytest.mark.parametrize("blocked", ["report.html", "path.png", "summary.json"])
def test_report_out_that_cannot_be_written_is_exit_2_naming_the_file(run, tmp_path: Path, blocked: str,  # type: ignore[no-untyped-def]
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    _, path = run
    out = tmp_path / "o"
    (out / blocked).mkdir(parents=True)
    assert main(["report", str(path), "--out", str(out), "--no-theory"]) == 2
    err = capsys.readouterr().err
    assert f"--out='{out}'" in err and blocked in err, err


def test_recover_cli_refuses_an_empty_out(run, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    _, path = run
    assert main(["recover", str(path), "--out", ""]) == 2
    assert "--out=''" in capsys.readouterr().err
    assert not path.with_suffix(".recovered.mcap").exists()


def test_a_recovered_recording_that_lost_its_run_info_says_it_was_lost(tmp_path: Path) -> None:
    """'no run_info event (not a tarc-hil run recording?)' misled for a salvage whose damaged chunk held it."""
    from harness.record import recover
    from tests.unit.harness.record.samples import chunk_spans

    _, path = lockstep_recording(tmp_path / "run.mcap", chunk_size_bytes=20_000)
    data = bytearray(path.read_bytes())
    off, length = chunk_spans(bytes(data))[0]  # the run's first chunk: run_info
    data[off + length - 20] ^= 0x55
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    recover(bad, tmp_path / "bad.recovered.mcap")
    with pytest.raises(RecordingError, match="no run_info event") as info:
        build_report(tmp_path / "bad.recovered.mcap", tmp_path / "r", theory=False)
    assert "`tarc-hil recover` salvage with 1 lost part(s)" in str(info.value)
