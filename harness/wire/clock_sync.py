"""The clock exchange between the controller and the plant: who takes part, and the NTP arithmetic.

Pure (no transport, no clock). The client (the controller) sends probes, the server (the node whose
time stamps the client compares with its own: the publisher of the sensor stream, the plant) answers
each at once; every round gives four time stamps (NTP, RFC 5905 §8):

    t1  client sends the probe      (client clock)
    t2  server receives it          (server clock)
    t3  server sends the echo       (server clock)
    t4  client receives the echo    (client clock)

With Δ = client clock − server clock and one-way delays d1 (probe) and d2 (echo), t2 = t1 + d1 − Δ
and t4 = t3 + Δ + d2, so

    offset       θ = ((t1 − t2) + (t4 − t3)) / 2 = Δ + (d2 − d1)/2
    round trip   δ = (t4 − t1) − (t3 − t2)       = d1 + d2

and, since both delays are >= 0, |θ − Δ| <= δ/2: the estimate recovers the offset within half the
round trip, whatever the asymmetry. Of several rounds the one with the smallest δ bounds it best
(its θ is the estimate). The server's processing time (t3 − t2) does not enter θ. A round with
δ < 0 cannot come from honest clocks (a clock that stepped, a forged echo): it is discarded.

Sign convention: θ estimates client − server, the same as ``transport.clock_offset_ns``
(controller clock − plant clock): the controller adds it to plant time stamps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from harness.wire.plan import PlanPort, RunPlan
from harness.wire.topics import CLOCK_ECHO, CLOCK_PROBE, SENSORS


@dataclass(frozen=True)
class ClockRound:
    """One answered probe: the four time stamps (ns) and what they give."""

    t1_ns: int
    t2_ns: int
    t3_ns: int
    t4_ns: int

    @property
    def offset_ns(self) -> int:
        """θ = ((t1 − t2) + (t4 − t3))/2: client clock − server clock (rounded down to the ns)."""
        return ((self.t1_ns - self.t2_ns) + (self.t4_ns - self.t3_ns)) // 2

    @property
    def round_trip_ns(self) -> int:
        """δ = (t4 − t1) − (t3 − t2): time on the wire, both ways."""
        return (self.t4_ns - self.t1_ns) - (self.t3_ns - self.t2_ns)

    @property
    def honest(self) -> bool:
        """False for what honest clocks cannot give: a negative round trip, a server that answered
        before it was asked (t3 < t2), an echo before its probe (t4 < t1)."""
        return self.round_trip_ns >= 0 and self.t3_ns >= self.t2_ns and self.t4_ns >= self.t1_ns


@dataclass
class ClockEstimator:
    """Collects rounds; the estimate is the offset of the round with the smallest round trip.

    ``add`` returns False (and counts ``discarded``) for a round with a negative round trip or a
    server that answered before it was asked (t3 < t2).
    """

    rounds: list[ClockRound] = field(default_factory=list)
    discarded: int = 0

    def add(self, t1_ns: int, t2_ns: int, t3_ns: int, t4_ns: int) -> bool:
        r = ClockRound(int(t1_ns), int(t2_ns), int(t3_ns), int(t4_ns))
        if not r.honest:
            self.discarded += 1
            return False
        self.rounds.append(r)
        return True

    @property
    def best(self) -> ClockRound | None:
        """The answered round with the smallest round trip (the first of equals), None before any."""
        return min(self.rounds, key=lambda r: r.round_trip_ns) if self.rounds else None

    @property
    def offset_ns(self) -> int | None:
        b = self.best
        return None if b is None else b.offset_ns

    @property
    def round_trip_ns(self) -> int | None:
        b = self.best
        return None if b is None else b.round_trip_ns


def clock_pair(plan: RunPlan) -> tuple[str, str] | None:
    """(client, server) of a run's clock exchange: the node consuming the sensor stream (the
    controller) and the node that produced its samples (the plant; the bridge once it publishes the
    sensors), followed upstream through any link in between (``RunPlan.origin_of``). None when the
    plan has no such pair."""
    for p in plan.ports:
        if p.stream == SENSORS.name and p.consumers:
            client = next((c for c in p.consumers if plan.node(c) is not None), None)
            server = plan.origin_of(p.stream)
            if client is not None and server is not None and plan.node(server) is not None:
                return client, server
    return None


def with_clock_ports(plan: RunPlan) -> RunPlan:
    """``plan`` with the clock exchange's two streams as ports (probes client → server, echoes
    server → client), so the accounting and the access control know who publishes them."""
    pair = clock_pair(plan)
    if pair is None:
        return plan
    client, server = pair
    have = {p.stream for p in plan.ports}
    extra = [PlanPort(stream=probe_stream(server), topic=CLOCK_PROBE.name, publisher=client, consumers=[server]),
             PlanPort(stream=echo_stream(client), topic=CLOCK_ECHO.name, publisher=server, consumers=[client])]
    return plan.model_copy(update={"ports": [*plan.ports, *(p for p in extra if p.stream not in have)]})


def probe_stream(server: str) -> str:
    """clock/probe/<server>: where a client sends its probes."""
    return CLOCK_PROBE.stream(server)


def echo_stream(client: str) -> str:
    """clock/echo/<client>: where the server answers that client."""
    return CLOCK_ECHO.stream(client)
