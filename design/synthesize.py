"""Observer synthesis: from a design specification to a verified observer file.

Methods (``damper-gateway design --method …``):

``h2`` (default)
    Discrete-time filter at the loop's sample time minimising the guaranteed mean-square
    force error for white road velocity (ISO 8608 roads have a flat velocity spectrum),
    white sensor noise, white ER-force model error and an unknown body force (a sixth,
    first-order Markov state), certified by one Lyapunov function for every duty cycle in
    [0, u_max] and every slope of tanh (the incremental sector), with a pole region
    ``|λ| < e^(−α T)``. γ (H∞) is certified afterwards for the same gain.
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
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from design import hypotheses, lmi
from design.paper import PUBLISHED_GAMMA, PUBLISHED_L, published_observer
from design.spec import DesignSpec
from gateway._version import __version__
from gateway.errors import DesignError
from gateway.model import STATE_NAMES, Parameters, QuarterCar, SensorDynamics
from gateway.observer import BANK_DEFAULTS, ObserverFile, continuous_to_runtime, filter_to_runtime
from gateway.util.progress import progress


@dataclass
class DesignResult:
    observer: ObserverFile
    report: list[str]
    verification: lmi.Verification | None
    seconds: float


def design(spec: DesignSpec) -> DesignResult:
    """Synthesize, verify and package an observer; raises DesignError on any failure.

    With an adaptation grid (``spec.adapt_ms``, ``spec.adapt_c0``) one gain is designed
    and verified per grid point, each certified for every duty cycle on its own; the file
    holds them all (``adaptation.mode = "bank"``) and its main matrices are the nominal one's.
    """
    result = _design_bank(spec)
    if spec.asymmetry:  # the runtime identifies it (gateway.observer.asymmetry), default settings
        result.observer.adaptation["asymmetry"] = {}
        result.report.append("damper asymmetry identified online (adaptation.asymmetry)")
    return result


def _design_bank(spec: DesignSpec) -> DesignResult:
    grid = spec.adaptation_grid()
    if not grid:
        return _design_one(spec)
    if spec.method not in ("h2", "hinf"):
        raise DesignError(f"adaptation needs method h2 or hinf, not {spec.method!r}")
    t0 = time.perf_counter()
    single = replace(spec, adapt_ms=(), adapt_c0=())
    members, worst, margin = [], 0.0, math.inf
    nominal = None
    skipped = []
    for p in progress(grid, desc="adaptation bank", unit="gains"):
        try:
            r = _design_one(replace(single, parameters=p))
        except DesignError as err:
            if nominal is None:  # the nominal gain is the file's own: no bank without it
                raise
            skipped.append(
                f"ms × {p.ms / spec.parameters.ms:.3g}, c0 × "
                f"{p.c0 / spec.parameters.c0:.3g} ({err})"
            )
            continue  # a grid point left out: never selected
        if nominal is None:
            nominal = r
        members.append((p, r.observer.matrices))
        worst = max(worst, r.observer.certificate["spectral_radius"])
        margin = min(margin, _lmi_margin(r.verification))
    assert nominal is not None
    certified = len(members)
    obs = nominal.observer
    obs.design = spec.to_dict()
    obs.adaptation = {"mode": "bank", "parameters": ["ms", "c0"], **BANK_DEFAULTS, **spec.selection}
    obs.members = members
    report = [
        *nominal.report,
        f"adaptation bank: {len(members)} gains over ms × "
        f"{list(spec.adapt_ms)} and c0 × {list(spec.adapt_c0)}, each verified; largest "
        f"spectral radius {worst:.6f}, smallest LMI margin {margin:.3g}",
    ]
    if spec.sensor_hypotheses:
        w, m, lines = _sensor_bank(spec, obs, skipped)
        worst, margin, certified = max(worst, w), min(margin, m), certified + len(lines)
        report += lines
    obs.certificate["adaptation"] = {
        "members": len(obs.members),
        "certified": certified,
        "verified": True,
        "spectral_radius_max": worst,
        "lmi_margin_min": margin,
    }
    obs.description += " --adapt"
    report += [f"adaptation grid point left out (not certified): {s}" for s in skipped]
    obs.certificate["adaptation"]["left_out"] = skipped
    return DesignResult(obs, report, nominal.verification, time.perf_counter() - t0)


def _lmi_margin(verification: lmi.Verification | None) -> float:
    """The smallest margin of a design's verified LMIs (min eigenvalue of −LMI, scaled)."""
    values = [c.value for c in (verification.checks if verification else []) if "LMI" in c.name]
    return min(values, default=math.inf)


