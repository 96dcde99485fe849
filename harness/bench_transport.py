"""`tarc-hil bench transport`: Zenoh round trip beside a raw UDP ping-pong, and the HIL loop at 100 Hz / 1 kHz.

Measured in the same run, on the same machine:

- ``zenoh_rtt``: round trip of a small JSON payload between two processes, both Zenoh peers
  (multicast scouting off), the echo process connecting to ``tcp/127.0.0.1:<free port>`` of the
  benchmark process; publishers ``CongestionControl.DROP``, ``Priority.REAL_TIME``, ``express=True``;
  the benchmark waits on a FIFO subscriber's blocking ``recv()``.
- ``udp_rtt``: the baseline — the same payload bounced between two Python processes over a
  plain UDP socket on 127.0.0.1 (blocking ``recvfrom``).
- ``loop_latency_100hz`` / ``loop_latency_1khz``: short runs of the real distributed loop through
  ``harness.orchestrator.run_hil`` (plant and controller nodes, the orchestrator's router and
  collector), h = 10 ms (sensing at the default 200 Hz) and h = 1 ms (sensing at 1 kHz): the loop
  latency (sensor sample → torque applied at the plant, from CommandApplied timestamps), its two
  parts (age of the measurement at the controller's sample instant; command path controller →
  plant) and the controller's deadline misses.

Times are ``perf_counter_ns`` around each round trip; 200 warm-up round trips are discarded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from controller.errors import ConfigError, TransportError
from harness.orchestrator import ManagedProcess, free_tcp_endpoint, launcher_argv, stop_processes

WARMUP = 200
PAYLOAD = json.dumps({"seq": 0, "t_sample_ns": 0, "t_pub_ns": 0, "q_rad": [1.234567, 2.345678],
                      "ticks": [12345, 23456]}).encode()


def _row(name: str, rtt_ns: np.ndarray, **extra: Any) -> dict[str, Any]:
    return {"name": name, "p50_us": float(np.percentile(rtt_ns, 50) / 1e3),
            "p99_us": float(np.percentile(rtt_ns, 99) / 1e3), "n": int(rtt_ns.size), **extra}


def _peer_config(listen: list[str], connect: list[str]) -> Any:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


# ------------------------------------------------------------------------------ echo processes
def _echo_zenoh(endpoint: str, prefix: str) -> int:
    import zenoh

    with zenoh.open(_peer_config([], [endpoint])) as session:
        pub = session.declare_publisher(f"{prefix}/pong", congestion_control=zenoh.CongestionControl.DROP,
                                        priority=zenoh.Priority.REAL_TIME, express=True)
        sub = session.declare_subscriber(f"{prefix}/ping")
        token = session.liveliness().declare_token(f"{prefix}/alive")
        for sample in sub:
            payload = sample.payload.to_bytes()
            if payload == b"quit":
                break
            pub.put(payload)
        token.undeclare()
    return 0


def _echo_udp(port: int) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.sendto(b"hello", ("127.0.0.1", port))
        while True:
            data, addr = s.recvfrom(65536)
            if data == b"quit":
                return 0
            s.sendto(data, addr)


# ------------------------------------------------------------------------------ measurements
def zenoh_round_trip(samples: int, tmp: Path) -> dict[str, Any]:
    import zenoh

    endpoint = free_tcp_endpoint()
    prefix = f"bench/{os.getpid()}"
    with zenoh.open(_peer_config([endpoint], [])) as session:
        sub = session.declare_subscriber(f"{prefix}/pong")
        alive = session.liveliness().declare_subscriber(f"{prefix}/alive", history=True)
        pub = session.declare_publisher(f"{prefix}/ping", congestion_control=zenoh.CongestionControl.DROP,
                                        priority=zenoh.Priority.REAL_TIME, express=True)
        proc = ManagedProcess("zenoh-echo", launcher_argv("harness.bench_transport", ["--echo-zenoh", endpoint, prefix]),
                              tmp / "zenoh-echo.log").start()
        try:
            if alive.recv() is None:  # blocks until the echo declared its token
                raise TransportError("zenoh echo process never became ready")
            time.sleep(0.1)  # let the echo's subscriber declaration settle
            out = np.empty(samples, dtype=np.int64)
            clock = time.perf_counter_ns
            for i in range(-WARMUP, samples):
                t0 = clock()
                pub.put(PAYLOAD)
                sub.recv()
                dt = clock() - t0
                if i >= 0:
                    out[i] = dt
            pub.put(b"quit")
        finally:
            stop_processes([proc], grace_s=2.0)
    return _row("zenoh_rtt", out, topology="2 peers, tcp/127.0.0.1, express, REAL_TIME")


def udp_round_trip(samples: int, tmp: Path) -> dict[str, Any]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(30.0)
        port = s.getsockname()[1]
        proc = ManagedProcess("udp-echo", launcher_argv("harness.bench_transport", ["--echo-udp", str(port)]),
                              tmp / "udp-echo.log").start()
        try:
            hello, peer = s.recvfrom(64)
            out = np.empty(samples, dtype=np.int64)
            clock = time.perf_counter_ns
            for i in range(-WARMUP, samples):
                t0 = clock()
                s.sendto(PAYLOAD, peer)
                s.recvfrom(65536)
                dt = clock() - t0
                if i >= 0:
                    out[i] = dt
            s.sendto(b"quit", peer)
        finally:
            stop_processes([proc], grace_s=2.0)
    return _row("udp_rtt", out, topology="2 Python processes, UDP 127.0.0.1")


def loop_latency(h_s: float, duration_s: float, tmp: Path, sensing_rate_hz: float) -> dict[str, Any]:
    from harness.orchestrator import run_hil
    from harness.scenario import Scenario

    rate = round(1.0 / h_s)
    rig = f"bench{rate}hz{os.getpid()}"
    scenario = Scenario(rig=rig, h_s=h_s, duration_s=duration_s, sim={"transient_s": min(2.0, duration_s / 2)},
                        transport={"sensing_rate_hz": float(sensing_rate_hz)})
    summary = run_hil(scenario, tmp / rig, progress=None, handle_signals=False, theory_wait_s=0.0)
    lat = summary.loop_latency_s
    name = f"loop_latency_{rate}hz" if rate < 1000 else f"loop_latency_{rate // 1000}khz"
    row: dict[str, Any] = {"name": name, "p50_us": None if lat is None else lat.p50 * 1e6,
                           "p99_us": None if lat is None else lat.p99 * 1e6, "n": 0 if lat is None else lat.n,
                           "max_us": None if lat is None else lat.max * 1e6,
                           "deadline_misses": summary.deadline_misses, "commands_applied": summary.commands_applied,
                           "verdict": summary.verdict, "reasons": summary.reasons, "h_s": h_s, "duration_s": duration_s,
                           "sensing_rate_hz": sensing_rate_hz}
    for name_, p in (("sampling_interval", summary.sampling_interval_s), ("measurement_age", summary.measurement_age_s),
                     ("command_path", summary.command_path_s)):
        if p is not None:
            row[f"{name_}_p50_us"] = p.p50 * 1e6
            row[f"{name_}_p99_us"] = p.p99 * 1e6
    return row


def bench_transport(samples: int = 10_000, loop_duration_s: float = 3.0) -> dict[str, Any]:
    """Zenoh vs UDP round trip (``samples`` each) and the HIL loop latency at 100 Hz and 1 kHz."""
    if samples < 1000:
        raise ConfigError("steps", samples, "at least 1000 round trips are needed for a meaningful p99")
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="tarc-hil-bench-") as d:
        tmp = Path(d)
        rows = [zenoh_round_trip(samples, tmp), udp_round_trip(samples, tmp),
                loop_latency(0.01, loop_duration_s, tmp, 200.0), loop_latency(0.001, loop_duration_s, tmp, 1000.0)]
    zr, ur = rows[0], rows[1]
    return {
        "benchmark": "transport",
        "rows": rows,
        "zenoh_over_udp_p50": zr["p50_us"] / ur["p50_us"] if ur["p50_us"] else None,
        "payload_bytes": len(PAYLOAD),
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
                    "loadavg_1m_before": load_before[0], "loadavg_1m_after": os.getloadavg()[0]},
        "notes": "round trips: perf_counter_ns, 200 warm-up trips discarded; loop latency: CommandApplied.t_sample_ns "
                 "- meas_t_sample_ns of short orchestrated runs = measurement age + command path",
    }


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.bench_transport")
    ap.add_argument("--echo-zenoh", nargs=2, metavar=("ENDPOINT", "PREFIX"))
    ap.add_argument("--echo-udp", type=int, metavar="PORT")
    args = ap.parse_args(argv)
    if args.echo_zenoh:
        return _echo_zenoh(*args.echo_zenoh)
    if args.echo_udp:
        return _echo_udp(args.echo_udp)
    print(json.dumps(bench_transport(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
