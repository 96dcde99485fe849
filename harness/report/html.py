"""The self-contained HTML report of a run: verdict, figures, plots (embedded PNGs), accounting, events.

One file, no external resource (no script, no stylesheet link, no font): the PNGs are ``data:``
URIs, so the file can be mailed or attached as it is. Every value is escaped.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from controller.errors import TarcHilError
from harness.evaluate.summary import RunSummary
from harness.report.series import TheoryBounds
from harness.report.text import (can_rows, cpu_cell, cpu_note, fmt, never_applied, theory_check_notes, theory_check_table,
                                 theory_timing_rows)

TITLES = {
    "path": "x–y path vs desired",
    "wheel_error": "wheel-angle errors",
    "torque": "torques",
    "c_hat": "adaptive gain ĉ",
    "sampling_interval": "sampling interval",
    "loop_latency": "loop latency",
    "effective_delay": "effective delay",
}

_STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 70em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; } .pass { color: #0a0; font-weight: bold; } .fail { color: #c00; font-weight: bold; }
figure { margin: 1em 0; } img { max-width: 100%; border: 1px solid #ddd; } .note { color: #666; font-size: 0.9em; }
"""


def _e(v: Any) -> str:
    return html.escape(fmt(v) if not isinstance(v, str) else v)


def _table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _unwrapped(lines: Sequence[str]) -> list[str]:
    """The notes of text lines wrapped for the terminal ("  label: …" and its indented continuations), one each."""
    notes: list[str] = []
    for line in lines:
        if notes and line.startswith("   "):
            notes[-1] += " " + line.strip()
        else:
            notes.append(line.strip())
    return notes


def _ms(p: Any) -> list[Any]:
    return ["-"] * 4 if p is None else [p.p50 * 1e3, p.p99 * 1e3, p.max * 1e3, p.n]


