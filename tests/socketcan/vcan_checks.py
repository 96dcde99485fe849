"""Host and robot CAN fronts over a real SocketCAN bus (``python -m tests.socketcan.vcan_checks [BUS]``).

Runs where the bus exists — natively on a kernel with ``vcan0``, or inside the qemu guest of
``tests/socketcan/vcan_guest.py`` — and prints one JSON object with what happened, which the
``socketcan`` tests assert on. Three python-can buses on the same interface: the robot's, the
host's, and a rogue sender of malformed frames. Time is the real monotonic clock, but nothing
here is judged on timing (the guest is emulated and slow): every wait is "until the condition,
or a generous deadline", and the deadline only turns into a failed check.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from typing import Any

import can

from can_bridge.bus import open_bus, recv_frame, send_frame
from can_bridge.frames import CanFrame, CmdId, RobotState
from can_bridge.host import HostCanFront, HostConfig, HostRx
from can_bridge.outcomes import FrameOutcome
from can_bridge.robot import RobotCanFront, RobotConfig

WATCHDOG_NS = 3_000_000_000
"""Long against the emulated guest's slowness (Python runs ~17x slower under TCG, and the guest stalls
on a loaded host: a clean-clone CI run with 1 s saw one of part 1's 30 commands not applied): part 1
must not trip it; part 2 checks the trip by its count's increase, whatever part 1 did."""
STATUS_NS = 50_000_000
DEADLINE_S = 30.0


class Rig:
    """Robot and host fronts, each on its own python-can bus on the same interface."""

    def __init__(self, bus_name: str) -> None:
        now = time.monotonic_ns()
        self.robot = RobotCanFront(RobotConfig(watchdog_timeout_ns=WATCHDOG_NS, status_period_ns=STATUS_NS,
                                               heartbeat_period_ns=STATUS_NS), now)
        self.host = HostCanFront(HostConfig(torque_limit_nm=6.0), now)
        self.robot_bus = open_bus(bus_name)
        self.host_bus = open_bus(bus_name)
        self.rogue_bus = open_bus(bus_name)
        self.host_seen: list[HostRx] = []

    def close(self) -> None:
        for bus in (self.robot_bus, self.host_bus, self.rogue_bus):
            bus.shutdown()
            bus.shutdown()  # twice is fine

    # robot side: receive everything pending, sense, step, send what is due
    def robot_cycle(self, ticks: int) -> list[Any]:
        outcomes = []
        while (f := recv_frame(self.robot_bus, 0.0)) is not None:
            outcomes.append(self.robot.receive(f, time.monotonic_ns()))
        now = time.monotonic_ns()
        for f in self.robot.sense(now, ticks, -ticks):
            send_frame(self.robot_bus, f)
        for f in self.robot.step(time.monotonic_ns()).frames:
            send_frame(self.robot_bus, f)
        return outcomes

    # host side: receive until an encoder sample arrives (or the timeout)
    def host_until(self, want: Callable[[HostRx], bool], timeout_s: float = 5.0) -> HostRx | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            f = recv_frame(self.host_bus, 0.02)
            if f is None:
                continue
            rx = self.host.receive(f, time.monotonic_ns())
            self.host_seen.append(rx)
            if want(rx):
                return rx
        return None

    def robot_receive_one(self, timeout_s: float = 5.0):
        f = recv_frame(self.robot_bus, timeout_s)
        return None if f is None else self.robot.receive(f, time.monotonic_ns())


