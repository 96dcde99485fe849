"""``python -m harness.bench.security``: what transport security costs, each mode beside "off".

For each ``transport.security`` mode (off, acl, tls), measured in the same run on the same machine:

- ``rtt``: round trip of a 100-byte payload plant <-> controller, both sessions built from the run's
  security files exactly as the orchestrator writes them (router + plant + controller; acl: the
  controller's direct link to the plant; tls: gossip), in one process: the "controller" puts on
  ``cmd/wheel_torque``, a thread of the "plant" answers on ``sensors/wheels``; both sides wait on
  events set by the subscriber callbacks (so the GIL is free while they wait).
  ``link_s``: from opening the three sessions to the first answered round trip (handshakes,
  authentication, the direct link).
- ``loop``: a short ``run_hil`` of the default scenario with that mode (real node processes): the
  command path (controller sample -> torque applied, p50/p99), the loop latency p50, the clock
  exchange's round trip, the start-up time (``run_info`` -> ``start``: spawn, handshakes, readiness)
  and the verdict.

Figures are printed, never asserted (machines are noisy; the tests check behaviour only).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from harness.run.security import prepare_security
from harness.transport.security import MODES, with_scheme
from harness.transport.zenoh_backend import ZenohArgs, ZenohTransport, on_free_port, open_router
from harness.wire.plan import standard_plan
from harness.wire.topics import Qos, key

WARMUP = 200


def round_trip(mode: str, samples: int, tmp: Path) -> dict[str, Any]:
    rig = f"bench{int(time.monotonic_ns()) % 10**9}"
    plan = standard_plan(rig)
    files = prepare_security(plan, mode, tmp / f"sec-{mode}")
    cfg = {who: (str(p) if mode != "off" else None) for who, p in files.configs.items()}
    t0 = time.perf_counter()
    router, ep = on_free_port(lambda e: open_router([with_scheme(e, mode)], config_file=cfg.get("orchestrator")))  # type: ignore[arg-type]
    ep = with_scheme(ep, mode)  # type: ignore[arg-type]
    sessions = [router]
    try:
        def node(name: str) -> ZenohTransport:
            t = ZenohTransport(ZenohArgs(config_file=cfg.get(name), connect=[ep, *files.connect.get(name, [])]))
            sessions.append(t)
            return t

        plant, controller = node("plant"), node("controller")
        pings: collections.deque[bytes] = collections.deque()
        pongs: collections.deque[bytes] = collections.deque()
        got_ping, got_pong = threading.Event(), threading.Event()

        def on_ping(sample: Any) -> None:
            pings.append(sample.payload)
            got_ping.set()

        def on_pong(sample: Any) -> None:
            pongs.append(sample.payload)
            got_pong.set()

        plant.subscribe(key(rig, "cmd/wheel_torque"), on_ping)
        controller.subscribe(key(rig, "sensors/wheels"), on_pong)
        pub_cmd = controller.publisher(key(rig, "cmd/wheel_torque"), Qos.CONTROL)
        pub_sens = plant.publisher(key(rig, "sensors/wheels"), Qos.CONTROL)
        stop = threading.Event()

        def echo() -> None:  # the plant's side: waits (releasing the GIL), answers
            while not stop.is_set():
                if got_ping.wait(0.1):
                    got_ping.clear()
                    while pings:
                        pub_sens.put(pings.popleft())

        th = threading.Thread(target=echo, daemon=True)
        th.start()
        pad = b"x" * 90
        deadline = time.monotonic() + 30.0
        link_s = None
        while link_s is None:  # until the first answer: links up, handshakes done
            pub_cmd.put(b"hello" + pad)
            if got_pong.wait(0.05):
                link_s = time.perf_counter() - t0
            elif time.monotonic() > deadline:
                raise RuntimeError(f"{mode}: no round trip within 30 s")
        rtts: list[int] = []
        lost = 0
        for i in range(WARMUP + samples):
            msg = b"%08d" % i + pad
            pongs.clear()
            got_pong.clear()
            t1 = time.perf_counter_ns()
            pub_cmd.put(msg)
            answered = False
            while got_pong.wait(1.0):
                got_pong.clear()
                if msg in pongs:
                    answered = True
                    break
            t4 = time.perf_counter_ns()
            if not answered:
                lost += 1
            elif i >= WARMUP:
                rtts.append(t4 - t1)
        stop.set()
        th.join(timeout=5)
        arr = np.asarray(rtts, dtype=float)
        return {"rtt_p50_us": float(np.percentile(arr, 50) / 1e3), "rtt_p99_us": float(np.percentile(arr, 99) / 1e3),
                "n": int(arr.size), "lost": lost, "link_s": link_s}
    finally:
        for s in reversed(sessions):
            s.close()


def loop(mode: str, duration_s: float, tmp: Path) -> dict[str, Any]:
    from harness.run.orchestrator import RunOptions, run_hil
    from harness.scenario import load_scenario

    sc = load_scenario(None, {"rig": f"bl{mode}{int(time.monotonic_ns()) % 10**8}", "duration_s": duration_s,
                              "transport.security": mode})
    s = run_hil(sc, tmp / f"run-{mode}", RunOptions(theory=False, handle_signals=False, report=False))
    ev = {e.kind: e.t_ns for e in s.events if e.node == "orchestrator"}
    cp = s.command_path_s
    return {"verdict": s.verdict, "command_path_p50_us": None if cp is None else cp.p50 * 1e6,
            "command_path_p99_us": None if cp is None else cp.p99 * 1e6,
            "loop_latency_p50_us": None if s.loop_latency_s is None else s.loop_latency_s.p50 * 1e6,
            "clock_rtt_us": None if s.clock_sync is None or s.clock_sync.round_trip_ns is None
            else s.clock_sync.round_trip_ns / 1e3,
            "startup_s": (ev["start"] - ev["run_info"]) / 1e9 if "start" in ev and "run_info" in ev else None,
            "watchdog_trips": s.watchdog_trips}


def bench_security(samples: int = 2000, duration_s: float = 3.0, modes: tuple[str, ...] = MODES) -> dict[str, Any]:
    out: dict[str, Any] = {"samples": samples, "loop_duration_s": duration_s, "rows": []}
    with tempfile.TemporaryDirectory(prefix="tarc-hil-bench-sec-") as d:
        tmp = Path(d)
        for mode in modes:
            row = {"mode": mode, **round_trip(mode, samples, tmp)}
            if duration_s > 0:
                row.update(loop(mode, duration_s, tmp))
            out["rows"].append(row)
    return out


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.bench.security", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=2000, help="round trips per mode (default 2000)")
    p.add_argument("--duration", type=float, default=3.0, help="length of each loop run, s; 0 = no loop runs")
    p.add_argument("--json", action="store_true", help="print JSON")
    args = p.parse_args(argv)
    res = bench_security(args.samples, args.duration)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"{'mode':5} {'rtt p50 µs':>10} {'rtt p99 µs':>10} {'link s':>7} | {'cmd path p50 µs':>15} "
          f"{'p99 µs':>8} {'loop p50 µs':>11} {'clock rtt µs':>12} {'start-up s':>10} verdict")
    for r in res["rows"]:
        print(f"{r['mode']:5} {_fmt(r['rtt_p50_us'], '10.0f')} {_fmt(r['rtt_p99_us'], '10.0f')} "
              f"{_fmt(r['link_s'], '7.3f')} | {_fmt(r.get('command_path_p50_us'), '15.0f')} "
              f"{_fmt(r.get('command_path_p99_us'), '8.0f')} {_fmt(r.get('loop_latency_p50_us'), '11.0f')} "
              f"{_fmt(r.get('clock_rtt_us'), '12.0f')} {_fmt(r.get('startup_s'), '10.2f')} {r.get('verdict', '-')}")
    print(f"({res['samples']} round trips per mode, one process, two sessions; loop: {res['loop_duration_s']:g} s runs "
          "of the default scenario with real node processes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
