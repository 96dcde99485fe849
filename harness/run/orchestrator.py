"""`tarc-hil run`: one supervised distributed run, one method per phase (docs/distributed-spec.md).

1. ``configure``: resolve the scenario, build and check the plan (ConfigError → exit 2 before
   anything starts), create the run directory (a path that is a file or cannot be created is a
   ConfigError naming it), write DIR/scenario.toml and DIR/plan.json (what every node loads), the
   run's credentials when ``transport.security`` is acl/tls (DIR/security/, 0600 files, or the
   bundle of ``transport.security_dir``: ``harness.run.security``), start the theory off the
   critical path (``harness.run.theory_job``).
2. ``open``: the orchestrator's Zenoh session — mode ``router``, multicast scouting off, listening
   on ``tcp/127.0.0.1:<free port>`` unless ``--listen`` is given (retried on a fresh port if taken)
   — its collector on hil/<rig>/**, the live Foxglove view (``--foxglove``), and its liveliness token
   hil/<rig>/alive/orchestrator (kept until the nodes have stopped: a node that sees it vanish
   after ``start`` stops, the plant with zero torque).
3. ``spawn``: each non-external node as ``python -m harness.nodes ROLE …`` in its own process
   group through the PR_SET_PDEATHSIG launcher (``harness.run.processes``), log DIR/<node>.log;
   the recorder first, and the others once it is ready (so the file holds their ``ready`` events).
4. ``await_ready``: every node's liveliness token within ``verdict.readiness_timeout_s`` (the
   recorder's too: it declares it once DIR/run.mcap is open and it is subscribed), then the
   ``run_info`` event (after readiness, so the recording holds it).
5. ``start`` (event ``start``) and ``supervise`` every 20 ms until ``duration_s``: a spawned node
   whose process exited, a node whose token disappeared, or whose heartbeat is older than
   ``verdict.heartbeat_timeout_s`` ends the run at once with a ``failure`` event and a reason
   naming the node (a death within ~20 ms, a hang within the timeout + 20 ms); so does divergence
   — the collected truth with ‖e1‖ beyond ``sim.divergence_error_rad`` (or a law producing
   non-finite values), the reason naming the value and the run time
   (``harness.evaluate.safety.DivergenceWatch``). Links of the plan are nodes like the others
   (spawned, supervised); ``RunOptions.cpu_burn`` processes (``harness.run.contention``) start
   before the nodes and stop after them.
6. ``stop``: event ``stop``; the nodes exit by themselves (zero torque, final NodeStats) within the
   grace period, then SIGTERM, then SIGKILL; then the ``run_end`` event (processes, failures, stop
   reason) so a recording holds every fact of the run. The recorder ignores ``stop``: it finishes
   the file after it recorded ``run_end`` (``harness.run.recording``).
7. ``judge``: wait for the theory (saying so); with a recorder, summary.json and the report
   (DIR/report/) are built from DIR/run.mcap by ``harness.report.build`` — the code of
   ``tarc-hil report`` — and ``artifacts`` name them; a recorder that failed (died, full disk,
   unwritable path; or hung during the run: its file may miss what was sent meanwhile) fails the
   run with a reason naming it and the file, and the summary comes from
   ``harness.evaluate.summarize`` on the collector (as without a recorder, ``--no-record``) →
   DIR/summary.json. SIGINT/SIGTERM at any time before summary.json is written make the run
   ``interrupted`` (verdict fail, exit 1; 130 would hide the summary).
"""

from __future__ import annotations

import json
import math
import os
import shlex
import signal
import socket
import tempfile
import threading
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, TextIO

