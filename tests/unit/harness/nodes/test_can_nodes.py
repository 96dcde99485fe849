"""The CAN nodes (bridge, the plant's CAN front) with their real classes in lockstep, over python-can's
virtual bus: frames both ways, saturation, fuzzed frames, the watchdog, the e-stop, the summary."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from can_bridge.frames import CanFrame, CmdId, FrameCodec, RobotState, Status, TorqueCmd
from can_bridge.robot import RobotCanFront, RobotConfig
from harness.evaluate import summarize
from harness.evaluate.facts import RunFacts
from harness.evaluate.source import ListSource
from harness.nodes.bridge import TOKEN_GRACE_NS
from harness.nodes.can_io import NodeCanBus, RxFrame
from harness.run.lockstep import decode_samples, run_lockstep
from harness.run.plan import build_plan
from harness.scenario import Scenario
from harness.transport.base import Sample
from harness.transport.executor import SimExecutor
from harness.wire.codec import encode
from harness.wire.enums import EventKind
from harness.wire.messages import (
    CanFrameMessage,
    CanStatus,
    Event,
    CommandApplied,
    PlantTruth,
    ProcessInfo,
    TorqueCommand,
    WheelSensors,
)
from tests.conftest import unique_rig
from tests.unit.harness.nodes.can_rig import CanRig

CODEC = FrameCodec()
TQ, EST, ENC, STATUS = (CODEC.frame_id(c) for c in (CmdId.TORQUE_CMD, CmdId.ESTOP, CmdId.ENCODER_COUNT, CmdId.STATUS))


def scenario(**kw) -> Scenario:
    return Scenario(rig=unique_rig("can"), **kw)


def msgs(result, model):  # type: ignore[no-untyped-def]
    return [r.msg for r in result.source.messages() if isinstance(r.msg, model)]


# ------------------------------------------------------------------------------ whole runs in lockstep
def test_a_lockstep_run_over_can_matches_the_direct_run_until_the_torque_quantisation_shows() -> None:
    sc = scenario(duration_s=3.0).resolved()
    direct = run_lockstep(sc)
    over = run_lockstep(sc, plan=build_plan(sc, "virtual", in_process=True))
    assert over.node_errors == {} and over.summary.verdict == "pass", over.summary.reasons
    assert direct.summary.verdict == "pass"
    # zero bus delay in lockstep: the bridge's sensors are the plant's, sample for sample, until the
    # first torque quantised to 1 mN·m moves the plant (the sensors are read before any command)
    ds, cs = msgs(direct, WheelSensors), msgs(over, WheelSensors)
    assert [(m.seq, m.t_sample_ns, m.q_rad, m.ticks) for m in ds[:5]] == [(m.seq, m.t_sample_ns, m.q_rad, m.ticks)
                                                                       for m in cs[:5]]
    dc, cc = msgs(direct, TorqueCommand), msgs(over, TorqueCommand)
    assert [c.tau_nm for c in dc[:2]] == [c.tau_nm for c in cc[:2]]
    # every applied command is the controller's torque quantised to 0.001 N·m, joined through can/frames
    frames = {m.frame_index: m for m in msgs(over, CanFrameMessage) if m.frame_index is not None}
    by_seq = {c.seq: c for c in cc}
    truths = {m.t_sample_ns: m for m in msgs(over, PlantTruth)}
    applied = msgs(over, CommandApplied)
    assert len(applied) == over.summary.commands_applied == 300
    for a in applied:
        cmd = by_seq[frames[a.cmd_seq].cmd_seq]
        assert cmd.meas_seq == a.meas_seq and cmd.meas_t_sample_ns == a.meas_t_sample_ns
        sent = frames[a.cmd_seq].signals
        assert sent is not None
        assert [sent["torque_r_nm"], sent["torque_l_nm"]] == pytest.approx(cmd.tau_nm, abs=0.0005 + 1e-12)
        later = [t for ts, t in truths.items() if ts > a.t_sample_ns]
        if later:
            nxt = min(later, key=lambda t: t.t_sample_ns)
            if nxt.held_cmd_seq == a.cmd_seq:
                assert nxt.tau_applied_nm == pytest.approx([sent["torque_r_nm"], sent["torque_l_nm"]])
    s = over.summary
    assert s.can is not None and s.can.bus == f"virtual:{sc.rig}" and s.can.malformed == 0
    assert s.can.frames_tx == 301  # one frame per command, plus the zero-torque frame at the completed stop
    assert s.can.watchdog_trips == 0 and s.can.estops == 0 and s.can.robot is not None
    assert s.can.robot["ok"] == 300 and s.can.bridge is not None and s.can.bridge["ok"] == s.can.frames_rx
    assert s.command_path_s is not None and s.command_path_s.n == 300 and s.command_path_s.max == 0.0
    assert s.loop_latency_s == direct.summary.loop_latency_s  # φ, exactly as direct: zero bus delay
    ratio = s.rms_tracking_error_rad / direct.summary.rms_tracking_error_rad
    assert 0.5 < ratio < 2.0, ratio


def test_the_bridge_relays_the_plants_t0_and_the_controller_anchors_on_it() -> None:
    sc = scenario(duration_s=0.5)
    r = run_lockstep(sc, plan=build_plan(sc.resolved(), "virtual", in_process=True))
    t0 = {e.node: e.t0_ns for e in msgs(r, type(r.source.items[0].msg)) if getattr(e, "kind", None) == "t0"}
    assert t0["bridge"] == t0["plant"] and "controller" in t0
    assert "anchor_fallback" not in r.summary.node_counters.get("controller", {})


# ------------------------------------------------------------------------------ the rig: nodes one by one
def test_the_bridge_saturates_whatever_the_controller_asks() -> None:
    rig = CanRig(scenario(duration_s=5.0), nodes=("plant", "bridge"))
    rig.command_on_each_sample(lambda m: [50.0, -1.25])
    rig.start()
    rig.run_for(0.2)
    rig.stop()
    sent = [m for m in rig.messages("can/frames") if m.direction == "tx" and m.frame == "TorqueCmd"]
    assert sent and all(m.signals["torque_r_nm"] == 6.0 and m.signals["torque_l_nm"] == -1.25 for m in sent[:-1])
    truths = [m for m in rig.messages("plant/truth") if m.held_cmd_seq >= 0]
    assert truths and all(t.tau_applied_nm == [6.0, -1.25] for t in truths[:-1])
    final = [m for m in rig.messages("can/status/bridge") if m.final][0]
    assert final.counters["saturated_commands"] == len(sent) - 1  # all but the stop's zero frame
    assert rig.error("plant") is None and rig.error("bridge") is None


def test_fuzzed_frames_are_counted_at_both_fronts_and_change_nothing() -> None:
    rig = CanRig(scenario(duration_s=5.0))
    rig.start()
    rig.run_for(0.3)
    good = CODEC.encode(TorqueCmd(1.0, 1.0, 3, 5))
    bad = (
        # host ID, bad CRC: robot bad_crc, bridge foreign_tx
        [CanFrame(TQ, bytes([good.data[0] ^ 0x10]) + good.data[1:])] * 7
        + [CanFrame(TQ, good.data[:5])] * 5  # host ID, bad DLC: robot bad_dlc, bridge foreign_tx
        + [CanFrame(ENC, b"\x01\x02\x03")] * 4  # robot ID, bad DLC: bridge bad_dlc, robot foreign_tx
        + [CanFrame(0x20 | 0x07, bytes(8))] * 3  # our node, unknown cmd_id: unknown_id at both
        + [CanFrame(0x1ABCDEF, bytes(8), is_extended_id=True)] * 2  # unsupported at both
        + [CanFrame(0x7 << 5 | 0x0E, bytes(8))] * 6  # another node's ID: other_node at both (not malformed)
    )
    rng = np.random.default_rng(7)
    noise = [CanFrame(int(i), bytes(rng.integers(0, 256, int(n), dtype=np.uint8)))
             for i, n in zip(rng.integers(0x100, 0x7FF, 50), rng.integers(0, 9, 50))]
    rig.inject(bad + noise)
    rig.run_for(0.3)
    applied_before = len(rig.messages("plant/applied"))
    rig.run_for(0.3)
    rig.stop()
    assert all(rig.error(n) is None for n in rig.nodes)
    assert len(rig.messages("plant/applied")) > applied_before  # the loop carried on
    statuses = rig.messages("can/status/bridge") + rig.messages("can/status/plant")
    st = {m.node: (m.counters, m.outcomes) for m in statuses if m.final}
    start = {m.node: m.outcomes for m in statuses if m.start}
    d = {n: {k: v - start[n].get(k, 0) for k, v in st[n][1].items()} for n in st}
    assert d["plant"]["bad_crc"] == 7 and d["plant"]["bad_dlc"] == 5 and d["plant"]["foreign_tx"] == 4
    assert d["bridge"]["foreign_tx"] == 12 and d["bridge"]["bad_dlc"] == 4
    for n in ("plant", "bridge"):
        assert d[n]["unknown_id"] == 3 and d[n]["unsupported_frame"] == 2 and d[n]["other_node"] == 6 + 50
    # every received frame has exactly one outcome; the noise (IDs of other nodes) is other_node
    assert d["plant"]["received"] == sum(v for k, v in d["plant"].items() if k not in ("received", "malformed"))
    counted = rig.node("bridge").counters.get  # the bridge's NodeStats counters agree with its CanStatus
    assert counted("can_malformed") == d["bridge"]["malformed"] == 12 + 4 + 3 + 2
    assert rig.node("plant").counters.get("can_malformed") == d["plant"]["malformed"] == 7 + 5 + 4 + 3 + 2


def test_the_plant_watchdog_zeroes_the_torque_over_can_and_the_robot_says_so_on_the_bus() -> None:
    sc = scenario(duration_s=5.0)
    rig = CanRig(sc, nodes=("plant", "bridge"))
    stop = rig.command_on_each_sample(lambda m: [1.0, 1.0])
    rig.start()
    rig.run_for(0.2)
    stop()
    t_stop = rig.now()
    rig.run_for(0.3)  # beyond the plant's watchdog (0.1 s), before the bridge's timeout (0.5 s)
    assert rig.events("plant", EventKind.WATCHDOG), rig.events()
    truths = [m for m in rig.messages("plant/truth") if m.t_sample_ns > t_stop + 150_000_000]
    assert truths and all(t.tau_applied_nm == [0.0, 0.0] and t.watchdog_tripped for t in truths)
    statuses = [m for m in rig.messages("can/frames") if m.frame == "Status" and m.t_sample_ns > t_stop + 150_000_000]
    assert statuses and all(m.signals["fault_watchdog"] and not m.signals["motors_enabled"] for m in statuses)
    assert not rig.events("bridge", EventKind.ESTOP)  # the robot's watchdog acts first
    rig.stop()


def test_the_robots_watchdog_counts_from_the_start_not_from_the_plants_configuration() -> None:
    """The plant's CAN robot idles from its configuration until the start; a start that takes nearly the
    watchdog's 0.1 s, and a first command 10 ms into the run, is no watchdog trip of the run."""
    sc = scenario(duration_s=5.0)
    rig = CanRig(sc, nodes=("plant", "bridge"))

    def answer(m: WheelSensors) -> list[float] | None:
        return [1.0, 1.0] if rig.t_start is not None and m.t_sample_ns >= rig.t_start + 10_000_000 else None

    rig.command_on_each_sample(answer)
    rig.start(settle_s=0.095)
    rig.run_for(0.2)
    assert len(rig.messages("plant/applied")) > 10
    started = [m for m in rig.messages("can/status/plant") if m.start]
    latest = rig.messages("can/status/plant")[-1]
    assert started and latest.counters["watchdog_trips"] - started[0].counters["watchdog_trips"] == 0, latest
    assert not rig.events("plant", EventKind.WATCHDOG)
    rig.stop()


