"""Sensor hypotheses in the adaptation bank, told apart by the sensor's own noise floor.

A common lag of both accelerometers cannot be told from the motion (a lagged sensor looks
like a smoother road; the NIS of members designed for 150 Hz and for an ideal sensor differ
by a few per cent, either way), but the sensing element's white noise passes through the
same low-pass. Above the band of the motion the sprung accelerometer reads that noise
alone, so its power there measures the low-pass. The *probe* member predicts the sprung
measurement from its own past (no model), so that its innovation is the leaky seventh
difference of y,

    eₖ = Σⱼ (−1)ʲ (7 choose j) λʲ yₖ₋ⱼ,    |1 − λ e^{−jωT}|¹⁴, λ = 0.9 (the band near Nyquist),

and its averaged NIS, with S the power of e for white noise of the design's σ over 2, is
2 for an ideal sensor (2.1 on ISO C and D, more on E: the motion leaks in, towards
"ideal"), ≈ 0.2 behind a first-order 150 Hz low-pass, 0.01 behind a second-order 100 Hz one
(:func:`calibrate` measures each sensor's level on the design road). The runtime selects
the hypothesis whose level is nearest in log, then the member of lowest NIS within it. A
delay leaves the noise white: it is not told apart this way; nor is a sensor quieter than
the design's ``noise_rms_mps2`` from a low-passed one.

:func:`innovation_probe` is the general form, on a member's innovation (the member's
estimate kept exactly); on the measurement it cannot be fooled by a member's errors over
lost samples, where a difference of the innovation, extrapolated, feeds back into the
member's correction.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.integrate
import scipy.signal

from gateway.model import NOUTPUTS, OFFSET_NAMES, SensorDynamics

#: The sensors the default bank holds beside the ideal one, with the (ms, c0) grid of each
#: (relative to nominal): first-order 300, 200 and 150 Hz, second-order 130 and 100 Hz.
#: Every member with a model (all but the probe) is bridged over lost samples by its own
#: switched Kalman gain on its own states (``gateway.observer.bridging``).
HYPOTHESES: tuple[tuple[SensorDynamics, tuple[float, ...], tuple[float, ...]], ...] = (
    (SensorDynamics(300.0, 1), (1.0,), (1.0,)),
    (SensorDynamics(200.0, 1), (0.72, 1.0, 1.3, 1.5), (0.8, 1.0)),
    (SensorDynamics(150.0, 1), (0.72, 1.0, 1.3, 1.5), (0.8, 1.0)),
    (SensorDynamics(130.0, 2), (1.0,), (1.0,)),
    (SensorDynamics(100.0, 2), (1.0,), (1.0,)),
)
PROBE_ORDER = 7  #: the difference the probe takes of the sprung measurement
PROBE_LEAK = 0.9  #: … through (1 − λ z⁻¹)^order, λ < 1
PROBE_SCALE = 2.0**-200  #: the probe's states hold y × this (a power of 2: exact)
#: Huge variance of the probe's unsprung axis: its innovation (road-driven) is left out.
_UNUSED_VARIANCE = 1e8
CALIBRATION_S = 8.0  #: seconds of design road per sensor for :func:`calibrate`
CALIBRATION_SEED = 8608


def split_names(body_force: bool) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The states every member shares: first the five of the model and the body force,
    last the offsets (so that they sit at the same index in all, and last as in a single
    observer); each member's own states (its sensor's, the probe's, zero padding) between."""
    from gateway.model import STATE_NAMES

    return (*STATE_NAMES, *(("body_force_n",) if body_force else ())), OFFSET_NAMES


def reorder_pad(
    names: tuple[str, ...],
    mats: dict[str, np.ndarray],
    head: tuple[str, ...],
    tail: tuple[str, ...],
    n: int,
) -> dict[str, np.ndarray]:
    """The member's matrices with its states ``head`` first, ``tail`` last, its others
    between (in their own order) followed by zero (decoupled, at the origin) states up to
    ``n``: a similarity transform, so the dynamics are the same."""
    head = tuple(s for s in head if s in names)
    tail = tuple(s for s in tail if s in names)
    k = len(names)
    if n < k:
        raise ValueError(f"cannot pad {k} states to {n}")
    middle = [i for i, s in enumerate(names) if s not in head and s not in tail]
    new = {names.index(s): j for j, s in enumerate(head)}
    new.update({i: len(head) + j for j, i in enumerate(middle)})
    new.update({names.index(s): n - len(tail) + j for j, s in enumerate(tail)})
    P = np.zeros((n, k))
    for old, j in new.items():
        P[j, old] = 1.0  # new = P old
    out = {}
    for key, a in mats.items():
        if key == "F":
            out[key] = P @ a @ P.T
        elif key in ("G", "B_phi", "M"):
            out[key] = P @ a
        elif key in ("C", "Gamma", "H"):
            out[key] = a @ P.T
        else:
            out[key] = a
    return out


