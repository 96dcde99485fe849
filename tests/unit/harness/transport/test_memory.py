"""The in-memory transport: key expressions, delivery at simulated times, delay hooks, tokens."""

from __future__ import annotations

import pytest

from controller.errors import TransportError
from harness.transport.executor import SimScheduler
from harness.transport.memory import MemoryBus, key_matches
from harness.wire.topics import Qos


@pytest.mark.parametrize("expr, key, ok", [
    ("hil/r/**", "hil/r/sensors/wheels", True),
    ("hil/r/**", "hil/r", True),
    ("hil/r/*", "hil/r/events", True),
    ("hil/r/*", "hil/r/stats/plant", False),
    ("hil/r/stats/*", "hil/r/stats/plant", True),
    ("hil/r/alive/orchestrator", "hil/r/alive/orchestrator", True),
    ("hil/q/**", "hil/r/events", False),
])
def test_key_expressions(expr: str, key: str, ok: bool) -> None:
    assert key_matches(expr, key) is ok


def test_puts_arrive_at_their_simulated_time_including_the_publishers_own() -> None:
    sched = SimScheduler()
    delays = {"hil/r/cmd": [5_000_000], "hil/r/lossy": [], "hil/r/dup": [1_000, 2_000]}
    bus = MemoryBus(sched, delay=lambda origin, key, t, size: [t + d for d in delays.get(key, [0])])
    a, b = bus.transport("a"), bus.transport("b")
    got: list[tuple[str, str, bytes, int]] = []
    a.subscribe("hil/r/**", lambda s: got.append(("a", s.key, s.payload, s.t_recv_ns)))
    b.subscribe("hil/r/cmd", lambda s: got.append(("b", s.key, s.payload, s.t_recv_ns)))
    t0 = sched.clock.now_ns()
    a.publisher("hil/r/cmd", Qos.CONTROL).put(b"x")
    a.publisher("hil/r/lossy", Qos.CONTROL).put(b"gone")
    a.publisher("hil/r/dup", Qos.CONTROL).put(b"twice")
    sched.run_until(t0 + 10_000_000)
    assert ("a", "hil/r/cmd", b"x", t0 + 5_000_000) in got and ("b", "hil/r/cmd", b"x", t0 + 5_000_000) in got
    assert not any(p == b"gone" for _, _, p, _ in got)
    assert [t for who, k, p, t in got if p == b"twice"] == [t0 + 1_000, t0 + 2_000]


def test_tokens_history_and_loss_and_closed_endpoints() -> None:
    sched = SimScheduler()
    bus = MemoryBus(sched)
    a, b = bus.transport("a"), bus.transport("b")
    token = a.declare_token("hil/r/alive/plant")
    seen: list[tuple[str, bool]] = []
    b.watch_tokens("hil/r/alive/*", lambda k, alive, t: seen.append((k, alive)))
    assert seen == [("hil/r/alive/plant", True)]  # history
    token.close()
    token.close()
    assert seen[-1] == ("hil/r/alive/plant", False) and len(seen) == 2
    pub = a.publisher("hil/r/x", Qos.CONTROL)
    a.close()
    with pytest.raises(TransportError, match="closed"):
        pub.put(b"late")


def test_a_probe_is_heard_while_another_endpoints_subscriber_of_its_key_is_open() -> None:
    bus = MemoryBus(SimScheduler())
    a, b = bus.transport("a"), bus.transport("b")
    probe = a.probe("hil/r/stats/a")
    a.subscribe("hil/r/**", lambda s: None)
    assert not probe.heard()  # its own endpoint's subscriber does not count
    sub = b.subscribe("hil/r/**", lambda s: None)
    assert probe.heard()
    sub.close()
    assert not probe.heard()
    b.subscribe("hil/r/events", lambda s: None)
    assert not probe.heard()  # another key
    b.subscribe("hil/r/stats/*", lambda s: None)
    assert probe.heard()
    probe.close()
    assert not probe.heard()  # closed: heard by nobody


def test_subscribers_of_a_put_get_it_in_subscription_order_before_later_puts_and_timers() -> None:
    """One put, several subscribers: each gets it once, in the order they subscribed, before a put made
    while delivering it and before a timer at that instant; a subscription closed before the delivery
    gets nothing; one made after the put does not get it."""
    sched = SimScheduler()
    bus = MemoryBus(sched)
    a, b, c = bus.transport("a"), bus.transport("b"), bus.transport("c")
    got: list[tuple[str, bytes]] = []
    pub = a.publisher("hil/r/x", Qos.CONTROL)

    def on_a(s) -> None:
        got.append(("a", s.payload))
        if s.payload == b"1":
            pub.put(b"2")  # during the first delivery: after every subscriber of "1"

    a.subscribe("hil/r/**", on_a)
    b.subscribe("hil/r/x", lambda s: got.append(("b", s.payload)))
    closed = c.subscribe("hil/r/x", lambda s: got.append(("c", s.payload)))
    now = sched.clock.now_ns()
    sched.call_at(now, lambda t: got.append(("timer", b"")))
    pub.put(b"1")
    closed.close()
    c.subscribe("hil/r/*", lambda s: got.append(("c2", s.payload)))
    sched.run_until(now)
    assert got == [("a", b"1"), ("b", b"1"), ("a", b"2"), ("b", b"2"), ("c2", b"2"), ("timer", b"")]


def test_a_stop_between_the_subscribers_of_one_put_holds_the_rest_back() -> None:
    """The scheduler's stop check runs between the subscribers of one put (the lockstep run stops at a
    node's failure before the next subscriber's handler runs), and the rest follow when it resumes."""
    sched = SimScheduler()
    bus = MemoryBus(sched, delay=lambda origin, key, t, size: [t, t])  # two copies, one instant
    a, b = bus.transport("a"), bus.transport("b")
    got: list[str] = []
    failed: list[bool] = []

    def first(s) -> None:
        got.append("a")
        failed.append(True)

    a.subscribe("hil/r/x", first)
    b.subscribe("hil/r/x", lambda s: got.append("b"))
    a.publisher("hil/r/x", Qos.CONTROL).put(b"1")
    now = sched.clock.now_ns()
    sched.run_until(now, stop=lambda: bool(failed))
    assert got == ["a"]
    sched.run_until(now)
    assert got == ["a", "b", "a", "b"]