def test_the_plants_own_echoed_frames_do_not_wake_its_physics() -> None:
    """udp_multicast hands the plant its own encoder and status frames back: they are counted and
    bring nothing, so they neither integrate the plant nor check its watchdog."""
    rig = CanRig(scenario(duration_s=5.0), nodes=("plant",))
    plant = rig.node("plant")
    calls: list[int] = []
    integrate = plant._integrate
    plant._integrate = lambda now: (calls.append(now), integrate(now))[1]  # type: ignore[method-assign]
    rig.start()
    rig.run_for(0.1)
    own = [f for f in rig.heard() if f.arbitration_id in (ENC, STATUS)][-4:]  # the plant's own, still remembered
    assert own
    rig.run_for(0.0025)  # between two sensing instants (5 ms apart)

    def echoes() -> int:
        return plant.counters.snapshot("plant", 0, rig.now(), None, False, False, None).counters.get("can_own_echo", 0)

    before, n_calls = echoes(), len(calls)
    plant.can_front._on_frames([RxFrame(f, rig.now()) for f in own])  # the batch udp_multicast would hand back
    assert echoes() == before + len(own)
    assert len(calls) == n_calls  # no integration for a batch of echoes
    rig.stop()


def test_an_estop_event_stops_the_robot_and_later_commands_are_not_sent() -> None:
    rig = CanRig(scenario(duration_s=5.0), nodes=("plant", "bridge"))
    rig.command_on_each_sample(lambda m: [2.0, -2.0])
    rig.start()
    rig.run_for(0.2)
    rig.heard()
    rig.event(EventKind.ESTOP, "operator")
    t_e = rig.now()
    rig.run_for(0.05)
    heard = rig.heard()
    mine = [f for f in heard if f.arbitration_id in (TQ, EST)]
    assert [f.arbitration_id for f in mine[:2]] == [TQ, EST]  # zero torque first, then the stop
    assert CODEC.decode(mine[0]).torque_r_nm == 0.0 and CODEC.decode(mine[0]).torque_l_nm == 0.0
    assert all(f.arbitration_id != TQ for f in mine[2:])  # nothing more reaches the robot
    assert any("operator" in e.detail for e in rig.events("bridge", EventKind.ESTOP))
    assert any("latched" in e.detail for e in rig.events("plant", EventKind.ESTOP))
    after = [t for t in rig.messages("plant/truth") if t.t_sample_ns > t_e]
    assert after and all(t.tau_applied_nm == [0.0, 0.0] for t in after)
    assert rig.node("bridge").counters.get("cmd_dropped_estop") > 0
    rig.run_for(0.4)
    rig.stop()
    heart = [m for m in rig.messages("can/frames") if m.frame == "Heartbeat" and m.t_sample_ns > t_e]
    assert heart and all(m.signals["state"] == RobotState.ESTOP.name for m in heart)


