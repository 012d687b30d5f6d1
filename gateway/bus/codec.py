"""DBC → precompiled per-message codecs, with the end-to-end protection of every frame.

Each frame of the bench network (``dbc/damper_bench.dbc``) is protected as AUTOSAR E2E
profile 1 (the DBC declares it: ``E2EProfile`` = ``P01``, ``E2EDataIdMode`` = ``BOTH``): a
CRC-8 in byte 0 and a 4-bit rolling counter (0 … 14; 15 is invalid) in the low nibble of
byte 1. The CRC is the SAE J1850 polynomial 0x1D as profile 1 runs it, start value 0x00 and
no final XOR, over the 16-bit data ID (attribute ``E2EDataId``; data ID mode BOTH: low byte,
then high byte) followed by payload bytes 1 … n−1::

    crc = CRC8_0x1D(init=0x00, xorout=0x00)(id_lo ‖ id_hi ‖ data[1:n])

(the standalone CRC-8/SAE-J1850 check value, init and final XOR 0xFF, is
:func:`crc8_j1850`; both share one table).

The loop's hot path asks a codec for straight-line functions of the signals it uses, in its
own order (:meth:`FrameCodec.unpacker`: E2E check and decode in one pass;
:meth:`FrameCodec.packer`: clamp, scale, pack, counter and CRC), generated once from the
DBC as Python source with every shift, mask, scale and range inlined (one ``struct`` read
or write for the signals that are whole little-endian bytes), as ``dataclasses``
generates its methods; the same raw values as cantools, bit for bit.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, cast

import can
import cantools
from cantools.database.conversion import BaseConversion, IdentityConversion, LinearConversion

from gateway.errors import ConfigError

COUNTER_MODULO = 15  # E2E profile 1: counter values 0 … 14
E2E_PROFILE = "P01"  # the DBC's E2EProfile attribute
E2E_DATA_ID_MODE = "BOTH"  # the DBC's E2EDataIdMode attribute: data ID low then high byte


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


_CRC_TABLE = _crc_table()
_Message = can.Message  # the frame class, bound once (FrameCodec.frame)
_CRC_BYTES = bytes(_CRC_TABLE)  # the same table, indexed by the generated codecs


def crc8_0x1d(data: bytes | bytearray, crc: int = 0x00) -> int:
    """The J1850 polynomial 0x1D, table driven, from ``crc``, no final XOR (E2E profile 1)."""
    table = _CRC_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc


def crc8_j1850(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xorout 0xFF (``b"123456789"`` → 0x4B)."""
    return crc8_0x1d(data, 0xFF) ^ 0xFF


def default_dbc_path() -> Path:
    """The bench network shipped with the package (a copy of ``dbc/damper_bench.dbc``)."""
    return Path(str(resources.files("gateway.data").joinpath("damper_bench.dbc")))


class Status(enum.IntEnum):
    """The FORCE frame's Status signal (the DBC's value table)."""

    INIT = 0
    OK = 1
    STALE = 2
    DEGRADED = 3
    SENSOR_FAULT = 4  #: the accelerometer values are implausible: stuck, railed, or off-model
    RESET = 5  #: the observer diverged or failed and was restarted: converging again


class E2EStatus(enum.Enum):
    """The receive check's verdict on one frame (E2E profile 1, counter and arrival time)."""

    OK = "ok"  # the next frame
    LOST = "lost"  # accepted; frames were lost before it
    RESTART = "restart"  # accepted; the sender restarted its counter (nothing lost)
    WRONG_LENGTH = "wrong_length"  # rejected: DLC is not the DBC's
    BAD_CRC = "bad_crc"  # rejected: CRC mismatch
    BAD_COUNTER = "bad_counter"  # rejected: counter 15, never sent by profile 1
    REPEATED = "repeated"  # rejected: the same counter again (duplicate, stuck sender)
    LATE = "late"  # rejected: a counter behind the last one (late, reordered)
    UNEXPECTED = "unexpected"  # rejected: a counter jump its arrival time contradicts

    @property
    def accepted(self) -> bool:
        return self in _ACCEPTED


_ACCEPTED = frozenset((E2EStatus.OK, E2EStatus.LOST, E2EStatus.RESTART))

#: a compiled signal: (name, start bit, mask, sign bit, scale, offset, conversion); the
#: conversion is cantools' (Any: its raw value, typed int | float, is an int for these signals)
_Field = tuple[str, int, int, int, float, float, Any]


