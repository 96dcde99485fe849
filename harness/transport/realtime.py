"""Real-time scheduling of a node process: SCHED_FIFO at ``transport.realtime_priority`` and mlockall, and
optionally a CPU wake-up latency limit (``transport.cpu_latency_us``).

``request_realtime(priority)`` asks the kernel for both and returns what the process actually got
(``harness.wire.messages.Scheduling``), never raising: where a step is not permitted (EPERM
without CAP_SYS_NICE / CAP_IPC_LOCK, RLIMIT_RTPRIO or RLIMIT_MEMLOCK too low, a container
without the capability) or not available (no ``os.sched_setscheduler``, no libc) the process
keeps its normal scheduling and the result says why (``reason``). Priority 0 asks for nothing.

``sched_setscheduler(0, …)`` applies to the calling thread; threads created after it inherit
the policy. The node runner calls it first thing in the node process, before the Zenoh session
opens, so Zenoh's receive threads (the start of the command path) run at the same priority as the
executor thread. Every thread of a node sleeps in a system call between messages, so a FIFO
node does not starve the machine; the kernel's RT throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) is left as it is, on purpose.
The orchestrator and the recorder never call this.

CPU latency (``CpuLatencyRequest``, off by default): a PM QoS request on ``/dev/cpu_dma_latency``,
as ``cyclictest`` makes one — while a process holds the device open with a limit written to it, the
kernel's cpuidle governors choose only idle states that wake within the limit; at 0 an idle CPU
polls instead of halting. In a virtual machine a halted vCPU is woken by the host (an interrupt
injected, the vCPU scheduled again), which is the largest part of a message's hop between two
processes that were idle; polling removes it. The request is the whole machine's (every CPU polls,
drawing power, a VM's vCPUs spinning on their host) for as long as any process holds it, and ends
with the process: the kernel drops it when the file is closed, a crash included.

The premise "a node sleeps between messages" fails when a loop cannot keep up (on two cores a
1 kHz loop kept each node 70–90 % busy): at SCHED_FIFO it then leaves the orchestrator, the
collector and every other process the few percent the RT throttling guarantees, so a run could not
even be stopped. ``CpuBudget`` watches a node's process CPU time: above ``CPU_BUDGET`` (70 %) of one
CPU over a ``BUDGET_WINDOW_NS`` (3 s) window the node gives real-time scheduling up (``demote``: every
thread back to SCHED_OTHER) and reports why.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import struct
import time
from typing import Callable

from controller.errors import ConfigError
from harness.wire.messages import Scheduling

MCL_CURRENT = 1
MCL_FUTURE = 2
"""mlockall flags (Linux, <sys/mman.h>): lock the pages mapped now and those mapped later."""

MAX_PRIORITY = 99
"""SCHED_FIFO priorities are 1..99 on Linux (``sched_get_priority_max(SCHED_FIFO)``)."""


def _policy_name(policy: int) -> str:
    for name in ("SCHED_FIFO", "SCHED_RR", "SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE"):
        if getattr(os, name, None) == policy:
            return name
    return f"policy {policy}"


def _why(exc: OSError, what: str) -> str:
    if exc.errno == errno.EPERM:
        return f"{what} not permitted (EPERM: needs CAP_SYS_NICE/CAP_IPC_LOCK or a higher rlimit)"
    if exc.errno == errno.ENOMEM:
        return f"{what} refused (ENOMEM: RLIMIT_MEMLOCK too low)"
    return f"{what} failed ({errno.errorcode.get(exc.errno or 0, exc.errno)}: {exc.strerror})"


def _libc_mlockall(flags: int) -> None:
    """mlockall(flags) through libc; OSError (with errno) when it fails or libc is not found."""
    name = ctypes.util.find_library("c")
    if name is None:
        raise OSError(errno.ENOSYS, "libc not found")
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(ctypes.c_int(flags)) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def _current(requested: int, mlocked: bool, reason: str | None, cpu_latency_us: int | None = None) -> Scheduling:
    """What the calling thread has now (its policy and priority as the kernel reports them)."""
    try:
        policy = _policy_name(os.sched_getscheduler(0))
        priority = int(os.sched_getparam(0).sched_priority)
    except (AttributeError, OSError):
        policy, priority = "unknown", 0
    return Scheduling(policy=policy, priority=priority, requested_priority=requested, mlocked=mlocked, reason=reason,
                      cpu_latency_us=cpu_latency_us)


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
"""The PM QoS CPU latency device (Linux): an open file holding a limit, in µs, written as a 32-bit int."""

MAX_CPU_LATENCY_US = 2_000_000_000
"""The largest limit the device takes (PM_QOS_DEFAULT_VALUE is 2e9 µs: no limit)."""


class CpuLatencyRequest:
    """A PM QoS CPU wake-up latency limit, held while this object is open (see the module docstring).

    ``open()`` writes ``limit_us`` to ``path`` (default ``CPU_LATENCY_DEVICE``), reads the machine's
    target back (it must not exceed the limit) and keeps the file open; it returns None when the limit
    is held, else why not (never raises: a missing device, EACCES without root, a kernel that ignores
    the write), and keeps that answer in ``why``. ``close()`` gives the limit up (idempotent; the
    kernel also drops it when the process ends). A context manager."""

    def __init__(self, limit_us: int, path: str | None = None) -> None:
        if isinstance(limit_us, bool) or not isinstance(limit_us, int) or not 0 <= limit_us <= MAX_CPU_LATENCY_US:
            raise ConfigError("cpu_latency_us", limit_us, f"must be an integer 0..{MAX_CPU_LATENCY_US} µs")
        self.limit_us = limit_us
        self.path = CPU_LATENCY_DEVICE if path is None else path
        self.why: str | None = None
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def open(self) -> str | None:
        if self._fd is None:
            self.why = self._open()
        return self.why

    def _open(self) -> str | None:
        what = f"CPU latency limit {self.limit_us} us ({self.path})"
        try:
            fd = os.open(self.path, os.O_RDWR)
        except OSError as exc:
            if exc.errno == errno.ENOENT:
                return f"{what} not available (no such device: a kernel without PM QoS, or not Linux)"
            if exc.errno in (errno.EACCES, errno.EPERM):
                return f"{what} not permitted ({errno.errorcode.get(exc.errno, exc.errno)}: the device is root's)"
            return f"{what} failed ({errno.errorcode.get(exc.errno or 0, exc.errno)}: {exc.strerror})"
        try:
            os.write(fd, struct.pack("=i", self.limit_us))  # exactly 4 bytes: the kernel takes them as an s32
            back = os.pread(fd, 4, 0)  # the machine's target now: the smallest limit of every holder
        except OSError as exc:
            os.close(fd)
            return f"{what} refused ({errno.errorcode.get(exc.errno or 0, exc.errno)}: {exc.strerror})"
        target = struct.unpack("=i", back)[0] if len(back) == 4 else None
        if target is not None and target > self.limit_us:
            os.close(fd)
            return f"{what} ignored: the kernel's target reads {target} us after the write"
        self._fd = fd
        return None

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> "CpuLatencyRequest":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def request_realtime(priority: int, mlockall: Callable[[int], None] = _libc_mlockall,
                     cpu_latency: CpuLatencyRequest | None = None) -> Scheduling:
    """Ask for SCHED_FIFO at ``priority`` (1..99) and mlockall(MCL_CURRENT | MCL_FUTURE); 0: ask nothing.
    ``cpu_latency``: a CPU latency request to open too (held by the caller's object until it closes it),
    whatever the priority.

    Never raises on a refusal: the returned ``Scheduling`` says what the thread got and, when it
    is less than asked, why (several reasons joined by "; "). ``mlockall`` is replaceable for tests.
    """
    latency_why = None if cpu_latency is None else cpu_latency.open()
    latency_us = cpu_latency.limit_us if cpu_latency is not None and cpu_latency.held else None
    if priority <= 0:
        return _current(0, False, "; ".join(r for r in ("off (transport.realtime_priority = 0)", latency_why) if r),
                        latency_us)
    reasons: list[str] = [] if latency_why is None else [latency_why]
    setscheduler = getattr(os, "sched_setscheduler", None)
    fifo = getattr(os, "SCHED_FIFO", None)
    if setscheduler is None or fifo is None:
        reasons.append("SCHED_FIFO not available on this platform")
    else:
        try:
            setscheduler(0, fifo, os.sched_param(min(int(priority), MAX_PRIORITY)))
        except OSError as exc:  # PermissionError is an OSError with errno EPERM
            reasons.append(_why(exc, f"SCHED_FIFO priority {priority}"))
    mlocked = False
    try:
        mlockall(MCL_CURRENT | MCL_FUTURE)
        mlocked = True
    except OSError as exc:
        reasons.append(_why(exc, "mlockall"))
    return _current(int(priority), mlocked, "; ".join(reasons) or None, latency_us)


CPU_BUDGET = 0.7
"""A real-time node may use at most this share of one CPU (its process, every thread) per window.

Above what a healthy loop uses, below what an overloaded one does. Measured on this 2-CPU machine
(``/proc/<pid>/stat``): the default run over CAN keeps the plant at 38-57 %, the bridge at 34-58 %
and the controller at ~20 % of a CPU per 1 s window; the 1 kHz loop 89-94 % per 3 s window. With
the earlier 0.5 per 1 s, a healthy plant or bridge was demoted in 5 of 9 default runs; a demoted
loop node competes with the recorder and the orchestrator, and stalls, watchdog trips and a failed
verdict followed in 4 of those 5. At 0.7 per 3 s: 16 of 16 default runs passed, none demoted (README *Limits*)."""

BUDGET_WINDOW_NS = 3_000_000_000
"""The window over which ``CpuBudget`` measures the share, ns (the first one starts at the node's
activation): long enough that a healthy node's bursts average out, short enough that an overloaded
loop gives FIFO up within seconds."""


class CpuBudget:
    """The CPU share of this process over consecutive windows of ``window_ns`` (wall, monotonic).

    ``check(now_ns)`` returns the share of the window that just closed when it exceeded ``budget``
    (else None; None too while a window is still open). ``cpu_ns``: the process CPU time (all
    threads), replaceable for tests.
    """

    def __init__(self, now_ns: int, budget: float = CPU_BUDGET, window_ns: int = BUDGET_WINDOW_NS,
                 cpu_ns: Callable[[], int] = time.process_time_ns) -> None:
        self.budget = float(budget)
        self.window_ns = int(window_ns)
        self._cpu_ns = cpu_ns
        self._t0 = int(now_ns)
        self._c0 = cpu_ns()

    def check(self, now_ns: int) -> float | None:
        wall = now_ns - self._t0
        if wall < self.window_ns:
            return None
        cpu = self._cpu_ns()
        share = (cpu - self._c0) / wall
        self._t0, self._c0 = int(now_ns), cpu
        return share if share > self.budget else None


def set_every_thread(policy: int, priority: int = 0) -> None:
    """Every thread of this process (``/proc/self/task``; this thread alone where that cannot be read)
    to ``policy`` at ``priority``; a thread that refuses or has exited is left as it is."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
        except (AttributeError, OSError):
            pass


def demote(was: Scheduling, share: float, budget: float = CPU_BUDGET) -> Scheduling:
    """Every thread of this process back to SCHED_OTHER (errors ignored); the Scheduling saying why."""
    set_every_thread(getattr(os, "SCHED_OTHER", 0))
    why = (f"demoted to SCHED_OTHER: the node used {share:.0%} of a CPU over {BUDGET_WINDOW_NS / 1e9:g} s "
           f"(> {budget:.0%}: at SCHED_FIFO it would starve the machine)")
    got = _current(was.requested_priority, was.mlocked, why, was.cpu_latency_us)
    return got


class GcPauses:
    """The cyclic garbage collector's pauses in this process (``gc.callbacks``), and the freeze that
    keeps them short.

    A full (generation 2) collection walks every tracked object while holding the GIL, stalling
    every thread of the process: in a node process after its imports (Zenoh, pydantic, numpy,
    cantools) a ``gc.collect()`` takes ~30 ms (measured with ``time.perf_counter`` around it). That
    was the suspect for a CI default run whose bridge published sensor samples 6–15 ms late for a
    tenth of a second; the counts below ruled it out (no full collection in any of six default runs,
    README *Limits*), but they keep the question answerable for every run. ``freeze()`` — called by
    a node owning its process when it announces readiness — collects once and moves every object then
    alive into the permanent generation (``gc.freeze``), which later collections do not walk: the
    bridge's longest pause fell from 0.6–1.0 ms to ~30 µs with it.

    Counts since ``reset()`` (the node's activation): ``full`` (generation-2 collections),
    ``over_1ms`` (collections of any generation longer than 1 ms) and ``max_pause_ns``. The
    callback runs on whichever thread triggered the collection; it only reads a clock and adds.
    """

    SLOW_NS = 1_000_000

    def __init__(self, clock: Callable[[], int] = time.perf_counter_ns) -> None:
        self._clock = clock
        self._t_start: int | None = None
        self._installed = False
        self.reset()

    def reset(self) -> None:
        self.full = 0
        self.over_1ms = 0
        self.max_pause_ns = 0

    def install(self) -> "GcPauses":
        if not self._installed:
            gc.callbacks.append(self._on_gc)
            self._installed = True
        return self

    def close(self) -> None:
        """Stop watching (idempotent)."""
        if self._installed:
            gc.callbacks.remove(self._on_gc)
            self._installed = False

    def __enter__(self) -> "GcPauses":
        return self.install()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t_start = self._clock()
            return
        if self._t_start is None:
            return
        pause = self._clock() - self._t_start
        self._t_start = None
        if info.get("generation") == 2:
            self.full += 1
        if pause > self.SLOW_NS:
            self.over_1ms += 1
        if pause > self.max_pause_ns:
            self.max_pause_ns = pause

    @staticmethod
    def freeze() -> int:
        """Collect once, then freeze every object alive into the permanent generation; returns how
        many are frozen (``gc.get_freeze_count``). Process-wide: only for a process a node owns."""
        gc.collect()
        gc.freeze()
        return gc.get_freeze_count()
