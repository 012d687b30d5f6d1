"""Reading recordings back, as a stream: finished, unfinished (killed writer) and rotated
MCAP files, and every trace format python-can reads (candump ``.log``, ``.blf``, ``.asc``,
``.csv``, ``.trc``, ``.db``, ``.mf4``; ``.gz`` compressed where python-can allows).

:class:`RecordingSource` reads the first file's attachments and metadata at once (the writer
puts them before any message), then :meth:`RecordingSource.events` yields frames, estimates
and counters in file order, one at a time: memory does not grow with the recording's length.
MCAP records are read in file order with mcap's stream reader, so a file without its summary
(the writer was killed) reads up to its last whole record; where it ends inside a record is
reported with the offset. A file that is not MCAP, or whose content is corrupt, is a
:class:`RecordingError` naming the file and the offset.
"""

from __future__ import annotations

import base64
import contextlib
import json
import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import can
import numpy as np
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from gateway.bus.codec import NetworkCodec
from gateway.errors import DamperGatewayError, ObserverFileError, RecordingError
from gateway.observer import ObserverFile
from gateway.util.progress import progress
from gateway.util.sniff import samples_not_trace
from gateway.util.tables import dataframe

#: larger records are refused as corrupt (the writer's chunks are 512 KiB)
RECORD_SIZE_LIMIT = 64 * 2**20


def cut_short(header: Header | None, footer: Footer) -> bool:
    """True for the provisional end the writer keeps after its last flush (a footer without
    summary in a file of this gateway: it always finishes its files with one): the file was
    cut there (kill -9, power loss, a full disk)."""
    library = header.library if header is not None else ""
    return footer.summary_start == 0 and library.startswith("damper-gateway")


DEFAULT_MESSAGES = {
    "accel": "ACCEL_{corner}",
    "duty": "DUTY_{corner}",
    "force": "FORCE_{corner}",
    "truth": "TRUTH_{corner}",
}
DEFAULT_DBC = "damper_bench.dbc"


@dataclass(slots=True)
class Frame:
    t: float  #: seconds (log_time: the bus time, or the sample clock)
    direction: str  #: "rx" or "tx"
    id: int
    data: bytes
    is_extended: bool = False
    is_fd: bool = False
    wall_t: float | None = None  #: the bus timestamp (``t`` too, unless on the sample clock)
    brs: bool = False  #: CAN FD bit-rate switch
    #: received without a usable receive timestamp (the loop judged it by its counter
    #: alone): ``t`` and ``wall_t`` are the wall time at receipt
    untimed: bool = False

    @property
    def rx_timestamp(self) -> float | None:
        """The receive timestamp the loop saw (None: none usable), whatever the log time."""
        if self.untimed:
            return None
        return self.t if self.wall_t is None else self.wall_t


@dataclass(slots=True)
class Estimate:
    t: float
    corner: str
    record: dict[str, Any]  #: force_n, status, states, innovation_mps2, latency_us, samples


@dataclass(slots=True)
class Counters:
    t: float
    record: dict[str, Any]


@dataclass(slots=True)
class Restart:
    """The file that follows is another run of the gateway (its metadata names another
    session than the file before): the observers, counters, E2E counters and the sample
    clock start again there. A rotation continues the same session."""

    path: Path
    session: str
    #: the session's own attachments (observer.json, config.json, the DBC) and metadata
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def info(self) -> dict[str, str]:
        return self.metadata.get("damper-gateway", {})

    def observer(self) -> ObserverFile:
        """The observer file this session's run attached (the shipped one if none)."""
        return _observer_of(self.attachments, self.path)

    def codec(self) -> NetworkCodec:
        """The DBC this session's run attached (the shipped one if none)."""
        return _codec_of(self.attachments, self.info.get("dbc", DEFAULT_DBC), self.path)


def _observer_of(attachments: dict[str, bytes], path: Path) -> ObserverFile:
    """The attached ``observer.json`` (a bad one: a clean error naming the file), or the
    shipped observer file."""
    data = attachments.get("observer.json")
    if data is None:
        return ObserverFile.load()
    source = f"{path} (attachment observer.json)"
    try:
        return ObserverFile.from_dict(json.loads(data), source=source)
    except DamperGatewayError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, RecursionError) as err:
        raise ObserverFileError(f"{source}: {type(err).__name__}: {err}") from None


def _codec_of(attachments: dict[str, bytes], dbc_name: str, path: Path) -> NetworkCodec:
    """The attached DBC, or the shipped one."""
    data = attachments.get(dbc_name)
    if data is None:
        return NetworkCodec()
    return NetworkCodec(
        f"{path} (attachment {dbc_name})", text=data.decode("utf-8", errors="replace")
    )


