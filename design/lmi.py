"""LMI formulations of the observer design, and their after-the-fact verification.

Discrete-time filter (the project's methods). With the exact ZOH plant
``xₖ₊₁ = Ad xₖ + Bd Φₖ + Ed żrₖ``, ``yₖ = C xₖ + N νₖ`` and the predict–correct observer of
:mod:`gateway.observer.form`, the posterior error ``eₖ = xₖ − x̂ₖ`` obeys::

    eₖ₊₁ = (I − MC)(Ad + θₖ Bd Γ) eₖ + (I − MC) Ed żrₖ − M N νₖ₊₁,    zₖ = H eₖ

because ``u(tanh a − tanh b) = u·tanh'(ξ)·(a − b)`` with ``θ = u·tanh'(ξ) ∈ [0, u_max]``
(the incremental sector of tanh). A common quadratic Lyapunov function at the two vertices
``θ ∈ {0, u_max}`` certifies the error dynamics for every time-varying θ, so for every
duty-cycle sequence in [0, u_max]. With ``Y = P M`` every condition is an LMI in (P, Y):

* pole region ``|λ(A_cl)| < r``:       ``[[r P, P A_cl], [*, r P]] ≻ 0``
* H2 guaranteed cost ``E zᵀz < tr Z``: ``[[P, P A_cl, 0], [*, P, Hᵀ], [*, *, I]] ≻ 0``,
  ``[[Z, (P B_w)ᵀ], [*, P]] ≻ 0``
* H∞ bound ``‖T_zw‖∞ < γ``:            ``[[P, P A_cl, P B_w, 0], [*, P, 0, Hᵀ],
  [*, *, γI, 0], [*, *, *, γI]] ≻ 0``

where ``P A_cl = (P − Y C)(Ad + θ Bd Γ)`` and ``P B_w = [(P − Y C) Ed σ_w, −Y]``. The
problem is solved in balanced coordinates (measurements in units of their noise, inputs in
units of their per-sample rms, states such that the nominal Kalman filter's H2 Lyapunov
matrix is the identity; see :meth:`DiscretePlant.build`), which the congruence leaves
equivalent, and checked afterwards with numpy in the same coordinates: P ≻ 0, every LMI
matrix positive definite with margin, vertex spectral radii, and the H∞ norm on a frequency
grid against γ. A solution failing any check is refused, whatever the solver's status said.

Continuous time (the paper, Theorem 1): ``Ω = AᵀP + PA + YC + CᵀYᵀ + εΓᵀΓ + I``,
``[[Ω, PB, PD1 + YD2], [*, −εI, 0], [*, *, −γ²I]] ≺ 0``, ``L = −P⁻¹Y``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast, overload

import cvxpy as cp
import numpy as np
import scipy.linalg

from gateway.errors import DesignError
from gateway.model import EstimationModel, QuarterCar
from gateway.util.arrays import FloatArray

MARGIN = 1e-6  # strictness asked of every LMI (scaled coordinates)
CHECK_MARGIN = 1e-7  # what the numpy check accepts afterwards
#: What the check on the unscaled plant accepts: the smallest eigenvalue of each matrix with
#: its diagonal made 1 (a congruence of the scaled one, so definite exactly when it is),
#: far above the rounding of forming it (≈ 1e-13 here)
UNSCALED_MARGIN = 1e-10

#: a block of an LMI: a numpy array, or a cvxpy variable or expression (or a float: a
#: scalar variable's value); cvxpy's operators are not annotated
_Matrix = Any


@dataclass
class Check:
    name: str
    value: float
    limit: float
    passed: bool

    def __str__(self) -> str:
        mark = "ok  " if self.passed else "FAIL"
        return f"{mark} {self.name}: {self.value:.4g} (limit {self.limit:.4g})"


@dataclass
class Verification:
    checks: list[Check] = field(default_factory=list)

    def add(self, name: str, value: float, limit: float, passed: bool) -> None:
        self.checks.append(Check(name, float(value), float(limit), bool(passed)))

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def as_dict(self) -> dict[str, dict[str, float | bool]]:
        return {
            c.name: {"value": c.value, "limit": c.limit, "passed": c.passed} for c in self.checks
        }

    def raise_if_failed(self, what: str) -> None:
        bad = self.failures()
        if bad:
            raise DesignError(
                f"{what}: solution refused, verification failed: " + "; ".join(str(c) for c in bad)
            )


@dataclass(frozen=True)
class DiscretePlant:
    """The ZOH plant in scaled coordinates ``x = S x̃``, ``y = N ỹ``, ``żr = σ_w w̃``."""

    Ad: np.ndarray
    Bd: np.ndarray
    Ew: np.ndarray  # road input, per unit rms of the per-sample road velocity
    C: np.ndarray
    Gamma: np.ndarray
    H: np.ndarray
    S: np.ndarray  # state coordinates x = S x̃
    N: np.ndarray  # measurement-noise rms (diagonal)
    dt: float
    force_scale: float  # N: the performance output z = H e / force_scale
    input_names: tuple[str, ...]  # the disturbance channels of B_w, each of unit rms
    #: the same plant unscaled (states in m, m/s, N; measurements in m/s²; force in N):
    #: Ad, Bd, Ew, C, Gamma, H, as the estimation model gives them
    physical: tuple[np.ndarray, ...] = ()

    @classmethod
    def build(
        cls,
        est: EstimationModel,
        dt: float,
        input_psd: tuple[float, ...],
        noise_rms: tuple[float, float],
    ) -> DiscretePlant:
        """``input_psd``: one-sided PSD of each white input of ``est.E`` (road velocity in
        (m/s)²/Hz, ER-force rate error in N²/s, …); ``noise_rms``: m/s² per sensor.

        Coordinates: states scaled by the rms prior error of the nominal (θ = 0) Kalman
        filter, then rotated so that this filter's H2 Lyapunov matrix is the identity;
        the force output is divided by its rms posterior force error. The optimum is then
        near P = I, which the raw problem (entries from 1e-2 to 5e4) is far from.
        """
        if len(input_psd) != est.E.shape[1]:
            raise DesignError(
                f"expected {est.E.shape[1]} input PSDs ({', '.join(est.input_names)}),"
                f" got {len(input_psd)}"
            )
        Ad, Bd, Ed = est.discretize(dt)
        keep = [i for i, q in enumerate(input_psd) if q > 0]
        # per-sample rms of a held white input of one-sided PSD q: sqrt(q / (2 dt))
        Ew = Ed[:, keep] * np.sqrt(np.asarray(input_psd, float)[keep] / (2.0 * dt))
        names = [est.input_names[i] for i in keep] + ["noise_sprung", "noise_unsprung"]
        n = est.nstates
        R = np.diag(np.asarray(noise_rms, float) ** 2)
        M_k, Sigma, prior = kalman_filter(Ad, Ew, est.C, R)
        force_scale = math.sqrt((est.H @ Sigma @ est.H.T).item())
        N, Ni = np.diag(noise_rms), np.diag(1.0 / np.asarray(noise_rms, float))
        S = np.diag(np.sqrt(np.diag(prior)))
        A1, C1, H1 = np.linalg.solve(S, Ad @ S), Ni @ est.C @ S, est.H @ S / force_scale
        Acl = (np.eye(n) - np.linalg.solve(S, M_k @ N) @ C1) @ A1
        Pk = scipy.linalg.solve_discrete_lyapunov(Acl.T, H1.T @ H1 + 1e-3 * np.eye(n))
        w, V = np.linalg.eigh(_sym(Pk))
        S = S @ V @ np.diag(w**-0.5)
        Si = np.linalg.inv(S)
        return cls(
            Si @ Ad @ S,
            Si @ Bd,
            Si @ Ew,
            Ni @ est.C @ S,
            est.Gamma @ S,
            est.H @ S / force_scale,
            S,
            N,
            dt,
            force_scale,
            tuple(names),
            (Ad, Bd, Ew, est.C, est.Gamma, est.H),
        )

    @property
    def n(self) -> int:
        return cast(int, self.Ad.shape[0])

    def A_theta(self, theta: float) -> FloatArray:
        return cast(FloatArray, self.Ad + theta * self.Bd @ self.Gamma)

    def unscale_gain(self, M_scaled: np.ndarray) -> FloatArray:
        """M in physical units: x̂ correction (state units) per m/s² of innovation."""
        return cast(FloatArray, self.S @ M_scaled @ np.linalg.inv(self.N))

    def scale_gain(self, M: np.ndarray) -> np.ndarray:
        return np.linalg.solve(self.S, M @ self.N)

    def closed_loop(self, M_scaled: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """Posterior-error dynamics (A_cl, B_w) at one θ, in scaled coordinates."""
        IMC = np.eye(self.n) - M_scaled @ self.C
        return IMC @ self.A_theta(theta), np.hstack([IMC @ self.Ew, -M_scaled])


def kalman_filter(
    Ad: np.ndarray, Ew: np.ndarray, C: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steady-state Kalman filter (current-estimate form) of ``x⁺ = Ad x + Ew w``, ``y = C x + v``.

    Returns the gain M and the posterior and prior error covariances (unit-variance w,
    cov(v) = R).
    """
    Q = Ew @ Ew.T
    Pp = scipy.linalg.solve_discrete_are(Ad.T, C.T, Q, R)  # prior covariance
    M = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + R)
    Sigma = (np.eye(len(Ad)) - M @ C) @ Pp
    return M, _sym(Sigma), _sym(Pp)


