"""A gain switched on loss: the observer's correction after missing samples, from the
error covariance the gap leaves.

The designed gain M is right for a filter that sees every sample; after a gap its error
covariance has grown, and M corrects that error only at the pace of the slow error poles
(≈ 0.994 a sample: velocities integrated from accelerations lose the gap's increment for
good). With the design's own noise model (the observer file's ``design``: road-velocity
and ER-force-rate PSDs, body-force rms and bandwidth, sensor noise; ``W``, ``V`` by the
exact Van Loan discretization), the gap is propagated and the samples after it are
corrected with the Kalman gain of the propagated covariance (the first always, the next
while it is larger than
``RETURN_FACTOR`` times the designed filter's steady state ``P̄`` (in trace), with M after
that; P follows the gain in use until it is back at P̄ (then nothing is computed)::

    gap (n samples)   P ← F P Fᵀ + W                       (the observer predicts: skip)
    each sample       P⁻ = F P Fᵀ + W,  K = P⁻ Cᵀ (C P⁻ Cᵀ + V)⁻¹ after the gap and while
                      tr P > r·tr P̄, else M,
                      x̂ = x̂⁻ + K (y − C x̂⁻),   P = (I − K C) P⁻ (I − K C)ᵀ + K V Kᵀ
    P̄ = (I − M C)(F P̄ Fᵀ + W)(I − M C)ᵀ + M V Mᵀ

Measured (``bench/faults.py``, ISO C): ×2.5 the loss-free NRMSE at 10 % random loss and
×2.7 at 30 %, against ×5.3 and ×17 with interpolated steps; at 1 % interpolation is
better (×1.5 against ×1.8), so the gateway interpolates single short gaps while losses
are rare and switches the gain when they are not (``gateway.daemon``). Observer files
without that noise model, or with another state layout, get interpolation and prediction
only (:func:`loss_gain` returns None).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg

from gateway.model import QuarterCar, estimation_model

RETURN_FACTOR = 1.5
_DESIGN_KEYS = ("road_velocity_psd", "er_force_psd", "body_force_rms", "body_force_bandwidth",
                "noise_rms_mps2")


class LossGain:
    """The covariance bookkeeping of one corner's observer across gaps."""

    def __init__(self, F: np.ndarray, C: np.ndarray, M: np.ndarray, W: np.ndarray,
                 V: np.ndarray) -> None:
        n = F.shape[0]
        self.F, self.C, self.M, self.W, self.V = F, C, M, W, V
        Ae = (np.eye(n) - M @ C)
        self.P_bar = scipy.linalg.solve_discrete_lyapunov(Ae @ F, Ae @ W @ Ae.T + M @ V @ M.T)
        self._limit = RETURN_FACTOR * float(np.trace(self.P_bar))
        self._tol = 1e-3 * float(np.abs(self.P_bar).max())
        self._I = np.eye(n)
        self.P: np.ndarray | None = None        #: None: P̄, the designed gain in use
        self._after_gap = False

    @property
    def active(self) -> bool:
        return self.P is not None

    def reset(self) -> None:
        self.P = None
        self._after_gap = False

    def gap(self, n: int) -> None:
        """``n`` samples missing (the observer predicted over them)."""
        P = self.P_bar if self.P is None else self.P
        F, W = self.F, self.W
        for _ in range(n):
            P = F @ P @ F.T + W
        self.P = P
        self._after_gap = True

    def gain(self) -> np.ndarray | None:
        """The gain for this sample: the Kalman gain on the sample after a gap and while
        tr P > RETURN_FACTOR · tr P̄, else None (the designed M); P follows whichever gain
        is used, until it is P̄ again."""
        P = self.P
        if P is None:
            return None
        F, C, V = self.F, self.C, self.V
        Pp = F @ P @ F.T + self.W
        if self._after_gap or float(np.trace(P)) > self._limit:
            self._after_gap = False
            K = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + V)
            gain: np.ndarray | None = K
        else:
            K, gain = self.M, None
        IK = self._I - K @ C
        P = IK @ Pp @ IK.T + K @ V @ K.T
        self.P = None if np.abs(P - self.P_bar).max() <= self._tol else P
        return gain


def loss_gain(spec: Any) -> LossGain | None:
    """The :class:`LossGain` of an observer file, or None if its design lacks the noise
    model or its states are not the estimation model's (then gaps are bridged by
    interpolation and prediction only)."""
    d = getattr(spec, "design", None) or {}
    m = spec.matrices
    if any(k not in d for k in _DESIGN_KEYS) or not np.any(m["M"]) or np.any(m["G"]):
        return None
    try:
        est = estimation_model(QuarterCar(spec.parameters), float(d["body_force_bandwidth"]))
        if est.nstates != spec.nstates or est.E.shape[1] != 3:
            return None
        noise = np.asarray(d["noise_rms_mps2"], dtype=float).reshape(-1)
        if noise.size == 1:
            noise = np.repeat(noise, 2)
        Qc = np.diag([float(d["road_velocity_psd"]), float(d["er_force_psd"]),
                      2.0 * float(d["body_force_bandwidth"]) * float(d["body_force_rms"]) ** 2])
        T = 1.0 / spec.sample_rate_hz
        n = est.nstates
        vl = np.zeros((2 * n, 2 * n))                     # Van Loan: W = ∫ e^{Aτ} E Q Eᵀ e^{Aᵀτ}
        vl[:n, :n] = -est.A
        vl[:n, n:] = est.E @ Qc @ est.E.T
        vl[n:, n:] = est.A.T
        ev = scipy.linalg.expm(vl * T)
        W = ev[n:, n:].T @ ev[:n, n:]
        W = 0.5 * (W + W.T)
        V = np.diag(noise ** 2)
        F = m["F"]
        if not (np.all(np.isfinite(W)) and np.allclose(F, ev[n:, n:].T, rtol=1e-6, atol=1e-9)):
            return None
        return LossGain(F, m["C"], m["M"], W, V)
    except (ValueError, np.linalg.LinAlgError, KeyError, TypeError):
        return None


def corrected(obs: Any, K: np.ndarray, M: np.ndarray, duty_cycle: float) -> None:
    """Turn the step the observer just took with M into one with K: x̂ ← x̂ + (K − M) ν, and
    its prediction moved with it (the linear part by F, the nonlinearity re-evaluated)."""
    dx = (K - M) @ obs.innovation
    x_old = obs.x
    x = x_old + dx
    obs.x_prior = (obs.x_prior + obs.F @ dx
                   + obs.B_phi * (duty_cycle * (math.tanh(float(obs.Gamma @ x))
                                                - math.tanh(float(obs.Gamma @ x_old)))))
    obs.x = x
