"""The robot's CAN front on synthetic time: command rules, watchdog, e-stop latching, periodic frames."""

from __future__ import annotations

import pytest

from can_bridge.frames import (
    CanFrame,
    CmdId,
    Estop,
    EstopAction,
    FrameCodec,
    RobotState,
    Status,
    TorqueCmd,
    VelocityCmd,
)
from can_bridge.host import HostCanFront, HostConfig
from can_bridge.outcomes import FrameOutcome
from can_bridge.robot import RobotCanFront, RobotConfig
from controller.errors import BusError, ConfigError

T0 = 5_000_000_000
MS = 1_000_000
TIMEOUT = 100 * MS
CODEC = FrameCodec()


@pytest.fixture()
def pair() -> tuple[RobotCanFront, HostCanFront]:
    return (RobotCanFront(RobotConfig(watchdog_timeout_ns=TIMEOUT), T0), HostCanFront(HostConfig(), T0))


def sample(robot: RobotCanFront, host: HostCanFront, t: int, ticks: tuple[int, int] = (0, 0)) -> int:
    """Sense at t, deliver both frames to the host; the sample index the host saw."""
    got = None
    for frame in robot.sense(t, *ticks):
        rx = host.receive(frame, t)
        assert rx.outcome is FrameOutcome.OK
        got = rx.sample or got
    assert got is not None
    return got.sample_index


def command(robot: RobotCanFront, host: HostCanFront, t: int, meas: int, tau=(1.0, -2.0)):
    return robot.receive(host.torque_frame(tau[0], tau[1], meas).frame, t)


def test_a_command_answering_a_fresh_sample_is_applied(pair) -> None:
    robot, host = pair
    s = sample(robot, host, T0 + 1 * MS)
    rx = command(robot, host, T0 + 2 * MS, s)
    assert rx.outcome is FrameOutcome.OK and rx.applied
    assert robot.state is RobotState.ACTIVE
    assert robot.torque_nm(T0 + 2 * MS) == (1.0, -2.0)
    assert robot.watchdog_expiry_ns == T0 + 1 * MS + TIMEOUT  # runs from the data's time, not the arrival


def test_watchdog_zeroes_torque_exactly_after_the_timeout_and_sets_the_fault_bit(pair) -> None:
    robot, host = pair
    s = sample(robot, host, T0 + 1 * MS)
    command(robot, host, T0 + 2 * MS, s)
    expiry = T0 + 1 * MS + TIMEOUT
    out = robot.step(expiry)
    assert out.torque_nm == (1.0, -2.0) and out.state is RobotState.ACTIVE
    assert robot.torque_nm(expiry + 1) == (0.0, 0.0)  # the query already knows
    out = robot.step(expiry + 1)
    assert out.torque_nm == (0.0, 0.0) and out.state is RobotState.WATCHDOG
    assert robot.watchdog_trips == 1
    out = robot.step(T0 + 200 * MS)  # next status is due: it carries the fault bit
    status = [CODEC.decode(f) for f in out.frames if f.arbitration_id == CODEC.frame_id(CmdId.STATUS)]
    assert status and status[0].fault_watchdog and not status[0].motors_enabled
    assert robot.watchdog_trips == 1  # counted once


def test_no_command_at_all_trips_the_watchdog_from_the_start(pair) -> None:
    robot, _ = pair
    assert robot.step(T0 + TIMEOUT).state is RobotState.IDLE
    assert robot.step(T0 + TIMEOUT + 1).state is RobotState.WATCHDOG


def test_a_run_start_restarts_the_watchdog_of_an_idle_robot_and_keeps_a_held_commands_age(pair) -> None:
    robot, host = pair
    t_start = T0 + TIMEOUT - 5 * MS  # idle since T0: without the start it would trip 5 ms into the run
    robot.start(t_start)
    assert robot.watchdog_expiry_ns == t_start + TIMEOUT and robot.state is RobotState.IDLE
    assert robot.step(T0 + TIMEOUT + 1).state is RobotState.IDLE and robot.watchdog_trips == 0
    tripped = RobotCanFront(RobotConfig(watchdog_timeout_ns=TIMEOUT), T0)
    tripped.step(T0 + TIMEOUT + 1)  # a robot that tripped while idle before the run is Idle again at its start
    tripped.start(T0 + 2 * TIMEOUT)
    assert tripped.state is RobotState.IDLE and tripped.watchdog_trips == 1
    s = sample(robot, host, T0 + 110 * MS)
    command(robot, host, T0 + 111 * MS, s)
    robot.start(T0 + 112 * MS)  # a command held from before the start keeps its data's age
    assert robot.state is RobotState.ACTIVE and robot.watchdog_expiry_ns == T0 + 110 * MS + TIMEOUT


