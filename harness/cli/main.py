"""`tarc-hil`: thin commands, each calling one typed function; one error → exit-code mapping.

Exit codes: 0 success / pass, 1 failure (a run's verdict ``fail``, a diverged sim, an error while
running), 2 bad configuration or usage (the message names the value and the rule).
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Sequence

from harness.cli import bench, node, recover, replay, report, run, security, sim, sweep, theory
from harness.cli.common import EPILOG, Formatter, with_exit_codes


def _version() -> str:
    try:
        return version("tarc-hil")
    except PackageNotFoundError:  # running from a source tree
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tarc-hil",
        description="Hardware-in-the-loop test harness for the TARC controller of Roy & Kar (with TDC, F-TDC and "
                    "ASMC baselines): in-process sim, theory, distributed runs over Zenoh.",
        epilog=EPILOG, formatter_class=Formatter)
    parser.add_argument("--version", action="version", version=f"tarc-hil {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (sim, theory, run, sweep, node, bench, report, replay, recover, security):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(sweep.join_dash_values(sys.argv[1:] if argv is None else argv))
    try:
        return with_exit_codes(lambda: args.func(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
