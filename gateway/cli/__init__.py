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
    """:func:`gateway.sim.scenarios.load_scenario`, a file first read through ``read_toml``.

    Binary, non-UTF-8, huge or deeply nested files are then one clean ``ConfigError``.
    """
    from gateway.errors import ConfigError
    from gateway.sim.scenarios import load_scenario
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


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _matrix_fault(key: str, m: object) -> str | None:
    """What is wrong with a JSON matrix (a list of rows of one length, of numbers)."""
    if not isinstance(m, list) or not all(isinstance(r, list) for r in m):
        return f"{key}: expected a list of rows (lists of numbers), found {type(m).__name__}"
    for i, row in enumerate(m):
        if len(row) != len(m[0]):
            return f"{key}: row {i} has {len(row)} values, row 0 has {len(m[0])}"
        for j, v in enumerate(row):
            if not _is_number(v):
                return f"{key}[{i}][{j}] = {v!r}: expected a number"
    return None


def _matrices_fault(key: str, mats: object) -> str | None:
    if not isinstance(mats, dict):
        return f"{key}: expected an object of named matrices, found {type(mats).__name__}"
    for name, m in mats.items():
        fault = _matrix_fault(f"{key}.{name}", m)
        if fault:
            return fault
    return None


#: top-level keys of an observer file and the JSON type each must have
_OBSERVER_TABLES = {"parameters": dict, "certificate": dict, "design": dict}


def observer_json_fault(data: object) -> str | None:
    """The first JSON value of a parsed observer file of the wrong type, or None.

    The checks of :meth:`ObserverFile.from_dict` convert as numpy does (``"1"``, ``true``
    read as numbers, ``2.0`` as version 2); a file is refused here first when a number is
    a string or a boolean, a table is a list, or a matrix is ragged, naming the key.
    Files that are not observer files at all are left to those checks.
    """
    if not isinstance(data, dict) or data.get("format") != "damper-gateway-observer":
        return None
    version = data.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        return f"version = {version!r}: expected an integer"
    if "sample_rate_hz" in data and not _is_number(data["sample_rate_hz"]):
        return f"sample_rate_hz = {data['sample_rate_hz']!r}: expected a number"
    for key, kind in _OBSERVER_TABLES.items():
        if key in data and not isinstance(data[key], kind):
            return f"{key}: expected an object, found {type(data[key]).__name__}"
    for key in ("method", "description"):
        if key in data and not isinstance(data[key], str):
            return f"{key} = {data[key]!r}: expected a string"
    names = data.get("state_names", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        return "state_names: expected a list of strings"
    x0 = data.get("x0", [])
    if not isinstance(x0, list) or not all(_is_number(v) for v in x0):
        return "x0: expected a list of numbers"
    if "matrices" in data:
        fault = _matrices_fault("matrices", data["matrices"])
        if fault:
            return fault
    sensor = data.get("sensor")
    if sensor is not None and not isinstance(sensor, dict):
        return f"sensor: expected an object or null, found {type(sensor).__name__}"
    adaptation = data.get("adaptation")
    if adaptation is None:
        return None
    if not isinstance(adaptation, dict):
        return f"adaptation: expected an object or null, found {type(adaptation).__name__}"
    every = adaptation.get("decide_every")
    if every is not None and (not isinstance(every, int) or isinstance(every, bool)):
        return f"adaptation.decide_every = {every!r}: expected a whole number of samples"
    for key in ("nis_time_s", "switch_ratio", "settle_s", "excitation_min_mps2"):
        if key in adaptation and not _is_number(adaptation[key]):
            return f"adaptation.{key} = {adaptation[key]!r}: expected a number"
    members = adaptation.get("members", [])
    if not isinstance(members, list):
        return f"adaptation.members: expected a list, found {type(members).__name__}"
    for i, member in enumerate(members):
        where = f"adaptation.members[{i}]"
        if not isinstance(member, dict):
            return f"{where}: expected an object, found {type(member).__name__}"
        if not isinstance(member.get("parameters", {}), dict):
            return f"{where}.parameters: expected an object"
        if "matrices" not in member:
            return f"{where}: no matrices"
        fault = _matrices_fault(f"{where}.matrices", member["matrices"])
        if fault:
            return fault
    return None


def load_observer(path: str | Path | None):
    """:meth:`ObserverFile.load`, any value fault in the file reported as its error.

    A file that parses but holds a value the checks do not expect (NaN, Infinity, a wrong
    type) is an :class:`ObserverFileError` naming the file, not a traceback.
    """
    from gateway.errors import ObserverFileError
    from gateway.observer.core import ObserverFile
    from gateway.util.fsutil import check_input_file, read_json

    if path is not None:  # bounded, strict JSON first: /dev/zero, NaN, nesting
        check_input_file(path, ObserverFileError, "observer file")
        fault = observer_json_fault(read_json(path, ObserverFileError, "observer file"))
        if fault:
            raise ObserverFileError(f"{path}: invalid observer file: {fault}")
    try:
        return ObserverFile.load(path)
    except DamperGatewayError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, OverflowError) as err:
        name = path if path is not None else "the shipped observer file"
        raise ObserverFileError(f"{name}: invalid observer file: {err}") from None
    except RecursionError:
        raise ObserverFileError(f"{path}: invalid observer file: nested too deeply") from None


def check_config_inputs(config) -> None:
    """The files a configuration names (DBC, observer), checked before a library reads them."""
    from gateway.errors import ConfigError
    from gateway.util.fsutil import check_input_file

    if config.dbc is not None:
        check_input_file(config.dbc, ConfigError, "DBC (gateway.dbc, --dbc)", limit=64 << 20)
    if config.observer is not None:
        check_input_file(config.observer, ConfigError, "observer file (gateway.observer)")