def _wait_for(bus: can.BusABC, frame: CanFrame, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if recv_frame(bus, 0.05) == frame:
            return True
    return False


def run(bus_name: str) -> dict[str, Any]:
    out: dict[str, Any] = {"bus": bus_name}
    rig = Rig(bus_name)
    robot, host = rig.robot, rig.host
    try:
        # 1. frames both ways: 30 samples up, 30 saturated torque commands down
        applied = 0
        torques = set()
        refused: list[str] = []  # why a command was not applied (the test prints it)
        for k in range(30):
            rig.robot_cycle(ticks=1000 * k)
            rx = rig.host_until(lambda r: r.sample is not None)
            if rx is None or rx.sample is None:
                break
            tx = host.torque_frame(50.0, -1.25, rx.sample.sample_index)  # 50 N·m asked: the host saturates to 6
            send_frame(rig.host_bus, tx.frame)
            got = rig.robot_receive_one()
            if got is not None and got.applied:
                applied += 1
                torques.add(robot.torque_nm(time.monotonic_ns()))
            else:
                refused.append("no frame in 5 s" if got is None else f"{got.outcome}: {got.detail}")
        last = [r.sample for r in rig.host_seen if r.sample is not None][-1]
        out["both_ways"] = {"samples": sum(r.sample is not None for r in rig.host_seen), "applied": applied,
                            "refused": refused,
                            "torques": sorted(torques), "last_ticks": list(last.ticks) if last else None,
                            "robot_time_present": last.robot_time_ns is not None if last else False,
                            "state": robot.state.name}

        # 2. watchdog: the commands stop; the robot keeps sensing until the data-age watchdog trips
        #    and the host has received a Status frame showing it
        deadline = time.monotonic() + DEADLINE_S
        status = None
        trips_before = robot.watchdog_trips
        while status is None and time.monotonic() < deadline:
            rig.robot_cycle(ticks=0)
            status = rig.host_until(lambda r: r.status is not None and r.status.fault_watchdog, 0.1)
        out["watchdog"] = {"state": robot.state.name, "torque_nm": list(robot.torque_nm(time.monotonic_ns())),
                           "trips": robot.watchdog_trips - trips_before,
                           "status_fault_watchdog": bool(status and status.status and status.status.fault_watchdog),
                           "status_motors_enabled": bool(status and status.status and status.status.motors_enabled)}

        # 3. recovery: a command answering a fresh sample
        recoveries_before = robot.watchdog_recoveries
        rig.robot_cycle(ticks=1)
        rx = rig.host_until(lambda r: r.sample is not None)
        send_frame(rig.host_bus, host.torque_frame(1.0, 1.0, rx.sample.sample_index).frame)
        got = rig.robot_receive_one()
        out["recovery"] = {"applied": bool(got and got.applied), "state": robot.state.name,
                           "recoveries": robot.watchdog_recoveries - recoveries_before}

        # 4. e-stop: STOP latches; commands refused; status and heartbeat show it; CLEAR with fresh data
        send_frame(rig.host_bus, host.estop_frame())
        got = rig.robot_receive_one()
        latched = bool(got and got.estop_latched)
        rig.robot_cycle(ticks=2)
        rx = rig.host_until(lambda r: r.sample is not None)
        send_frame(rig.host_bus, host.torque_frame(1.0, 1.0, rx.sample.sample_index).frame)
        refused = rig.robot_receive_one()
        deadline = time.monotonic() + DEADLINE_S
        st = hb = None
        while (st is None or hb is None) and time.monotonic() < deadline:
            rig.robot_cycle(ticks=3)
            r = rig.host_until(lambda r: (r.status is not None and r.status.fault_estop)
                               or (r.heartbeat is not None and r.heartbeat.state is RobotState.ESTOP), 0.2)
            if r is not None and r.status is not None:
                st = r.status
            if r is not None and r.heartbeat is not None:
                hb = r.heartbeat
        torque_latched = list(robot.torque_nm(time.monotonic_ns()))
        rig.robot_cycle(ticks=4)
        rx = rig.host_until(lambda r: r.sample is not None)
        send_frame(rig.host_bus, host.clear_frame(rx.sample.sample_index))
        cleared = rig.robot_receive_one()
        rig.robot_cycle(ticks=5)
        rx = rig.host_until(lambda r: r.sample is not None)
        send_frame(rig.host_bus, host.torque_frame(-2.0, 2.0, rx.sample.sample_index).frame)
        after = rig.robot_receive_one()
        out["estop"] = {"latched": latched, "torque_nm_latched": torque_latched,
                        "command_while_latched": refused.outcome.value if refused else None,
                        "status_fault_estop": bool(st and st.fault_estop), "heartbeat_state": hb.state.name if hb else None,
                        "cleared": bool(cleared and cleared.estop_cleared),
                        "applied_after_clear": bool(after and after.applied),
                        "torque_nm_after": list(robot.torque_nm(time.monotonic_ns()))}

        # 5. malformed frames from a rogue sender on the same bus: counted, ignored, never raising
        good = host.torque_frame(1.0, 1.0, rx.sample.sample_index).frame  # built, never sent by the host
        rogue = [CanFrame(good.arbitration_id, bytes([good.data[0] ^ 0x04]) + good.data[1:]),  # bad CRC
                 CanFrame(good.arbitration_id, good.data[:5]),                                # bad DLC
                 CanFrame(0x20 | 0x07, bytes(8)),                                             # unknown id
                 CanFrame(0x1FFFFFFF, bytes(8), is_extended_id=True)]                         # extended
        before = robot.counts.as_dict()
        for f in rogue:
            send_frame(rig.rogue_bus, f)
        outcomes = []
        for _ in rogue:
            r = rig.robot_receive_one()
            outcomes.append(r.outcome.value if r else None)
        after_counts = robot.counts.as_dict()
        out["malformed"] = {"outcomes": outcomes, "state": robot.state.name,
                            "malformed_delta": after_counts["malformed"] - before["malformed"]}

        # 6. echo semantics on SocketCAN: a socket does not get its own frames back, other sockets do
        for bus in (rig.host_bus, rig.rogue_bus):
            while recv_frame(bus, 0.0) is not None:
                pass
        probe = CanFrame(0x7F0, b"echo")
        send_frame(rig.host_bus, probe)
        other = _wait_for(rig.rogue_bus, probe, 5.0)
        own = _wait_for(rig.host_bus, probe, 0.5)
        out["echo"] = {"sender_got_own": own, "other_socket_got_it": other,
                       "robot_own_echo": robot.counts[FrameOutcome.OWN_ECHO],
                       "host_own_echo": host.counts[FrameOutcome.OWN_ECHO]}
        out["robot_stats"] = robot.stats()
        out["host_stats"] = host.stats()
        out["python_can"] = can.__version__
        out["cmd_ids"] = {c.name: int(c) for c in CmdId}
    finally:
        rig.close()
    return out


def main(argv: list[str]) -> int:
    bus = argv[0] if argv else "socketcan:vcan0"
    result = run(bus)
    print("VCAN-CHECKS " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
