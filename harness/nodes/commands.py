"""Command intake shared by the nodes that take TorqueCommands (the plant, the CAN bridge).

Every payload of a batch is checked in this order: decode (``harness.wire.codec``: schema, n),
``future_timestamp`` (t_sample_ns mapped by the clock offset), the node's own rule (``check``: the
plant's actuator rules), then the SeqGuard (``stale_seq``/``seq_jump``). A rejected command is
counted by its reason and never used; of the valid ones the newest is returned, the others are
counted as ``cmd_superseded``; a guard resync counts ``seq_resync`` and a gap ``cmd_seq_gaps``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

from harness.nodes.stats import TopicCounters
from harness.transport.base import Sample
from harness.wire.codec import MessageRejected, decode
from harness.wire.enums import Counter
from harness.wire.guards import SeqGuard, check_not_future
from harness.wire.messages import TorqueCommand

CommandCheck = Callable[[TorqueCommand, "TorqueCommand | None"], None]
"""(command, the newest valid one of the batch so far) -> None, or raises MessageRejected."""


@dataclass(frozen=True)
class Accepted:
    """The newest valid command of a batch and the receive time of its sample, ns."""

    cmd: TorqueCommand
    t_recv_ns: int


def newest_valid_command(samples: Sequence[Sample], *, stream: str, n: int, now_ns: int, offset_ns: int,
                         guard: SeqGuard, counters: TopicCounters,
                         check: CommandCheck | None = None) -> Accepted | None:
    """Validate the batch in order and return its newest valid command (module docstring), or None.

    offset_ns: added to the commands' t_sample_ns to put them on this node's clock."""
    newest: Accepted | None = None
    for sample in samples:
        counters.received(stream)
        try:
            cmd = decode(TorqueCommand, sample.payload, n)
            counters.decoded(stream, cmd.seq)
            check_not_future(cmd, now_ns, offset_ns=offset_ns)
            if check is not None:
                check(cmd, None if newest is None else newest.cmd)
            lost = guard.check(cmd.seq)
        except MessageRejected as exc:
            counters.rejected(stream, exc.reason)
            continue
        if guard.resynced:
            counters.count(Counter.SEQ_RESYNC)
        if lost:
            counters.count(Counter.CMD_SEQ_GAPS, lost)
        if newest is not None:
            counters.count(Counter.CMD_SUPERSEDED)
        newest = Accepted(cmd, sample.t_recv_ns)
    return newest
