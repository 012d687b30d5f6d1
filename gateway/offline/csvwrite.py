"""CSV output of offline estimation: :class:`CsvWriter` formats whole blocks
(:mod:`gateway.offline.csvformat`), in a thread of its own if asked, and writes through
:func:`gateway.util.fsutil.atomic_output` (or to standard output for ``-``).
"""

from __future__ import annotations

import queue
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from gateway.errors import DataError
from gateway.offline.csvformat import FORMAT_ROWS, format_block, format_fast
from gateway.util.fsutil import atomic_output, is_stdio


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
            self._put(format_fast(data[k : k + FORMAT_ROWS], self._out))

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
