"""Export of the recorded frames in any format python-can writes, streaming.

The format follows the output's name (``.log`` can-utils candump, ``.asc``, ``.blf``,
``.csv``, ``.trc``, ``.db``, ``.mf4``, ``.txt``; ``.gz`` after a text format compresses it)
and is decided before anything is read; ``-`` is standard output for the text formats.
The file is written through a temporary file created exclusively in the target directory
(never through a link planted there), with the mode the umask gives, and renamed over the
target at the end: an error leaves the target as it was.
"""

from __future__ import annotations

import gzip
import io
import os
import secrets
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from gateway.errors import DamperGatewayError
from gateway.recording.reader import Frame, Recording, RecordingSource

STDOUT = "-"
#: formats python-can cannot write into a stream that is compressed or not seekable
_SEEKING = {".blf", ".db", ".mf4"}
#: formats that cannot hold a CAN FD frame: python-can's TRC writer leaves them out, its CSV
#: and SQLite layouts have no FD column (a 20-byte frame would read back as classic CAN)
CLASSIC_ONLY = {".csv", ".trc", ".db"}


class ExportError(DamperGatewayError, ValueError):
    """The export's output is not possible (format, target)."""


def output_formats() -> list[str]:
    from can.io.logger import MESSAGE_WRITERS

    return sorted(MESSAGE_WRITERS)


@dataclass(frozen=True)
class OutputFormat:
    suffix: str  #: ".log", ".blf", …
    gzip: bool = False

    @property
    def writer(self) -> type:
        from can.io.logger import MESSAGE_WRITERS

        return MESSAGE_WRITERS[self.suffix]

    @property
    def binary(self) -> bool:
        from can.io.generic import BinaryIOMessageWriter

        return issubclass(self.writer, BinaryIOMessageWriter)


def output_format(output: str | Path, fmt: str | None = None) -> OutputFormat:
    """The format of ``output`` from its name (or ``fmt``, e.g. ``"log"`` for ``-``), checked
    before any work: an unknown one is an error listing the formats."""
    known = output_formats()
    listing = ", ".join(known) + " (text formats also as .gz; - for standard output)"
    if fmt:
        suffix, gz = "." + fmt.lower().lstrip("."), False
        if suffix.endswith(".gz"):
            suffix, gz = suffix[:-3], True
    elif str(output) == STDOUT:
        suffix, gz = ".log", False
    else:
        suffixes = [s.lower() for s in Path(output).suffixes]
        gz = bool(suffixes) and suffixes[-1] == ".gz"
        if gz:
            suffixes = suffixes[:-1]
        suffix = suffixes[-1] if suffixes else ""
    if suffix not in known:
        raise ExportError(
            f"{output}: unknown export format {suffix or '(none)'!r} (expected {listing})"
        )
    f = OutputFormat(suffix, gz)
    if suffix in _SEEKING and (gz or str(output) == STDOUT):
        raise ExportError(
            f"{output}: {suffix} cannot be "
            f"{'compressed' if gz else 'written to standard output'} "
            "(python-can rewrites its header at the end): give a file name"
        )
    if suffix == ".mf4":
        import importlib.util

        if importlib.util.find_spec("asammdf") is None:
            raise ExportError(f"{output}: .mf4 needs the asammdf package (pip install asammdf)")
    return f


def exclusive_temporary(path: Path) -> tuple[int, Path]:
    """A new file next to ``path``, created with ``O_EXCL | O_NOFOLLOW`` (never an existing
    file or a link) and mode ``0o666`` less the umask."""
    directory = path.parent
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = directory / f".{path.name}.{secrets.token_hex(8)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{directory}: no free temporary name")


def check_not_input(output: str | Path, inputs: Iterable[str | Path]) -> None:
    """Refuse an output that is one of the inputs (the same file, whatever the spelling)."""
    if str(output) == STDOUT:
        return
    try:
        out = os.stat(output)
    except OSError:
        return
    for p in inputs:
        try:
            st = os.stat(p)
        except OSError:
            continue
        if (st.st_dev, st.st_ino) == (out.st_dev, out.st_ino):
            raise ExportError(f"{output}: is the input {p}; give another output")


