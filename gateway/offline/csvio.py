"""CSV input and output of offline estimation, in chunks, with errors that name line and column.

Input: a header row, then one row per line and per accelerometer sample; columns in any
order, extra columns ignored. Required: ``time_s`` (strictly increasing),
``sprung_accel_mps2``, ``unsprung_accel_mps2`` (z̈s, z̈us in m/s², positive up, gravity
removed, within the DBC's range of the accelerometer signals, :data:`ACCEL_RANGE_MPS2`)
and ``duty_cycle`` (0..1); optional ``true_damper_force_n`` (finite).

:class:`SampleReader` reads ``CHUNK_BYTES`` at a time: a compiled parser of plain decimal
numbers on each block (:func:`_jit_parse`, exact: the bits ``float`` reads), numpy's C
parser on a block it leaves, the ``csv`` module only to name the line and column of a bad
row. Resident memory is bounded by the chunk, whatever the file's length; a bad row stops
the reading at its chunk. :class:`CsvWriter` formats whole blocks (compiled with numba
where it can run, else with numpy's lookup tables: the same bytes), in a thread of its own
if asked, and writes through :func:`gateway.util.fsutil.atomic_output` (or to standard output
for ``-``).
"""

from __future__ import annotations

import csv
import io
import math
import os
import queue
import re
import stat
import sys
import threading
from collections.abc import Generator, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TypeVar

import numpy as np

from gateway.errors import DataError
from gateway.util.fsutil import atomic_output, is_stdio