Event = Frame | Estimate | Counters | Restart


def input_formats() -> list[str]:
    """The file name endings read: ``.mcap`` and python-can's readers."""
    from can.io.player import MESSAGE_READERS

    return [".mcap", *sorted(MESSAGE_READERS)]


def input_format(path: Path) -> str:
    """The format of ``path`` from its name (``.gz`` looks at the ending before it)."""
    suffixes = [s.lower() for s in path.suffixes]
    suffix = suffixes[-1] if suffixes else ""
    if suffix == ".gz" and len(suffixes) >= 2:
        suffix = suffixes[-2]
        if suffix == ".mcap":
            suffix = ""
    if suffix not in input_formats():
        raise RecordingError(
            f"{path}: unknown recording format {path.suffix or '(none)'!r} "
            f"(expected {', '.join(input_formats())})"
        )
    return suffix


def _check_can_csv(path: Path) -> None:
    """A ``.csv`` file is python-can's CSV trace (its header), else a :class:`RecordingError`
    saying which command reads it (a CSV of samples: ``estimate``)."""
    import gzip

    try:
        with (gzip.open if path.suffix.lower() == ".gz" else open)(path, "rb") as fh:
            head = fh.read(4096).split(b"\n", 1)[0]
    except (OSError, EOFError) as err:  # gzip's BadGzipFile is an OSError
        raise RecordingError(
            f"{path}: cannot read: {getattr(err, 'strerror', None) or err}"
        ) from None
    message = samples_not_trace(str(path), head.decode("utf-8", "replace").lstrip("\ufeff"))
    if message is not None:
        raise RecordingError(message)


def error_name(err: BaseException) -> str:
    """The exception's name, with its module where the bare name says little
    (``struct.error``, ``zstandard.ZstdError``)."""
    cls = type(err)
    mod = cls.__module__
    return (
        cls.__name__ if mod in ("builtins",) or mod.startswith("mcap") else f"{mod}.{cls.__name__}"
    )


def not_mcap(path: Path, offset: int, size: int, err: BaseException) -> RecordingError:
    """The error for a file that fails before its first record: empty, cut inside its magic
    or header (a writer that had not flushed), or not MCAP at all."""
    if size == 0:
        why = "the file is empty"
    elif offset >= size:
        part = "magic" if size < 8 else "header"
        why = f"the file ends there, inside its {part}: cut short before any record"
    else:
        why = f"{error_name(err)}: {err}"
    return RecordingError(f"{path}: not an MCAP file (at offset {offset}: {why})")


class CountingReader:
    """A file wrapper that knows its offset even when a read fails half-way.

    mcap's ``StreamReader`` takes it as it is: ``read()`` is all it calls (its annotation
    names file types only; an ``io.RawIOBase`` would be wrapped in a read-ahead buffer)."""

    def __init__(self, fh: BinaryIO, bar: Any = None) -> None:
        self.fh = fh
        self.offset = 0
        self.bar = bar

    def read(self, n: int = -1) -> bytes:
        b = self.fh.read(n)
        self.offset += len(b)
        if self.bar is not None:
            self.bar.update(len(b))
        return b

    def readable(self) -> bool:
        return True


class _NoBar:
    """A progress bar that draws nothing (``RecordingSource(bar=False)``)."""

    def update(self, n: int = 1) -> None:
        pass


