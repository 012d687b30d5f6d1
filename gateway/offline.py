"""Offline estimation over recorded samples: rate checks, gap bridging, output columns."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.csvio import Samples
from gateway.errors import DataError
from gateway.observer import Observer, ObserverFile

#: A sample period may stray this far (fraction of T) from a whole number of periods.
JITTER = 0.25
#: The median sample rate must match the observer's to within this fraction.
RATE_TOLERANCE = 0.01


@dataclass
class Estimate:
    time_s: np.ndarray
    force_n: np.ndarray
    states: np.ndarray
    bridged: int                    #: missing samples propagated over
    state_names: tuple[str, ...]

    def columns(self) -> dict[str, np.ndarray]:
        """The output table of ``damper-gateway estimate``."""
        x = self.states
        cols = {"time_s": self.time_s, "damper_force_n": self.force_n,
                "deflection_m": x[:, 0], "deflection_velocity_mps": x[:, 1] - x[:, 3],
                "sprung_velocity_mps": x[:, 1], "unsprung_velocity_mps": x[:, 3],
                "tyre_deflection_m": x[:, 2], "er_force_n": x[:, 4]}
        cols.update({name: x[:, i] for i, name in enumerate(self.state_names[5:], start=5)})
        return cols


def check_rate(samples: Samples, spec: ObserverFile) -> np.ndarray:
    """Number of observer periods between consecutive samples; DataError if they do not fit."""
    T = spec.sample_time_s
    if len(samples) < 2:
        return np.zeros(0, dtype=int)
    dt = np.diff(samples.time_s)
    rate = 1.0 / float(np.median(dt))
    if abs(rate - spec.sample_rate_hz) > RATE_TOLERANCE * spec.sample_rate_hz:
        raise DataError(f"{samples.source}: sampled at {rate:.6g} Hz, but the observer was "
                        f"designed for {spec.sample_rate_hz:g} Hz (design one with "
                        f"'damper-gateway design --rate {rate:.0f}')")
    periods = np.rint(dt / T).astype(int)
    bad = np.flatnonzero((periods < 1) | (np.abs(dt - periods * T) > JITTER * T))
    if bad.size:
        k = int(bad[0]) + 1
        line = int(samples.lines[k]) if samples.lines is not None else k + 2
        raise DataError(f"{samples.source} line {line}, column 'time_s': step of "
                        f"{dt[k - 1] * 1e3:.6g} ms is not a whole number of the observer's "
                        f"{T * 1e3:g} ms periods (input at {rate:.6g} Hz, observer at "
                        f"{spec.sample_rate_hz:g} Hz)")
    return periods


def estimate(samples: Samples, spec: ObserverFile) -> Estimate:
    """Run the observer over ``samples``; row k uses samples 0..k only.

    A step of m > 1 periods (lost samples) is bridged by m − 1 prediction-only steps with
    the duty cycle held, as the daemon does on the bus.
    """
    periods = check_rate(samples, spec)
    obs = Observer(spec)
    n = len(samples)
    states = np.empty((n, spec.nstates))
    force = np.empty(n)
    bridged = 0
    if periods.size == 0 or np.all(periods == 1):
        force, states = obs.run(samples.accel, samples.duty_cycle)
    else:
        start = 0
        gaps = np.flatnonzero(periods > 1)
        for g in gaps:
            force[start:g + 1], states[start:g + 1] = obs.run(samples.accel[start:g + 1],
                                                              samples.duty_cycle[start:g + 1])
            for _ in range(int(periods[g]) - 1):
                obs.skip(float(samples.duty_cycle[g]))
                bridged += 1
            start = g + 1
        force[start:], states[start:] = obs.run(samples.accel[start:], samples.duty_cycle[start:])
    return Estimate(samples.time_s, force, states, bridged, spec.state_names)