INPUT_COLUMNS = ("time_s", "sprung_accel_mps2", "unsprung_accel_mps2", "duty_cycle")
#: Optional column of the true force (written by ``damper-gateway simulate``).
TRUTH_COLUMN = "true_damper_force_n"
#: Physical range of ``SprungAccel`` / ``UnsprungAccel`` in the DBC (16 bits, 0.005 m/s²):
#: a value outside it cannot come from the accelerometer and is refused with its line.
ACCEL_RANGE_MPS2 = (-163.84, 163.835)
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
        try:
            header = next(csv.reader([text.rstrip("\r\n")]), [])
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
            data = _parse_fast(block, self._slots, nlines)
        if data is None and b"\0" not in block and b'"' not in block:
            try:
                text = block.decode("utf-8")
                data = np.loadtxt(
                    io.StringIO(text),
                    delimiter=",",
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
                if len(data) == nlines and block.count(b",") == nlines * (len(self.names) - 1):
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
        return Samples(
            data[:, 0].copy(),
            data[:, 1:3].copy(),
            data[:, 3].copy(),
            data[:, 4].copy() if data.shape[1] > 4 else None,
            self.source,
            lines,
        )

    def _parse_slowly(self, block: bytes, first_line: int) -> tuple[np.ndarray, list[int]]:
        """Row by row with the ``csv`` module: the authority on what is wrong and where."""
        rows: list[list[float]] = []
        lines: list[int] = []
        for line, raw in enumerate(block.splitlines(), start=first_line):
            text = self._text(raw, line)
            try:
                row = next(csv.reader([text]), [])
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
                    raise DataError(
                        f"{self.source} line {line}, column {col!r}: {cell[:40]!r} is not a number"
                    ) from None
            rows.append(values)
            lines.append(line)
        return np.asarray(rows, dtype=float).reshape(len(rows), len(self.want)), lines

    def _validate(self, data: np.ndarray, lines: np.ndarray) -> None:
        """Finite values, accelerations in range, time increasing, duty cycle in [0, 1]."""
        finite = np.isfinite(data)
        lo, hi = ACCEL_RANGE_MPS2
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
                    f"{where}, column {col!r}: {float(data[k, j])!r} m/s² is outside "
                    f"the accelerometer's range [{lo:g}, {hi:g}] (the DBC's "
                    "SprungAccel/UnsprungAccel)"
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
        worker.join()


def _jit_parse(buf, slots, out, pow10):
    """The rows of ``buf`` (whole lines of ``len(slots)`` comma-separated fields) into
    ``out`` (field ``c`` into column ``slots[c]``, not read when −1); their number, or −1
    when a line is anything but plain decimal numbers where they are read.

    A value ``[±]digits[.digits][e[±]digits]`` is m·10^q with the integer m of its digits;
    with m ≤ 2⁵³ and |q| ≤ 22 both m and 10^|q| are doubles exactly, so the one product or
    quotient is the correctly rounded value (Clinger's fast path), the bits ``float`` gives.
    Anything else (more digits, a larger exponent, spaces, ``nan``, a byte ≥ 0x80, a missing
    or extra field) is −1: the caller parses that block the general way."""
    n = buf.shape[0]
    ncols = slots.shape[0]
    i = 0
    row = 0
    while i < n:
        if row >= out.shape[0]:
            return -1
        for c in range(ncols):
            s = slots[c]
            if s < 0:  # a field not read: up to the next separator
                while i < n and buf[i] != 44 and buf[i] != 10:
                    if buf[i] >= 128 or (buf[i] == 13 and (i + 1 >= n or buf[i + 1] != 10)):
                        return -1  # not ASCII, or a carriage return inside a line
                    i += 1
            else:
                neg = False
                if i < n and (buf[i] == 45 or buf[i] == 43):  # '-', '+'
                    neg = buf[i] == 45
                    i += 1
                m = 0
                digits = 0  # significant digits in m
                q = 0
                seen = False
                while i < n and 48 <= buf[i] <= 57:
                    d = buf[i] - 48
                    if m or d:
                        digits += 1
                        m = m * 10 + d
                    seen = True
                    i += 1
                if i < n and buf[i] == 46:  # '.'
                    i += 1
                    while i < n and 48 <= buf[i] <= 57:
                        d = buf[i] - 48
                        if m or d:
                            digits += 1
                            m = m * 10 + d
                        q -= 1
                        seen = True
                        i += 1
                if not seen or digits > 18:
                    return -1
                if i < n and (buf[i] == 101 or buf[i] == 69):  # 'e', 'E'
                    i += 1
                    eneg = False
                    if i < n and (buf[i] == 45 or buf[i] == 43):
                        eneg = buf[i] == 45
                        i += 1
                    e = 0
                    edigits = 0
                    while i < n and 48 <= buf[i] <= 57:
                        if e < 100_000:
                            e = e * 10 + (buf[i] - 48)
                        edigits += 1
                        i += 1
                    if edigits == 0:
                        return -1
                    q += -e if eneg else e
                if m > 9007199254740992:  # 2**53
                    return -1
                if m == 0:
                    v = 0.0
                elif q >= 0:
                    if q > 22:
                        return -1
                    v = m * pow10[q]
                else:
                    if q < -22:
                        return -1
                    v = m / pow10[-q]
                out[row, s] = -v if neg else v
            if c < ncols - 1:
                if i >= n or buf[i] != 44:  # ','
                    return -1
                i += 1
            else:
                if i < n and buf[i] == 13:  # '\r' before the newline
                    i += 1
                if i < n:
                    if buf[i] != 10:
                        return -1
                    i += 1
        row += 1
    return row


#: 10⁰ … 10²², each a double exactly (int → float rounds correctly, and these need none)
_EXACT_POW10 = np.array([float(10**k) for k in range(23)])
_compiled_parse: list[Any] = []  #: the compiled parser, or None where it cannot run


def _parser() -> Any:
    if not _compiled_parse:
        from gateway.observer import jit

        try:
            numba = jit.numba_module()
            raw = numba.types.Array(numba.uint8, 1, "C", readonly=True)
            sig = numba.int64(raw, numba.int64[::1], numba.float64[:, ::1], numba.float64[::1])
            _compiled_parse.append(jit.jit(sig, _jit_parse))
        except jit.KernelUnavailableError:
            _compiled_parse.append(None)
    return _compiled_parse[0]


def _parse_fast(block: bytes, slots: np.ndarray, nlines: int) -> np.ndarray | None:
    """The block's rows (nlines, read columns) by :func:`_jit_parse`, or None: numba cannot
    run here, or a line is not plain decimal numbers (then numpy's parser decides)."""
    parse = _parser()
    if parse is None:
        return None
    out = np.empty((nlines, int(slots.max()) + 1))
    rows = parse(np.frombuffer(block, dtype=np.uint8), slots, out, _EXACT_POW10)
    return out if rows == nlines else None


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
    )


# -- output ---------------------------------------------------------------------------------

_DIGITS = 9  #: significant digits written, as ``%.9g``
_POW10 = 10.0 ** np.arange(-300, 301)  #: 10**k at [k + 300]


def _formattable(data: np.ndarray) -> bool:
    a = np.abs(data)
    a = a[a != 0]
    return not a.size or (float(a.min()) >= 1e-290 and float(a.max()) < 1e290)


