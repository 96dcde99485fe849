"""Links in real runs: separate processes over real Zenoh sessions, the link as its own process.

Waits are on conditions with timeouts; assertions are on recorded time stamps (run time, the
link's own hold), never on how long anything took.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from harness.run.orchestrator import Orchestrator, RunOptions
from harness.scenario import Scenario
from harness.transport.zenoh_backend import ZenohArgs, ZenohTransport
from harness.wire import LinkTimes, PlantTruth, Qos, key
from tests.conftest import unique_rig, wait_for
from tests.process.test_run import Orch, assert_no_orphans, kill_run, run_processes

pytestmark = pytest.mark.process


@pytest.fixture
def started():
    runs: list = []
    yield runs
    for o in runs:
        if isinstance(o, Orch):
            o.kill_all()
        else:
            kill_run(str(o))


def in_process(sc: Scenario, out: Path) -> tuple[Orchestrator, threading.Thread, dict]:
    """An orchestrator run in a thread (no signal handlers), to reach its collector and endpoint."""
    orch = Orchestrator(sc, out, RunOptions(theory=False, handle_signals=False, report=False))
    box: dict = {}

    def go() -> None:
        try:
            box["summary"] = orch.run()
        except BaseException as exc:  # pragma: no cover - shown by the assertion below
            box["error"] = exc

    t = threading.Thread(target=go, name="orchestrator")
    t.start()
    return orch, t, box


def test_a_run_with_a_link_inside_the_bound_passes(tmp_path, started) -> None:
    # TDC at h = 20 ms, direct wiring. The link delays the sensors past the controller's phase, so it samples
    # one sensing period (5 ms) older data: loop latency ~8-11 ms p50, inside TDC's exact region at h = 20 ms
    # (tarc-hil theory --sampled --controller tdc --h 0.02 --latency-ms 10: [11.75, 56.18] ms), while at
    # h = 10 ms its lower edge (8.7 ms at 8 ms latency) sat on the measured latency (pass or fail by chance),
    # and over the CAN path the p99 reached ~18 ms, where TDC has no stable h (--latency-ms 18: none).
    # The verdict (tracking, saturation, UUB) must pass; the p99 may leave the region on a loaded host.
    o = Orch(tmp_path, "--controller", "tdc", "--h", "0.02", "--can", "none", "--delay-ms", "1", "--jitter-ms", "0.5",
             "--no-theory", duration_s=5.0)
    started.append(o)
    assert o.finish() == 0, "".join(o.stderr) + o.stdout
    s = o.summary()
    assert s.verdict == "pass", s.reasons
    assert s.processes["link"].exit_code == 0 and (o.out / "link.log").exists()
    link = s.links["cli"]
    assert link.sent >= 1000 and link.lost == link.lost_by_cause.get("stopped", 0) and link.undecodable == 0
    assert set(link.directions) == {"sensors", "commands"}
    # the link held each copy at least its drawn delay (U[0.5, 1.5) ms): the median hold is about 1 ms or more
    assert link.hold_s["p50"] > 0.0009 and link.delay_s["p50"] >= link.hold_s["p50"]
    assert s.messages["link/cli/raw/sensors/wheels"].consumer == "link"
    assert s.messages["sensors/wheels"].publishers == ["link"]
    assert "links: cli on sensors" in s.topology
    assert_no_orphans(o, o.node_pids())


def test_a_delay_far_beyond_the_breakdown_fails_and_ends_with_zero_torque(tmp_path, started) -> None:
    o = Orch(tmp_path, "--controller", "tdc", "--delay-ms", "30", "--set", "sim.divergence_error_rad=1.0",
             "--no-theory", duration_s=20.0)
    started.append(o)
    assert o.finish() == 1, "".join(o.stderr) + o.stdout
    s = o.summary()
    assert s.verdict == "fail"
    stop = s.safe_stop.divergence
    assert stop is not None and stop.startswith("diverged at t = "), s.reasons
    assert stop in s.reasons and s.duration_s < 20.0  # the orchestrator stopped the run there
    assert s.safe_stop.final_tau_applied_nm == [0.0, 0.0]
    assert all(p.exit_code == 0 for p in s.processes.values()), s.processes


def test_an_outage_longer_than_the_watchdog_zeroes_the_torque_at_the_plant(tmp_path, started) -> None:
    sc = Scenario(rig=unique_rig(), duration_s=4.0, links=[
        {"name": "cut", "direction": "commands", "outages": [{"start_s": 2.0, "duration_s": 0.5}]}])
    out = tmp_path / "outage"
    started.append(out)
    orch, thread, box = in_process(sc, out)
    thread.join(timeout=120)
    assert not thread.is_alive() and "error" not in box
    s = box["summary"]
    assert s.verdict == "fail"
    assert any(r.startswith("plant watchdog first tripped at t = ") for r in s.reasons), s.reasons
    lost = s.links["cut"].lost_by_cause["outage"]
    assert 45 <= lost <= 51  # 0.5 s of the 100 Hz commands
    lost_t = [t for r in orch.collector.items if isinstance(r.msg, LinkTimes)
              for t, c in zip(r.msg.lost_t_in_ns, r.msg.lost_cause) if c == "outage"]
    assert len(lost_t) == lost  # each listed, and each sent inside the window (from the link's start, ~ the run's)
    assert all(2.0 - 0.01 <= (t - s.t_start_ns) / 1e9 <= 2.5 + 0.01 for t in lost_t)
    t0 = s.t0_ns
    w = sc.resolved().transport.watchdog_s
    inside = [r.msg for r in orch.collector.items if isinstance(r.msg, PlantTruth)
              and 2.0 + w + 0.02 <= (r.msg.t_sample_ns - t0) / 1e9 <= 2.45]
    assert len(inside) > 30
    assert all(m.watchdog_tripped and m.tau_applied_nm == [0.0, 0.0] for m in inside)
    trips = [e for e in s.events if e.kind == "watchdog" and e.node == "plant"]
    assert any(2.0 <= e.t_s <= 2.0 + w + 0.1 for e in trips), trips
    assert s.safe_stop.final_tau_applied_nm == [0.0, 0.0]


BAD = [b"{not json", b"[1, 2]", b'{"seq": "x"}', b"\xff" * 40, b"[" * 50_000]


def test_the_link_process_never_crashes_on_bad_payloads(tmp_path, started) -> None:
    sc = Scenario(rig=unique_rig(), duration_s=4.0, links=[{"name": "cli", "direction": "sensors", "delay_s": 0.001}])
    out = tmp_path / "bad"
    started.append(out)
    orch, thread, box = in_process(sc, out)
    wait_for(lambda: orch.t_start_ns is not None or "error" in box or not thread.is_alive(), 90, "the run's start")
    rogue = ZenohTransport(ZenohArgs(connect=[orch.endpoint]))
    try:
        heard: list = []
        rogue.subscribe(key(sc.rig, "sensors/wheels"), heard.append)
        pub = rogue.publisher(key(sc.rig, "link/cli/raw/sensors/wheels"), Qos.RELIABLE)
        wait_for(lambda: len(heard) > 5, 30, "the rogue session to be routed (it hears the link's output)")
        for p in BAD * 4:
            pub.put(p)
    finally:
        thread.join(timeout=120)
        rogue.close()
    assert not thread.is_alive() and "error" not in box
    s = box["summary"]
    assert s.processes["link"].exit_code == 0 and not any("link" in f for f in s.reasons), s.reasons
    assert s.links["cli"].undecodable == len(BAD) * 4  # forwarded, counted
    rejected = s.rejections["sensors/wheels"]
    refused = rejected.get("invalid_json", 0) + rejected.get("schema", 0)
    # the controller refused every one it got; control traffic is DROP QoS (a 50 kB burst may lose a
    # copy between the link and the controller: counted lost on that stream)
    assert 0 < refused <= len(BAD) * 4 and refused + s.messages["sensors/wheels"].lost >= len(BAD) * 4, \
        (rejected, s.messages["sensors/wheels"])
    assert "forwarding a payload that does not decode" in (out / "link.log").read_text()


def test_cpu_contention_processes_run_for_the_run_and_are_stopped(tmp_path, started) -> None:
    o = Orch(tmp_path, "--cpu-burn", "0.3", "--no-theory", duration_s=3.0)
    started.append(o)
    o.finish()
    s = o.summary()
    assert "CPU contention: duty 0.3 of 10 ms" in s.topology
    log = (o.out / "burn-0.log").read_text()
    assert "burning duty 0.3" in log and "achieved duty" in log  # it ran, then stopped on SIGTERM
    assert run_processes(str(o.out)) == []


def test_a_realtime_sweep_runs_the_real_processes_and_writes_its_files(tmp_path, started) -> None:
    import json

    from harness.cli.main import main

    out = tmp_path / "rt"
    started.append(out)
    code = main(["sweep", "--mode", "realtime", "--duration", "3", "--h", "0.01", "--delay-ms", "1:2:2", "--quiet",
                 "--jobs", "2", "--set", f"rig={unique_rig()}", "--out", str(out)])
    assert code == 0
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert [r["delay_s"] for r in rows] == [0.001, 0.002] and (out / "stability_map.png").exists()
    for r in rows:
        s = json.loads((out / "runs" / r["cell"] / "summary.json").read_text())
        assert s["processes"]["link"]["exit_code"] == 0 and s["links"]["sweep"]["sent"] > 0.9 * 3.0 / 0.01  # at least the commands
        assert r["verdict"] == s["verdict"] and r["latency_p99_s"] == s["loop_latency_s"]["p99"]
        assert r["latency_p50_s"] >= 2 * r["delay_s"]  # both directions' delays are in the measured loop latency
    assert run_processes(str(out)) == []
    # the same sweep again into the same --out: refused before any run (a run never overwrites one)
    before = (out / "sweep.json").read_bytes()
    assert main(["sweep", "--mode", "realtime", "--duration", "3", "--h", "0.01", "--delay-ms", "1:2:2", "--quiet",
                 "--set", f"rig={unique_rig()}", "--out", str(out)]) == 2
    assert (out / "sweep.json").read_bytes() == before
