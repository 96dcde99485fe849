"""`tarc-hil bench transport`: Zenoh round trip beside a raw UDP ping-pong, and the HIL loop at 100 Hz / 1 kHz.

Measured in the same run, on the same machine:

- ``zenoh_rtt``: round trip of a small JSON payload between two processes, both Zenoh peers
  (multicast scouting off), the echo process connecting to ``tcp/127.0.0.1:<free port>`` of the
  benchmark process; publishers ``CongestionControl.DROP``, ``Priority.REAL_TIME``, ``express=True``;
  the benchmark waits on a queue its subscriber callback fills (a blocking get releases the GIL;
  a busy poll would hold Zenoh's callback thread for up to the 5 ms switch interval). The echo is synchronised by
  events, never by sleeping: its liveliness token (declared after its subscriber), then a probe
  answered; it exits on ``quit`` or when the benchmark's own token disappears.
- ``zenoh_rtt_inline``: the same round trip with no thread hand-off at either end: the echo puts
  each pong from its subscriber's callback, the benchmark the next ping from the pong's callback
  (the main thread only waits for the end and for lost trips). The loop's nodes take their samples
  so (``transport.delivery = "inline"``): the fair baseline for them, judged beside the first.
- ``udp_rtt``: the baseline — the same payload bounced between two Python processes over a
  plain UDP socket on 127.0.0.1 (blocking ``recvfrom`` with the trip's deadline; the echo's hello is the
  readiness handshake).

Every wait has a deadline: each round trip carries its number and is counted ``lost`` (reported
per row) when no matching answer came within 1 s (both sides publish with DROP, so a trip can be
lost); more than 1 % lost, no answer at all, or an echo not ready within 30 s raise
TransportError instead of hanging.
- ``loop_latency_100hz`` / ``loop_latency_1khz``: short runs of the real distributed loop through
  ``harness.run.orchestrator.run_hil`` (plant and controller nodes, the orchestrator's router and
  collector), h = 10 ms (sensing at the default 200 Hz) and h = 1 ms (sensing at 1 kHz): the loop
  latency (sensor sample → torque applied at the plant, from CommandApplied timestamps), its two
  parts (age of the measurement at the controller's sample instant; command path controller →
  plant) and the controller's deadline misses; ``cpu_busy_fraction`` / ``cpu_use``: how busy the
  machine's CPUs were over the run window and each node's use in CPUs (summary.json
  ``host.cpu_busy_fraction``, ``stalls.cpu_use``); ``stages_us``: the loop cut at the nodes' stage times
  (p50/p99 per stage, in loop order: sensor publish, sensor transport, controller wake-up, decode,
  sample wait, law, command build/encode/put, command transport, plant wake-up, integrate, apply;
  ``harness.evaluate.timing.LOOP_STAGES``). ``loop_latency_100hz_recorder`` is the same 100 Hz
  run with the recorder writing DIR/run.mcap (subscribed to hil/<rig>/**), beside the row without
  it: what recording costs the loop, in the same benchmark run. ``loop_latency_100hz_queue`` is
  the 100 Hz run with ``transport.delivery = "queue"`` (every sample through the node's executor
  thread): what taking samples on the receive thread buys, in the same run.
- ``loop_latency_100hz_can``: the same 100 Hz run over the CAN path (``--can auto``: SocketCAN
  vcan0 where the kernel has it, else udp_multicast on a port derived from the rig), with the
  bridge between the controller and the plant's CAN front: sensor frames robot → bridge →
  Zenoh → controller, commands controller → Zenoh → bridge → TorqueCmd frame → robot. Measured in
  the same benchmark run, right after the direct 100 Hz row; ``bus`` names the bus used.
- ``loop_latency_1khz_recorder_can``: the 1 kHz run with every process of a default run: the
  recorder writing the recording and the bridge on the CAN path (issue 12's 1 kHz case).
- ``zenoh_rtt_cpu_latency0``, ``loop_latency_100hz_cpu_latency0`` and
  ``loop_latency_100hz_on_sensor_cpu_latency0`` (where the CPU latency limit can be held: root, a
  PM QoS device): the Zenoh round trip and the 100 Hz loops (timer, on_sensor) again with
  ``transport.cpu_latency_us = 0`` (idle CPUs poll instead of halting,
  ``harness.transport.realtime.CpuLatencyRequest``; held by the bench process for the round trip,
  by the loop's nodes for the loops), each measured right after its default row; ``cpu_latency``
  is one line setting them beside the default rows. Not targets: the targets judge the default
  configuration.

Times are ``perf_counter_ns`` around each answered round trip; 200 warm-up round trips are discarded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from controller.errors import ConfigError, TransportError
from harness.run.processes import ManagedProcess, launcher_argv, stop_processes
from harness.transport.realtime import CpuLatencyRequest
from harness.transport.zenoh_backend import ZenohArgs, ZenohTransport, on_free_port
from harness.wire.enums import Counter, Role
from harness.wire.topics import Qos
from plant_emulator.plant import plant_core

WARMUP = 200
PAYLOAD = json.dumps({"seq": 0, "t_sample_ns": 0, "t_pub_ns": 0, "q_rad": [1.234567, 2.345678],
                      "ticks": [12345, 23456]}).encode()


def _row(name: str, rtt_ns: np.ndarray, **extra: Any) -> dict[str, Any]:
    return {"name": name, "p50_us": float(np.percentile(rtt_ns, 50) / 1e3),
            "p99_us": float(np.percentile(rtt_ns, 99) / 1e3), "n": int(rtt_ns.size), **extra}


def _peer(listen: list[str], connect: list[str]) -> ZenohTransport:
    """Peer mode, multicast scouting off, explicit endpoints: the nodes' set-up."""
    return ZenohTransport(ZenohArgs(connect=connect, listen=listen, mode="peer"))


