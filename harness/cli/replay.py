"""Republish a recording's topics on Zenoh with their recorded timing (for subscribers that log, plot
or bridge them).

The messages of --topics (default: sensors/wheels) are put on hil/<rig>/<stream> (the recording's
rig unless --rig) in log-time order, at their recorded receive times scaled by 1/--speed, byte for
byte as recorded: their time stamps stay the recording's, so a live controller node fed this way
judges every measurement stale and answers zero torque (docs/recording.md). The first message waits
for --wait-for NODE's liveliness token (Zenoh drops what nobody subscribes to; a node declares its
token after its subscriptions). Exit codes: 0 replayed, 1 interrupted or the node did not appear, 2
a bad file argument or option.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import threading
from typing import Any

from controller.errors import ConfigError, RecordingError
from harness.cli.common import EXIT_CONFIG, EXIT_FAIL, EXIT_OK, Formatter, add_zenoh_flags, zenoh_args_from


def cmd_replay(args: argparse.Namespace) -> int:
    from harness.record import open_recording
    from harness.record.replay import replay, replay_plan
    from harness.scenario.model import RIG_PATTERN
    from harness.transport.lifecycle import on_signals
    from harness.transport.zenoh_backend import ZenohTransport

    if args.rig is not None and re.fullmatch(RIG_PATTERN, args.rig) is None:
        raise ConfigError("--rig", args.rig, "must be a rig name: letters, digits, '_' and '-' only (one Zenoh key "
                                             "segment of hil/<rig>/…)")
    if args.wait_for and re.fullmatch(RIG_PATTERN, args.wait_for) is None:  # '*' would match any node's token
        raise ConfigError("--wait-for", args.wait_for, "must be a node name: letters, digits, '_' and '-' only (one "
                                                       "Zenoh key segment of hil/<rig>/alive/<node>), or '' not to wait")
    if not (math.isfinite(args.wait_timeout) and args.wait_timeout > 0):
        raise ConfigError("--wait-timeout", args.wait_timeout, "must be a finite number of seconds > 0")
    try:
        rec = open_recording(args.mcap)
    except RecordingError as exc:
        print(f"tarc-hil replay: bad recording: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    items = replay_plan(rec, args.topics or None, args.speed)
    rig = args.rig if args.rig is not None else rec.rig
    streams = sorted({i.stream for i in items})
    stop = threading.Event()
    span = items[-1].offset_ns / 1e9 if items else 0.0
    with ZenohTransport(zenoh_args_from(args)) as tr, on_signals(lambda _n: stop.set()):
        # said once the session is open: a bad Zenoh flag is refused before any announcement of a replay
        print(f"tarc-hil replay: {len(items)} messages of {', '.join(streams) or 'nothing'} from {args.mcap} on "
              f"hil/{rig}/…, {span:.3f} s at speed {args.speed:g}", file=sys.stderr, flush=True)
        if args.wait_for:
            token = f"hil/{rig}/alive/{args.wait_for}"
            seen = threading.Event()
            handle = tr.watch_tokens(token, lambda _k, alive, _t: seen.set() if alive else None)
            try:
                if not seen.wait(args.wait_timeout) or stop.is_set():
                    print(f"tarc-hil replay: node {args.wait_for!r} did not appear (liveliness token {token}) "
                          f"within {args.wait_timeout:g} s", file=sys.stderr)
                    return EXIT_FAIL
            finally:
                handle.close()
        stats = replay(items, tr, rig, stop=stop.is_set)
    print(f"replayed {stats.total} messages ({', '.join(f'{k}: {v}' for k, v in sorted(stats.sent.items()))}); "
          f"late {stats.late}, max lateness {stats.max_lateness_ns / 1e6:.3f} ms")
    return EXIT_FAIL if stop.is_set() else EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("replay", help="republish a recording's topics on Zenoh with their recorded timing",
                       description=__doc__, formatter_class=Formatter)
    p.add_argument("mcap", metavar="RUN.mcap", help="the recording")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="time scale: 2 = twice as fast")
    p.add_argument("--topics", nargs="+", metavar="STREAM",
                   help="streams to republish, relative to hil/<rig>/ ('*' = every wire stream; default sensors/wheels)")
    p.add_argument("--rig", metavar="R", help="publish under hil/R/ (default: the recording's rig)")
    p.add_argument("--wait-for", default="controller", metavar="NODE",
                   help="wait for NODE's liveliness token hil/<rig>/alive/NODE before the first message ('' = do not wait)")
    p.add_argument("--wait-timeout", type=float, default=30.0, metavar="SECONDS", help="how long to wait for it")
    add_zenoh_flags(p, mode_default="the --zenoh-config file's, else peer: a replay reads no scenario")
    p.set_defaults(func=cmd_replay)
