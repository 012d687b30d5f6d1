"""Figures of merit for a force estimate."""

from __future__ import annotations

import math

import numpy as np


def nrmse(
    estimate: np.ndarray,
    truth: np.ndarray,
    time_s: np.ndarray | None = None,
    *,
    skip_s: float = 0.5,
) -> float:
    """Normalised RMS error ``rms(F̂ − F) / (max F − min F)`` after the first ``skip_s``.

    The paper's Table 3 figure; ``skip_s`` leaves out the observer's initial transient.
    """
    estimate, truth = np.asarray(estimate, float), np.asarray(truth, float)
    if time_s is not None:
        keep = np.asarray(time_s) >= np.asarray(time_s)[0] + skip_s
        estimate, truth = estimate[keep], truth[keep]
    span = float(truth.max() - truth.min())
    if span <= 0.0:
        raise ValueError("the true force is constant: NRMSE is undefined")
    return float(np.sqrt(np.mean((estimate - truth) ** 2)) / span)


class RunningNrmse:
    """:func:`nrmse` accumulated chunk by chunk, in constant memory.

    ``rms(F̂ − F) / (max F − min F)`` over the samples after the first ``skip_s`` of the run.
    """

    def __init__(self, sample_rate_hz: float | None = None, *, skip_s: float = 0.5) -> None:
        self.skip_s = skip_s
        self._t0: float | None = None
        self._sum_sq = 0.0
        self._count = 0
        self._lo = math.inf
        self._hi = -math.inf

    def update(self, time_s: np.ndarray, estimate: np.ndarray, truth: np.ndarray) -> None:
        time_s = np.asarray(time_s, float)
        if not len(time_s):
            return
        if self._t0 is None:
            self._t0 = float(time_s[0])
        keep = time_s >= self._t0 + self.skip_s
        if not keep.any():
            return
        e, f = np.asarray(estimate, float)[keep], np.asarray(truth, float)[keep]
        self._sum_sq += float(np.dot(e - f, e - f))
        self._count += len(f)
        self._lo = min(self._lo, float(f.min()))
        self._hi = max(self._hi, float(f.max()))

    def value(self) -> float | None:
        """The NRMSE, or None when there is no sample after ``skip_s`` or the truth is constant."""
        if not self._count or self._hi <= self._lo:
            return None
        return math.sqrt(self._sum_sq / self._count) / (self._hi - self._lo)
