"""Executors: where a node's timers and deliveries run, in real time or in simulated time.

A node never sleeps, polls or reads a clock: it asks its executor for timers (``call_at``), gets
its subscriptions' samples through ``deliver`` (batched per handler), and reads ``clock``. Two
implementations run the same node code:

- ``RealtimeExecutor`` (one per node process): a single thread that sleeps in ``select`` until
  the next timer or until a sample arrives (a self-pipe written by the transport's callback
  thread), so wake-ups never poll (but for a node that asks to take its samples in batches,
  ``wake_period_ns``: the recorder). ``request_stop`` is safe from any thread and from a signal
  handler (it only sets a flag and writes one byte to the pipe). With ``inline=True`` a sample
  that arrives while the executor is idle (nothing queued, no node code running) is handed to its
  handler at once on the transport's callback thread, without waking the executor thread (a
  thread wake-up is tens of µs in the loop); node code still never runs twice at once: one lock is
  held by whichever thread runs it.
- ``SimScheduler`` + ``SimExecutor`` (lockstep): one event heap for every node of a process,
  ordered by (time, class, insertion): deliveries at an instant come before timers at that instant,
  so a zero-delay message published at t is seen by a timer firing at t. No thread, no sleep:
  simulated time jumps from event to event.
"""

from __future__ import annotations

import collections
import heapq
import itertools
import os
import select
import threading
from typing import Callable, Protocol

from controller.errors import TransportError
from harness.transport.base import Sample
from harness.transport.clock import Clock, MonotonicClock, SimClock

SampleHandler = Callable[[list[Sample]], None]
TimerFn = Callable[[int], None]
"""Called with the current time (ns of the executor's clock)."""


class Timer:
    """A scheduled call; ``cancel()`` stops it from running (idempotent)."""

    __slots__ = ("t_ns", "fn", "cancelled")

    def __init__(self, t_ns: int, fn: TimerFn) -> None:
        self.t_ns = int(t_ns)
        self.fn = fn
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class Executor(Protocol):
    """What a node runs on. ``on_stop`` (set by the node) runs once, on the executor, when a stop
    was requested; after it the executor stops dispatching to this node."""

    clock: Clock
    on_stop: Callable[[], None] | None
    simulated: bool  # simulated time (lockstep): work takes no time there

    def call_at(self, t_ns: int, fn: TimerFn) -> Timer: ...

    def deliver(self, handler: SampleHandler, sample: Sample) -> None: ...

    def request_stop(self) -> None: ...

    @property
    def stopped(self) -> bool: ...


