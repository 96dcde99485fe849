"""`tarc-hil security`: make a credentials bundle for multi-host runs with transport security
(``transport.security = "acl" | "tls"``) and print every node's command line (docs/security.md).

Each printed line (after its label) works pasted into a shell and runs the plan the bundle was made
for. On separate hosts every endpoint must be reachable from the others: give --router and, in acl
mode, --listen NODE=tcp/HOST:PORT for each accepting node (the output warns of loopback endpoints).
An --out that already holds a bundle is refused unless --force: a new bundle replaces its CA, keys
and passwords (the old bundle's own files are removed first), and the copies on other hosts stop
working.

Single-machine runs need none of this: the orchestrator generates fresh credentials for every run
in DIR/security/."""

from __future__ import annotations

import argparse
from typing import Any

from harness.cli.common import Formatter


def cmd_security(args: argparse.Namespace) -> int:
    from harness.run.security import bundle

    return bundle(args)


def register(sub: Any) -> None:
    from harness.run.security import add_arguments

    p = sub.add_parser("security", help="make a credentials bundle for multi-host secure runs", description=__doc__,
                       formatter_class=Formatter)
    add_arguments(p)
    p.set_defaults(func=cmd_security)
