"""The pipe between the loop and the writer process: its record layout, in one place.

Every record is ``kind (1 byte) | length (4 bytes, little endian) | payload``, its kind a
:class:`Kind`. The first record is a ``HEADER`` (JSON: directory, channel, corners,
attachments, metadata, time mode …); then, in the order the loop handled them:

=============  ============================================================================
kind           payload
=============  ============================================================================
``RX``, ``TX`` :data:`FRAME`: timestamp (s), ID, flags (:data:`F_EXT` …), length; the data
``STEP``       one sample: :data:`STEP_HEAD` (rx timestamp, ID, flags, length; tx timestamp,
               ID, flags, length; corner index, status, samples, latency µs, force N); then
               the rx data, the tx data, the innovation and the states (float64, little endian)
``ESTIMATE``   :data:`EST_HEAD` (timestamp, corner, status, samples, latency, force); then the
               innovation and the states (float64)
``COUNTERS``   timestamp (float64); then the counters as JSON
=============  ============================================================================

:mod:`gateway.recording.writer` packs (the loop's side), :mod:`gateway.recording.sink`
unpacks (the writer process); both use only the names below: each kind's ``pack_…`` and
``unpack_…`` side by side.
"""

from __future__ import annotations

import enum
import json
import struct
import sys
from typing import Any

if sys.byteorder != "little":  # pragma: no cover - the pipe carries native float64
    raise ImportError("gateway.recording needs a little-endian machine")


class Kind(enum.IntEnum):
    """A record's kind: its first byte."""

    HEADER = 0  #: the writer's settings, once, first
    RX = 1  #: a received frame
    TX = 2  #: a sent frame
    ESTIMATE = 3  #: one corner's estimate
    COUNTERS = 4  #: the loop's counters
    STEP = 5  #: one sample: both frames and the estimate


HEADER = Kind.HEADER
RX = Kind.RX
TX = Kind.TX
ESTIMATE = Kind.ESTIMATE
COUNTERS = Kind.COUNTERS
STEP = Kind.STEP
KINDS = tuple(Kind)

RECORD = struct.Struct("<BI")  #: kind, payload length
FRAME = struct.Struct("<dIBB")  #: timestamp, id, flags, dlc; then the data bytes
EST_HEAD = struct.Struct("<dBBIdd")  #: timestamp, corner, status, samples, latency µs, force
#: rx timestamp, id, flags, length; tx timestamp, id, flags, length; corner, status, samples,
#: latency, force
STEP_HEAD = struct.Struct("<dIBBdIBBBBIdd")
TIMESTAMP = struct.Struct("<d")

F_EXT, F_REMOTE, F_ERROR, F_FD = 1, 2, 4, 8
#: a CAN FD frame sent with bit-rate switch (its data phase at the data bit rate)
F_BRS = 16
#: a received frame without a usable receive timestamp (None, NaN, ±inf): the loop judged it
#: by its counter alone; its timestamp is the wall time at receipt
F_UNTIMED = 32

#: the pipe's size asked for (Linux F_SETPIPE_SZ), and the loop's queue limit
PIPE_BYTES = 1 << 20


def record(kind: int, payload: bytes) -> bytes:
    """One whole record."""
    return RECORD.pack(kind, len(payload)) + payload


def split_records(buf: bytearray) -> tuple[list[tuple[int, bytes]], int]:
    """The whole records at the start of ``buf`` and the number of bytes they take."""
    out: list[tuple[int, bytes]] = []
    pos = 0
    while len(buf) - pos >= RECORD.size:
        kind, n = RECORD.unpack_from(buf, pos)
        if len(buf) - pos - RECORD.size < n:
            break
        out.append((kind, bytes(buf[pos + RECORD.size : pos + RECORD.size + n])))
        pos += RECORD.size + n
    return out, pos