def test_the_next_fresh_command_recovers_from_a_trip(pair) -> None:
    robot, host = pair
    robot.step(T0 + TIMEOUT + 1)
    s = sample(robot, host, T0 + TIMEOUT + 2)
    assert command(robot, host, T0 + TIMEOUT + 3, s).applied
    assert robot.state is RobotState.ACTIVE and robot.watchdog_recoveries == 1


def test_a_late_controller_re_sending_for_old_data_cannot_keep_the_robot_driven(pair) -> None:
    robot, host = pair
    s = sample(robot, host, T0 + 1 * MS)
    assert command(robot, host, T0 + 2 * MS, s).applied
    rx = command(robot, host, T0 + 1 * MS + TIMEOUT + 5, s)  # same sample, new frame (new counter), too old
    assert rx.outcome is FrameOutcome.EXPIRED_MEASUREMENT
    assert robot.state is RobotState.WATCHDOG and robot.torque_nm(T0 + 1 * MS + TIMEOUT + 5) == (0.0, 0.0)


def test_commands_must_answer_a_recent_not_older_sample(pair) -> None:
    robot, host = pair
    s1 = sample(robot, host, T0 + 1 * MS)
    s2 = sample(robot, host, T0 + 2 * MS)
    assert command(robot, host, T0 + 3 * MS, s2).applied
    assert command(robot, host, T0 + 4 * MS, s1).outcome is FrameOutcome.STALE_MEASUREMENT
    assert command(robot, host, T0 + 4 * MS, s2 + 7).outcome is FrameOutcome.UNKNOWN_MEASUREMENT
    assert command(robot, host, T0 + 4 * MS, s2).applied  # the same sample answered again is fine
    assert robot.counts.rejected == 2


def test_sample_memory_forgets_old_samples() -> None:
    robot = RobotCanFront(RobotConfig(sample_memory=3, watchdog_timeout_ns=10**12), T0)
    host = HostCanFront(HostConfig(), T0)
    first = sample(robot, host, T0 + 1)
    for k in range(3):
        sample(robot, host, T0 + 2 + k)
    assert command(robot, host, T0 + 10, first).outcome is FrameOutcome.UNKNOWN_MEASUREMENT


def test_sample_counter_wraps_and_commands_still_match() -> None:
    robot = RobotCanFront(RobotConfig(watchdog_timeout_ns=10**15), T0)
    host = HostCanFront(HostConfig(), T0)
    t = T0
    for _ in range(65536 + 3):
        t += 1000
        frames = robot.sense(t, 0, 0)
    for f in frames:
        rx = host.receive(f, t)
    assert rx.sample is not None and rx.sample.sample_counter == 2
    assert command(robot, host, t + 1, rx.sample.sample_counter).applied


def test_torque_beyond_the_robot_limit_is_refused_not_clipped(pair) -> None:
    robot, host = pair
    s = sample(robot, host, T0 + 1 * MS)
    frame = CODEC.encode(TorqueCmd(6.001, 0.0, s, 0))
    rx = robot.receive(frame, T0 + 2 * MS)
    assert rx.outcome is FrameOutcome.OUT_OF_RANGE and "6.001" in rx.detail
    assert robot.state is RobotState.IDLE
    exact = CODEC.encode(TorqueCmd(-6.0, 6.0, s, 1))
    assert robot.receive(exact, T0 + 3 * MS).applied


def test_velocity_commands_are_checked_counted_and_not_honoured(pair) -> None:
    robot, host = pair
    s = sample(robot, host, T0 + 1 * MS)
    rx = robot.receive(host.velocity_frame(1.0, 1.0, s).frame, T0 + 2 * MS)
    assert rx.outcome is FrameOutcome.NOT_HONOURED and not rx.applied
    assert robot.step(T0 + 1 * MS + TIMEOUT + 1).state is RobotState.WATCHDOG  # it did not feed the watchdog
    too_fast = CODEC.encode(VelocityCmd(30.0, 0.0, s, 1))
    assert robot.receive(too_fast, T0 + 2 * MS + TIMEOUT).outcome is FrameOutcome.OUT_OF_RANGE


