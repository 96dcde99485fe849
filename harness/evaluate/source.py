"""Where the evaluation reads a run from: a ``MessageSource`` (the live collector or a recording).

Pure: the evaluation (``harness.evaluate``) never imports the transport or the run machinery; the
orchestrator's collector, a lockstep run and an MCAP recording (``harness.record``) each provide
this interface, so one summary can be rebuilt from any of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping, Protocol, Sequence

from harness.wire.messages import Header


@dataclass(frozen=True)
class Received:
    """One decoded message as a consumer received it.

    stream: the key relative to hil/<rig>/ (e.g. ``sensors/wheels``, ``stats/plant``);
    msg: the decoded model (``harness.wire`` message); t_recv_ns: receive time (the recorder's
    ``log_time``), ns of the receiver's clock.
    """

    stream: str
    msg: Header
    t_recv_ns: int


class MessageSource(Protocol):
    """A run's messages in arrival order, plus what could not be decoded.

    rig: the run's rig; messages(): every decoded message, oldest arrival first (iterable more
    than once); undecodable: per stream, payloads that failed to decode (counted, never lost
    silently). A source whose CAN frames are not among its messages (a recording keeps them as
    CAN frame records) also has ``frame_commands()``: TorqueCmd frame index -> command seq (None:
    the bridge's zero-torque frame), what the bridge's ``can/frames`` messages say
    (``RunData.frame_commands``).
    """

    rig: str

    def messages(self) -> Iterable[Received]: ...

    @property
    def undecodable(self) -> Mapping[str, int]: ...


@dataclass(frozen=True)
class ListSource:
    """A MessageSource over a list already in memory (tests, lockstep runs, the collector's copy)."""

    rig: str
    items: Sequence[Received]
    undecodable_counts: Mapping[str, int] = field(default_factory=dict)

    def messages(self) -> Iterable[Received]:
        return iter(self.items)

    @property
    def undecodable(self) -> Mapping[str, int]:
        return self.undecodable_counts
