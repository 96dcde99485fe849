"""Real-time scheduling falls back cleanly where it is not permitted, and says why (issue 12).

The kernel is never asked for anything here: ``os.sched_setscheduler`` and mlockall are replaced,
so the test process keeps its scheduling whatever the machine permits.
"""

from __future__ import annotations

import errno
import gc
import logging
import os
import struct
import threading
from pathlib import Path

import pytest

from harness.nodes import runner
from harness.nodes.runner import node_scheduling
from harness.transport import realtime
from controller.errors import ConfigError
from harness.transport.realtime import MCL_CURRENT, MCL_FUTURE, CpuBudget, CpuLatencyRequest, GcPauses, request_realtime


def _refuse(*args: object) -> None:
    raise PermissionError(errno.EPERM, "Operation not permitted")


def _refuse_lock(flags: int) -> None:
    raise OSError(errno.EPERM, "Operation not permitted")


def test_refused_scheduling_and_mlockall_fall_back_with_their_reasons(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    got = request_realtime(50, mlockall=_refuse_lock)  # no exception
    assert got.requested_priority == 50 and not got.mlocked
    assert got.policy == realtime._policy_name(os.sched_getscheduler(0)) and got.policy != "SCHED_FIFO"
    assert got.reason is not None
    assert "SCHED_FIFO priority 50 not permitted (EPERM" in got.reason and "mlockall not permitted" in got.reason


def test_granted_scheduling_reports_what_the_kernel_says(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[object, ...]] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a))
    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: os.SCHED_FIFO)
    monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(50))
    flags: list[int] = []
    got = request_realtime(50, mlockall=flags.append)
    assert got.policy == "SCHED_FIFO" and got.priority == 50 and got.mlocked and got.reason is None
    assert calls[0][:2] == (0, os.SCHED_FIFO) and calls[0][2].sched_priority == 50
    assert flags == [MCL_CURRENT | MCL_FUTURE]


def test_mlockall_refused_alone_is_reported_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)

    def no_memory(flags: int) -> None:
        raise OSError(errno.ENOMEM, "Cannot allocate memory")

    got = request_realtime(10, mlockall=no_memory)
    assert not got.mlocked and got.reason is not None and got.reason.startswith("mlockall refused (ENOMEM")


def test_priority_zero_asks_for_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    locks: list[int] = []
    got = request_realtime(0, mlockall=locks.append)
    assert got.requested_priority == 0 and not got.mlocked and locks == []
    assert got.reason is not None and "off" in got.reason


def test_a_node_in_a_callers_thread_asks_for_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner, "request_realtime", lambda p: pytest.fail("asked for real-time scheduling"))
    out: list[object] = []
    t = threading.Thread(target=lambda: out.append(node_scheduling(True, 50, logging.getLogger("t"), "plant")))
    t.start()
    t.join(timeout=5.0)
    assert out == [None]
    assert node_scheduling(False, 50, logging.getLogger("t"), "recorder") is None


def test_a_cpu_latency_request_writes_its_limit_and_holds_the_file_until_closed(tmp_path: Path) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    req = CpuLatencyRequest(0, path=str(dev))
    assert not req.held and req.open() is None and req.held
    assert dev.read_bytes() == struct.pack("=i", 0)  # the kernel reads a 32-bit int, in µs
    fd = req._fd
    assert fd is not None and os.fstat(fd).st_ino == dev.stat().st_ino
    assert req.open() is None and req._fd == fd  # opened once
    req.close()
    req.close()  # idempotent
    assert not req.held
    with pytest.raises(OSError):
        os.fstat(fd)  # the file is closed: the kernel drops the request
    with CpuLatencyRequest(25, path=str(dev)) as held:
        assert held.held and dev.read_bytes() == struct.pack("=i", 25)
    assert not held.held