@pytest.mark.parametrize("how", ["token", "timeout", "never"])
def test_a_lost_controller_means_an_estop(how: str) -> None:
    rig = CanRig(scenario(duration_s=5.0), nodes=("plant", "bridge"))
    token = rig.bus.transport("controller").declare_token(f"hil/{rig.rig}/alive/controller")
    stop = rig.command_on_each_sample(lambda m: [1.0, 1.0]) if how != "never" else (lambda: None)
    rig.start()
    rig.run_for(0.2)
    t_lost = rig.now()
    if how == "token":
        token.close()
    elif how == "timeout":
        stop()
    rig.run_for(0.8)
    ev = rig.events("bridge", EventKind.ESTOP)
    assert len(ev) == 1, rig.events()
    assert ("liveliness token" in ev[0].detail) if how == "token" else ("no command" in ev[0].detail)
    timeout = rig.plan.can.controller_timeout_ns
    if how == "token":  # zero torque at once, the e-stop after the grace for a stop in flight
        assert ev[0].t_sample_ns == t_lost + TOKEN_GRACE_NS
        after = [m for m in rig.messages("can/frames") if m.frame == "TorqueCmd" and m.direction == "tx"
                 and m.t_sample_ns >= t_lost]
        zero = [m for m in after if m.signals["torque_r_nm"] == 0.0 and m.signals["torque_l_nm"] == 0.0]
        assert zero and zero[0].t_sample_ns == t_lost, after  # zero torque at the token's end
        assert all(m in zero for m in after if m.t_sample_ns > t_lost), after  # and nothing else after it
    elif how == "timeout":  # the last command went out at the last sample before t_lost
        assert 0 < ev[0].t_sample_ns - t_lost <= timeout + 50_000_000
    else:
        assert timeout < ev[0].t_sample_ns - rig.t_start <= timeout + 50_000_000
    assert rig.node("bridge").counters.get("controller_lost") == 1
    rig.stop()


