"""``tarc-hil report RUN.mcap``: summary.json, PNG plots and a self-contained HTML report, from the
recording alone. ``tarc-hil run`` calls the same ``build_report`` on the file its recorder wrote,
so the run's DIR/summary.json and the report's are the same document.

- The summary: ``harness.evaluate.summarize`` on the recording (a ``MessageSource``), with the
  scenario, plan and run facts read from the orchestrator's ``run_info``/``run_end`` events. The
  recorder itself exits after ``run_end``: its process entry gets exit code 0 when the file says it
  finished (footer present and the ``tarc_hil.recorder`` record ``finished = true``) — the
  orchestrator checks the real exit code and fails the run when it differs. A recording without
  the ``run_end`` event (a recovered file of a crashed recorder) fails with a reason saying so:
  its end and outcome are unknown.
- ``artifacts``: {"mcap": the recording (absolute path), "report": DIR/report.html}.
- Layout of DIR (default: ``report/`` beside the recording): summary.json, report.html and one
  PNG per plot (``harness.report.plots.PLOTS``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

from controller.errors import ConfigError, RecordingError, TarcHilError, empty_path
from harness.evaluate.data import RunData
from harness.evaluate.facts import record_from_events
from harness.evaluate.summary import RunSummary, summarize
from harness.record import Recording, open_recording
from harness.record.recover import METADATA_RECOVERED
from harness.report.series import ReportSeries, report_series
from harness.wire.enums import EventKind, Role
from harness.wire.messages import Event, ProcessInfo

REPORT_DIR = "report"
SUMMARY_FILE = "summary.json"
HTML_FILE = "report.html"
RECORDER_RECORD = "tarc_hil.recorder"


@dataclass(frozen=True)
class Report:
    """What ``build_report`` wrote: the summary and the paths of every file."""

    summary: RunSummary
    out_dir: Path
    summary_path: Path
    html_path: Path
    plots: dict[str, Path]
    series: ReportSeries


def default_report_dir(mcap: str | os.PathLike[str]) -> Path:
    """``report/`` beside the recording (``tarc-hil run`` writes DIR/report/ for DIR/run.mcap)."""
    return Path(mcap).resolve().parent / REPORT_DIR


def summary_from_recording(rec: Recording, artifacts: dict[str, str | None] | None = None,
                           data: RunData | None = None) -> RunSummary:
    """The RunSummary of a recording (module docstring); RecordingError if it is not a run's recording."""
    data = data if data is not None else RunData.of(rec)
    try:
        record = record_from_events(data)
    except ValueError as exc:
        recovered = rec.metadata.get(METADATA_RECOVERED)
        lost = recovered.get("lost_parts", "?") if recovered is not None else None
        why = ("" if lost is None else f"; this file is a `tarc-hil recover` salvage with {lost} lost part(s) "
               f"(metadata {METADATA_RECOVERED}): the event was in one of them, so no report can be built from it")
        raise RecordingError(f"{rec.path}: cannot rebuild the run's summary: {exc}{why}") from None
    facts = record.facts
    if not any(isinstance(m, Event) and m.node == Role.ORCHESTRATOR and m.kind == EventKind.RUN_END
               for m in data.of_type(Event)):
        last = rec.time_range_ns[1] if rec.time_range_ns else None
        facts = replace(facts, failures=[*facts.failures, f"incomplete recording: no run_end event from the orchestrator "
                                                          f"(the recording ends at log time {last} ns: the recorder "
                                                          f"stopped before the run ended, e.g. a recovered file); "
                                                          f"the run's end and outcome are unknown"])
    hole = recovered_holes(rec.metadata.get(METADATA_RECOVERED))
    if hole is not None:
        facts = replace(facts, failures=[*facts.failures, hole])
    done = rec.metadata.get(RECORDER_RECORD, {}).get("finished") == "true"
    rp = facts.processes.get(Role.RECORDER)
    if done and rp is not None and rp.exit_code is None and not rp.external:
        procs = dict(facts.processes)
        procs[Role.RECORDER] = ProcessInfo(pid=rp.pid, exit_code=0, external=False)
        facts = replace(facts, processes=procs)
    return summarize(data, scenario=record.scenario, plan=record.plan, facts=facts, artifacts=artifacts)


