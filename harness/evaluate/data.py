"""A run's messages indexed once for the evaluation: by model, by stream, the nodes' NodeStats.

Built from any ``MessageSource``; every function of ``harness.evaluate`` reads this, never a
clock, a socket or a file. ``in_window`` is the one run-window rule: [t_start_ns, t_stop_ns],
either end open when None.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any, Iterable, Mapping, TypeVar

from harness.evaluate.source import MessageSource, Received
from harness.wire.messages import CanFrameMessage, Header, NodeStats

M = TypeVar("M", bound=Header)


def in_window(t_ns: int, t_start_ns: int | None, t_stop_ns: int | None) -> bool:
    if t_start_ns is not None and t_ns < t_start_ns:
        return False
    if t_stop_ns is not None and t_ns > t_stop_ns:
        return False
    return True


class RunData:
    """Decoded messages of one run in arrival order, indexed (see the module docstring).

    frame_commands: over CAN, TorqueCmd frame index -> the seq of the TorqueCommand the bridge sent
    in it, None for its own zero-torque frames (the robot's ``CommandApplied.cmd_seq`` is the frame
    index): from the bridge's ``can/frames`` messages among ``items`` unless given (a recording
    keeps them as CAN frame records: ``Recording.frame_commands``). Empty for a direct run."""

    def __init__(self, rig: str, items: Iterable[Received], undecodable: Mapping[str, int] | None = None,
                 frame_commands: Mapping[int, int | None] | None = None) -> None:
        self.rig = rig
        self.items: list[Received] = list(items)
        self.undecodable: dict[str, int] = dict(undecodable or {})
        self._by_type: dict[type, list[Any]] = defaultdict(list)
        self._by_type_stream: dict[tuple[type, str], list[Any]] = defaultdict(list)
        for r in self.items:
            self._by_type[type(r.msg)].append(r.msg)
            self._by_type_stream[(type(r.msg), r.stream)].append(r.msg)
        if frame_commands is None:
            frame_commands = {m.frame_index: m.cmd_seq for m in self._by_type.get(CanFrameMessage, ())
                              if m.direction == "tx" and m.frame_index is not None}
        self.frame_commands: dict[int, int | None] = dict(frame_commands)

    @classmethod
    def of(cls, source: MessageSource) -> "RunData":
        frames = getattr(source, "frame_commands", None)
        return cls(source.rig, source.messages(), source.undecodable, frames() if callable(frames) else None)

    @property
    def messages(self) -> list[tuple[str, Header]]:
        """(stream, message) in arrival order."""
        return [(r.stream, r.msg) for r in self.items]

    def of_type(self, model: type[M], stream: str | None = None) -> list[M]:
        """Messages of one model (optionally one stream), in arrival order."""
        if stream is None:
            return list(self._by_type.get(model, ()))
        return list(self._by_type_stream.get((model, stream), ()))

    def last_stats(self) -> dict[str, NodeStats]:
        """Per node, its last NodeStats: the final one if it arrived, else the highest seq."""
        out: dict[str, NodeStats] = {}
        for m in self.of_type(NodeStats):
            cur = out.get(m.node)
            if cur is None or (m.final, m.seq) >= (cur.final, cur.seq):
                out[m.node] = m
        return out

    def final_stats_nodes(self) -> set[str]:
        """Nodes whose final NodeStats arrived (the others died, or are still running)."""
        return {m.node for m in self.of_type(NodeStats) if m.final}

    def baseline_stats(self, t_start_ns: int | None) -> dict[str, NodeStats]:
        """Per node, the cumulative counters at the start of the run window: the snapshot it took when
        it activated (``NodeStats.start``), else its last non-final NodeStats sampled at or before
        ``t_start_ns`` (empty when t_start_ns is None)."""
        out: dict[str, NodeStats] = {}
        if t_start_ns is None:
            return out
        starts = {m.node: m for m in self.of_type(NodeStats) if m.start}
        for m in self.of_type(NodeStats):
            if m.node in starts:
                out[m.node] = starts[m.node]
                continue
            if m.final or m.t_sample_ns > t_start_ns:
                continue
            cur = out.get(m.node)
            if cur is None or (m.t_sample_ns, m.seq) >= (cur.t_sample_ns, cur.seq):
                out[m.node] = m
        return out
