"""Configuration: python-can's sources, a TOML file and command-line flags → one validated object.

Order, later wins (each key on its own):

1. built-in defaults: python-can's in-process ``virtual`` interface on channel
   ``damper-bench`` (the bench in one process: ``demo``, the loopback, the tests; ``run``,
   ``emulate`` and ``replay --bus`` refuse it unless it is asked for,
   :meth:`BusConfig.require_chosen`); no bitrate, so an interface keeps its own
   (SocketCAN's is set with ``ip link``);
2. python-can's own configuration, as ``can.logger`` and :func:`can.Bus` read it
   (:mod:`can.util`): the files ``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``
   (section ``[default]``, later files win), then the environment: ``CAN_CONFIG`` (a JSON
   object), ``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``;
3. the TOML file (``--config``): ``[bus]``, ``[gateway]``, ``[messages]``, ``[record]``;
4. the command line: python-can's bus flags (:func:`can.cli.add_bus_arguments`: ``-i/-c/-b``,
   ``--fd``, ``--data-bitrate``, ``--timing``, ``--bus-kwargs``) and the subcommand's own.

python-can's sources are the machine's and the user's defaults for every python-can tool;
the TOML file names this service's bus explicitly, so it overrides them as explicit
arguments override them in :func:`can.Bus`, and a flag overrides everything. The default
channel ``damper-bench`` is the virtual bus's only: another interface takes the channel of
its configuration, or its own default. Example (``systemd/gateway.toml`` is the commented
one)::

    [bus]
    interface = "socketcan"
    channel = "can0"
    bitrate = 500000
    # fd = true                     # CAN FD (the four-corner bench: dbc/damper_bench_fd.dbc)
    # data_bitrate = 5000000        # its data phase (else the DBC's BaudrateCANFD)
    # timing = {f_clock = 8000000, brp = 1, tseg1 = 5, tseg2 = 2, sjw = 1}
    # [bus.kwargs]                  # interface-specific arguments, as --bus-kwargs
    # receive_own_messages = false

    [gateway]
    corners = ["RL"]
    stale_after_s = 0.05
    duty_timeout_s = 0.1

Every error names where the value came from (file and key, environment variable, flag),
the value and what was expected.
"""

from __future__ import annotations

import configparser
import logging
import math
import os
import string
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.util

from gateway.errors import BusError, ConfigError
from gateway.util.busopen import CHOOSE_BUS, bus_hint
from gateway.util.fsutil import check_input_file, read_toml

log = logging.getLogger(__name__)

CORNERS = ("FL", "FR", "RL", "RR")
MESSAGE_KINDS = ("accel", "duty", "force", "truth")
#: kinds one message may carry for every corner (the four-corner bench's ``TRUTH``)
SHARED_KINDS = ("truth",)
BENCH_BITRATE = 1_000_000  #: the bench network's nominal bitrate (the bus load's default)
BENCH_DATA_BITRATE = 5_000_000  #: the four-corner CAN FD bench's data-phase bitrate
DEFAULT_INTERFACE = "virtual"
DEFAULT_CHANNEL = "damper-bench"
#: the source of a bus value nothing configured (:attr:`BusConfig.sources`)
BUILT_IN = "built-in default"

#: python-can's flags (``can.cli.add_bus_arguments``): the namespace attribute → the key
_BUS_FLAGS = {
    "interface": "-i/--interface",
    "channel": "-c/--channel",
    "bitrate": "-b/--bitrate",
    "fd": "--fd",
    "data_bitrate": "--data-bitrate",
    "timing": "--timing",
    "bus_kwargs": "--bus-kwargs",
}
_ENV_VARS = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}


