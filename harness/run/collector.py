"""The orchestrator's collector: every message on hil/<rig>/**, kept raw, decoded off the hot path.

The transport callback only appends (key, bytes, receive time) to a deque and notes a node's
heartbeat (its NodeStats' receive time); ``drain()`` (on the orchestrator's thread) decodes what
arrived against the topic registry, counts what does not decode and tracks the liveliness tokens.
It is a ``MessageSource``.

``drain(budget_s)`` stops decoding once that much wall time is spent (the rest waits in the deque
for the next call): when messages arrive faster than the orchestrator decodes them (a 1 kHz loop
on a loaded two-core host), supervision still runs every tick — the run stops on time and its
nodes' heartbeats are judged on their receipt, not on how far decoding has got.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Iterable, Mapping

from harness.evaluate.source import Received
from harness.transport.base import Sample, Transport
from harness.wire.codec import MessageRejected, decode
from harness.wire.messages import NodeStats
from harness.wire.topics import ALIVE, STATS, key, stream_of, topic_of_stream


class Collector:
    """See the module docstring. ``messages()`` is what was drained so far (call ``drain`` first)."""

    def __init__(self, transport: Transport, rig: str) -> None:
        self.rig = rig
        self._raw: deque[Sample] = deque()
        self._tokens: deque[tuple[str, bool, int]] = deque()
        self.items: list[Received] = []
        self._undecodable: dict[str, int] = {}
        self.ignored: dict[str, int] = {}
        self.heartbeat_ns: dict[str, int] = {}
        self.alive: dict[str, bool] = {}
        self.ready_ns: dict[str, int] = {}
        self.second_process: dict[str, str] = {}
        """node -> what shows that a second process publishes its NodeStats (``_note_stats``)."""
        self._last_stats: dict[str, tuple[int | None, int]] = {}
        self._stats_prefix = key(rig, STATS.name.split("/")[0]) + "/"  # hil/<rig>/stats/
        self._handles = [
            transport.subscribe(key(rig, "**"), self._on_sample),
            transport.watch_tokens(key(rig, f"{ALIVE}/*"), lambda k, up, t: self._tokens.append((k, up, t))),
        ]

    def _on_sample(self, s: Sample) -> None:
        """The transport's thread: keep the sample; a NodeStats is a heartbeat of its node from now."""
        self._raw.append(s)
        if s.key.startswith(self._stats_prefix):
            self.heartbeat_ns[s.key[len(self._stats_prefix):]] = s.t_recv_ns

    @property
    def backlog(self) -> int:
        """Samples received and not decoded yet."""
        return len(self._raw)

    def drain(self, budget_s: float | None = None) -> list[Received]:
        """Decode what was received so far — all of it, or until ``budget_s`` of wall time is spent
        (the rest on the next call); returns the newly decoded messages."""
        deadline = None if budget_s is None else time.monotonic() + budget_s
        done = 0
        while self._tokens:
            k, up, t_ns = self._tokens.popleft()
            node = k.rsplit("/", 1)[-1]
            self.alive[node] = up
            if up and node not in self.ready_ns:
                self.ready_ns[node] = t_ns
        new: list[Received] = []
        while self._raw:
            if deadline is not None and done and done % 64 == 0 and time.monotonic() > deadline:
                break
            done += 1
            s = self._raw.popleft()
            stream = stream_of(s.key, self.rig)
            topic = topic_of_stream(stream)
            if topic is None:
                self.ignored[stream] = self.ignored.get(stream, 0) + 1
                continue
            try:
                msg = decode(topic.model, s.payload)
            except MessageRejected:
                self._undecodable[stream] = self._undecodable.get(stream, 0) + 1
                continue
            if isinstance(msg, NodeStats):
                self._note_stats(msg)
            new.append(Received(stream, msg, s.t_recv_ns))
        self.items.extend(new)
        return new

    def _note_stats(self, msg: NodeStats) -> None:
        """Two processes running as one node (a node started twice, by hand on two hosts, or beside the one the
        orchestrator spawned) both publish its NodeStats: another pid, or a seq lower than the last one
        (one publisher's stats arrive in order; two hosts' pids may coincide). The first sign is kept."""
        last = self._last_stats.get(msg.node)
        self._last_stats[msg.node] = (msg.pid, msg.seq)
        if last is None or msg.node in self.second_process:
            return
        pid, seq = last
        if msg.pid != pid:
            self.second_process[msg.node] = f"NodeStats from pid {msg.pid} after pid {pid}"
        elif msg.seq < seq:
            self.second_process[msg.node] = f"NodeStats seq {msg.seq} after seq {seq} (pid {pid} both)"

    def final_stats_nodes(self) -> set[str]:
        return {r.msg.node for r in self.items if isinstance(r.msg, NodeStats) and r.msg.final}

    # MessageSource
    def messages(self) -> Iterable[Received]:
        return iter(self.items)

    @property
    def undecodable(self) -> Mapping[str, int]:
        return self._undecodable

    def close(self) -> None:
        for h in self._handles:
            h.close()
