"""The ``Transport`` protocol every node and the orchestrator talk through, and its small types.

Two backends implement it: ``ZenohTransport`` (``harness.transport.zenoh_backend``, the only
module importing zenoh) and ``MemoryTransport`` (``harness.transport.memory``: one process,
simulated time, messages delivered at their simulated arrival times). Payloads are bytes on both,
so the same codec and the same node code run on either.

Callbacks given to ``subscribe``/``watch_tokens`` run on the backend's thread (Zenoh's) or in the
simulation scheduler: keep them tiny (store and return); nodes hand them to their executor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

from harness.wire.topics import Qos


@dataclass(frozen=True)
class Sample:
    """One received payload: full key, bytes, receive time (ns of the receiver's clock)."""

    key: str
    payload: bytes
    t_recv_ns: int


class Publisher(Protocol):
    """Puts payloads on one key with the QoS it was declared with."""

    key: str

    def put(self, payload: bytes) -> None: ...


class Probe(Protocol):
    """Tells whether another session's subscriber of ``key`` is known to this session."""

    key: str

    def heard(self) -> bool:
        """True once this session knows a subscriber of the key in another session (its own do not
        count). A fresh Zenoh session learns the others' subscriptions some ms after it opens: a put
        before that reaches nobody, so a node announces readiness only once it is heard."""
        ...

    def close(self) -> None:
        """Undeclare the probe (idempotent); ``heard()`` is then False."""
        ...


class Handle(Protocol):
    """A declared subscription or token; ``close()`` undeclares it (idempotent)."""

    def close(self) -> None: ...


SampleCallback = Callable[[Sample], None]
TokenCallback = Callable[[str, bool, int], None]
"""(token key, alive, receive time ns): a liveliness token appeared (True) or went away (False)."""


class Transport(Protocol):
    """Publish/subscribe on key expressions plus liveliness tokens (Zenoh semantics).

    Key expressions: ``*`` matches one chunk, ``**`` any number of chunks. A session receives its
    own publications when it subscribes to them (Zenoh's default). ``close()`` is idempotent.

    ``in_process``: every receiver of a put is in this process (the in-memory bus), so a publisher may
    let the codec keep the message for its bytes (``harness.wire.codec.encode(keep=True)``).
    """

    in_process: bool

    def publisher(self, key: str, qos: Qos) -> Publisher: ...

    def probe(self, key: str) -> Probe: ...

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle: ...

    def declare_token(self, key: str) -> Handle: ...

    def watch_tokens(self, key_expr: str, callback: TokenCallback) -> Handle: ...

    def describe(self) -> str: ...

    def close(self) -> None: ...
