"""Executors: real-time dispatch (timers, batched deliveries, stop, overflow) and simulated-time order."""

from __future__ import annotations

import threading

import pytest

from controller.errors import TransportError
from harness.transport.base import Sample
from harness.transport.clock import SimClock
from harness.transport.executor import RealtimeExecutor, SimScheduler


def test_realtime_timers_run_in_time_order_and_never_early() -> None:
    ex = RealtimeExecutor()
    now = ex.clock.now_ns()
    fired: list[tuple[str, int, int]] = []
    for name, dt in (("c", 30_000_000), ("a", 10_000_000), ("b", 20_000_000)):
        ex.call_at(now + dt, lambda t, n=name, due=now + dt: fired.append((n, due, t)))
    ex.call_at(now + 40_000_000, lambda t: ex.request_stop())
    cancelled = ex.call_at(now + 15_000_000, lambda t: fired.append(("x", 0, t)))
    cancelled.cancel()
    stopped: list[bool] = []
    ex.on_stop = lambda: stopped.append(True)
    ex.run()
    assert [n for n, _, _ in fired] == ["a", "b", "c"]
    assert all(t >= due for _, due, t in fired)  # never early (lateness is not asserted)
    assert stopped == [True] and ex.stopped


def test_realtime_deliveries_from_another_thread_are_batched_per_handler() -> None:
    ex = RealtimeExecutor()
    batches: list[list[bytes]] = []
    other: list[bytes] = []

    def handler(samples: list[Sample]) -> None:
        batches.append([s.payload for s in samples])
        if sum(len(b) for b in batches) == 100:
            ex.request_stop()

    def feed() -> None:
        for i in range(100):
            ex.deliver(handler, Sample("k", str(i).encode(), i))
        ex.deliver(lambda s: other.extend(x.payload for x in s), Sample("o", b"z", 0))

    t = threading.Thread(target=feed)
    t.start()
    ex.run()
    t.join()
    got = [p for b in batches for p in b]
    assert got == [str(i).encode() for i in range(100)]  # every sample, in order


def test_the_queue_bound_is_set_per_executor_and_the_recorders_is_far_larger() -> None:
    from harness.nodes.recorder import RECORDER_MAX_PENDING, RecorderNode

    ex = RealtimeExecutor(max_pending=3)
    seen: list[bytes] = []
    for i in range(5):
        ex.deliver(lambda samples: seen.extend(s.payload for s in samples), Sample("k", bytes([i]), i))
    assert sum(ex._overflow.values()) == 2
    ex.close()
    default = RealtimeExecutor()
    assert default.MAX_PENDING == 10_000
    default.close()
    for bad in (0, -1, 2.5, True, "10"):
        with pytest.raises(ValueError, match="max_pending"):
            RealtimeExecutor(max_pending=bad)  # type: ignore[arg-type]
    # a recorder starved of CPU by the real-time loop holds ~20 s of a 1 kHz run instead of losing it
    assert RecorderNode.max_pending == RECORDER_MAX_PENDING >= 20 * RealtimeExecutor.MAX_PENDING


def _pipe_has_a_byte(ex: RealtimeExecutor) -> bool:
    import os
    try:
        return bool(os.read(ex._rfd, 4096))
    except BlockingIOError:
        return False


