"""The bridge's CAN front: saturation whatever is asked, feedback decoding, counters, echoes."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_bridge.frames import (
    CanFrame,
    CmdId,
    EncoderCount,
    FrameCodec,
    SampleTime,
    TorqueCmd,
)
from can_bridge.host import HostCanFront, HostConfig
from can_bridge.outcomes import FrameOutcome
from can_bridge.robot import RobotCanFront, RobotConfig
from controller.errors import BusError, ConfigError

T0 = 1_000_000_000
CODEC = FrameCodec()
ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30))


@settings(max_examples=500, deadline=None)
@given(ANY_FLOAT, ANY_FLOAT, st.floats(0.01, 32.767))
def test_torque_is_saturated_to_the_limit_whatever_the_controller_asks(tau_r, tau_l, limit) -> None:
    host = HostCanFront(HostConfig(torque_limit_nm=limit), T0)
    robot = RobotCanFront(RobotConfig(torque_limit_nm=limit, watchdog_timeout_ns=10**12), T0)
    frames = robot.sense(T0 + 1, 0, 0)
    meas = [host.receive(f, T0 + 1) for f in frames][-1].sample.sample_index
    tx = host.torque_frame(tau_r, tau_l, meas)
    decoded = CODEC.decode(tx.frame)
    lim_grid = math.floor(limit * 1000 + 1e-9) / 1000  # the largest 0.001 N·m step within the limit
    for asked, sent, wire, sat, nonfinite in zip((tau_r, tau_l), tx.values,
                                                 (decoded.torque_r_nm, decoded.torque_l_nm), tx.saturated, tx.non_finite):
        assert abs(sent) <= lim_grid + 1e-12 and sent == pytest.approx(wire, abs=1e-12)
        x = float(asked)
        assert nonfinite == (not math.isfinite(x))
        if math.isnan(x):
            assert sent == 0.0 and not sat
        elif math.isinf(x) or abs(x) > lim_grid + 0.0005:
            assert sat and sent == pytest.approx(math.copysign(lim_grid, x), abs=1e-12)
        else:  # within the limit: only quantised (and never rounded beyond the limit)
            assert abs(sent - max(-lim_grid, min(lim_grid, x))) <= 0.0005 + 1e-12
    # whatever was asked, the robot (same limit) accepts the frame
    rx = robot.receive(tx.frame, T0 + 2)
    assert rx.outcome is FrameOutcome.OK and rx.applied


def test_saturation_is_counted() -> None:
    host = HostCanFront(HostConfig(torque_limit_nm=2.0), T0)
    host.torque_frame(1.0, 1.0, 0)
    host.torque_frame(3.0, 1.0, 0)
    host.torque_frame(float("nan"), 1.0, 0)
    assert host.saturated_commands == 1 and host.non_finite_commands == 1 and host.frames_tx == 3
    with pytest.raises(BusError, match="must be a number"):
        host.torque_frame("x", 0.0, 0)  # type: ignore[arg-type]
    with pytest.raises(BusError, match="meas_counter"):
        host.torque_frame(0.0, 0.0, -1)


def test_command_counter_rolls_over_and_meas_counter_is_taken_mod_2_16() -> None:
    host = HostCanFront(HostConfig(), T0)
    counters = [host.torque_frame(0.0, 0.0, 70000).frame.data[1] & 0x0F for _ in range(20)]
    assert counters == [k % 16 for k in range(20)]
    assert CODEC.decode(host.torque_frame(0.0, 0.0, 65536 + 9).frame).meas_counter == 9


def test_ticks_are_unwrapped_across_the_24_bit_wrap_and_scaled_to_radians() -> None:
    robot = RobotCanFront(RobotConfig(watchdog_timeout_ns=10**15), T0)
    host = HostCanFront(HostConfig(ticks_per_rev=19150), T0)
    true_r, true_l = (1 << 23) - 8_000, -(1 << 23) + 4_000  # |ticks| < 2^23 at the first frame
    t = T0
    for _ in range(40):
        t += 5_000_000
        true_r += 7_919
        true_l -= 3_001
        sample = [host.receive(f, t + 10) for f in robot.sense(t, true_r, true_l)][-1].sample
        assert sample.ticks == (true_r, true_l)
        assert sample.q_rad == pytest.approx((true_r * 2 * math.pi / 19150, true_l * 2 * math.pi / 19150), abs=1e-12)
        assert sample.robot_time_ns == t // 1000 * 1000 and sample.t_rx_ns == t + 10
    assert true_r > (1 << 23) and true_l < -(1 << 23)  # the frames' 24-bit values really wrapped


def test_sample_counter_rules_repeat_gap_jump() -> None:
    host = HostCanFront(HostConfig(max_sample_gap=10), T0)

    def enc(c: int, ticks: int = 0) -> CanFrame:
        return CODEC.encode(EncoderCount(c, ticks, 0))

    assert host.receive(enc(65534), T0).sample.sample_index == 65534
    rx = host.receive(enc(65534), T0)
    assert rx.outcome is FrameOutcome.COUNTER_REPEAT and rx.sample is None
    s = host.receive(enc(1, 100), T0).sample  # wrap: 65534 -> 1 is a step of 3
    assert s.sample_index == 65537 and s.samples_lost == 2 and s.sample_counter == 1
    assert s.sample_index % 65536 == s.sample_counter
    rx = host.receive(enc(500, 5), T0)  # robot restarted elsewhere: a jump, dropped, re-synchronised
    assert rx.outcome is FrameOutcome.COUNTER_JUMP
    s = host.receive(enc(501, 9), T0).sample
    assert s.sample_counter == 501 and s.sample_index % 65536 == 501 and s.ticks == (9, 0)
    assert host.samples_lost == 2


def test_a_single_stray_or_reordered_encoder_frame_moves_neither_the_counter_nor_the_sample_index() -> None:
    """A counter jump re-synchronises only once the next frame follows the jumped one (a restarted robot):
    one frame with a far counter (a foreign sender, garbage, an old frame) used to re-synchronise at once,
    so the next in-order frame was dropped as a jump too and the index moved on by 2^16 (the controller
    then refused the sensors as seq_jump)."""
    host = HostCanFront(HostConfig(), T0)

    def enc(c: int, ticks: int) -> CanFrame:
        return CODEC.encode(EncoderCount(c, ticks, -ticks))

    for c in (10, 11, 12):
        assert host.receive(enc(c, 100 * c), T0).sample.sample_index == c
    for c in (40_000, 40_158):  # stray frames (two within max_sample_gap of each other: random data does that)
        assert host.receive(enc(c, -5_000_000), T0).outcome is FrameOutcome.COUNTER_JUMP
    s = host.receive(enc(13, 1300), T0).sample
    assert s is not None and s.sample_index == 13 and s.ticks == (1300, -1300) and s.samples_lost == 0
    s = host.receive(enc(15, 1500), T0).sample  # 14 overtaken by 15
    assert s.sample_index == 15 and s.samples_lost == 1
    assert host.receive(enc(14, 1400), T0).outcome is FrameOutcome.COUNTER_JUMP  # backwards: dropped
    s = host.receive(enc(16, 1600), T0).sample
    assert s.sample_index == 16 and s.ticks == (1600, -1600) and s.samples_lost == 0
    # a robot that really restarted: the jumped frame dropped, the next one re-synchronises (one frame lost)
    assert host.receive(enc(0, 7), T0).outcome is FrameOutcome.COUNTER_JUMP
    s = host.receive(enc(1, 9), T0).sample
    assert s is not None and s.sample_index == 65537 and s.ticks == (9, -9) and s.resynced
    assert host.receive(enc(2, 11), T0).sample.sample_index == 65538
    assert host.samples_lost == 1 and host.counts[FrameOutcome.COUNTER_JUMP] == 4


def test_robot_time_comes_from_the_sample_time_frame_of_the_same_counter() -> None:
    host = HostCanFront(HostConfig(), T0)
    host.receive(CODEC.encode(SampleTime(3, 777)), T0)
    assert host.receive(CODEC.encode(EncoderCount(3, 0, 0)), T0).sample.robot_time_ns == 777_000
    assert host.receive(CODEC.encode(EncoderCount(4, 0, 0)), T0).sample.robot_time_ns is None  # its SampleTime lost
    host.receive(CODEC.encode(SampleTime(9, 1)), T0)
    assert host.receive(CODEC.encode(EncoderCount(5, 0, 0)), T0).sample.robot_time_ns is None  # not the same sample
    assert host.samples_without_time == 2


def test_own_echoed_commands_are_ignored_and_foreign_commands_flagged() -> None:
    host = HostCanFront(HostConfig(), T0)
    sent = [host.torque_frame(1.0, 1.0, 0).frame, host.estop_frame(), host.clear_frame(0),
            host.velocity_frame(1.0, 1.0, 0).frame]
    for f in sent:
        assert host.receive(f, T0).outcome is FrameOutcome.OWN_ECHO
    other = CODEC.encode(TorqueCmd(2.0, 2.0, 0, 5))
    assert host.receive(other, T0).outcome is FrameOutcome.FOREIGN_TX
    assert host.counts.malformed == 1 and host.counts[FrameOutcome.OWN_ECHO] == 4


def test_malformed_feedback_is_counted_and_dropped() -> None:
    host = HostCanFront(HostConfig(), T0)
    good = CODEC.encode(EncoderCount(1, 2, 3))
    for frame in (CanFrame(good.arbitration_id, good.data[:5]), CanFrame(0x20 | 0x07, bytes(8)),
                  CanFrame(good.arbitration_id, good.data, is_fd=True)):
        rx = host.receive(frame, T0)
        assert rx.sample is None and rx.outcome is not FrameOutcome.OK
    assert host.counts.malformed == 3 and host.stats()["malformed"] == 3


def test_robot_lost_after_the_timeout_without_valid_frames() -> None:
    host = HostCanFront(HostConfig(robot_timeout_ns=100), T0)
    assert not host.robot_lost(T0 + 100) and host.robot_lost(T0 + 101)
    host.receive(CODEC.encode(EncoderCount(1, 0, 0)), T0 + 150)
    assert not host.robot_lost(T0 + 250) and host.robot_lost(T0 + 251)
    host.receive(CanFrame(CODEC.frame_id(CmdId.STATUS), b"\x00"), T0 + 300)  # a bad frame is no sign of life
    assert host.robot_lost(T0 + 300)


def test_host_config_refuses_limits_the_frame_cannot_carry() -> None:
    with pytest.raises(ConfigError, match="torque_limit_nm"):
        HostConfig(torque_limit_nm=80.0)  # the arm's 80 N·m does not fit ±32.767 N·m