def recovered_holes(meta: Mapping[str, str] | None) -> str | None:
    """The failure of a recording ``tarc-hil recover`` salvaged with parts lost inside it (a damaged
    chunk: its messages are missing, and every figure across the gap — delays, tracking, counts — is
    not the run's); None for any other recording. A cut-off end alone is not one: the run_end check
    names it. Recovered files from before ``holes`` was recorded: the lost parts, less a cut-off end."""
    if meta is None:
        return None

    def count(name: str) -> int:
        try:
            return max(0, int(meta.get(name, "0")))
        except ValueError:
            return 0

    holes = count("holes") if "holes" in meta else count("lost_parts") - (meta.get("complete") != "true")
    orphans = count("orphan_messages")
    if holes <= 0 and orphans == 0:
        return None
    return (f"recovered recording with gaps: {max(holes, 0)} damaged part(s) of the source lost inside it"
            + (f", {orphans} messages dropped with their lost channel definitions" if orphans else "")
            + ": the messages in them are missing, so the figures across the gaps are not the run's "
              f"(metadata {METADATA_RECOVERED}; `tarc-hil recover` printed where)")


RUN_DIR_FILES = ("run.mcap", "plan.json")
"""What ``tarc-hil run`` leaves in a run directory and never in a report directory: an ``--out`` holding
one is a run's directory, whose own summary.json a report must not replace."""


def _check_out(out: Path) -> Path:
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "must be a directory (it names an existing file)")
    found = [name for name in RUN_DIR_FILES if (out / name).is_file()]
    if found:
        what = ("the report's summary.json would replace the run's own" if (out / SUMMARY_FILE).is_file()
                else f"the run's {SUMMARY_FILE} belongs there")
        raise ConfigError("--out", str(out), f"must not be a run directory (it has {', '.join(found)}): {what}; use "
                                             f"{out / REPORT_DIR} or another directory")
    return out


def _create(out: Path) -> Path:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", str(out), f"must be a directory this user can create ({exc.strerror})") from None
    return out


def build_report(mcap: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None,
                 theory: bool = True, recording: Recording | None = None) -> Report:
    """Read the recording, write DIR/summary.json, the PNG plots and DIR/report.html.

    Raises RecordingError (foreign, truncated or corrupt file; not a run's recording) before
    anything is written, ConfigError for an unusable ``out_dir`` (empty, a file, a run's own directory —
    its summary.json is the run's —, or a file in it that cannot be written). ``theory``: compute the
    sampled-data bounds marked on the histograms (a few hundred ms). ``recording``: ``mcap`` already
    opened (``open_recording`` reads every message once: not twice at the end of a run).
    """
    from harness.report.html import render_html, write_html
    from harness.report.plots import write_plots

    rec = recording if recording is not None else open_recording(mcap)
    empty = None if out_dir is None else empty_path("--out", os.fspath(out_dir), "omit --out for report/ beside the recording")
    if empty is not None:
        raise empty
    out = _check_out(Path(out_dir) if out_dir is not None else default_report_dir(mcap))
    html_path = (out / HTML_FILE).resolve()
    artifacts: dict[str, str | None] = {"mcap": str(Path(mcap).resolve()), "report": str(html_path)}
    data = RunData.of(rec)
    summary = summary_from_recording(rec, artifacts, data)
    _create(out)  # only now: a recording refused above (not a run's) leaves no empty directory behind
    series = report_series(data, summary, theory=theory)
    summary_path = out / SUMMARY_FILE
    try:
        plots = write_plots(series, out)
        write_html(html_path, render_html(summary, plots, series.bounds, rec.metadata, source=str(Path(mcap).resolve())))
    except TarcHilError as exc:  # a plot or report.html that cannot be written (its message names the file)
        raise ConfigError("--out", str(out), f"must be a writable directory ({exc})") from None
    try:
        summary_path.write_text(json.dumps(summary.to_json(), indent=2), encoding="utf-8")
    except OSError as exc:
        raise ConfigError("--out", str(out), f"must be a writable directory ({summary_path}: {exc.strerror})") from None
    return Report(summary=summary, out_dir=out, summary_path=summary_path, html_path=html_path, plots=plots,
                  series=series)
