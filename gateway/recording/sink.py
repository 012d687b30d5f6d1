"""The MCAP writer process: pipe records in (from :mod:`gateway.recording.writer`), files out.

Run with the pipe on standard input (:data:`gateway.recording.writer.SINK_COMMAND`: SIGINT,
SIGTERM and SIGHUP ignored, it finishes when the pipe closes); prints the path of each file it
starts on standard output. The record layout: :mod:`gateway.recording.records`.

The file is written in whole MCAP records only, each flush ending with a provisional end
(Data End, a Footer without summary, the magic) which the next flush overwrites, in an
order that keeps the file whole at every moment (:class:`RecordFile`): a file cut by any
kill is a valid MCAP file without summary, read by the mcap library's ``make_reader`` up
to its last flush. A failed write
(disk full, file-size limit) puts that end back, logs one error and stops writing; the
writer keeps reading the pipe and tries a new file every :data:`RETRY_S` (at once after a
file-size limit), deleting old recordings first when a retention limit is set
(:mod:`gateway.recording.retention`).

Five MCAP messages a sample (the two frames, their decoded values, the estimate): each is
written from a template made once per channel (frame ID, corner), the JSON bytes exactly
those ``json.dumps(payload, separators=(",", ":"))`` gives (:func:`frame_prefix`,
:func:`numbers_template`, :func:`estimate_template`); a value that JSON would write as
``NaN`` or ``Infinity`` goes through ``json.dumps`` itself.
"""

from __future__ import annotations

import base64
import contextlib
import errno
import fcntl
import json
import logging
import math
import os
import resource
import secrets
import struct
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from gateway._version import __version__
from gateway.bus.codec import NetworkCodec, Status
from gateway.recording import records as pipe
from gateway.recording.records import COUNTERS, ESTIMATE, RX, STEP, TX
from gateway.recording.retention import Retention, low_on_space, prune

log = logging.getLogger("gateway.recording")

