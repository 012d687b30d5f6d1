"""Mean-square stability of an observer's error under random measurement loss.

With the update missing at each sample with probability p (independent, Bernoulli) and the
model's prediction bridging it (``Observer.skip``), the error of any observer file evolves
as (``gateway.observer.form.error_dynamics``, θ = u·tanh′ ∈ [0, u_max] the mean-value sector)::

    eₖ₊₁ = A_θ (I − γₖ M C) eₖ,   P(γₖ = 0) = p,   A_θ = F + θ B_Φ Γ

and its second moment ``X = E e eᵀ`` as ``X⁺ = (1 − p) A₁ X A₁ᵀ + p A₀ X A₀ᵀ`` with
``A₁ = A_θ (I − M C)`` (an update) and ``A₀ = A_θ`` (a loss).

* θ fixed (:func:`ms_radius`): mean-square stable iff the spectral radius of the operator,
  ``ρ((1 − p) A₁ ⊗ A₁ + p A₀ ⊗ A₀)``, is below 1 (numpy only);
* any sequence of θ in [0, u_max] (:func:`certify`): a common ``P ≻ 0`` with
  ``(1 − p) A₁ᵀ P A₁ + p A₀ᵀ P A₀ ≺ P`` at both θ vertices. By a Schur complement the
  condition is an LMI affine in (A₁, A₀), and both are affine in θ, so the vertices
  cover the whole interval. Solved with cvxpy/Clarabel in coordinates where the lossless
  condition holds with P = I, then checked after the solve in the file's coordinates.

:func:`max_loss_rate` bisects on p. ``python -m design.intermittent [OBSERVER.json]``
prints, for each gain of the file (every member of an adaptation bank), the largest p
certified and the radius of the fixed-θ check at it.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from typing import cast

import numpy as np
import scipy.linalg

from gateway.observer import ObserverFile, error_dynamics
from gateway.util.arrays import FloatArray

THETA_GRID = 21


def _pair(matrices: dict[str, np.ndarray], theta: float) -> tuple[np.ndarray, np.ndarray]:
    """(A₁, A₀): the error's transition with an update and with a loss, at θ."""
    m = matrices
    A1 = error_dynamics(m, theta)
    A0 = m["F"] + theta * m["B_phi"] @ m["Gamma"]
    return A1, A0


def ms_radius(matrices: dict[str, np.ndarray], p: float, u_max: float) -> float:
    """Largest spectral radius of the second-moment operator over a grid of fixed θ in
    [0, u_max]: below 1 ⇔ mean-square stable at loss rate p for every constant θ."""
    worst = 0.0
    for theta in np.linspace(0.0, u_max, THETA_GRID if u_max > 0 else 1):
        A1, A0 = _pair(matrices, float(theta))
        op = (1.0 - p) * np.kron(A1, A1) + p * np.kron(A0, A0)
        worst = max(worst, float(np.max(np.abs(np.linalg.eigvals(op)))))
    return worst


@dataclass(frozen=True)
class Certificate:
    """A common Lyapunov matrix for loss rate ``p`` over θ ∈ [0, u_max]."""

    p: float
    u_max: float
    P: np.ndarray  #: in the file's coordinates
    margin: float  #: the relative decrease of E eᵀPe a sample (> 0: stable)
    verified: bool


def _scaling(matrices: dict[str, np.ndarray], u_max: float) -> np.ndarray:
    """T with Tᵀ X T = I, X the sum of the lossless Lyapunov matrices at the two θ vertices
    (``A₁ᵀ X A₁ − X = −I``): coordinates where the problem is well scaled."""
    n = matrices["F"].shape[0]
    X = np.zeros((n, n))
    for theta in (0.0, u_max) if u_max > 0 else (0.0,):
        A1, _ = _pair(matrices, theta)
        X += scipy.linalg.solve_discrete_lyapunov(A1.T, np.eye(n))
    X = 0.5 * (X + X.T)
    w, V = np.linalg.eigh(X)
    return cast(FloatArray, V @ np.diag(w**-0.5))