def test_a_token_gone_just_before_the_completed_stop_is_no_estop() -> None:
    """At a run's end the controller's token can beat the orchestrator's stop to the bridge (another
    route): a stop within the grace ends the run without an e-stop."""
    rig = CanRig(scenario(duration_s=5.0), nodes=("plant", "bridge"))
    token = rig.bus.transport("controller").declare_token(f"hil/{rig.rig}/alive/controller")
    rig.command_on_each_sample(lambda m: [1.0, 1.0])
    rig.start()
    rig.run_for(0.2)
    token.close()
    rig.run_for(TOKEN_GRACE_NS / 2e9)
    rig.stop()
    assert rig.events("bridge", EventKind.ESTOP) == []
    assert rig.node("bridge").counters.get("controller_lost") == 0


@pytest.mark.parametrize("cause, estop", [("completed", False), ("failure", True)])
def test_the_end_of_a_run_leaves_zero_torque_latched_only_when_it_did_not_complete(cause: str, estop: bool) -> None:
    rig = CanRig(scenario(duration_s=5.0), nodes=("plant", "bridge"))
    rig.command_on_each_sample(lambda m: [1.0, 1.0])
    rig.start()
    rig.run_for(0.1)
    rig.heard()
    rig.stop(cause, close_rogue=False)
    mine = [f for f in rig.heard() if f.arbitration_id in (TQ, EST)]
    zero = [f for f in mine if f.arbitration_id == TQ and CODEC.decode(f).torque_r_nm == 0.0]
    assert zero, mine
    assert any(f.arbitration_id == EST for f in mine) is estop