def test_estop_latches_refuses_commands_and_clears_only_with_fresh_data(pair) -> None:
    robot, host = pair
    s = sample(robot, host, T0 + 1 * MS)
    command(robot, host, T0 + 2 * MS, s)
    rx = robot.receive(host.estop_frame(), T0 + 3 * MS)
    assert rx.estop_latched and robot.state is RobotState.ESTOP
    assert robot.step(T0 + 3 * MS).torque_nm == (0.0, 0.0)
    assert robot.watchdog_expiry_ns is None
    s_after = sample(robot, host, T0 + 4 * MS)
    assert command(robot, host, T0 + 5 * MS, s_after).outcome is FrameOutcome.ESTOP_LATCHED
    # a CLEAR naming data from before the latch (a replayed clear) is refused
    rx = robot.receive(host.clear_frame(s), T0 + 6 * MS)
    assert rx.outcome is FrameOutcome.STALE_MEASUREMENT and robot.estop_latched
    # ... so is one naming an unknown sample, or data older than the timeout
    assert robot.receive(host.clear_frame(s_after + 50), T0 + 7 * MS).outcome is FrameOutcome.UNKNOWN_MEASUREMENT
    assert robot.receive(host.clear_frame(s_after), T0 + 4 * MS + TIMEOUT + 1).outcome is FrameOutcome.EXPIRED_MEASUREMENT
    assert robot.state is RobotState.ESTOP and robot.step(T0 + 4 * MS + TIMEOUT + 2).state is RobotState.ESTOP
    # a CLEAR naming a sample sensed after the latch releases it; torque stays zero until a command
    t = T0 + 200 * MS
    s_fresh = sample(robot, host, t)
    rx = robot.receive(host.clear_frame(s_fresh), t + 1)
    assert rx.estop_cleared and robot.state is RobotState.IDLE and robot.torque_nm(t + 1) == (0.0, 0.0)
    assert command(robot, host, t + 2, s_after).outcome is FrameOutcome.STALE_MEASUREMENT  # older than the clear's
    assert command(robot, host, t + 3, s_fresh).applied
    assert robot.estops == 1 and robot.estop_clears == 1


def test_an_error_frame_whose_error_class_reads_as_the_estop_id_latches_nothing(pair) -> None:
    """An error frame is on no ID: SocketCAN puts its error class in the ID field (python-can receives error
    frames by default), and LOSTARB | ACK = 0x022 is node 1's Estop ID (LOSTARB alone is node 0's)."""
    robot, host = pair
    s = sample(robot, host, T0 + 1 * MS)
    command(robot, host, T0 + 2 * MS, s)
    for node_id, error_class in ((1, 0x022), (0, 0x002)):
        front = robot if node_id == 1 else RobotCanFront(RobotConfig(node_id=0, watchdog_timeout_ns=TIMEOUT), T0)
        rx = front.receive(CanFrame(error_class, bytes(8), is_error_frame=True), T0 + 3 * MS)
        assert rx.outcome is FrameOutcome.UNSUPPORTED_FRAME and not rx.estop_latched, rx
        assert not front.estop_latched and front.estops == 0
    assert robot.state is RobotState.ACTIVE and robot.torque_nm(T0 + 3 * MS) == (1.0, -2.0)


