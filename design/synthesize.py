"""Observer synthesis: from a design specification to a verified observer file.

Methods (``damper-gateway design --method …``):

``h2`` (default)
    Discrete-time filter at the loop's sample time minimising the guaranteed mean-square
    force error for white road velocity (ISO 8608 roads have a flat velocity spectrum),
    white sensor noise and white ER-force model error, certified by one Lyapunov function
    for every duty cycle in [u_min, u_max] and every slope of tanh (the incremental
    sector), with a pole region ``|λ| < e^(−α T)``. γ (H∞) is certified afterwards for the
    same gain.
``hinf``
    The same, minimising the H∞ bound γ instead.
``kalman``
    The nominal steady-state Kalman filter (θ = 0, ``scipy.linalg.solve_discrete_are``),
    kept only if the polytopic certificate above can be found for it.
``paper``
    Theorem 1 of Pham, Sename & Dugard (2019) as published: continuous time, ε fixed, the
    Lipschitz bound with Γ scaled by u_max, run through the exact ZOH discretization.
``published``
    The gain L printed in the paper, run through the same discretization (no solve).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from design import METHODS, lmi
from gateway import __version__
from gateway.errors import DesignError
from gateway.model import Parameters, QuarterCar
from gateway.observer import ObserverFile
from gateway.scenarios import ISO8608_GD0, ISO8608_N0


@dataclass(frozen=True)
class DesignSpec:
    """What a design is asked to do; stored in the observer file's ``design`` table."""

    method: str = "h2"
    rate_hz: float = 1000.0
    u_max: float = 1.0               #: certified for every duty cycle in [0, u_max]
    road_class: str = "C"            #: ISO 8608 class of the design road
    speed_mps: float = 20.0
    road_scale: float = 0.2          #: the bench is 1/5 scale
    noise_rms_mps2: tuple[float, float] = (0.05, 0.05)
    er_force_psd: float = 100.0      #: N²/s, white model error on dFer/dt
    decay_rate: float = 1.0          #: 1/s: every error mode decays at least this fast
    epsilon: float | None = 2.0      #: Theorem 1's ε (method paper); None: free
    parameters: Parameters = field(default_factory=Parameters)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise DesignError(f"unknown method {self.method!r} (expected one of {', '.join(METHODS)})")
        if not 200.0 <= self.rate_hz <= 2000.0:
            raise DesignError(f"rate {self.rate_hz:g} Hz: expected 200 … 2000 Hz")
        if not 0.0 < self.u_max <= 1.0:
            raise DesignError(f"u_max = {self.u_max:g}: expected 0 < u_max <= 1")
        if self.road_class not in ISO8608_GD0:
            raise DesignError(f"road class {self.road_class!r}: expected one of A … H")
        if min(self.noise_rms_mps2) <= 0 or self.speed_mps <= 0 or self.road_scale <= 0:
            raise DesignError("noise rms, speed and road scale must be > 0")
        if self.er_force_psd < 0 or self.decay_rate < 0 or (self.epsilon is not None
                                                             and self.epsilon <= 0):
            raise DesignError("er_force_psd and decay_rate must be >= 0, epsilon > 0")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def road_velocity_psd(self) -> float:
        """One-sided PSD of the road velocity, (m/s)²/Hz: (2π n0)²·Gd(n0)·V·scale²."""
        return ((2 * math.pi * ISO8608_N0) ** 2 * ISO8608_GD0[self.road_class]
                * self.speed_mps * self.road_scale ** 2)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["noise_rms_mps2"] = list(self.noise_rms_mps2)
        d["parameters"] = self.parameters.as_dict()
        d["road_velocity_psd"] = self.road_velocity_psd
        return d


@dataclass
class DesignResult:
    observer: ObserverFile
    report: list[str]
    verification: lmi.Verification | None
    seconds: float


