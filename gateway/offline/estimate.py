"""Offline estimation over recorded samples: rate checks, gap bridging, output columns.

:func:`estimate` takes all samples at once; :class:`StreamingEstimator` takes them chunk
by chunk (``estimate`` of a CSV of any length in bounded memory) with the same result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from gateway.errors import DataError
from gateway.observer import Observer, ObserverFile
from gateway.offline.csvread import Samples
from gateway.util.tables import dataframe

#: A sample period may stray this far (fraction of T) from a whole number of periods.
JITTER = 0.25
#: The median sample rate must match the observer's to within this fraction.
RATE_TOLERANCE = 0.01
#: The longest gap bridged by prediction: past it the estimate means nothing, and bridging
#: takes one step per missing sample (a clock jump of days would run for hours).
MAX_GAP_S = 60.0


@dataclass
class Estimate:
    """The observer's estimate over recorded samples: a row per sample."""

    time_s: np.ndarray
    force_n: np.ndarray
    states: np.ndarray
    bridged: int  #: missing samples propagated over
    state_names: tuple[str, ...]
    #: per row: an input acceleration outside the DBC's range (None: all within)
    saturated: np.ndarray | None = None

    def names(self) -> list[str]:
        """The output columns of ``damper-gateway estimate``, in order: the bank's
        ``aux_*`` states left out (each member's own sensor states or zero padding, a
        different quantity for each member: nothing a column can name), then the
        saturated flag."""
        return [*_HEAD_COLUMNS, *(self.state_names[j] for j in self._tail()), SATURATED_COLUMN]

    def _tail(self) -> list[int]:
        """The states after x̂₅ that are output: all but ``aux_*``."""
        names = self.state_names
        return [j for j in range(5, len(names)) if not names[j].startswith("aux_")]

    def columns(self) -> dict[str, np.ndarray]:
        """The output table of ``damper-gateway estimate``, column by column."""
        table = self.table()
        return {name: table[:, j] for j, name in enumerate(self.names())}

    def to_dataframe(self) -> Any:
        """:meth:`columns` as a :class:`pandas.DataFrame` (needs pandas)."""
        return dataframe(self.columns())

    def table(self) -> np.ndarray:
        """The output table as one block, columns as :meth:`names`: time, F̂, x̂₁,
        x̂₂ − x̂₄ (the deflection velocity), x̂₂, x̂₄, x̂₃, then x̂₅ … but ``aux_*``, and
        the saturated flag (0 or 1)."""
        x = self.states
        n, ns = x.shape
        tail = self._tail() if len(self.state_names) == ns else list(range(5, ns))
        out = np.empty((n, 9 + len(tail)))
        out[:, 0] = self.time_s
        out[:, 1] = self.force_n
        out[:, 2] = x[:, 0]
        np.subtract(x[:, 1], x[:, 3], out=out[:, 3])
        out[:, 4] = x[:, 1]
        out[:, 5] = x[:, 3]
        out[:, 6] = x[:, 2]
        out[:, 7] = x[:, 4]
        if tail == list(range(5, ns)):
            out[:, 8:-1] = x[:, 5:]
        elif tail:
            out[:, 8:-1] = x[:, tail]
        out[:, -1] = 0.0 if self.saturated is None else self.saturated
        return out


_HEAD_COLUMNS = (
    "time_s",
    "damper_force_n",
    "deflection_m",
    "deflection_velocity_mps",
    "sprung_velocity_mps",
    "unsprung_velocity_mps",
    "tyre_deflection_m",
    "er_force_n",
)
#: the output's last column: 1 where an input acceleration is outside the DBC's range
SATURATED_COLUMN = "saturated"


def _rate_error(source: str, rate: float, observer_file: ObserverFile) -> DataError:
    return DataError(
        f"{source}: sampled at {rate:.6g} Hz, but the observer was "
        f"designed for {observer_file.sample_rate_hz:g} Hz (design one with "
        f"'damper-gateway design --rate {rate:.0f}')"
    )