def _sensor_bank(
    spec: DesignSpec, obs: ObserverFile, skipped: list[str]
) -> tuple[float, float, list[str]]:
    """Add the members of every sensor hypothesis (``hypotheses.HYPOTHESES``) and the noise
    probe to a bank of the ideal sensor, in place: the states of every member reordered to
    the ideal one's and padded to one size; ``adaptation`` gains ``sensors`` (the models),
    ``member_sensor`` (each member's index into them, −1 the probe), ``noise_floor`` (each
    model's expected probe NIS) and ``probe`` (its index). Returns the largest spectral
    radius and the smallest LMI margin of the new members, and a report line for each."""
    if not spec.sensor.ideal:
        raise DesignError("sensor hypotheses need the ideal sensor as the design's own")
    hyp: list[tuple[SensorDynamics, tuple[float, ...], tuple[float, ...]]] = [
        (spec.sensor, (), ()),
        *hypotheses.HYPOTHESES,
    ]
    designed: list[tuple[int, Parameters, tuple[str, ...], dict[str, np.ndarray]]] = [
        (0, p, obs.state_names, m) for p, m in obs.members
    ]
    worst, margin, lines = 0.0, math.inf, []
    grid = [
        (i, spec.parameters.replace(ms=spec.parameters.ms * a, c0=spec.parameters.c0 * b))
        for i, (_, ms, c0) in enumerate(hyp)
        if i > 0
        for a in ms
        for b in c0
    ]
    for i, p in progress(grid, desc="sensor hypotheses", unit="gains"):
        sensor = hyp[i][0]
        try:
            r = _design_one(replace(spec, adapt_ms=(), adapt_c0=(), sensor=sensor, parameters=p))
        except DesignError as err:
            skipped.append(f"sensor {sensor.as_dict()}, ms {p.ms:g}, c0 {p.c0:g} ({err})")
            continue
        designed.append((i, p, r.observer.state_names, r.observer.matrices))
        worst = max(worst, r.observer.certificate["spectral_radius"])
        margin = min(margin, _lmi_margin(r.verification))
        lines.append(
            f"sensor hypothesis {_sensor_text(sensor)}, ms × {p.ms / spec.parameters.ms:.3g}, "
            f"c0 × {p.c0 / spec.parameters.c0:.3g}: verified, spectral radius "
            f"{r.observer.certificate['spectral_radius']:.6f}, "
            f"LMI margin {_lmi_margin(r.verification):.3g}"
        )
    head, tail = hypotheses.split_names(spec.body_force_rms > 0)
    n = max(max(len(names) for _, _, names, _ in designed), hypotheses.probe_states())
    members = [(p, hypotheses.reorder_pad(names, m, head, tail, n)) for _, p, names, m in designed]
    obs.matrices = hypotheses.reorder_pad(obs.state_names, obs.matrices, head, tail, n)
    own = tuple(s for s in obs.state_names if s not in tail)
    last = tuple(s for s in obs.state_names if s in tail)
    noise = min(spec.noise_rms_mps2)
    probe = hypotheses.measurement_probe(n, noise)
    members.append((spec.parameters, probe))
    obs.state_names = (*own, *(f"aux_{j}" for j in range(n - len(own) - len(last))), *last)
    obs.x0 = np.zeros(n)
    obs.members = members
    obs.adaptation.update(
        sensors=[h[0].as_dict() for h in hyp],
        member_sensor=[i for i, *_ in designed] + [-1],
        noise_floor=hypotheses.calibrate(
            probe,
            [h[0] for h in hyp],
            noise,
            spec.road_class,
            spec.speed_mps,
            spec.road_scale,
        ),
        probe=len(members) - 1,
    )
    return worst, margin, lines


