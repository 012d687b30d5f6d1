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
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from gateway import __version__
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

#: the signals that stop ``run`` and ``emulate`` cleanly, a hang-up (terminal or ssh session
#: gone) as SIGTERM: no reload (the recording's writer process ignores all three)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)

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


def finite(text: str) -> float:
    """An ``argparse`` type: a finite number (``nan``, ``inf`` refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line; with ``command`` (a subcommand's name) only that subcommand's
    module is imported, so ``run`` does not load what ``design`` or ``fleet`` need."""
    parser = argparse.ArgumentParser(
        prog="damper-gateway",
        description="Real-time damper-force estimation for a semi-active suspension.",
        epilog="exit status: 0 ok, 1 unexpected failure, 2 bad input or usage, "
        "3 a check failed (e.g. bus load over budget), 130 interrupted, 143 terminated",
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


def under_journald(stream=None) -> bool:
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
        return getattr(logging, args.log_level.upper())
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
    except BrokenPipeError:  # `damper-gateway … | head`: the reader left
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except OSError:
            pass
        return ExitStatus.INTERNAL
    except Exception as err:
        message = user_error(err)
        if message is None or args.debug:
            raise
        print(f"{'<3>' if journal else ''}error: {message}", file=sys.stderr)
        return ExitStatus.BAD_INPUT


def load_scenario_checked(name: str | Path):
    """:func:`gateway.sim.scenario_file.load_scenario`, a file first read through ``read_toml``.

    Binary, non-UTF-8, huge or deeply nested files are then one clean ``ConfigError``.
    """
    from gateway.errors import ConfigError
    from gateway.sim import load_scenario
    from gateway.util.fsutil import check_input_file, read_toml

    if Path(name).exists():  # a FIFO or a device would block or never end
        check_input_file(name, ConfigError, "scenario")
        read_toml(name, ConfigError, "scenario")
    return load_scenario(name)


#: Peak bytes the plant simulation holds per output sample (measured: ≈ 1 430 at a
#: 10 kHz plant rate and 1 kHz sensors: states, sensors, road and noise arrays)
SIM_BYTES_PER_SAMPLE = 1500


def check_scenario_size(
    sc, *, output_bytes_per_sample: int = 0, output: str | Path | None = None
) -> None:
    """Refuse, before any work, a scenario whose samples cannot fit in memory (or on disk)."""
    import shutil

    from gateway.errors import ConfigError

    if not math.isfinite(sc.duration_s) or sc.duration_s <= 0:
        raise ConfigError(
            f"scenario {sc.name!r}: duration_s = {sc.duration_s!r}: expected a finite number > 0"
        )
    n = sc.duration_s * sc.sample_rate_hz
    need = n * SIM_BYTES_PER_SAMPLE
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        avail = None
    if avail and need > 0.8 * avail:
        raise ConfigError(
            f"scenario {sc.name!r}: duration_s = {sc.duration_s:g} s at "
            f"{sc.sample_rate_hz:g} Hz is {n:.3g} samples, about "
            f"{need / 2**30:.3g} GiB to simulate; {avail / 2**30:.3g} GiB free"
        )
    if output is not None and output_bytes_per_sample:
        directory = Path(output).parent
        try:
            free = shutil.disk_usage(directory).free
        except OSError:
            return
        size = n * output_bytes_per_sample
        if size > free:
            raise ConfigError(
                f"scenario {sc.name!r}: {n:.3g} samples make about "
                f"{size / 2**30:.3g} GiB of output; {directory} has "
                f"{free / 2**30:.3g} GiB free"
            )


def load_observer(path: str | Path | None):
    """:meth:`ObserverFile.read <gateway.observer.file.ObserverFile.read>`: the observer file
    read and checked once, any value fault in it reported as its error."""
    from gateway.observer import ObserverFile

    return ObserverFile.read(path)


def check_config_inputs(config) -> None:
    """The files a configuration names (DBC, observer), checked before a library reads them."""
    from gateway.errors import ConfigError
    from gateway.util.fsutil import check_input_file

    if config.dbc is not None:
        check_input_file(config.dbc, ConfigError, "DBC (gateway.dbc, --dbc)", limit=64 << 20)
    if config.observer is not None:
        check_input_file(config.observer, ConfigError, "observer file (gateway.observer)")