def _tables() -> tuple[np.ndarray, ...]:
    """Lookup tables of :func:`format_block`, as machine words of the bytes they write."""
    four = np.array([f"{k:04d}".encode() for k in range(10_000)], dtype="S4").view(np.uint32)
    trailing = np.array(
        [4 if k == 0 else 4 - len(f"{k:04d}".rstrip("0")) for k in range(10_000)], dtype=np.int64
    )
    # sign, leading digit, '.', a byte left out
    head = np.frombuffer(
        b"".join(
            (b"-" if s else b"\0") + str(d).encode() + b".\0" for s in (0, 1) for d in range(10)
        ),
        dtype=np.uint32,
    )

    def exponents(sep: bytes) -> list[bytes]:  # 'e', sign, 2-3 digits, separator, in 8 bytes
        rows = [f"e{k:+03d}".encode().ljust(5, b"\0") + sep + b"\0\0" for k in range(-300, 301)]
        return [*rows, b"\0" * 5 + sep + b"\0\0"]  # zero: no exponent

    # rows 0..601 end in ',', rows 602..1203 in a newline; as two words each
    exps = np.frombuffer(b"".join(exponents(b",") + exponents(b"\n")), dtype=np.uint32).reshape(
        -1, 2
    )

    # masks of words 0..2 when the 8 fraction digits end in t zeros: '.' and those zeros go
    masks = np.array(
        [
            np.frombuffer(
                b"\xff\xff"
                + (b"\xff" if t < 8 else b"\0")
                + b"\0"
                + bytes(0xFF if j < 8 - t else 0 for j in range(8)),
                dtype=np.uint32,
            )
            for t in range(9)
        ]
    )
    return (
        four,
        trailing,
        head,
        exps[:, 0].copy(),
        exps[:, 1].copy(),
        masks[:, 0].copy(),
        masks[:, 1].copy(),
        masks[:, 2].copy(),
    )


_FOUR, _TRAILING, _HEAD, _EXP0, _EXP1, _MASK0, _MASK1, _MASK2 = _tables()
#: the ASCII digits of 0000 … 9999, a row each (the compiled formatter's table)
_DIGITS4 = _FOUR.view(np.uint8).reshape(-1, 4).copy()
_ZERO_EXPONENT = 601  #: the row of the exponent table for 0 (no exponent)
_NEWLINE_ROWS = 602  #: offset of the rows that end the line


#: Rows formatted at a time: the temporaries stay in cache (about 1 MB)
FORMAT_ROWS = 2048


def format_block(data: np.ndarray) -> bytes:
    """Rows of floats as CSV lines, 9 significant digits, vectorised with lookup tables.

    Each value is written as ``d.dddddddde±XX`` with trailing zeros dropped (``1.5e-03``,
    ``-2e+00``, ``0``): parsed back, a value read from 9-digit text is recovered exactly.
    Non-finite or extreme values (beyond 1e±290) fall back to ``%.9g``.
    """
    data = np.asarray(data, dtype=float)
    if data.ndim != 2:
        raise ValueError("format_block needs a 2-d array")
    n = len(data)
    if n == 0:
        return b""
    if n > FORMAT_ROWS:
        return b"".join(_format(data[k : k + FORMAT_ROWS]) for k in range(0, n, FORMAT_ROWS))
    return _format(data)


def _format(data: np.ndarray) -> bytes:
    n, m = data.shape
    if not np.isfinite(data).all() or not _formattable(data):
        fmt = ",".join(["%.9g"] * m) + "\n"
        return ((fmt * n) % tuple(data.ravel().tolist())).encode()
    x = data.ravel()
    a = np.abs(x)
    zero = a == 0.0
    with np.errstate(divide="ignore"):
        e = np.floor(np.log10(np.where(zero, 1.0, a))).astype(np.int64)

    def mantissa(e: np.ndarray) -> np.ndarray:
        return np.rint(a * _POW10[(_DIGITS - 1 - e) + 300]).astype(np.int64)

    mant = mantissa(e)
    for _ in range(2):  # log10 may be off by one at a power of ten
        hi, lo = mant >= 10**_DIGITS, (mant < 10 ** (_DIGITS - 1)) & ~zero
        if not (hi.any() or lo.any()):
            break
        e = e + hi - lo
        mant = mantissa(e)
    lead, frac = np.divmod(mant, 10 ** (_DIGITS - 1))
    g1, g2 = np.divmod(frac, 10_000)
    tz = np.where(g2 == 0, 4 + _TRAILING[g1], _TRAILING[g2])
    tz[zero] = 8
    ends = np.where(zero, _ZERO_EXPONENT, e + 300).reshape(n, m)
    ends[:, -1] += _NEWLINE_ROWS
    eidx = ends.ravel()
    # each value in 20 bytes (five words): head, 4 digits, 4 digits, exponent + separator
    out = np.empty((n * m, 5), dtype=np.uint32)
    out[:, 0] = _HEAD[(x < 0) * 10 + lead] & _MASK0[tz]
    out[:, 1] = _FOUR[g1] & _MASK1[tz]
    out[:, 2] = _FOUR[g2] & _MASK2[tz]
    out[:, 3] = _EXP0[eidx]
    out[:, 4] = _EXP1[eidx]
    flat = out.view(np.uint8).ravel()
    return flat[flat != 0].tobytes()


