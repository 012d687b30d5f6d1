"""Recovery of an unfinished recording (the writer killed, the power lost).

The file is read in order with mcap's stream reader, chunk by chunk (each whole chunk's CRC
checked); where the data ends inside a chunk, the part of the chunk on disk is decompressed
as far as it goes (zstd streams block by block) and every whole record in it is kept. The
records are written to a new, finished file (summary, chunk and message indexes, statistics)
that mcap's ``make_reader`` opens with its index; schemas, channels, messages (log and
publish times, sequence), attachments and metadata are kept as they were.
"""

from __future__ import annotations

import io
import os
import stat
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from gateway._version import __version__
from gateway.errors import RecordingError
from gateway.recording.export import exclusive_temporary
from gateway.recording.reader import (
    RECORD_SIZE_LIMIT,
    CountingReader,
    cut_short,
    error_name,
    not_mcap,
)
from gateway.util.fsutil import check_output_path, is_stdio
from gateway.util.progress import progress

_CHUNK_HEAD = struct.Struct("<QQQI")  # message start, end, uncompressed size, crc


@dataclass
class RecoverResult:
    output: Path
    messages: int = 0
    from_partial_chunk: int = 0  #: messages saved from a chunk cut short
    attachments: int = 0
    metadata: int = 0
    finished: bool = False  #: the input already had its footer
    bytes_lost: int = 0  #: at the end, in no whole record
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "output": str(self.output),
            "messages": self.messages,
            "from_partial_chunk": self.from_partial_chunk,
            "attachments": self.attachments,
            "metadata": self.metadata,
            "input_finished": self.finished,
            "bytes_lost": self.bytes_lost,
        }


class _Copier:
    """Records in (with the input's ids), a finished MCAP out (with its own ids)."""

    def __init__(self, writer: Writer, result: RecoverResult) -> None:
        self.w = writer
        self.r = result
        self.schemas: dict[int, int] = {0: 0}
        self.channels: dict[int, int] = {}
        self.started = False

    def start(self, header: Header | None) -> None:
        if not self.started:
            self.w.start(
                profile=header.profile if header else "",
                library=header.library if header else f"damper-gateway {__version__}",
            )
            self.started = True

    def add(self, record: Any, partial: bool = False) -> None:
        self.start(None)
        if isinstance(record, Schema):
            if record.id not in self.schemas:
                self.schemas[record.id] = self.w.register_schema(
                    record.name, record.encoding, record.data
                )
        elif isinstance(record, Channel):
            if record.id not in self.channels:
                self.channels[record.id] = self.w.register_channel(
                    record.topic,
                    record.message_encoding,
                    self.schemas.get(record.schema_id, 0),
                    dict(record.metadata),
                )
        elif isinstance(record, Message):
            cid = self.channels.get(record.channel_id)
            if cid is None:
                return
            self.w.add_message(
                cid,
                log_time=record.log_time,
                data=record.data,
                publish_time=record.publish_time,
                sequence=record.sequence,
            )
            self.r.messages += 1
            self.r.from_partial_chunk += partial
        elif isinstance(record, Attachment):
            self.w.add_attachment(
                create_time=record.create_time,
                log_time=record.log_time,
                name=record.name,
                media_type=record.media_type,
                data=record.data,
            )
            self.r.attachments += 1
        elif isinstance(record, Metadata):
            self.w.add_metadata(record.name, dict(record.metadata))
            self.r.metadata += 1


def _records(data: bytes) -> list[Any]:
    """The whole Schema, Channel and Message records at the start of ``data``."""
    out: list[Any] = []
    pos = 0
    while len(data) - pos >= 9:
        opcode, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if len(data) - pos - 9 < length:
            break
        stream = ReadDataStream(io.BytesIO(data[pos + 9 : pos + 9 + length]))
        try:
            if opcode == Opcode.MESSAGE:
                out.append(Message.read(stream, length))
            elif opcode == Opcode.CHANNEL:
                out.append(Channel.read(stream))
            elif opcode == Opcode.SCHEMA:
                out.append(Schema.read(stream))
        except Exception:  # a record damaged inside: stop there
            break
        pos += 9 + length
    return out