@pytest.mark.parametrize("mangle", ["bad_crc", "bad_dlc", "bad_action", "remote"])
def test_any_frame_on_the_estop_id_but_a_valid_clear_latches(pair, mangle) -> None:
    robot, host = pair
    s = sample(robot, host, T0 + 1 * MS)
    command(robot, host, T0 + 2 * MS, s)
    good = host.estop_frame()
    frame = {
        "bad_crc": CanFrame(good.arbitration_id, bytes([good.data[0] ^ 0xFF]) + good.data[1:]),
        "bad_dlc": CanFrame(good.arbitration_id, good.data[:2]),
        "bad_action": CanFrame(good.arbitration_id, bytes(4)),
        "remote": CanFrame(good.arbitration_id, b"", is_remote_frame=True),
    }[mangle]
    rx = robot.receive(frame, T0 + 3 * MS)
    assert rx.estop_latched and rx.outcome is not FrameOutcome.OK
    assert robot.state is RobotState.ESTOP and robot.torque_nm(T0 + 3 * MS) == (0.0, 0.0)
    # a corrupted CLEAR keeps it latched
    fresh = sample(robot, host, T0 + 4 * MS)
    clear = host.clear_frame(fresh)
    rx = robot.receive(CanFrame(clear.arbitration_id, bytes([clear.data[0] ^ 1]) + clear.data[1:]), T0 + 5 * MS)
    assert rx.outcome is FrameOutcome.BAD_CRC and robot.estop_latched


def test_status_and_heartbeat_at_their_periods_and_what_they_report(pair) -> None:
    robot, host = pair
    ids = {CODEC.frame_id(CmdId.STATUS): "status", CODEC.frame_id(CmdId.HEARTBEAT): "heartbeat"}
    sent: list[tuple[int, str]] = []
    s = sample(robot, host, T0)
    command(robot, host, T0, s)
    robot.receive(CanFrame(0x2E, b"\x00"), T0)  # a bad frame
    for t in range(T0, T0 + 1000 * MS, 5 * MS):
        if t > T0 and (t - T0) % (20 * MS) == 0:
            command(robot, host, t, sample(robot, host, t - 1))
        for f in robot.step(t).frames:
            sent.append((t, ids[f.arbitration_id]))
            rx = host.receive(f, t)
            if rx.status is not None and t == T0:
                assert rx.status.motors_enabled and rx.status.fault_bad_frame and rx.status.bad_frames == 1
            if rx.status is not None and t > T0:
                assert not rx.status.fault_bad_frame and rx.status.cmd_age_ms <= 25
    status_times = [t for t, k in sent if k == "status"]
    hb_times = [t for t, k in sent if k == "heartbeat"]
    assert status_times == [T0 + k * 100 * MS for k in range(10)]
    assert hb_times == [T0 + k * 200 * MS for k in range(5)]
    assert host.last_heartbeat is not None and host.last_heartbeat.state is RobotState.ACTIVE


def test_missed_periods_are_skipped_not_bunched(pair) -> None:
    robot, _ = pair
    assert len(robot.step(T0).frames) == 2
    assert len(robot.step(T0 + 1000 * MS).frames) == 2  # one status, one heartbeat, not ten and five
    assert len(robot.step(T0 + 1000 * MS + 1).frames) == 0


def test_own_echoes_are_ignored_by_the_robot(pair) -> None:
    robot, _ = pair
    frames = robot.sense(T0 + 1, 5, 6) + robot.step(T0 + 1).frames
    for f in frames:
        assert robot.receive(f, T0 + 2).outcome is FrameOutcome.OWN_ECHO
    assert robot.counts.malformed == 0


def test_time_must_not_go_backwards_and_is_integer_ns(pair) -> None:
    robot, _ = pair
    robot.step(T0 + 10)
    with pytest.raises(BusError, match="must not go backwards"):
        robot.step(T0 + 9)
    with pytest.raises(BusError, match="integer nanoseconds"):
        robot.step(1.5)  # type: ignore[arg-type]


def test_bad_configuration_names_every_problem() -> None:
    with pytest.raises(ConfigError) as info:
        RobotConfig(torque_limit_nm=40.0, watchdog_timeout_ns=0, sample_memory=40000)
    text = str(info.value)
    assert "torque_limit_nm" in text and "watchdog_timeout_ns" in text and "sample_memory" in text


def test_reset_forgets_everything(pair) -> None:
    robot, host = pair
    s = sample(robot, host, T0 + 1)
    command(robot, host, T0 + 2, s)
    robot.receive(host.estop_frame(), T0 + 3)
    robot.reset(T0 + 10)
    assert robot.state is RobotState.IDLE and not robot.estop_latched and robot.counts.received == 0
    assert robot.watchdog_expiry_ns == T0 + 10 + TIMEOUT
    assert isinstance(CODEC.decode(robot.step(T0 + 10).frames[1]), Status)
    assert Estop(EstopAction.STOP).action is EstopAction.STOP
