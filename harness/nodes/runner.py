"""Run one node as its own process: Zenoh transport, real-time executor, lifecycle, logging.

``run_node`` is the typed entry point that ``python -m harness.nodes ROLE …``, ``tarc-hil node
ROLE …`` and the tests call. The node logs its lifecycle (ready and what it waits for, start,
t0, watchdog trips, stop cause) on stderr, which the orchestrator writes to DIR/<node>.log.

Scheduling: a node of the control loop (``NodeBase.realtime``: plant, controller, bridge) run on
its process's main thread asks for ``transport.realtime_priority`` (SCHED_FIFO and mlockall,
``harness.transport.realtime``) before its Zenoh session opens, so the session's threads inherit
it; it logs what it got and reports it in every NodeStats (summary.json
``processes.<node>.scheduling``). A node run in a caller's thread (tests) asks for nothing: the
process is the caller's.

CPU latency: with ``transport.cpu_latency_us`` set, the same nodes also hold a CPU wake-up latency
limit (``harness.transport.realtime.CpuLatencyRequest``) until they stop; summary.json reports it
(``scheduling.cpu_latency_us``) or why it was refused.

Garbage collection: a node that owns its process (main thread, signals handled) watches the
collector's pauses and freezes its heap when it announces readiness
(``harness.transport.realtime.GcPauses``): NodeStats counters ``gc_full_collections``,
``gc_pauses_over_1ms``, ``gc_max_pause_us``, counted from the start; and it reads its process's CPU
time into counter ``cpu_us`` (µs since start: what the node cost, every thread of it).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
from pathlib import Path

from harness.nodes.base import NodeBase, NodeContext
from harness.nodes.registry import node_class
from harness.scenario import Scenario
from harness.transport.executor import RealtimeExecutor
from harness.transport.lifecycle import run_realtime
from harness.transport.realtime import CpuLatencyRequest, GcPauses, request_realtime
from harness.transport.zenoh_backend import ZenohArgs, ZenohTransport, check_identity, zenoh_config
from harness.wire.messages import Scheduling
from harness.wire.plan import RunPlan, standard_plan


def node_scheduling(realtime: bool, priority: int, log: logging.Logger, name: str,
                    cpu_latency: CpuLatencyRequest | None = None) -> Scheduling | None:
    """Ask for real-time scheduling (and open ``cpu_latency``, held until the caller closes it) if this node
    wants it and owns its process (main thread); log the result.

    None when the node does not want it (recorder, link) or runs in a caller's thread."""
    if not realtime or threading.current_thread() is not threading.main_thread():
        return None
    got = request_realtime(priority, cpu_latency=cpu_latency)
    latency = "" if got.cpu_latency_us is None else f", CPU latency limit {got.cpu_latency_us} us"
    if got.reason is None:
        log.info("%s scheduling: %s priority %d, memory locked%s", name, got.policy, got.priority, latency)
    elif priority <= 0 and cpu_latency is not None and got.cpu_latency_us is not None:  # asked for the limit alone
        log.info("%s scheduling: %s priority %d (SCHED_FIFO off)%s", name, got.policy, got.priority, latency)
    elif priority > 0 or cpu_latency is not None:
        log.warning("%s scheduling: %s priority %d, mlocked=%s%s (asked for SCHED_FIFO %d%s: %s)", name, got.policy,
                    got.priority, got.mlocked, latency, priority,
                    "" if cpu_latency is None else f", CPU latency {cpu_latency.limit_us} us", got.reason)
    return got


def node_logger(name: str) -> logging.Logger:
    """A logger writing ``<UTC time> <node> <level> <message>`` lines to stderr (once per process)."""
    log = logging.getLogger(f"tarc-hil.{name}")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
    return log


def node_scenario(scenario: Scenario, plan: RunPlan) -> Scenario:
    """The scenario a node of ``plan`` runs, resolved: over a plan's CAN link with the CAN path's
    defaults first (``Scenario.with_can_path_defaults``), as the orchestrator resolves its runs."""
    if plan.can is not None:
        scenario = scenario.with_can_path_defaults()
    return scenario.resolved()