# ------------------------------------------------------------------------------ echo processes
def _echo_zenoh(endpoint: str, prefix: str, inline: bool = False) -> int:
    """Echo every ping back as a pong; declares ``<prefix>/alive`` once its subscriber exists.

    ``inline``: the pong is put from the subscriber's callback (no thread hand-off), else the main
    thread puts it (callback into a queue). Exits on ``quit``, or when the benchmark's token
    ``<prefix>/bench`` disappears (its process died), or after ECHO_IDLE_S without ever seeing the
    benchmark. Waits on an event, never sleeps."""
    pings: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    wake = threading.Event()
    bench_state = {"seen": False, "gone": False}
    pub: Any = None

    def on_ping(s: Any) -> None:
        if inline and s.payload != b"quit" and pub is not None:
            pub.put(s.payload)
            return
        pings.put(s.payload)
        wake.set()

    def on_bench(k: str, alive: bool, t: int) -> None:
        bench_state["seen" if alive else "gone"] = True
        wake.set()

    with _peer([], [endpoint]) as tr:
        pub = tr.publisher(f"{prefix}/pong", Qos.CONTROL)
        tr.subscribe(f"{prefix}/ping", on_ping)
        tr.watch_tokens(f"{prefix}/bench", on_bench)
        token = tr.declare_token(f"{prefix}/alive")
        idle_until = time.monotonic() + ECHO_IDLE_S
        while not bench_state["gone"]:
            wake.wait(0.5)
            wake.clear()
            while not pings.empty():
                payload = pings.get_nowait()
                if payload == b"quit":
                    token.close()
                    return 0
                pub.put(payload)
            if not bench_state["seen"] and time.monotonic() > idle_until:
                break  # never saw the benchmark
        token.close()
    return 0


def _echo_udp(port: int) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(ECHO_IDLE_S)  # the benchmark went silent: give up instead of blocking forever
        s.sendto(b"hello", ("127.0.0.1", port))
        while True:
            try:
                data, addr = s.recvfrom(65536)
            except TimeoutError:
                return 1
            if data == b"quit":
                return 0
            s.sendto(data, addr)