def _sensor_text(sensor: SensorDynamics) -> str:
    """``second-order 100 Hz`` (``+ 1 ms delay``)."""
    order = {1: "first", 2: "second", 3: "third", 4: "fourth"}[sensor.order]
    text = "ideal" if sensor.cutoff_hz is None else f"{order}-order {sensor.cutoff_hz:g} Hz"
    return text + (f" + {sensor.delay_s * 1e3:g} ms delay" if sensor.delay_s else "")


def _design_one(spec: DesignSpec) -> DesignResult:
    t0 = time.perf_counter()
    model = QuarterCar(spec.parameters)
    report: list[str] = [
        f"method {spec.method} at {spec.rate_hz:g} Hz "
        f"(T = {spec.dt * 1e3:g} ms), duty cycle [0, {spec.u_max:g}]"
    ]
    state_names: tuple[str, ...] = STATE_NAMES
    verification: lmi.Verification | None
    if spec.method in ("h2", "hinf", "kalman"):
        mats, certificate, verification, state_names = _discrete(spec, report)
    else:
        mats, certificate, verification = _continuous(spec, model, report)
    if verification is not None:
        report.append(
            f"verification: {'passed' if verification.passed else 'FAILED'} "
            f"({len(verification.checks)} checks)"
        )
    obs = ObserverFile(
        method=spec.method,
        sample_rate_hz=spec.rate_hz,
        parameters=spec.parameters,
        matrices=mats,
        certificate=certificate,
        design=spec.to_dict(),
        description=f"damper-gateway {__version__} design --method {spec.method}",
        state_names=state_names,
        sensor=(spec.sensor if spec.method in ("h2", "hinf", "kalman") else SensorDynamics()),
    )
    return DesignResult(obs, report, verification, time.perf_counter() - t0)


def _discrete(
    spec: DesignSpec, report: list[str]
) -> tuple[dict[str, Any], dict[str, Any], lmi.Verification, tuple[str, ...]]:
    """h2, hinf, kalman: the discrete-time gain on the estimation model, certified; its
    runtime matrices, certificate, verification and state names."""
    est = spec.estimation_model()
    plant = lmi.DiscretePlant.build(est, spec.dt, spec.input_psd(), spec.noise_rms_mps2)
    radius = math.exp(-spec.decay_rate * spec.dt)
    M, h2, verification, fd = _discrete_gain(spec, plant, radius, report)
    gamma, verification = _certified_gamma(spec, plant, M, verification, report)
    _verify_unscaled(spec, plant, M, fd, gamma, radius, report)
    mats = filter_to_runtime(est, M, spec.dt)
    mats["S"] = lmi.innovation_covariance(plant, M)
    rho = max(
        lmi.spectral_radius(plant.closed_loop(plant.scale_gain(M), th)[0])
        for th in (0.0, spec.u_max)
    )
    certificate = {
        "u_range": [0.0, spec.u_max],
        "gamma": gamma,
        "gamma_inputs": plant.input_names,
        "h2_force_rms_bound_n": h2,
        "spectral_radius": rho,
        "pole_radius": radius,
        "verified": True,
        "checks": verification.as_dict(),
    }
    if h2 is not None:
        report.append(f"guaranteed rms force error {h2:.4g} N (design road and noise)")
    if gamma is not None:
        report.append(
            f"certified γ = {gamma:.4g} (force error, N per unit rms input) "
            f"for u ∈ [0, {spec.u_max:g}]"
        )
    poles = np.linalg.eigvals(plant.closed_loop(plant.scale_gain(M), 0.0)[0])
    report.append("error poles (θ=0): " + ", ".join(_fmt_pole(p) for p in poles))
    if spec.method == "kalman":
        report.append(f"spectral radius over the θ vertices {rho:.6f}")
    else:
        report.append(
            f"spectral radius over the θ vertices {rho:.6f} "
            f"(≤ {radius:.6f}: decay ≥ {spec.decay_rate:g}/s)"
        )
    return mats, certificate, verification, est.state_names


def _discrete_gain(
    spec: DesignSpec, plant: lmi.DiscretePlant, radius: float, report: list[str]
) -> tuple[np.ndarray, float | None, lmi.Verification | None, lmi.FilterDesign | None]:
    """The gain M, its H2 bound, its verification and the design (kalman: none of the
    last three; its H∞ certificate is its only one)."""
    if spec.method == "kalman":
        M = plant.unscale_gain(lmi.kalman_filter(plant.Ad, plant.Ew, plant.C, np.eye(2))[0])
        return M, None, None, None
    fd = lmi.synthesize_filter(plant, objective=spec.method, u_max=spec.u_max, radius=radius)
    report.append(f"synthesis: solver status {fd.solver_status}")
    return fd.M, fd.h2_bound, fd.verification, fd


