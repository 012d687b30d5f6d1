"""CSV input of offline estimation, in chunks, with errors that name line and column.

Input: a header row, then one row per line and per accelerometer sample; columns in any
order, extra columns ignored. Required: ``time_s`` (strictly increasing),
``sprung_accel_mps2``, ``unsprung_accel_mps2`` (z̈s, z̈us in m/s², positive up, gravity
removed) and ``duty_cycle`` (0..1); optional ``true_damper_force_n`` (finite). A sample
outside the DBC's range of the accelerometer signals (:data:`ACCEL_RANGE_MPS2`: the wire
cannot carry it, the gateway on the bus rejects it) is read and flagged
(:attr:`Samples.saturated`); past :data:`ACCEL_LIMIT_MPS2` it is refused with its line.

:class:`SampleReader` reads ``CHUNK_BYTES`` at a time: a compiled parser of plain decimal
numbers on each block (:mod:`gateway.offline.csvparse`, exact: the bits ``float`` reads),
numpy's C parser on a block it leaves, the ``csv`` module only to name the line and column
of a bad row. Resident memory is bounded by the chunk, whatever the file's length; a bad row
stops the reading at its chunk.
"""

from __future__ import annotations

import csv
import io
import os
import queue
import re
import stat
import sys
import threading
from collections.abc import Generator, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TypeVar

import numpy as np

from gateway.errors import DataError
from gateway.offline.csvparse import parse_fast
from gateway.util.fsutil import is_stdio
from gateway.util.sniff import not_samples, recording_kind

INPUT_COLUMNS = ("time_s", "sprung_accel_mps2", "unsprung_accel_mps2", "duty_cycle")
#: Optional column of the true force (written by ``damper-gateway simulate``).
TRUTH_COLUMN = "true_damper_force_n"
#: Physical range of ``SprungAccel`` / ``UnsprungAccel`` in the DBC (16 bits, 0.005 m/s²):
#: a value outside it cannot cross the bus; in a file it is estimated and flagged.
ACCEL_RANGE_MPS2 = (-163.84, 163.835)
#: The field separators read, found from the header line: a comma, a semicolon (where a
#: spreadsheet's locale writes decimal commas), a tab.
SEPARATORS = (",", ";", "\t")
#: |acceleration| past this (1 000 g) comes from no accelerometer on a vehicle: refused.
ACCEL_LIMIT_MPS2 = 1.0e4
#: Bytes read and parsed at a time.
CHUNK_BYTES = 1 << 18
T = TypeVar("T")
#: A line longer than this is refused (a binary file, ``/dev/zero``).
MAX_LINE_BYTES = 1 << 20
#: A number as a cell may spell it: ASCII decimal with an optional exponent, or ``nan`` /
#: ``inf`` (refused later as not finite). Python's ``float`` also takes ``1_000`` and
#: non-ASCII digits (``１``, ``١``), which no CSV writer means as a number.
NUMBER = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf(?:inity)?)", re.I | re.A)


@dataclass
class Samples:
    """Validated input samples (a whole file, or one chunk of it)."""

    time_s: np.ndarray
    accel: np.ndarray  #: (n, 2): z̈s, z̈us
    duty_cycle: np.ndarray
    true_force_n: np.ndarray | None = None
    source: str = "input"
    lines: np.ndarray | None = None  #: the file line of each sample, for messages
    #: per sample: an acceleration outside :data:`ACCEL_RANGE_MPS2` (None: none checked)
    saturated: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time_s)

    def line(self, k: int) -> int:
        """The file line of sample ``k``."""
        return int(self.lines[k]) if self.lines is not None else k + 2