def design(spec: DesignSpec) -> DesignResult:
    """Synthesize, verify and package an observer; raises DesignError on any failure."""
    t0 = time.perf_counter()
    model = QuarterCar(spec.parameters)
    report: list[str] = [f"method {spec.method} at {spec.rate_hz:g} Hz "
                         f"(T = {spec.dt * 1e3:g} ms), duty cycle [0, {spec.u_max:g}]"]
    certificate: dict = {}
    verification = None
    if spec.method in ("h2", "hinf", "kalman"):
        plant = lmi.DiscretePlant.build(model, spec.dt, spec.road_velocity_psd,
                                        spec.noise_rms_mps2, er_force_psd=spec.er_force_psd)
        radius = math.exp(-spec.decay_rate * spec.dt)
        if spec.method == "kalman":
            M, _ = lmi.kalman_filter(plant.Ad, plant.Ew, plant.C, np.eye(2))
            M = plant.unscale_gain(M)
            h2 = None
        else:
            fd = lmi.synthesize_filter(plant, objective=spec.method, u_max=spec.u_max, radius=radius)
            M, h2 = fd.M, fd.h2_bound
            verification = fd.verification
            report.append(f"synthesis: solver status {fd.solver_status}")
        gamma, ver_g = lmi.certify_gamma(plant, M, u_max=spec.u_max)
        ver_g.raise_if_failed(f"{spec.method}: H∞ certificate")
        if verification is None:
            verification = ver_g
        else:
            verification.checks.extend(ver_g.checks)
        mats = lmi.filter_to_runtime(model, M, spec.dt)
        rho = max(lmi.spectral_radius(plant.closed_loop(plant.scale_gain(M), th)[0])
                  for th in (0.0, spec.u_max))
        certificate = {"u_range": [0.0, spec.u_max],
                       "gamma": gamma, "gamma_inputs": plant.input_names,
                       "h2_force_rms_bound_n": h2, "spectral_radius": rho,
                       "pole_radius": radius, "verified": True,
                       "checks": verification.as_dict()}
        if h2 is not None:
            report.append(f"guaranteed rms force error {h2:.4g} N (design road and noise)")
        report.append(f"certified γ = {gamma:.4g} (force error, N per unit rms input) "
                      f"for u ∈ [0, {spec.u_max:g}]")
        poles = np.linalg.eigvals(plant.closed_loop(plant.scale_gain(M), 0.0)[0])
        report.append("error poles (θ=0): " + ", ".join(_fmt_pole(p) for p in poles))
        report.append(f"spectral radius over the θ vertices {rho:.6f} "
                      f"(≤ {radius:.6f}: decay ≥ {spec.decay_rate:g}/s)")
    else:
        if spec.method == "paper":
            cd = lmi.paper_theorem1(model, epsilon=spec.epsilon, u_max=spec.u_max)
            L, verification = cd.L, cd.verification
            certificate = {"u_range": [0.0, spec.u_max], "gamma": cd.gamma, "epsilon": cd.epsilon,
                           "continuous": True, "verified": True, "checks": verification.as_dict()}
            report.append(f"Theorem 1: γ = {cd.gamma:.4f} with ε = {cd.epsilon:g} "
                          f"(published: γ = {lmi.PUBLISHED_GAMMA})")
        else:
            L = lmi.PUBLISHED_L
            certificate = {"u_range": None, "gamma": lmi.PUBLISHED_GAMMA, "continuous": True,
                           "verified": False, "note": "published gain, not re-solved"}
            report.append(f"published L, γ = {lmi.PUBLISHED_GAMMA} as published (not verified here)")
        poles = np.linalg.eigvals(model.A - L @ model.C)
        report.append("continuous error poles A − LC: " + ", ".join(f"{p:.4g}" for p in poles))
        mats = lmi.continuous_to_runtime(model, L, spec.dt)
        certificate["continuous_poles"] = [[float(p.real), float(p.imag)] for p in poles]
        certificate["L"] = L.tolist()
    if verification is not None:
        report.append(f"verification: {'passed' if verification.passed else 'FAILED'} "
                      f"({len(verification.checks)} checks)")
    obs = ObserverFile(method=spec.method, sample_rate_hz=spec.rate_hz, parameters=spec.parameters,
                       matrices=mats, certificate=certificate, design=spec.to_dict(),
                       description=f"damper-gateway {__version__} design --method {spec.method}")
    return DesignResult(obs, report, verification, time.perf_counter() - t0)


def _fmt_pole(z: complex) -> str:
    return f"{abs(z):.5f}∠{math.degrees(math.atan2(z.imag, z.real)):.1f}°"