def test_with_a_wake_period_a_sample_waits_for_the_executor_and_none_is_lost() -> None:
    from harness.nodes.recorder import RECORDER_WAKE_PERIOD_NS, RecorderNode

    small = RealtimeExecutor(wake_period_ns=2_000_000, max_pending=8)
    small.deliver(lambda samples: None, Sample("k", b"\x00", 0))
    assert not _pipe_has_a_byte(small)  # queued without waking the executor
    for i in range(1, 4):
        small.deliver(lambda samples: None, Sample("k", bytes([i]), i))
    assert _pipe_has_a_byte(small)  # a queue half full (4 of 8) wakes it at once
    small.close()

    ex = RealtimeExecutor(wake_period_ns=2_000_000)
    seen: list[bytes] = []

    def handler(samples: list[Sample]) -> None:
        seen.extend(s.payload for s in samples)
        if len(seen) == 200:
            ex.request_stop()

    def feed() -> None:
        for i in range(200):
            ex.deliver(handler, Sample("k", str(i).encode(), i))

    ex.call_at(ex.clock.now_ns() + 60_000_000_000, lambda t: ex.request_stop())  # a hang ends the test, not CI
    t = threading.Thread(target=feed)
    t.start()
    ex.run()  # no timer due: the executor still wakes every 2 ms and takes the queue
    t.join()
    ex.close()
    assert seen == [str(i).encode() for i in range(200)]
    idle = RealtimeExecutor(wake_period_ns=2_000_000)
    idle.call_at(idle.clock.now_ns() + 60_000_000_000, lambda t: None)
    assert idle._turn(idle.clock, idle._heap) == pytest.approx(0.002)  # the sleep, capped by the period
    idle.close()
    for bad in (0, -5, 1.5, True):
        with pytest.raises(ValueError, match="wake_period_ns"):
            RealtimeExecutor(wake_period_ns=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="inline"):
        RealtimeExecutor(wake_period_ns=1_000_000, inline=True)
    assert RecorderNode.wake_period_ns == RECORDER_WAKE_PERIOD_NS and not RecorderNode.realtime  # never inline


def test_with_a_wake_period_a_stop_hands_over_what_is_queued_before_on_stop() -> None:
    ex = RealtimeExecutor(wake_period_ns=50_000_000)
    order: list[str] = []

    def handler(samples: list[Sample]) -> None:
        order.extend(s.payload.decode() for s in samples)

    def stop_handler(samples: list[Sample]) -> None:  # in the pass, before handler's batch: queue one more, stop
        order.append("stop")
        ex.deliver(handler, Sample("k", b"late", 0))
        ex.request_stop()

    ex.deliver(stop_handler, Sample("s", b"", 0))
    for i in range(5):
        ex.deliver(handler, Sample("k", str(i).encode(), i))
    ex.on_stop = lambda: order.append("on_stop")
    ex.run()
    # the batch taken in the stopping pass, then what was queued after it, all before on_stop
    assert order == ["stop", "0", "1", "2", "3", "4", "late", "on_stop"], order
    plain = RealtimeExecutor()  # without a wake period a stop still ends dispatching at once, as ever
    seen: list[str] = []
    plain.deliver(lambda s: (seen.append("stop"), plain.request_stop()), Sample("s", b"", 0))
    plain.deliver(lambda s: seen.append("after"), Sample("k", b"", 0))
    plain.run()
    assert seen == ["stop"]


def test_realtime_queue_is_bounded_and_counts_overflow_per_handler() -> None:
    ex = RealtimeExecutor()
    ex.MAX_PENDING = 5
    seen: list[bytes] = []

    def handler(samples: list[Sample]) -> None:
        seen.extend(s.payload for s in samples)

    for i in range(8):
        ex.deliver(handler, Sample("k", bytes([i]), i))
    assert ex.overflowed(handler) == 3 and ex.overflowed(handler) == 0
    ex.call_at(ex.clock.now_ns(), lambda t: ex.request_stop())
    ex.run()
    assert seen == [bytes([i]) for i in range(3, 8)]


def test_request_stop_before_run_still_runs_on_stop_once() -> None:
    ex = RealtimeExecutor()
    calls: list[int] = []
    ex.on_stop = lambda: calls.append(1)
    ex.request_stop()
    ex.run()
    ex.close()
    assert calls == [1]


def test_an_error_in_a_timer_runs_on_stop_and_propagates() -> None:
    ex = RealtimeExecutor()
    seen: list[BaseException | None] = []
    ex.on_stop = lambda: seen.append(ex.error)

    def boom(t: int) -> None:
        raise TransportError("boom")

    ex.call_at(ex.clock.now_ns(), boom)
    with pytest.raises(TransportError, match="boom"):
        ex.run()
    assert isinstance(seen[0], TransportError)