def _jit_format(data, bits, pow10, four, trailing, out):
    """:func:`_format` compiled, byte for byte: the block's bytes into ``out`` (20 per value
    at most), their number; -1 when the block holds a value it leaves to ``%.9g``.

    ``bits``: ``data`` viewed as uint64 (the binary exponent without a call); ``four``
    (10000, 4) the ASCII digits of 0000 … 9999, ``trailing`` their trailing zeros."""
    n, m = data.shape
    for r in range(n):
        for c in range(m):
            a = abs(data[r, c])
            if not (a < 1e290) or (a != 0.0 and a < 1e-290):  # NaN, infinite, extreme
                return -1
    k = 0
    for r in range(n):
        for c in range(m):
            v = data[r, c]
            a = abs(v)
            out[k] = 45  # '-', kept only when negative
            k += v < 0.0
            if a == 0.0:
                out[k] = 48  # '0'
                k += 1
            else:
                # the decimal exponent from the binary one (e or one below it), then the one
                # e with rint(a·10^(8−e)) in [10⁸, 10⁹): unique, so :func:`_format`'s too
                b = np.int64((bits[r, c] >> np.uint64(52)) & np.uint64(0x7FF)) - 1023
                e = math.floor(b * _LOG10_2)
                mant = int(np.rint(a * pow10[8 - e + 300]))
                for _ in range(4):
                    if mant >= 1_000_000_000:
                        e += 1
                    elif mant < 100_000_000:
                        e -= 1
                    else:
                        break
                    mant = int(np.rint(a * pow10[8 - e + 300]))
                lead = mant // 100_000_000
                frac = mant - lead * 100_000_000
                hi = frac // 10_000
                lo = frac - hi * 10_000
                # 'd.dddddddd', then back over the trailing zeros (and the '.' if all are)
                out[k] = 48 + lead
                out[k + 1] = 46  # '.'
                for j in range(4):
                    out[k + 2 + j] = four[hi, j]
                    out[k + 6 + j] = four[lo, j]
                tz = 4 + trailing[hi] if lo == 0 else trailing[lo]
                k += 10 - tz - (tz == 8)
                out[k] = 101  # 'e'
                out[k + 1] = 45 if e < 0 else 43
                k += 2
                ae = -e if e < 0 else e
                if ae >= 100:
                    out[k] = 48 + ae // 100
                    ae -= 100 * (ae // 100)
                    k += 1
                q = ae // 10
                out[k] = 48 + q
                out[k + 1] = 48 + ae - 10 * q
                k += 2
            out[k] = 10 if c == m - 1 else 44  # newline, ','
            k += 1
    return k


_LOG10_2 = 0.30102999566398120  #: log₁₀ 2
_compiled_format: list[Any] = []  #: the compiled formatter, or None where it cannot run


def _formatter() -> Any:
    if not _compiled_format:
        from gateway.observer import jit

        try:
            numba = jit.numba_module()
            f8, u8 = numba.float64, numba.uint8
            sig = numba.int64(
                f8[:, ::1], numba.uint64[:, ::1], f8[::1], u8[:, ::1], numba.int64[::1], u8[::1]
            )
            _compiled_format.append(jit.jit(sig, _jit_format))
        except jit.KernelUnavailableError:
            _compiled_format.append(None)
    return _compiled_format[0]


def _format_fast(data: np.ndarray, out: np.ndarray) -> bytes | memoryview:
    """One block as :func:`_format` writes it, compiled when numba can run here (then a view
    on ``out``, valid until ``out`` is written again)."""
    fmt = _formatter()
    if fmt is None:
        return _format(data)
    data = np.ascontiguousarray(data, dtype=float)
    k = fmt(data, data.view(np.uint64), _POW10, _DIGITS4, _TRAILING, out)
    return _format(data) if k < 0 else out.data[:k]


class CsvWriter:
    """Write columns block by block to a CSV file (atomically) or to standard output (``-``).

    >>> with CsvWriter("out.csv") as w:                                 # doctest: +SKIP
    ...     w.write({"time_s": t, "damper_force_n": f})

    The file appears, whole, only when the ``with`` block ends without an exception.

    ``background=True``: the blocks are formatted and written by a thread, ``depth`` blocks
    behind (the compiled formatter and the file's ``write`` release the GIL, so this runs on
    another core while the caller computes the next block); a block given to
    :meth:`write_block` is then the writer's (not to be changed after). An error of the
    thread (a full disk) is raised by the next :meth:`write_block` or at the end of the
    ``with`` block, and the file is not committed.
    """

    def __init__(self, path: str | Path, *, background: bool = False, depth: int = 2) -> None:
        self.path = path
        self.rows = 0
        self._names: list[str] | None = None
        self._cm: Any = None
        self._fh: IO[bytes] | None = None
        self._out: np.ndarray | None = None  # the formatter's output buffer
        self._queue: queue.Queue[bytes | np.ndarray | None] | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._abort = threading.Event()
        self._background, self._depth = background, max(int(depth), 1)

    def __enter__(self) -> CsvWriter:
        if is_stdio(self.path):
            self._fh = sys.stdout.buffer
        else:
            try:
                self._cm = atomic_output(self.path, "wb")
                self._fh = self._cm.__enter__()
            except OSError as err:
                raise DataError(f"{self.path}: cannot write: {err.strerror}") from None
        if self._background:
            self._queue = queue.Queue(maxsize=self._depth)
            self._thread = threading.Thread(target=self._drain, name="csv-writer", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if self._thread is not None:
            assert self._queue is not None
            if exc_type is not None:
                self._abort.set()  # what is queued is not written: the output is unwound
            self._queue.put(None)
            self._thread.join()
            self._thread = None
            if exc_type is None and self._error is not None:
                err = self._error
                self._close(type(err), err, err.__traceback__)  # unwound, not committed
                raise err
        self._close(exc_type, exc, tb)

    def _close(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if self._cm is None:  # standard output
            if self._fh is not None:
                try:
                    self._fh.flush()
                except OSError as err:
                    if exc_type is None:
                        raise DataError(f"{self.path}: cannot write: {err.strerror}") from None
            return
        try:
            self._cm.__exit__(exc_type, exc, tb)
        except OSError as err:
            if exc_type is None:
                raise DataError(f"{self.path}: cannot write: {err.strerror}") from None
            # unwinding: closing what could not be written fails again; the first error stands

    def write(self, columns: Mapping[str, Sequence[float] | np.ndarray]) -> None:
        """Append rows; the first call fixes the columns and writes the header."""
        names = list(columns)
        data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
        self.write_block(names, data)

    def write_block(self, names: Sequence[str], data: np.ndarray) -> None:
        """Append the rows of ``data`` (n, len(names)); the first call fixes the columns
        and writes the header."""
        names = list(names)
        data = np.asarray(data, dtype=float)
        if data.ndim != 2 or data.shape[1] != len(names):
            raise ValueError(f"write_block: {data.shape} values for {len(names)} columns")
        if self._names is None:
            self._names = names
            self._submit((",".join(names) + "\n").encode())
        elif names != self._names:
            raise ValueError(f"columns changed: {names} after {self._names}")
        self._submit(data)
        self.rows += len(data)

    def _submit(self, item: bytes | np.ndarray) -> None:
        if self._queue is None:
            self._emit(item)
            return
        if self._error is not None:
            raise self._error
        self._queue.put(item)

    def _drain(self) -> None:
        """The writer thread: every queued item in order, until None."""
        assert self._queue is not None
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is None and not self._abort.is_set():
                try:
                    self._emit(item)
                except BaseException as err:  # raised in the caller's thread
                    self._error = err

    def _emit(self, item: bytes | np.ndarray) -> None:
        if isinstance(item, bytes):
            self._put(item)
            return
        data = item
        if self._out is None or self._out.size < 20 * FORMAT_ROWS * data.shape[1]:
            self._out = np.empty(20 * FORMAT_ROWS * data.shape[1], dtype=np.uint8)
        for k in range(0, len(data), FORMAT_ROWS):
            self._put(_format_fast(data[k : k + FORMAT_ROWS], self._out))

    def _put(self, data: bytes | memoryview) -> None:
        assert self._fh is not None, "CsvWriter used outside its with block"
        try:
            self._fh.write(data)
        except OSError as err:
            raise DataError(f"{self.path}: cannot write: {err.strerror}") from None


def format_csv(columns: Mapping[str, Sequence[float] | np.ndarray]) -> str:
    """Columns of equal length as CSV text with a header; floats to 9 significant digits."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    return ",".join(names) + "\n" + format_block(data).decode()


def write_csv(path: str | Path, columns: Mapping[str, Sequence[float] | np.ndarray]) -> Path:
    """Write columns atomically (or to standard output for ``-``): whole or not at all."""
    with CsvWriter(path) as w:
        w.write(columns)
    return Path(path)
