"""Figures of merit for a force estimate."""

from __future__ import annotations

import numpy as np


def nrmse(estimate: np.ndarray, truth: np.ndarray, time_s: np.ndarray | None = None,
          *, skip_s: float = 0.5) -> float:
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