def _check(matrices: dict[str, np.ndarray], p: float, u_max: float, P: np.ndarray) -> float:
    """The certificate checked after the solve, in the file's coordinates: the relative
    decrease min over the vertices of −λmax(P^{-1/2} (Σ pᵢ AᵢᵀPAᵢ − P) P^{-1/2}) (the
    expected ``eᵀPe`` shrinks by at least this fraction a sample); −inf if P is not ≻ 0."""
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    if not np.all(w > 0):
        return -np.inf
    R = V @ np.diag(w**-0.5) @ V.T
    worst = np.inf
    for theta in (0.0, u_max) if u_max > 0 else (0.0,):
        A1, A0 = _pair(matrices, theta)
        L = R @ ((1.0 - p) * A1.T @ P @ A1 + p * A0.T @ P @ A0 - P) @ R
        worst = min(worst, -float(np.max(np.linalg.eigvalsh(0.5 * (L + L.T)))))
    return worst


def certify(
    matrices: dict[str, np.ndarray], p: float, u_max: float, decay: float = 1e-4
) -> Certificate:
    """Search a common P for loss rate p over θ ∈ [0, u_max] with
    ``Σ pᵢ AᵢᵀPAᵢ ≼ (1 − decay·(1 − p)) P`` (cvxpy, Clarabel); the result is checked in the
    file's coordinates (``verified``: P ≻ 0 and the decrease strictly positive)."""
    import cvxpy as cp

    T = _scaling(matrices, u_max)
    Ti = np.linalg.inv(T)
    n = T.shape[0]
    Ps = cp.Variable((n, n), symmetric=True)
    cons = [Ps >> np.eye(n)]
    for theta in (0.0, u_max) if u_max > 0 else (0.0,):
        A1, A0 = (Ti @ A @ T for A in _pair(matrices, theta))
        L = (1.0 - p) * A1.T @ Ps @ A1 + p * A0.T @ Ps @ A0 - (1.0 - decay * (1.0 - p)) * Ps
        cons.append(0.5 * (L + L.T) << 0)
    prob = cp.Problem(cp.Minimize(cp.lambda_max(Ps)), cons)
    nan = np.full((n, n), np.nan)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        return Certificate(p, u_max, nan, -np.inf, False)
    if Ps.value is None:
        return Certificate(p, u_max, nan, -np.inf, False)
    P = Ti.T @ Ps.value @ Ti
    P = 0.5 * (P + P.T)
    margin = _check(matrices, p, u_max, P)
    return Certificate(p, u_max, P, margin, bool(margin > 0))


def max_loss_rate(
    matrices: dict[str, np.ndarray],
    u_max: float,
    *,
    lo: float = 0.0,
    hi: float = 0.99,
    steps: int = 8,
) -> tuple[float, Certificate | None]:
    """The largest loss rate (to 1/2^steps of [lo, hi]) with a verified certificate."""
    best: Certificate | None = None
    if not certify(matrices, lo, u_max).verified:
        return float("nan"), None
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        c = certify(matrices, mid, u_max)
        if c.verified:
            lo, best = mid, c
        else:
            hi = mid
    return lo, best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("observer", nargs="?", help="observer file (default: the shipped one)")
    ap.add_argument("--members", type=int, default=None, help="only the first N gains")
    args = ap.parse_args(argv)
    spec = ObserverFile.load(args.observer)
    gains = [(spec.parameters, spec.matrices)] if not spec.members else spec.members
    u_max = spec.u_max
    print(
        f"{'ms kg':>6s} {'c0 N·s/m':>9s} {'p certified':>12s} {'margin':>9s} "
        f"{'ρ fixed θ at p':>15s} {'ρ at p = 0.3':>13s}"
    )
    for params, m in gains[: args.members]:
        p, cert = max_loss_rate(m, u_max)
        print(
            f"{params.ms:6.3f} {params.c0:9.2f} {p:12.3f} "
            f"{(cert.margin if cert else float('nan')):9.2e} "
            f"{ms_radius(m, p, u_max):15.6f} {ms_radius(m, 0.3, u_max):13.6f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
