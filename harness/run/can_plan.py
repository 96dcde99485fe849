"""The CAN link of a run from ``--can`` / ``--no-emulator`` / ``--can-log``: checked before launch.

``--can`` values:

- ``auto`` (``tarc-hil run``'s default): ``can_bridge.bus.default_bus_name()`` — SocketCAN
  ``vcan0`` where the kernel has AF_CAN and vcan0, ``udp_multicast`` otherwise (one log line says
  which). A plant whose torque limit the frame set cannot carry (the arm's 80 N·m > ±32.767 N·m)
  runs direct instead, saying so;
- ``none``: plant and controller joined directly over Zenoh;
- ``socketcan:<channel>`` (``vcan0``, ``can0``): refused here when this kernel has no AF_CAN or no
  such interface;
- ``udp_multicast[:<group>][:<port>][?ttl=N]``: without an explicit port, the port is derived
  from the rig (43200 + crc32(rig) mod 2048) and moved up past any port a socket on this host
  already binds, so two concurrent runs never share a group/port (each python-can udp_multicast
  bus binds its port for every group: the port is what separates runs). The orchestrator holds
  its run's port from its start (``can_bridge.bus.hold_udp_port``): the nodes bind it only 1–3 s
  later, and a run of the same rig planned in between took the same port;
- ``virtual[:<channel>]``: python-can's in-process bus, for lockstep runs only (one process);
  default channel: the rig. A lockstep run may also use ``socketcan:<channel>`` (frames cross the
  kernel's bus; ``harness.nodes.can_io``), never udp_multicast.

``--no-emulator`` (a real robot on the bus: the plan has no plant node) needs an explicit bus.
Every problem is a ConfigError naming the value and the rule (exit code 2, nothing started).
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path

from can_bridge.bus import (
    DEFAULT_UDP_PORT,
    BusNameError,
    BusSpec,
    default_bus_name,
    parse_bus_name,
    socketcan_support,
    udp_port_in_use,
)
from can_bridge.frames import TORQUE_MAX_NM
from controller.errors import ConfigError
from harness.scenario import Scenario
from harness.wire.plan import PlanCan, RunPlan

UDP_PORT_BASE = 43200
UDP_PORT_SPAN = 2048
MIN_TIMEOUT_S = 0.5
"""The bridge's controller / robot timeouts: max(0.5 s, 5 x the plant watchdog) — longer than the
robot's own watchdog (which zeroes the torque first), like RosAria's 0.6 s command timeout."""


def udp_port_for(rig: str, in_use=udp_port_in_use) -> int:
    """The udp_multicast port of a rig: 43200 + crc32(rig) mod 2048, moved up past ports in use."""
    first = zlib.crc32(rig.encode()) % UDP_PORT_SPAN
    for k in range(UDP_PORT_SPAN):
        port = UDP_PORT_BASE + (first + k) % UDP_PORT_SPAN
        if not in_use(port):
            return port
    raise ConfigError("--can", "udp_multicast", f"every port of {UDP_PORT_BASE}..{UDP_PORT_BASE + UDP_PORT_SPAN - 1} "
                                                "is in use on this host: give one, udp_multicast:<port>")


def _explicit_port(name: str, spec: BusSpec) -> bool:
    return spec.port != DEFAULT_UDP_PORT or str(DEFAULT_UDP_PORT) in name


def resolve_can(scenario: Scenario, can: str, *, emulator: bool = True, log: str | Path | None = None,
                clear_estop: bool = False, in_process: bool = False, sample_time: str = "robot") -> PlanCan | None:
    """The run's CAN link (None: direct wiring); ConfigError naming the value and the rule."""
    sc = scenario.resolved()
    limit = sc.plant_config.torque_limit_nm
    note = ""
    if can == "none":
        if not emulator:
            raise ConfigError("--no-emulator", True, "needs a CAN bus to the real robot, e.g. --can socketcan:can0")
        _no_bus_options("not --can none", log, clear_estop, sample_time)
        return None
    if can == "auto":
        if not emulator:
            raise ConfigError("--no-emulator", True,
                              "needs an explicit bus to the real robot, e.g. --can socketcan:can0")
        if in_process:
            can = f"virtual:{sc.rig}"
        elif limit > TORQUE_MAX_NM:  # the frame set cannot carry this plant's torque: direct (``auto_note`` says why)
            _no_bus_options(f"--can auto runs the {sc.plant} direct (its {limit:g} N·m torque limit exceeds a "
                            f"TorqueCmd's ±{TORQUE_MAX_NM:g} N·m)", log, clear_estop, sample_time)
            return None
        else:
            can = default_bus_name()
            note = f"auto: {can}"
    try:
        spec = parse_bus_name(can)
    except BusNameError as exc:
        if exc.unknown_kind:  # which kinds this run takes
            kinds = ("virtual[:<channel>] or socketcan:<channel>" if in_process else
                     "socketcan:<channel>, udp_multicast[:<group>][:<port>][?ttl=N] or auto")
            raise ConfigError("--can", can, f"unknown bus: use {kinds}; or none (direct over Zenoh)") from None
        raise ConfigError("--can", can, exc.rule) from None
    if limit > TORQUE_MAX_NM:
        raise ConfigError("--can", can, f"the {sc.plant} torque limit {limit:g} N·m exceeds what a TorqueCmd frame "
                                        f"carries (±{TORQUE_MAX_NM:g} N·m): use --can none")
    if spec.interface == "virtual":
        if not in_process:
            raise ConfigError("--can", can, "virtual is python-can's in-process bus: only lockstep runs (every node "
                                            "in one process) can use it; use udp_multicast or socketcan:<channel>")
        if not can.startswith("virtual:"):
            spec = BusSpec("virtual", sc.rig)
    elif in_process and spec.interface != "socketcan":
        raise ConfigError("--can", can, "a lockstep run (one process, simulated time) needs --can virtual[:<channel>] "
                                        "or socketcan:<channel>")
    elif spec.interface == "socketcan":
        ok, reason = socketcan_support(spec.channel)
        if not ok:
            raise ConfigError("--can", can, f"SocketCAN is not usable here: {reason}")
    elif spec.interface == "udp_multicast" and not _explicit_port(can, spec):
        spec = BusSpec("udp_multicast", spec.channel, udp_port_for(sc.rig), spec.ttl)
        note = (note + "; " if note else "") + f"port {spec.port} derived from rig {sc.rig!r}"
    if sample_time not in ("robot", "receive"):
        raise ConfigError("--can-sample-time", sample_time, "must be robot (the robot's sampling clock, mapped) or "
                                                           "receive (the frame's receive time)")
    if log is not None:
        log = _check_log(log)
    watchdog_s = sc.transport.watchdog_s
    assert watchdog_s is not None
    timeout_ns = int(round(max(MIN_TIMEOUT_S, 5.0 * watchdog_s) * 1e9))
    return PlanCan(bus=spec.name, interface=spec.interface, channel=spec.channel, emulator=emulator,
                   log=None if log is None else str(Path(log).resolve()), controller_timeout_ns=timeout_ns,
                   robot_timeout_ns=timeout_ns, clear_estop=clear_estop, sample_time=sample_time,  # type: ignore[arg-type]
                   note=note)


