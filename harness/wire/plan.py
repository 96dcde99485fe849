"""The wiring of a run: which nodes it has and the key of every port (who publishes, who consumes).

Pure data, built by ``harness.run.plan.build_plan`` (which checks it before launch), written to
DIR/plan.json for the nodes, published in the ``run_info`` event, and read by the evaluation's
message accounting — so a bridge or a link in the loop is accounted where it really sits.
The orchestrator's collector receives every key of the rig besides the consumers named here.
"""

from __future__ import annotations

from collections.abc import Sequence

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from harness.wire.enums import Role
from harness.wire.topics import (
    LINK_IMPAIRABLE,
    LINK_STATS,
    LINK_TIMES,
    key,
    link_raw_stream,
)

_FROZEN = ConfigDict(frozen=True, extra="forbid")

COLLECTOR = "orchestrator"
"""The consumer of every stream no node consumes: the orchestrator's collector (or the recorder)."""


class PlanNode(BaseModel):
    """A process of the run. spawned: started by the orchestrator (False: --external, elsewhere)."""

    model_config = _FROZEN
    name: str
    role: Role
    spawned: bool = True


class PlanPort(BaseModel):
    """One stream of the run: its key, the node publishing it, the nodes consuming it.

    port: the name the publishing node uses for it (``sensors``, ``cmd``, ``truth``, …);
    stream: relative to hil/<rig>/ (what the evaluation sees); topic: the registry name
    (``harness.wire.topics``), equal to the stream unless a link re-keys it.
    """

    model_config = _FROZEN
    stream: str
    topic: str
    publisher: str
    consumers: list[str] = Field(default_factory=list)


class PlanCan(BaseModel):
    """The CAN link of a run (``--can``): the bus every CAN node opens and the bridge's rules.

    bus: the canonical bus name (``can_bridge.bus``: ``socketcan:vcan0``,
    ``udp_multicast:<group>:<port>``, ``virtual:<channel>`` in lockstep); interface/channel: its
    parts. emulator: the plant node speaks CAN for cmd/sensors (False: ``--no-emulator``, a real
    robot on the bus and no plant node). log: the candump log the bridge writes (None: none).
    controller_timeout_ns: the bridge e-stops the robot when no command came for this long (or the
    controller's liveliness token vanished); robot_timeout_ns: the robot is counted lost after this
    long without a valid frame from it. clear_estop: the bridge clears a robot e-stop latched
    before the run (real robots; the emulator starts unlatched). sample_time: the sensors'
    ``t_sample_ns`` — ``robot``: the robot's sampling clock (SampleTime) mapped onto the bridge's
    (``can_bridge.host.RobotClock``), ``receive``: the frame's receive time. note: why this bus was
    chosen.
    """

    model_config = _FROZEN
    bus: str
    interface: str
    channel: str
    node_id: int = Field(1, ge=0, le=63)
    emulator: bool = True
    log: str | None = None
    controller_timeout_ns: int = Field(gt=0)
    robot_timeout_ns: int = Field(gt=0)
    clear_estop: bool = False
    sample_time: Literal["robot", "receive"] = "robot"
    note: str = ""


class PlanLinkHop(BaseModel):
    """One impaired direction of one link: the link node takes ``raw_stream`` and forwards to ``out_stream``.

    link: the scenario link's name; direction: ``sensors`` or ``commands``; topic: the impaired
    topic; node: the plan node that runs the link (``link``). Several links on one direction
    chain in scenario order: the first link's out_stream is the second one's raw_stream's input.
    """

    model_config = _FROZEN
    link: str
    direction: str
    topic: str
    raw_stream: str
    out_stream: str
    node: str = str(Role.LINK)