def test_a_signal_to_the_bridge_sends_the_estop() -> None:
    rig = CanRig(scenario(duration_s=5.0), nodes=("plant", "bridge"))
    rig.command_on_each_sample(lambda m: [1.0, 1.0])
    rig.start()
    rig.run_for(0.1)
    rig.heard()
    rig.node("bridge").request_stop("signal SIGTERM")
    rig.run_for(0.01)
    assert any(f.arbitration_id == EST for f in rig.heard())
    assert any("SIGTERM" in e.detail for e in rig.events("bridge", EventKind.ESTOP))
    rig.stop()


@pytest.mark.parametrize("clear", [True, False])
def test_an_estop_latched_before_the_run_is_cleared_at_start_only_when_asked(clear: bool) -> None:
    sc = scenario(duration_s=5.0).resolved()
    rig = CanRig(sc, nodes=("plant", "bridge"), plan=build_plan(sc, "virtual", in_process=True, clear_estop=clear))
    rig.command_on_each_sample(lambda m: [1.0, 1.0])
    rig.run_for(0.05)
    rig.node("bridge").estop("an operator, before the run")  # type: ignore[attr-defined]
    rig.start(settle_s=0.5)  # the robot's heartbeat (every 0.2 s) has said ESTOP by now
    rig.run_for(0.3)
    clears = [m for m in rig.messages("can/frames") if m.frame == "Estop" and m.signals["action"] == "CLEAR"]
    applied = [m for m in rig.messages("plant/applied") if m.t_sample_ns >= rig.t_start]  # (the stand-in answers
    if clear:                                                                              # pre-start samples too)
        assert len(clears) == 1 and len(applied) > 10
        assert any("cleared" in e.detail for e in rig.events("plant", EventKind.ESTOP))
    else:
        assert clears == [] and applied == []  # latched: the robot refuses, the bridge sends nothing
    rig.stop()