def node_executor(cls: type[NodeBase], scenario: Scenario) -> RealtimeExecutor:
    """The executor a node of ``cls`` runs on in its own process: the nodes of the control loop take a
    sample on the receive thread when idle (``transport.delivery = "inline"``), the others queue it;
    the class's ``max_pending`` and ``wake_period_ns`` (the recorder's batched wake-ups) as it sets them."""
    return RealtimeExecutor(inline=cls.realtime and scenario.transport.delivery == "inline", max_pending=cls.max_pending,
                            wake_period_ns=cls.wake_period_ns)


def run_node(role: str, scenario: Scenario, zargs: ZenohArgs, *, plan: RunPlan | None = None, name: str | None = None,
             run_id: str | None = None, handle_signals: bool = True, stop: threading.Event | None = None,
             run_dir: str | os.PathLike[str] | None = None) -> int:
    """Run the node of ``role`` until it is stopped; 0 on a clean stop.

    ``plan`` defaults to the standard plan of the scenario's rig (``harness.wire.plan.standard_plan``);
    a plan with a CAN link resolves the scenario with the CAN path's defaults
    (``Scenario.with_can_path_defaults``), as the orchestrator does for its own nodes.
    Raises ConfigError on bad configuration (before anything is declared) and TarcHilError when
    the node stops on an error (a start timeout, a transport failure). ``stop``: setting it stops
    the node as a signal would (for callers running it in a thread, where signals cannot be used).
    ``run_dir``: the run directory (``NodeContext.run_dir``; the recorder writes DIR/run.mcap there).
    """
    cls = node_class(role)
    if plan is None:
        plan = standard_plan(scenario.rig)
    scenario = node_scenario(scenario, plan)
    node_name = name or str(role)
    log = node_logger(node_name)
    conf = zenoh_config(zargs.with_transport(scenario.transport))  # a Zenoh setting refused: exit 2 before anything is asked for
    check_identity(conf, node_name, zargs.config_file)
    limit_us = scenario.transport.cpu_latency_us
    cpu_latency = None if limit_us is None else CpuLatencyRequest(limit_us)
    try:  # opened (by the nodes of the loop that own their process) and held until the node is done
        scheduling = node_scheduling(cls.realtime, scenario.transport.realtime_priority, log, node_name, cpu_latency)
        return _run_node(cls, scenario, zargs, plan, node_name, run_id, handle_signals, stop, run_dir, log, scheduling)
    finally:
        if cpu_latency is not None:
            cpu_latency.close()


def _run_node(cls: type[NodeBase], scenario: Scenario, zargs: ZenohArgs, plan: RunPlan, node_name: str,
              run_id: str | None, handle_signals: bool, stop: threading.Event | None,
              run_dir: str | os.PathLike[str] | None, log: logging.Logger, scheduling: Scheduling | None) -> int:
    own_process = handle_signals and threading.current_thread() is threading.main_thread()
    transport = ZenohTransport(zargs.with_transport(scenario.transport))
    gc_watch = GcPauses() if own_process else None  # freezes the heap: only a process of its own
    executor = node_executor(cls, scenario)
    ctx = NodeContext(scenario=scenario, plan=plan, name=node_name, transport=transport, executor=executor,
                      run_id=run_id, pid=os.getpid(), log=log, run_dir=None if run_dir is None else Path(run_dir),
                      scheduling=scheduling, gc=gc_watch, cpu_time_ns=time.process_time_ns if own_process else None)
    with gc_watch if gc_watch is not None else contextlib.nullcontext():  # watching until the node is done
        try:
            node = cls(ctx)
        except BaseException:
            transport.close()
            raise
        if stop is not None:
            def watch() -> None:
                while not executor.stopped:
                    if stop.wait(0.1):
                        node.request_stop("stop requested by the caller")
                        return

            threading.Thread(target=watch, name=f"{node_name}-stop", daemon=True).start()
        run_realtime(node, executor, handle_signals=own_process)
    return 0