def test_sim_order_deliveries_before_timers_and_ranks_at_one_instant() -> None:
    sched = SimScheduler(SimClock(1000))
    producer, consumer = sched.executor(), sched.executor()
    order: list[str] = []
    # the consumer's timer was scheduled first, yet the producer's timer and the delivery it makes
    # at the same instant come before it
    consumer.call_at(2000, lambda t: order.append("consumer timer"))

    def produce(t: int) -> None:
        order.append("producer timer")
        sched.call_at(t, lambda now: order.append("delivery"), delivery=True)

    producer.call_at(2000, produce)
    sched.run_until(3000)
    assert order == ["producer timer", "delivery", "consumer timer"]
    assert sched.clock.now_ns() == 3000


def test_sim_time_never_goes_back_and_a_failing_node_stops_alone() -> None:
    sched = SimScheduler(SimClock(1000))
    sched.run_until(5000)
    with pytest.raises(TransportError, match="simulated past"):
        sched.call_at(4000, lambda t: None)
    bad, good = sched.executor(), sched.executor()
    ticks: list[int] = []
    bad.on_stop = lambda: ticks.append(-1)
    bad.call_at(6000, lambda t: (_ for _ in ()).throw(TransportError("node failed")))
    for k in range(3):
        good.call_at(6000 + k * 100, lambda t: ticks.append(t))
    sched.run_until(10_000)
    assert isinstance(bad.error, TransportError) and bad.stopped
    assert ticks == [-1, 6000, 6100, 6200]  # the failed node stops at once, before the other node's timer
    assert good.error is None and not good.stopped


# ----------------------------------------------------------------------------- inline delivery
def _start(ex: RealtimeExecutor) -> threading.Thread:
    """Run ``ex`` on a thread of its own; return once its loop runs (a timer it fired says so)."""
    looping = threading.Event()
    ex.call_at(ex.clock.now_ns(), lambda t: looping.set())
    t = threading.Thread(target=ex.run, daemon=True)
    t.start()
    assert looping.wait(10.0)
    return t


def _start_catching(ex: RealtimeExecutor) -> tuple[threading.Thread, list[BaseException]]:
    """``_start``, keeping the TransportError ``run`` raises (the list fills when it does)."""
    raised: list[BaseException] = []

    def run() -> None:
        try:
            ex.run()
        except TransportError as exc:
            raised.append(exc)

    looping = threading.Event()
    ex.call_at(ex.clock.now_ns(), lambda t: looping.set())
    loop = threading.Thread(target=run, daemon=True)
    loop.start()
    assert looping.wait(10.0)
    return loop, raised


def test_inline_delivery_runs_on_the_callers_thread_when_idle() -> None:
    ex = RealtimeExecutor(inline=True)
    ex.deliver(lambda s: None, Sample("k", b"before", 0))  # before run: queued, not inline
    assert ex.inline_deliveries == 0
    loop = _start(ex)
    seen: list[tuple[list[bytes], str]] = []

    def handler(samples: list[Sample]) -> None:
        seen.append(([s.payload for s in samples], threading.current_thread().name))

    feeder = threading.Thread(target=lambda: [ex.deliver(handler, Sample("k", bytes([i]), i)) for i in range(5)],
                              name="feeder")
    feeder.start()
    feeder.join(10.0)
    ex.request_stop()
    loop.join(10.0)
    assert seen == [([bytes([i])], "feeder") for i in range(5)]  # one by one, on the transport's thread
    assert ex.inline_deliveries == 5


def test_queue_mode_always_delivers_on_the_executor_thread() -> None:
    ex = RealtimeExecutor(inline=False)
    loop = _start(ex)
    names: list[str] = []
    done = threading.Event()

    def handler(samples: list[Sample]) -> None:
        names.extend(threading.current_thread().name for _ in samples)
        if len(names) == 3:
            done.set()

    feeder = threading.Thread(target=lambda: [ex.deliver(handler, Sample("k", b"x", 0)) for _ in range(3)],
                              name="feeder")
    feeder.start()
    assert done.wait(10.0)
    ex.request_stop()
    loop.join(10.0)
    assert names == [loop.name] * 3 and ex.inline_deliveries == 0


