"""What every command shares: exit codes, the scenario flags, the Zenoh flags, JSON output."""

from __future__ import annotations

import argparse
import json
import re
import sys
import tomllib
from typing import Any, Callable

from controller.errors import ConfigError, TarcHilError

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_CONFIG = 2

EPILOG = "exit codes: 0 success/pass, 1 failure (verdict fail, diverged, interrupted), 2 configuration error"

PLAIN_FLOAT = re.compile(r"[+-]?(\d+\.\d*|\.\d+)([eE][+-]?\d+)?")
"""A decimal fraction as people write it: a --set value of this shape is that float even where TOML
spells it otherwise (``.01``, ``1.``), not a string the numeric field would refuse. Digits alone
that TOML refuses (``007``) stay a string: a rig may be named so."""


class Formatter(argparse.RawDescriptionHelpFormatter):
    """Help with each meaningful default shown (not None, False or empty; not already in the text)
    and descriptions kept as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (default in (None, False, [], "", argparse.SUPPRESS) or "default" in text
                or action.option_strings == [] and action.nargs in (argparse.REMAINDER,)):
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return text + " (default: %(default)s)"
        return text


def with_exit_codes(fn: Callable[[], int], prefix: str = "tarc-hil") -> int:
    """Run ``fn`` and map its outcome to the exit codes (the one mapping of the project): its return
    value; 2 for a ConfigError, 1 for any other TarcHilError (the message on stderr, no traceback);
    0 for a broken pipe (``tarc-hil … | head``: what was asked is done)."""
    try:
        return int(fn())
    except ConfigError as exc:
        print(f"{prefix}: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except TarcHilError as exc:
        print(f"{prefix}: error: {exc}", file=sys.stderr)
        return EXIT_FAIL
    except BrokenPipeError:
        sys.stderr.close()
        return EXIT_OK


def print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=False))


def add_json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def check_one_output_form(args: argparse.Namespace) -> None:
    """--markdown and --json name two output forms: ConfigError when both are given."""
    if getattr(args, "markdown", False) and getattr(args, "json", False):
        raise ConfigError("--markdown", True, "cannot be combined with --json (one output form)")


def add_scenario_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario (file first, then these overrides)")
    g.add_argument("--scenario", metavar="FILE.toml", help="scenario file (default: the documented Pioneer-3 scenario)")
    g.add_argument("--controller", choices=["tarc", "ftdc", "tdc", "asmc"], help="control law")
    g.add_argument("--plant", choices=["pioneer3dx", "arm2"], help="plant model")
    g.add_argument("--h", type=float, dest="h_s", metavar="SECONDS", help="sampling interval h, s")
    g.add_argument("--duration", type=float, dest="duration_s", metavar="SECONDS", help="run length, s")
    g.add_argument("--payload-kg", type=float, metavar="KG", help="payload of the chosen plant, kg")
    g.add_argument("--seed", type=int, metavar="N", help="disturbance seed")
    g.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any scenario field by dotted key, value in TOML syntax (repeatable)")


def scenario_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Dotted-key overrides from the shared scenario flags (CLI wins over the file)."""
    ov: dict[str, Any] = {
        "controller.kind": getattr(args, "controller", None),
        "plant": getattr(args, "plant", None),
        "h_s": getattr(args, "h_s", None),
        "duration_s": getattr(args, "duration_s", None),
        "seed": getattr(args, "seed", None),
    }
    for item in getattr(args, "set", []) or []:
        k, sep, raw = item.partition("=")
        if not sep or not k.strip():
            raise ConfigError("--set", item, "must be KEY=VALUE with a dotted scenario key")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:  # a float TOML spells otherwise (.01, 1.): that float; else a string
            value = float(raw) if PLAIN_FLOAT.fullmatch(raw.strip()) else raw
        ov[k.strip()] = value
    return ov


def load_from_args(args: argparse.Namespace) -> Any:
    """The scenario of the shared flags: file, then overrides; --payload-kg goes to the chosen plant."""
    from harness.scenario import load_scenario

    scenario = load_scenario(getattr(args, "scenario", None), scenario_overrides(args))
    payload = getattr(args, "payload_kg", None)
    if payload is not None:
        scenario = scenario.with_overrides({f"{scenario.plant}.payload_kg": payload})
    return scenario


def add_zenoh_flags(p: argparse.ArgumentParser, mode_default: str = "the scenario's transport.mode") -> None:
    """The shared Zenoh flags (--connect, --listen, --zenoh-config, --cfg, --zenoh-mode); ``mode_default``:
    what --zenoh-mode's help names as its default."""
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable); default tcp/127.0.0.1:0 when all --connect are loopback")
    g.add_argument("--zenoh-config", dest="zenoh_config", metavar="FILE.json5", help="Zenoh JSON5 configuration file")
    g.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE",
                   help="insert a JSON5 VALUE at Zenoh config path KEY, e.g. transport/unicast/max_links:2 (repeatable)")
    g.add_argument("--zenoh-mode", dest="zenoh_mode", choices=["peer", "client", "router"],
                   help=f"Zenoh session mode (default: {mode_default})")


def zenoh_args_from(ns: argparse.Namespace) -> Any:
    """ZenohArgs from a namespace parsed with ``add_zenoh_flags``."""
    from harness.transport.zenoh_backend import ZenohArgs

    return ZenohArgs(connect=list(getattr(ns, "connect", None) or []), listen=list(getattr(ns, "listen", None) or []),
                     config_file=getattr(ns, "zenoh_config", None), cfg=list(getattr(ns, "cfg", None) or []),
                     mode=getattr(ns, "zenoh_mode", None))