def innovation_probe(
    mats: dict[str, np.ndarray],
    sigma: float,
    free: slice,
    order: int = PROBE_ORDER,
    leak: float = PROBE_LEAK,
) -> dict[str, np.ndarray]:
    """The probe of a member whose states ``free`` (``probe_states(order)`` of them) are
    decoupled padding: the same estimate, innovation the ``order``-th difference of the
    member's through ``(1 − λ z⁻¹)^order``, ``eₖ = Σⱼ aⱼ λʲ νₖ₋ⱼ`` with
    ``aⱼ = (−1)ʲ (order choose j)`` and λ = ``leak`` < 1 (a lost sample, taken as e = 0,
    then extrapolates the innovation with roots λ, not 1: the probe stays bounded), and
    ``S = diag(σ² Σⱼ (order choose j)² λ²ʲ / 2, ·)`` (white noise of rms σ gives NIS 2, the
    value every member's average starts from). The free states hold n₀ … n_order: after
    the correction n₀ = νₖ, nⱼ = λʲ νₖ₋ⱼ; before it n₀⁻ = −Σⱼ≥₁ aⱼ nⱼ, so that
    ``C_p z⁻ = C x⁻ + n₀⁻`` gives ``ν_p = e``, and the member's own corrected estimate is
    ``x + M (ν − e) = x − M Σⱼ≥₁ aⱼ nⱼ = T z``; ``G_p`` is the member's (no y in the
    probe's rows)."""
    F, G, B, M, C = mats["F"], mats["G"], mats["B_phi"], mats["M"], mats["C"]
    n = F.shape[0]
    idx = np.arange(n)[free]
    if len(idx) != probe_states(order):
        raise ValueError(f"the probe needs {probe_states(order)} free states, not {len(idx)}")
    own = np.setdiff1d(np.arange(n), idx)
    if np.any(F[idx]) or np.any(F[:, idx]) or np.any(C[:, idx]) or np.any(M[idx]):
        raise ValueError("the probe's states must be free (decoupled padding)")
    lag = [idx[j * NOUTPUTS : (j + 1) * NOUTPUTS] for j in range(order + 1)]  # n₀ … n_order
    a = [(-1) ** j * math.comb(order, j) for j in range(order + 1)]
    # the sprung axis only: the unsprung innovation (the road's) is left out of S, and an
    # extrapolation of it over lost samples would feed large corrections into x
    eye = np.diag([1.0, 0.0])
    T = np.eye(n)
    for j in range(1, order + 1):
        T[np.ix_(own, lag[j])] = -a[j] * M[own]
    Fp = np.zeros((n, n))
    Fp[own] = (F @ T)[own]
    for j in range(1, order + 1):
        Fp[np.ix_(lag[j], lag[j - 1])] = leak * eye  # nⱼ⁺ = λ nⱼ₋₁
        Fp[np.ix_(lag[0], lag[j - 1])] = -a[j] * leak * eye  # n₀⁺ = −Σ aⱼ nⱼ⁺
    white = sum((math.comb(order, j) * leak**j) ** 2 for j in range(order + 1))
    Cp = C.copy()
    Cp[:, lag[0]] = eye
    Mp = M.copy()
    Mp[lag[0]] = eye
    return {
        "F": Fp,
        "G": G.copy(),
        "B_phi": B.copy(),
        "M": Mp,
        "C": Cp,
        "Gamma": mats["Gamma"] @ T,
        "H": mats["H"] @ T,
        "S": np.diag([white * sigma**2 / 2.0, _UNUSED_VARIANCE]),
    }


def probe_states(order: int = PROBE_ORDER) -> int:
    """States the probe adds to its member: the innovation and the last ``order`` ones."""
    return (order + 1) * NOUTPUTS


