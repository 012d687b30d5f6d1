"""Fault injection for the plant emulator and the fault benchmark: bus faults and sensor faults.

A scenario's ``[faults]`` table (or ``emulate --fault``) lists faults, each over a time
window and for one corner or all::

    [faults]
    seed = 3
    [[faults.fault]]
    kind = "drop"            # see KINDS
    start_s = 2.0            # window [start_s, start_s + duration_s)
    duration_s = 1.0
    rate = 0.1               # probability per frame (drop: of starting a burst)
    burst = 1                # drop: frames per event
    message = "accel"        # the frame kind a bus fault applies to: accel | duty | truth
    corner = "RL"            # default: every corner

Bus faults act on the frames: ``drop`` (random rate, bursts of ``burst`` frames),
``bursty_drop`` (a Gilbert–Elliott channel: mean loss ``rate``, bursts of ``burst``
frames on average, geometric), ``delay`` (a frame, with probability ``rate``, delayed by
``delay_s`` plus uniform ``jitter_s``), ``reorder`` (a frame sent after its ``distance``
successors), ``duplicate``, ``corrupt_crc``, ``wrong_length`` (one byte short),
``bad_counter`` (counter 15 with a valid CRC), ``restart_counter`` (the sender's counter
restarts at 0 at ``start_s``; with ``rate`` < 1, at each frame with that probability),
``duty_stop`` (no duty-cycle frames), ``babble`` (a node flooding the bus at ``rate_hz``
with ``frame_id``, default the corner's accelerometer ID, random payloads). Sensor faults
act on the values before encoding: ``stuck`` (held at the value at ``start_s``),
``constant`` (``value`` m/s² reported), ``railed`` (at the DBC's full scale, sign of
``value``), ``offset`` (``value`` m/s² added), ``drift`` (``value`` m/s² per second
added, from ``start_s``), ``noise_burst`` (white noise of rms ``value`` added);
``channel`` = sprung | unsprung | both. Randomness comes from ``seed``: a run with faults
is reproducible.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import can
import numpy as np

from gateway.bus.codec import COUNTER_MODULO, FrameCodec
from gateway.errors import ConfigError

BUS_KINDS = (
    "drop",
    "bursty_drop",
    "delay",
    "reorder",
    "duplicate",
    "corrupt_crc",
    "wrong_length",
    "bad_counter",
    "restart_counter",
    "duty_stop",
    "babble",
)
SENSOR_KINDS = ("stuck", "constant", "railed", "offset", "drift", "noise_burst")
KINDS = BUS_KINDS + SENSOR_KINDS
MESSAGES = ("accel", "duty", "truth")
CHANNELS = ("sprung", "unsprung", "both")


@dataclass(frozen=True)
class Fault:
    """One fault over ``[start_s, start_s + duration_s)``."""

    kind: str
    start_s: float = 0.0
    duration_s: float = math.inf
    corner: str | None = None
    message: str = "accel"
    rate: float = 1.0
    burst: int = 1
    distance: int = 1
    delay_s: float = 0.0
    jitter_s: float = 0.0
    value: float = 0.0
    channel: str = "both"
    rate_hz: float = 1000.0
    frame_id: int | None = None

    def active(self, t: float, corner: str) -> bool:
        return (
            self.corner is None or self.corner == corner
        ) and self.start_s <= t < self.start_s + self.duration_s

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


def _fault(source: str, i: int, data: Any) -> Fault:
    where = f"{source}: faults.fault[{i}]"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a table")
    names = {f.name for f in fields(Fault)}
    for key in data:
        if key not in names:
            raise ConfigError(
                f"{where}: unknown key {key!r} (expected one of {', '.join(sorted(names))})"
            )
    kind = data.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{where}: kind = {kind!r}: expected one of {', '.join(KINDS)}")
    values: dict[str, Any] = {"kind": kind}
    for key in ("start_s", "duration_s", "rate", "delay_s", "jitter_s", "value", "rate_hz"):
        if key in data:
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ConfigError(f"{where}: {key} = {v!r}: expected a number")
            if key != "value" and v < 0:
                raise ConfigError(f"{where}: {key} = {v!r}: expected >= 0")
            values[key] = float(v)
    if not 0.0 <= values.get("rate", 1.0) <= 1.0:
        raise ConfigError(f"{where}: rate = {values['rate']!r}: expected 0 … 1")
    for key in ("burst", "distance", "frame_id"):
        if key in data:
            v = data[key]
            low = 0 if key == "frame_id" else 1
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ConfigError(f"{where}: {key} = {v!r}: expected an integer >= {low}")
            values[key] = v
    for key, allowed in (
        ("message", MESSAGES),
        ("channel", CHANNELS),
        ("corner", ("FL", "FR", "RL", "RR")),
    ):
        if key in data:
            if data[key] not in allowed:
                raise ConfigError(
                    f"{where}: {key} = {data[key]!r}: expected one of {', '.join(allowed)}"
                )
            values[key] = data[key]
    return Fault(**values)


@dataclass(frozen=True)
class FaultPlan:
    """The faults of a run and the seed of their randomness."""

    faults: tuple[Fault, ...] = ()
    seed: int = 0

    def __bool__(self) -> bool:
        return bool(self.faults)


def faults_from_mapping(data: Any, *, source: str = "scenario") -> FaultPlan:
    """Validate a ``[faults]`` table: ``seed`` and a ``[[faults.fault]]`` array."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: [faults] must be a table")
    for key in data:
        if key not in ("seed", "fault"):
            raise ConfigError(f"{source}: unknown key faults.{key} (expected seed, fault)")
    items = data.get("fault", [])
    if isinstance(items, Mapping):
        items = [items]
    if not isinstance(items, list):
        raise ConfigError(f"{source}: faults.fault must be an array of tables")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"{source}: faults.seed = {seed!r}: expected an integer")
    return FaultPlan(tuple(_fault(source, i, f) for i, f in enumerate(items)), seed)