@overload
def _sym(X: np.ndarray) -> FloatArray: ...


@overload
def _sym(X: cp.Expression) -> cp.Expression: ...


def _sym(X: Any) -> Any:
    """Symmetric part (of a numpy array or a cvxpy expression)."""
    return (X + X.T) / 2


def _h2_blocks(
    P: _Matrix, PA: _Matrix, PB: _Matrix, H: np.ndarray, Z: _Matrix
) -> tuple[cp.Expression, cp.Expression]:
    n = P.shape[0]
    lyap = cp.bmat([[P, PA, np.zeros((n, 1))], [PA.T, P, H.T], [np.zeros((1, n)), H, np.eye(1)]])
    return lyap, cp.bmat([[Z, PB.T], [PB, P]])


def _hinf_block(P: _Matrix, PA: _Matrix, PB: _Matrix, H: np.ndarray, g: _Matrix) -> cp.Expression:
    n, m = P.shape[0], PB.shape[1]
    zn, zm = np.zeros((n, 1)), np.zeros((m, 1))
    return cast(
        cp.Expression,
        cp.bmat(
            [
                [P, PA, PB, zn],
                [PA.T, P, np.zeros((n, m)), H.T],
                [PB.T, np.zeros((m, n)), g * np.eye(m), zm],
                [zn.T, H, zm.T, g * np.eye(1)],
            ]
        ),
    )


