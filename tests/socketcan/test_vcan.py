"""Host and robot CAN fronts over a real SocketCAN ``vcan0`` (natively or in the qemu guest).

Functional checks only: the guest is emulated (TCG), so nothing here is about timing.
"""

from __future__ import annotations

import pytest

pytestmark = [pytest.mark.socketcan, pytest.mark.slow, pytest.mark.timeout(900)]


def test_frames_cross_vcan0_both_ways_and_the_host_saturates(vcan_results) -> None:
    r = vcan_results["both_ways"]
    assert r["samples"] == 30 and r["applied"] == 30, r.get("refused")
    assert r["torques"] == [[6.0, -1.25]]  # 50 N·m asked, 6 N·m applied
    assert r["last_ticks"] == [29000, -29000] and r["robot_time_present"]
    assert vcan_results["host_stats"]["saturated_commands"] == 30


def test_no_command_means_zero_torque_and_the_watchdog_fault_bit_on_the_bus(vcan_results) -> None:
    r = vcan_results["watchdog"]
    assert r["state"] == "WATCHDOG" and r["torque_nm"] == [0.0, 0.0] and r["trips"] == 1
    assert r["status_fault_watchdog"] and not r["status_motors_enabled"]
    assert vcan_results["recovery"] == {"applied": True, "state": "ACTIVE", "recoveries": 1}


def test_estop_over_vcan0_latches_refuses_commands_and_clears_with_fresh_data(vcan_results) -> None:
    r = vcan_results["estop"]
    assert r["latched"] and r["torque_nm_latched"] == [0.0, 0.0]
    assert r["command_while_latched"] == "estop_latched"
    assert r["status_fault_estop"] and r["heartbeat_state"] == "ESTOP"
    assert r["cleared"] and r["applied_after_clear"] and r["torque_nm_after"] == [-2.0, 2.0]


def test_malformed_frames_from_another_sender_are_counted_and_ignored(vcan_results) -> None:
    r = vcan_results["malformed"]
    assert r["outcomes"] == ["bad_crc", "bad_dlc", "unknown_id", "unsupported_frame"]
    assert r["malformed_delta"] == 4 and r["state"] == "ACTIVE"
    assert vcan_results["host_stats"]["malformed"] == 0


def test_socketcan_does_not_echo_to_the_sender_but_other_sockets_hear_it(vcan_results) -> None:
    r = vcan_results["echo"]
    assert not r["sender_got_own"] and r["other_socket_got_it"]
    assert r["robot_own_echo"] == 0 and r["host_own_echo"] == 0
