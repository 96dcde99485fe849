"""The CAN plan of a run: --can values, the udp_multicast port per rig, --no-emulator, --can-log."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from can_bridge.bus import open_bus, socketcan_support
from controller.errors import ConfigError
from harness.run.can_plan import UDP_PORT_BASE, UDP_PORT_SPAN, auto_note, can_line, resolve_can, udp_port_for
from harness.run.plan import build_plan
from harness.scenario import Scenario
from tests.conftest import unique_rig


def sc(**kw) -> Scenario:
    return Scenario(rig=kw.pop("rig", unique_rig("p")), **kw)


def test_the_udp_port_is_the_rigs_and_skips_ports_in_use() -> None:
    a, b = udp_port_for("rigA", lambda p: False), udp_port_for("rigB", lambda p: False)
    assert UDP_PORT_BASE <= a < UDP_PORT_BASE + UDP_PORT_SPAN and a != b and udp_port_for("rigA", lambda p: False) == a
    assert udp_port_for("rigA", lambda p: p == a) == a + 1 or a == UDP_PORT_BASE + UDP_PORT_SPAN - 1
    with pytest.raises(ConfigError, match="every port"):
        udp_port_for("rigA", lambda p: True)


def test_a_concurrent_run_holding_the_derived_port_pushes_the_next_run_up() -> None:
    rig = unique_rig("p")
    first = resolve_can(sc(rig=rig), "udp_multicast")
    assert first is not None
    port = int(first.bus.rsplit(":", 1)[1])
    bus = open_bus(first.bus)  # the first run's nodes have their buses open
    try:
        second = resolve_can(sc(rig=rig), "udp_multicast")
        assert second is not None and int(second.bus.rsplit(":", 1)[1]) != port
        assert "derived from rig" in second.note
    finally:
        bus.shutdown()


def test_an_explicit_port_is_kept_and_names_parse_to_canonical_buses(tmp_path: Path) -> None:
    link = resolve_can(sc(), "udp_multicast:239.1.2.3:45123", log=tmp_path / "c.log")
    assert link is not None and link.bus == "udp_multicast:239.1.2.3:45123" and link.interface == "udp_multicast"
    assert link.log == str((tmp_path / "c.log").resolve()) and link.emulator and link.node_id == 1
    assert link.controller_timeout_ns == 500_000_000  # max(0.5 s, 5 x the 0.1 s watchdog)
    slow = resolve_can(sc(h_s=0.05), "udp_multicast:45124")
    assert slow is not None and slow.controller_timeout_ns == int(5 * 5 * 0.05 * 1e9)  # watchdog 5h = 0.25 s


@pytest.mark.parametrize("can, kw, words", [
    ("vcan0", {}, ["--can", "'vcan0'", "unknown bus: use socketcan:<channel>, udp_multicast", "or auto; or none"]),
    ("vcan0", {"in_process": True}, ["unknown bus: use virtual[:<channel>] or socketcan:<channel>; or none"]),
    ("udp_multicast:70000", {}, ["port '70000' must be an integer in 1..65535"]),
    ("virtual", {}, ["--can", "lockstep"]),
    ("udp_multicast", {"in_process": True}, ["lockstep", "virtual"]),
    ("none", {"emulator": False}, ["--no-emulator", "socketcan:can0"]),
    ("auto", {"emulator": False}, ["--no-emulator", "explicit"]),
    ("none", {"log": "x.log"}, ["--can-log", "none"]),
    # the options acting on the bus are refused without one, not ignored
    ("none", {"clear_estop": True}, ["--can-clear-estop=True", "needs a CAN bus", "not --can none"]),
    ("none", {"sample_time": "receive"}, ["--can-sample-time='receive'", "needs a CAN bus", "not --can none"]),
    ("udp_multicast:45125", {"log": "frames.csv"}, ["--can-log", ".log"]),
])
def test_what_does_not_fit_is_a_config_error_naming_the_value(can: str, kw: dict, words: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        resolve_can(sc(), can, **kw)
    for w in words:
        assert w in str(info.value)


def test_socketcan_is_refused_where_the_kernel_has_none() -> None:
    ok, reason = socketcan_support("can0")
    if ok:
        pytest.skip("this kernel has can0")
    with pytest.raises(ConfigError, match="SocketCAN is not usable here"):
        resolve_can(sc(), "socketcan:can0")


def test_an_unwritable_log_directory_is_refused(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("")
    with pytest.raises(ConfigError, match="cannot be created"):
        resolve_can(sc(), "udp_multicast:45126", log=tmp_path / "f" / "can.log")
    (tmp_path / "d.log").mkdir()
    with pytest.raises(ConfigError, match="names a directory"):
        resolve_can(sc(), "udp_multicast:45126", log=tmp_path / "d.log")


def test_the_arm_does_not_fit_the_frame_set() -> None:
    arm = sc(plant="arm2")
    assert resolve_can(arm, "auto") is None and "80 N·m" in (auto_note(arm, "auto") or "")
    with pytest.raises(ConfigError, match="32.767"):
        resolve_can(arm, "udp_multicast:45127")
    plan = build_plan(arm, "auto")
    assert plan.can is None and [n.name for n in plan.nodes] == ["plant", "controller"]
    assert "CAN path off" in can_line(arm, "auto", plan)
    with pytest.raises(ConfigError) as info:  # run direct: the options acting on the bus are refused, all named
        resolve_can(arm, "auto", log="x.log", clear_estop=True, sample_time="receive")
    assert [p[0] for p in info.value.problems] == ["--can-log", "--can-clear-estop", "--can-sample-time"]
    assert "--can auto runs the arm2 direct" in str(info.value)


def test_plans_rekey_the_loop_through_the_bridge() -> None:
    s = sc()
    plan = build_plan(s, "udp_multicast:45128")
    assert [n.name for n in plan.nodes] == ["plant", "bridge", "controller"]
    assert plan.publisher_of("sensors/wheels") == "bridge" and plan.consumer_of("cmd/wheel_torque") == "bridge"
    assert plan.publisher_of("plant/truth") == "plant" and plan.publisher_of("can/frames") == "bridge"
    assert plan.consumer_of("can/frames") == "orchestrator"
    with pytest.raises(KeyError):
        plan.published_by("plant", "sensors/wheels")
    real = build_plan(s, "udp_multicast:45128", emulator=False)
    assert [n.name for n in real.nodes] == ["bridge", "controller"] and real.publisher_of("plant/truth") is None
    assert "a real robot" in real.describe() and "bridge e-stops after 0.5 s" in real.describe()
    assert build_plan(s, "none").can is None
    ext = build_plan(s, "udp_multicast:45128", external=["bridge"])
    assert [n.spawned for n in ext.nodes] == [True, False, True]


def test_auto_uses_the_kernels_bus_or_udp_multicast(caplog) -> None:  # type: ignore[no-untyped-def]
    link = resolve_can(sc(), "auto")
    assert link is not None
    ok, _ = socketcan_support("vcan0")
    assert link.interface == ("socketcan" if ok else "udp_multicast") and link.note.startswith("auto:")
    lockstep = resolve_can(sc(rig="lk1"), "auto", in_process=True)
    assert lockstep is not None and lockstep.bus == "virtual:lk1"
    assert resolve_can(sc(rig="lk2"), "virtual", in_process=True).bus == "virtual:lk2"  # type: ignore[union-attr]


def test_the_probe_is_a_real_bind() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("", 0))
        taken = s.getsockname()[1]
        from can_bridge.bus import udp_port_in_use

        assert udp_port_in_use(taken)


def test_over_can_the_automatic_controller_phase_leaves_room_for_the_bus_hop() -> None:
    from harness.run.can_plan import with_can_defaults
    from harness.scenario.model import CAN_CONTROLLER_PHASE_S

    def phase(s: Scenario, can: str) -> float:
        v = with_can_defaults(s, can).resolved().transport.controller_phase_s
        assert v is not None
        return v

    assert phase(sc(), "auto") == min(CAN_CONTROLLER_PHASE_S, 0.01 / 4) == 0.0025
    assert phase(sc(h_s=0.02), "udp_multicast:45129") == CAN_CONTROLLER_PHASE_S
    assert phase(sc(h_s=0.004), "auto") == 0.001  # h/4 caps it, as in a direct run
    assert phase(sc(), "none") == 0.001  # a direct run keeps min(1 ms, h/4)
    assert phase(sc(plant="arm2"), "auto") == 0.001  # auto runs the arm direct

    assert phase(sc(transport={"controller_phase_s": 0.0}), "auto") == 0.0  # a value the scenario sets stays


def test_over_can_the_controller_samples_on_each_measurement_unless_told() -> None:
    from harness.run.can_plan import with_can_defaults

    def sampling(s: Scenario, can: str) -> str:
        return with_can_defaults(s, can).resolved().transport.sampling

    assert sc().transport.sampling is None and sc().resolved().transport.sampling == "timer"
    assert sampling(sc(), "auto") == sampling(sc(), "udp_multicast:45129") == "on_sensor"
    assert sampling(sc(), "none") == "timer" and sampling(sc(plant="arm2"), "auto") == "timer"
    told = sc().with_overrides({"transport.sampling": "timer"})
    assert sampling(told, "auto") == "timer"
    # the phase still gets its CAN default beside an explicit sampling mode, and the reverse
    assert with_can_defaults(told, "auto").resolved().transport.controller_phase_s == 0.0025
    phased = sc().with_overrides({"transport.controller_phase_s": 0.002})
    assert with_can_defaults(phased, "auto").resolved().transport.sampling == "on_sensor"


def test_a_node_started_from_a_can_plan_resolves_the_scenario_as_the_orchestrator_does() -> None:
    """An external node (``tarc-hil node ROLE --plan plan.json --scenario original.toml``) gets the CAN
    path's defaults from the plan's CAN link, as the orchestrator's own nodes get them from their run."""
    from harness.nodes.runner import node_scenario
    from harness.run.can_plan import with_can_defaults

    s = sc()
    over_can = build_plan(s, "udp_multicast:45129")
    direct = build_plan(s, "none")
    assert over_can.can is not None and direct.can is None
    assert node_scenario(s, over_can) == with_can_defaults(s, "udp_multicast:45129").resolved()
    assert node_scenario(s, over_can).transport.sampling == "on_sensor"
    assert node_scenario(s, direct) == s.resolved() and node_scenario(s, direct).transport.sampling == "timer"
    told = s.with_overrides({"transport.sampling": "timer", "transport.controller_phase_s": 0.002})
    assert node_scenario(told, over_can).transport.sampling == "timer"  # what the scenario sets stays
    assert node_scenario(told, over_can).transport.controller_phase_s == 0.002