class RunPlan(BaseModel):
    """Nodes and ports of one run (see the module docstring); ``links``: the impaired hops, in order;
    ``can``: the CAN link (None: direct)."""

    model_config = _FROZEN
    rig: str
    nodes: list[PlanNode]
    ports: list[PlanPort]
    links: list[PlanLinkHop] = Field(default_factory=list)
    can: PlanCan | None = None

    def node(self, name: str) -> PlanNode | None:
        return next((n for n in self.nodes if n.name == name), None)

    def recorders(self) -> list[str]:
        """The names of the plan's recorder nodes (each records every stream of the run)."""
        return [n.name for n in self.nodes if n.role == Role.RECORDER]

    def key(self, stream: str) -> str:
        return key(self.rig, stream)

    def published_by(self, node: str, topic: str) -> str:
        """The stream ``node`` publishes ``topic`` on (KeyError naming both if it does not)."""
        for p in self.ports:
            if p.publisher == node and p.topic == topic:
                return p.stream
        raise KeyError(f"node {node} publishes no {topic} in this plan")

    def consumed_by(self, node: str, topic: str) -> str:
        """The stream ``node`` consumes ``topic`` from (KeyError naming both if it does not)."""
        for p in self.ports:
            if node in p.consumers and p.topic == topic:
                return p.stream
        raise KeyError(f"node {node} consumes no {topic} in this plan")

    def publisher_of(self, stream: str) -> str | None:
        p = next((p for p in self.ports if p.stream == stream), None)
        return p.publisher if p is not None else None

    def consumer_of(self, stream: str) -> str:
        """The node whose NodeStats count the stream's receipts; the collector when no node consumes it."""
        p = next((p for p in self.ports if p.stream == stream), None)
        return p.consumers[0] if p is not None and p.consumers else COLLECTOR

    def origin_of(self, stream: str) -> str | None:
        """The node that produced what ``stream`` carries: its publisher, followed upstream through links."""
        pub = self.publisher_of(stream)
        seen: set[str] = set()
        while True:
            hop = next((h for h in self.links if h.out_stream == stream and h.node == pub), None)
            if hop is None or stream in seen:
                return pub
            seen.add(stream)
            stream = hop.raw_stream
            pub = self.publisher_of(stream)

    def describe(self) -> str:
        """Printable table of the plan (``tarc-hil run --plan``)."""
        width = max((len(p.stream) for p in self.ports), default=6)
        lines = [f"rig {self.rig}: nodes " + ", ".join(
            f"{n.name}" + ("" if n.spawned else " (external)") for n in self.nodes)]
        for p in self.ports:
            cons = ", ".join(p.consumers) if p.consumers else COLLECTOR
            lines.append(f"  {self.key(p.stream):<{width + len(self.rig) + 5}}  {p.publisher:>10} -> {cons}")
        if self.can is not None:
            c = self.can
            lines.append(f"  CAN bus {c.bus} (node_id {c.node_id}): "
                         + ("plant (emulator CAN front)" if c.emulator else "a real robot (no emulator)")
                         + f" <-> bridge; bridge e-stops after {c.controller_timeout_ns / 1e9:g} s without a command"
                         + (f"; candump log {c.log}" if c.log else "") + (f" ({c.note})" if c.note else ""))
        for h in self.links:
            lines.append(f"  link {h.link} ({h.direction}): {self.key(h.raw_stream)} -> [{h.node}] -> {self.key(h.out_stream)}")
        lines.append(f"  and {self.key('events')}: every node and the orchestrator -> every node, {COLLECTOR}; "
                     f"{self.key('stats')}/<node>: each node -> {COLLECTOR}")
        if any(n.role == Role.RECORDER for n in self.nodes):
            lines.append(f"  recorder: records every key of {self.key('**')}")
        return "\n".join(lines)


def standard_plan(rig: str, external: tuple[str, ...] | list[str] = (), record: bool = False) -> RunPlan:
    """The plan of a direct run (``--can none``): plant and controller joined over Zenoh.

    sensors/wheels: plant -> controller; cmd/wheel_torque: controller -> plant; plant/truth,
    plant/applied, controller/telemetry: to the collector. ``external``: node names not spawned.
    ``record``: add the recorder node (no port of its own: it subscribes to hil/<rig>/**).
    """
    roles = (Role.PLANT, Role.CONTROLLER, Role.RECORDER) if record else (Role.PLANT, Role.CONTROLLER)
    nodes = [PlanNode(name=str(r), role=r, spawned=str(r) not in external) for r in roles]
    ports = [
        PlanPort(stream="sensors/wheels", topic="sensors/wheels", publisher=Role.PLANT, consumers=[Role.CONTROLLER]),
        PlanPort(stream="cmd/wheel_torque", topic="cmd/wheel_torque", publisher=Role.CONTROLLER, consumers=[Role.PLANT]),
        PlanPort(stream="plant/truth", topic="plant/truth", publisher=Role.PLANT),
        PlanPort(stream="plant/applied", topic="plant/applied", publisher=Role.PLANT),
        PlanPort(stream="controller/telemetry", topic="controller/telemetry", publisher=Role.CONTROLLER),
    ]
    return RunPlan(rig=rig, nodes=nodes, ports=ports)


