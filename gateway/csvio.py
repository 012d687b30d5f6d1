"""CSV input and output of offline estimation, with errors that name the line and column.

Input: a header row, then one row per accelerometer sample; columns in any order, extra
columns ignored. Required: ``time_s``, ``sprung_accel_mps2``, ``unsprung_accel_mps2``
(z̈s, z̈us in m/s², positive up, gravity removed) and ``duty_cycle`` (0..1).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gateway.errors import DataError
from gateway.fsutil import atomic_write_text

INPUT_COLUMNS = ("time_s", "sprung_accel_mps2", "unsprung_accel_mps2", "duty_cycle")
#: Optional column of the true force (written by ``damper-gateway simulate``).
TRUTH_COLUMN = "true_damper_force_n"


@dataclass
class Samples:
    """Validated input samples."""

    time_s: np.ndarray
    accel: np.ndarray             #: (n, 2): z̈s, z̈us
    duty_cycle: np.ndarray
    true_force_n: np.ndarray | None = None
    source: str = "input"
    lines: np.ndarray | None = None   #: the file line of each sample, for messages

    def __len__(self) -> int:
        return len(self.time_s)


def read_samples(path: str | Path) -> Samples:
    """Read and validate an input CSV; raises :class:`DataError` naming line and column."""
    path = Path(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except OSError as err:
        raise DataError(f"{path}: cannot read: {err.strerror}") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise DataError(f"{path}: empty file (expected a header row with "
                            f"{', '.join(INPUT_COLUMNS)})") from None
        except (csv.Error, UnicodeDecodeError) as err:
            raise DataError(f"{path} line 1: unreadable header: {err}") from None
        names = [h.strip() for h in header]
        index = {}
        for col in INPUT_COLUMNS:
            if col not in names:
                raise DataError(f"{path}: missing column {col!r} (header has "
                                f"{', '.join(repr(n) for n in names) or 'nothing'})")
            index[col] = names.index(col)
        want = list(INPUT_COLUMNS) + ([TRUTH_COLUMN] if TRUTH_COLUMN in names else [])
        if TRUTH_COLUMN in names:
            index[TRUTH_COLUMN] = names.index(TRUTH_COLUMN)
        rows: list[list[float]] = []
        lines: list[int] = []
        line = 1
        try:
            for line, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                values = []
                for col in want:
                    i = index[col]
                    if i >= len(row):
                        raise DataError(f"{path} line {line}: column {col!r} is missing "
                                        f"(row has {len(row)} fields, header {len(names)})")
                    text = row[i].strip()
                    try:
                        v = float(text)
                    except ValueError:
                        raise DataError(f"{path} line {line}, column {col!r}: "
                                        f"{text!r} is not a number") from None
                    if not math.isfinite(v):
                        raise DataError(f"{path} line {line}, column {col!r}: {text!r} "
                                        "is not finite")
                    values.append(v)
                t, u = values[0], values[3]
                if rows and t <= rows[-1][0]:
                    raise DataError(f"{path} line {line}, column 'time_s': {t!r} is not after "
                                    f"the previous row's {rows[-1][0]!r} (time must be "
                                    "strictly increasing)")
                if not 0.0 <= u <= 1.0:
                    raise DataError(f"{path} line {line}, column 'duty_cycle': {u!r} is "
                                    "outside [0, 1]")
                rows.append(values)
                lines.append(line)
        except csv.Error as err:
            raise DataError(f"{path} line {line}: malformed CSV: {err}") from None
        except UnicodeDecodeError as err:
            raise DataError(f"{path} line {line + 1}: not UTF-8 text: {err.reason}") from None
    if not rows:
        raise DataError(f"{path}: no data rows after the header")
    a = np.asarray(rows, dtype=float)
    return Samples(a[:, 0], a[:, 1:3], a[:, 3], a[:, 4] if a.shape[1] > 4 else None, str(path),
                   np.asarray(lines))


def format_csv(columns: Mapping[str, Sequence[float] | np.ndarray]) -> str:
    """Columns of equal length as CSV text with a header; floats to 9 significant digits."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    buf = io.StringIO()
    buf.write(",".join(names) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    return buf.getvalue()


def write_csv(path: str | Path, columns: Mapping[str, Sequence[float] | np.ndarray]) -> Path:
    """Write columns atomically: the output appears whole or not at all."""
    try:
        return atomic_write_text(path, format_csv(columns))
    except OSError as err:
        raise DataError(f"{path}: cannot write: {err.strerror}") from None