@dataclass
class FilterDesign:
    """A solved discrete-time design, in physical units, with its verification."""

    M: np.ndarray
    h2_bound: float | None  # rms force error bound (N) for the design road/noise
    gamma: float | None  # H∞ bound of w̃ → force error (N per unit input)
    spectral_radius: float  # max over θ vertices of |λ(A_cl)|
    verification: Verification
    solver_status: str
    P: np.ndarray | None = None  #: the Lyapunov matrix, scaled coordinates
    Z: np.ndarray | None = None  #: H2: the cost matrix, scaled coordinates


#: Clarabel settings tried in turn until one returns a solution (each one is verified).
_SOLVER_ATTEMPTS: tuple[dict[str, float | str], ...] = (
    {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 400},
    {},
    {"static_regularization_constant": 1e-7},
    {
        "direct_solve_method": "qdldl",
        "iterative_refinement_reltol": 1e-14,
        "iterative_refinement_abstol": 1e-14,
    },
)


def _solve(problem: cp.Problem, what: str) -> str:
    """Solve with Clarabel, trying the settings of ``_SOLVER_ATTEMPTS`` in turn.

    cvxpy's "may be inaccurate" warning is silenced: every solution is verified anyway.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        for i, opts in enumerate(_SOLVER_ATTEMPTS):
            try:
                problem.solve(solver=cp.CLARABEL, **opts)
                break
            except cp.error.SolverError as err:
                if i == len(_SOLVER_ATTEMPTS) - 1:
                    raise DesignError(
                        f"{what}: Clarabel failed with every setting tried ({err})"
                    ) from None
    if problem.status in ("infeasible", "infeasible_inaccurate", "unbounded"):
        raise DesignError(f"{what}: the LMIs are {problem.status.replace('_', ' ')}")
    if problem.status is None or problem.variables()[0].value is None:
        raise DesignError(f"{what}: solver returned no solution (status {problem.status})")
    return problem.status


def _value(x: cp.Variable, what: str, name: str) -> np.ndarray:
    """The solved value of ``x``; a :class:`DesignError` if the solver left it without one."""
    if x.value is None:
        raise DesignError(f"{what}: the solver left {name} without a value")
    return x.value


def synthesize_filter(
    plant: DiscretePlant,
    *,
    objective: str = "h2",
    u_max: float = 1.0,
    radius: float = 0.999,
    backoff: float = 0.01,
) -> FilterDesign:
    """Solve for the gain M (objective ``"h2"`` or ``"hinf"``) over θ ∈ [0, u_max].

    Two stages: the optimum, then the most strictly feasible point whose objective is
    within ``backoff`` of it, so that the certificate holds with margin in floating point.
    """
    n = plant.n
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((n, 2))
    PB = cp.hstack([(P - Y @ plant.C) @ plant.Ew, -Y])
    m = PB.shape[1]
    Z = g = None
    if objective == "h2":
        Z = cp.Variable((m, m), symmetric=True)
        target = cp.trace(Z)
    elif objective == "hinf":
        g = cp.Variable()
        target = g
    else:
        raise DesignError(f"unknown objective {objective!r} (expected 'h2' or 'hinf')")

    def constraints(strict: _Matrix) -> list[cp.Constraint]:
        return _filter_constraints(plant, P, Y, PB, Z, g, u_max=u_max, radius=radius, strict=strict)

    what = f"{objective} synthesis"
    first = _solve(cp.Problem(cp.Minimize(target), constraints(MARGIN)), what)
    last = Z if Z is not None else g
    assert last is not None
    variables = (P, Y, last)
    optimum = [_value(v, what, "the optimum").copy() for v in variables]
    status = _back_off(P, target, constraints, backoff, what)
    try:
        return _filter_design(
            plant, P, Y, Z, g, u_max=u_max, radius=radius, what=what, status=status
        )
    except DesignError as err:
        refused = err
        # far from the balanced coordinates' P = I (a full-scale plant with a degenerate
        # damper: P spans 1e5) the back-off's problem is the worse conditioned one; the
        # optimum itself, verified the same way, may stand
        for v, value in zip(variables, optimum, strict=True):
            v.value = value
        try:
            return _filter_design(
                plant,
                P,
                Y,
                Z,
                g,
                u_max=u_max,
                radius=radius,
                what=what,
                status=f"{first} (the optimum; the back-off's point failed its verification)",
            )
        except DesignError:
            raise refused from None


def _filter_constraints(
    plant: DiscretePlant,
    P: cp.Variable,
    Y: cp.Variable,
    PB: cp.Expression,
    Z: cp.Variable | None,
    g: cp.Variable | None,
    *,
    u_max: float,
    radius: float,
    strict: _Matrix,
) -> list[cp.Constraint]:
    """The filter's LMIs at both θ vertices, each ``≥ strict·I``: the pole region, and the
    H2 blocks (``Z`` given) or the H∞ block (``g``)."""
    n, m = plant.n, PB.shape[1]
    cons = [P >> strict * np.eye(n)]
    for theta in (0.0, u_max):
        PA = (P - Y @ plant.C) @ plant.A_theta(theta)
        region = cp.bmat([[radius * P, PA], [PA.T, radius * P]])
        cons.append(_sym(region) >> strict * np.eye(2 * n))
        if Z is not None:
            lyap, cost = _h2_blocks(P, PA, PB, plant.H, Z)
            cons += [
                _sym(lyap) >> strict * np.eye(2 * n + 1),
                _sym(cost) >> strict * np.eye(m + n),
            ]
        else:
            blk = _hinf_block(P, PA, PB, plant.H, g)
            cons.append(_sym(blk) >> strict * np.eye(2 * n + m + 1))
    return cons


def _back_off(
    P: cp.Variable,
    target: cp.Expression,
    constraints: Callable[[_Matrix], list[cp.Constraint]],
    backoff: float,
    what: str,
) -> str:
    """The second stage: the most strictly feasible point whose objective is within
    ``backoff`` of the optimum just found; the solver's status."""
    n = P.shape[0]
    optimum = float(target.value)  # type: ignore[arg-type]  # solved: _solve saw a value
    P_cap = 1e3 * float(np.linalg.eigvalsh(_sym(_value(P, what, "P"))).max())
    s = cp.Variable()
    # an inaccurate first stage can report an optimum slightly below the attainable one:
    # widen the back-off until the second stage finds a strictly feasible point
    for widen in (1.0, 5.0, 20.0, 100.0):
        status = _solve(
            cp.Problem(
                cp.Maximize(s),
                [
                    *constraints(s),
                    target <= optimum * (1 + backoff * widen),
                    P << P_cap * np.eye(n),
                    s <= 1.0,
                ],
            ),
            what,
        )
        if s.value is not None and float(s.value) >= 10 * CHECK_MARGIN:
            break
    return status