FRAME_SCHEMA = {
    "title": "can_msgs/Frame",
    "type": "object",
    "description": "A CAN frame, as ROS can_msgs/Frame; data is base64",
    "properties": {
        "id": {"type": "integer"},
        "is_extended": {"type": "boolean"},
        "is_remote": {"type": "boolean"},
        "is_error": {"type": "boolean"},
        "is_fd": {"type": "boolean"},
        "brs": {"type": "boolean", "description": "CAN FD bit-rate switch (only when set)"},
        "untimed": {
            "type": "boolean",
            "description": "received without a usable timestamp: logged at the wall time "
            "at receipt (only when set)",
        },
        "dlc": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}
STATUS_NAMES = tuple(s.name for s in Status)
_isfinite = math.isfinite


def observer_schema(state_names: list[str]) -> dict[str, Any]:
    return {
        "title": "damper_gateway/Estimate",
        "type": "object",
        "properties": {
            "corner": {"type": "string"},
            "force_n": {"type": "number"},
            "status": {"type": "string"},
            "status_code": {"type": "integer"},
            "states": {
                "type": "object",
                "properties": {n: {"type": "number"} for n in state_names},
            },
            "innovation_mps2": {"type": "array", "items": {"type": "number"}},
            "latency_us": {"type": "number"},
            "samples": {"type": "integer"},
        },
    }


def _json(payload: Any) -> bytes:
    """A message's JSON: compact, as every message of a recording is written."""
    return json.dumps(payload, separators=(",", ":")).encode()


def _bool(flag: int) -> str:
    return "true" if flag else "false"


def frame_prefix(ident: int, flags: int, dlc: int) -> bytes:
    """A raw frame's JSON up to its base64 data: ``prefix + b64 + b'"}'`` is
    ``_json(payload)`` of :meth:`McapSink.frame`'s payload (base64 needs no escape)."""
    return (
        f'{{"id":{ident},"is_extended":{_bool(flags & pipe.F_EXT)},'
        f'"is_remote":{_bool(flags & pipe.F_REMOTE)},"is_error":{_bool(flags & pipe.F_ERROR)},'
        f'"is_fd":{_bool(flags & pipe.F_FD)},'
        + ('"brs":true,' if flags & pipe.F_BRS else "")
        + ('"untimed":true,' if flags & pipe.F_UNTIMED else "")
        + f'"dlc":{dlc},"data":"'
    ).encode()


def _key(name: str) -> str:
    return json.dumps(name).replace("%", "%%")


def numbers_template(names: tuple[str, ...]) -> str:
    """``template % values`` is ``_json(dict(zip(names, values)))`` for finite numbers
    (``%r`` is the ``repr`` that json writes a float or an int with)."""
    return "{" + ",".join(f"{_key(n)}:%r" for n in names) + "}"


def estimate_template(corner: str, state_names: tuple[str, ...]) -> str:
    """``template % (force, status name, status, *states, *innovation, latency, samples)``
    is :meth:`McapSink.estimate`'s JSON for finite values."""
    states = ",".join(f"{_key(n)}:%r" for n in state_names)
    return (
        f'{{"corner":{_key(corner)},"force_n":%r,"status":"%s","status_code":%d,'
        f'"states":{{{states}}},"innovation_mps2":[%r,%r],"latency_us":%r,"samples":%d}}'
    )


#: what ends the file between two flushes: Data End (no CRC), a Footer without summary
#: (``summary_start`` 0), the magic; the next flush writes over it
PROVISIONAL_END = (
    struct.pack("<BQI", Opcode.DATA_END, 4, 0)
    + struct.pack("<BQQQI", Opcode.FOOTER, 20, 0, 0, 0)
    + MCAP0_MAGIC
)
#: records collected past this many bytes between two flushes are written at once
WRITE_BYTES = 4 << 20


class RecordFile:
    """The MCAP writer's output stream: whole records in memory, on disk at each flush.

    The mcap :class:`~mcap.writer.Writer` hands it whole records (and the magic); each
    :meth:`flush` writes what has come since the last one followed by
    :data:`PROVISIONAL_END` at the end of the data (over the previous provisional end), in
    an order that leaves a valid MCAP file without summary whenever the writer is killed.
    A write that fails truncates the file back and puts the provisional end back, then
    raises (the records of the failed flush are lost). :meth:`finish` writes the Writer's
    own end (summary, footer) instead."""

    def __init__(self, fd: int, path: Path) -> None:
        self.fd, self.path = fd, path
        self.offset = 0  # the data on disk ends here; the provisional end follows
        self.buf = bytearray()
        self.finishing = False
        self.error: OSError | None = None

    def write(self, data: bytes) -> int:
        self.buf += data
        if len(self.buf) >= WRITE_BYTES and not self.finishing and self.error is None:
            try:
                self._commit(PROVISIONAL_END)
            except OSError as err:  # raised at the next flush
                self.error = err
        return len(data)

    def tell(self) -> int:
        return self.offset + len(self.buf)

    def flush(self) -> None:
        if self.error is not None:
            raise self.error
        if self.buf:
            self._commit(PROVISIONAL_END)

    def finish(self, writer: Writer) -> None:
        """The Writer's summary and footer in place of the provisional end."""
        self.flush()
        self.finishing = True
        writer.finish()
        self._commit(b"")

    def _commit(self, end: bytes) -> None:
        """The records collected and ``end`` after the data on disk, in an order that keeps
        a whole file at every moment (a kill may cut any write): ``end`` first, past the
        records' place; then the records but their first ``len(PROVISIONAL_END)`` bytes
        (the previous end still ends the data); then those, over the previous end."""
        new = bytes(self.buf)
        cover = len(PROVISIONAL_END)
        try:
            if self.offset == 0 or len(new) < cover:
                _pwrite_all(self.fd, new + end, self.offset)
            else:
                _pwrite_all(self.fd, end, self.offset + len(new))
                _pwrite_all(self.fd, new[cover:], self.offset + cover)
                _pwrite_all(self.fd, new[:cover], self.offset)
        except OSError:
            self.buf.clear()
            self._restore()
            raise
        self.offset += len(new)
        self.buf.clear()

    def _restore(self) -> None:
        """The file as the last flush left it (within its old size: no new space needed)."""
        with contextlib.suppress(OSError):
            os.ftruncate(self.fd, self.offset + len(PROVISIONAL_END) if self.offset else 0)
            if self.offset:
                os.pwrite(self.fd, PROVISIONAL_END, self.offset)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def _pwrite_all(fd: int, data: bytes, pos: int) -> None:
    view = memoryview(data)
    while view:
        n = os.pwrite(fd, view, pos)
        if n == 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view, pos = view[n:], pos + n


#: the writer tries a new file this often while it cannot write (disk full, no room)
RETRY_S = 5.0
#: the retention limits are checked this often while writing (and at each new file)
RETENTION_S = 1.0


class McapSink:
    """The writer process: pipe records in, MCAP files out."""

    def __init__(self, header: dict[str, Any]) -> None:
        self.h = header
        self.directory = Path(header["directory"])
        self.channel = header["channel"]
        self.attachments = {
            n: (mt, base64.b64decode(d)) for n, (mt, d) in header["attachments"].items()
        }
        dbc_name = header["metadata"].get("dbc", "damper_bench.dbc")
        dbc = self.attachments.get(dbc_name)
        self.codec = NetworkCodec(dbc_name, text=dbc[1].decode()) if dbc else NetworkCodec()
        self.corners = header["corners"]
        self.state_names = header["state_names"]
        self.files: list[Path] = []
        #: one run of the daemon: every file it writes names it (with its part, from 0), so
        #: a reader tells a rotation from a restart whatever the file names
        self.session = f"{time.time_ns():x}-{os.getpid()}-{secrets.token_hex(4)}"
        self.writer: Any = None
        self.fh: RecordFile | None = None
        self.path: Path | None = None  # the file being written (or the last one)
        self.retention = Retention.from_header(header)
        self.failure: str | None = None  # why the recording stopped, until it resumes
        self.lost = 0  # records not written while stopped
        self.retry_at = 0.0
        self._checked_size = self._flushed_size = self._start_size = 0
        self.flush_bytes = 0  # what a flush writes (a decaying maximum)
        self._limit_said: int | None = None  # the file-size limit an error has named
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}
        # the sample clock (time_mode "sample"): t₀ + k·T, k per corner from the E2E counters
        self.sample_clock = header.get("time_mode", "wall") == "sample"
        self.period_ns = 1e9 / float(header.get("sample_rate_hz", 1000.0))
        self.t0_ns: int | None = None
        self.k: dict[int, int] = {}
        self.last_counter: dict[int, int] = {}
        self.next_ns = 0
        # per file (channel IDs are the file's): (kind, ID, flags, length) → the raw
        # channel, the JSON prefix, and (decoded channel, codec, template) or None
        self._frames: dict[
            tuple[int, int, int, int], tuple[int, bytes, tuple[Any, ...] | None]
        ] = {}
        self._estimates: dict[int, tuple[int, str | None]] = {}  # corner → channel, template
        self._doubles: dict[int, struct.Struct] = {}

    def log_time(self, wall_s: float, corner: int | None = None, counter: int | None = None) -> int:
        """The frame's log time in ns: its wall time, or on the sample clock the time of its
        sample (a sample's frames other than the accelerometer's take the next sample's)."""
        wall_ns = int(wall_s * 1e9)
        if not self.sample_clock:
            return wall_ns
        if self.t0_ns is None:
            self.t0_ns = self.next_ns = wall_ns
        if corner is None or counter is None:
            return self.next_ns
        last = self.last_counter.get(corner)
        k = 0 if last is None else self.k[corner] + ((counter - last) % 15 or 1)
        self.k[corner], self.last_counter[corner] = k, counter
        t = self.t0_ns + round(k * self.period_ns)
        self.next_ns = max(self.next_ns, t + round(self.period_ns))
        return t

    def open(self) -> None:
        """Start a new file, old recordings deleted first when a retention limit says so;
        an OSError when it cannot be written (ENOSPC below ``min_free_mb``)."""
        self.path = None
        size = self.rotate_bytes() or 0  # room for the new file (and a flush past it)
        prune(
            self.directory,
            self.h["prefix"],
            self.retention,
            opening=True,
            margin_bytes=(
                size * 5 // 4 + 2 * self.flush_bytes if self.retention.keep_bytes is not None else 0
            ),
        )
        why = low_on_space(self.directory, self.retention)
        if why is not None:
            raise OSError(errno.ENOSPC, why)  # below record.min_free_mb
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
        n = len(self.files)
        while True:  # never over an earlier file (a restart within a second)
            path = self.directory / f"{self.h['prefix']}-{stamp}-{n:03d}.mcap"
            try:
                fd = os.open(path, flags, 0o666)
                break
            except FileExistsError:
                n += 1
        self.path = path
        with contextlib.suppress(OSError):  # retention never deletes a file held so
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        self.fh = RecordFile(fd, path)
        try:
            self._start_file()
        except OSError:  # nothing of it on disk: no file left behind
            self.abandon()
            path.unlink(missing_ok=True)
            raise
        self.files.append(path)
        self.opened_at = time.monotonic()
        self._checked_size = self._flushed_size = self._start_size = self.fh.offset
        with contextlib.suppress(OSError):  # the loop has gone: the pipe ends soon
            print(path, flush=True)

    def _start_file(self) -> None:
        # the Writer takes any object with write() and tell(); its annotation names types
        self.writer = Writer(
            self.fh,  # type: ignore[arg-type]
            compression=CompressionType.ZSTD,
            chunk_size=512 * 1024,
        )
        self.writer.start(profile="", library=f"damper-gateway {__version__}")
        self.channels.clear()
        self.schemas.clear()
        self._frames.clear()
        self._estimates.clear()
        now = time.time_ns()
        for name, (media_type, data) in self.attachments.items():
            self.writer.add_attachment(
                create_time=now, log_time=now, name=name, media_type=media_type, data=data
            )
        self.writer.add_metadata(
            "damper-gateway",
            {**self.h["metadata"], "session": self.session, "part": str(len(self.files))},
        )
        self.writer.flush()  # header and attachments on disk from the start

    def close(self) -> None:
        """Finish the file: summary, index, footer."""
        if self.writer is not None and self.fh is not None:
            writer, fh = self.writer, self.fh
            self.writer = self.fh = None
            try:
                fh.finish(writer)
            finally:
                fh.close()

    def abandon(self) -> None:
        """Leave the file as its last flush wrote it (a valid MCAP file without summary)."""
        if self.fh is not None:
            self.fh.close()
        self.writer = self.fh = None

    def _channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            sid = self.schemas.get(schema_name)
            if sid is None:
                sid = self.writer.register_schema(
                    schema_name, "jsonschema", json.dumps(schema).encode()
                )
                self.schemas[schema_name] = sid
            cid = self.writer.register_channel(topic, "json", sid)
            self.channels[topic] = cid
        return cid

    def write(
        self,
        topic: str,
        schema_name: str,
        schema: dict[str, Any],
        payload: dict[str, Any],
        t_ns: int,
        wall_ns: int | None = None,
    ) -> None:
        self.writer.add_message(
            self._channel(topic, schema_name, schema),
            log_time=t_ns,
            publish_time=t_ns if wall_ns is None else wall_ns,
            data=_json(payload),
        )

    def record(self, kind: int, payload: bytes) -> None:
        if self.writer is None:  # stopped (disk full): lost, counted
            self.lost += 1
            return
        if kind == STEP:
            head, rx, tx, rest = pipe.unpack_step(payload)
            t_rx, id_rx, f_rx, n_rx, t_tx, id_tx, f_tx, _ = head[:8]
            corner, status, samples, latency, force = head[8:]
            t_ns = self.log_time(t_rx, corner, rx[1] & 0x0F if n_rx > 1 else 0)
            self.frame(RX, t_rx, id_rx, f_rx, rx, t_ns)
            self.frame(TX, t_tx, id_tx, f_tx, tx, t_ns)
            self.estimate(t_rx, corner, status, samples, latency, force, rest, t_ns)
        elif kind in (RX, TX):
            ts, ident, flags, data = pipe.unpack_frame(payload)
            self.frame(kind, ts, ident, flags, data, self.log_time(ts))
        elif kind == ESTIMATE:
            (ts, corner, status, samples, latency, force), rest = pipe.unpack_estimate(payload)
            self.estimate(ts, corner, status, samples, latency, force, rest, self.log_time(ts))
        elif kind == COUNTERS:
            ts, counters = pipe.unpack_counters(payload)
            self.write(
                "/gateway/counters",
                "damper_gateway/Counters",
                {"type": "object"},
                counters,
                self.log_time(ts),
                int(ts * 1e9),
            )

    def frame(self, kind: int, ts: float, ident: int, flags: int, data: bytes, t_ns: int) -> None:
        """The raw frame on ``/can/<channel>/rx|tx``, and its DBC message's physical values
        on ``/can/<channel>/decoded/<MESSAGE>`` (a frame of the DBC's length)."""
        key = (kind, ident, flags, len(data))
        out = self._frames.get(key)
        if out is None:
            out = self._frames[key] = self._frame_channels(kind, ident, flags, data)
        cid, prefix, decoded = out
        wall_ns = int(ts * 1e9)
        add = self.writer.add_message
        add(cid, t_ns, prefix + base64.b64encode(data) + b'"}', wall_ns)
        if decoded is not None:
            did, codec, template = decoded
            values = codec.decode(data)
            numbers = tuple(values.values())
            add(
                did,
                t_ns,
                (template % numbers).encode() if _isfinite(sum(numbers)) else _json(values),
                wall_ns,
            )

    def _frame_channels(
        self, kind: int, ident: int, flags: int, data: bytes
    ) -> tuple[int, bytes, tuple[Any, ...] | None]:
        cid = self._channel(
            f"/can/{self.channel}/{'rx' if kind == RX else 'tx'}", "can_msgs/Frame", FRAME_SCHEMA
        )
        codec = self.codec.by_id.get(ident)
        decoded = None
        if codec is not None and not flags & pipe.F_EXT and len(data) == codec.length:
            names = tuple(codec.decode(data))
            did = self._channel(
                f"/can/{self.channel}/decoded/{codec.name}",
                codec.name,
                {"type": "object", "properties": {k: {"type": "number"} for k in names}},
            )
            decoded = (did, codec, numbers_template(names))
        return cid, frame_prefix(ident, flags, len(data)), decoded

    def estimate(
        self,
        ts: float,
        corner: int,
        status: int,
        samples: int,
        latency: float,
        force: float,
        rest_bytes: bytes,
        t_ns: int,
    ) -> None:
        """The sample's estimate on ``/observer/<corner>``: the innovation and the states
        are the float64s after the head."""
        n = len(rest_bytes) // 8
        doubles = self._doubles.get(n)
        if doubles is None:
            doubles = self._doubles[n] = struct.Struct(f"<{n}d")
        rest = doubles.unpack_from(rest_bytes)
        out = self._estimates.get(corner)
        if out is None:
            out = self._estimates[corner] = self._estimate_channel(corner)
        cid, template = out
        if (
            template is not None
            and n == 2 + len(self.state_names)
            and _isfinite(force + latency + sum(rest))
        ):
            data = (
                template
                % (force, STATUS_NAMES[status], status, *rest[2:], *rest[:2], latency, samples)
            ).encode()
        else:
            name = self.corners[corner]
            data = _json(
                {
                    "corner": name,
                    "force_n": force,
                    "status": STATUS_NAMES[status],
                    "status_code": status,
                    "states": dict(zip(self.state_names, rest[2:], strict=False)),
                    "innovation_mps2": list(rest[:2]),
                    "latency_us": latency,
                    "samples": samples,
                }
            )
        self.writer.add_message(cid, t_ns, data, int(ts * 1e9))

    def _estimate_channel(self, corner: int) -> tuple[int, str | None]:
        name = self.corners[corner]
        cid = self._channel(
            f"/observer/{name}", "damper_gateway/Estimate", observer_schema(self.state_names)
        )
        unique = len(set(self.state_names)) == len(self.state_names)
        return cid, estimate_template(name, tuple(self.state_names)) if unique else None

    def rotate_bytes(self) -> int | None:
        """The size a file rotates at: ``rotate_bytes``; with ``keep_bytes``, a quarter of it
        at most (so that retention can hold the cap); below a file-size limit
        (``RLIMIT_FSIZE``: 80 % of it), so that the limit ends a file, not the recording."""
        limits = [self.h.get("rotate_bytes") or 0]
        if self.retention.keep_bytes is not None:
            limits.append(max(self.retention.keep_bytes // 4, 1))
        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if soft != resource.RLIM_INFINITY:
            limits.append(max(soft * 4 // 5, 1))
        return min((n for n in limits if n), default=None)

    def due_rotation(self) -> bool:
        """Past ``rotate_s`` or :meth:`rotate_bytes`, or the next flush (twice the largest
        so far) might not fit under the file-size limit."""
        if self.h.get("rotate_s") and time.monotonic() - self.opened_at >= self.h["rotate_s"]:
            return True
        if self.fh is None:
            return False
        size, limit = self.fh.tell(), self.rotate_bytes()
        if size <= self._start_size:  # nothing written since its header: never an empty file
            return False
        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if soft != resource.RLIM_INFINITY and size + 2 * self.flush_bytes >= soft:
            return True  # the next flush might not fit under the file-size limit
        return limit is not None and size >= limit

    # the writer process's periodic work (main calls start once, then tick after each read)
    def start(self) -> None:
        """The first file; the flush and retention clocks."""
        now = time.monotonic()
        self.next_flush = now + float(self.h["flush_interval_s"])
        self.next_check = now + RETENTION_S
        self._open_or_wait(now)

    def tick(self, eof: bool) -> None:
        """Flush, rotate and hold the retention limits when due; stopped, a new file tried
        every :data:`RETRY_S`."""
        now = time.monotonic()
        if self.writer is None:
            if now >= self.retry_at and not eof:
                self._open_or_wait(now)
            return
        if now < self.next_flush and not eof:
            return
        self.next_flush = now + float(self.h["flush_interval_s"])
        try:
            self.writer.flush()
            if self.fh is not None:  # what a flush writes (a decaying maximum)
                grown = self.fh.offset - self._flushed_size
                self.flush_bytes = max(grown, self.flush_bytes * 15 // 16)
                self._flushed_size = self.fh.offset
            if eof:
                return
            if self.due_rotation():
                self.close()
                self.open()
            elif self.retention.active and now >= self.next_check:
                self._retain(now)
        except OSError as err:
            self._stopped(err, now)

    def end(self) -> int:
        """Finish the file at the pipe's end; the exit status (1: the recording had stopped)."""
        try:
            self.close()
        except OSError as err:
            self._stopped(err, time.monotonic())
        return 0 if self.failure is None else 1

    def _retain(self, now: float) -> None:
        """Delete old recordings to keep the limits with room for the next check's growth;
        ENOSPC (the file finished) when ``min_free_mb`` cannot be held."""
        assert self.fh is not None
        size = self.fh.offset
        grown = size - self._checked_size
        self._checked_size, self.next_check = size, now + RETENTION_S
        prune(
            self.directory,
            self.h["prefix"],
            self.retention,
            current=self.fh.path,
            margin_bytes=2 * max(grown, 0),
        )
        why = low_on_space(self.directory, self.retention)
        if why is not None:
            self.close()
            raise OSError(errno.ENOSPC, why)  # below record.min_free_mb

    def _open_or_wait(self, now: float) -> None:
        try:
            self.open()
        except OSError as err:
            self._stopped(err, now)
            return
        if self.failure is not None:
            log.info(
                "recording resumed: %s (%d records of the loop lost while stopped)",
                self.path,
                self.lost,
            )
            self.failure, self.lost = None, 0

    def _stopped(self, err: OSError, now: float) -> None:
        """One ERROR line per failure (attempts that fail again: DEBUG; the same file-size
        limit ending another file: a WARNING); a new file is tried at once after a
        file-size limit, else in :data:`RETRY_S`."""
        self.abandon()
        why = err.strerror or str(err)
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0] if err.errno == errno.EFBIG else None
        if limit is not None:
            why += " (the file-size limit" + (
                ")" if limit == resource.RLIM_INFINITY else f", {limit} bytes)"
            )
        again = self.failure is not None
        self.retry_at = now + (RETRY_S if again or limit is None else 0.0)
        if again:
            log.debug("recording: still stopped: %s: %s", self.path, why)
            return
        self.failure = why
        level = logging.ERROR
        if limit is not None:
            level = logging.WARNING if limit == self._limit_said else logging.ERROR
            self._limit_said = limit
        log.log(
            level,
            "recording stopped: %s: %s; estimation goes on, a new file is tried %s",
            self.path or self.directory,
            why,
            f"every {RETRY_S:g} s" if self.retry_at > now else "at once",
        )


#: The writer sleeps between reads instead of waiting on the pipe: a waiting reader would be
#: woken by every write, and the scheduler may run it on the loop's own core.
POLL_S = 0.05


def main() -> int:
    """Read records from stdin until EOF, then finish the file."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    fd = sys.stdin.fileno()
    buf = bytearray()
    sink = None
    eof = False
    try:
        while not eof:
            eof = _read_available(fd, buf, block=sink is None)
            records, pos = pipe.split_records(buf)
            for kind, payload in records:
                if sink is None:
                    sink = McapSink(pipe.unpack_header(payload))
                    sink.start()
                else:
                    sink.record(kind, payload)
            del buf[:pos]
            if sink is None:
                continue
            sink.tick(eof)
            if not eof:
                time.sleep(POLL_S)
    except Exception as err:  # a bad record: finish what is written, say why
        log.error("recording stopped: %s: %s", type(err).__name__, err)
        _finish_quietly(sink)
        return 1
    return sink.end() if sink is not None else 0


def _finish_quietly(sink: McapSink | None) -> None:
    """Try to give the file its summary after a failure (it may fail again: disk full)."""
    if sink is None or sink.writer is None:
        return
    with contextlib.suppress(Exception):
        sink.close()


def _read_available(fd: int, buf: bytearray, *, block: bool) -> bool:
    """Append what the pipe holds to ``buf``; True at end of file."""
    os.set_blocking(fd, block)
    while True:
        try:
            chunk = os.read(fd, 1 << 20)
        except BlockingIOError:
            return False
        if not chunk:
            return True
        buf += chunk
        if block:
            return False
        os.set_blocking(fd, False)


if __name__ == "__main__":
    sys.exit(main())
