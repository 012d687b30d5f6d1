"""The ``damper-gateway`` command: one module per subcommand.

Each subcommand module has ``add_subparser(subparsers)``; the function it registers as
``func`` does the work. Errors of the project's own kind print one ``error: …`` line and
exit with status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from gateway import __version__
from gateway.errors import DamperGatewayError

SUBCOMMANDS = ("run", "emulate", "demo", "busload", "review", "replay", "export", "design",
               "analyze", "estimate", "simulate", "recover", "fleet")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="damper-gateway",
        description="Real-time damper-force estimation for a semi-active suspension.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show tracebacks of errors")
    sub = parser.add_subparsers(title="subcommands", dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(f"gateway.cli.{name}").add_subparser(sub, [common])
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # journald stamps every line itself; elsewhere the log carries its own time
    fmt = "%(levelname)s %(name)s: %(message)s"
    if "JOURNAL_STREAM" not in os.environ:
        fmt = "%(asctime)s " + fmt
    logging.basicConfig(level=logging.DEBUG if args.debug else logging.INFO, format=fmt,
                        stream=sys.stderr)
    try:
        return int(args.func(args) or 0)
    except DamperGatewayError as err:
        if args.debug:
            raise
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