def _messages(
    frames: Iterable[Frame], channel: str, fmt: OutputFormat, output: str | Path
) -> Iterable[can.Message]:
    classic = fmt.suffix in CLASSIC_ONLY
    for n, f in enumerate(frames):
        if classic and f.is_fd:
            raise ExportError(
                f"{output}: frame {n} (0x{f.id:X}, {len(f.data)} bytes) is CAN FD, which "
                f"{fmt.suffix} cannot hold (python-can's writer would drop it or write it as "
                "classic CAN): export to .log, .asc, .blf or .mf4"
            )
        yield can.Message(
            timestamp=f.t,
            arbitration_id=f.id,
            data=f.data,
            is_extended_id=f.is_extended,
            is_rx=f.direction == "rx",
            is_fd=f.is_fd,
            bitrate_switch=f.brs,
            channel=channel,
        )


def _write(fmt: OutputFormat, target: Any, messages: Iterable[can.Message]) -> int:
    n = 0
    writer = fmt.writer(file=target)
    try:
        for msg in messages:
            writer.on_message_received(msg)
            n += 1
    finally:
        writer.stop()
    return n


def _write_sqlite(path: Path, messages: Iterable[can.Message], batch: int = 10_000) -> int:
    """python-can's SQLite layout (:class:`can.SqliteReader` reads it), written in batches
    (its own writer queues every message in memory and may drop the last ones on stop)."""
    import itertools
    import sqlite3

    conn = sqlite3.connect(path)
    n = 0
    try:
        conn.execute(
            "CREATE TABLE IF NOT EXISTS messages (ts REAL, arbitration_id INTEGER, "
            "extended INTEGER, remote INTEGER, error INTEGER, dlc INTEGER, data BLOB)"
        )
        rows = (
            (
                m.timestamp,
                m.arbitration_id,
                m.is_extended_id,
                m.is_remote_frame,
                m.is_error_frame,
                m.dlc,
                bytes(m.data),
            )
            for m in messages
        )
        while chunk := list(itertools.islice(rows, batch)):
            with conn:
                conn.executemany("INSERT INTO messages VALUES (?, ?, ?, ?, ?, ?, ?)", chunk)
            n += len(chunk)
    except sqlite3.Error as err:
        raise ExportError(f"{path}: cannot write: {err}") from None
    finally:
        conn.close()
    return n


def export_frames(
    frames: Iterable[Frame],
    output: str | Path,
    *,
    channel: str = "can0",
    fmt: OutputFormat | None = None,
) -> int:
    """Write ``frames`` (streamed) to ``output`` (a path, or ``-``); returns their number."""
    fmt = fmt or output_format(output)
    messages = _messages(frames, channel, fmt, output)
    if str(output) == STDOUT:
        sys.stdout.flush()
        with open(os.dup(sys.stdout.fileno()), "w", encoding="utf-8", newline="") as stream:
            return _write(fmt, stream, messages)
    path = Path(output)
    if path.is_dir():
        raise ExportError(f"{path}: is a directory")
    if path.exists() and not path.is_symlink() and not path.is_file():
        raise ExportError(f"{path}: not a regular file (- writes to standard output)")
    try:
        fd, tmp = exclusive_temporary(path)
    except OSError as err:
        raise ExportError(f"{path}: cannot write: {err.strerror or err}") from None
    try:
        try:
            if fmt.suffix == ".db":  # sqlite opens the (empty) file itself
                os.close(fd)
                n = _write_sqlite(tmp, messages)
            else:
                fio = io.FileIO(fd, "wb")
                fio.name = str(tmp)  # some writers ask the file its name
                with io.BufferedWriter(fio) as base:
                    raw: Any = base
                    if fmt.gzip:
                        raw = gzip.GzipFile(filename=path.name[:-3], mode="wb", fileobj=base)
                    target: Any = (
                        raw if fmt.binary else io.TextIOWrapper(raw, encoding="utf-8", newline="")
                    )
                    n = _write(fmt, target, messages)
                    if not raw.closed:
                        raw.close()
                    if not base.closed:
                        base.flush()
                        os.fsync(base.fileno())
            os.replace(tmp, path)
        except OSError as err:
            raise ExportError(f"{path}: cannot write: {err.strerror or err}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return n


def export(
    rec: RecordingSource | Recording,
    path: str | Path,
    *,
    channel: str | None = None,
    fmt: OutputFormat | None = None,
) -> int:
    """Write every recorded frame, received and sent, in file order."""
    frames = (e for e in rec.events() if type(e) is Frame)
    return export_frames(frames, path, channel=channel or rec.channel, fmt=fmt)