def render_html(summary: RunSummary, plots: Mapping[str, Path], bounds: TheoryBounds,
                metadata: Mapping[str, Mapping[str, str]] | None = None, source: str = "") -> str:
    """The report as one HTML document (plots read from their PNG files and embedded)."""
    s = summary
    parts = [f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>tarc-hil run {_e(s.run_id)}</title>"
             f"<style>{_STYLE}</style></head><body>",
             f"<h1>tarc-hil run {_e(s.run_id)}: <span class=\"{s.verdict}\">{_e(s.verdict)}</span></h1>",
             f"<p class=\"note\">Built from the recording alone{': ' + _e(source) if source else ''}. "
             f"controller {_e(s.controller)}, plant {_e(s.plant)}, h = {_e(s.h_s)} s, rig {_e(s.rig)}.</p>"]
    if s.reasons:
        parts.append("<h2>Why it failed</h2><ul>" + "".join(f"<li>{_e(r)}</li>" for r in s.reasons) + "</ul>")
    if s.warnings:
        parts.append("<h2>Warnings (what was not judged or did not fail the run)</h2><ul>"
                     + "".join(f"<li>{_e(w)}</li>" for w in s.warnings) + "</ul>")
    if s.theory_check is not None:
        notes = _unwrapped(theory_check_notes(s.theory_check))
        parts.append("<h2>Theory check</h2><pre>" + _e(theory_check_table(s.theory_check)) + "</pre>"
                     + ("<ul class=\"note\">" + "".join(f"<li>{_e(n)}</li>" for n in notes) + "</ul>" if notes else ""))
    parts.append("<h2>Figures</h2>" + _table(["figure", "value"], [
        ("duration (s)", s.duration_s), ("commands applied", s.commands_applied),
        ("commands never applied", never_applied(s)), ("watchdog trips", s.watchdog_trips),
        ("diverged", s.diverged), ("rms tracking error (rad)", s.rms_tracking_error_rad),
        ("max tracking error (rad)", s.max_tracking_error_rad), ("rms cross-track (m)", s.rms_cross_track_m),
        ("max cross-track (m)", s.max_cross_track_m), ("deadline misses", s.deadline_misses),
        ("final ĉ", s.final_c_hat), ("t0 source", s.t0_source)]))
    timing = [["sampling interval", *_ms(s.sampling_interval_s)], ["loop latency", *_ms(s.loop_latency_s)],
              ["effective delay" if s.theory_check is None else "effective delay @truth", *_ms(s.effective_delay_s)],
              ["measurement age", *_ms(s.measurement_age_s)], ["command path", *_ms(s.command_path_s)]]
    if s.theory_check is not None:  # the verdict's effective-delay limit judges the exact max over time too
        timing += theory_timing_rows(s.theory_check)
    parts.append(_table(["timing (ms)", "p50", "p99", "max", "n"], timing))
    parts.append("<h2>Theory bounds marked on the histograms</h2>" + _table(["bound", "value (ms)"], [
        ("configured h", bounds.h_s * 1e3),
        ("Theorem 1 h_max", None if bounds.theorem1_h_max_s is None else bounds.theorem1_h_max_s * 1e3),
        ("sampled region: lowest stable h at the p99 latency",
         None if bounds.sampled_h_low_s is None else bounds.sampled_h_low_s * 1e3),
        ("sampled region: highest stable h at the p99 latency",
         None if bounds.sampled_h_high_s is None else bounds.sampled_h_high_s * 1e3),
        ("sampled region: max latency at the p99 interval",
         None if bounds.sampled_latency_max_s is None else bounds.sampled_latency_max_s * 1e3),
        ("verdict.max_effective_delay_s",
         None if bounds.max_effective_delay_s is None else bounds.max_effective_delay_s * 1e3)]))
    if bounds.notes:
        parts.append("<ul class=\"note\">" + "".join(f"<li>{_e(n)}</li>" for n in bounds.notes) + "</ul>")
    parts.append("<h2>Plots</h2>")
    for name, path in plots.items():
        try:
            data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
        except OSError as exc:
            raise TarcHilError(f"{path}: cannot read the plot to embed it: {exc.strerror or exc}") from None
        title = TITLES.get(name, name)
        parts.append(f"<figure id=\"plot-{_e(name)}\"><img alt=\"{_e(title)}\" src=\"data:image/png;base64,{data}\">"
                     f"<figcaption>{_e(title)}</figcaption></figure>")
    parts.append("<h2>Messages (run window)</h2>" + _table(
        ["stream", "sent", "received", "rejected", "lost", "consumer", "note"],
        [(k, m.sent, m.received, m.rejected, m.lost, m.consumer, m.note or "") for k, m in s.messages.items()]))
    if s.rejections:
        parts.append(_table(["stream", "reason", "count"],
                            [(k, r, c) for k, reasons in s.rejections.items() for r, c in reasons.items()]))
    if s.can is not None:
        c = s.can
        parts.append(f"<h2>CAN bus {_e(c.bus)}</h2>" + _table(["figure", "value"], can_rows(c))
            + ("" if not c.note else f"<p class=\"note\">{_e(c.note)}</p>"))
    note = cpu_note(s)
    parts.append("<h2>Processes</h2>" + _table(["node", "pid", "exit code", "external", "CPU"],
                                                [(k, p.pid, p.exit_code, p.external, cpu_cell(s, k))
                                                 for k, p in s.processes.items()])
                 + ("" if note is None else f"<p>{_e(note[0].upper() + note[1:])}.</p>"))
    parts.append("<h2>Events</h2>" + _table(["t (s)", "node", "kind", "detail"],
                                             [(e.t_s, e.node, e.kind, e.detail) for e in s.events]))
    if metadata:
        run = metadata.get("tarc_hil.run", {})
        pk = metadata.get("tarc_hil.packages", {})
        parts.append("<h2>Provenance</h2>" + _table(["item", "value"], [
            ("git commit", run.get("git_commit") or "unknown"), *[(f"package {k}", v) for k, v in sorted(pk.items())]]))
    parts.append(f"<p class=\"note\">topology: {_e(s.topology)}</p></body></html>")
    return "\n".join(parts)


def write_html(path: Path, text: str) -> Path:
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise TarcHilError(f"{path}: cannot write the report: {exc.strerror or exc}") from None
    return path