def parse_fault_flag(text: str) -> Fault:
    """``KIND[:key=value,…]`` (the ``emulate --fault`` flag), e.g. ``drop:rate=0.1,start_s=2``."""
    kind, _, rest = text.partition(":")
    data: dict[str, Any] = {"kind": kind}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise ConfigError(f"--fault {text!r}: expected key=value, got {item!r}")
        v: Any = value
        for conv in (int, float):
            try:
                v = conv(value)
                break
            except ValueError:
                pass
        data[key.strip()] = v
    return _fault("--fault", 0, data)


@dataclass
class FaultInjector:
    """Applies a :class:`FaultPlan` for one corner: sensor values, then frames."""

    plan: FaultPlan
    corner: str
    _rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.plan.seed)
        self._held: dict[str, list[tuple[int, float, can.Message]]] = {}  # frames to go
        self._stuck: dict[int, tuple[float, float]] = {}
        self._burst: dict[str, int] = {}
        self._bad: dict[tuple[int, str], bool] = {}  # Gilbert–Elliott: in the bad state
        self._restarted: set[int] = set()
        self._babble_next: dict[int, float] = {}

    def _active(self, t: float, kinds: Iterable[str]) -> list[tuple[int, Fault]]:
        return [
            (i, f)
            for i, f in enumerate(self.plan.faults)
            if f.kind in kinds and f.active(t, self.corner)
        ]

    # --------------------------------------------------------------- sensor values
    def values(self, t: float, zs: float, zus: float, codec: FrameCodec) -> tuple[float, float]:
        """The accelerometer values as the faulty sensor reports them."""
        for i, f in self._active(t, SENSOR_KINDS):
            both = f.channel == "both"
            s, us = both or f.channel == "sprung", both or f.channel == "unsprung"
            if f.kind == "stuck":
                held = self._stuck.setdefault(i, (zs, zus))
                zs, zus = (held[0] if s else zs), (held[1] if us else zus)
            elif f.kind == "constant":
                zs, zus = (f.value if s else zs), (f.value if us else zus)
            elif f.kind == "drift":
                d = f.value * (t - f.start_s)
                zs, zus = zs + (d if s else 0.0), zus + (d if us else 0.0)
            elif f.kind == "railed":
                high = f.value >= 0
                zs = _rail(codec, "SprungAccel", high) if s else zs
                zus = _rail(codec, "UnsprungAccel", high) if us else zus
            elif f.kind == "offset":
                zs, zus = zs + (f.value if s else 0.0), zus + (f.value if us else 0.0)
            elif f.kind == "noise_burst":
                n = self._rng.standard_normal(2) * f.value
                zs, zus = zs + (n[0] if s else 0.0), zus + (n[1] if us else 0.0)
        return zs, zus

    def restart_counter(self, t: float, kind: str) -> bool:
        """Should the sender of ``kind`` restart its counter at 0 now (once per fault)?"""
        for i, f in self._active(t, ("restart_counter",)):
            if f.message != kind:
                continue
            if f.rate < 1.0:
                if self._rng.random() < f.rate:
                    return True
            elif i not in self._restarted:
                self._restarted.add(i)
                return True
        return False

    # --------------------------------------------------------------- frames
    def frames(
        self, t: float, kind: str, msg: can.Message, codec: FrameCodec
    ) -> list[tuple[float, can.Message]]:
        """What goes on the bus for one frame the sender emits at ``t``: (send time, frame)
        pairs, maybe none (dropped), maybe later (delayed), maybe more (duplicated)."""
        out: list[tuple[float, can.Message]] = [(t, msg)]
        held = self._held.setdefault(kind, [])
        due = [(ts, m) for n, ts, m in held if n <= 1]
        held[:] = [(n - 1, ts, m) for n, ts, m in held if n > 1]
        for i, f in self._active(t, BUS_KINDS):
            if f.message != kind and f.kind not in ("duty_stop", "babble"):
                continue
            rng = self._rng
            if f.kind == "duty_stop":
                if kind == "duty":
                    out = []
            elif f.kind == "drop":
                left = self._burst.get(kind, 0)
                if left > 0 or rng.random() < f.rate:
                    self._burst[kind] = (left if left > 0 else f.burst) - 1
                    out = []
            elif f.kind == "bursty_drop":
                # good → bad with p, bad → good with q = 1/burst: mean loss p / (p + q)
                q = 1.0 / f.burst
                p = q * f.rate / (1.0 - f.rate) if f.rate < 1.0 else 1.0
                bad = self._bad.get((i, kind), False)
                bad = (rng.random() >= q) if bad else (rng.random() < p)
                self._bad[(i, kind)] = bad
                if bad:
                    out = []
            elif f.kind == "delay":
                if f.rate >= 1.0 or rng.random() < f.rate:
                    out = [(ts + f.delay_s + f.jitter_s * rng.random(), m) for ts, m in out]
            elif f.kind == "reorder":
                if out and not held and not due and rng.random() < f.rate:
                    ts, m = out.pop(0)
                    held.append((f.distance, ts, m))
            elif f.kind == "duplicate":
                if out and rng.random() < f.rate:
                    out.append((out[0][0] + 1e-5, _copy(out[0][1])))
            elif f.kind == "corrupt_crc":
                if out and rng.random() < f.rate:
                    out = [(ts, _with(m, _flip0(m.data))) for ts, m in out]
            elif f.kind == "wrong_length":
                if out and rng.random() < f.rate:
                    out = [(ts, _with(m, bytes(m.data[:-1]))) for ts, m in out]
            elif f.kind == "bad_counter":  # noqa: SIM102 - one branch per kind, as above
                if out and rng.random() < f.rate:
                    out = [(ts, _with(m, _counter15(m.data, codec))) for ts, m in out]
        for _, m in due:  # a frame held back goes out after its successors
            out.append((max([ts for ts, _ in out], default=t) + 1e-5, m))
        return out

    def babble(
        self, t0: float, t1: float, default_id: int, length: int = 8
    ) -> list[tuple[float, can.Message]]:
        """Frames of a babbling node in [t0, t1): random payloads of ``length`` bytes (the
        accelerometer frame's by default, so most fail the CRC and a few pass it)."""
        out = []
        for i, f in self._active(t0, ("babble",)):
            period = 1.0 / max(f.rate_hz, 1e-3)
            t = max(self._babble_next.get(i, f.start_s), t0)
            while t < t1:
                data = bytes(self._rng.integers(0, 256, length, dtype=np.uint8))
                out.append(
                    (
                        t,
                        can.Message(
                            arbitration_id=f.frame_id if f.frame_id is not None else default_id,
                            data=data,
                            is_extended_id=False,
                        ),
                    )
                )
                t += period
            self._babble_next[i] = t
        return out


