"""A node clock shifted by a constant: another host's CLOCK_MONOTONIC, in simulated time.

``ShiftedClock`` reads a base clock plus ``shift_ns``. ``ShiftedSimExecutor`` is a node's
``SimExecutor`` seen through that clock: everything the node reads (``clock``, the times its timers
fire at, the receipt times of its samples) is simulated time + shift, and every time it asks for
(``call_at``) is mapped back — so a lockstep run can give one node a clock offset, as separate
hosts have, deterministically (``harness.run.lockstep.run_lockstep(clock_shift_ns=…)``).
"""

from __future__ import annotations

from typing import Callable

from controller.errors import TransportError
from harness.transport.base import Sample
from harness.transport.clock import Clock
from harness.transport.executor import SampleHandler, SimExecutor, Timer, TimerFn


class ShiftedClock:
    """``base.now_ns() + shift_ns``."""

    def __init__(self, base: Clock, shift_ns: int) -> None:
        self.base = base
        self.shift_ns = int(shift_ns)

    def now_ns(self) -> int:
        return self.base.now_ns() + self.shift_ns


class ShiftedSimExecutor:
    """``inner`` (a SimExecutor) on a clock ``shift_ns`` ahead of simulated time (module docstring)."""

    simulated = True

    def __init__(self, inner: SimExecutor, shift_ns: int) -> None:
        self.inner = inner
        self.shift_ns = int(shift_ns)
        self.clock: Clock = ShiftedClock(inner.clock, shift_ns)
        if self.clock.now_ns() < 0:
            raise TransportError(f"shift_ns={shift_ns}: the shifted clock would read {self.clock.now_ns()} ns (< 0)")

    @property
    def on_stop(self) -> Callable[[], None] | None:
        return self.inner.on_stop

    @on_stop.setter
    def on_stop(self, fn: Callable[[], None] | None) -> None:
        self.inner.on_stop = fn

    @property
    def error(self) -> BaseException | None:
        return self.inner.error

    def call_at(self, t_ns: int, fn: TimerFn) -> Timer:
        shift = self.shift_ns
        return self.inner.call_at(t_ns - shift, lambda now: fn(now + shift))

    def deliver(self, handler: SampleHandler, sample: Sample) -> None:
        self.inner.deliver(handler, Sample(sample.key, sample.payload, sample.t_recv_ns + self.shift_ns))

    def overflowed(self, handler: SampleHandler) -> int:
        return self.inner.overflowed(handler)

    def request_stop(self) -> None:
        self.inner.request_stop()

    @property
    def stopped(self) -> bool:
        return self.inner.stopped

    @property
    def stop_requested(self) -> bool:
        return self.inner.stop_requested
