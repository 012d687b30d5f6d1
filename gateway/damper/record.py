"""A characterization (dyno) record: columns by header name, units, any sample rate.

Columns ``time_s``, ``deflection_m``, ``velocity_mps`` (optional: differentiated from the
deflection when absent), ``duty_cycle`` and ``force_n`` (``predict``: no force); other
names by ``--column force_n=Force``, other units by ``--units deflection=mm`` and a command
in volts by ``--command-range 0,5`` (``u = (V − lo)/(hi − lo)``). :func:`condition` puts a
record on a uniform grid of at most ``max_rate_hz`` (zero-phase low-pass, decimation).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gateway.errors import DataError
from gateway.util.fsutil import check_input_file, read_text

COLUMNS = ("time_s", "deflection_m", "velocity_mps", "duty_cycle", "force_n")
OPTIONAL = ("velocity_mps",)
#: the units a signal may be given in, as factors to SI
UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "ms": 1e-3},
    "deflection": {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "in": 0.0254},
    "velocity": {"m/s": 1.0, "mm/s": 1e-3, "cm/s": 1e-2, "in/s": 0.0254},
    "force": {"n": 1.0, "kn": 1e3, "lbf": 4.4482216152605},
}
SIGNAL_COLUMN = {
    "time": "time_s",
    "deflection": "deflection_m",
    "velocity": "velocity_mps",
    "force": "force_n",
}
#: a record's file is read whole: larger than this is refused unread
MAX_RECORD_BYTES = 512 << 20
MIN_SAMPLES = 50


@dataclass
class Record:
    """A record in SI units: time, deflection, velocity, command (0..1), force (or None)."""

    time_s: np.ndarray
    x: np.ndarray
    v: np.ndarray
    u: np.ndarray
    f: np.ndarray | None
    source: str
    differentiated: bool = False
    header: list[str] | None = None  #: the file's header and rows as text (``predict``)
    rows: list[list[str]] | None = None

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def dt(self) -> np.ndarray:
        return np.diff(self.time_s)

    @property
    def rate_hz(self) -> float:
        return 1.0 / float(np.median(self.dt))

    def part(self, sel: slice) -> Record:
        f = None if self.f is None else self.f[sel]
        return replace(
            self, time_s=self.time_s[sel], x=self.x[sel], v=self.v[sel], u=self.u[sel], f=f
        )


def parse_mapping(items: list[str] | None, what: str) -> dict[str, str]:
    """``a=b,c=d`` (repeatable) as a dict; DataError naming the option on a bad item."""
    out: dict[str, str] = {}
    for item in items or []:
        for part in item.split(","):
            key, sep, value = part.partition("=")
            if not sep or not key.strip() or not value.strip():
                raise DataError(f"{what} {part!r}: expected NAME=VALUE")
            out[key.strip()] = value.strip()
    return out


def parse_units(items: list[str] | None) -> dict[str, float]:
    """``--units deflection=mm,force=lbf`` as factors to SI, per signal."""
    factors = {}
    for signal, unit in parse_mapping(items, "--units").items():
        if signal not in UNITS:
            raise DataError(
                f"--units {signal}={unit}: unknown signal (expected one of {', '.join(UNITS)})"
            )
        table = UNITS[signal]
        if unit.lower() not in table:
            raise DataError(
                f"--units {signal}={unit}: unknown unit (expected one of {', '.join(table)})"
            )
        factors[signal] = table[unit.lower()]
    return factors


def parse_range(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lo, hi = (float(p) for p in text.split(","))
    except ValueError:
        raise DataError(f"--command-range {text!r}: expected LO,HI (e.g. 0,5)") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise DataError(f"--command-range {text!r}: expected finite LO < HI")
    return lo, hi


def _header(
    text: str, source: str, columns: Mapping[str, str], need: tuple[str, ...]
) -> tuple[list[str], list[str], dict[str, int]]:
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise DataError(f"{source}: empty file (expected a header row with {', '.join(need)})")
    names = [h.strip() for h in next(csv.reader([lines[0]]))]
    unknown = sorted(set(columns) - set(COLUMNS))
    if unknown:
        raise DataError(
            f"--column {unknown[0]}=…: unknown column (expected one of {', '.join(COLUMNS)})"
        )
    index = {}
    for col in need:
        name = columns.get(col, col)
        if names.count(name) > 1:
            raise DataError(f"{source} line 1: column {name!r} appears twice")
        if name in names:
            index[col] = names.index(name)
        elif col not in OPTIONAL:
            shown = ", ".join(repr(n) for n in names[:20])
            raise DataError(f"{source}: missing column {name!r} (header has {shown})")
    return lines, names, index


def read_columns(
    path: str | Path, need: tuple[str, ...], columns: Mapping[str, str]
) -> tuple[dict[str, np.ndarray], list[str], list[list[str]]]:
    """The numeric columns ``need`` of a CSV (by header name, ``columns`` mapping ours to
    the file's), the header and the rows as text; DataError naming line and column."""
    source = str(path)
    check_input_file(path, DataError, "record", limit=MAX_RECORD_BYTES)
    lines, names, index = _header(
        read_text(path, DataError, "record", limit=MAX_RECORD_BYTES), source, columns, need
    )
    rows: list[list[str]] = []
    numbers: list[int] = []
    values: dict[str, list[float]] = {c: [] for c in index}
    for line, row in enumerate(csv.reader(lines[1:]), start=2):
        if not row or all(not c.strip() for c in row):
            continue
        for col, i in index.items():
            name = columns.get(col, col)
            if i >= len(row):
                raise DataError(f"{source} line {line}: column {name!r} is missing")
            cell = row[i].strip()
            try:  # ASCII decimals: float() also takes 1_000 and other scripts' digits
                if not cell.isascii() or "_" in cell:
                    raise ValueError(cell)
                value = float(cell)
            except ValueError:
                raise DataError(
                    f"{source} line {line}, column {name!r}: {cell[:40]!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise DataError(f"{source} line {line}, column {name!r}: {cell!r} is not finite")
            values[col].append(value)
        rows.append(row)
        numbers.append(line)
    data = {c: np.asarray(v, float) for c, v in values.items()}
    data["_line"] = np.asarray(numbers, dtype=np.int64)
    return data, names, rows


def read_record(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    units: Mapping[str, float] | None = None,
    command_range: tuple[float, float] | None = None,
    force: bool = True,
) -> Record:
    """Read and check a record (see the module's docstring); DataError on an unusable one."""
    columns, units = dict(columns or {}), dict(units or {})
    need = tuple(c for c in COLUMNS if force or c != "force_n")
    data, header, rows = read_columns(path, need, columns)
    source = str(path)
    n = len(data["time_s"])
    if n < MIN_SAMPLES:
        raise DataError(f"{source}: {n} data rows: a record needs {MIN_SAMPLES} or more")
    lines = data["_line"]
    t = data["time_s"] * units.get("time", 1.0)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise DataError(
            f"{source} line {lines[k]}, column {columns.get('time_s', 'time_s')!r}: "
            f"{float(t[k])!r} is not after the previous row's {float(t[k - 1])!r} (time must "
            "increase)"
        )
    u = data["duty_cycle"]
    if command_range is not None:
        lo, hi = command_range
        u = (u - lo) / (hi - lo)
    out = np.flatnonzero((u < -1e-9) | (u > 1 + 1e-9))
    if out.size:
        k = int(out[0])
        span = (
            f"the --command-range {command_range[0]:g},{command_range[1]:g}"
            if (command_range)
            else "[0, 1] (a command in volts: give --command-range LO,HI)"
        )
        raise DataError(
            f"{source} line {lines[k]}, column {columns.get('duty_cycle', 'duty_cycle')!r}: "
            f"{float(data['duty_cycle'][k])!r} is outside {span}"
        )
    x = data["deflection_m"] * units.get("deflection", 1.0)
    f = data["force_n"] * units.get("force", 1.0) if force else None
    rec = Record(t, x, np.zeros(n), np.clip(u, 0.0, 1.0), f, source, header=header, rows=rows)
    if "velocity_mps" in data:
        rec.v = data["velocity_mps"] * units.get("velocity", 1.0)
    else:
        rec.v = differentiate(t, x)
        rec.differentiated = True
    return rec


def differentiate(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """ẋ by a Savitzky–Golay derivative (cubic, a window of about 6 ms: flat to well past
    a dyno's 50 Hz band) on the uniform grid the record is on (resampled if it is not)."""
    import scipy.signal

    dt = float(np.median(np.diff(t)))
    uniform = np.ptp(np.diff(t)) <= 1e-6 * dt
    grid = t if uniform else np.arange(t[0], t[-1] + 0.5 * dt, dt)
    xg = x if uniform else np.interp(grid, t, x)
    window = max(7, round(0.006 / dt) | 1)
    window = min(window, len(xg) if len(xg) % 2 else len(xg) - 1)  # odd, within the record
    v = scipy.signal.savgol_filter(xg, window, 3, deriv=1, delta=dt, mode="interp")
    return np.asarray(v if uniform else np.interp(t, grid, v))


def condition(rec: Record, max_rate_hz: float = 2000.0) -> Record:
    """The record on a uniform grid at most ``max_rate_hz``: resampled (linear) where the
    steps vary, low-passed (zero-phase Butterworth at 0.8 of the new Nyquist) and
    decimated by a whole factor where it is faster."""
    import scipy.signal

    dt = float(np.median(rec.dt))
    t = rec.time_s
    sig = {"x": rec.x, "v": rec.v, "u": rec.u}
    if rec.f is not None:
        sig["f"] = rec.f
    if np.ptp(rec.dt) > 1e-6 * dt:
        grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
        sig = {k: np.interp(grid, t, s) for k, s in sig.items()}
        t = grid
    factor = max(1, math.ceil((1.0 / dt) / max_rate_hz - 1e-9))
    if factor > 1:
        sos = scipy.signal.butter(6, 0.8 / factor, output="sos")
        sig = {
            k: (s if k == "u" else scipy.signal.sosfiltfilt(sos, s))[::factor]
            for k, s in sig.items()
        }
        t = t[::factor]
    return Record(t, sig["x"], sig["v"], sig["u"], sig.get("f"), rec.source, rec.differentiated)