# ============================================================================ real time
class RealtimeExecutor:
    """Single-threaded event loop on CLOCK_MONOTONIC (see the module docstring).

    ``run()`` returns after ``on_stop`` ran (a stop was requested) — or at once if it was
    requested before. Timers fire no earlier than their time; ``call_at`` may be called from node
    code only (handlers, timers, or before ``run``).

    ``inline``: deliver a sample at once on the calling (transport) thread when the executor is
    idle: ``run`` is in its loop, nothing is queued and the node lock is free (taken without
    waiting); else it is queued as always. The handler then gets a batch of one. An exception in
    an inline handler is raised by the executor thread, as if the handler had run there; a timer
    an inline handler schedules before the executor's next wake-up wakes it.

    ``wake_period_ns`` (None: off; not with ``inline``): a delivery does not wake the executor; it
    wakes at least every ``wake_period_ns`` (at most ``MAX_SLEEP_S``; and for its timers, and for a
    stop) and takes what queued meanwhile in one batch — for a node whose samples may wait that long
    (the recorder): each wake-up is a thread switch and a cold pass through the node's code, per
    sample at hundreds of samples per second. A queue half full (``max_pending``) still wakes it at
    once; at a stop, what is queued is handed over before ``on_stop``.
    """

    MAX_SLEEP_S = 1.0
    MAX_PENDING = 10_000
    """Samples queued beyond this (a flood faster than the node drains) push out the oldest, counted
    per handler in ``overflowed``; ``max_pending`` sets it per executor."""

    simulated = False

    def __init__(self, clock: Clock | None = None, inline: bool = False, max_pending: int | None = None,
                 wake_period_ns: int | None = None) -> None:
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        if wake_period_ns is not None and (isinstance(wake_period_ns, bool) or not isinstance(wake_period_ns, int)
                                           or wake_period_ns < 1):
            raise ValueError(f"wake_period_ns = {wake_period_ns!r}: must be an integer >= 1 (or None: off)")
        if wake_period_ns is not None and inline:
            raise ValueError("wake_period_ns and inline exclude each other: a batched node takes nothing inline")
        self.wake_period_s = None if wake_period_ns is None else min(self.MAX_SLEEP_S, wake_period_ns / 1e9)
        if max_pending is not None:
            if isinstance(max_pending, bool) or not isinstance(max_pending, int) or max_pending < 1:
                raise ValueError(f"max_pending = {max_pending!r}: must be an integer >= 1")
            self.MAX_PENDING = max_pending
        self.inline = bool(inline)
        self.inline_deliveries = 0
        """Samples handed over on the transport's thread (``inline``), since construction."""
        self._node_lock = threading.Lock()  # held while node code runs, by whichever thread runs it
        self._gate = threading.Lock()  # inline deliveries decide (inline or queued) one at a time
        self._running = False
        self._inline_error: BaseException | None = None
        self.on_stop: Callable[[], None] | None = None
        self.error: BaseException | None = None
        self._overflow: dict[SampleHandler, int] = {}
        self._heap: list[tuple[int, int, Timer]] = []
        self._seq = itertools.count()
        self._inbox: collections.deque[tuple[SampleHandler, Sample]] = collections.deque()
        self._stop_requested = False
        self._stopped = False
        self._rfd, self._wfd = os.pipe()
        os.set_blocking(self._rfd, False)
        os.set_blocking(self._wfd, False)
        self._closed = False

    # -------------------------------------------------------------- any thread
    def _wake(self) -> None:
        try:
            os.write(self._wfd, b"x")
        except (BlockingIOError, OSError):  # pipe full: already awake; closed: stopping
            pass

    def deliver(self, handler: SampleHandler, sample: Sample) -> None:
        """Queue a sample for ``handler`` (thread-safe: deque append, one byte to the pipe), or with
        ``inline`` hand it over at once when the executor is idle (class docstring)."""
        if self.inline and self._running:
            with self._gate:  # the decision in arrival order: a sample queued first is handed over first
                take = not self._inbox and self._node_lock.acquire(blocking=False)
                if not take:
                    self._enqueue(handler, sample)
                    return
            self._deliver_inline(handler, sample)
            return
        self._enqueue(handler, sample)

    def _enqueue(self, handler: SampleHandler, sample: Sample) -> None:
        if len(self._inbox) >= self.MAX_PENDING:
            try:
                lost_handler, _ = self._inbox.popleft()
                self._overflow[lost_handler] = self._overflow.get(lost_handler, 0) + 1
            except IndexError:
                pass
        self._inbox.append((handler, sample))
        if self.wake_period_s is None or len(self._inbox) >= self.MAX_PENDING // 2:
            self._wake()

    def _deliver_inline(self, handler: SampleHandler, sample: Sample) -> None:
        """Run ``handler([sample])`` here; the caller took the node lock (released here)."""
        try:
            if not self._running or self._stop_requested or self._inline_error is not None:
                return  # stopping or failed: as a queued sample, never handed over
            heap = self._heap
            first = heap[0][0] if heap else None
            self.inline_deliveries += 1
            try:
                handler([sample])
            except BaseException as exc:  # raised by the executor thread (``_loop``)
                self._inline_error = exc
                self._wake()
                return
            if heap and (first is None or heap[0][0] < first):
                self._wake()  # an earlier timer than the one the executor sleeps towards
        finally:
            self._node_lock.release()

    def overflowed(self, handler: SampleHandler) -> int:
        """Samples of ``handler`` pushed out of the queue since the last call (and reset)."""
        return self._overflow.pop(handler, 0)

    def request_stop(self) -> None:
        """Ask the loop to run ``on_stop`` and return (thread- and signal-handler-safe)."""
        self._stop_requested = True
        self._wake()

    @property
    def stopped(self) -> bool:
        return self._stopped

    @property
    def stop_requested(self) -> bool:
        return self._stop_requested

    # -------------------------------------------------------------- executor thread
    def call_at(self, t_ns: int, fn: TimerFn) -> Timer:
        timer = Timer(t_ns, fn)
        heapq.heappush(self._heap, (timer.t_ns, next(self._seq), timer))
        return timer

    def _drain(self) -> None:
        try:
            while os.read(self._rfd, 4096):
                pass
        except (BlockingIOError, OSError):
            pass
        if not self._inbox:
            return
        batches: dict[SampleHandler, list[Sample]] = {}
        while self._inbox:
            handler, sample = self._inbox.popleft()
            batches.setdefault(handler, []).append(sample)
        for handler, samples in batches.items():
            if self._stop_requested and self.wake_period_s is None:
                return  # (batched: what was taken from the queue is handed over, stop or not)
            handler(samples)

    def run(self) -> None:
        """Dispatch deliveries and timers until a stop is requested; then run ``on_stop``."""
        clock = self.clock
        heap = self._heap
        try:
            self._loop(clock, heap)
        except BaseException as exc:
            self.error = exc
            raise
        finally:
            self._finish()

    def _loop(self, clock: Clock, heap: list[tuple[int, int, Timer]]) -> None:
        lock = self._node_lock
        self._running = True
        while not self._stop_requested:
            with lock:  # node code runs on this thread now: no inline delivery meanwhile
                try:
                    timeout = self._turn(clock, heap)
                except BaseException:
                    self._running = False  # failed: nothing more is handed over inline before on_stop
                    raise
                if timeout is None:
                    continue
            if timeout > 0.0:
                select.select([self._rfd], [], [], timeout)
        with lock:  # an inline handler still running (it asked for the stop, then failed) finishes first
            if self._inline_error is not None:  # failed inline, then a stop came before this thread woke
                raise self._inline_error
            if self.wake_period_s is not None:
                self._drain()  # batched: what waited for the next wake-up is handed over before on_stop

    def _turn(self, clock: Clock, heap: list[tuple[int, int, Timer]]) -> float | None:
        """One pass of the loop, under the node lock: queued samples, then due timers. Returns the time
        to sleep (s; 0.0 when a stop was requested) or None to go round again at once (more queued)."""
        if self._inline_error is not None:
            raise self._inline_error
        self._drain()
        while heap and not self._stop_requested:
            now = clock.now_ns()
            if heap[0][0] > now:
                break
            timer = heapq.heappop(heap)[2]
            if not timer.cancelled:
                timer.fn(now)
        if self._stop_requested:
            return 0.0
        if self._inbox:
            return None
        timeout = self.MAX_SLEEP_S if self.wake_period_s is None else self.wake_period_s
        if heap:
            timeout = min(timeout, max(0.0, (heap[0][0] - clock.now_ns()) / 1e9))
        return timeout

    def _finish(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        with self._node_lock:  # an inline handler running now finishes first; none starts after
            self._running = False
            try:
                if self.on_stop is not None:
                    self.on_stop()
            finally:
                self.close()

    def close(self) -> None:
        """Release the pipe (idempotent; after ``run`` returned)."""
        if self._closed:
            return
        self._closed = True
        for fd in (self._rfd, self._wfd):
            try:
                os.close(fd)
            except OSError:
                pass


# ============================================================================ simulated time
_DELIVERY, _TIMER = 0, 1


class SimScheduler:
    """The event heap of a lockstep run: every node's timers and every message delivery.

    Events are ordered by (t_ns, class, rank, insertion order): deliveries (class 0) before timers
    (class 1) at the same instant, and timers at one instant in the order the executors were
    created (their rank: producers first — the plant's sensing instant before the controller's
    sample at the same instant). ``run_until(t)`` processes every event with time <= t and leaves
    the clock at t.
    """

    def __init__(self, clock: SimClock | None = None) -> None:
        self.clock = clock if clock is not None else SimClock()
        self._heap: list[tuple[int, int, int, int, Timer]] = []
        self._seq = itertools.count()
        self._ranks = itertools.count()
        self.events = 0
        self.failed = 0
        """Executors of this scheduler whose node failed (``SimExecutor.error`` set)."""

    def call_at(self, t_ns: int, fn: TimerFn, delivery: bool = False, rank: int = 0) -> Timer:
        if t_ns < self.clock.now_ns():
            raise TransportError(f"t_ns={t_ns}: cannot schedule in the simulated past (now {self.clock.now_ns()})")
        timer = Timer(t_ns, fn)
        cls = _DELIVERY if delivery else _TIMER
        heapq.heappush(self._heap, (timer.t_ns, cls, 0 if delivery else rank, next(self._seq), timer))
        return timer

    def executor(self) -> "SimExecutor":
        """A new node view; its timers rank after those of every executor created before it."""
        return SimExecutor(self, next(self._ranks))

    def next_time_ns(self) -> int | None:
        while self._heap and self._heap[0][4].cancelled:
            heapq.heappop(self._heap)
        return self._heap[0][0] if self._heap else None

    def run_until(self, t_end_ns: int, stop: Callable[[], bool] | None = None) -> None:
        """Process every event up to and including ``t_end_ns`` (or until ``stop()`` is true)."""
        heap = self._heap
        clock = self.clock
        while heap and heap[0][0] <= t_end_ns:
            if stop is not None and stop():
                return
            t, _, _, _, timer = heapq.heappop(heap)
            if timer.cancelled:
                continue
            clock.advance_to(t)
            self.events += 1
            timer.fn(t)
        if t_end_ns > clock.now_ns():
            clock.advance_to(t_end_ns)


class SimExecutor:
    """One node's view of a SimScheduler: its timers, its deliveries, its stop."""

    simulated = True

    def __init__(self, scheduler: SimScheduler, rank: int = 0) -> None:
        self.scheduler = scheduler
        self.rank = rank
        self.clock: Clock = scheduler.clock
        self.on_stop: Callable[[], None] | None = None
        self.error: BaseException | None = None
        self._stopped = False
        self._stop_requested = False

    def overflowed(self, handler: SampleHandler) -> int:
        """Deliveries are never queued in simulated time: nothing overflows."""
        return 0

    def call_at(self, t_ns: int, fn: TimerFn) -> Timer:
        now = self.clock.now_ns()
        return self.scheduler.call_at(max(t_ns, now), self._guard(fn), rank=self.rank)

    def _guard(self, fn: TimerFn) -> TimerFn:
        def run(now: int) -> None:
            if not self._stopped:
                try:
                    fn(now)
                except Exception as exc:  # the node failed: stop it, as its process would exit
                    self._fail(exc)

        return run

    def _fail(self, exc: Exception) -> None:
        self._set_error(exc)
        self.request_stop()

    def _set_error(self, exc: BaseException) -> None:
        """The node's first error (the scheduler counts the executors that have one)."""
        if self.error is None:
            self.error = exc
            self.scheduler.failed += 1

    def deliver(self, handler: SampleHandler, sample: Sample) -> None:
        """Called by the memory transport at the sample's arrival time: hand it over at once."""
        if not self._stopped and not self._stop_requested:
            try:
                handler([sample])
            except Exception as exc:
                self._fail(exc)

    def request_stop(self) -> None:
        if self._stop_requested:
            return
        self._stop_requested = True
        self.scheduler.call_at(self.clock.now_ns(), lambda now: self._finish(), rank=self.rank)

    def _finish(self) -> None:
        if self._stopped:
            return
        try:
            if self.on_stop is not None:
                self.on_stop()
        except Exception as exc:
            self._set_error(exc)
        finally:
            self._stopped = True

    @property
    def stopped(self) -> bool:
        return self._stopped

    @property
    def stop_requested(self) -> bool:
        return self._stop_requested