def _periods(
    dt: np.ndarray, samples: Samples, offset: int, rate: float, observer_file: ObserverFile
) -> np.ndarray:
    """Whole observer periods per step ``dt``; DataError naming the line of a bad one.

    ``dt[i]`` is the step into sample ``i + offset`` of ``samples``.
    """
    T = observer_file.sample_time_s
    long = np.flatnonzero(dt > MAX_GAP_S)
    if long.size:
        i = int(long[0])
        raise DataError(
            f"{samples.source} line {samples.line(i + offset)}, column 'time_s': a gap of "
            f"{dt[i]:.6g} s since the previous row (about {dt[i] / T - 1:.3g} missing samples); "
            f"gaps of more than {MAX_GAP_S:g} s are not bridged: split the file there"
        )
    periods = np.rint(dt / T).astype(np.int64)
    bad = np.flatnonzero((periods < 1) | (np.abs(dt - periods * T) > JITTER * T))
    if bad.size:
        i = int(bad[0])
        raise DataError(
            f"{samples.source} line {samples.line(i + offset)}, column 'time_s': "
            f"step of {dt[i] * 1e3:.6g} ms is not a whole number of the observer's "
            f"{T * 1e3:g} ms periods (input at {rate:.6g} Hz, observer at "
            f"{observer_file.sample_rate_hz:g} Hz)"
        )
    return cast(np.ndarray, periods)


def check_rate(samples: Samples, observer_file: ObserverFile) -> np.ndarray:
    """Number of observer periods between consecutive samples; DataError if they do not fit."""
    if len(samples) < 2:
        return np.zeros(0, dtype=int)
    dt = np.diff(samples.time_s)
    rate = 1.0 / float(np.median(dt))
    if abs(rate - observer_file.sample_rate_hz) > RATE_TOLERANCE * observer_file.sample_rate_hz:
        raise _rate_error(samples.source, rate, observer_file)
    return _periods(dt, samples, 1, rate, observer_file)


class StreamingEstimator:
    """The observer over consecutive chunks of samples, gaps bridged across chunk boundaries.

    The sample rate is checked on the first chunk of two samples or more (its median step
    against the observer's period), every step after that against whole periods. Row k of
    the output uses samples 0..k only; a step of m > 1 periods is bridged by m − 1
    prediction-only steps with the duty cycle of the sample before the gap held.
    """

    def __init__(self, observer_file: ObserverFile) -> None:
        self.observer_file = observer_file
        self.observer = Observer(observer_file)
        self.bridged = 0
        self.samples = 0
        self.saturated = 0  #: samples with an acceleration outside the DBC's range
        self._rate: float | None = None
        self._last: tuple[float, float] | None = None  # time and duty of the last sample

    def feed(self, samples: Samples) -> Estimate:
        """Estimate over the next chunk; raises :class:`DataError` on a step that does not fit."""
        n = len(samples)
        t, u = samples.time_s, samples.duty_cycle
        if self._last is None:
            dt = np.diff(t)
            offset = 1
        else:
            dt = np.diff(t, prepend=self._last[0])
            offset = 0
        if self._rate is None and dt.size:
            rate = 1.0 / float(np.median(dt))
            if (
                abs(rate - self.observer_file.sample_rate_hz)
                > RATE_TOLERANCE * self.observer_file.sample_rate_hz
            ):
                raise _rate_error(samples.source, rate, self.observer_file)
            self._rate = rate
        periods = (
            _periods(dt, samples, offset, self._rate, self.observer_file)
            if dt.size and self._rate is not None
            else np.zeros(0, dtype=np.int64)
        )
        # gaps[j]: sample index that follows a gap of periods[...] - 1 missing samples
        gap_at = np.flatnonzero(periods > 1) + offset
        obs = self.observer
        states = np.empty((n, self.observer_file.nstates))
        force = np.empty(n)
        start = 0
        for gap in gap_at:
            g = int(gap)
            if g > start:
                force[start:g], states[start:g] = obs.run(samples.accel[start:g], u[start:g])
            if g > 0:
                held = float(u[g - 1])
            else:  # a gap before a chunk's first sample: there was an earlier chunk (offset 0)
                assert self._last is not None
                held = self._last[1]
            missing = int(periods[g - offset]) - 1
            for _ in range(missing):
                obs.skip(held)
            self.bridged += missing
            start = g
        if start < n:
            force[start:], states[start:] = obs.run(samples.accel[start:], u[start:])
        self._last = (float(t[-1]), float(u[-1])) if n else self._last
        self.samples += n
        if samples.saturated is not None:
            self.saturated += int(np.count_nonzero(samples.saturated))
        return Estimate(
            t, force, states, self.bridged, self.observer_file.state_names, samples.saturated
        )


def estimate(samples: Samples, observer_file: ObserverFile) -> Estimate:
    """Run the observer over ``samples``; row k uses samples 0..k only.

    A step of m > 1 periods (lost samples) is bridged by m − 1 prediction-only steps with
    the duty cycle held, as the daemon does on the bus.
    """
    check_rate(samples, observer_file)
    return StreamingEstimator(observer_file).feed(samples)