def _verify_unscaled(
    spec: DesignSpec,
    plant: lmi.DiscretePlant,
    M: np.ndarray,
    fd: lmi.FilterDesign | None,
    gamma: float | None,
    radius: float,
    report: list[str],
) -> None:
    """The certificate checked again on the unscaled plant (``lmi.verify_physical``): a
    failure refuses the design; the result goes to the report (not to the file, whose
    checks are those of the solve's coordinates)."""
    ver = lmi.verify_physical(
        plant,
        M,
        None if fd is None else fd.P,
        u_max=spec.u_max,
        radius=radius if fd is not None else 1.0,
        h2_Z=None if fd is None else fd.Z,
        gamma=gamma,
    )
    ver.raise_if_failed(f"{spec.method}: verification on the unscaled plant")
    lmis = [c.value for c in ver.checks if "LMI" in c.name or "positive" in c.name]
    report.append(
        f"verified on the unscaled plant (states in m, m/s, N; forces in N): "
        f"{len(ver.checks)} checks passed"
        + (f", smallest margin {min(lmis):.3g} (Jacobi-scaled)" if lmis else "")
    )


def _certified_gamma(
    spec: DesignSpec,
    plant: lmi.DiscretePlant,
    M: np.ndarray,
    verification: lmi.Verification | None,
    report: list[str],
) -> tuple[float | None, lmi.Verification]:
    """γ certified for the gain M (None if only the H2 certificate stands), and the
    verification with the H∞ certificate's checks added."""
    try:
        gamma, ver_g = lmi.certify_gamma(plant, M, u_max=spec.u_max)
        ver_g.raise_if_failed(f"{spec.method}: H∞ certificate")
    except DesignError as err:
        if verification is None:  # kalman: the H∞ certificate is its only one
            raise
        # the H2 certificate above stands; γ is an extra figure the solver could not
        # certify to margin (slow offset modes make this LMI badly conditioned)
        gamma, ver_g = None, lmi.Verification()
        report.append(f"H∞ bound not certified ({err}); the H2 certificate stands")
    if verification is None:
        return gamma, ver_g
    verification.checks.extend(ver_g.checks)
    return gamma, verification


def _continuous(
    spec: DesignSpec, model: QuarterCar, report: list[str]
) -> tuple[dict[str, Any], dict[str, Any], lmi.Verification | None]:
    """paper, published: a continuous-time gain L, run through the exact discretization;
    the runtime matrices, the certificate and the verification (published: none)."""
    verification = None
    if spec.method == "paper":
        cd = lmi.paper_theorem1(model, epsilon=spec.epsilon, u_max=spec.u_max)
        L, verification = cd.L, cd.verification
        certificate = {
            "u_range": [0.0, spec.u_max],
            "gamma": cd.gamma,
            "epsilon": cd.epsilon,
            "continuous": True,
            "verified": True,
            "checks": verification.as_dict(),
        }
        report.append(
            f"Theorem 1: γ = {cd.gamma:.4f} with ε = {cd.epsilon:g} "
            f"(published: γ = {PUBLISHED_GAMMA})"
        )
    else:
        L = PUBLISHED_L
        certificate = dict(published_observer(spec.rate_hz, spec.parameters).certificate)
        report.append(f"published L, γ = {PUBLISHED_GAMMA} as published (not verified here)")
    poles = np.linalg.eigvals(model.A - L @ model.C)
    report.append("continuous error poles A − LC: " + ", ".join(f"{p:.4g}" for p in poles))
    mats = continuous_to_runtime(model, L, spec.dt)
    certificate["continuous_poles"] = [[float(p.real), float(p.imag)] for p in poles]
    certificate["L"] = L.tolist()
    return mats, certificate, verification


def _fmt_pole(z: complex) -> str:
    return f"{abs(z):.5f}∠{math.degrees(math.atan2(z.imag, z.real)):.1f}°"