# ------------------------------------------------------------------------------ measurements
ECHO_IDLE_S = 30.0  # an echo process that hears nothing for this long exits
READY_TIMEOUT_S = 30.0  # the echo must be up (token, then a probe answered) within this
TRIP_TIMEOUT_S = 1.0  # a round trip not answered within this is counted lost
MAX_ROUND_TRIPS = 1_000_000  # --steps: at ~0.2 ms a trip, minutes per round-trip row
MAX_LOST_FRACTION = 0.01  # more lost round trips than this fraction: TransportError (the p99 means nothing)


def _payload(i: int) -> bytes:
    """PAYLOAD with the trip number in front ('<i>|'), so late pongs of lost trips are recognised."""
    return f"{i}|".encode() + PAYLOAD


def _ping_pong(send: Any, poll: Any, samples: int, what: str) -> tuple[np.ndarray, int]:
    """WARMUP + samples round trips: ``send(bytes)``; ``poll(timeout_s)`` -> bytes | None, blocking
    until an answer or the timeout (a blocking wait releases the GIL: a busy poll would keep Zenoh's
    callback thread waiting up to the interpreter's 5 ms switch interval). Returns (rtt_ns of the
    answered measured trips, lost trips). A pong whose number is not the current trip's (a late
    answer to a trip already counted lost) is discarded."""
    clock = time.perf_counter_ns
    out = np.empty(samples, dtype=np.int64)
    n = lost = 0
    limit_ns = int(TRIP_TIMEOUT_S * 1e9)
    for i in range(-WARMUP, samples):
        tag = _payload(i)
        t0 = clock()
        send(tag)
        while True:
            data = poll(max(0.0, (limit_ns - (clock() - t0)) / 1e9))
            now = clock()
            if data == tag:
                if i >= 0:
                    out[n] = now - t0
                    n += 1
                break
            if now - t0 > limit_ns:
                if i >= 0:
                    lost += 1
                break
        _check_lost(what, lost, i + 1, samples)
    return _answered(what, out, n, lost)


def _check_lost(what: str, lost: int, trips: int, samples: int) -> None:
    """TransportError once more than MAX_LOST_FRACTION of the samples (at least 1) were lost."""
    if lost > max(1, int(MAX_LOST_FRACTION * samples)):
        raise TransportError(f"{what}: {lost} of {trips} round trips lost (no answer within {TRIP_TIMEOUT_S:g} s)")


def _answered(what: str, out: np.ndarray, n: int, lost: int) -> tuple[np.ndarray, int]:
    """(the n measured round trips, lost); TransportError when none was answered."""
    if n == 0:
        raise TransportError(f"{what}: no round trip answered")
    return out[:n], lost


class _CallbackChain:
    """Round trips sent from the pong's callback: no thread hand-off on the benchmark's side either.

    Trip i+1 is put by the callback that receives pong i; the main thread only waits for the end and
    counts a trip lost (then sends the next one) when no pong came within TRIP_TIMEOUT_S."""

    def __init__(self, send: Any, samples: int, what: str) -> None:
        self.send, self.samples, self.what = send, samples, what
        self.clock = time.perf_counter_ns
        self.out = np.empty(samples, dtype=np.int64)
        self.n = self.lost = 0
        self.i = -WARMUP
        self.tag = b""
        self.t0 = 0
        self.lock = threading.Lock()
        self.done = threading.Event()

    def _fire(self) -> None:  # lock held
        self.tag = _payload(self.i)
        self.t0 = self.clock()
        self.send(self.tag)

    def _next(self) -> None:  # lock held
        self.i += 1
        if self.i >= self.samples:
            self.done.set()
        else:
            self._fire()

    def on_pong(self, payload: bytes) -> None:
        now = self.clock()
        with self.lock:
            if self.done.is_set() or payload != self.tag:
                return  # a late pong of a trip counted lost
            if self.i >= 0:
                self.out[self.n] = now - self.t0
                self.n += 1
            self._next()

    def run(self) -> tuple[np.ndarray, int]:
        limit_ns = int(TRIP_TIMEOUT_S * 1e9)
        with self.lock:
            self._fire()
        while not self.done.wait(TRIP_TIMEOUT_S / 4):
            with self.lock:
                if self.done.is_set() or self.clock() - self.t0 <= limit_ns:
                    continue
                if self.i >= 0:
                    self.lost += 1
                try:
                    _check_lost(self.what, self.lost, self.i + 1, self.samples)
                except TransportError:
                    self.done.set()  # no callback sends another trip
                    raise
                self._next()
        return _answered(self.what, self.out, self.n, self.lost)