def test_a_refused_cpu_latency_request_says_why_and_scheduling_reports_none(tmp_path: Path,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    missing = CpuLatencyRequest(0, path=str(tmp_path / "absent"))
    why = missing.open()
    assert not missing.held and why is not None and "CPU latency limit 0 us" in why and "no such device" in why
    assert missing.why == why and missing.open() == why  # kept; asked again, the same answer
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    got = request_realtime(50, mlockall=lambda flags: None, cpu_latency=missing)
    assert got.cpu_latency_us is None and got.reason is not None and "no such device" in got.reason
    got = request_realtime(0, cpu_latency=missing)  # asked for nothing else: both reasons
    assert got.cpu_latency_us is None and got.reason is not None and "off" in got.reason and "no such device" in got.reason
    for bad in (-1, 2_000_000_001, 1.5, True):
        with pytest.raises(ConfigError, match="cpu_latency_us"):
            CpuLatencyRequest(bad)  # type: ignore[arg-type]


def test_a_kernel_that_ignores_the_limit_is_caught_by_reading_the_target_back(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    monkeypatch.setattr(os, "pread", lambda fd, n, off: struct.pack("=i", 2_000_000_000))  # the default target
    req = CpuLatencyRequest(0, path=str(dev))
    why = req.open()
    assert not req.held and why is not None and "ignored: the kernel's target reads 2000000000 us" in why


def test_a_loop_node_owning_its_process_holds_the_limit_and_logs_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                  caplog: pytest.LogCaptureFixture) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    monkeypatch.setattr(realtime, "CPU_LATENCY_DEVICE", str(dev))  # the node path, without the real device
    log = logging.getLogger("t-latency")
    with caplog.at_level(logging.INFO, logger="t-latency"), CpuLatencyRequest(0) as req:
        assert req.path == str(dev)
        got = node_scheduling(True, 0, log, "plant", req)  # SCHED_FIFO off, the limit alone
        assert got is not None and got.cpu_latency_us == 0 and req.held
    assert [r.levelname for r in caplog.records] == ["INFO"]
    assert "plant scheduling:" in caplog.text and "CPU latency limit 0 us" in caplog.text
    assert not req.held


def test_a_held_cpu_latency_limit_is_reported_and_kept_through_a_demotion(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    with CpuLatencyRequest(0, path=str(dev)) as req:
        got = request_realtime(50, mlockall=lambda flags: None, cpu_latency=req)
        assert got.cpu_latency_us == 0 and got.reason is None
        assert realtime.demote(got, 0.9).cpu_latency_us == 0  # the limit is the process's, not the policy's
        assert request_realtime(0, cpu_latency=req).cpu_latency_us == 0


def test_cpu_budget_judges_whole_windows_only() -> None:
    cpu = [0]
    budget = CpuBudget(now_ns=0, budget=0.5, window_ns=1000, cpu_ns=lambda: cpu[0])
    cpu[0] = 900
    assert budget.check(999) is None  # the window is still open
    assert budget.check(1000) == pytest.approx(0.9)  # 900 ns of CPU in 1000 ns of wall time
    cpu[0] = 900 + 400
    assert budget.check(2000) is None  # 40 %: within the budget


def test_demotion_puts_every_thread_back_and_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[int, int, int]] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda tid, pol, p: calls.append((tid, pol, p.sched_priority)))
    was = request_realtime(0)  # (nothing asked: a Scheduling to demote from)
    got = realtime.demote(was.model_copy(update={"requested_priority": 50, "mlocked": True}), 0.9)
    assert {c[1:] for c in calls} == {(os.SCHED_OTHER, 0)} and len(calls) == len(os.listdir("/proc/self/task"))
    assert got.requested_priority == 50 and got.mlocked
    assert got.reason is not None and got.reason.startswith("demoted to SCHED_OTHER: the node used 90% of a CPU")


def test_gc_pauses_counts_full_collections_and_slow_ones_and_stops_when_closed() -> None:
    ticks = iter(range(0, 10**12, 2_000_000))  # every clock reading 2 ms after the previous: each pause 2 ms
    with GcPauses(clock=lambda: next(ticks)) as watch:
        gc.collect(0)
        gc.collect(2)
        assert watch.full == 1 and watch.over_1ms == 2 and watch.max_pause_ns == 2_000_000
        watch.reset()
        assert (watch.full, watch.over_1ms, watch.max_pause_ns) == (0, 0, 0)
    gc.collect()
    assert watch.full == 0 and watch._on_gc not in gc.callbacks
    watch.close()  # idempotent


def test_gc_freeze_moves_the_live_heap_out_of_later_collections() -> None:
    try:
        frozen = GcPauses.freeze()
        assert frozen > 1000 and gc.get_freeze_count() == frozen
        kept = [[i] for i in range(10)]  # allocated after the freeze: young, walked as usual
        assert all(gc.is_tracked(x) for x in kept)
    finally:
        gc.unfreeze()  # this is the test process (a node owning its process freezes; a test runner must not)
    assert gc.get_freeze_count() == 0