def can_plan(rig: str, can: PlanCan, external: tuple[str, ...] | list[str] = (), record: bool = False) -> RunPlan:
    """The plan of a run over CAN: the controller talks to the bridge over Zenoh, the bridge to the
    robot (the plant's CAN front, or a real robot when ``can.emulator`` is False) over the bus.

    sensors/wheels: bridge -> controller; cmd/wheel_torque: controller -> bridge; can/frames
    (every frame the bridge sent or received), can/status/<node> (bridge; plant), plant/truth,
    plant/applied (emulator only), controller/telemetry: to the collector. The plant has no
    sensors/cmd port: it speaks CAN. ``record``: add the recorder node (as ``standard_plan``).
    """
    roles = ([Role.PLANT] if can.emulator else []) + [Role.BRIDGE, Role.CONTROLLER] + ([Role.RECORDER] if record else [])
    nodes = [PlanNode(name=str(r), role=r, spawned=str(r) not in external) for r in roles]
    ports = [
        PlanPort(stream="sensors/wheels", topic="sensors/wheels", publisher=Role.BRIDGE, consumers=[Role.CONTROLLER]),
        PlanPort(stream="cmd/wheel_torque", topic="cmd/wheel_torque", publisher=Role.CONTROLLER,
                 consumers=[Role.BRIDGE]),
        PlanPort(stream="can/frames", topic="can/frames", publisher=Role.BRIDGE),
        PlanPort(stream="can/status/bridge", topic="can/status/*", publisher=Role.BRIDGE),
    ]
    if can.emulator:
        ports += [PlanPort(stream="can/status/plant", topic="can/status/*", publisher=Role.PLANT),
                  PlanPort(stream="plant/truth", topic="plant/truth", publisher=Role.PLANT),
                  PlanPort(stream="plant/applied", topic="plant/applied", publisher=Role.PLANT)]
    ports.append(PlanPort(stream="controller/telemetry", topic="controller/telemetry", publisher=Role.CONTROLLER))
    return RunPlan(rig=rig, nodes=nodes, ports=ports, can=can)


def with_links(plan: RunPlan, links: Sequence[tuple[str, Sequence[str]]], external: Sequence[str] = ()) -> RunPlan:
    """``plan`` with links inserted: each (name, directions) in order re-keys the port it impairs.

    For direction ``sensors`` (``commands``) the port carrying sensors/wheels (cmd/wheel_torque) to
    its consumers is split: the producer now publishes on ``link/<name>/raw/<topic>``, consumed by
    the link node, which publishes ``<topic>`` to the former consumers — so the accounting counts
    each hop where it is, and the consumers keep their keys. A second link on the same direction
    chains after the first. One node ``link`` runs every link (added once, spawned unless in
    ``external``); each link also publishes ``link/<name>/times`` and ``link/<name>/stats``. A
    direction whose topic the plan does not carry is a ValueError naming it.
    """
    if not links:
        return plan
    node = str(Role.LINK)
    ports = list(plan.ports)
    hops = list(plan.links)
    for name, directions in links:
        for direction in directions:
            topic = LINK_IMPAIRABLE.get(direction)
            if topic is None:
                raise ValueError(f"link {name}: direction {direction!r} must be one of {', '.join(LINK_IMPAIRABLE)}")
            i = next((k for k, p in enumerate(ports) if p.stream == topic.name), None)
            if i is None:
                raise ValueError(f"link {name}: the plan carries no {topic.name} port to impair")
            port = ports[i]
            raw = link_raw_stream(name, topic)
            ports[i] = PlanPort(stream=raw, topic=topic.name, publisher=port.publisher, consumers=[node])
            ports.insert(i + 1, PlanPort(stream=topic.name, topic=topic.name, publisher=node, consumers=list(port.consumers)))
            hops = [h.model_copy(update={"out_stream": raw}) if h.out_stream == topic.name else h for h in hops]
            hops.append(PlanLinkHop(link=name, direction=direction, topic=topic.name, raw_stream=raw,
                                    out_stream=topic.name, node=node))
        for fam in (LINK_TIMES, LINK_STATS):
            ports.append(PlanPort(stream=fam.stream(name), topic=fam.name, publisher=node))
    nodes = list(plan.nodes)
    if not any(n.name == node for n in nodes):
        nodes.append(PlanNode(name=node, role=Role.LINK, spawned=node not in external))
    return RunPlan(rig=plan.rig, nodes=nodes, ports=ports, links=hops, can=plan.can)