from can_bridge.bus import hold_udp_port, parse_bus_name
from controller.errors import ConfigError, TarcHilError
from harness.evaluate.facts import RunFacts
from harness.evaluate.safety import DivergenceWatch
from harness.evaluate.summary import RunSummary, summarize
from harness.run.collector import Collector
from harness.run.contention import CpuBurn, start_burners
from harness.run.links import check_trace_files
from harness.run.host import CpuTimes, busy_fraction, cpu_times, host_info, load_average
from harness.run.can_plan import can_line, with_can_defaults
from harness.run.plan import build_plan
from harness.run.processes import DEFAULT_GRACE_S, ManagedProcess, launcher_argv, log_tail, stop_processes
from harness.run.progress import LiveMetrics, ProgressPrinter
from harness.run.recording import CATCH_UP_MAX_S, RecordingOutcome, desired_path_of, finish_recording
from harness.run.security import run_security
from harness.run.theory_job import TheoryJob
from harness.scenario import Scenario, write_scenario
from harness.transport.lifecycle import on_signals
from harness.transport.security import ORCHESTRATOR, direct_links, endpoint_port, with_scheme
from harness.transport.zenoh_backend import (
    ENDPOINT_RULE,
    ZenohTransport,
    check_cfg_items,
    is_endpoint,
    on_free_port,
    open_router,
)
from harness.wire.codec import encode
from harness.wire.enums import EventKind, Role
from harness.wire.messages import Event, ProcessInfo, RunInfo
from harness.wire.plan import RunPlan
from harness.wire.topics import EVENTS, Qos, alive_key, key

SUPERVISION_PERIOD_S = 0.02
DRAIN_BUDGET_S = 0.05
"""Wall time a supervision tick spends decoding at most (``Collector.drain``): the rest waits for the next."""
TOKEN_LOSS_GRACE_NS = 300_000_000
"""A spawned node whose token vanished is failed for that only if its process has not exited within this."""


@dataclass(frozen=True)
class RunOptions:
    """Everything of a run beside the scenario (the CLI's flags).

    external: nodes not spawned here (started elsewhere, connecting to the first listen endpoint);
    progress: a stream for the live progress line and lifecycle messages (None = silent;
    progress_line=False keeps only the messages); stop: set it to end the run early (as SIGINT
    does: verdict fail, "interrupted"); handle_signals: install SIGINT/SIGTERM handlers (main
    thread only); theory: compute the theory for the run's gains (off the critical path); record:
    spawn the recorder (DIR/run.mcap; summary.json and the report are then built from the recording);
    report: build DIR/report/ (plots, HTML) from the recording (False: summary.json only, from the file);
    foxglove_port: serve the live topics to the Foxglove app on ws://127.0.0.1:PORT (0: a free port);
    cpu_burn: CPU-burning processes for the run's duration (``harness.run.contention``).
    can: the CAN path (``harness.run.can_plan``: ``none`` — the API's default — ``auto``, or a bus
    name; ``tarc-hil run`` defaults to ``auto``); emulator False: a real robot on the bus, no plant
    node; can_log: the bridge's candump log; can_clear_estop: clear a robot e-stop latched before
    the run; can_sample_time: the bridge's sensor time stamps (robot: the robot's clock mapped,
    receive: the frames' receive time).
    """

    external: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    can: str = "none"
    emulator: bool = True
    can_log: str | None = None
    can_clear_estop: bool = False
    can_sample_time: str = "robot"
    grace_s: float = DEFAULT_GRACE_S
    run_id: str | None = None
    python: str | None = None
    node_module: str = "harness.nodes"
    extra_node_args: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    theory: bool = True
    theory_wait_s: float = 20.0
    record: bool = True
    report: bool = True
    foxglove_port: int | None = None
    progress: TextIO | None = None
    progress_line: bool = True
    handle_signals: bool = True
    stop: threading.Event | None = None
    cpu_burn: tuple[CpuBurn, ...] = ()

    def check(self) -> None:
        if not (self.grace_s > 0 and math.isfinite(self.grace_s)):
            raise ConfigError("--grace", self.grace_s, "must be a finite number > 0 s")
        for i, b in enumerate(self.cpu_burn):
            b.check(i)
        if not (self.theory_wait_s >= 0 and math.isfinite(self.theory_wait_s)):
            raise ConfigError("theory_wait_s", self.theory_wait_s, "must be a finite number >= 0 s")
        if self.foxglove_port is not None and not 0 <= self.foxglove_port <= 65535:
            raise ConfigError("--foxglove", self.foxglove_port, "must be a TCP port 0..65535 (0: a free port)")
        twice = sorted({n for n in self.external if list(self.external).count(n) > 1})
        if twice:
            raise ConfigError("--external", ",".join(twice), "must name each node once")
        for flag, endpoints in (("--listen", self.listen), ("--connect", self.connect)):
            for ep in endpoints:
                if not is_endpoint(ep):
                    raise ConfigError(flag, ep, ENDPOINT_RULE)
        for ep in self.listen:
            if endpoint_port(ep) == 0:
                raise ConfigError("--listen", ep, "must name its port: the nodes connect to this endpoint as given, and "
                                                  "port 0 is no address (omit --listen for a free loopback port)")


