"""Per-stream message accounting over the run window: sent, received, rejected, lost.

Who publishes and who consumes each stream comes from the run plan (``harness.wire.plan``), so a
bridge or a link in the loop is counted where it sits. ``events`` and ``stats/<node>`` name their
publisher in each message and are consumed by the collector.

The window opens at ``t_start_ns`` (the orchestrator's ``start``; None = everything since each
node started) and closes when the nodes stopped: the end counts are each node's last NodeStats
(its ``final`` one, published at shutdown). NodeStats counters are cumulative since the node
started, so traffic before ``start`` is removed by subtracting each node's *baseline*: its last
heartbeat with ``t_sample_ns <= t_start_ns`` (none = zero counters).

- sent: per publisher ``NodeStats.sent[stream]`` (last − baseline), or — when the publisher does
  not count the stream (the orchestrator's events, a node's own stats) or when it died (no final
  NodeStats: its last heartbeat is stale) — the number of sequence numbers it used in the window
  as the collector saw them: max(seq) in the window minus max(seq) before ``t_start_ns``. A dead
  publisher whose messages on the stream the collector does not hold (e.g. the clock exchange)
  has ``sent = None`` (unknown), and so has ``lost``.
- received / rejected: for a stream a node consumes, from that node's NodeStats (last − baseline;
  received = arrivals − rejected, i.e. accepted); the publisher's count is moved to the consumer's
  baseline instant with the collector's copy of the stream (heartbeats are not synchronised). A
  consumer that died has no true end counts: received, rejected and lost are ``None`` (unknown)
  and ``note`` says why. For every other stream the consumer is the collector: received = what it
  decoded published after the baseline, rejected = what it could not decode.
- lost = max(0, sent − received − rejected): dropped in transit (DROP QoS) or still in flight when
  the consumer stopped (a message published at shutdown may count as lost).
"""

from __future__ import annotations

from typing import Mapping

from pydantic import BaseModel, ConfigDict

from harness.evaluate.data import RunData
from harness.wire.messages import Event, Header, NodeStats
from harness.wire.plan import COLLECTOR, RunPlan
from harness.wire.topics import RECORDER_OWN, stream_of

_RECORDER_OWN = frozenset(t.name for t in RECORDER_OWN)


class MessageCounts(BaseModel):
    """Per-stream accounting (module docstring); None = unknown (the consumer died)."""

    model_config = ConfigDict(frozen=True)
    sent: int | None
    received: int | None
    rejected: int | None
    lost: int | None
    consumer: str
    publishers: list[str] = []
    note: str | None = None


def _stream_sum(d: Mapping[str, int], stream: str, rig: str) -> int:
    return sum(int(v) for k, v in d.items() if stream_of(k, rig) == stream)


def _rejected_sum(st: NodeStats | None, stream: str, rig: str) -> int:
    if st is None:
        return 0
    return sum(int(c) for k, reasons in st.rejected.items() if stream_of(k, rig) == stream for c in reasons.values())


def rejections(data: RunData) -> dict[str, dict[str, int]]:
    """stream -> reason -> count, summed over the nodes' last NodeStats, plus the collector's
    undecodable payloads (reason ``undecodable``)."""
    out: dict[str, dict[str, int]] = {}
    for st in data.last_stats().values():
        for k, reasons in st.rejected.items():
            per = out.setdefault(stream_of(k, data.rig), {})
            for reason, c in reasons.items():
                per[reason] = per.get(reason, 0) + int(c)
    for stream, c in data.undecodable.items():
        if c:
            per = out.setdefault(stream, {})
            per["undecodable"] = per.get("undecodable", 0) + int(c)
    return {s: dict(sorted(r.items())) for s, r in sorted(out.items()) if r}


