"""Rebuild a run's summary.json and write its PNG plots and self-contained HTML report, from RUN.mcap alone.

It prints the summary table and where the files are. DIR (default: report/ beside the recording,
where `tarc-hil run` puts its own) gets summary.json (the same keys and values as the run's),
report.html and one PNG per plot. Exit codes: 0 written (whatever the run's verdict), 2 a bad
file argument (not an MCAP file, a truncated or corrupt one — `tarc-hil recover FILE` salvages
it —, a foreign recording) or an unusable --out (a file, a run's own directory — DIR/summary.json
is the run's: report into DIR/report —, or one that cannot be written).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from controller.errors import RecordingError
from harness.cli.common import EXIT_CONFIG, EXIT_OK, Formatter, add_json_flag, print_json


def cmd_report(args: argparse.Namespace) -> int:
    from harness.report.build import build_report
    from harness.report.text import summary_table

    try:
        rep = build_report(args.mcap, args.out, theory=not args.no_theory)
    except RecordingError as exc:
        print(f"tarc-hil report: bad recording: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if args.json:
        print_json(rep.summary.to_json())
        return EXIT_OK
    print(summary_table(rep.summary))
    print(f"\nsummary: {rep.summary_path}\nreport:  {rep.html_path}\nplots:   "
          + ", ".join(p.name for p in rep.plots.values()))
    for note in rep.series.bounds.notes:
        print(f"note: {note}")
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("report", help="summary.json, PNG plots and an HTML report from a run's recording",
                       description=__doc__, formatter_class=Formatter)
    p.add_argument("mcap", metavar="RUN.mcap", help="the recording (DIR/run.mcap of `tarc-hil run`)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: report/ beside the recording)")
    p.add_argument("--no-theory", action="store_true",
                   help="do not compute the sampled-data bounds marked on the histograms")
    add_json_flag(p)
    p.set_defaults(func=cmd_report)