@dataclass(frozen=True)
class BusConfig:
    """The bus to open, as :func:`can.Bus` takes it; ``sources`` says where each value came from."""

    interface: str = DEFAULT_INTERFACE
    channel: str | int | None = DEFAULT_CHANNEL
    bitrate: int | None = None  #: None: the interface keeps its own
    fd: bool = False
    data_bitrate: int | None = None  #: CAN FD data phase
    timing: can.BitTiming | can.BitTimingFd | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)  #: interface-specific arguments
    sources: dict[str, str] = field(default_factory=dict, compare=False, repr=False)

    @property
    def nominal_bitrate(self) -> int:
        """The (arbitration phase) bitrate of the bus, for the bus load: the configured one,
        else the bench's 1 Mbit/s."""
        if self.bitrate:
            return self.bitrate
        if isinstance(self.timing, can.BitTimingFd):
            return self.timing.nom_bitrate
        if isinstance(self.timing, can.BitTiming):
            return self.timing.bitrate
        return BENCH_BITRATE

    @property
    def data_phase_bitrate(self) -> int | None:
        """The CAN FD data-phase bitrate configured (``data_bitrate`` or an FD bit timing's),
        None when none is."""
        if self.data_bitrate:
            return self.data_bitrate
        if isinstance(self.timing, can.BitTimingFd):
            return self.timing.data_bitrate
        return None

    def where(self, key: str) -> str:
        """Where ``key`` was set: ``/home/u/.canrc: channel``, ``environment CAN_INTERFACE``, …"""
        return self.sources.get(key, f"bus.{key}")

    def bus_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :func:`can.Bus`: only what was configured."""
        out: dict[str, Any] = {**self.kwargs, "interface": self.interface}
        if self.channel is not None:
            out["channel"] = self.channel
        for key in ("bitrate", "data_bitrate", "timing"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.fd:
            out["fd"] = True
        return out

    @property
    def chosen(self) -> bool:
        """False when nothing named the interface: the built-in in-process ``virtual`` bus."""
        return self.sources.get("interface") != BUILT_IN

    def require_chosen(self, command: str) -> None:
        """Refuse the built-in default for ``command``, a process that talks to other
        processes over the bus: on python-can's in-process ``virtual`` bus none can."""
        if self.chosen:
            return
        channel = ""
        if self.sources.get("channel", BUILT_IN) != BUILT_IN:
            channel = f" (channel {self.channel!r} from {self.where('channel')}, no interface)"
        raise BusError(
            f"{command}: no CAN bus chosen{channel}, and python-can's in-process virtual bus "
            f"(the default) carries no frame from another process: {CHOOSE_BUS}"
        )

    def open(self, can_filters: list[dict[str, Any]] | None = None, **kwargs: Any) -> can.BusABC:
        """Open the python-can bus; OS and driver errors become :class:`BusError` naming
        the sources and, where known, what to do (:func:`gateway.util.busopen.bus_hint`).

        python-can's configuration sources were read when this object was built: the bus
        is opened with exactly these arguments (``ignore_config``).
        """
        args = {**self.bus_kwargs(), **kwargs}
        try:
            return can.Bus(ignore_config=True, can_filters=can_filters, **args)
        except (can.CanError, OSError, ValueError, TypeError, ImportError) as err:
            hint = bus_hint(err, self.interface, self.channel)
            raise BusError(
                f"cannot open bus interface={self.interface!r} "
                f"({self.where('interface')}) channel={self.channel!r} "
                f"({self.where('channel')}): {err}{'; ' + hint if hint else ''}"
            ) from err


@dataclass(frozen=True)
class Config:
    """Everything the gateway daemon and the plant emulator need, validated."""

    bus: BusConfig = field(default_factory=BusConfig)
    dbc: Path | None = None  #: None: the shipped bench network
    observer: Path | None = None  #: None: the shipped observer file
    corners: tuple[str, ...] = ("RL",)
    stale_after_s: float = 0.05  #: no accelerometer frame this long → STALE
    duty_timeout_s: float = 0.1  #: no duty-cycle frame this long → DEGRADED
    init_s: float = 0.5  #: INIT until this much signal has been seen
    realtime_priority: int = 0  #: SCHED_FIFO priority when permitted (0: off)
    #: another sender of a corner's FORCE frame ID: "report" it (log, HEALTH, STATUS=) or
    #: also "exit" (exit status 3, so that a supervisor sees two gateways on one bus)
    other_sender: str = "report"
    record_dir: Path | None = None  #: record MCAP files here (None: no recording)
    record_rotate_mb: float | None = None  #: start a new file past this size
    record_rotate_s: float | None = None  #: … or past this duration
    record_flush_s: float = 0.25  #: at most this much is lost on kill -9
    record_time: str = "wall"  #: log time: "wall" (bus timestamps) or "sample"
    #: retention: the oldest finished recordings deleted past this many MiB in all …
    record_keep_mb: float | None = None
    record_keep_files: int | None = None  #: … or past this many files …
    record_min_free_mb: float | None = None  #: … or while less is free on the file system
    messages: dict[str, str] = field(
        default_factory=lambda: {
            "accel": "ACCEL_{corner}",
            "duty": "DUTY_{corner}",
            "force": "FORCE_{corner}",
            "truth": "TRUTH_{corner}",
        }
    )
    source: str = "defaults"

    def message(self, kind: str, corner: str) -> str:
        return self.messages[kind].format(corner=corner)