@dataclass
class FrameCodec:
    """One message: encode with counter and CRC, check, decode (no choices, scaled).

    Compiled once: integer masks and shifts per signal over the payload as one
    little-endian integer, cantools' own raw ↔ physical conversions (so every bit agrees
    with ``Message.encode``/``decode_simple``; tests/test_codec.py checks every message).
    """

    message: Any  # cantools Message
    data_id: int

    def __post_init__(self) -> None:
        m = self.message
        self.frame_id: int = m.frame_id
        self.name: str = m.name
        self.length: int = m.length
        self.fd: bool = bool(m.is_fd)  #: a CAN FD frame (the DBC's VFrameFormat)
        self.bitrate_switch: bool = self.fd  #: sent with BRS (the DBC's CANFD_BRS)
        self._id_bytes = bytes((self.data_id & 0xFF, self.data_id >> 8))
        self._id_crc = crc8_0x1d(self._id_bytes)  # the data ID's part, once
        self._limits = {
            s.name: (s.minimum, s.maximum) for s in m.signals if s.name not in ("CRC", "Counter")
        }
        self.signal_names = tuple(self._limits)
        self._fields = self._compile()

    def _compile(self) -> tuple[_Field, ...] | None:
        """Integer masks per signal, for a message cantools would pack the plain way:
        every signal Intel (little-endian) byte order, integer raw values, no multiplexing.
        (name, start bit, mask, sign bit, scale, offset, conversion); None: use cantools."""
        m = self.message
        if m.is_container or any(
            s.byte_order != "little_endian" or s.is_float or s.multiplexer_ids or s.is_multiplexer
            for s in m.signals
        ):
            return None
        out: list[_Field] = []
        for s in m.signals:
            conv = s.conversion
            out.append(
                (
                    s.name,
                    s.start,
                    (1 << s.length) - 1,
                    (1 << (s.length - 1)) if s.is_signed else 0,
                    conv.scale,
                    conv.offset,
                    conv,
                )
            )
        return tuple(out)

    def crc(self, data: bytes | bytearray) -> int:
        """E2E profile 1, data ID mode BOTH: CRC over the data ID (low, high) and bytes 1 … n−1."""
        return crc8_0x1d(data[1 : self.length], self._id_crc)

    def encode(self, values: dict[str, float], counter: int) -> bytes:
        """Physical values → payload with counter and CRC; values are clamped to the DBC range."""
        clamped: dict[str, float] = {"CRC": 0, "Counter": counter % COUNTER_MODULO}
        for name, (lo, hi) in self._limits.items():
            v = values.get(name, 0.0)
            if lo is not None and v < lo:
                v = lo
            elif hi is not None and v > hi:
                v = hi
            clamped[name] = v
        fields = self._fields
        if fields is None:
            data = bytearray(self.message.encode(clamped, scaling=True, strict=False))
        else:  # the same raw values as cantools, packed by masks
            packed = 0
            for name, start, mask, _, _, _, conv in fields:
                packed |= (conv.numeric_scaled_to_raw(clamped[name]) & mask) << start
            data = bytearray(packed.to_bytes(self.length, "little"))
        data[0] = crc8_0x1d(data[1 : self.length], self._id_crc)
        return bytes(data)

    def check(self, data: bytes | bytearray) -> tuple[bool, int]:
        """(CRC valid, counter) of a received payload; (False, -1) for a wrong length."""
        if len(data) != self.length:
            return False, -1
        return data[0] == self.crc(data), data[1] & 0x0F

    def verify(self, data: bytes | bytearray) -> tuple[E2EStatus, int]:
        """The frame alone: WRONG_LENGTH, BAD_CRC, BAD_COUNTER, or OK with its counter."""
        if len(data) != self.length:
            return E2EStatus.WRONG_LENGTH, -1
        if data[0] != crc8_0x1d(data[1 : self.length], self._id_crc):
            return E2EStatus.BAD_CRC, -1
        counter = data[1] & 0x0F
        if counter >= COUNTER_MODULO:
            return E2EStatus.BAD_COUNTER, counter
        return E2EStatus.OK, counter

    def decode(self, data: bytes | bytearray) -> dict[str, float]:
        """Raw → physical (raw·scale + offset, as cantools' ``decode_simple`` without choices)."""
        fields = self._fields
        if fields is None or len(data) != self.length:
            return cast(
                dict[str, float], self.message.decode_simple(bytes(data), decode_choices=False)
            )
        packed = int.from_bytes(data, "little")
        out = {}
        for name, start, mask, sign, scale, offset, _ in fields:
            raw = (packed >> start) & mask
            if raw & sign:
                raw -= mask + 1
            out[name] = raw * scale + offset
        return out

    def decode_reference(self, data: bytes | bytearray) -> dict[str, float]:
        """cantools' own decoding (the reference the compiled one is checked against)."""
        return cast(dict[str, float], self.message.decode_simple(bytes(data), decode_choices=False))

    def encode_reference(self, values: dict[str, float], counter: int) -> bytes:
        """cantools' own encoding, with the same clamping and E2E protection."""
        fields, self._fields = self._fields, None
        try:
            return self.encode(values, counter)
        finally:
            self._fields = fields

    def frame(self, data: bytearray) -> can.Message:
        """The frame of this message with payload ``data`` (kept, not copied): the one
        place the gateway builds its frames. Positional, in ``can.Message``'s documented
        order (timestamp, arbitration_id, is_extended_id, is_remote_frame, is_error_frame,
        channel, dlc, data, is_fd, is_rx, bitrate_switch): keyword parsing would cost a
        third of the constructor. CAN FD and BRS as the DBC says (:attr:`fd`)."""
        return _Message(
            0.0,
            self.frame_id,
            False,
            False,
            False,
            None,
            None,
            data,
            self.fd,
            True,
            self.bitrate_switch,
        )

    def decode_table(self, names: tuple[str, ...]) -> tuple[tuple[float, ...], ...] | None:
        """The compiled loop's decoder of ``names`` (``gateway.runtime.fastpath``): per signal
        (start bit, bits, sign bit, scale, offset), the masks :meth:`unpacker` inlines
        (raw = (p >> start) & (2^bits − 1), less 2^bits when the sign bit is set, then
        raw·scale + offset); None when cantools decodes this message or a signal is wider
        than 62 bits."""
        self._signals(names)
        if self._fields is None:
            return None
        by_name = {f[0]: f for f in self._fields}
        out = []
        for name in names:
            _, start, mask, sign, scale, offset, _ = by_name[name]
            if mask.bit_length() > 62:
                return None
            out.append((start, mask.bit_length(), sign, scale, offset))
        return tuple(out)

    def encode_table(self, names: tuple[str, ...]) -> tuple[tuple[float, ...], ...] | None:
        """The compiled loop's encoder (``gateway.runtime.fastpath``): :meth:`packer`'s payload for
        ``pack(counter, value of names[0], …)``, per signal but the CRC (byte 0, written
        last): (source, value, start bit, bits, lo, hi, scale, offset), source −1 the
        counter mod 15, i ≥ 0 ``names[i]``, −2 the constant ``value`` (a signal not in
        names: 0 clamped to its range); raw = round((v − offset) / scale) of v clamped to
        [lo, hi], packed as (raw & (2^bits − 1)) << start (every conversion as its scale
        and offset, as :meth:`packer` takes it). None when cantools encodes this message,
        a signal of ``names`` has no range (an unbounded raw value), or a signal is wider
        than 62 bits."""
        self._signals(names)
        if self._fields is None:
            return None
        given = {name: i for i, name in enumerate(names)}
        out = []
        inf = float("inf")
        for name, start, mask, _, _, _, conv in self._fields:
            if name == "CRC":
                continue
            if mask.bit_length() > 62:
                return None
            if name == "Counter":
                row = (-1.0, 0.0, start, mask.bit_length(), -inf, inf)
            elif name in given:
                lo, hi = self._limits[name]
                if lo is None or hi is None:
                    return None
                row = (float(given[name]), 0.0, start, mask.bit_length(), lo, hi)
            else:
                lo, hi = self._limits[name]
                v = 0.0
                if lo is not None and v < lo:
                    v = lo
                elif hi is not None and v > hi:
                    v = hi
                row = (-2.0, v, start, mask.bit_length(), -inf, inf)
            out.append((*row, conv.scale, conv.offset))
        return tuple(out)

    @property
    def id_crc(self) -> int:
        """The CRC's start after the data ID (low, high byte): :meth:`crc` goes on from it."""
        return self._id_crc

    def unpacker(
        self, names: tuple[str, ...]
    ) -> Callable[[bytes | bytearray], tuple[Any, ...] | None]:
        """``unpack(data)``: ``(counter, value of names[0], …)`` of a payload whose length,
        CRC and counter pass :meth:`verify`, else None (:meth:`verify` says why); the
        values as :meth:`decode` gives them (raw·scale + offset)."""
        self._signals(names)
        fields = self._fields
        if fields is None:  # cantools decodes

            def unpack(data: bytes | bytearray) -> tuple[Any, ...] | None:
                status, counter = self.verify(data)
                if status is not E2EStatus.OK:
                    return None
                values = self.decode(data)
                return (counter, *(values[n] for n in names))

            return unpack
        by_name = {f[0]: f for f in fields}
        n = self.length
        lines = [
            "def unpack(data):",
            f"    if len(data) != {n}:",
            "        return None",
            *_crc_lines(self._id_crc, n, "data"),
            "    if c != data[0]:",
            "        return None",
            "    counter = data[1] & 15",
            f"    if counter >= {COUNTER_MODULO}:",
            "        return None",
        ]
        namespace: dict[str, Any] = {"from_bytes": int.from_bytes}
        # whole, byte-aligned 8/16/32/64-bit signals: one struct read; the others by masks
        aligned = []
        fmt, at, first = "<", -1, 0
        for start, i in sorted((by_name[n][1], i) for i, n in enumerate(names)):
            code = _struct_code(by_name[names[i]])
            if not code or start // 8 < at:  # not whole bytes, or overlapping: by masks
                continue
            if at < 0:
                first = at = start // 8
            fmt += "x" * (start // 8 - at) + code
            at = start // 8 + struct.calcsize(code)
            aligned.append(i)
        if aligned:
            namespace["S"] = struct.Struct(fmt)
            lines.append(f"    {''.join(f'r{i}, ' for i in aligned)}= S.unpack_from(data, {first})")
        if len(aligned) < len(names):
            lines.append("    p = from_bytes(data, 'little')")
        values = []
        for i, name in enumerate(names):
            _, start, mask, sign, scale, offset, _ = by_name[name]
            if i not in aligned:
                lines.append(f"    r{i} = (p >> {start}) & {mask}")
                if sign:
                    lines.append(f"    if r{i} & {sign}:")
                    lines.append(f"        r{i} -= {mask + 1}")
            # raw·scale + offset; + 0 dropped where it cannot turn −0.0 into 0.0 (scale > 0)
            exact = offset == 0 and scale > 0
            values.append(f"r{i} * {scale!r}" if exact else f"r{i} * {scale!r} + {offset!r}")
        lines.append(f"    return (counter, {', '.join(values)})")
        return self._generate("unpack", lines, namespace)

    def packer(self, names: tuple[str, ...]) -> Callable[..., bytearray]:
        """``pack(counter, value of names[0], …)``: the payload :meth:`encode` gives for
        those values (the message's other signals 0) and the int ``counter``, as a new
        bytearray."""
        return self._packer(names, as_frame=False)

    def framer(self, names: tuple[str, ...]) -> Callable[..., can.Message]:
        """``frame(counter, value of names[0], …)``: :meth:`frame` of :meth:`packer`'s
        payload, in one generated function (``fd`` and ``bitrate_switch`` as they are now)."""
        return self._packer(names, as_frame=True)

    def _packer(self, names: tuple[str, ...], *, as_frame: bool) -> Callable[..., Any]:
        self._signals(names)
        fields = self._fields
        if fields is None:  # cantools encodes

            def pack(counter: int, *values: float) -> bytearray | can.Message:
                data = bytearray(self.encode(dict(zip(names, values, strict=True)), counter))
                return self.frame(data) if as_frame else data

            return pack
        params = ", ".join(f"v{i}" for i in range(len(names)))
        lines = [f"def pack(counter, {params}):"]
        given = {name: i for i, name in enumerate(names)}
        terms = []
        aligned: dict[int, tuple[str, str]] = {}  # first byte → (struct code, raw expression)
        touched: set[int] = set()  # the bytes the other signals are packed into
        namespace: dict[str, Any] = {"round": round}
        for name, start, mask, sign, _, _, conv in fields:
            lo = hi = None
            if name == "CRC":
                continue  # 0 until the CRC is written into byte 0
            if name == "Counter":
                value = f"(counter % {COUNTER_MODULO})"
                if type(conv) is IdentityConversion and not conv.is_float:
                    terms.append(f"({value} & {mask}) << {start}")  # round(int) is the int
                    touched.update(range(start // 8, (start + mask.bit_length() - 1) // 8 + 1))
                    continue
            elif name in given:
                value = f"v{given[name]}"
                lo, hi = self._limits[name]
                if lo is not None:
                    lines += [f"    if {value} < {lo!r}:", f"        {value} = {lo!r}"]
                    if hi is not None:
                        lines += [f"    elif {value} > {hi!r}:", f"        {value} = {hi!r}"]
                elif hi is not None:
                    lines += [f"    if {value} > {hi!r}:", f"        {value} = {hi!r}"]
            else:
                lo, hi = self._limits[name]  # absent: 0.0, clamped as encode does
                v = 0.0
                if lo is not None and v < lo:
                    v = lo
                elif hi is not None and v > hi:
                    v = hi
                value = repr(v)
            raw = _raw_expression(conv, value, name, namespace)
            code = _struct_code((name, start, mask, sign)) if name in given else ""
            if code and self._raw_fits(name, conv, code, lo, hi):  # whole bytes: struct
                aligned[start // 8] = (code, raw)
                continue
            terms.append(f"(({raw}) & {mask}) << {start}")
            touched.update(range(start // 8, (start + mask.bit_length() - 1) // 8 + 1))
        lines.append(f"    p = {' | '.join(terms) or '0'}")
        if aligned:  # the struct's fields, and the bytes of the others out of p
            fmt, args, at = "<", [], 0
            while at < self.length:
                if at in aligned:
                    code, raw = aligned[at]
                    fmt, at = fmt + code, at + struct.calcsize(code)
                    args.append(raw)
                elif at in touched:
                    fmt, at = fmt + "B", at + 1
                    args.append(f"(p >> {8 * (at - 1)}) & 255")
                else:  # no signal but the CRC's: a zero byte
                    fmt, at = fmt + "x", at + 1
            namespace["S"] = struct.Struct(fmt)  # the whole payload: packed into it in place
            lines.append(f"    data = bytearray({self.length})")
            lines.append(f"    S.pack_into(data, 0, {', '.join(args)})")
        else:
            lines.append(f"    data = bytearray(p.to_bytes({self.length}, 'little'))")
        lines += _crc_lines(self._id_crc, self.length, "data")
        lines.append("    data[0] = c")
        if as_frame:  # as frame() builds it, positional
            namespace["M"] = _Message
            lines.append(
                f"    return M(0.0, {self.frame_id}, False, False, False, None, None, data, "
                f"{self.fd}, True, {self.bitrate_switch})"
            )
        else:
            lines.append("    return data")
        return self._generate("pack", lines, namespace)

    def _raw_fits(self, name: str, conv: Any, code: str, lo: Any, hi: Any) -> bool:
        """Does every raw value of a clamped ``name`` fit the struct field ``code`` (so
        packing it is what masking it is)? Only with both ends of the range known."""
        if lo is None or hi is None:
            return False
        try:
            ends = [conv.numeric_scaled_to_raw(v) for v in (lo, hi)]
            struct.pack("<" + code * 2, *ends)
        except (struct.error, TypeError, ValueError, OverflowError):
            return False
        return True

    def _signals(self, names: tuple[str, ...]) -> None:
        for name in names:
            if name not in self._limits:
                raise ConfigError(
                    f"message {self.name} has no signal {name!r} (it has "
                    f"{', '.join(self.signal_names)})"
                )

    def _generate(
        self, name: str, lines: list[str], namespace: dict[str, Any]
    ) -> Callable[..., Any]:
        source = "\n".join(lines) + "\n"
        namespace = {**namespace, "T": _CRC_BYTES}
        exec(compile(source, f"<codec {self.name}.{name}>", "exec"), namespace)
        fn: Callable[..., Any] = namespace[name]
        fn.__doc__ = f"{self.name}: generated from the DBC.\n\n{source}"
        return fn


def _struct_code(field: tuple[Any, ...]) -> str:
    """The ``struct`` code of a compiled field that is a whole, byte-aligned little-endian
    integer of 8, 16, 32 or 64 bits ("" if it is not one)."""
    _, start, mask, sign, *_ = field
    bits = mask.bit_length()
    if start % 8 or bits not in (8, 16, 32, 64):
        return ""
    code = {8: "b", 16: "h", 32: "i", 64: "q"}[bits]
    return code if sign else code.upper()


def _crc_lines(id_crc: int, length: int, data: str) -> list[str]:
    """Straight-line CRC-8 0x1D from the data ID's part over ``data[1:length]`` into ``c``."""
    if length < 2:
        return [f"    c = {id_crc}"]
    lines = [f"    c = T[{id_crc} ^ {data}[1]]"]
    lines += [f"    c = T[c ^ {data}[{i}]]" for i in range(2, length)]
    return lines


def _raw_expression(conv: Any, value: str, name: str, namespace: dict[str, Any]) -> str:
    """cantools' ``numeric_scaled_to_raw`` of ``value`` as an expression (its own method
    for a conversion it does not inline)."""
    plain = conv
    if not isinstance(conv, (IdentityConversion, LinearConversion)):
        plain = BaseConversion.factory(conv.scale, conv.offset, None, conv.is_float)
    if type(plain) is IdentityConversion:
        return f"round({value})"
    if type(plain) is LinearConversion:  # (v − offset) / scale; v − 0 is v for every float
        shifted = value if plain.offset == 0 else f"({value} - {plain.offset!r})"
        return f"round({shifted} / {plain.scale!r})"
    key = f"raw_{len(namespace)}"
    namespace[key] = plain.numeric_scaled_to_raw
    return f"{key}({value})"


class NetworkCodec:
    """All codecs of a DBC, compiled once, by name and by frame ID."""

    def __init__(self, dbc_path: str | Path | None = None, *, text: str | None = None) -> None:
        """From a DBC file (the shipped one by default), or from its ``text`` (then
        ``dbc_path`` only names it in messages, e.g. the attachment of a recording)."""
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        try:
            if text is not None:
                db = cantools.database.load_string(text, database_format="dbc", strict=True)
            else:
                db = cantools.database.load_file(str(path), strict=True)
        except FileNotFoundError:
            raise ConfigError(f"{path}: DBC file not found") from None
        except Exception as err:  # cantools raises several parser errors
            raise ConfigError(f"{path}: cannot load DBC: {err}") from None
        if not isinstance(db, cantools.database.can.Database):  # e.g. a .cdd file
            raise ConfigError(f"{path}: not a CAN database (a diagnostics database?)")
        self.db = db
        self.path = path
        self.text = text
        self.by_name: dict[str, FrameCodec] = {}
        self.by_id: dict[int, FrameCodec] = {}
        for m in self.db.messages:
            attr = m.dbc.attributes.get("E2EDataId") if m.dbc else None
            for name, want in (("E2EProfile", E2E_PROFILE), ("E2EDataIdMode", E2E_DATA_ID_MODE)):
                got = self._attribute(m, name)
                if got is not None and got != want:
                    raise ConfigError(
                        f"{path}: message {m.name}: {name} = {got!r}: this gateway "
                        f"speaks {name} {want!r} only"
                    )
            codec = FrameCodec(m, int(attr.value) if attr is not None else m.frame_id)
            codec.bitrate_switch = codec.fd and self._attribute(m, "CANFD_BRS") != "0"
            self.by_name[m.name] = codec
            self.by_id[m.frame_id] = codec

    def _attribute(self, message: Any, name: str) -> str | None:
        """A message's DBC attribute as text (its enum choice), the definition's default if
        unset, None if the DBC does not define it."""
        attrs = message.dbc.attributes if message.dbc else {}
        if name in attrs:
            value = attrs[name].value
            definition = attrs[name].definition
        else:
            definition = self.db.dbc.attribute_definitions.get(name) if self.db.dbc else None
            if definition is None:
                return None
            value = definition.default_value
        if isinstance(value, int) and definition is not None and definition.choices:
            value = definition.choices[value]
        return None if value is None else str(value)

    def require(self, name: str, signals: tuple[str, ...]) -> FrameCodec:
        """The codec of message ``name``, refusing a DBC that lacks it or one of ``signals``
        (and the E2E header, ``CRC`` and ``Counter``)."""
        codec = self[name]
        have = {s.name for s in codec.message.signals}
        for sig in ("CRC", "Counter", *signals):
            if sig not in have:
                raise ConfigError(
                    f"{self.path}: message {name} has no signal {sig!r} (it has "
                    f"{', '.join(sorted(have))})"
                )
        return codec

    def __getitem__(self, name: str) -> FrameCodec:
        try:
            return self.by_name[name]
        except KeyError:
            raise ConfigError(
                f"{self.path}: no message {name!r} in the DBC (it has "
                f"{', '.join(sorted(self.by_name))})"
            ) from None