class RecordingSource:
    """One run's files (sorted by name: rotation order), read as a stream.

    Attachments and metadata are known on construction; :attr:`unfinished` fills while
    :meth:`events` runs. Frames keep the order the gateway handled them in (the order of
    the file), which pairs each force frame with the frames that led to it.
    """

    def __init__(
        self, paths: Iterable[str | Path], *, desc: str = "reading", bar: bool = True
    ) -> None:
        """``desc`` names the progress bar; ``bar=False`` draws none (a caller with a bar
        of its own, as ``fleet`` over many files)."""
        self.files = sorted(Path(p) for p in paths)
        if not self.files:
            raise RecordingError("no recording files given")
        for p in self.files:
            if p.is_dir():
                raise RecordingError(
                    f"{p}: is a directory; give its recording files "
                    "(damper-gateway fleet searches directories)"
                )
        self.formats = [input_format(p) for p in self.files]
        for p in self.files:
            if not p.is_file():
                why = "no such file" if not p.exists() else "not a regular file"
                raise RecordingError(f"{p}: cannot read: {why}")
        for p, fmt in zip(self.files, self.formats, strict=True):
            if fmt == ".csv":  # python-can's CSV trace, or a CSV of samples given here
                _check_can_csv(p)
        self.desc = desc
        self.bar = bar
        self.attachments: dict[str, bytes] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.unfinished: list[str] = []
        self.channel = "can0"
        self.current: Path = self.files[0]
        self.sessions = 0  #: runs of the gateway among the files read (1 + restarts)
        self._session: str | None = None
        # the attachments and metadata of the file being read (a restart's own)
        self._file_attachments: dict[str, bytes] = {}
        self._file_metadata: dict[str, dict[str, str]] = {}
        if self.formats[0] == ".mcap":
            self._read_header(self.files[0])

    # what the recording says about itself
    @property
    def info(self) -> dict[str, str]:
        return self.metadata.get("damper-gateway", {})

    @property
    def corners(self) -> tuple[str, ...] | None:
        c = self.info.get("corners")
        return (
            tuple(dict.fromkeys(x.strip() for x in c.split(",") if x.strip())) or None
            if c
            else None
        )

    @property
    def sample_rate_hz(self) -> float | None:
        try:
            rate = float(self.info["sample_rate_hz"])
        except (KeyError, ValueError):
            return None
        return rate if math.isfinite(rate) and rate > 0 else None

    @property
    def time_mode(self) -> str:
        return self.info.get("time", "wall")

    @property
    def messages(self) -> dict[str, str]:
        try:
            m = json.loads(self.info["messages"])
        except (KeyError, ValueError):
            return dict(DEFAULT_MESSAGES)
        if not isinstance(m, dict):
            raise RecordingError(
                f"{self.files[0]}: metadata damper-gateway.messages is not a table of message names"
            )
        out = {**DEFAULT_MESSAGES, **{str(k): str(v) for k, v in m.items()}}
        for k, v in out.items():
            try:
                v.format(corner="RL")
            except (KeyError, IndexError, ValueError):
                raise RecordingError(
                    f"{self.files[0]}: metadata damper-gateway.messages.{k} = "
                    f"{v!r}: expected a name with {{corner}} only"
                ) from None
        return out

    @property
    def dbc_name(self) -> str:
        return self.info.get("dbc", DEFAULT_DBC)

    def codec(self, dbc: str | Path | None = None) -> NetworkCodec:
        """The DBC given, or the one the recording carries, or the shipped one."""
        if dbc:
            return NetworkCodec(dbc)
        return _codec_of(self.attachments, self.dbc_name, self.files[0])

    def observer(self, path: str | Path | None = None) -> ObserverFile:
        """The observer file given, or the one the recording carries, or the shipped one;
        a bad attachment is a clean error naming the file and the attachment."""
        if path:
            return ObserverFile.load(path)
        return _observer_of(self.attachments, self.files[0])

    def _read_header(self, path: Path) -> None:
        """Attachments and metadata: the records before the first channel or message."""
        with self._open(path) as fh:
            counting = CountingReader(fh)
            try:
                for record in StreamReader(
                    counting,  # type: ignore[arg-type]  # read() is all mcap needs (see CountingReader)
                    record_size_limit=RECORD_SIZE_LIMIT,
                ).records:
                    if isinstance(record, (Channel, Message, Schema)):
                        break
                    self._keep(record)
            except Exception as err:  # mcap, struct and zstd errors alike
                if counting.offset <= 8:
                    size = os.fstat(fh.fileno()).st_size
                    raise not_mcap(path, counting.offset, size, err) from None

    def _keep(self, record: Any) -> None:
        if isinstance(record, Attachment):
            self.attachments.setdefault(record.name, record.data)
            self._file_attachments[record.name] = record.data
        elif isinstance(record, Metadata):
            self.metadata.setdefault(record.name, dict(record.metadata))
            self._file_metadata[record.name] = dict(record.metadata)
            if record.name == "damper-gateway":
                self.channel = self.info.get("channel", self.channel)

    @staticmethod
    def _open(path: Path) -> BinaryIO:
        try:
            return open(path, "rb")
        except OSError as err:
            raise RecordingError(f"{path}: cannot read: {err.strerror}") from None

    def events(self) -> Iterator[Event]:
        """Every frame, estimate and counters record, in file order."""
        self.unfinished.clear()
        self.sessions, self._session = 0, None
        total = sum(p.stat().st_size for p in self.files)
        with (
            progress(total=total, desc=self.desc, unit="B", unit_scale=True)
            if self.bar
            else contextlib.nullcontext(_NoBar())
        ) as bar:
            for path, fmt in zip(self.files, self.formats, strict=False):
                self.current = path
                if fmt == ".mcap":
                    yield from self._mcap_events(path, bar)
                else:
                    yield from self._trace_events(path)
                    bar.update(path.stat().st_size)

    def frames(self) -> Iterator[Frame]:
        for e in self.events():
            if type(e) is Frame:
                yield e

    def _new_session(self, path: Path, session: str | None) -> Restart | None:
        """Count the file's session; a :class:`Restart` when it is not the previous file's
        (a file without one, as written before sessions were recorded, continues)."""
        if session is None or session == self._session:
            self.sessions = max(self.sessions, 1)
            return None
        first = self._session is None
        self._session = session
        self.sessions += 1
        if first:
            return None
        return Restart(path, session, dict(self._file_attachments), dict(self._file_metadata))

    def _trace_events(self, path: Path) -> Iterator[Frame]:
        try:
            reader = can.LogReader(path)
        except Exception as err:  # each python-can reader raises its own errors
            raise RecordingError(
                f"{path}: cannot read as {input_format(path)}: {type(err).__name__}: {err}"
            ) from None
        n = 0
        try:
            with reader:
                for msg in reader:
                    n += 1
                    yield Frame(
                        msg.timestamp,
                        "rx" if msg.is_rx else "tx",
                        msg.arbitration_id,
                        bytes(msg.data),
                        msg.is_extended_id,
                        msg.is_fd,
                        brs=msg.bitrate_switch,
                    )
        except RecordingError:
            raise
        except Exception as err:  # each python-can reader raises its own errors
            raise RecordingError(
                f"{path}: unreadable after frame {n}: {type(err).__name__}: {err}"
            ) from None

    def _mcap_events(self, path: Path, bar: Any) -> Iterator[Event]:
        fh = self._open(path)
        self._file_attachments, self._file_metadata = {}, {}
        counting = CountingReader(fh, bar)
        channels: dict[int, tuple[int, str]] = {}
        last_good = 0
        size = path.stat().st_size
        rx_tx = {"rx", "tx"}
        header: Header | None = None
        try:
            try:
                reader = StreamReader(
                    counting,  # type: ignore[arg-type]  # read() is all mcap needs (see CountingReader)
                    record_size_limit=RECORD_SIZE_LIMIT,
                    validate_crcs=True,
                )
                for record in reader.records:
                    if isinstance(record, Message):
                        kind, name = channels.get(record.channel_id, (0, ""))
                        if kind:
                            event = _event(kind, name, record)
                            last_good = counting.offset
                            yield event
                            continue
                    elif isinstance(record, Channel):
                        channels[record.id] = _classify(record.topic, rx_tx)
                    elif isinstance(record, Header):
                        header = record
                    elif isinstance(record, Footer) and cut_short(header, record):
                        self.unfinished.append(
                            f"{path}: unfinished (the writer did not finish it): no summary "
                            f"or index, read to its last flush "
                            f"(damper-gateway recover {path.name} rewrites it finished)"
                        )
                    else:
                        self._keep(record)
                        if isinstance(record, Metadata) and record.name == "damper-gateway":
                            restart = self._new_session(path, record.metadata.get("session"))
                            if restart is not None:
                                last_good = counting.offset
                                yield restart
                                continue
                    last_good = counting.offset
            except GeneratorExit:
                raise
            except RecordingError:
                raise
            except Exception as err:  # mcap, struct, zstd and JSON errors alike
                if last_good == 0:
                    raise not_mcap(path, counting.offset, size, err) from None
                if counting.offset < size:  # it failed with data left: damaged, not cut short
                    raise RecordingError(
                        f"{path}: corrupt at offset {last_good}: {error_name(err)}: {err}"
                    ) from None
                self.unfinished.append(
                    f"{path}: unfinished (the writer did not finish it): data ends inside a "
                    f"record at offset {counting.offset}; read up to offset {last_good} "
                    f"(damper-gateway recover {path.name} rewrites it finished)"
                )
        finally:
            fh.close()