def calibrate(
    probe: dict[str, np.ndarray],
    sensors: list[SensorDynamics],
    noise_rms_mps2: float,
    road_class: str,
    speed_mps: float,
    road_scale: float,
    seed: int = CALIBRATION_SEED,
) -> list[float]:
    """The probe's mean NIS for each sensor, measured on the design road (the plant of the
    design parameters, the duty cycle switching over [0, 1]): the noise floor plus the
    little of the motion that leaks through the difference."""
    import dataclasses

    from gateway.sim import DutySchedule, Iso8608Road, Scenario, SensorEffects, simulate

    F, G, B, M, C = probe["F"], probe["G"], probe["B_phi"][:, 0], probe["M"], probe["C"]
    Gam, Si = probe["Gamma"][0], np.linalg.inv(probe["S"])
    base = Scenario(
        name="noise-floor calibration",
        duration_s=CALIBRATION_S + 1.0,
        noise_rms_mps2=noise_rms_mps2,
        seed=seed,
        road=Iso8608Road(road_class, speed_mps, road_scale, seed),
        duty=DutySchedule(kind="switching", low=0.0, high=1.0, mean_dwell_s=0.5, seed=seed),
    )
    out = []
    for sensor in sensors:
        cut = sensor.cutoff_hz
        sim = simulate(
            dataclasses.replace(
                base,
                sensors=SensorEffects(cutoff_hz=(cut, cut), order=(sensor.order, sensor.order)),
            )
        )
        xp = np.zeros(F.shape[0])
        q = 0.0
        start = round(sim.scenario.sample_rate_hz)
        for k, (y, u) in enumerate(zip(sim.accel, sim.duty_cycle, strict=True)):
            nu = y - C @ xp
            x = xp + M @ nu
            if k >= start:
                q += float(nu @ Si @ nu)
            xp = F @ x + G @ y + B * (u * math.tanh(float(Gam @ x)))
        out.append(q / (len(sim.accel) - start))
    return out


def noise_floor(
    sensor: SensorDynamics, rate_hz: float, order: int = PROBE_ORDER, leak: float = PROBE_LEAK
) -> float:
    """ρ: the power of the ``order``-th difference of white noise (flat over 0 … fs/2) after the
    sensor's low-pass, relative to that without it."""
    if sensor.cutoff_hz is None:
        return 1.0
    b, a = scipy.signal.butter(sensor.order, 2 * math.pi * sensor.cutoff_hz, analog=True)

    def weight(f: float) -> float:
        return (1.0 - 2.0 * leak * math.cos(2 * math.pi * f / rate_hz) + leak**2) ** order

    def lowpassed(f: float) -> float:
        _, h = scipy.signal.freqs(b, a, [2 * math.pi * f])
        return float(abs(h[0]) ** 2) * weight(f)

    top = rate_hz / 2
    return float(
        scipy.integrate.quad(lowpassed, 0, top, limit=200)[0]
        / scipy.integrate.quad(weight, 0, top)[0]
    )


__all__ = [
    "HYPOTHESES",
    "PROBE_LEAK",
    "PROBE_ORDER",
    "PROBE_SCALE",
    "calibrate",
    "innovation_probe",
    "measurement_probe",
    "noise_floor",
    "probe_states",
    "reorder_pad",
    "split_names",
]


def measurement_probe(
    n: int, sigma: float, order: int = PROBE_ORDER, leak: float = PROBE_LEAK
) -> dict[str, np.ndarray]:
    """The probe on the sprung measurement itself (no model, its states the first
    ``probe_states(order)`` of n): innovation ``eₖ = Σⱼ aⱼ λʲ yₖ₋ⱼ``, the leaky
    ``order``-th difference of y, with ``S = diag(σ² Σⱼ (order choose j)² λ²ʲ / 2, ·)``.
    Over lost samples (e taken as 0) it extrapolates y with roots λ and stays bounded,
    whatever the model's members do."""
    zero = {
        "F": np.zeros((n, n)),
        "G": np.zeros((n, NOUTPUTS)),
        "B_phi": np.zeros((n, 1)),
        "M": np.zeros((n, NOUTPUTS)),
        "C": np.zeros((NOUTPUTS, n)),
        "Gamma": np.zeros((1, n)),
        "H": np.zeros((1, n)),
    }
    probe = innovation_probe(zero, sigma, slice(0, probe_states(order)), order, leak)
    # held scaled by PROBE_SCALE (a similarity transform): its extrapolation over lost
    # samples grows (up to ×89 a sample for order 7) and stays below any divergence bound
    # until the runtime restarts the probe (``gateway.observer.bank.PROBE_RESTART``)
    D = np.full(n, PROBE_SCALE)
    probe["F"] = D[:, None] * probe["F"] / D[None, :]
    probe["M"] = D[:, None] * probe["M"]
    probe["C"] = probe["C"] / D[None, :]
    return probe