def boundary_after(buf: bytearray, pos: int, n: int) -> int:
    """The first record boundary at or past ``n`` in ``buf``, walking from the boundary
    ``pos`` (``buf`` holds whole records from there)."""
    while pos < n:
        pos += RECORD.size + RECORD.unpack_from(buf, pos)[1]
    return pos


def pack_header(header: dict[str, Any]) -> bytes:
    return json.dumps(header).encode()


def unpack_header(payload: bytes) -> dict[str, Any]:
    """The ``HEADER`` payload's settings."""
    header: dict[str, Any] = json.loads(payload)
    return header


def frame_flags(
    is_extended: bool, is_remote: bool, is_error: bool, is_fd: bool, brs: bool = False
) -> int:
    return (
        (F_EXT * is_extended)
        | (F_REMOTE * is_remote)
        | (F_ERROR * is_error)
        | (F_FD * is_fd)
        | (F_BRS * (is_fd and brs))
    )


def pack_frame(timestamp: float, arbitration_id: int, flags: int, data: bytes) -> bytes:
    return FRAME.pack(timestamp, arbitration_id, flags, len(data)) + data


def unpack_frame(payload: bytes) -> tuple[float, int, int, bytes]:
    """(timestamp, id, flags, data) of an ``RX``/``TX`` payload."""
    ts, ident, flags, dlc = FRAME.unpack_from(payload)
    return ts, ident, flags, bytes(payload[FRAME.size : FRAME.size + dlc])


def pack_step(
    rx_timestamp: float,
    rx_id: int,
    rx_flags: int,
    rx_data: bytes | bytearray,
    tx_timestamp: float,
    tx_id: int,
    tx_flags: int,
    tx_data: bytes | bytearray,
    corner: int,
    status: int,
    samples: int,
    latency_us: float,
    force_n: float,
    innovation: bytes,
    states: bytes,
) -> bytes:
    """A ``STEP`` payload; ``innovation`` and ``states`` are float64s (little endian)."""
    return (
        STEP_HEAD.pack(
            rx_timestamp,
            rx_id,
            rx_flags,
            len(rx_data),
            tx_timestamp,
            tx_id,
            tx_flags,
            len(tx_data),
            corner,
            status,
            samples,
            latency_us,
            force_n,
        )
        + rx_data
        + tx_data
        + innovation
        + states
    )


def unpack_step(payload: bytes) -> tuple[tuple[Any, ...], bytes, bytes, bytes]:
    """(:data:`STEP_HEAD`'s fields, rx data, tx data, the innovation's and the states'
    float64s) of a ``STEP`` payload."""
    head = STEP_HEAD.unpack_from(payload)
    o = STEP_HEAD.size
    rx_end = o + head[3]
    tx_end = rx_end + head[7]
    return head, payload[o:rx_end], payload[rx_end:tx_end], payload[tx_end:]


def pack_estimate(
    timestamp: float,
    corner: int,
    status: int,
    samples: int,
    latency_us: float,
    force_n: float,
    innovation_and_states: bytes,
) -> bytes:
    """An ``ESTIMATE`` payload; the innovation and the states are float64s."""
    return EST_HEAD.pack(timestamp, corner, status, samples, latency_us, force_n) + (
        innovation_and_states
    )


def unpack_estimate(payload: bytes) -> tuple[tuple[Any, ...], bytes]:
    """(:data:`EST_HEAD`'s fields, the innovation's and the states' float64s) of an
    ``ESTIMATE`` payload."""
    return EST_HEAD.unpack_from(payload), payload[EST_HEAD.size :]


def pack_counters(timestamp: float, counters: dict[str, Any]) -> bytes:
    return TIMESTAMP.pack(timestamp) + json.dumps(counters).encode()


def unpack_counters(payload: bytes) -> tuple[float, Any]:
    """(timestamp, counters) of a ``COUNTERS`` payload."""
    (timestamp,) = TIMESTAMP.unpack_from(payload)
    return timestamp, json.loads(payload[TIMESTAMP.size :])