def _no_bus_options(why: str, log: str | Path | None, clear_estop: bool, sample_time: str) -> None:
    """A run without a CAN link: the options that act on the bus are refused, not ignored (``why``: the
    reason the run has no bus)."""
    problems = []
    if log is not None:
        problems.append(ConfigError("--can-log", str(log), f"needs a CAN bus (it logs the bridge's frames); {why}"))
    if clear_estop:
        problems.append(ConfigError("--can-clear-estop", True, f"needs a CAN bus (it clears the robot's e-stop); {why}"))
    if sample_time != "robot":
        problems.append(ConfigError("--can-sample-time", sample_time,
                                    f"needs a CAN bus (it stamps the bridge's sensor messages); {why}"))
    if problems:
        raise ConfigError.collect(problems)


def _check_log(log: str | Path) -> Path:
    """The candump log path: a ``.log`` file (python-can picks the writer by suffix) whose directory
    exists or can be created and is writable."""
    path = Path(log)
    if path.suffix != ".log":
        raise ConfigError("--can-log", str(log), "must name a .log file (candump format; python-can picks the "
                                                 "format from the suffix)")
    if path.is_dir():
        raise ConfigError("--can-log", str(log), "names a directory; give a file, e.g. DIR/can.log")
    parent = path.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--can-log", str(log), f"its directory cannot be created ({exc.strerror})") from None
    if not os.access(parent, os.W_OK):
        raise ConfigError("--can-log", str(log), f"its directory {parent} is not writable by this user")
    return path


def auto_note(scenario: Scenario, can: str) -> str | None:
    """Why ``--can auto`` gave no CAN link (None when it did, or was not asked)."""
    sc = scenario.resolved()
    limit = sc.plant_config.torque_limit_nm
    if can == "auto" and limit > TORQUE_MAX_NM:
        return (f"CAN path off: the {sc.plant} torque limit {limit:g} N·m exceeds the TorqueCmd frame's "
                f"±{TORQUE_MAX_NM:g} N·m, so the plant and the controller are wired directly (--can none)")
    return None


def can_line(scenario: Scenario, can: str, plan: RunPlan) -> str:
    """One line for the run's log: which CAN path the run uses, and why."""
    c = plan.can
    if c is None:
        return auto_note(scenario, can) or "CAN path: none (--can none: plant and controller wired directly over Zenoh)"
    who = "the plant's CAN front (emulator)" if c.emulator else "a real robot (--no-emulator: no plant node)"
    extra = [x for x in (c.note, f"candump log {c.log}" if c.log else "") if x]
    return f"CAN path: bus {c.bus} between the bridge and {who}" + (f" ({'; '.join(extra)})" if extra else "")


def with_can_defaults(scenario: Scenario, can: str, *, in_process: bool = False) -> Scenario:
    """``scenario`` with the CAN path's own defaults of what it leaves automatic
    (``Scenario.with_can_path_defaults``), when ``can`` gives the run a CAN link (unchanged otherwise)."""
    if can == "none":
        return scenario
    if can == "auto" and not in_process and scenario.plant_config.torque_limit_nm > TORQUE_MAX_NM:
        return scenario  # runs direct (auto_note)
    return scenario.with_can_path_defaults()