# ------------------------------------------------------------------------------ a real robot (no emulator)
def _a_robot_on_the_bus(robot_up_before_ns: int = 0, first_frame_after_ns: int = 0,  # type: ignore[no-untyped-def]
                        deaf_ns: tuple[int, int] | None = None):
    """A robot front driven by the test (standing in for a real one) with the bridge and the controller, for
    1 s: the robot started ``robot_up_before_ns`` before the rig, its first frame ``first_frame_after_ns``
    after it; it hears nothing from ``deaf_ns[0]`` to ``deaf_ns[1]`` after the rig's start. Returns
    (summary, the number of torque frames the robot applied)."""
    sc = scenario(duration_s=1.0).resolved()
    plan = build_plan(sc, "virtual", emulator=False, in_process=True)
    assert [n.name for n in plan.nodes] == ["bridge", "controller"]
    rig = CanRig(sc, nodes=("bridge", "controller"), plan=plan)
    t_rig = rig.now()
    robot = RobotCanFront(RobotConfig(watchdog_timeout_ns=100_000_000), t_rig - robot_up_before_ns)
    ex: SimExecutor = rig.sched.executor()
    applied = []

    def on_frames(batch) -> None:  # type: ignore[no-untyped-def]
        now = ex.clock.now_ns()
        if deaf_ns is not None and deaf_ns[0] <= now - t_rig <= deaf_ns[1]:
            return
        for rx in batch:
            applied.append(robot.receive(rx.frame, ex.clock.now_ns()).applied)

    port = NodeCanBus(plan.can, ex, on_frames)
    k = {"n": 0}

    def sense(now: int) -> None:
        k["n"] += 1
        for f in robot.sense(now, 30 * k["n"], -30 * k["n"]) + robot.step(now).frames:
            port.send(f)
        ex.call_at(now + 5_000_000, sense)

    ex.call_at(rig.now() + first_frame_after_ns, sense)
    rig.start()
    t0 = rig.t_start
    rig.run_for(sc.duration_s)
    t1 = rig.now()
    rig.stop()
    port.close()
    items, bad = decode_samples(sc.rig, rig.raw)
    facts = RunFacts(run_id="x", t_start_ns=t0, t_stop_ns=t1, processes={
        n: ProcessInfo(pid=None, exit_code=0) for n in ("bridge", "controller")})
    return summarize(ListSource(sc.rig, items, bad), scenario=sc, plan=plan, facts=facts), sum(applied)


def test_without_an_emulator_the_verdict_judges_what_the_bus_shows() -> None:
    s, applied = _a_robot_on_the_bus()
    assert applied > 50
    assert s.verdict == "pass", s.reasons
    assert s.can is not None and not s.can.emulator and s.can.robot is None and s.can.robot_motors_enabled > 0
    assert "no emulator" in (s.can.note or "") and s.rms_tracking_error_rad is None and s.commands_applied == 0
    assert s.can.watchdog_trips == 0 and s.can.frames_rx > 2 * 190


def test_a_watchdog_fault_the_robot_had_before_the_bridge_heard_it_is_no_trip_of_the_run() -> None:
    """A robot up (and idle) for a second has tripped its watchdog long before the run; when its first Status
    reaches the bridge only after the start (CI saw it: the bridge was ready 12 ms before the start, its
    Status comes every 20 ms), that fault is the state the bridge first hears of, not a rising edge."""
    s, applied = _a_robot_on_the_bus(robot_up_before_ns=1_000_000_000, first_frame_after_ns=60_000_000)
    assert applied > 50
    assert s.can is not None and s.can.watchdog_trips == 0 and s.verdict == "pass", s.reasons


def test_a_robot_deaf_for_longer_than_its_watchdog_is_one_trip_and_a_failed_run() -> None:
    s, _ = _a_robot_on_the_bus(robot_up_before_ns=1_000_000_000, first_frame_after_ns=60_000_000,
                               deaf_ns=(400_000_000, 600_000_000))
    assert s.can is not None and s.can.watchdog_trips == 1 and s.verdict == "fail"
    assert "robot watchdog tripped 1 time" in s.reasons[0]


def test_without_an_emulator_the_robots_watchdog_and_motors_decide() -> None:
    from harness.evaluate.can import CanSummary, no_emulator_reasons

    base = dict(interface="socketcan", channel="can0", bus="socketcan:can0", frames_tx=10, frames_rx=10, malformed=0,
                emulator=False, bridge={"ok": 10})
    assert no_emulator_reasons(CanSummary(**base, watchdog_trips=0, robot_motors_enabled=3), 0.1, True) == []
    r = no_emulator_reasons(CanSummary(**base, watchdog_trips=2, robot_motors_enabled=0), 0.1, True)
    assert len(r) == 2 and "robot watchdog tripped 2" in r[0] and "never reported its motors enabled" in r[1]
    assert no_emulator_reasons(CanSummary(**base, watchdog_trips=2, robot_motors_enabled=1), 0.1, False) == []
    assert "unknown" in no_emulator_reasons(None, 0.1, True)[0]


