"""The run verdict against theory, end to end (issue 8): real processes, real Zenoh sessions.

- the review's case (TDC, M̂/M = 1.6, payload 0, h = 30 ms: beyond the exact sampled boundary)
  reports ``within_sampled_region: false`` and fails on its tracking bound or UUB;
- the default run (the session's shared one: tests/process/conftest.py) reports all four
  ``theory_check`` fields and passes;
- a plant stalled from outside (SIGSTOP for 0.3 s: below the hang timeout) fails naming the stall.

No wall-clock assertion beyond one loose bound: the default run's typical (p50) loop latency must
lie inside the exact region at h = 10 ms (~8 ms; the run's p50 is ~3.5 ms here). Each wait is on a
condition with a generous timeout.
"""

from __future__ import annotations

import json
import os
import signal
import time

import pytest

from harness.scenario import Scenario
from harness.theory_sampled import theory_check as sampled_check
from tests.conftest import wait_for
from tests.process.test_run import Orch, assert_no_orphans

pytestmark = pytest.mark.process

REVIEW_CASE = ("--controller", "tdc", "--set", "controller.m_hat_scale=1.6", "--payload-kg", "0", "--h", "0.03")


def test_the_review_case_is_outside_the_sampled_region_and_fails(tmp_path, orchs) -> None:
    o = Orch(tmp_path, *REVIEW_CASE, duration_s=8.0)
    orchs.append(o)
    code = o.finish()
    assert code == 1, "".join(o.stderr) + o.stdout
    s = o.summary()
    tc = s.theory_check
    assert tc is not None and tc.controller == "tdc"
    assert tc.within_sampled_region is False, tc.sampled
    assert tc.sampled is not None and tc.sampled["spectral_radius"] > 1.0
    assert any(r.startswith("RMS tracking error") or r.startswith("tracking error not ultimately bounded")
               for r in s.reasons), s.reasons
    assert "within sampled region      NO" in o.stdout
    # --no-report (the Orch default): recorded, summary from the file, no plots or HTML
    assert s.artifacts == {"mcap": str((o.out / "run.mcap").resolve()), "report": None}
    assert not (o.out / "report").exists() and "no report (--no-report" in "".join(o.stderr)


def test_the_default_run_reports_every_theory_field_and_passes(default_run) -> None:
    o, code = default_run.orch, default_run.code
    s = o.summary()
    raw = json.loads((o.out / "summary.json").read_text())["theory_check"]
    for key in ("within_paper_bound", "within_sampled_region", "margin_ratio", "uub"):
        assert key in raw, key
    assert raw["within_paper_bound"] is None and "Theorem 2" in raw["paper_bound"]["reason"]  # TARC: no paper bound
    assert code == 0 and s.verdict == "pass", s.reasons
    assert raw["uub"] is True
    # the check at the run's measured (interval p99, latency p99), recomputed here: the same answer. Whether
    # those p99s land inside is the machine's timing (the boundary is at ~8.3 ms of latency; the default's
    # p99 was 4.1–7.7 ms in the runs inside, a CI run stalled 0.5 s of its 6 s and landed outside), so it is
    # a figure of `tarc-hil run` (README), not asserted; the loop at its typical timing (the p50s) must be inside
    sampled = raw["sampled"]
    resolved = Scenario.model_validate(s.scenario).resolved()
    again = sampled_check(resolved, sampled["interval_p99_s"], sampled["latency_p99_s"])
    assert again["within_sampled_region"] is raw["within_sampled_region"]
    assert sampled["spectral_radius"] == pytest.approx(again["spectral_radius"], rel=1e-9)
    if raw["within_sampled_region"]:
        assert 0.0 < raw["margin_ratio"] < 1.0 and again["spectral_radius"] < 1.0
    else:
        assert raw["margin_ratio"] is None or raw["margin_ratio"] > 1.0
    timing = raw["timing"]
    typical = sampled_check(resolved, timing["interval_s"]["p50"], timing["latency_s"]["p50"])
    assert typical["within_sampled_region"] is True and typical["spectral_radius"] < 1.0, typical
    eff = raw["timing"]["effective_delay_s"]
    assert eff["p50"] <= eff["p99"] <= eff["max"] and eff["holds"] > 0
    assert raw["tracking"]["saturated_fraction"] == 0.0
    # every node process watches its garbage collector's pauses from the start (a frozen heap: GcPauses)
    counters = json.loads((o.out / "summary.json").read_text())["node_counters"]
    for node in ("plant", "bridge", "controller", "recorder"):
        assert {"gc_full_collections", "gc_pauses_over_1ms", "gc_max_pause_us"} <= set(counters[node]), node
    # and its CPU time (cpu_us): each node's CPU use over the run window beside how busy the machine was
    assert s.host is not None and s.host.cpu_busy_fraction is not None and 0.0 < s.host.cpu_busy_fraction <= 1.0
    assert s.stalls is not None and {"plant", "bridge", "controller"} <= set(s.stalls.cpu_use), s.stalls.cpu_use
    assert set(s.stalls.cpu_use) <= {"plant", "bridge", "controller", "recorder"}  # a starved recorder: left out
    assert all(0.0 < v <= 1.05 * (s.host.cpus or 1) for v in s.stalls.cpu_use.values()), s.stalls.cpu_use


def test_a_stalled_plant_fails_naming_the_stall(tmp_path, orchs) -> None:
    o = Orch(tmp_path, duration_s=6.0)
    orchs.append(o)
    o.wait_line("start: run for")
    pids = o.node_pids()
    log = o.out / "plant.log"
    wait_for(lambda: log.exists() and "start: t0_ns=" in log.read_text(), 60.0, "the plant's own start")
    os.kill(pids["plant"], signal.SIGSTOP)  # now its physics runs: a stop makes it skip time
    try:
        time.sleep(0.3)  # the injected fault's length (below the 0.75 s hang timeout), not a synchronisation
    finally:
        os.kill(pids["plant"], signal.SIGCONT)
    code = o.finish()
    assert code == 1, "".join(o.stderr) + o.stdout
    s = o.summary()
    assert s.stalls is not None and s.stalls.plant_stalled and s.stalls.dropped_ns > 0
    assert any(r.startswith("the plant skipped") and "plant loop stalled" in r for r in s.reasons), s.reasons
    assert any("watchdog tripped" in r and "cause: plant loop stalled" in r for r in s.reasons), s.reasons
    assert_no_orphans(o, pids)