_RX, _TX, _OBS, _COUNT = 1, 2, 3, 4


def _classify(topic: str, rx_tx: set[str]) -> tuple[int, str]:
    if topic.startswith("/can/"):
        last = topic.rsplit("/", 1)[1]
        if last in rx_tx and topic.count("/") == 3:
            return (_RX if last == "rx" else _TX), last
        return 0, ""
    if topic.startswith("/observer/"):
        return _OBS, topic.rsplit("/", 1)[1]
    if topic == "/gateway/counters":
        return _COUNT, ""
    return 0, ""


def _event(kind: int, name: str, record: Message) -> Event:
    t = record.log_time / 1e9
    d = json.loads(record.data)
    if kind in (_RX, _TX):
        return Frame(
            t,
            name,
            int(d["id"]),
            base64.b64decode(d["data"]),
            bool(d.get("is_extended", False)),
            bool(d.get("is_fd", False)),
            record.publish_time / 1e9,
            bool(d.get("brs", False)),
            bool(d.get("untimed", False)),
        )
    if kind == _OBS:
        return Estimate(t, name, d)
    return Counters(t, d)


@dataclass
class Recording:
    """Everything read from one or more files of a run, in memory (short runs: the demo,
    tests); the commands stream through :class:`RecordingSource` instead."""

    files: list[Path] = field(default_factory=list)
    frames: list[Frame] = field(default_factory=list)  #: in the order handled
    estimates: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # corner → records
    estimate_times: dict[str, list[float]] = field(default_factory=dict)
    counters: list[dict[str, Any]] = field(default_factory=list)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    unfinished: list[str] = field(default_factory=list)  #: one note per unfinished file
    channel: str = "can0"
    source: RecordingSource | None = None
    #: every event in file order as read, restarts between runs included (empty for one
    #: built by hand: :meth:`events` then yields the frames, estimates and counters)
    order: list[Event] = field(default_factory=list)
    restarts: list[Restart] = field(default_factory=list)  #: runs after the first

    @property
    def duration_s(self) -> float:
        if not self.frames:
            return 0.0
        return self.frames[-1].t - self.frames[0].t

    def estimate_columns(self, corner: str) -> dict[str, np.ndarray]:
        """One corner's estimates, column by column: ``time_s`` (the log time), ``force_n``,
        ``status``, ``status_code``, ``latency_us``, ``samples``, the two innovations, then
        the observer's states by name. RecordingError naming the corners if it has none."""
        records = self.estimates.get(corner)
        if not records:
            have = ", ".join(sorted(self.estimates)) or "none"
            raise RecordingError(f"no estimates of corner {corner!r} recorded (corners: {have})")
        cols: dict[str, np.ndarray] = {"time_s": np.asarray(self.estimate_times[corner])}
        for key in ("force_n", "status", "status_code", "latency_us", "samples"):
            cols[key] = np.asarray([r.get(key) for r in records])
        innovation = np.asarray([r["innovation_mps2"] for r in records], dtype=float)
        cols["innovation_sprung_mps2"] = innovation[:, 0]
        cols["innovation_unsprung_mps2"] = innovation[:, 1]
        for name in records[0]["states"]:
            cols[name] = np.asarray([r["states"].get(name, math.nan) for r in records], float)
        return cols

    def to_dataframe(self, corner: str | None = None) -> Any:
        """The estimates as a :class:`pandas.DataFrame` (needs pandas), columns as
        :meth:`estimate_columns`: one corner's, or every corner's after one another with a
        ``corner`` column first."""
        if corner is not None:
            return dataframe(self.estimate_columns(corner))
        if not self.estimates:
            raise RecordingError(f"{', '.join(map(str, self.files))}: no estimates recorded")
        parts = [self.estimate_columns(c) for c in self.estimates]
        names = {c: len(self.estimates[c]) for c in self.estimates}
        cols: dict[str, np.ndarray] = {"corner": np.repeat(list(names), list(names.values()))}
        for key in parts[0]:
            cols[key] = np.concatenate(
                [
                    p.get(key, np.full(n, math.nan))
                    for p, n in zip(parts, names.values(), strict=True)
                ]
            )
        return dataframe(cols)

    def events(self) -> Iterator[Event]:
        """Every event in file order (the runs' restarts between them); for one built by
        hand, the frames, then the estimates and counters."""
        if self.order:
            yield from self.order
            return
        yield from self.frames
        for corner, records in self.estimates.items():
            for t, r in zip(self.estimate_times[corner], records, strict=False):
                yield Estimate(t, corner, r)
        for c in self.counters:
            yield Counters(0.0, c)


def read_recordings(paths: Iterable[str | Path], **_: Any) -> Recording:
    """Read the files of one run into one :class:`Recording` (in memory)."""
    src = RecordingSource(paths)
    rec = Recording(
        files=list(src.files),
        attachments=src.attachments,
        metadata=src.metadata,
        channel=src.channel,
        source=src,
    )
    for e in src.events():
        rec.order.append(e)
        if type(e) is Restart:
            rec.restarts.append(e)
        elif type(e) is Frame:
            rec.frames.append(e)
        elif type(e) is Estimate:
            rec.estimates.setdefault(e.corner, []).append(e.record)
            rec.estimate_times.setdefault(e.corner, []).append(e.t)
        elif type(e) is Counters:
            rec.counters.append(e.record)
    rec.unfinished = list(src.unfinished)
    rec.channel = src.channel
    return rec