def _partial_chunk(tail: bytes) -> list[Any]:
    """The records of a chunk whose end is missing (``tail`` starts at its opcode)."""
    if len(tail) < 9 + _CHUNK_HEAD.size + 4 or tail[0] != Opcode.CHUNK:
        return []
    pos = 9
    _, _, size, _ = _CHUNK_HEAD.unpack_from(tail, pos)
    pos += _CHUNK_HEAD.size
    (n,) = struct.unpack_from("<I", tail, pos)
    compression = tail[pos + 4 : pos + 4 + n].decode(errors="replace")
    pos += 4 + n + 8  # the records' length: not all here
    body = tail[pos:]
    if compression == "zstd":
        import zstandard

        try:
            data = zstandard.ZstdDecompressor().decompressobj().decompress(body)
        except zstandard.ZstdError:
            return []
    elif compression == "lz4":
        import importlib

        lz4_frame: Any = importlib.import_module("lz4.frame")
        try:
            data = lz4_frame.LZ4FrameDecompressor().decompress(body)
        except RuntimeError:
            return []
    elif compression == "":
        data = body
    else:
        return []
    return _records(data[:size])


def check_recovered_target(out: Path, path: Path) -> None:
    """Refuse, before any work, an output that is the input, ``-``, a directory, something
    other than a regular file (a device such as ``/dev/null``, a FIFO: the finished file is
    renamed into place, which would replace the node) or in a missing directory."""
    if is_stdio(out):
        raise RecordingError(f"{out}: recover writes a file (an indexed MCAP); give its path")
    check_output_path(out, RecordingError, "recovered recording", inputs=(path,))
    try:
        st = os.stat(out)
    except OSError:
        return
    if not stat.S_ISREG(st.st_mode):
        raise RecordingError(
            f"{out}: not a regular file; recover writes a new file, give another output"
        )


def recover(path: str | Path, output: str | Path | None = None) -> RecoverResult:
    """Rewrite ``path`` as a finished, indexed MCAP file at ``output`` (default
    ``<name>-recovered.mcap`` next to it); never over the input."""
    path = Path(path)
    out = Path(output) if output else path.with_name(f"{path.stem}-recovered.mcap")
    check_recovered_target(out, path)
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed by the with block below
    except OSError as err:
        raise RecordingError(f"{path}: cannot read: {err.strerror}") from None
    size = os.fstat(fh.fileno()).st_size
    try:
        fd, tmp = exclusive_temporary(out)
    except OSError as err:
        fh.close()
        raise RecordingError(f"{out}: cannot write: {err.strerror or err}") from None
    result = RecoverResult(out)
    try:
        with (
            fh,
            os.fdopen(fd, "wb") as dst,
            progress(total=size, desc="recover", unit="B", unit_scale=True) as bar,
        ):
            writer = Writer(dst, compression=CompressionType.ZSTD, chunk_size=512 * 1024)
            copier = _Copier(writer, result)
            counting = CountingReader(fh, bar)
            last_good = 0
            first: Header | None = None
            try:
                # mcap reads any object with read() as it is; its annotation names types only
                # (an io.RawIOBase would be buffered ahead, and the offset would not be the
                # parser's)
                reader = StreamReader(
                    counting,  # type: ignore[arg-type]
                    emit_chunks=True,
                    record_size_limit=RECORD_SIZE_LIMIT,
                )
                for record in reader.records:
                    if isinstance(record, Header):
                        first = record
                        copier.start(record)
                    elif isinstance(record, Chunk):
                        for r in breakup_chunk(record, validate_crc=True):
                            copier.add(r)
                    elif isinstance(record, Footer):
                        result.finished = not cut_short(first, record)
                    else:
                        copier.add(record)
                    last_good = counting.offset
            except Exception as err:  # the end of the data, inside a record
                if last_good == 0:
                    raise not_mcap(path, counting.offset, size, err) from None
                fh.seek(last_good)
                tail = fh.read(min(size - last_good, RECORD_SIZE_LIMIT))
                for r in _partial_chunk(tail):
                    copier.add(r, partial=True)
                result.bytes_lost = size - last_good
                result.notes.append(
                    f"{path}: data ends inside a record at offset {last_good} "
                    f"({error_name(err)}); {result.from_partial_chunk} "
                    "message(s) saved from the part of it on disk"
                )
            copier.start(None)
            writer.finish()
            dst.flush()
            os.fsync(dst.fileno())
        os.replace(tmp, out)
    except OSError as err:
        raise RecordingError(f"{out}: cannot write: {err.strerror or err}") from None
    except zlib.error as err:  # pragma: no cover - defensive
        raise RecordingError(f"{path}: {err}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return result
