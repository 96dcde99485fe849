"""The clock exchange on a node, before ``start`` (arithmetic: ``harness.wire.clock_sync``).

``ClockSyncClient`` (on the controller) sends a ``ClockProbe`` to the server every
``transport.clock_sync_interval_s`` from configure on, stamps t4 on each ``ClockEcho`` (its receipt
time in the transport's callback) and stops once ``transport.clock_sync_rounds`` rounds are
answered — or when the node activates, whatever it has by then: the exchange never runs beside the
control loop. Echoes after that (a server that came up late answers a burst of outstanding probes)
are counted (``clock_echoes_late``) and not used: once the rounds are answered, the estimate the
final probe reports to the server stays the one the controller uses. The price, in such a burst:
the rounds taken are those of the oldest probes, which waited for the server (their round trips, and
so the bound |θ − Δ| ≤ δ/2, are wider than later ones' would be). While more probes than rounds are unanswered (the server is not up yet) the interval
doubles, up to 20 ms (a server that comes up just before start, like the bridge of a CAN run
with the controller ready first, must still see probes in its short window). When done it sends one last probe marked ``final`` carrying the estimate, so
the server learns the offset too. Probes and echoes are LIFECYCLE QoS (drop, never block).

``ClockSyncServer`` (on the plant) answers every valid probe from a client of the plan while the
node is not active (t2: the probe's receipt time; t3: just before the echo is put); probes after
start are counted (``clock_probes_late``) and not answered. It keeps the offset the client reported
(``learned_offset_ns``, client clock − server clock).

Rejections (counted per stream): undecodable payloads (the codec's reasons); ``unknown_probe``: an
echo answering no outstanding probe of this client (or from another server, or with a changed t1),
an echo whose time stamps give a negative round trip, a probe from a node not in the plan.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

from harness.transport.base import Sample
from harness.transport.executor import Timer
from harness.transport.lifecycle import LifecycleState
from harness.wire.clock_sync import ClockEstimator, ClockRound, echo_stream, probe_stream
from harness.wire.codec import MessageRejected, decode
from harness.wire.enums import Counter, RejectReason
from harness.wire.messages import ClockEcho, ClockProbe, ClockSyncResult
from harness.wire.topics import CLOCK_ECHO, CLOCK_PROBE

if TYPE_CHECKING:
    from harness.nodes.base import NodeBase

MAX_INTERVAL_NS = 20_000_000
"""The probe interval doubles up to this while the server does not answer (pre-start only: a probe per
20 ms costs nothing)."""
MAX_OUTSTANDING = 64
"""Probes remembered for matching echoes (older ones are forgotten: their echoes are rejected)."""


class ClockSyncClient:
    """The client side of the exchange on ``node`` (see the module docstring)."""

    def __init__(self, node: "NodeBase", server: str, rounds: int, interval_ns: int,
                 on_round: Callable[[], None] | None = None, on_done: Callable[[], None] | None = None) -> None:
        if rounds < 1 or interval_ns <= 0:
            raise ValueError(f"clock sync needs rounds >= 1 and interval_ns > 0, got {rounds}, {interval_ns}")
        self.node = node
        self.server = server
        self.rounds_wanted = rounds
        self.interval_ns = interval_ns
        self.on_round = on_round
        self.on_done = on_done
        self.estimator = ClockEstimator()
        self.probes = 0
        self.done = False
        self.stopped = False
        self._outstanding: dict[int, int] = {}
        self._timer: Timer | None = None
        self._delay_ns = interval_ns
        self.s_probe = node.output(CLOCK_PROBE, stream=probe_stream(server))
        self.s_echo = node.input(CLOCK_ECHO, self._on_echo, stream=echo_stream(node.name))

    @property
    def answered(self) -> int:
        return len(self.estimator.rounds)

    def start(self) -> None:
        """Send the first probe now."""
        self._timer = self.node.at(self.node.now(), self._probe)

    def stop(self) -> None:
        """No more probes (idempotent): the node activates or stops."""
        self.stopped = True
        if self._timer is not None:
            self._timer.cancel()

    def _put_probe(self, final: bool = False) -> None:
        node = self.node
        est = self.estimator
        seq = node.next_seq(self.s_probe)
        t1 = node.now()
        node.put(self.s_probe, ClockProbe(seq=seq, t_sample_ns=t1, t_pub_ns=t1, client=node.name,
                                          offset_ns=est.offset_ns, round_trip_ns=est.round_trip_ns, final=final))
        if not final:
            self.probes += 1
            self._outstanding[seq] = t1
            if len(self._outstanding) > MAX_OUTSTANDING:
                self._outstanding.pop(min(self._outstanding))

    def _probe(self, now: int) -> None:
        if self.done or self.stopped:
            return
        self._put_probe()
        if self.probes - self.answered >= self.rounds_wanted:  # the server is silent: back off
            self._delay_ns = min(2 * self._delay_ns, MAX_INTERVAL_NS)
        else:
            self._delay_ns = self.interval_ns
        self._timer = self.node.at(now + self._delay_ns, self._probe)

    def _on_echo(self, samples: list[Sample]) -> None:
        counters = self.node.counters
        for sample in samples:
            counters.received(self.s_echo)
            try:
                echo = decode(ClockEcho, sample.payload)
                counters.decoded(self.s_echo, echo.seq)
                t1 = self._outstanding.get(echo.probe_seq)
                if echo.server != self.server or t1 is None or t1 != echo.t1_ns:
                    raise MessageRejected(RejectReason.UNKNOWN_PROBE, f"echo of probe {echo.probe_seq} from "
                                          f"{echo.server!r}: no such probe outstanding to {self.server!r}")
                if self.done or self.stopped:  # the estimate is final (reported to the server, or in use)
                    if not ClockRound(t1, echo.t_sample_ns, echo.t_pub_ns, sample.t_recv_ns).honest:
                        raise MessageRejected(RejectReason.UNKNOWN_PROBE, "time stamps give a negative round trip")
                    del self._outstanding[echo.probe_seq]
                    counters.count(Counter.CLOCK_ECHOES_LATE)
                    continue
                if not self.estimator.add(t1, echo.t_sample_ns, echo.t_pub_ns, sample.t_recv_ns):
                    raise MessageRejected(RejectReason.UNKNOWN_PROBE, "time stamps give a negative round trip")
            except MessageRejected as exc:
                counters.rejected(self.s_echo, exc.reason)
                continue
            del self._outstanding[echo.probe_seq]
            counters.count(Counter.CLOCK_SYNC_ROUNDS)
            if self.on_round is not None:
                self.on_round()
            if self.answered >= self.rounds_wanted:
                self._finish()

    def _finish(self) -> None:
        self.done = True
        if self._timer is not None:
            self._timer.cancel()
        best = self.estimator.best
        assert best is not None
        self.node.log.info("%s: clock offset to %s %+d ns (round trip %d ns, best of %d rounds, %d probes)",
                           self.node.name, self.server, best.offset_ns, best.round_trip_ns, self.answered, self.probes)
        self._put_probe(final=True)
        if self.on_done is not None:
            self.on_done()

    def result(self, used: bool, applied_offset_ns: int) -> ClockSyncResult:
        est = self.estimator
        return ClockSyncResult(client=self.node.name, server=self.server, offset_ns=est.offset_ns,
                               round_trip_ns=est.round_trip_ns, rounds=self.answered, probes=self.probes,
                               discarded=est.discarded, used=used, applied_offset_ns=applied_offset_ns)


def offset_at_start(server: "ClockSyncServer | None", current_ns: int, node: "NodeBase") -> int:
    """The clock offset a server-side node (plant, bridge) uses from start on with
    ``clock_offset_ns = "auto"``: the one the controller reported, else ``current_ns`` (0), said in its log."""
    learned = server.learned_offset_ns if server is not None else None
    if learned is None:
        node.log.warning("%s: clock_offset_ns = auto but no offset reported by the controller before start: "
                         "checking command time stamps with 0", node.name)
        return current_ns
    return learned


class ClockSyncServer:
    """The server side of the exchange on ``node`` (see the module docstring)."""

    def __init__(self, node: "NodeBase") -> None:
        self.node = node
        self.learned_offset_ns: int | None = None
        self.learned_round_trip_ns: int | None = None
        self.learned_from: str | None = None
        self.answers = 0
        self.s_probe = node.input(CLOCK_PROBE, self._on_probe, stream=probe_stream(node.name))

    def _on_probe(self, samples: list[Sample]) -> None:
        node = self.node
        counters = node.counters
        for sample in samples:
            counters.received(self.s_probe)
            try:
                probe = decode(ClockProbe, sample.payload)
                counters.decoded(self.s_probe, probe.seq)
                if node.plan.node(probe.client) is None or probe.client == node.name:
                    raise MessageRejected(RejectReason.UNKNOWN_PROBE, f"probe from {probe.client!r}, not a node of "
                                          "this run's plan")
            except MessageRejected as exc:
                counters.rejected(self.s_probe, exc.reason)
                continue
            if node.state == LifecycleState.ACTIVE or node.stop_cause is not None:
                counters.count(Counter.CLOCK_PROBES_LATE)
                continue
            if probe.offset_ns is not None:
                self.learned_offset_ns = probe.offset_ns
                self.learned_round_trip_ns = probe.round_trip_ns
                self.learned_from = probe.client
            if probe.final:
                node.log.info("%s: clock offset reported by %s: %+d ns (round trip %s ns)", node.name, probe.client,
                              probe.offset_ns or 0, probe.round_trip_ns)
                continue
            stream = echo_stream(probe.client)
            t3 = node.now()
            node.put(stream, ClockEcho(seq=node.next_seq(stream), t_sample_ns=sample.t_recv_ns, t_pub_ns=t3,
                                       server=node.name, probe_seq=probe.seq, t1_ns=probe.t_pub_ns))
            self.answers += 1
