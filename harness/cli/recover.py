"""Salvage a truncated or corrupt recording: every intact record rewritten as a valid MCAP.

After SIGKILL or a full disk, run.mcap has no footer; this walks the file record by record, keeps
every complete chunk whose CRC matches, and writes FILE.recovered.mcap (or --out). It prints what
was kept and what was lost, and where. Exit codes: 0 recovered (even partly: the report says what
was lost), 2 a bad file argument (missing, not a regular file — a pipe, say —, not an MCAP file;
the output exists, is a directory or cannot be written). The output appears only when complete: a
failure leaves no partial file and an existing OUT.mcap (--force) as it was.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from controller.errors import ConfigError, RecordingError
from harness.cli.common import EXIT_CONFIG, EXIT_OK, Formatter


def cmd_recover(args: argparse.Namespace) -> int:
    from pathlib import Path

    from harness.record import recover

    if args.out == "":
        raise ConfigError("--out", "", "must name the output file (it is empty; omit --out for FILE.recovered.mcap)")
    out = args.out if args.out is not None else str(Path(args.file).with_suffix(".recovered.mcap"))
    try:
        report = recover(args.file, out, overwrite=args.force)
    except RecordingError as exc:
        print(f"tarc-hil recover: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(report.text())
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("recover", help="salvage a truncated or corrupt recording into a valid MCAP file",
                       description=__doc__, formatter_class=Formatter)
    p.add_argument("file", metavar="FILE", help="the damaged recording (e.g. DIR/run.mcap after a crash)")
    p.add_argument("--out", metavar="OUT.mcap", help="where to write (default: FILE with .recovered.mcap)")
    p.add_argument("--force", action="store_true", help="overwrite OUT.mcap if it exists")
    p.set_defaults(func=cmd_recover)