def frame_stream(
    sim: Any,
    accel: FrameCodec,
    duty: FrameCodec,
    truth: FrameCodec | None,
    injector: FaultInjector | None = None,
    *,
    latency_s: float = 5e-5,
    duty_cycle_s: float = 0.010,
) -> list[tuple[float, can.Message, int]]:
    """The frames a sensor node, the damper driver and the bench send over a simulated run
    (``gateway.sim.plant.Simulation``), faults applied: (receive time, frame, sample index k,
    −1 for frames that are not accelerometer samples), in time order. Frame k leaves at
    ``k·T`` and arrives ``latency_s`` later; duty-cycle frames on change and every 10 ms."""
    out: list[tuple[float, can.Message, int]] = []
    counters = {"accel": 0, "duty": 0, "truth": 0}
    last_duty: tuple[float, float] | None = None
    period = float(sim.time_s[1] - sim.time_s[0]) if len(sim.time_s) > 1 else 1e-3

    def emit(kind: str, codec: FrameCodec, values: dict[str, float], t: float, k: int) -> None:
        if injector is not None and injector.restart_counter(t, kind):
            counters[kind] = 0
        data = codec.encode(values, counters[kind])
        counters[kind] = (counters[kind] + 1) % COUNTER_MODULO
        msg = can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False)
        sent = injector.frames(t, kind, msg, codec) if injector is not None else [(t, msg)]
        for ts, m in sent:
            out.append(
                (
                    ts + latency_s,
                    m,
                    k if kind == "accel" and m.arbitration_id == accel.frame_id else -1,
                )
            )

    for k, t in enumerate(sim.time_s):
        t = float(t)
        u = float(sim.duty_cycle[k])
        if last_duty is None or u != last_duty[0] or t - last_duty[1] >= duty_cycle_s - 1e-9:
            emit("duty", duty, {"DutyCycle": u}, t, k)
            last_duty = (u, t)
        if truth is not None:
            emit(
                "truth",
                truth,
                {
                    "TrueDamperForce": float(sim.force_n[k]),
                    "RoadDisplacement": float(sim.road_m[k]),
                },
                t,
                k,
            )
        zs, zus = float(sim.accel[k, 0]), float(sim.accel[k, 1])
        if injector is not None:
            zs, zus = injector.values(t, zs, zus, accel)
            for ts, m in injector.babble(t, t + period, accel.frame_id, accel.length):
                out.append((ts + latency_s, m, -1))
        emit("accel", accel, {"SprungAccel": zs, "UnsprungAccel": zus}, t, k)
    out.sort(key=lambda e: e[0])  # stable: equal times keep their order
    for ts, m, _ in out:
        m.timestamp = ts
    return out


def _copy(m: can.Message) -> can.Message:
    return _with(m, bytes(m.data))


def _with(m: can.Message, data: bytes) -> can.Message:
    return can.Message(
        arbitration_id=m.arbitration_id,
        data=data,
        is_extended_id=m.is_extended_id,
        is_fd=m.is_fd,
        bitrate_switch=m.bitrate_switch,
    )


def _rail(codec: FrameCodec, signal: str, high: bool) -> float:
    """The end of a signal's DBC range a railed sensor reports (``high``: its maximum)."""
    sig = codec.message.get_signal_by_name(signal)
    value = sig.maximum if high else sig.minimum
    if value is None:
        raise ConfigError(
            f"message {codec.message.name}: signal {signal} has no "
            f"{'maximum' if high else 'minimum'} in the DBC: a railed sensor needs its range"
        )
    return float(value)


def _flip0(data: bytes | bytearray) -> bytes:
    b = bytearray(data)
    b[0] ^= 0x5A
    return bytes(b)


def _counter15(data: bytes | bytearray, codec: FrameCodec) -> bytes:
    b = bytearray(data)
    b[1] = (b[1] & 0xF0) | 0x0F
    b[0] = codec.crc(b)
    return bytes(b)
