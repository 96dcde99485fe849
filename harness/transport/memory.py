"""The in-memory transport: every node of a lockstep run in one process, on simulated time.

A ``MemoryBus`` joins any number of ``MemoryTransport`` endpoints (one per node, plus the run's
collector). A put is delivered to every matching subscription — the publisher's own included, as
in Zenoh — by a delivery event on the shared ``SimScheduler`` at the publication time plus the
link's delay: zero by default, or what a ``delay`` hook returns (the impairment models of a
lockstep sweep: an empty list drops the message, two times duplicate it). Payloads are the same
bytes the Zenoh backend carries, so the codec and the node code are exercised exactly.
Liveliness tokens are kept on the bus; watchers hear of changes at the instant they happen.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from typing import Callable

from controller.errors import TransportError
from harness.transport.base import Sample, SampleCallback, TokenCallback
from harness.transport.executor import SimScheduler
from harness.wire.topics import Qos

DelayHook = Callable[[str, str, int, int], list[int]]
"""(publishing endpoint, key, t_pub_ns, payload size) -> delivery times in ns (empty: lost)."""


@functools.lru_cache(maxsize=4096)
def key_matches(expr: str, key: str) -> bool:
    """Zenoh key-expression matching for ``*`` (one chunk) and ``**`` (zero or more chunks)."""
    return _match(expr.split("/"), key.split("/"))


def _match(e: list[str], k: list[str]) -> bool:
    if not e:
        return not k
    head = e[0]
    if head == "**":
        return any(_match(e[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    if head == "*" or head == k[0]:
        return _match(e[1:], k[1:])
    return False


@dataclass
class _Sub:
    expr: str
    callback: SampleCallback
    owner: "MemoryTransport"
    open: bool = True

    def close(self) -> None:
        self.open = False


@dataclass
class _Watch:
    expr: str
    callback: TokenCallback
    owner: "MemoryTransport"
    open: bool = True

    def close(self) -> None:
        self.open = False


class _Token:
    def __init__(self, bus: "MemoryBus", key: str) -> None:
        self.bus = bus
        self.key = key
        self.open = True

    def close(self) -> None:
        if self.open:
            self.open = False
            self.bus._token_change(self.key, False)


class MemoryBus:
    """The shared medium of a lockstep run (see the module docstring)."""

    def __init__(self, scheduler: SimScheduler, delay: DelayHook | None = None) -> None:
        self.scheduler = scheduler
        self.delay = delay
        self._subs: list[_Sub] = []
        self._watches: list[_Watch] = []
        self._tokens: dict[str, int] = {}
        self._matching: dict[str, list[_Sub]] = {}  # key -> the subscriptions matching it (open or not)
        self._names = itertools.count()
        self.puts = 0
        self.deliveries = 0

    def transport(self, name: str | None = None) -> "MemoryTransport":
        return MemoryTransport(self, name or f"endpoint{next(self._names)}")

    # ------------------------------------------------------------------ pub/sub
    def _put(self, origin: "MemoryTransport", key: str, payload: bytes) -> None:
        self.puts += 1
        now = self.scheduler.clock.now_ns()
        matching = self._matching.get(key)
        if matching is None:
            matching = self._matching[key] = [s for s in self._subs if key_matches(s.expr, key)]
        targets = [s for s in matching if s.open]
        if not targets:
            return
        times = [now] if self.delay is None else self.delay(origin.name, key, now, len(payload))
        for t in times:  # an event per subscriber (the scheduler's stop check runs between them)
            for sub in targets:
                self.scheduler.call_at(max(int(t), now), self._deliverer(sub, key, payload), delivery=True)

    def _deliverer(self, sub: _Sub, key: str, payload: bytes) -> Callable[[int], None]:
        def deliver(now: int) -> None:
            if sub.open and not sub.owner.closed:
                self.deliveries += 1
                sub.callback(Sample(key, payload, now))

        return deliver

    # ------------------------------------------------------------------ liveliness
    def _token_change(self, key: str, alive: bool) -> None:
        count = self._tokens.get(key, 0) + (1 if alive else -1)
        if count <= 0:
            self._tokens.pop(key, None)
        else:
            self._tokens[key] = count
        if (alive and count == 1) or (not alive and count <= 0):
            now = self.scheduler.clock.now_ns()
            for w in list(self._watches):
                if w.open and not w.owner.closed and key_matches(w.expr, key):
                    w.callback(key, alive, now)

    def alive(self, key_expr: str) -> list[str]:
        return sorted(k for k in self._tokens if key_matches(key_expr, k))


class _Publisher:
    def __init__(self, transport: "MemoryTransport", key: str) -> None:
        self.transport = transport
        self.key = key

    def put(self, payload: bytes) -> None:
        if self.transport.closed:
            raise TransportError(f"put on {self.key}: the transport {self.transport.name} is closed")
        self.transport.bus._put(self.transport, self.key, bytes(payload))


class _Probe:
    def __init__(self, transport: "MemoryTransport", key: str) -> None:
        self.transport = transport
        self.key = key
        self.open = True

    def close(self) -> None:
        self.open = False

    def heard(self) -> bool:
        """Any open subscriber of another endpoint matching the key (the bus knows every subscription
        at once)."""
        return self.open and any(sub.open and not sub.owner.closed and sub.owner is not self.transport and key_matches(sub.expr, self.key)
                   for sub in self.transport.bus._subs)


class MemoryTransport:
    """One endpoint of a MemoryBus (implements ``harness.transport.base.Transport``)."""

    in_process = True

    def __init__(self, bus: MemoryBus, name: str) -> None:
        self.bus = bus
        self.name = name
        self.closed = False
        self._handles: list[_Sub | _Watch | _Token] = []

    def publisher(self, key: str, qos: Qos) -> _Publisher:
        return _Publisher(self, key)

    def probe(self, key: str) -> _Probe:
        return _Probe(self, key)

    def subscribe(self, key_expr: str, callback: SampleCallback) -> _Sub:
        sub = _Sub(key_expr, callback, self)
        self.bus._subs.append(sub)
        self.bus._matching.clear()
        self._handles.append(sub)
        return sub

    def declare_token(self, key: str) -> _Token:
        token = _Token(self.bus, key)
        self._handles.append(token)
        self.bus._token_change(key, True)
        return token

    def watch_tokens(self, key_expr: str, callback: TokenCallback) -> _Watch:
        watch = _Watch(key_expr, callback, self)
        self.bus._watches.append(watch)
        self._handles.append(watch)
        now = self.bus.scheduler.clock.now_ns()
        for key in self.bus.alive(key_expr):  # history, as Zenoh's history=True
            callback(key, True, now)
        return watch

    def describe(self) -> str:
        return f"in-memory endpoint {self.name} (simulated time)"

    def close(self) -> None:
        if self.closed:
            return
        for h in self._handles:
            h.close()
        self.closed = True