def default_out_dir(rig: str, base: str | Path = "runs") -> Path:
    """runs/<UTC timestamp>-<rig> (a numeric suffix if that exists already)."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    p = Path(base) / f"{stamp}-{rig}"
    i = 1
    while p.exists():
        p = Path(base) / f"{stamp}-{rig}-{i}"
        i += 1
    return p


RUN_FILES = ("summary.json", "run.mcap")
"""What only a run that started leaves in its directory: a directory holding one of them holds an
earlier run. (``plan.json`` and ``scenario.toml`` are written before the last checks: an attempt
refused by them, exit 2, leaves only those, and the next attempt writes them again.)"""


def earlier_run_files(path: Path) -> list[str]:
    """The ``RUN_FILES`` that ``path`` holds (none: no earlier run there)."""
    return [name for name in RUN_FILES if (path / name).is_file()]


def prepare_out_dir(path: Path, fresh: bool = False, flag: str = "--out") -> Path:
    """Create the run directory; ConfigError naming ``flag`` and the path when it is a file or cannot be
    created, and with ``fresh`` when it holds an earlier run (``RUN_FILES``): a run never overwrites one."""
    if path.exists() and not path.is_dir():
        raise ConfigError(flag, str(path), "must be a directory (it names an existing file)")
    found = earlier_run_files(path) if fresh else []
    if found:
        raise ConfigError(flag, str(path), f"must not hold an earlier run (it has {', '.join(found)}): a run never "
                                           f"overwrites one; choose another {flag} or remove that directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        # a probe of this call's own (the nodes of a run check their --run-dir at once: one shared name
        # let one process remove the probe another was about to remove, ENOENT killing that node)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(flag, str(path), f"must be a directory this user can create and write ({exc.strerror})") from None
    return path


def check_scenario_file_outside(out_dir: Path, scenario_file: str | os.PathLike[str] | None) -> None:
    """ConfigError when the scenario file given is DIR/scenario.toml, which the run overwrites with the
    resolved scenario."""
    if scenario_file is None:
        return
    ours = (Path(out_dir) / "scenario.toml").resolve()
    if Path(scenario_file).resolve() == ours:
        raise ConfigError("--scenario", str(scenario_file), f"must not be {ours}: the run writes its resolved "
                                                            "scenario there; choose another --out")


class Orchestrator:
    """One supervised run (see the module docstring); ``run()`` returns the RunSummary."""

    def __init__(self, scenario: Scenario, out_dir: Path, opts: RunOptions) -> None:
        opts.check()
        self.scenario = with_can_defaults(scenario, opts.can).resolved()
        self.opts = opts
        self.plan: RunPlan = build_plan(self.scenario, opts.can, opts.external, record=opts.record,
                                        emulator=opts.emulator, can_log=opts.can_log,
                                        clear_estop=opts.can_clear_estop, can_sample_time=opts.can_sample_time)
        self.out_dir = Path(out_dir)
        self.rig = self.scenario.rig
        self.run_id = opts.run_id or f"{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%S')}-{self.rig}-{os.getpid()}"
        self.nodes = [n.name for n in self.plan.nodes]
        self.spawned = [n.name for n in self.plan.nodes if n.spawned]
        self.external = [n.name for n in self.plan.nodes if not n.spawned]
        self.printer = ProgressPrinter(opts.progress, live=opts.progress_line)
        self.stop_flag = opts.stop if opts.stop is not None else threading.Event()
        self.procs: dict[str, ManagedProcess] = {}
        self.burners: list[ManagedProcess] = []
        self.failures: list[str] = []
        self._token_gone_ns: dict[str, int] = {}  # node -> when supervision first saw its token gone
        self.failed_nodes: set[str] = set()
        self.t_start_ns: int | None = None
        self.t_stop_ns: int | None = None
        self._cpu_start: CpuTimes | None = None  # the machine's idle time at start and stop (host.cpu_times)
        self._cpu_stop: CpuTimes | None = None
        self.signal: str | None = None
        self._seq = 0
        self.theory: TheoryJob | None = None
        self.transport: ZenohTransport | None = None
        self.collector: Collector | None = None
        self.endpoint = ""
        self.listen: list[str] = []
        self.recording: RecordingOutcome | None = None
        self.foxglove: Any = None
        self._port_hold: socket.socket | None = None  # the run's udp_multicast port, held from open() to close()

    # ================================================================ helpers
    def _on_signal(self, name: str) -> None:  # signal-safe: flags only
        self.signal = name
        self.stop_flag.set()

    def _event(self, kind: EventKind, detail: str = "", **fields: Any) -> int:
        assert self.transport is not None
        now = time.monotonic_ns()
        ev = Event(seq=self._seq, t_sample_ns=now, t_pub_ns=now, node=str(Role.ORCHESTRATOR), kind=kind, detail=detail,
                   **fields)
        self._seq += 1
        self._events_pub.put(encode(ev))
        return now

    def _fail(self, node: str, reason: str) -> None:
        if node not in self.failed_nodes:
            self.failed_nodes.add(node)
            self.failures.append(reason)
            self.printer.message(f"failure: {reason}")
            self._event(EventKind.FAILURE, reason)
            if self.plan.can is not None and len(self.failures) == 1:  # the robot stops first, then the rest
                self._event(EventKind.ESTOP, f"run failed: {reason}"[:500])

    def _node_argv(self, role: str) -> list[str]:
        args = [role, "--scenario", str(self.scenario_path), "--plan", str(self.plan_path), "--rig", self.rig,
                "--run-id", self.run_id, "--connect", self.endpoint, "--run-dir", str(self.out_dir),
                *self.security.node_args(role),
                *self.opts.extra_node_args.get(role, ())]
        return launcher_argv(self.opts.node_module, args, self.opts.python)

    def _check_nodes(self) -> None:
        """Record a failure for every node that died, lost its token or stopped its heartbeat."""
        col = self.collector
        assert col is not None
        now = time.monotonic_ns()
        hb_limit = self.scenario.verdict.heartbeat_timeout_s
        for name in self.nodes:
            if name in col.second_process:
                self._fail(name, f"two processes run as node {name} on rig {self.rig} ({col.second_process[name]}): "
                                 f"start each node once (one {name} per rig; a restarted node is a new run)")
                continue
            proc = self.procs.get(name)
            code = proc.exit_code() if proc is not None else None
            if code is not None and proc is not None:
                how = (f"killed by {signal.Signals(-code).name}" if code < 0 and -code in signal.valid_signals()
                       else f"exit code {code}")
                self._fail(name, f"node {name} (pid {proc.pid}) died: {how}{log_tail(proc)}")
                continue
            if col.alive.get(name, False):
                self._token_gone_ns.pop(name, None)
            elif name in col.ready_ns:
                # a killed process loses its token before its exit is seen: give the exit the first word
                gone = self._token_gone_ns.setdefault(name, now)
                if proc is None or now - gone > TOKEN_LOSS_GRACE_NS:
                    self._fail(name, f"node {name} lost its liveliness token {alive_key(self.rig, name)}")
                continue
            if name in col.ready_ns:
                last = max(col.heartbeat_ns.get(name, 0), col.ready_ns[name])
                age = (now - last) / 1e9
                if age > hb_limit:
                    self._fail(name, f"node {name} hung: no heartbeat ({key(self.rig, 'stats/' + name)}) for {age:.2f} s "
                                     f"> verdict.heartbeat_timeout_s = {hb_limit:g} s")

    def _tick(self) -> None:
        assert self.collector is not None
        new = self.collector.drain(DRAIN_BUDGET_S)  # bounded: supervision runs even when decoding lags
        self.live.feed(new)
        if self.t_start_ns is not None:
            reason = self.watch.feed(new)
            if reason is not None:
                self._fail("divergence", reason)
        if self.foxglove is not None:
            self.foxglove.publish(new)
        self._check_nodes()

    # ================================================================ phases
    def configure(self) -> None:
        check_trace_files(self.scenario)  # a link's trace that cannot be read: before the directory or any node
        prepare_out_dir(self.out_dir, fresh=True)
        self.scenario_path = write_scenario(self.scenario, self.out_dir / "scenario.toml")
        self.plan_path = self.out_dir / "plan.json"
        self.plan_path.write_text(self.plan.model_dump_json(indent=2), encoding="utf-8")
        self.live = LiveMetrics(self.scenario)
        self.watch = DivergenceWatch(self.scenario, self.live.reference)
        self.host = host_info()
        self.security = run_security(self.scenario, self.plan, self.out_dir)
        if self.opts.theory:
            self.theory = TheoryJob(self.scenario, self.scenario_path, self.out_dir, self.opts.python)

    def open(self) -> None:
        can = self.plan.can
        if can is not None and can.interface == "udp_multicast":  # before the nodes open it: another run planned
            self._port_hold = hold_udp_port(parse_bus_name(can.bus).port)  # meanwhile moves past it (udp_port_for)
        mode = self.security.mode
        cfg = str(self.security.configs[ORCHESTRATOR]) if mode != "off" else None
        items = list(self.scenario.transport.zenoh_cfg)
        check_cfg_items(items)  # a setting Zenoh refuses: a configuration error before any session opens
        if self.opts.listen:
            self.listen = [with_scheme(e, mode) for e in self.opts.listen]
            self.transport = open_router(self.listen, list(self.opts.connect), cfg=items, config_file=cfg)
        else:
            self.transport, ep = on_free_port(lambda e: open_router([with_scheme(e, mode)], list(self.opts.connect),
                                                                    cfg=items, config_file=cfg))
            self.listen = [with_scheme(ep, mode)]
        self.endpoint = self.listen[0]
        self.collector = Collector(self.transport, self.rig)
        self._events_pub = self.transport.publisher(key(self.rig, EVENTS.name), Qos.RELIABLE)
        self.topology = (f"orchestrator = Zenoh router listening on {', '.join(self.listen)} (multicast scouting off); "
                         f"nodes connect to {self.endpoint} and listen on their own ports, gossip links plant <-> "
                         "controller directly (one hop for control traffic); the router forwards where no direct "
                         "link exists")
        if mode == "acl":
            self.topology = (f"orchestrator = Zenoh router listening on {', '.join(self.listen)} (multicast scouting "
                             "and gossip off); every node connects to it; the accepting side of each direct link "
                             f"listens ({', '.join(f'{a} <- {c}' for a, c in direct_links(self.plan))}); no other links")
        if self.plan.links:
            self.topology += "; links: " + ", ".join(f"{h.link} on {h.direction} ({self.plan.key(h.raw_stream)} -> "
                                                     f"{h.node} -> {self.plan.key(h.out_stream)})" for h in self.plan.links)
        if self.opts.cpu_burn:
            self.topology += "; CPU contention: " + ", ".join(b.describe() for b in self.opts.cpu_burn)
        if self.plan.can is not None:
            self.topology += (f"; CAN bus {self.plan.can.bus} between the bridge and "
                              + ("the plant's CAN front" if self.plan.can.emulator else "a real robot"))
        self.topology += f"; {self.security.describe()}"
        self._token = self.transport.declare_token(alive_key(self.rig, Role.ORCHESTRATOR))
        self.printer.message(f"tarc-hil run {self.run_id}: orchestrator listening on {', '.join(self.listen)}; "
                             f"out {self.out_dir}")
        self.printer.message(can_line(self.scenario, self.opts.can, self.plan))
        if self.theory is not None:
            self.printer.message(self.theory.describe())
        if self.opts.foxglove_port is not None:
            from harness.record.live import LiveView

            self.foxglove = LiveView(self.rig, self.opts.foxglove_port, desired_path=desired_path_of(self.scenario))
            self.printer.message(f"foxglove: live view on {self.foxglove.url} (Foxglove app: Open connection → "
                                 f"Foxglove WebSocket; layout docs/foxglove/tarc-hil.json)")

    def publish_run_info(self) -> None:
        """The ``run_info`` event: once every node is ready (the recorder too), or readiness has failed."""
        info = RunInfo(run_id=self.run_id, scenario=self.scenario.model_dump(mode="json"),
                       plan=self.plan.model_dump(mode="json"), topology=self.topology, host=self.host)
        self._event(EventKind.RUN_INFO, run=info)

    def spawn(self) -> None:
        if self.opts.cpu_burn:
            self.burners = start_burners(self.opts.cpu_burn, self.out_dir, self.opts.python)
            self.printer.message("CPU contention: " + ", ".join(f"{b.describe()} (pid {p.pid})"
                                                                for b, p in zip(self.opts.cpu_burn, self.burners)))
        if self.external:
            self.printer.message(f"waiting for external node(s): {', '.join(self.external)} "
                                 f"(connect them to {self.endpoint}, rig {self.rig}"
                                 + (f", --plan {self.plan_path}: this run goes over CAN, and the plan's CAN link gives "
                                    f"a node its CAN defaults; --scenario {self.scenario_path} is the run's resolved "
                                    "scenario" if self.plan.can else "")
                                 + ")")
            for name in self.external:
                if self.security.mode != "off":
                    self.printer.message(f"  {name} needs: {shlex.join(self.security.node_args(name))}")
        first = [n for n in self.spawned if n == Role.RECORDER]  # ready before any other node publishes
        for name in first + [n for n in self.spawned if n not in first]:
            proc = ManagedProcess(name, self._node_argv(name), self.out_dir / f"{name}.log").start()
            self.procs[name] = proc
            self.printer.message(f"node {name}: pid {proc.pid} (log {self.out_dir / (name + '.log')})")
            if name in first and not self._await_node(name):
                return

    def _await_node(self, name: str) -> bool:
        """Supervise until node ``name`` is ready (True), or a failure or a stop (False)."""
        col = self.collector
        assert col is not None
        timeout = self.scenario.verdict.readiness_timeout_s
        deadline = time.monotonic() + timeout
        while not self.stop_flag.is_set() and not self.failures:
            self._tick()
            if name in col.ready_ns:
                return True
            if time.monotonic() > deadline:
                self._fail(name, f"node {name} not ready within verdict.readiness_timeout_s = {timeout:g} s "
                                 f"(no liveliness token {alive_key(self.rig, name)})")
                return False
            self.printer.update(f"[ready] waiting for {name}")
            time.sleep(SUPERVISION_PERIOD_S)
        return False

    def await_ready(self) -> bool:
        col = self.collector
        assert col is not None
        timeout = self.scenario.verdict.readiness_timeout_s
        deadline = time.monotonic() + timeout
        while not self.stop_flag.is_set() and not self.failures:
            self._tick()
            if all(n in col.ready_ns for n in self.nodes) or self.failures:
                break
            if time.monotonic() > deadline:
                for n in self.nodes:
                    if n not in col.ready_ns:
                        self._fail(n, f"node {n} not ready within verdict.readiness_timeout_s = {timeout:g} s "
                                      f"(no liveliness token {alive_key(self.rig, n)})")
                break
            waiting = ", ".join(n for n in self.nodes if n not in col.ready_ns)
            self.printer.update(f"[ready] waiting for {waiting}")
            time.sleep(SUPERVISION_PERIOD_S)
        return not self.failures and not self.stop_flag.is_set()

    def _background_pids(self) -> list[int]:
        """The run's own processes at idle priority (the theory job): their CPU time was the loop's to take."""
        job = self.theory.proc if self.theory is not None else None
        return [job.pid] if job is not None else []

    def _end_window(self, t_ns: int) -> None:
        """The run window ends at t_ns: its stop time, and the machine's idle time then."""
        self.t_stop_ns = t_ns
        self._cpu_stop = cpu_times(self._background_pids())

    def start(self) -> None:
        self.t_start_ns = self._event(EventKind.START, f"run_id={self.run_id} duration_s={self.scenario.duration_s:g}")
        self._cpu_start = cpu_times(self._background_pids())
        self.watch.start(self.t_start_ns)
        if self.live.t0_ns is None:
            self.live.t0_ns = self.t_start_ns
        self.printer.message(f"all nodes ready ({', '.join(self.nodes)}); start: run for {self.scenario.duration_s:g} s")

    def supervise(self) -> None:
        assert self.t_start_ns is not None and self.collector is not None
        duration = self.scenario.duration_s
        end_ns = self.t_start_ns + int(round(duration * 1e9))
        while True:
            self._tick()
            now = time.monotonic_ns()
            if self.failures or self.stop_flag.is_set() or now >= end_ns:
                self._end_window(now)  # when supervision ended the window
                break
            self.printer.update(self.live.line((now - self.t_start_ns) / 1e9, duration,
                                               sum(self.collector.undecodable.values()), "run"))
            time.sleep(min(SUPERVISION_PERIOD_S, max(0.0, (end_ns - now) / 1e9)))
        self.printer.update(self.live.line((self.t_stop_ns - self.t_start_ns) / 1e9, duration,
                                           sum(self.collector.undecodable.values()), "run"), force=True)

    def stop(self) -> None:
        """``stop`` event; let the nodes exit by themselves, then SIGTERM, SIGKILL; wait for the
        final NodeStats of external nodes."""
        self.printer.close()
        if self.stop_flag.is_set():
            self.printer.message(f"stopping: {self.signal or 'stop requested'}" +
                                 ("" if self.t_start_ns is not None else " before start"))
        cause = "failure" if self.failures else ("interrupted" if self.stop_flag.is_set() else "completed")
        self._event(EventKind.STOP, cause)
        if self.t_stop_ns is None:
            self._end_window(time.monotonic_ns())
        self.stop_nodes()

    def stop_nodes(self) -> None:
        """Every node but the recorder (it stops after ``run_end``: ``harness.run.recording``)."""
        col = self.collector
        assert col is not None
        grace = self.opts.grace_s
        procs = [p for n, p in self.procs.items() if n != Role.RECORDER]
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(p.exit_code() is None for p in procs):
            col.drain(DRAIN_BUDGET_S)
            time.sleep(SUPERVISION_PERIOD_S)
        stop_processes(procs, grace)
        stop_processes(self.burners, grace)
        deadline = time.monotonic() + grace
        while self.external and time.monotonic() < deadline:
            col.drain(DRAIN_BUDGET_S)
            if all(n in col.final_stats_nodes() or n in self.failed_nodes for n in self.external):
                break
            time.sleep(SUPERVISION_PERIOD_S)
        time.sleep(0.05)  # the last in-flight samples reach the collector
        col.drain()

    def facts(self, wall0: float) -> RunFacts:
        processes = {}
        for n in self.nodes:
            p = self.procs.get(n)
            processes[n] = (ProcessInfo(pid=p.pid, exit_code=p.exit_code()) if p is not None
                            else ProcessInfo(pid=None, exit_code=None, external=True))
        theory = self.theory
        return RunFacts(run_id=self.run_id, t_start_ns=self.t_start_ns, t_stop_ns=self.t_stop_ns, processes=processes,
                        failures=list(self.failures), interrupted=self.stop_flag.is_set(), interrupt_signal=self.signal,
                        topology=self.topology,
                        theory=None if theory is None else theory.result,
                        theory_reason=("not computed (theory off)" if theory is None else
                                       None if theory.result is not None else theory.reason),
                        wall_time_s=time.monotonic() - wall0,
                        host=self.host.model_copy(update={"load_average_end": load_average(),
                                                          "cpu_busy_fraction": busy_fraction(self._cpu_start,
                                                                                             self._cpu_stop)}))

    def judge(self, wall0: float) -> RunSummary:
        """Wait for the theory (saying so), publish ``run_end``, summarize, write summary.json."""
        col = self.collector
        assert col is not None and self.transport is not None
        if self.theory is not None and not self.theory.done:
            self.printer.message(f"waiting for the theory computation (Theorem 1 search, pid {self.theory.proc.pid}) "
                                 f"up to {self.opts.theory_wait_s:g} s …")
        if self.theory is not None:
            self.theory.wait(self.opts.theory_wait_s, self.stop_flag.is_set)
        facts = self._publish_end(wall0)
        if self.stop_flag.is_set() and not facts.interrupted:  # a signal while judging: still before the write
            facts = self._publish_end(wall0)
        if Role.RECORDER in self.procs:
            reached = Role.RECORDER in col.ready_ns  # a recorder never ready never heard the run: no backlog to wait for
            self.recording = finish_recording(self.procs[Role.RECORDER], self.out_dir, self.opts.grace_s,
                                              self.printer.message, report=self.opts.report,
                                              catch_up_s=CATCH_UP_MAX_S if reached else 0.0)
            if Role.RECORDER in self.failed_nodes and self.recording.summary is not None:
                # it hung (or lost its token) and then finished a valid file: what was sent while it did not
                # read may be missing (other nodes' final stats and stopping events, the zero torque)
                self.recording = replace(self.recording, summary=None, error=(
                    f"the recording {self.out_dir / 'run.mcap'} may miss what was sent while the recorder failed "
                    "during the run: the summary comes from the orchestrator's collector"))
        if self.recording is not None and self.recording.summary is not None:
            summary = self.recording.summary  # from the file, as `tarc-hil report` builds it
        else:
            if self.recording is not None and self.recording.error is not None:
                facts = replace(facts, failures=[*facts.failures, self.recording.error])
            artifacts = {"mcap": None if self.recording is None else self.recording.mcap, "report": None}
            summary = summarize(col, scenario=self.scenario, plan=self.plan, facts=facts, reference=self.live.reference,
                                artifacts=artifacts)
        path = self.out_dir / "summary.json"
        try:
            path.write_text(json.dumps(summary.to_json(), indent=2), encoding="utf-8")
        except OSError as exc:  # the run directory vanished or turned read-only during the run: say so, no traceback
            raise TarcHilError(f"{path}: cannot write the run's summary ({exc.strerror or exc}): the run directory "
                               f"changed during the run; verdict {summary.verdict}"
                               + (f": {'; '.join(summary.reasons)}" if summary.reasons else "")) from None
        return summary

    def _publish_end(self, wall0: float) -> RunFacts:
        """Publish ``run_end`` with the facts and wait (≤ 1 s) until our own collector has it."""
        col = self.collector
        assert col is not None
        facts = self.facts(wall0)
        seq = self._seq
        self._event(EventKind.RUN_END, end=facts.run_end())
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            col.drain()
            if any(isinstance(r.msg, Event) and r.msg.node == Role.ORCHESTRATOR and r.msg.seq == seq
                   for r in col.items[-50:]):
                break
            time.sleep(0.005)
        return facts

    def close(self) -> None:
        """Undeclare the token and close the session (idempotent); reap whatever is left."""
        try:
            stop_processes([*self.procs.values(), *self.burners], self.opts.grace_s)
        finally:
            if self.theory is not None:
                self.theory.cancel()
            if self.foxglove is not None:
                self.foxglove.close()
            if self.collector is not None:
                self.collector.close()
            if self.transport is not None:
                self.transport.close()
            if self._port_hold is not None:
                self._port_hold.close()
                self._port_hold = None

    # ================================================================ the run
    def run(self) -> RunSummary:
        wall0 = time.monotonic()
        self.configure()
        with on_signals(self._on_signal, enabled=self.opts.handle_signals):
            try:
                self.open()
                self.spawn()
                ready = self.await_ready()
                self.publish_run_info()
                if ready:
                    self.start()
                    self.supervise()
                self.stop()
                return self.judge(wall0)
            finally:
                self.close()


def run_hil(scenario: Scenario, out_dir: str | Path | None = None, opts: RunOptions | None = None) -> RunSummary:
    """Run the distributed HIL loop of ``scenario`` and judge it; writes DIR/summary.json.

    out_dir: None = runs/<UTC timestamp>-<rig>. Raises ConfigError before anything starts when the
    scenario, the plan, the options or the run directory are invalid, and TarcHilError naming the file
    when summary.json cannot be written (the run directory removed or made read-only during the run).
    """
    opts = opts or RunOptions()
    out = Path(out_dir) if out_dir is not None else default_out_dir(scenario.rig)
    return Orchestrator(scenario, out, opts).run()