def _filter_design(
    plant: DiscretePlant,
    P: cp.Variable,
    Y: cp.Variable,
    Z: cp.Variable | None,
    g: cp.Variable | None,
    *,
    u_max: float,
    radius: float,
    what: str,
    status: str,
) -> FilterDesign:
    """The solved gain, verified, in physical units."""
    Pv, Yv = _sym(_value(P, what, "P")), _value(Y, what, "Y")
    M_scaled = np.linalg.solve(Pv, Yv)
    if Z is not None:
        Zv = _sym(_value(Z, what, "Z"))
        h2, gamma = math.sqrt(max(float(np.trace(Zv)), 0.0)), None
        ver = verify_filter(plant, M_scaled, Pv, u_max=u_max, radius=radius, h2_Z=Zv)
    else:
        h2, gamma = None, float(_value(g, what, "γ"))  # type: ignore[arg-type]  # g is given without Z
        ver = verify_filter(plant, M_scaled, Pv, u_max=u_max, radius=radius, gamma=gamma)
    ver.raise_if_failed(what)
    rho = max(spectral_radius(plant.closed_loop(M_scaled, th)[0]) for th in (0.0, u_max))
    fs = plant.force_scale
    return FilterDesign(
        plant.unscale_gain(M_scaled),
        None if h2 is None else h2 * fs,
        None if gamma is None else gamma * fs,
        rho,
        ver,
        status,
        Pv,
        None if Z is None else Zv,
    )