_SCHEMA: dict[str, dict[str, type | tuple[type, ...]]] = {
    "bus": {
        "interface": str,
        "channel": (str, int),
        "bitrate": int,
        "fd": bool,
        "data_bitrate": int,
        "timing": dict,
        "kwargs": dict,
    },
    "gateway": {
        "dbc": str,
        "observer": str,
        "corners": list,
        "stale_after_s": (int, float),
        "duty_timeout_s": (int, float),
        "pwm_timeout_s": (int, float),
        "init_s": (int, float),
        "realtime_priority": int,
        "other_sender": str,
    },
    "messages": dict.fromkeys(MESSAGE_KINDS, str),
    "record": {
        "dir": str,
        "rotate_mb": (int, float),
        "rotate_s": (int, float),
        "flush_interval_s": (int, float),
        "time": str,
        "keep_mb": (int, float),
        "keep_files": int,
        "min_free_mb": (int, float),
    },
}
#: ``gateway.other_sender``: what another sender of a corner's FORCE frame ID makes it do
OTHER_SENDER_ACTIONS = ("report", "exit")
#: ``record.time``: frames logged at their bus timestamp, or at t₀ + k/f_s (lockstep runs)
RECORD_TIMES = ("wall", "sample")
_DEPRECATED = {("gateway", "pwm_timeout_s"): "duty_timeout_s"}


def _type_name(t: type | tuple[type, ...]) -> str:
    names = {
        str: "a string",
        int: "an integer",
        float: "a number",
        bool: "true or false",
        list: "a list",
        dict: "a table",
    }
    ts = t if isinstance(t, tuple) else (t,)
    return " or ".join(names[x] for x in ts)


def _is(value: Any, want: type | tuple[type, ...]) -> bool:
    """isinstance, but a bool is no number (TOML's true is not 1)."""
    wants = want if isinstance(want, tuple) else (want,)
    return isinstance(value, wants) and not (isinstance(value, bool) and bool not in wants)


def _check_table(source: str, data: Mapping[str, Any]) -> None:
    for table, value in data.items():
        if table not in _SCHEMA:
            raise ConfigError(
                f"{source}: unknown table [{table}] (expected "
                f"{', '.join(f'[{t}]' for t in _SCHEMA)})"
            )
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {table} must be a table")
        for key, v in value.items():
            if key not in _SCHEMA[table]:
                known = [k for k in _SCHEMA[table] if (table, k) not in _DEPRECATED]
                raise ConfigError(
                    f"{source}: unknown key {table}.{key} (expected one of {', '.join(known)})"
                )
            want = _SCHEMA[table][key]
            if not _is(v, want):
                raise ConfigError(f"{source}: {table}.{key} = {v!r}: expected {_type_name(want)}")


def _positive(source: str, key: str, value: float) -> float:
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{source}: {key} = {value!r}: expected a number > 0")
    return float(value)


def _priority(source: str, value: int) -> int:
    if not 0 <= value <= 99:
        raise ConfigError(f"{source}: gateway.realtime_priority = {value!r}: expected 0 (off) … 99")
    return int(value)


def _template(source: str, kind: str, template: str) -> str:
    """A message-name template: ``{corner}`` and no other replacement field; a kind of
    :data:`SHARED_KINDS` may name one message for every corner (``truth = "TRUTH"``)."""
    where = f"{source}: messages.{kind} = {template!r}"
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as err:  # a lone brace
        raise ConfigError(
            f"{where}: not a valid name template ({err}); use {{{{ and }}}} for literal braces"
        ) from None
    fields = [(name, conv, spec) for _, name, spec, conv in parts if name is not None]
    others = sorted({"{" + n + "}" for n, _, _ in fields if n != "corner"})
    if others:
        raise ConfigError(
            f"{where}: unknown field {', '.join(others)} (only {{corner}} is "
            "replaced, e.g. 'ACCEL_{corner}')"
        )
    if not template.strip():
        raise ConfigError(f"{where}: expected a message name, e.g. 'ACCEL_{{corner}}'")
    if not fields and kind not in SHARED_KINDS:
        raise ConfigError(
            f"{where}: expected a name with {{corner}} in it, e.g. 'ACCEL_{{corner}}'"
        )
    if any(conv or spec for _, conv, spec in fields):
        raise ConfigError(
            f"{where}: {{corner}} takes no conversion or format, e.g. 'ACCEL_{{corner}}'"
        )
    return template


