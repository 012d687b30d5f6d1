"""The ``damper-gateway`` command: one module per subcommand.

Each subcommand module has ``add_subparser(subparsers, parents)``; the function it
registers as ``func`` does the work and returns an exit status
(:class:`gateway.errors.ExitStatus`). Every error a user can cause prints one
``error: …`` line and exits with status 2; ``--debug`` shows the traceback instead.
``--log-level``/``-v``/``-q`` set the log's threshold; under systemd (``JOURNAL_STREAM``
naming standard error) each log line carries its syslog priority as a ``<N>`` prefix, so
``journalctl -p warning`` finds the warnings.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
from collections.abc import Sequence
from typing import TextIO, cast

from gateway._version import __version__
from gateway.errors import DamperGatewayError, ExitStatus

SUBCOMMANDS = (
    "run",
    "emulate",
    "demo",
    "busload",
    "review",
    "replay",
    "export",
    "design",
    "analyze",
    "estimate",
    "simulate",
    "recover",
    "fleet",
    "compile",
    "identify",
    "predict",
)

#: the environment a subcommand runs with unless the user's own says otherwise, set before
#: its module (and numpy) is imported: the daemon's arithmetic is small matrices in one
#: thread, where OpenBLAS's threads only cost (numpy's and scipy's: scipy's ``expm`` of the
#: bridging's 17 × 17 matrices takes 5 – 8 ms with two threads, 0.05 ms with one; the same
#: bits), and they spin on the cores the loop needs
SUBCOMMAND_ENVIRONMENT = {"run": {"OPENBLAS_NUM_THREADS": "1"}}


LEVELS = ("debug", "info", "warning", "error", "critical")
#: syslog priorities (sd-daemon(3) prefixes) of the logging levels
SYSLOG_PRIORITY = {
    logging.DEBUG: 7,
    logging.INFO: 6,
    logging.WARNING: 4,
    logging.ERROR: 3,
    logging.CRITICAL: 2,
}


def _add_common(parser: argparse.ArgumentParser, default: object) -> None:
    parser.add_argument(
        "--debug",
        action="store_true",
        default=default,
        help="show tracebacks of errors (and log at debug level)",
    )
    parser.add_argument(
        "--log-level",
        choices=LEVELS,
        type=str.lower,
        default=default,
        help="log threshold (default info)",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=default, help="log more (-v: debug)"
    )
    parser.add_argument(
        "-q",
        "--quiet",
        action="count",
        default=default,
        help="log less (-q: warnings only, -qq: errors only)",
    )


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line; with ``command`` (a subcommand's name) only that subcommand's
    module is imported, so ``run`` does not load what ``design`` or ``fleet`` need."""
    parser = argparse.ArgumentParser(
        prog="damper-gateway",
        description="Real-time damper-force estimation for a semi-active suspension.",
        epilog="exit status: 0 ok, 1 unexpected failure, 2 bad input or usage, "
        "3 a check failed (e.g. bus load over budget), 130 interrupted, 141 the reader of "
        "standard output left, 143 terminated",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    _add_common(parser, None)
    common = argparse.ArgumentParser(add_help=False)
    _add_common(common, argparse.SUPPRESS)
    sub = parser.add_subparsers(title="subcommands", dest="command", metavar="COMMAND")
    sub.required = True
    for name in (command,) if command in SUBCOMMANDS else SUBCOMMANDS:
        importlib.import_module(f"gateway.cli.{name}").add_subparser(sub, [common])
    return parser


def under_journald(stream: TextIO | None = None) -> bool:
    """True when ``stream`` (standard error) is the journal stream ``JOURNAL_STREAM`` names.

    systemd.exec(5): ``JOURNAL_STREAM=DEVICE:INODE`` of the journal-connected output;
    matching standard error's, the process is logging straight to the journal.
    """
    value = os.environ.get("JOURNAL_STREAM", "")
    try:
        dev, ino = (int(v) for v in value.split(":"))
        st = os.fstat((stream or sys.stderr).fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


class JournalFormatter(logging.Formatter):
    """Prefix every line of a record with its ``<N>`` syslog priority (sd-daemon(3))."""

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{SYSLOG_PRIORITY.get(record.levelno, 6 if record.levelno < 30 else 3)}>"
        return "\n".join(prefix + line for line in super().format(record).splitlines())


def log_level(args: argparse.Namespace) -> int:
    """The threshold from ``--log-level``, ``-v``/``-q`` and ``--debug`` (in that order)."""
    if getattr(args, "log_level", None):
        return cast(int, getattr(logging, args.log_level.upper()))
    if getattr(args, "debug", False):
        return logging.DEBUG
    shift = (getattr(args, "verbose", None) or 0) - (getattr(args, "quiet", None) or 0)
    return max(logging.DEBUG, min(logging.CRITICAL, logging.INFO - 10 * shift))


def configure_logging(level: int) -> bool:
    """Log to standard error (journald's own prefixes there); True when under journald."""
    journal = under_journald()
    handler = logging.StreamHandler(sys.stderr)
    if journal:  # journald stamps every line itself
        handler.setFormatter(JournalFormatter("%(levelname)s %(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
    return journal


def user_error(err: BaseException) -> str | None:
    """The one-line message of an exception a user's input or environment can cause.

    The project's own errors, and the built-ins that bad input reaches before a check can
    (an unreadable file, memory, nesting, encoding); None for anything else (a bug).
    """
    if isinstance(err, DamperGatewayError):
        return str(err)
    if isinstance(err, OSError):
        where = f"{err.filename}: " if err.filename else ""
        return f"{where}{err.strerror or err}"
    if isinstance(err, MemoryError):
        return "not enough memory for this input (is a duration or a file far too large?)"
    if isinstance(err, RecursionError):
        return "input nested too deeply"
    if isinstance(err, UnicodeDecodeError):
        return f"input is not UTF-8 text ({err.reason} at byte {err.start})"
    return None


def closed_pipe(err: BaseException | None) -> bool:
    """True when ``err`` is, or was raised while handling, a write to a closed pipe
    (``BrokenPipeError``; a writer's ``DataError`` wrapping one)."""
    seen = 0
    while err is not None and seen < 16:
        if isinstance(err, BrokenPipeError):
            return True
        err = err.__cause__ or err.__context__
        seen += 1
    return False


def _quiet_stdout() -> None:
    """Standard output to /dev/null: the interpreter's last flush finds no closed pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _terminated(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if a in SUBCOMMANDS), None)
    for key, value in SUBCOMMAND_ENVIRONMENT.get(command or "", {}).items():
        os.environ.setdefault(key, value)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    args.debug = bool(getattr(args, "debug", False))
    journal = configure_logging(log_level(args))
    # SIGTERM unwinds like Ctrl-C (temporary files removed); run and emulate install their own
    signal.signal(signal.SIGTERM, _terminated)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return ExitStatus.INTERRUPTED
    except Exception as err:
        if closed_pipe(err):  # `damper-gateway … -o - | head`: the reader left
            _quiet_stdout()
            return ExitStatus.PIPE_CLOSED
        message = user_error(err)
        if message is None or args.debug:
            raise
        print(f"{'<3>' if journal else ''}error: {message}", file=sys.stderr)
        return ExitStatus.BAD_INPUT