def innovation_covariance(plant: DiscretePlant, M: np.ndarray) -> np.ndarray:
    """Prior innovation covariance ``S = C Σ⁻ Cᵀ + N²`` (m/s²)² of the gain M (physical
    units) on the design's inputs at θ = 0, from the stationary prior error covariance
    ``Σ⁻ = A₁ Σ⁻ A₁ᵀ + Ad M̃ M̃ᵀ Adᵀ + Ew Ewᵀ``, ``A₁ = Ad (I − M̃ C)`` (scaled coordinates)."""
    Ms = plant.scale_gain(M)
    A1 = plant.Ad @ (np.eye(plant.n) - Ms @ plant.C)
    Q = plant.Ew @ plant.Ew.T + plant.Ad @ Ms @ Ms.T @ plant.Ad.T
    prior = scipy.linalg.solve_discrete_lyapunov(A1, _sym(Q))
    return cast(FloatArray, _sym(plant.N @ (plant.C @ prior @ plant.C.T + np.eye(2)) @ plant.N))


def spectral_radius(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def _min_eig(X: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(_sym(X)).min())


def verify_filter(
    plant: DiscretePlant,
    M_scaled: np.ndarray,
    P: np.ndarray,
    *,
    u_max: float,
    radius: float,
    gamma: float | None = None,
    h2_Z: np.ndarray | None = None,
) -> Verification:
    """Recompute every LMI of the certificate with numpy and check it with margin."""
    ver = Verification()
    n = plant.n
    pmin = _min_eig(P)
    ver.add("P positive definite (min eigenvalue)", pmin, CHECK_MARGIN, pmin >= CHECK_MARGIN)
    for theta in (0.0, u_max):
        Acl, Bw = plant.closed_loop(M_scaled, theta)
        PA, PB = P @ Acl, P @ Bw
        tag = f"θ={theta:g}"
        region = np.block([[radius * P, PA], [PA.T, radius * P]])
        e = _min_eig(region)
        ver.add(f"pole-region LMI {tag}", e, CHECK_MARGIN, e >= CHECK_MARGIN)
        rho = spectral_radius(Acl)
        ver.add(f"spectral radius {tag}", rho, radius, rho < radius)
        if h2_Z is not None:
            lyap = np.block(
                [
                    [P, PA, np.zeros((n, 1))],
                    [PA.T, P, plant.H.T],
                    [np.zeros((1, n)), plant.H, np.eye(1)],
                ]
            )
            cost = np.block([[h2_Z, PB.T], [PB, P]])
            e1, e2 = _min_eig(lyap), _min_eig(cost)
            ver.add(f"H2 Lyapunov LMI {tag}", e1, CHECK_MARGIN, e1 >= CHECK_MARGIN)
            ver.add(f"H2 cost LMI {tag}", e2, CHECK_MARGIN, e2 >= CHECK_MARGIN)
        if gamma is not None:
            blk = np.block(
                [
                    [P, PA, PB, np.zeros((n, 1))],
                    [PA.T, P, np.zeros((n, PB.shape[1])), plant.H.T],
                    [
                        PB.T,
                        np.zeros((PB.shape[1], n)),
                        gamma * np.eye(PB.shape[1]),
                        np.zeros((PB.shape[1], 1)),
                    ],
                    [np.zeros((1, n)), plant.H, np.zeros((1, PB.shape[1])), gamma * np.eye(1)],
                ]
            )
            e = _min_eig(blk)
            ver.add(f"H∞ LMI {tag}", e, CHECK_MARGIN, e >= CHECK_MARGIN)
            peak = hinf_norm_grid(Acl, Bw, plant.H, plant.dt)
            ver.add(
                f"H∞ norm on a frequency grid {tag} (≤ γ)", peak, gamma, peak <= gamma * (1 + 1e-6)
            )
    return ver


def _jacobi_min_eig(X: np.ndarray) -> float:
    """Smallest eigenvalue of ``D X D``, ``D = diag(X)^(-1/2)``: a congruence (so of the
    same sign as X's), in which a matrix of mixed units has a unit diagonal."""
    X = _sym(X)
    d = np.diag(X)
    if np.any(d <= 0):
        return float(d.min())
    w = 1.0 / np.sqrt(d)
    return _min_eig(X * np.outer(w, w))


def verify_physical(
    plant: DiscretePlant,
    M: np.ndarray,
    P_scaled: np.ndarray | None,
    *,
    u_max: float,
    radius: float,
    h2_Z: np.ndarray | None = None,
    gamma: float | None = None,
) -> Verification:
    """The certificate checked again on the unscaled plant: the solution transformed back
    (``P = fs²·S⁻ᵀ P̃ S⁻¹``, Z in N², for H2; ``fs·S⁻ᵀ P̃ S⁻¹`` and γ in N for H∞) and every
    LMI rebuilt from the physical Ad, Bd, C, Γ, H and the physical gain ``M``; each matrix
    definite with margin after its Jacobi scaling (its diagonal made 1), the closed-loop
    spectral radius of ``(I − M C)(Ad + θ Bd Γ)``, and (``gamma``, N per unit rms input)
    the H∞ norm of that system on a frequency grid (no ``P_scaled``: these two only)."""
    Ad, Bd, Ew, C, G, H = plant.physical
    n = Ad.shape[0]
    Si = np.linalg.inv(plant.S)
    fs = plant.force_scale
    P0 = None if P_scaled is None else Si.T @ P_scaled @ Si
    ver = Verification()
    if P0 is not None:
        p = _jacobi_min_eig(P0)
        ver.add("unscaled: P positive definite", p, UNSCALED_MARGIN, p >= UNSCALED_MARGIN)
    IMC = np.eye(n) - M @ C
    Bw = np.hstack([IMC @ Ew, -M @ plant.N])
    for theta in (0.0, u_max):
        Acl = IMC @ (Ad + theta * Bd @ G)
        tag = f"θ={theta:g}"
        rho = spectral_radius(Acl)
        ver.add(f"unscaled: spectral radius {tag}", rho, radius, rho < radius)
        if P0 is not None:
            _physical_lmis(ver, tag, P0, Acl, Bw, H, fs, radius, h2_Z)
        if gamma is not None:
            peak = hinf_norm_grid(Acl, Bw, H, plant.dt)
            ver.add(
                f"unscaled: H∞ norm on a frequency grid {tag} (≤ γ, N)",
                peak,
                gamma,
                peak <= gamma * (1 + 1e-6),
            )
    return ver


def _physical_lmis(
    ver: Verification,
    tag: str,
    P0: np.ndarray,
    Acl: np.ndarray,
    Bw: np.ndarray,
    H: np.ndarray,
    fs: float,
    radius: float,
    h2_Z: np.ndarray | None,
) -> None:
    """The pole-region and (``h2_Z``) H2 LMIs of :func:`verify_physical` at one θ."""
    n = P0.shape[0]
    e = _jacobi_min_eig(np.block([[radius * P0, P0 @ Acl], [(P0 @ Acl).T, radius * P0]]))
    ver.add(f"unscaled: pole-region LMI {tag}", e, UNSCALED_MARGIN, e >= UNSCALED_MARGIN)
    if h2_Z is None:
        return
    P = fs**2 * P0
    PA, PB = P @ Acl, P @ Bw
    lyap = np.block([[P, PA, np.zeros((n, 1))], [PA.T, P, H.T], [np.zeros((1, n)), H, np.eye(1)]])
    cost = np.block([[fs**2 * h2_Z, PB.T], [PB, P]])
    e1, e2 = _jacobi_min_eig(lyap), _jacobi_min_eig(cost)
    ver.add(f"unscaled: H2 Lyapunov LMI {tag}", e1, UNSCALED_MARGIN, e1 >= UNSCALED_MARGIN)
    ver.add(f"unscaled: H2 cost LMI {tag}", e2, UNSCALED_MARGIN, e2 >= UNSCALED_MARGIN)


def certify_gamma(
    plant: DiscretePlant, M: np.ndarray, *, u_max: float = 1.0, radius: float = 0.9999
) -> tuple[float, Verification]:
    """Smallest γ certified by a common Lyapunov function for a *given* gain M (physical units)."""
    n = plant.n
    M_scaled = plant.scale_gain(M)
    P = cp.Variable((n, n), symmetric=True)
    g = cp.Variable()
    cons = [P >> MARGIN * np.eye(n)]
    for theta in (0.0, u_max):
        Acl, Bw = plant.closed_loop(M_scaled, theta)
        cons.append(
            _sym(_hinf_block(P, P @ Acl, P @ Bw, plant.H, g))
            >> MARGIN * np.eye(2 * n + Bw.shape[1] + 1)
        )
    what = "H∞ certificate"
    _solve(cp.Problem(cp.Minimize(g), cons), what)
    g_opt = float(_value(g, what, "γ"))
    gamma = g_opt * (1 + 1e-6)
    ver = verify_filter(
        plant, M_scaled, _sym(_value(P, what, "P")), u_max=u_max, radius=1.0, gamma=gamma
    )
    if not ver.passed:
        # second stage, as in synthesize_filter: γ backed off, the most strictly feasible P
        P_cap = 1e3 * float(np.linalg.eigvalsh(_sym(_value(P, what, "P"))).max())
        for backoff in (0.01, 0.05, 0.2):
            gamma = g_opt * (1 + backoff)
            s = cp.Variable()
            cons = [P >> s * np.eye(n), P << P_cap * np.eye(n), s <= 1.0]
            for theta in (0.0, u_max):
                Acl, Bw = plant.closed_loop(M_scaled, theta)
                cons.append(
                    _sym(_hinf_block(P, P @ Acl, P @ Bw, plant.H, gamma))
                    >> s * np.eye(2 * n + Bw.shape[1] + 1)
                )
            _solve(cp.Problem(cp.Maximize(s), cons), what)
            ver = verify_filter(
                plant, M_scaled, _sym(_value(P, what, "P")), u_max=u_max, radius=1.0, gamma=gamma
            )
            if ver.passed:
                break
    return gamma * plant.force_scale, ver


def hinf_norm_grid(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, dt: float, points: int = 2000
) -> float:
    """Peak of σ_max(C (zI − A)⁻¹ B) over a log frequency grid up to Nyquist (a lower bound)."""
    f = np.concatenate([[0.0], np.logspace(-2, math.log10(0.5 / dt), points)])
    z = np.exp(2j * math.pi * f * dt)
    n = A.shape[0]
    peak = 0.0
    for zi in z:
        G = C @ np.linalg.solve(zi * np.eye(n) - A, B)
        peak = max(peak, float(np.linalg.norm(G, 2)))
    return peak


# ----------------------------------------------------------------------------- the paper


@dataclass
class ContinuousDesign:
    L: np.ndarray
    gamma: float
    epsilon: float
    poles: np.ndarray
    verification: Verification
    solver_status: str


#: State scaling for Theorem 1's solve (typical magnitudes on the bench); the LMI is
#: transformed by congruence, so the problem solved is exactly the published one.
PAPER_SCALE = np.diag([1e-3, 0.1, 1e-4, 0.5, 5.0])


def paper_scale(model: QuarterCar) -> np.ndarray:
    """:data:`PAPER_SCALE` for this model's size: the motions by the length scale
    ``(ms / 2.27 kg)^(1/3)``, the ER force by ``fc / 28.07 N`` (the bench's exactly 1)."""
    p = model.params
    length = (p.ms / 2.27) ** (1.0 / 3.0)
    scale: np.ndarray = PAPER_SCALE @ np.diag([length, length, length, length, p.fc / 28.07])
    return scale


def paper_theorem1(
    model: QuarterCar, *, epsilon: float | None = 2.0, u_max: float = 1.0
) -> ContinuousDesign:
    """Theorem 1 as published: min γ² s.t. the LMI above, Γ scaled by ``u_max``.

    ``epsilon=None`` leaves ε free (ε ≥ 0) instead of fixing it. Solved in the coordinates
    ``x = S x̃`` (``P̃ = S P S``, ``Ỹ = S Y``; the ``+I`` of Ω becomes ``S²``).
    """
    S = paper_scale(model)
    Si = np.linalg.inv(S)
    A, B, C, D1, D2 = Si @ model.A @ S, Si @ model.B, model.C @ S, Si @ model.D1, model.D2
    Gm = model.Gamma @ S * u_max
    n = 5
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((n, 2))
    g2 = cp.Variable()
    eps = cp.Variable(nonneg=True) if epsilon is None else epsilon
    Om = A.T @ P + P @ A + Y @ C + C.T @ Y.T + eps * (Gm.T @ Gm) + S @ S
    X = P @ D1 + Y @ D2
    lmi = cp.bmat(
        [
            [Om, P @ B, X],
            [B.T @ P, -eps * np.eye(1), np.zeros((1, 2))],
            [X.T, np.zeros((2, 1)), -g2 * np.eye(2)],
        ]
    )
    what = f"Theorem 1 (ε = {'free' if epsilon is None else f'{epsilon:g}'}, u_max = {u_max:g})"
    prob = cp.Problem(cp.Minimize(g2), [P >> MARGIN * np.eye(n), _sym(lmi) << -MARGIN * np.eye(8)])
    status = _solve(prob, what)
    eps_v = float(_value(eps, what, "ε")) if isinstance(eps, cp.Variable) else float(eps)
    Pv = _sym(_value(P, what, "P"))
    P_phys = Si @ Pv @ Si
    L = -np.linalg.solve(P_phys, Si @ _value(Y, what, "Y"))
    gamma = math.sqrt(max(float(_value(g2, what, "γ²")), 0.0))
    ver = verify_theorem1(model, L, Pv, epsilon=eps_v, gamma=gamma, u_max=u_max)
    ver.raise_if_failed(what)
    return ContinuousDesign(L, gamma, eps_v, np.linalg.eigvals(model.A - L @ model.C), ver, status)


def verify_theorem1(
    model: QuarterCar,
    L: np.ndarray,
    P_scaled: np.ndarray,
    *,
    epsilon: float,
    gamma: float,
    u_max: float,
) -> Verification:
    """Recompute Theorem 1's LMI for (P, L) with numpy (in the solve's coordinates, where it
    is well conditioned) and check it, P ≻ 0 and A − LC Hurwitz."""
    S = paper_scale(model)
    Si = np.linalg.inv(S)
    A, B, C, D1, D2 = Si @ model.A @ S, Si @ model.B, model.C @ S, Si @ model.D1, model.D2
    Gm = model.Gamma @ S * u_max
    P = P_scaled
    Y = -P @ Si @ L  # Ỹ = S Y = −S P L = −P̃ S⁻¹ L
    Om = A.T @ P + P @ A + Y @ C + C.T @ Y.T + epsilon * (Gm.T @ Gm) + S @ S
    X = P @ D1 + Y @ D2
    lmi = np.block(
        [
            [Om, P @ B, X],
            [B.T @ P, -epsilon * np.eye(1), np.zeros((1, 2))],
            [X.T, np.zeros((2, 1)), -(gamma**2) * np.eye(2)],
        ]
    )
    ver = Verification()
    pmin = _min_eig(P)
    ver.add("P positive definite (min eigenvalue)", pmin, CHECK_MARGIN, pmin >= CHECK_MARGIN)
    lmax = float(np.linalg.eigvalsh(_sym(lmi)).max())
    ver.add(
        "Theorem 1 LMI negative definite (max eigenvalue)",
        lmax,
        -CHECK_MARGIN,
        lmax <= -CHECK_MARGIN,
    )
    re = float(np.max(np.linalg.eigvals(model.A - L @ model.C).real))
    ver.add("A − LC Hurwitz (max real part)", re, 0.0, re < 0.0)
    return ver