def test_inline_delivery_never_runs_beside_node_code_and_keeps_the_order() -> None:
    """A sample arriving while a timer runs is queued and handed over after it, on the executor thread."""
    ex = RealtimeExecutor(inline=True)
    loop = _start(ex)
    busy = threading.Event()
    release = threading.Event()
    inside = [0]
    overlaps: list[int] = []
    got: list[tuple[bytes, str]] = []

    def enter() -> None:
        inside[0] += 1
        if inside[0] > 1:
            overlaps.append(inside[0])

    def slow_timer(t: int) -> None:
        enter()
        busy.set()
        release.wait(10.0)  # node code running: the feeder's samples must wait for it
        inside[0] -= 1

    two = threading.Event()

    def handler(samples: list[Sample]) -> None:
        enter()
        got.extend((s.payload, threading.current_thread().name) for s in samples)
        inside[0] -= 1
        if len(got) == 2:
            two.set()
        if len(got) == 3:
            ex.request_stop()

    ex.call_at(ex.clock.now_ns(), slow_timer)  # from the test thread before the loop wakes: it sleeps 1 s at most
    ex._wake()
    assert busy.wait(10.0)
    for i in range(2):
        ex.deliver(handler, Sample("k", bytes([i]), i))  # node code running: queued
    release.set()
    assert two.wait(10.0)
    ex.deliver(handler, Sample("k", bytes([2]), 2))  # idle again: inline (or queued if it races the drain's end)
    loop.join(10.0)
    assert not loop.is_alive()
    assert [p for p, _ in got] == [b"\x00", b"\x01", b"\x02"] and overlaps == []
    assert [n for _, n in got[:2]] == [loop.name] * 2


def test_an_error_in_an_inline_handler_is_raised_by_run_after_on_stop() -> None:
    ex = RealtimeExecutor(inline=True)
    seen: list[BaseException | None] = []
    ex.on_stop = lambda: seen.append(ex.error)
    loop, raised = _start_catching(ex)

    def bad(samples: list[Sample]) -> None:
        raise TransportError("inline boom")

    ex.deliver(bad, Sample("k", b"x", 0))
    loop.join(10.0)
    assert [str(e) for e in raised] == ["inline boom"] and isinstance(seen[0], TransportError)
    assert ex.inline_deliveries == 1


def test_a_timer_an_inline_handler_schedules_wakes_the_sleeping_executor() -> None:
    ex = RealtimeExecutor(inline=True)
    ex.MAX_SLEEP_S = 120.0
    ex.call_at(ex.clock.now_ns() + 120_000_000_000, lambda t: None)  # the executor sleeps towards this
    loop = _start(ex)
    fired = threading.Event()

    def handler(samples: list[Sample]) -> None:
        ex.call_at(ex.clock.now_ns(), lambda t: fired.set())  # no stop request: only the wake can run it

    ex.deliver(handler, Sample("k", b"x", 0))
    assert ex.inline_deliveries == 1
    assert fired.wait(30.0)  # without the wake it would fire after the 120 s sleep
    ex.request_stop()
    loop.join(10.0)


def test_an_inline_error_followed_at_once_by_a_stop_is_still_raised() -> None:
    """The handler asks for a stop, then fails: run() raises its error (as on the executor thread)."""
    ex = RealtimeExecutor(inline=True)
    loop, raised = _start_catching(ex)

    def stop_then_fail(samples: list[Sample]) -> None:
        ex.request_stop()
        raise TransportError("failed after asking for a stop")

    ex.deliver(stop_then_fail, Sample("k", b"x", 0))
    loop.join(10.0)
    assert [str(e) for e in raised] == ["failed after asking for a stop"] and ex.error is raised[0]


def test_after_a_timer_failed_nothing_is_handed_over_inline_before_on_stop() -> None:
    ran: list[str] = []

    class Probe(RealtimeExecutor):
        def _finish(self) -> None:  # the window between the failure and on_stop: a sample arrives
            feeder = threading.Thread(target=lambda: self.deliver(lambda s: ran.append("handler"), Sample("k", b"x", 0)))
            feeder.start()
            feeder.join(10.0)
            super()._finish()

    ex = Probe(inline=True)
    ex.on_stop = lambda: ran.append("on_stop")

    def boom(t: int) -> None:
        raise TransportError("timer failed")

    ex.call_at(ex.clock.now_ns(), boom)
    with pytest.raises(TransportError, match="timer failed"):
        ex.run()
    assert ran == ["on_stop"]