def _held_round_trip(samples: int, tmp: Path) -> dict[str, Any]:
    """``zenoh_rtt`` measured while this process holds a CPU latency limit of 0 (the whole machine's idle CPUs
    polling, as while a run's nodes hold it): ``zenoh_rtt_cpu_latency0``."""
    with CpuLatencyRequest(0) as req:
        if not req.held:
            raise TransportError(f"zenoh_rtt_cpu_latency0: {req.why}")
        row = zenoh_round_trip(samples, tmp)
    return {**row, "name": "zenoh_rtt_cpu_latency0", "cpu_latency_us": 0}


def cpu_latency_comparison(rows: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The round trip, the 100 Hz command path and the on_sensor measurement age with ``transport.cpu_latency_us
    = 0`` beside the default rows of the same run, and ``text``, a line saying so (None when those rows were not
    measured). Not a target: the targets judge the default configuration; this shows what the option changes,
    the ratios to the round trip included."""
    rtt0, loop0 = rows.get("zenoh_rtt_cpu_latency0"), rows.get("loop_latency_100hz_cpu_latency0")
    sensor0 = rows.get("loop_latency_100hz_on_sensor_cpu_latency0")
    rtt, loop, sensor = rows.get("zenoh_rtt"), rows.get("loop_latency_100hz"), rows.get("loop_latency_100hz_on_sensor")
    if rtt0 is None or loop0 is None or sensor0 is None or rtt is None or loop is None or sensor is None:
        return None
    out = {"held": loop0.get("cpu_latency_us") == 0 == sensor0.get("cpu_latency_us"),
           "zenoh_rtt_p50_us": rtt0["p50_us"], "default_zenoh_rtt_p50_us": rtt["p50_us"],
           "command_path_p50_us": loop0.get("command_path_p50_us"),
           "default_command_path_p50_us": loop.get("command_path_p50_us"),
           "measurement_age_p50_us": sensor0.get("measurement_age_p50_us"),
           "default_measurement_age_p50_us": sensor.get("measurement_age_p50_us")}
    if any(v is None for v in out.values()):
        return None
    path0, path, age0, age = (out["command_path_p50_us"], out["default_command_path_p50_us"],
                              out["measurement_age_p50_us"], out["default_measurement_age_p50_us"])
    out["text"] = (
        f"transport.cpu_latency_us = 0 ({'held by the loop nodes' if out['held'] else 'NOT held by every loop node'}; "
        f"by the bench for the round trip), "
        f"beside the default: Zenoh round trip p50 {rtt0['p50_us']:.4g} us ({rtt['p50_us']:.4g}); 100 Hz command path "
        f"p50 {path0:.4g} us ({path:.4g}) = {path0 / rtt0['p50_us']:.3g} x its round trip ({path / rtt['p50_us']:.3g} x); "
        f"on_sensor measurement age p50 {age0:.4g} us ({age:.4g}) = {age0 / rtt0['p50_us']:.3g} x "
        f"({age / rtt['p50_us']:.3g} x)")
    return out


def zenoh_round_trip(samples: int, tmp: Path, inline: bool = False) -> dict[str, Any]:
    """The Zenoh round trip; ``inline``: both sides answer in their subscriber's callback (``zenoh_rtt_inline``:
    no thread hand-off at either end, as the loop's nodes take samples with ``transport.delivery = "inline"``)."""
    prefix = f"bench/{os.getpid()}{'i' if inline else ''}"
    tr, endpoint = on_free_port(lambda e: _peer([e], []))
    pongs: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    alive = threading.Event()
    chain: list[_CallbackChain] = []  # set once the echo answers: then pongs go to the chain

    def on_pong(s: Any) -> None:
        if chain:
            chain[0].on_pong(s.payload)
        else:
            pongs.put(s.payload)

    with tr:
        tr.subscribe(f"{prefix}/pong", on_pong)
        tr.watch_tokens(f"{prefix}/alive", lambda k, up, t: alive.set() if up else None)
        me = tr.declare_token(f"{prefix}/bench")
        pub = tr.publisher(f"{prefix}/ping", Qos.CONTROL)
        echo_args = ["--echo-zenoh", endpoint, prefix] + (["--inline"] if inline else [])
        proc = ManagedProcess("zenoh-echo", launcher_argv("harness.bench.transport", echo_args),
                              tmp / "zenoh-echo.log").start()
        try:
            deadline = time.monotonic() + READY_TIMEOUT_S
            while not alive.wait(0.05):  # the echo declares its token after its subscriber
                if time.monotonic() > deadline or proc.exit_code() is not None:
                    raise TransportError(f"zenoh echo process not ready within {READY_TIMEOUT_S:g} s "
                                         f"(exit code {proc.exit_code()}; log {tmp / 'zenoh-echo.log'})")
            # The token says the echo exists, not that the ping/pong routes are in place: probe until a
            # pong comes back (the handshake replaces a guessed sleep).
            probe = b"probe"
            answered = False
            while not answered:
                if time.monotonic() > deadline or proc.exit_code() is not None:
                    raise TransportError(f"zenoh echo process never answered a probe within {READY_TIMEOUT_S:g} s")
                pub.put(probe)
                t_probe = time.monotonic() + 0.05
                while not answered and (wait_s := t_probe - time.monotonic()) > 0:
                    try:
                        answered = pongs.get(timeout=wait_s) == probe
                    except queue.Empty:
                        break

            def poll(timeout_s: float) -> bytes | None:
                try:
                    return pongs.get(timeout=timeout_s)
                except queue.Empty:
                    return None

            if inline:
                chain.append(_CallbackChain(pub.put, samples, "zenoh round trip (inline)"))
                out, lost = chain[0].run()
            else:
                out, lost = _ping_pong(pub.put, poll, samples, "zenoh round trip")
            pub.put(b"quit")
        finally:
            me.close()
            stop_processes([proc], grace_s=2.0)
    if inline:
        return _row("zenoh_rtt_inline", out, lost=lost, topology="2 peers, tcp/127.0.0.1, express, REAL_TIME, DROP; "
                    "each side puts from its subscriber's callback")
    return _row("zenoh_rtt", out, lost=lost, topology="2 peers, tcp/127.0.0.1, express, REAL_TIME, DROP; "
                "callback into a queue, blocking get")


def udp_round_trip(samples: int, tmp: Path) -> dict[str, Any]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(READY_TIMEOUT_S)
        port = s.getsockname()[1]
        proc = ManagedProcess("udp-echo", launcher_argv("harness.bench.transport", ["--echo-udp", str(port)]),
                              tmp / "udp-echo.log").start()
        try:
            try:
                _hello, peer = s.recvfrom(64)  # the echo's hello: it is bound and listening
            except TimeoutError:
                raise TransportError(f"udp echo process not ready within {READY_TIMEOUT_S:g} s") from None

            def poll(timeout_s: float) -> bytes | None:
                if timeout_s <= 0.0:
                    return None
                s.settimeout(timeout_s)
                try:
                    return s.recvfrom(65536)[0]
                except TimeoutError:
                    return None

            out, lost = _ping_pong(lambda b: s.sendto(b, peer), poll, samples, "udp round trip")
            s.sendto(b"quit", peer)
        finally:
            stop_processes([proc], grace_s=2.0)
    return _row("udp_rtt", out, lost=lost, topology="2 Python processes, UDP 127.0.0.1, blocking recvfrom")


def loop_latency(h_s: float, duration_s: float, tmp: Path, sensing_rate_hz: float, record: bool = False,
                 can: str = "none", sampling: str = "timer", delivery: str = "inline",
                 cpu_latency_us: int | None = None) -> dict[str, Any]:
    from harness.run.orchestrator import RunOptions, run_hil
    from harness.scenario import Scenario

    rate = round(1.0 / h_s)
    suffix = ("_recorder" if record else "") + ("" if can == "none" else "_can") + (
        "" if sampling == "timer" else f"_{sampling}") + ("" if delivery == "inline" else f"_{delivery}") + (
        "" if cpu_latency_us is None else f"_cpu_latency{cpu_latency_us}")
    rig = f"bench{rate}hz{suffix.replace('_', '')}{os.getpid()}"
    scenario = Scenario(rig=rig, h_s=h_s, duration_s=duration_s, sim={"transient_s": min(2.0, duration_s / 2)},
                        transport={"sensing_rate_hz": float(sensing_rate_hz), "sampling": sampling,
                                   "delivery": delivery, "cpu_latency_us": cpu_latency_us})
    summary = run_hil(scenario, tmp / rig, RunOptions(progress=None, handle_signals=False, theory=False, record=record,
                                                      report=False, can=can))
    lat = summary.loop_latency_s
    controller = summary.node_counters.get(Role.CONTROLLER, {})
    name = (f"loop_latency_{rate}hz" if rate < 1000 else f"loop_latency_{rate // 1000}khz") + suffix
    row: dict[str, Any] = {"name": name, "p50_us": None if lat is None else lat.p50 * 1e6,
                           "p99_us": None if lat is None else lat.p99 * 1e6, "n": 0 if lat is None else lat.n,
                           "max_us": None if lat is None else lat.max * 1e6,
                           "deadline_misses": summary.deadline_misses, "commands_applied": summary.commands_applied,
                           "commands_sent": _sent(summary, "cmd/wheel_torque"),
                           "commands_sampled": summary.commands_sampled,
                           "commands_not_applied": summary.commands_not_applied,
                           # timer mode: samples whose law ran before their instant, as the measurement arrived
                           "precomputed": controller.get(Counter.PRECOMPUTED, 0),
                           "precompute_undone": controller.get(Counter.PRECOMPUTE_UNDONE, 0),
                           "verdict": summary.verdict, "reasons": summary.reasons, "h_s": h_s, "duration_s": duration_s,
                           "sensing_rate_hz": sensing_rate_hz, "recorder": record, "sampling": sampling,
                           "delivery": delivery, "cpu_latency_us": _latency_held(summary),
                           "bus": summary.can.bus if summary.can is not None else None,
                           # how busy the CPUs were over the run window, and what each node's process used (CPUs)
                           "cpu_busy_fraction": summary.host.cpu_busy_fraction if summary.host is not None else None,
                           "cpu_use": dict(summary.stalls.cpu_use) if summary.stalls is not None else {}}
    for name_, p in (("sampling_interval", summary.sampling_interval_s), ("measurement_age", summary.measurement_age_s),
                     ("command_path", summary.command_path_s)):
        if p is not None:
            row[f"{name_}_p50_us"] = p.p50 * 1e6
            row[f"{name_}_p99_us"] = p.p99 * 1e6
    # the loop stage by stage, in order (summary.json loop_stages_s; none over CAN)
    row["stages_us"] = {stage: {"p50": p.p50 * 1e6, "p99": p.p99 * 1e6, "n": p.n}
                        for stage, p in summary.loop_stages_s.items()}
    return row


def _latency_held(summary: Any) -> int | None:
    """The CPU latency limit the plant and the controller both held in the run (None: not both)."""
    held = {p.scheduling.cpu_latency_us if p.scheduling is not None else None
            for name, p in summary.processes.items() if name in (Role.PLANT, Role.CONTROLLER)}
    return held.pop() if len(held) == 1 else None


def _sent(summary: Any, stream: str) -> int | None:
    """What the run's publishers of ``stream`` sent from start to stop (summary.json ``messages``)."""
    acc = summary.messages.get(stream)
    return None if acc is None else acc.sent


def _target(name: str, value: float | None, limit: float | None, unit: str, rule: str,
            strict: bool = False) -> dict[str, Any]:
    met = None if value is None or limit is None else bool(value < limit if strict else value <= limit)
    return {"name": name, "value": value, "limit": limit, "unit": unit, "rule": rule, "met": met}


def _khz_targets(label: str, khz: dict[str, Any]) -> list[dict[str, Any]]:
    """The three 1 kHz targets on one 1 kHz row."""
    expected = round(khz["duration_s"] / khz["h_s"])
    misses = khz["deadline_misses"]
    sampled, lost = khz.get("commands_sampled"), khz.get("commands_not_applied")
    if sampled and lost is not None:
        # of the commands the controller sampled in the window (its re-sends of a held torque for a late
        # measurement included), the ones never applied: matched one by one (summary.json commands_*)
        not_applied, rule = 100.0 * lost / sampled, f">= 99.9 % of the {sampled} commands sampled in the window applied"
    else:  # counts only (an older row): applied in the window against all the controller sent
        applied, sent = khz["commands_applied"], khz.get("commands_sent")
        not_applied = None if applied is None or not sent else max(0.0, 100.0 * (1 - applied / sent))
        rule = f">= 99.9 % of the {sent if sent else 'unknown number of'} commands sent applied"
    return [
        _target(f"{label} deadline misses", None if misses is None else 100.0 * misses / expected, 0.1, "%",
                f"< 0.1 % of the {expected} samples", strict=True),
        _target(f"{label} commands not applied", not_applied, 0.1, "%", rule),
        _target(f"{label} sampling interval p99", khz.get("sampling_interval_p99_us"), 1200.0, "us", "<= 1.2 ms"),
    ]


def transport_targets(rows: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue 12's targets, each judged on figures of this run (its baseline: the Zenoh round trip measured
    beside them). ``met`` is None where a figure is missing (a row that measured nothing). The 1 kHz
    targets on the direct row and, where measured, on ``loop_latency_1khz_recorder_can`` (the issue's
    case: the recorder and the bridge running too); the 100 Hz pair also against ``zenoh_rtt_inline``."""
    rtt = rows["zenoh_rtt"]["p50_us"]
    direct, on_sensor = rows["loop_latency_100hz"], rows["loop_latency_100hz_on_sensor"]
    full = rows.get("loop_latency_1khz_recorder_can")
    inline = rows.get("zenoh_rtt_inline")
    stricter = [] if inline is None else [  # the same two targets against the round trip without thread hand-offs
        _target("100 Hz command path p50 (inline round trip)", direct.get("command_path_p50_us"),
                1.5 * inline["p50_us"], "us", "<= 1.5 x the inline Zenoh round trip p50"),
        _target("100 Hz on_sensor measurement age p50 (inline round trip)", on_sensor.get("measurement_age_p50_us"),
                inline["p50_us"], "us", "<= the inline Zenoh round trip p50"),
    ]
    return [
        _target("100 Hz command path p50", direct.get("command_path_p50_us"), 1.5 * rtt, "us",
                "<= 1.5 x the Zenoh round trip p50"),
        _target("100 Hz command path p99", direct.get("command_path_p99_us"), 1000.0, "us", "<= 1 ms"),
        _target("100 Hz on_sensor measurement age p50", on_sensor.get("measurement_age_p50_us"), rtt, "us",
                "<= the Zenoh round trip p50"),
        *_khz_targets("1 kHz", rows["loop_latency_1khz"]),
        *([] if full is None else _khz_targets("1 kHz with recorder and bridge", full)),
        *stricter,
    ]


def format_targets(targets: list[dict[str, Any]]) -> str:
    """A line per target: the figure, the rule, met / not met."""
    lines = []
    for t in targets:
        value = "n/a" if t["value"] is None else f"{t['value']:.4g} {t['unit']}"
        verdict = {True: "met", False: "NOT MET", None: "not measured"}[t["met"]]
        lines.append(f"target: {t['name']} = {value} ({t['rule']}"
                     + ("" if t["limit"] is None else f": {t['limit']:.4g} {t['unit']}") + f"): {verdict}")
    return "\n".join(lines)


def bench_transport(samples: int = 10_000, loop_duration_s: float = 3.0) -> dict[str, Any]:
    """Zenoh vs UDP round trip (``samples`` each) and the HIL loop latency at 100 Hz and 1 kHz."""
    if not 1000 <= samples <= MAX_ROUND_TRIPS:
        raise ConfigError("--steps", samples, "at least 1000 round trips are needed for a meaningful p99, and at most "
                          f"{MAX_ROUND_TRIPS} (their times are kept in arrays allocated up front)")
    load_before = os.getloadavg()
    with CpuLatencyRequest(0) as probe:  # can this process hold the limit (root, a PM QoS device)?
        held = probe.held
    if not held:
        print(f"bench transport: no cpu_latency rows: {probe.why}", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="tarc-hil-bench-") as d:
        tmp = Path(d)

        def with_limit(row: Callable[[], dict[str, Any]]) -> list[dict[str, Any]]:
            return [row()] if held else []

        # each row with the limit right after its default row: the machine's drift between them stays small
        rows = [zenoh_round_trip(samples, tmp),
                *with_limit(lambda: _held_round_trip(samples, tmp)),
                zenoh_round_trip(samples, tmp, inline=True),
                udp_round_trip(samples, tmp),
                loop_latency(0.01, loop_duration_s, tmp, 200.0),
                *with_limit(lambda: loop_latency(0.01, loop_duration_s, tmp, 200.0, cpu_latency_us=0)),
                loop_latency(0.01, loop_duration_s, tmp, 200.0, delivery="queue"),
                loop_latency(0.01, loop_duration_s, tmp, 200.0, sampling="on_sensor"),
                *with_limit(lambda: loop_latency(0.01, loop_duration_s, tmp, 200.0, sampling="on_sensor",
                                                 cpu_latency_us=0)),
                loop_latency(0.01, loop_duration_s, tmp, 200.0, record=True),
                loop_latency(0.01, loop_duration_s, tmp, 200.0, can="auto"),
                loop_latency(0.001, loop_duration_s, tmp, 1000.0),
                loop_latency(0.001, loop_duration_s, tmp, 1000.0, record=True, can="auto")]
    by_name = {r["name"]: r for r in rows}
    zr, ur = by_name["zenoh_rtt"], by_name["udp_rtt"]
    return {
        "benchmark": "transport",
        "rows": rows,
        "targets": transport_targets(by_name),
        "cpu_latency": cpu_latency_comparison(by_name),
        "zenoh_over_udp_p50": zr["p50_us"] / ur["p50_us"] if ur["p50_us"] else None,
        "payload_bytes": len(PAYLOAD),
        "plant_core": plant_core(),  # the RK4 core the plant node runs (plant_emulator.plant)
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
                    "loadavg_1m_before": load_before[0], "loadavg_1m_after": os.getloadavg()[0]},
        "notes": "round trips: perf_counter_ns, 200 warm-up trips discarded; loop latency: CommandApplied.t_sample_ns "
                 "- meas_t_sample_ns of short orchestrated runs = measurement age + command path (over CAN the "
                 "measurement age starts at the bridge's receipt of the encoder frame, so the sensor frame's bus hop "
                 "is in the loop latency but not in the two parts)",
    }


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.bench.transport")
    ap.add_argument("--echo-zenoh", nargs=2, metavar=("ENDPOINT", "PREFIX"))
    ap.add_argument("--inline", action="store_true", help="with --echo-zenoh: answer in the subscriber's callback")
    ap.add_argument("--echo-udp", type=int, metavar="PORT")
    args = ap.parse_args(argv)
    if args.echo_zenoh:
        return _echo_zenoh(*args.echo_zenoh, inline=args.inline)
    if args.echo_udp:
        return _echo_udp(args.echo_udp)
    print(json.dumps(bench_transport(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
