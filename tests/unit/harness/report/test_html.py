"""report.html shows the figures summary.json has (render_html on a lockstep run's summary)."""

from __future__ import annotations

import pytest

from harness.report.build import build_report
from harness.report.html import render_html
from harness.report.series import TheoryBounds
from harness.report.text import fmt
from tests.unit.harness.report.helpers import lockstep_recording


@pytest.fixture(scope="module")
def summary(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    d = tmp_path_factory.mktemp("html")
    _, path = lockstep_recording(d / "run.mcap")
    return build_report(path, d / "out", theory=False).summary


def _html(s) -> str:  # type: ignore[no-untyped-def]
    return render_html(s, {}, TheoryBounds(h_s=s.h_s))


def test_the_timing_table_has_the_exact_effective_delay_the_verdict_judges(summary) -> None:  # type: ignore[no-untyped-def]
    """The verdict's 'max effective delay X ms' takes the larger of the truth-sampled max and the exact
    max over time (theory_check.timing): the report must show the latter, or its reason cites a number
    the page has nowhere (a failed run read 100 ms in the table, 135.8 ms in the reason)."""
    tc = summary.theory_check
    assert tc is not None and tc.timing.effective_delay_s is not None
    eff = tc.timing.effective_delay_s
    html = _html(summary)
    row = (f"<tr><td>eff. delay over time</td><td>{fmt(eff.p50 * 1e3)}</td><td>{fmt(eff.p99 * 1e3)}</td>"
           f"<td>{fmt(eff.max * 1e3)}</td><td>{eff.holds}</td></tr>")
    assert row in html
    assert "<td>effective delay @truth</td>" in html
    assert "<td>latency (1st appl.)</td>" in html and "<td>law interval (meas.)</td>" in html


def test_without_a_theory_check_the_timing_table_is_the_summarys_five(summary) -> None:  # type: ignore[no-untyped-def]
    html = _html(summary.model_copy(update={"theory_check": None}))
    assert "<td>effective delay</td>" in html and "eff. delay over time" not in html


def test_a_run_over_can_shows_the_bus_counts(summary) -> None:  # type: ignore[no-untyped-def]
    """The messages table says can/frames are counted in the summary's can.frames_tx / frames_rx:
    the report shows them (and the rest of the bus's counts), as the text summary does."""
    from harness.evaluate.can import CanSummary

    can = CanSummary(interface="udp_multicast", channel="239.74.163.2", bus="udp_multicast:239.74.163.2:43816",
                     frames_tx=602, frames_rx=2490, malformed=3, watchdog_trips=1, estops=0, controller_lost=2,
                     saturated_commands=7, note="a bus note")
    html = _html(summary.model_copy(update={"can": can}))
    assert "<h2>CAN bus udp_multicast:239.74.163.2:43816</h2>" in html
    for label, value in (("frames sent by the bridge", 602), ("frames received by the bridge", 2490),
                         ("malformed (bridge + robot)", 3), ("robot watchdog trips", 1), ("controller lost", 2),
                         ("saturated commands", 7)):
        assert f"<tr><td>{label}</td><td>{value}</td></tr>" in html, label
    assert "a bus note" in html
    assert "<h2>CAN bus" not in _html(summary.model_copy(update={"can": None}))


def test_a_theory_check_note_is_one_list_item_not_its_terminal_wrapped_lines(summary) -> None:  # type: ignore[no-untyped-def]
    from harness.report.text import theory_check_notes

    tc = summary.theory_check
    reason = ("Theorem 2 (F-TDC; Theorem 3 gives TARC the same condition) admits no h > 0 as printed "
              "(structurally infeasible, docs/theory.md): the paper bounds no F-TDC/TARC loop")
    tc = tc.model_copy(update={"within_paper_bound": None,
                               "paper_bound": tc.paper_bound.model_copy(update={"reason": reason})})
    assert sum(1 for n in theory_check_notes(tc) if not n.startswith("  paper bound:")) >= 1  # wrapped at 100 columns
    html = _html(summary.model_copy(update={"theory_check": tc}))
    assert "<li>paper bound: Theorem 2 (F-TDC; Theorem 3 gives TARC the same condition) admits no h &gt; 0 as " \
           "printed (structurally infeasible, docs/theory.md): the paper bounds no F-TDC/TARC loop</li>" in html


def test_the_figures_table_says_how_many_commands_were_never_applied(summary) -> None:  # type: ignore[no-untyped-def]
    """The text summary prints "commands never applied N of M" (what issue 12's 1 kHz target counts): the
    report has it too."""
    s = summary.model_copy(update={"commands_not_applied": 4, "commands_sampled": 2571})
    assert "<tr><td>commands never applied</td><td>4 of 2571</td></tr>" in _html(s)
