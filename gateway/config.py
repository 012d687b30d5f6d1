"""Configuration: TOML file, environment and command-line flags → one validated object.

Order, later wins: built-in defaults, the TOML file (``--config``), the environment
(``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, as python-can reads them), the
command line (python-can's ``-i/-c/-b/--fd`` and the subcommand's own flags). Example
(``systemd/gateway.toml`` is the commented one)::

    [bus]
    interface = "socketcan"
    channel = "can0"
    bitrate = 500000

    [gateway]
    corners = ["RL"]
    stale_after_s = 0.05

Every error names the key, the value and what was expected.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from gateway.errors import ConfigError
from gateway.fsutil import read_toml

CORNERS = ("FL", "FR", "RL", "RR")
MESSAGE_KINDS = ("accel", "duty", "force", "truth")


@dataclass(frozen=True)
class BusConfig:
    interface: str = "virtual"
    channel: str = "damper-bench"
    bitrate: int = 1_000_000
    fd: bool = False

    def open(self, can_filters: list[dict] | None = None, **kwargs: Any) -> can.BusABC:
        """Open the python-can bus; OS and driver errors become ConfigError."""
        try:
            return can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate,
                           fd=self.fd, can_filters=can_filters, **kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as err:
            raise ConfigError(f"cannot open bus interface={self.interface!r} "
                              f"channel={self.channel!r}: {err}") from None


@dataclass(frozen=True)
class Config:
    """Everything the gateway daemon and the plant emulator need, validated."""

    bus: BusConfig = field(default_factory=BusConfig)
    dbc: Path | None = None                 #: None: the shipped bench network
    observer: Path | None = None            #: None: the shipped observer file
    corners: tuple[str, ...] = ("RL",)
    stale_after_s: float = 0.05             #: no accelerometer frame this long → STALE
    pwm_timeout_s: float = 0.1              #: no duty-cycle frame this long → DEGRADED
    init_s: float = 0.5                     #: INIT until this much signal has been seen
    realtime_priority: int = 0              #: SCHED_FIFO priority when permitted (0: off)
    record_dir: Path | None = None          #: record MCAP files here (None: no recording)
    record_rotate_mb: float | None = None   #: start a new file past this size
    record_rotate_s: float | None = None    #: … or past this duration
    record_flush_s: float = 0.25            #: at most this much is lost on kill -9
    messages: dict[str, str] = field(default_factory=lambda: {
        "accel": "ACCEL_{corner}", "duty": "DUTY_{corner}", "force": "FORCE_{corner}",
        "truth": "TRUTH_{corner}"})
    source: str = "defaults"

    def message(self, kind: str, corner: str) -> str:
        return self.messages[kind].format(corner=corner)


_SCHEMA: dict[str, dict[str, type | tuple[type, ...]]] = {
    "bus": {"interface": str, "channel": (str, int), "bitrate": int, "fd": bool},
    "gateway": {"dbc": str, "observer": str, "corners": list, "stale_after_s": (int, float),
                "pwm_timeout_s": (int, float), "init_s": (int, float), "realtime_priority": int},
    "messages": {k: str for k in MESSAGE_KINDS},
    "record": {"dir": str, "rotate_mb": (int, float), "rotate_s": (int, float),
               "flush_interval_s": (int, float)},
}


def _type_name(t: type | tuple[type, ...]) -> str:
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false",
             list: "a list"}
    ts = t if isinstance(t, tuple) else (t,)
    return " or ".join(names[x] for x in ts)


def _check_table(source: str, data: Mapping[str, Any]) -> None:
    for table, value in data.items():
        if table not in _SCHEMA:
            raise ConfigError(f"{source}: unknown table [{table}] (expected "
                              f"{', '.join(f'[{t}]' for t in _SCHEMA)})")
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {table} must be a table")
        for key, v in value.items():
            if key not in _SCHEMA[table]:
                raise ConfigError(f"{source}: unknown key {table}.{key} (expected one of "
                                  f"{', '.join(_SCHEMA[table])})")
            want = _SCHEMA[table][key]
            ok = isinstance(v, want) and not (isinstance(v, bool) and want in (int, (int, float)))
            if not ok:
                raise ConfigError(f"{source}: {table}.{key} = {v!r}: expected {_type_name(want)}")


def _positive(source: str, key: str, value: float) -> float:
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{source}: {key} = {value!r}: expected a number > 0")
    return float(value)


def _priority(source: str, value: int) -> int:
    if not 0 <= value <= 99:
        raise ConfigError(f"{source}: gateway.realtime_priority = {value!r}: expected 0 (off) … 99")
    return int(value)


def load_config(path: str | Path | None = None, *, overrides: Mapping[str, Any] | None = None,
                environ: Mapping[str, str] | None = None) -> Config:
    """Build the one :class:`Config`: defaults ← file ← environment ← ``overrides``.

    ``overrides`` uses dotted keys: ``bus.interface``, ``gateway.corners``, …
    """
    env = os.environ if environ is None else environ
    data: dict[str, dict[str, Any]] = {}
    source = "defaults"
    if path is not None:
        data = read_toml(path, ConfigError, "configuration")
        source = str(path)
        _check_table(source, data)
    layered: dict[str, dict[str, Any]] = {t: dict(data.get(t, {})) for t in _SCHEMA}
    for var, key, conv in (("CAN_INTERFACE", "interface", str), ("CAN_CHANNEL", "channel", str),
                           ("CAN_BITRATE", "bitrate", int)):
        if env.get(var):
            try:
                layered["bus"][key] = conv(env[var])
            except ValueError:
                raise ConfigError(f"environment {var}={env[var]!r}: expected an integer") from None
    for dotted, value in (overrides or {}).items():
        table, key = dotted.split(".", 1)
        layered[table][key] = value
    _check_table(f"{source} (with environment and command line)", layered)

    b, g, m, r = layered["bus"], layered["gateway"], layered["messages"], layered["record"]
    d = Config()
    interface = b.get("interface", d.bus.interface)
    if interface not in can.VALID_INTERFACES:
        raise ConfigError(f"{source}: bus.interface = {interface!r}: expected one of "
                          f"{', '.join(sorted(can.VALID_INTERFACES))}")
    bitrate = b.get("bitrate", d.bus.bitrate)
    if not 10_000 <= bitrate <= 8_000_000:
        raise ConfigError(f"{source}: bus.bitrate = {bitrate!r}: expected 10000 … 8000000 bit/s")
    corners = tuple(g.get("corners", d.corners))
    bad = [c for c in corners if c not in CORNERS]
    if bad or not corners or len(set(corners)) != len(corners):
        raise ConfigError(f"{source}: gateway.corners = {list(corners)!r}: expected distinct "
                          f"corners among {', '.join(CORNERS)}")
    messages = {**d.messages, **m}
    for kind, template in messages.items():
        if "{corner}" not in template:
            raise ConfigError(f"{source}: messages.{kind} = {template!r}: expected a name with "
                              "{corner} in it, e.g. 'ACCEL_{corner}'")
    return Config(
        bus=BusConfig(interface, str(b.get("channel", d.bus.channel)), int(bitrate),
                      bool(b.get("fd", d.bus.fd))),
        dbc=Path(g["dbc"]) if g.get("dbc") else None,
        observer=Path(g["observer"]) if g.get("observer") else None,
        corners=corners,
        stale_after_s=_positive(source, "gateway.stale_after_s", g.get("stale_after_s", d.stale_after_s)),
        pwm_timeout_s=_positive(source, "gateway.pwm_timeout_s", g.get("pwm_timeout_s", d.pwm_timeout_s)),
        init_s=_positive(source, "gateway.init_s", g.get("init_s", d.init_s)),
        realtime_priority=_priority(source, g.get("realtime_priority", 0)),
        record_dir=Path(r["dir"]) if r.get("dir") else None,
        record_rotate_mb=_positive(source, "record.rotate_mb", r["rotate_mb"]) if "rotate_mb" in r else None,
        record_rotate_s=_positive(source, "record.rotate_s", r["rotate_s"]) if "rotate_s" in r else None,
        record_flush_s=_positive(source, "record.flush_interval_s", r.get("flush_interval_s", 0.25)),
        messages=messages, source=source)


def bus_overrides(args: Any) -> dict[str, Any]:
    """The python-can flags (``can.cli.add_bus_arguments``) given on a command line."""
    out: dict[str, Any] = {}
    for key in ("interface", "channel", "bitrate", "fd"):
        if hasattr(args, key) and getattr(args, key) is not None:
            out[f"bus.{key}"] = getattr(args, key)
    return out