class SampleReader:
    """Iterate over an input CSV in validated chunks (:class:`Samples`).

    >>> with SampleReader("in.csv") as reader:                       # doctest: +SKIP
    ...     for chunk in reader:
    ...         ...

    ``path`` may be ``-`` for standard input. The header is read and checked on
    construction, so a file without the needed columns fails before any work; every
    :class:`DataError` names the file, the line and, where there is one, the column.
    """

    def __init__(self, path: str | Path, *, chunk_bytes: int = CHUNK_BYTES) -> None:
        self.source = "<stdin>" if is_stdio(path) else str(path)
        self.chunk_bytes = max(int(chunk_bytes), 1)
        self.bytes_read = 0
        self.rows = 0
        self._last_time: float | None = None
        if is_stdio(path):
            self._fh: IO[bytes] = sys.stdin.buffer
            self._close = False
        else:
            try:
                self._fh = open(path, "rb")  # noqa: SIM115 - closed by close()
            except OSError as err:
                raise DataError(f"{path}: cannot read: {err.strerror}") from None
            self._close = True
        try:
            self.size = self._size()
            self._read_header()
        except BaseException:
            self.close()
            raise

    # -- set-up -----------------------------------------------------------------------------
    def _size(self) -> int | None:
        try:
            st = os.fstat(self._fh.fileno())
        except (OSError, ValueError, io.UnsupportedOperation):
            return None
        return st.st_size if st.st_size > 0 and stat.S_ISREG(st.st_mode) else None

    def _read(self, n: int) -> bytes:
        try:  # read1: what a pipe has now, not a wait for n bytes (a slow writer)
            data = self._fh.read1(n) if hasattr(self._fh, "read1") else self._fh.read(n)
        except IsADirectoryError:
            raise DataError(f"{self.source}: cannot read: it is a directory") from None
        except OSError as err:
            raise DataError(f"{self.source}: cannot read: {err.strerror}") from None
        self.bytes_read += len(data)
        return data

    def _text(self, raw: bytes, line: int, where: str = "") -> str:
        """One line as text: a NUL byte or bytes that are not UTF-8 are a :class:`DataError`
        naming the line."""
        if b"\0" in raw:
            raise DataError(f"{self.source} line {line}: NUL byte{where}: not a CSV text file")
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise DataError(
                f"{self.source} line {line}: not UTF-8 text: {err.reason} at byte {err.start}"
            ) from None

    def _read_header(self) -> None:
        buf = b""
        while b"\n" not in buf and len(buf) <= MAX_LINE_BYTES:
            more = self._read(min(self.chunk_bytes, MAX_LINE_BYTES + 1 - len(buf)) or 1)
            if not more:
                break
            buf += more
        if not buf.strip(b"\r\n\t \xef\xbb\xbf"):
            raise DataError(
                f"{self.source}: empty file (expected a header row with {', '.join(INPUT_COLUMNS)})"
            )
        kind = recording_kind(buf)
        if kind is not None:  # an MCAP file, a trace: which command reads it
            raise DataError(not_samples(self.source, kind))
        try:
            self._parse_header(buf)
        except DataError:
            kind = recording_kind(b"", self.source)
            if kind is None:
                raise
            raise DataError(not_samples(self.source, kind)) from None

    def _parse_header(self, buf: bytes) -> None:
        """The header line of ``buf`` (the file's first bytes): its separator (``,``, or
        ``;`` or a tab where the columns are split by one) and the columns' places."""
        end = buf.find(b"\n")
        if end < 0 and len(buf) > MAX_LINE_BYTES:
            raise DataError(
                f"{self.source} line 1: no end of line in the first "
                f"{MAX_LINE_BYTES >> 20} MiB: not a CSV file"
            )
        head, self._rest = (buf, b"") if end < 0 else (buf[: end + 1], buf[end + 1 :])
        if head.startswith(b"\xef\xbb\xbf"):
            head = head[3:]
        text = self._text(head, 1, " in the header")
        if "\r" in text.rstrip("\r\n"):
            raise DataError(
                f"{self.source} line 1: lines end with a carriage return alone (CR): "
                "expected LF or CR LF line ends"
            )
        line = text.rstrip("\r\n")
        #: the field separator: the first of these that splits the header into time_s, …
        self.sep = next(
            (sep for sep in SEPARATORS if INPUT_COLUMNS[0] in [h.strip() for h in line.split(sep)]),
            ",",
        )
        try:
            header = next(csv.reader([line], delimiter=self.sep), [])
        except csv.Error as err:
            raise DataError(f"{self.source} line 1: unreadable header: {err}") from None
        names = [h.strip() for h in header]
        for col in (*INPUT_COLUMNS, TRUTH_COLUMN):
            if names.count(col) > 1:
                first, second = [i + 1 for i, n in enumerate(names) if n == col][:2]
                raise DataError(
                    f"{self.source} line 1: column {col!r} appears twice (fields {first} "
                    f"and {second}): which one to read?"
                )
        self.names = names
        self.index: dict[str, int] = {}
        for col in INPUT_COLUMNS:
            if col not in names:
                shown = ", ".join(repr(n) for n in names[:20]) or "nothing"
                raise DataError(f"{self.source}: missing column {col!r} (header has {shown})")
            self.index[col] = names.index(col)
        self.has_truth = TRUTH_COLUMN in names
        self.want = list(INPUT_COLUMNS) + ([TRUTH_COLUMN] if self.has_truth else [])
        if self.has_truth:
            self.index[TRUTH_COLUMN] = names.index(TRUTH_COLUMN)
        self._usecols = [self.index[c] for c in self.want]
        #: for each field of a line, its column in the parsed block (-1: not read)
        self._slots = np.full(len(names), -1, dtype=np.int64)
        self._slots[self._usecols] = np.arange(len(self._usecols))
        self._next_line = 2
        self._eof = False

    # -- iteration --------------------------------------------------------------------------
    def __enter__(self) -> SampleReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._close:
            self._fh.close()
            self._close = False

    def __iter__(self) -> Iterator[Samples]:
        while True:
            block = self._next_block()
            if block is None:
                return
            chunk = self._parse(*block)
            if chunk is not None and len(chunk):
                yield chunk

    def _next_block(self) -> tuple[bytes, int] | None:
        """The next run of whole lines and the file line of its first."""
        if self._eof and not self._rest:
            return None
        buf = self._rest
        while not self._eof:
            more = self._read(self.chunk_bytes)
            if not more:
                self._eof = True
                break
            buf += more
            if b"\n" in more:
                break
            if len(buf) > MAX_LINE_BYTES:
                raise DataError(
                    f"{self.source} line {self._next_line}: longer than "
                    f"{MAX_LINE_BYTES >> 20} MiB: not a CSV file"
                )
        if self._eof:
            block, self._rest = buf, b""
        else:
            end = buf.rfind(b"\n")
            block, self._rest = buf[: end + 1], buf[end + 1 :]
        first = self._next_line
        self._nlines = block.count(b"\n") + (0 if block.endswith(b"\n") or not block else 1)
        self._next_line += self._nlines
        return block, first

    def _parse(self, block: bytes, first_line: int) -> Samples | None:
        nlines = self._nlines
        data: np.ndarray | None = None
        lines: np.ndarray | None = None
        if not block or block.isspace():
            return None
        if b"\0" not in block and b'"' not in block:
            data = parse_fast(block, self._slots, nlines, self.sep)
        if data is None and b"\0" not in block and b'"' not in block:
            try:
                text = block.decode("utf-8")
                data = np.loadtxt(
                    io.StringIO(text),
                    delimiter=self.sep,
                    usecols=self._usecols,
                    dtype=float,
                    ndmin=2,
                    comments=None,
                    encoding=None,
                )
            except (ValueError, UnicodeDecodeError, IndexError):
                data = None
            if data is not None:
                # every line whole (numpy ignores fields past the columns it reads)
                if len(data) == nlines and block.count(self.sep.encode()) == nlines * (
                    len(self.names) - 1
                ):
                    lines = None
                else:  # blank lines or a row's fields miscounted: the slow path names them
                    data = None
        if data is None:
            data, line_list = self._parse_slowly(block, first_line)
            lines = np.asarray(line_list, dtype=np.int64)
        if len(data) == 0:
            return None
        if lines is None:
            lines = np.arange(first_line, first_line + len(data), dtype=np.int64)
        self._validate(data, lines)
        self._last_time = float(data[-1, 0])
        self.rows += len(data)
        lo, hi = ACCEL_RANGE_MPS2
        accel = data[:, 1:3].copy()
        return Samples(
            data[:, 0].copy(),
            accel,
            data[:, 3].copy(),
            data[:, 4].copy() if data.shape[1] > 4 else None,
            self.source,
            lines,
            np.asarray(((accel < lo) | (accel > hi)).any(axis=1)),
        )

    def _parse_slowly(self, block: bytes, first_line: int) -> tuple[np.ndarray, list[int]]:
        """Row by row with the ``csv`` module: the authority on what is wrong and where."""
        rows: list[list[float]] = []
        lines: list[int] = []
        for line, raw in enumerate(block.splitlines(), start=first_line):
            text = self._text(raw, line)
            try:
                row = next(csv.reader([text], delimiter=self.sep), [])
            except csv.Error as err:
                raise DataError(f"{self.source} line {line}: malformed CSV: {err}") from None
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) > len(self.names) and any(c.strip() for c in row[len(self.names) :]):
                raise DataError(
                    f"{self.source} line {line}: {len(row)} fields, but the header has "
                    f"{len(self.names)} columns"
                )
            values = []
            for col, i in zip(self.want, self._usecols, strict=True):
                if i >= len(row):
                    raise DataError(
                        f"{self.source} line {line}: column {col!r} is missing "
                        f"(row has {len(row)} fields, header {len(self.names)})"
                    )
                cell = row[i].strip()
                try:
                    if not NUMBER.fullmatch(cell):
                        raise ValueError(cell)
                    values.append(float(cell))
                except ValueError:
                    comma = self.sep != "," and "," in cell  # 0,5: a decimal comma
                    raise DataError(
                        f"{self.source} line {line}, column {col!r}: {cell[:40]!r} is not a "
                        f"number{' (a decimal comma: write a decimal point)' if comma else ''}"
                    ) from None
            rows.append(values)
            lines.append(line)
        return np.asarray(rows, dtype=float).reshape(len(rows), len(self.want)), lines

    def _validate(self, data: np.ndarray, lines: np.ndarray) -> None:
        """Finite values, accelerations plausible (:data:`ACCEL_LIMIT_MPS2`), time
        increasing, duty cycle in [0, 1]."""
        finite = np.isfinite(data)
        lo, hi = -ACCEL_LIMIT_MPS2, ACCEL_LIMIT_MPS2
        accel = data[:, 1:3]
        with np.errstate(invalid="ignore"):
            in_range = (accel >= lo) & (accel <= hi)
            prev = data[:1, 0] if self._last_time is None else np.array([self._last_time])
            t_ok = np.empty(len(data), dtype=bool)
            t_ok[0] = self._last_time is None or data[0, 0] > self._last_time
            t_ok[1:] = np.diff(data[:, 0]) > 0
            duty_ok = (data[:, 3] >= 0.0) & (data[:, 3] <= 1.0)
        good = finite.all(axis=1) & in_range.all(axis=1) & t_ok & duty_ok
        if good.all():
            return
        k = int(np.argmin(good))
        line = int(lines[k])
        where = f"{self.source} line {line}"
        for j, col in enumerate(self.want):
            if not finite[k, j]:
                raise DataError(f"{where}, column {col!r}: {_show(data[k, j])!r} is not finite")
        for j, col in ((1, self.want[1]), (2, self.want[2])):
            if not in_range[k, j - 1]:
                raise DataError(
                    f"{where}, column {col!r}: {float(data[k, j])!r} m/s² is implausible "
                    f"(|a| > {hi:g} m/s², 1 000 g: no accelerometer reads it)"
                )
        if not t_ok[k]:
            before = float(prev[0]) if k == 0 else float(data[k - 1, 0])
            raise DataError(
                f"{where}, column 'time_s': {float(data[k, 0])!r} is not after the "
                f"previous row's {before!r} (time must be strictly increasing)"
            )
        raise DataError(f"{where}, column 'duty_cycle': {float(data[k, 3])!r} is outside [0, 1]")