def test_the_bridge_refuses_a_plan_without_can() -> None:
    from controller.errors import ConfigError
    from harness.nodes.base import NodeContext
    from harness.nodes.bridge import BridgeNode
    from harness.transport.executor import SimScheduler
    from harness.transport.memory import MemoryBus
    from harness.wire.plan import standard_plan

    sc = scenario().resolved()
    sched = SimScheduler()
    node = BridgeNode(NodeContext(scenario=sc, plan=standard_plan(sc.rig), name="bridge",
                                  transport=MemoryBus(sched).transport("bridge"), executor=sched.executor()))
    with pytest.raises(ConfigError, match="plan.can"):
        node.configure()


def test_status_messages_carry_the_robot_state_and_the_status_frame_layout() -> None:
    rig = CanRig(scenario(duration_s=5.0), nodes=("plant", "bridge"))
    rig.command_on_each_sample(lambda m: [0.5, 0.5])
    rig.start()
    rig.run_for(0.5)
    rig.stop()
    host = [m for m in rig.messages("can/status/bridge") if isinstance(m, CanStatus)]
    robot = [m for m in rig.messages("can/status/plant") if isinstance(m, CanStatus)]
    assert host[-1].final and host[-1].side == "host" and robot[-1].side == "robot"
    assert host[-1].robot_state == "ACTIVE" and robot[-2].robot_state == "ACTIVE"
    assert sum(m.start for m in host) == 1 and sum(m.start for m in robot) == 1
    st = [m for m in rig.messages("can/frames") if m.frame == "Status"]
    assert set(st[-1].signals) == {f.name for f in dataclasses.fields(Status)}


def test_a_bus_that_cannot_open_stops_the_bridge_with_that_error_and_nothing_else() -> None:
    from controller.errors import BusError
    from harness.nodes.base import NodeContext
    from harness.nodes.bridge import BridgeNode
    from harness.transport.executor import SimScheduler
    from harness.transport.memory import MemoryBus
    from harness.wire.plan import PlanCan, can_plan

    sc = scenario().resolved()
    link = PlanCan(bus="socketcan:tarcnone9", interface="socketcan", channel="tarcnone9",
                   controller_timeout_ns=500_000_000, robot_timeout_ns=500_000_000)
    sched = SimScheduler()
    node = BridgeNode(NodeContext(scenario=sc, plan=can_plan(sc.rig, link), name="bridge",
                                  transport=MemoryBus(sched).transport("bridge"), executor=sched.executor()))
    with pytest.raises(BusError, match="tarcnone9"):
        node.configure()
    node.shutdown()  # the deactivation has nothing to send and does not hide the error
    node.shutdown()


def test_a_start_event_received_before_a_timer_that_ran_first_still_starts_the_plant() -> None:
    """A start's receive stamp can precede a sensing instant the plant already handled (the sample
    waits for the node while the timer runs). t0 is when the node takes the event: the robot's time
    never goes backwards (with t0 = the receive stamp the CAN front raised BusError and the plant died)."""
    rig = CanRig(scenario(duration_s=1.0), nodes=("plant", "bridge"))
    plant = rig.node("plant")
    rig.run_for(0.02)  # sensing instants up to now: the robot's clock is at now
    stale = rig.now() - 3_000_000  # received 3 ms ago, taken now
    start = Event(seq=0, t_sample_ns=stale, t_pub_ns=stale, node="orchestrator", kind=EventKind.START)
    plant._on_events([Sample(f"hil/{rig.rig}/events", encode(start), stale)])
    assert plant.t0_ns == rig.now() and rig.error("plant") is None
    rig.run_for(0.05)
    assert rig.error("plant") is None and plant.state.name == "ACTIVE"
    rig.stop()