# ---- the bus: python-can's sources under the project's TOML and flags -------------------


def _cast(value: Any) -> Any:
    """Strings from python-can's files and environment, typed as python-can types them."""
    return can.util.cast_from_string(value) if isinstance(value, str) else value


def _legacy(values: dict[str, Any]) -> dict[str, Any]:
    """python-can's deprecated ``bustype`` key is ``interface``."""
    if "bustype" in values:
        values = dict(values)
        bustype = values.pop("bustype")
        values.setdefault("interface", bustype)
    return values


def _python_can_layers() -> list[tuple[dict[str, Any], dict[str, str]]]:
    """python-can's files, then its environment (lowest first): (values, where each came from)."""
    layers: list[tuple[dict[str, Any], dict[str, str]]] = []
    for name in can.util.CONFIG_FILES:
        path = Path(os.path.expanduser(name))
        if not path.is_file():
            continue
        try:
            values = _legacy(can.util.load_file_config(path))
        except (configparser.Error, UnicodeDecodeError) as err:
            msg = str(err).splitlines()[0]
            raise ConfigError(f"{path}: not a valid python-can configuration file: {msg}") from None
        layers.append(
            ({k: _cast(v) for k, v in values.items()}, {k: f"{path}: {k}" for k in values})
        )
    try:
        env = _legacy(can.util.load_environment_config())
    except (ValueError, TypeError, AttributeError) as err:
        raise ConfigError(
            f"environment CAN_CONFIG = {os.environ.get('CAN_CONFIG')!r}: expected "
            f'a JSON object, e.g. \'{{"interface": "socketcan"}}\' ({err})'
        ) from None
    if not isinstance(env, dict):
        raise ConfigError(
            f"environment CAN_CONFIG = {os.environ.get('CAN_CONFIG')!r}: expected "
            f'a JSON object, e.g. \'{{"interface": "socketcan"}}\', found a '
            f"{type(env).__name__}"
        )
    sources = {
        k: (
            f"environment {_ENV_VARS[k]}"
            if k in _ENV_VARS and os.environ.get(_ENV_VARS[k])
            else f"environment CAN_CONFIG: {k}"
        )
        for k in env
    }
    layers.append(({k: _cast(v) for k, v in env.items()}, sources))
    if can.rc:
        layers.append((dict(can.rc), {k: f"can.rc[{k!r}]" for k in can.rc}))
    return layers


def _timing(where: str, value: Any) -> can.BitTiming | can.BitTimingFd:
    if isinstance(value, (can.BitTiming, can.BitTimingFd)):
        return value
    if not isinstance(value, dict):
        raise ConfigError(f"{where} = {value!r}: expected a table of bit-timing values")
    try:
        if any(k.startswith(("nom_", "data_")) for k in value):
            return can.BitTimingFd(**value)
        return can.BitTiming(**value)
    except (TypeError, ValueError) as err:
        raise ConfigError(
            f"{where} = {value!r}: {err} (expected can.BitTiming's f_clock, brp, "
            "tseg1, tseg2, sjw, or can.BitTimingFd's nom_*/data_* values)"
        ) from None


