"""Reading recordings back: finished, unfinished (killed writer) and rotated files.

Records are read in file order with mcap's stream reader, so a file without its summary
(the writer was killed) reads up to its last whole record; where it ends inside a record
is reported with the offset. A file that is not MCAP, or whose content is corrupt, is a
:class:`RecordingError` naming the file and the offset.
"""

from __future__ import annotations

import base64
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from mcap.records import Attachment, Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from gateway.errors import DamperGatewayError

RECORD_SIZE_LIMIT = 256 * 2 ** 20


class RecordingError(DamperGatewayError, ValueError):
    """A recording cannot be read."""


@dataclass
class Frame:
    t: float                 #: seconds (log_time)
    direction: str           #: "rx" or "tx"
    id: int
    data: bytes
    is_extended: bool = False


@dataclass
class Recording:
    """Everything read from one or more files of a run, in time order."""

    files: list[Path] = field(default_factory=list)
    frames: list[Frame] = field(default_factory=list)          #: in the order handled
    estimates: dict[str, list[dict]] = field(default_factory=dict)     # corner → records
    estimate_times: dict[str, list[float]] = field(default_factory=dict)
    counters: list[dict] = field(default_factory=list)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    unfinished: list[str] = field(default_factory=list)   #: one note per unfinished file
    channel: str = "can0"

    @property
    def duration_s(self) -> float:
        if not self.frames:
            return 0.0
        return self.frames[-1].t - self.frames[0].t


class _Counting:
    """A file wrapper that knows its offset even when a read fails half-way."""

    def __init__(self, fh) -> None:
        self.fh = fh
        self.offset = 0

    def read(self, n: int = -1) -> bytes:
        b = self.fh.read(n)
        self.offset += len(b)
        return b

    def readable(self) -> bool:
        return True


def read_recordings(paths: list[str | Path], *,
                    progress: Callable[[int, int], None] | None = None) -> Recording:
    """Read the files of one run (sorted by name: rotation order) into one :class:`Recording`.

    Frames keep the order the gateway handled them in (the order of the file), which pairs
    each force frame with the frames that led to it, whatever the clocks said.
    """
    rec = Recording()
    files = sorted(Path(p) for p in paths)
    if not files:
        raise RecordingError("no recording files given")
    total = sum(p.stat().st_size for p in files if p.exists())
    done = 0
    for path in files:
        _read_one(path, rec, lambda off: progress(done + off, total) if progress else None)
        done += path.stat().st_size
        rec.files.append(path)
    return rec


def _read_one(path: Path, rec: Recording, progress: Callable[[int], None]) -> None:
    try:
        fh = open(path, "rb")
    except OSError as err:
        raise RecordingError(f"{path}: cannot read: {err.strerror}") from None
    counting = _Counting(fh)
    channels: dict[int, str] = {}
    complete = False
    last_good = 0
    size = path.stat().st_size
    try:
        reader = StreamReader(counting, record_size_limit=RECORD_SIZE_LIMIT, validate_crcs=True)
        for n, record in enumerate(reader.records):
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                _message(rec, channels.get(record.channel_id, ""), record)
            elif isinstance(record, Attachment):
                rec.attachments[record.name] = record.data
            elif isinstance(record, Metadata):
                rec.metadata[record.name] = dict(record.metadata)
                rec.channel = record.metadata.get("channel", rec.channel)
            last_good = counting.offset
            if n % 5000 == 0:
                progress(counting.offset)
        complete = True
    except Exception as err:   # mcap, struct, zstd and JSON errors alike
        if last_good == 0:
            raise RecordingError(f"{path}: not an MCAP file (at offset {counting.offset}: "
                                 f"{type(err).__name__}: {err})") from None
        if counting.offset < size:     # it failed with data left: damaged, not cut short
            raise RecordingError(f"{path}: corrupt at offset {last_good}: "
                                 f"{type(err).__name__}: {err}") from None
    finally:
        fh.close()
    if not complete:
        rec.unfinished.append(f"{path}: unfinished (the writer did not finish it): data ends "
                              f"inside a record at offset {counting.offset}; read up to offset "
                              f"{last_good}")


def _message(rec: Recording, topic: str, record: Message) -> None:
    t = record.log_time / 1e9
    if topic.startswith("/can/") and topic.endswith(("/rx", "/tx")):
        d = json.loads(record.data)
        rec.frames.append(Frame(t, topic.rsplit("/", 1)[1], int(d["id"]),
                                base64.b64decode(d["data"]), bool(d.get("is_extended", False))))
    elif topic.startswith("/observer/"):
        corner = topic.rsplit("/", 1)[1]
        rec.estimates.setdefault(corner, []).append(json.loads(record.data))
        rec.estimate_times.setdefault(corner, []).append(t)
    elif topic == "/gateway/counters":
        rec.counters.append(json.loads(record.data))


def print_progress(done: int, total: int) -> None:
    """Progress on stderr, for long files."""
    if total > 2 * 2 ** 20:
        print(f"\rreading {done / 2 ** 20:.1f} / {total / 2 ** 20:.1f} MiB", end="",
              file=sys.stderr, flush=True)



