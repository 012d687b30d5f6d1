"""The discrete-time form every observer runs in, the conversions into it and its error
dynamics.

Every observer, whatever method designed it, runs in one predict–correct form at the
sample time T of its file (``docs/observer-file.md``)::

    correct   x̂ₖ    = x̂ₖ⁻ + M (yₖ − C x̂ₖ⁻)
    output    F̂ₖ    = H x̂ₖ
    predict   x̂ₖ₊₁⁻ = F x̂ₖ + G yₖ + B_Φ uₖ tanh(Γ x̂ₖ)

A filter designed in discrete time has ``F = Ad``, ``B_Φ = Bd`` (exact ZOH of the plant) and
``G = 0`` (:func:`filter_to_runtime`); a continuous-time observer
``x̂̇ = A x̂ + L (y − C x̂) + B Φ`` is run through the exact ZOH discretization of its own
dynamics (:func:`continuous_to_runtime`: ``M = 0``, ``F = e^{(A−LC)T}``, ``G`` and ``B_Φ``
its input integrals), so both are compared on the same footing.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from gateway.model import NSTATES, EstimationModel, QuarterCar, zoh
from gateway.util.arrays import FloatArray

#: Duty-cycle grid on which the load-time stability check evaluates the error dynamics.
STABILITY_GRID = 21


def error_dynamics(matrices: dict[str, np.ndarray], theta: float) -> FloatArray:
    """The observer's homogeneous dynamics at one sector value θ = u·tanh′ ∈ [0, u_max]:
    ``x̂ₖ₊₁⁻ = (F + θ B_Φ Γ)(I − M C) x̂ₖ⁻ + …``, the error dynamics of every method."""
    n = matrices["F"].shape[0]
    return cast(
        FloatArray,
        (matrices["F"] + theta * matrices["B_phi"] @ matrices["Gamma"])
        @ (np.eye(n) - matrices["M"] @ matrices["C"]),
    )


def stability_margin(matrices: dict[str, np.ndarray], u_max: float) -> tuple[float, float]:
    """Largest spectral radius of :func:`error_dynamics` over a grid of θ ∈ [0, u_max],
    and the θ where it occurs."""
    worst, where = 0.0, 0.0
    for theta in np.linspace(0.0, u_max, STABILITY_GRID if u_max > 0 else 1):
        rho = float(np.max(np.abs(np.linalg.eigvals(error_dynamics(matrices, float(theta))))))
        if rho > worst:
            worst, where = rho, float(theta)
    return worst, where


def continuous_to_runtime(model: QuarterCar, L: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """Exact ZOH of ``x̂̇ = (A − LC) x̂ + L y + B Φ`` into the runtime's predict–correct form."""
    F, G, B_phi = zoh(model.A - L @ model.C, np.hstack([L, model.B]), dt, split=(2, 1))
    return {
        "F": F,
        "G": G,
        "B_phi": B_phi,
        "M": np.zeros((NSTATES, 2)),
        "C": model.C,
        "Gamma": model.Gamma,
        "H": model.H,
    }


def filter_to_runtime(est: EstimationModel, M: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """A discrete filter's gain M into the runtime form (F = Ad, B_Φ = Bd, G = 0)."""
    Ad, Bd, _ = est.discretize(dt)
    return {
        "F": Ad,
        "G": np.zeros((est.nstates, 2)),
        "B_phi": Bd,
        "M": M,
        "C": est.C,
        "Gamma": est.Gamma,
        "H": est.H,
    }
