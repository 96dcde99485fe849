"""Per-node counters: sent / received / rejected by reason per stream, plus node-level counters.

Owned by one node and touched only on its executor's thread (no lock). ``snapshot`` builds the
``NodeStats`` message its heartbeat publishes.
"""

from __future__ import annotations

from harness.wire.enums import Counter, RejectReason
from harness.wire.messages import NodeStats, Scheduling


class TopicCounters:
    """Counts of one node (see the module docstring). Stream keys are relative (``sensors/wheels``)."""

    def __init__(self) -> None:
        self._sent: dict[str, int] = {}
        self._received: dict[str, int] = {}
        self._rejected: dict[str, dict[str, int]] = {}
        self._counters: dict[str, int] = {}
        self._last_seq: dict[str, int] = {}
        self._last_received_seq: dict[str, int] = {}

    def sent(self, stream: str, seq: int | None = None, k: int = 1) -> None:
        self._sent[stream] = self._sent.get(stream, 0) + k
        if seq is not None:
            self._last_seq[stream] = seq

    def decoded(self, stream: str, seq: int) -> None:
        """A received message of ``stream`` decoded with this seq (before any further check)."""
        if seq > self._last_received_seq.get(stream, -1):
            self._last_received_seq[stream] = seq

    def received(self, stream: str, k: int = 1) -> None:
        self._received[stream] = self._received.get(stream, 0) + k

    def rejected(self, stream: str, reason: RejectReason, k: int = 1) -> None:
        per = self._rejected.setdefault(stream, {})
        key = str(RejectReason(reason))
        per[key] = per.get(key, 0) + k

    def count(self, name: Counter, k: int = 1) -> None:
        key = str(Counter(name))
        self._counters[key] = self._counters.get(key, 0) + k

    def set(self, name: Counter, value: int) -> None:
        """A counter that is a reading (e.g. a maximum), not a sum."""
        self._counters[str(Counter(name))] = int(value)

    def get(self, name: Counter) -> int:
        return self._counters.get(str(Counter(name)), 0)

    def sent_count(self, stream: str) -> int:
        return self._sent.get(stream, 0)

    def rejected_total(self, stream: str) -> int:
        return sum(self._rejected.get(stream, {}).values())

    def snapshot(self, node: str, seq: int, now_ns: int, pid: int | None, final: bool = False,
                 start: bool = False, scheduling: Scheduling | None = None) -> NodeStats:
        return NodeStats(
            seq=seq, t_sample_ns=now_ns, t_pub_ns=now_ns, node=node,
            sent=dict(self._sent), received=dict(self._received),
            rejected={t: dict(r) for t, r in self._rejected.items()},
            counters=dict(self._counters), last_seq=dict(self._last_seq),
            last_received_seq=dict(self._last_received_seq), pid=pid, final=final, start=start,
            scheduling=scheduling,
        )