def message_accounting(data: RunData, plan: RunPlan, t_start_ns: int | None = None,
                       t_stop_ns: int | None = None) -> dict[str, MessageCounts]:
    """stream -> MessageCounts over the run window (module docstring)."""
    rig = data.rig
    stats = data.last_stats()
    base = data.baseline_stats(t_start_ns)
    finals = data.final_stats_nodes()

    publishers: dict[str, str] = {}

    def publisher_of(stream: str, m: Header) -> str:
        if isinstance(m, (Event, NodeStats)):
            return m.node
        pub = publishers.get(stream)
        if pub is None:
            pub = publishers[stream] = plan.publisher_of(stream) or "?"
        return pub

    # per (publisher, stream): the (t_pub_ns, seq) of every collected message, to place counts in time
    seen: dict[tuple[str, str], list[tuple[int, int]]] = {}
    rows = [(publisher_of(r.stream, r.msg), r.stream, r.msg) for r in data.items]  # (publisher, stream, message)
    for pub, stream, m in rows:
        seen.setdefault((pub, stream), []).append((m.t_pub_ns, m.seq))

    def max_seq_by(pub: str, stream: str, until_ns: int | None) -> int:
        if until_ns is None:
            return -1
        return max((sq for tp, sq in seen.get((pub, stream), ()) if tp <= until_ns), default=-1)

    def base_t(node: str) -> int | None:
        b = base.get(node)
        return b.t_sample_ns if b is not None else None

    def knows_seqs(st: NodeStats | None) -> bool:
        return st is not None and bool(st.last_seq)  # nodes of this version report last seqs

    def p_boundary(pub: str, stream: str) -> int:
        """Seq of the last message ``pub`` had published on ``stream`` by its own baseline."""
        b = base.get(pub)
        if knows_seqs(b):
            return b.last_seq.get(stream, -1)  # type: ignore[union-attr]
        return max_seq_by(pub, stream, base_t(pub))

    def c_boundary(consumer: str, pub: str, stream: str) -> int:
        """Seq of the last message of ``pub`` the consumer had received by its baseline."""
        b = base.get(consumer)
        if knows_seqs(b):
            return b.last_received_seq.get(stream, -1)  # type: ignore[union-attr]
        return max_seq_by(pub, stream, base_t(consumer))

    def after_window(consumer: str, pub: str, stream: str) -> int:
        """Messages published after the window closed that the consumer never had (it was stopping):
        outside the window, not lost (e.g. the controller's zero command after the plant stopped)."""
        c = stats.get(consumer)
        if t_stop_ns is None or c is None or consumer not in finals or not knows_seqs(c):
            return 0
        last = c.last_received_seq.get(stream, -1)
        return sum(1 for tp, sq in seen.get((pub, stream), ()) if tp > t_stop_ns and sq > last)

    counted: dict[tuple[str, str], int] = {}  # (publisher, stream) -> sent in the window per its own NodeStats
    for node, st in stats.items():
        if node not in finals:
            continue  # died: its last heartbeat does not hold its end counts
        b = base.get(node)
        for k in st.sent:
            s = stream_of(k, rig)
            if (node, s) not in counted:
                counted[(node, s)] = _stream_sum(st.sent, s, rig) - (_stream_sum(b.sent, s, rig) if b else 0)

    before_start = t_start_ns - 1 if t_start_ns is not None else None
    got: dict[str, int] = {}
    # per (publisher, stream), where its window starts: after a seq (it reports seqs) or after a time
    starts: dict[tuple[str, str], tuple[bool, int | None]] = {}
    for pub, stream, m in rows:
        start = starts.get((pub, stream))
        if start is None:
            if (pub, stream) in counted and knows_seqs(base.get(pub)):
                start = starts[(pub, stream)] = (True, p_boundary(pub, stream))
            else:
                start = starts[(pub, stream)] = (False, base_t(pub) if (pub, stream) in counted else before_start)
        by_seq, after = start
        if by_seq:
            inside = m.seq > after  # type: ignore[operator]
        else:
            inside = after is None or m.t_pub_ns > after
        if inside:
            got[stream] = got.get(stream, 0) + 1

    streams = {s for _, s in seen} | {s for _, s in counted} | set(data.undecodable) | {p.stream for p in plan.ports}
    out: dict[str, MessageCounts] = {}
    for stream in sorted(streams):
        if stream in _RECORDER_OWN:  # its publisher is the plan's: a recording holds its frames, not its messages
            own = plan.publisher_of(stream)
            out[stream] = MessageCounts(sent=None, received=None, rejected=None, lost=None,
                                        consumer=plan.consumer_of(stream), publishers=[own] if own else [],
                                        note="not counted per message: the recorder writes each as a CAN frame record "
                                             "(summary can.frames_tx / frames_rx count them)")
            continue
        planned = plan.publisher_of(stream)
        pubs = sorted({p for p, s in counted if s == stream} | {p for p, s in seen if s == stream}
                      | ({planned} if planned in stats and planned not in finals else set()))
        consumer = plan.consumer_of(stream)
        sent: int | None = 0
        for p in pubs:
            if sent is None:
                break
            if (p, stream) not in counted and (p, stream) not in seen:
                sent = None  # died, and the collector holds none of its messages on this stream: unknown
            elif (p, stream) in counted:
                sent += counted[(p, stream)]
                if consumer != COLLECTOR:  # move the publisher's baseline to the consumer's instant
                    sent -= c_boundary(consumer, p, stream) - p_boundary(p, stream)
                    sent -= after_window(consumer, p, stream)
            else:  # died: the seqs the collector saw, from the consumer's baseline when it reports one
                lower = (c_boundary(consumer, p, stream) if consumer != COLLECTOR and knows_seqs(base.get(consumer))
                         else max_seq_by(p, stream, before_start))
                sent += max_seq_by(p, stream, 2**63 - 1) - lower
        if sent is not None:
            sent = max(0, sent)
        if consumer == COLLECTOR:
            rec: int | None = got.get(stream, 0)
            rej: int | None = int(data.undecodable.get(stream, 0))
            note = None
        elif consumer not in finals:
            rec = rej = None
            note = (f"{consumer} sent no final NodeStats (it died or never stopped): its end counts are unknown"
                    if consumer in stats else f"{consumer} published no NodeStats")
        else:
            st = stats[consumer]
            b = base.get(consumer)
            arrived = _stream_sum(st.received, stream, rig) - (_stream_sum(b.received, stream, rig) if b else 0)
            rej = max(0, _rejected_sum(st, stream, rig) - _rejected_sum(b, stream, rig))
            rec = max(0, arrived - rej)
            note = None
        lost = None if sent is None or rec is None or rej is None else max(0, sent - rec - rej)
        dead_pubs = [p for p in pubs if p in stats and p not in finals]
        if dead_pubs and note is None:
            note = (f"sent unknown: {', '.join(dead_pubs)} died and the collector holds none of its messages here"
                    if sent is None else
                    f"sent counted from the sequence numbers the collector saw ({', '.join(dead_pubs)} died)")
        out[stream] = MessageCounts(sent=sent, received=rec, rejected=rej, lost=lost, consumer=consumer,
                                    publishers=pubs, note=note)
    return out