def _show(v: float) -> str:
    return "nan" if v != v else ("inf" if v > 0 else "-inf")


def prefetch(chunks: Iterable[T], depth: int = 2) -> Generator[T, None, None]:
    """The items of ``chunks``, produced ``depth`` ahead by a thread: the next chunk is read
    and parsed while the caller works on this one (the compiled observer and formatter do
    not hold the GIL). An exception of the producer is raised here, in its place."""
    q: queue.Queue[tuple[bool, Any]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(entry: tuple[bool, Any]) -> bool:
        while not stop.is_set():
            try:
                q.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in chunks:
                if not put((True, item)):
                    return
            put((False, None))
        except BaseException as err:  # handed to the consumer, raised there
            put((False, err))

    worker = threading.Thread(target=produce, name="csv-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            more, item = q.get()
            if not more:
                if item is not None:
                    raise item
                return
            yield item
    finally:
        stop.set()
        # a read blocked on a pipe whose writer is silent never returns: the thread is a
        # daemon and holds nothing of the output, so a stop waits for it a second at most
        worker.join(timeout=1.0)


def read_samples(path: str | Path, *, chunk_bytes: int = CHUNK_BYTES) -> Samples:
    """Read and validate a whole input CSV; raises :class:`DataError` naming line and column.

    For long inputs iterate over a :class:`SampleReader` instead (bounded memory).
    """
    with SampleReader(path, chunk_bytes=chunk_bytes) as reader:
        chunks = list(reader)
        source = reader.source
    if not chunks:
        raise DataError(f"{source}: no data rows after the header")
    cat = np.concatenate
    truth = cat([c.true_force_n for c in chunks]) if chunks[0].true_force_n is not None else None
    return Samples(
        cat([c.time_s for c in chunks]),
        cat([c.accel for c in chunks]),
        cat([c.duty_cycle for c in chunks]),
        truth,
        source,
        cat([c.lines for c in chunks]),
        cat([c.saturated for c in chunks]),
    )