def _toml_bus_layer(source: str, bus: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
    values: dict[str, Any] = {}
    where: dict[str, str] = {}
    for key, value in bus.get("kwargs", {}).items():
        values[key], where[key] = value, f"{source}: bus.kwargs.{key}"
    for key, value in bus.items():
        if key == "kwargs":
            continue
        where[key] = f"{source}: bus.{key}"
        values[key] = _timing(where[key], value) if key == "timing" else value
    return values, where


def _flag_bus_layer(flags: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
    values: dict[str, Any] = {}
    where: dict[str, str] = {}
    for key in flags:
        if key not in _SCHEMA["bus"]:
            raise ConfigError(
                f"command line: unknown key bus.{key} (expected one of {', '.join(_SCHEMA['bus'])})"
            )
    if not isinstance(flags.get("kwargs", {}), dict):
        raise ConfigError(
            f"command line {_BUS_FLAGS['bus_kwargs']} = {flags['kwargs']!r}: "
            "expected NAME=VALUE arguments"
        )
    for key, value in flags.get("kwargs", {}).items():
        values[key], where[key] = value, f"command line {_BUS_FLAGS['bus_kwargs']} {key}"
    for key, value in flags.items():
        if key == "kwargs":
            continue
        where[key] = f"command line {_BUS_FLAGS.get(key, 'bus.' + key)}"
        values[key] = _timing(where[key], value) if key == "timing" else value
    return values, where


def _bitrate(where: str, value: Any, high: int) -> int:
    if not _is(value, int) or not 10_000 <= value <= high:
        raise ConfigError(f"{where} = {value!r}: expected an integer bitrate 10000 … {high} bit/s")
    return int(value)


def _bus_config(layers: list[tuple[dict[str, Any], dict[str, str]]]) -> BusConfig:
    """Merge the layers (later wins, key by key), validate, normalise as python-can does."""
    merged: dict[str, Any] = {}
    where: dict[str, str] = {}
    for values, sources in layers:
        merged.update(values)
        where.update(sources)
    if "interface" not in merged:
        merged["interface"], where["interface"] = DEFAULT_INTERFACE, BUILT_IN
    interface = merged["interface"]
    if not isinstance(interface, str) or interface not in can.VALID_INTERFACES:
        raise ConfigError(
            f"{where['interface']} = {interface!r}: expected one of "
            f"{', '.join(sorted(can.VALID_INTERFACES))}"
        )
    if "channel" not in merged and interface == DEFAULT_INTERFACE:
        merged["channel"], where["channel"] = DEFAULT_CHANNEL, BUILT_IN
    channel = merged.pop("channel", None)
    if channel is not None and not _is(channel, (str, int)):
        raise ConfigError(f"{where['channel']} = {channel!r}: expected a channel name or number")
    for key, high in (("bitrate", 8_000_000), ("data_bitrate", 16_000_000)):
        if key in merged:
            merged[key] = _bitrate(where[key], merged[key], high)
    if "fd" in merged and merged["fd"] not in (True, False):  # also 0 and 1, as python-can
        raise ConfigError(f"{where['fd']} = {merged['fd']!r}: expected true or false")
    try:  # python-can's own normalisation: bit timing from f_clock/brp/… keys, fd, state, port
        normal = dict(can.util.load_config(config={**merged, "channel": channel}))
    except (ValueError, TypeError, can.CanError) as err:
        raise ConfigError(
            f"bus configuration ({', '.join(sorted(set(where.values())))}): {err}"
        ) from None
    normal.pop("interface")
    normal.pop("channel", None)
    fd = bool(normal.pop("fd", False))
    if fd:
        where.setdefault("fd", "bus.fd")
    return BusConfig(
        interface=interface,
        channel=channel,
        bitrate=normal.pop("bitrate", None),
        fd=fd,
        data_bitrate=normal.pop("data_bitrate", None),
        timing=normal.pop("timing", None),
        kwargs=normal,
        sources=where,
    )


def load_config(
    path: str | Path | None = None, *, overrides: Mapping[str, Any] | None = None
) -> Config:
    """Build the one :class:`Config`: defaults ← python-can's files and environment ← the
    TOML file ← ``overrides`` (the command line).

    ``overrides`` uses dotted keys: ``bus.interface``, ``bus.kwargs`` (a dict, as
    ``--bus-kwargs``), ``gateway.corners``, …
    """
    data, source = _read_file(path)
    layered: dict[str, dict[str, Any]] = {t: dict(data.get(t, {})) for t in _SCHEMA}
    flags_bus: dict[str, Any] = {}
    for dotted, value in (overrides or {}).items():
        table, key = dotted.split(".", 1)
        if table == "bus":
            flags_bus[key] = value
        else:
            layered.setdefault(table, {})[key] = value
    _check_table(
        f"{source} (with the command line)", {t: v for t, v in layered.items() if t != "bus"}
    )
    bus = _bus_config(
        [*_python_can_layers(), _toml_bus_layer(source, layered["bus"]), _flag_bus_layer(flags_bus)]
    )
    _rename_deprecated(source, layered)
    return _config(source, bus, layered["gateway"], layered["messages"], layered["record"])


def _read_file(path: str | Path | None) -> tuple[dict[str, Any], str]:
    """The configuration file's tables, checked, and the name errors give it (``defaults``
    without one)."""
    if path is None:
        return {}, "defaults"
    check_input_file(path, ConfigError, "configuration", pipe=True)
    try:
        data = read_toml(path, ConfigError, "configuration")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not a TOML file: not UTF-8 text (byte {err.start})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from None
    source = str(path)
    _check_table(source, data)
    return data, source


def _rename_deprecated(source: str, layered: dict[str, dict[str, Any]]) -> None:
    """Each deprecated key given its new name, with a warning (both given: an error)."""
    for (table, old), new in _DEPRECATED.items():
        if old in layered[table]:
            if new in layered[table]:
                raise ConfigError(
                    f"{source}: {table}.{old} and {table}.{new} both given: "
                    f"{table}.{old} is the deprecated name of {table}.{new}"
                )
            log.warning("%s: %s.%s is deprecated: rename it %s.%s", source, table, old, table, new)
            layered[table][new] = layered[table].pop(old)


def _config(
    source: str,
    bus: BusConfig,
    g: dict[str, Any],
    m: dict[str, Any],
    r: dict[str, Any],
) -> Config:
    """The :class:`Config` of the ``[gateway]``, ``[messages]`` and ``[record]`` tables,
    each value checked."""
    d = Config()
    corners = g.get("corners", list(d.corners))
    if (
        not corners
        or not all(isinstance(c, str) and c in CORNERS for c in corners)
        or len(set(corners)) != len(corners)
    ):
        raise ConfigError(
            f"{source}: gateway.corners = {list(corners)!r}: expected distinct "
            f"corners among {', '.join(CORNERS)}"
        )
    messages = {**d.messages, **m}
    for kind, template in messages.items():
        _template(source, kind, template)
    return Config(
        bus=bus,
        dbc=Path(g["dbc"]) if g.get("dbc") else None,
        observer=Path(g["observer"]) if g.get("observer") else None,
        corners=tuple(corners),
        stale_after_s=_positive(
            source, "gateway.stale_after_s", g.get("stale_after_s", d.stale_after_s)
        ),
        duty_timeout_s=_positive(
            source, "gateway.duty_timeout_s", g.get("duty_timeout_s", d.duty_timeout_s)
        ),
        init_s=_positive(source, "gateway.init_s", g.get("init_s", d.init_s)),
        realtime_priority=_priority(source, g.get("realtime_priority", 0)),
        other_sender=_choice(
            source, "gateway.other_sender", g.get("other_sender", "report"), OTHER_SENDER_ACTIONS
        ),
        record_dir=Path(r["dir"]) if r.get("dir") else None,
        record_rotate_mb=(
            _positive(source, "record.rotate_mb", r["rotate_mb"]) if "rotate_mb" in r else None
        ),
        record_rotate_s=(
            _positive(source, "record.rotate_s", r["rotate_s"]) if "rotate_s" in r else None
        ),
        record_flush_s=_positive(
            source, "record.flush_interval_s", r.get("flush_interval_s", 0.25)
        ),
        record_time=_record_time(source, r.get("time", "wall")),
        record_keep_mb=(
            _positive(source, "record.keep_mb", r["keep_mb"]) if "keep_mb" in r else None
        ),
        record_keep_files=_keep_files(source, r.get("keep_files")),
        record_min_free_mb=(
            _positive(source, "record.min_free_mb", r["min_free_mb"])
            if "min_free_mb" in r
            else None
        ),
        messages=messages,
        source=source,
    )


def _choice(source: str, key: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ConfigError(f"{source}: {key} = {value!r}: expected one of {', '.join(choices)}")
    return value


def _keep_files(source: str, value: int | None) -> int | None:
    if value is not None and value < 1:
        raise ConfigError(f"{source}: record.keep_files = {value!r}: expected an integer >= 1")
    return value


def _record_time(source: str, value: str) -> str:
    if value not in RECORD_TIMES:
        raise ConfigError(
            f"{source}: record.time = {value!r}: expected one of "
            f"{', '.join(map(repr, RECORD_TIMES))}"
        )
    return value


def bus_overrides(args: Any) -> dict[str, Any]:
    """The python-can flags (``can.cli.add_bus_arguments``) given on a command line, as
    :func:`load_config`'s ``overrides``; ``--bus-kwargs`` becomes ``bus.kwargs``."""
    out: dict[str, Any] = {}
    for attr in _BUS_FLAGS:
        value = getattr(args, attr, None)
        if value is not None:
            out["bus.kwargs" if attr == "bus_kwargs" else f"bus.{attr}"] = value
    return out
