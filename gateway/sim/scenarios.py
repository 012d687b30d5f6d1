"""Simulation scenarios: road profiles, duty-cycle schedules, and their TOML description.

A scenario file is small TOML::

    name = "iso-c"
    duration_s = 15.0
    sample_rate_hz = 1000.0          # accelerometer / observer rate
    noise_rms_mps2 = 0.05            # white sensor noise on each accelerometer
    seed = 1

    [road]                           # kind = "sine" | "iso8608" | "flat"
    kind = "iso8608"
    class = "C"                      # A … H
    speed_mps = 20.0
    scale = 0.2                      # the bench is 1/5 scale

    [duty]                           # kind = "constant" | "steps" | "switching" | "sweep"
    kind = "constant"
    value = 0.1

    [parameters]                     # optional: the plant's parameters, off-nominal
    ms = 2.9

ISO 8608: ``Gd(n) = Gd(n0)·(n/n0)^-2`` with ``n0 = 0.1`` cycles/m, generated as a sum of
harmonics with uniform random phases, amplitude ``sqrt(2·Gd(n_i)·Δn)``, band 0.011–10
cycles/m, then multiplied by ``scale``.

What a real vehicle adds to the model, each table optional and combinable (absent = ideal)::

    [sensors]                        # one number for both axes, or [sprung, unsprung]
    offset_mps2 = [0.15, -0.10]      # constant bias b (mounting tilt, gravity removal)
    drift_mps2_per_sqrt_s = 0.005    # random-walk bias β: β(t+T) = β(t) + σ·√T·ξ, ξ ~ N(0, 1)
    cutoff_hz = 150.0                # Butterworth low-pass of the sensor, −3 dB at cutoff_hz
    order = 1                        # its order (1 = first-order RC)
    delay_ms = 1.0                   # transport delay d

    [actuator]
    delay_ms = 2.0                   # the damper applies u(t − d_a): duty-cycle frame → force

    [damper]                         # the real damper, beyond the model's tanh
    rebound = 1.2                    # factor on c0 in rebound (v = ẋ1 > 0, extension)
    compression = 0.8                # factor on c0 in compression (v < 0)
    hysteresis = "dahl"              # "none" | "dahl" | "bouc-wen"
    hysteresis_force_n = 3.0         # fh
    hysteresis_deflection_m = 0.001  # δ
    # bouc-wen only: hysteresis_beta = 0.5, hysteresis_gamma = 0.5, hysteresis_exponent = 1

    [plant]                          # the true plant inside the Table 2 box around
    vertex = "++-+-----+"            # [parameters] (Table 1 when absent); one of:
    # vertex = 1018                  #   a vertex: a sign per parameter in Table 2 order
    # draw = 7                       #   (ms mus ks kt k0 c0 k1 c1 fc tau), or its index
    # relative = {ms = 0.3, c0 = -0.2}   #   0 … 1023 (bit 9 − i set: parameter i at +);
                                     #   a uniform random draw in the box, seeded; or
                                     #   relative changes p = p0·(1 + r)

    [faults]                         # fault injection: gateway.sim.faults (Scenario.faults)

    [vehicle]                        # four corners on one road (absent: one corner)
    wheelbase_m = 2.6                # front to rear axle, the road's length scale
    track_m = 1.5                    # left to right wheel track
    speed_mps = 20.0                 # or speed_profile = {times_s = [...], speeds_mps = [...]}
    corners = ["FL", "FR", "RL", "RR"]
    spread = "draw"                  # "draw": each corner a uniform draw in the Table 2 box
    spread_seed = 11                 #   around [parameters], seeded; "none": all the same
    coherence_decay = 1.0            # α of the left/right coherence below
    [vehicle.sensors.FL]             # per corner: keys of [sensors] over the shared table
    offset_mps2 = [0.1, -0.05]

The vehicle's road (:class:`VehicleRoad`): two ISO 8608 wheel tracks in distance s, left
and right with the coherence (the magnitude-squared coherence of the two tracks at
wavenumber n, cycles/m)::

    γ²(n) = |G_LR(n)|² / (G_LL(n)·G_RR(n)) = exp(−2α·n·B)

B the track width: a simple exponential coherence in wavenumber, 1 at long wavelengths and
falling off once the wavelength is short against the track (for measured left/right
coherence see Bogsjö, "Coherence of road roughness in left and right wheel-path", Vehicle
System Dynamics 46, sup. 1, 2008). Harmonic i of the right track is
``a_i·(γ_i·e^{iφ_i} + √(1 − γ_i²)·e^{iθ_i})`` with φ, θ independent uniform phases, so
its PSD is Gd in expectation and its coherence with the left γ_i². The rear wheel of a
side reads that side's track a wheelbase L behind the front: ``zr_R(t) = z(s(t) − L)``,
with ``s(t) = ∫ v dt`` the speed profile's distance; at a constant speed that is the
front's road delayed by exactly L / v.

The accelerometer reads, at sample k (time t_k = k·T)::

    y_k = LP(z̈)(t_k − d) + b + β_k + LP(n)_k

with LP the sensor's low-pass (continuous Butterworth, run at the plant's integration
step by the bilinear transform pre-warped at the cut-off) and n the sensing element's white
noise, ``noise_rms_mps2`` over the band 0 … fs/2 (so a low-pass also lowers it). The damper
force, the truth every output reports, is::

    Fd = k0·x1 + c0·s(v)·v + Fer + fh·w,   v = ẋ1 = x2 − x4,
    s(v) = rebound (v > 0), compression (v < 0)
    ẇ = (v/δ)·(1 − |w|ⁿ·(γ + β·sign(v·w)))      Bouc–Wen, n = 1, β = 1, γ = 0: Dahl

w is dimensionless; under steady motion |w| → (β + γ)^(−1/n), so with β + γ = 1 the
hysteretic force saturates at ±fh and builds up over a deflection of about δ.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import ConfigError, ParameterError
from gateway.model import UNCERTAINTY, Parameters

#: Geometric mean of each ISO 8608 class, Gd(n0) in m³ at n0 = 0.1 cycles/m.
ISO8608_GD0 = {c: 16e-6 * 4**i for i, c in enumerate("ABCDEFGH")}
ISO8608_N0 = 0.1
ISO8608_BAND = (0.011, 10.0)


# ----------------------------------------------------------------------------- roads
@dataclass(frozen=True)
class SineRoad:
    """zr = amplitude·sin(2π·frequency·t): the paper's sinusoidal bumps by default."""

    amplitude_m: float = 0.015
    frequency_hz: float = 2.0

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = 2 * math.pi * self.frequency_hz
        return self.amplitude_m * np.sin(w * t), self.amplitude_m * w * np.cos(w * t)


@dataclass(frozen=True)
class FlatRoad:
    """zr = 0."""

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros_like(t), np.zeros_like(t)


@dataclass(frozen=True)
class Iso8608Road:
    """A random road of ISO 8608 class ``road_class`` driven at ``speed_mps``."""

    road_class: str = "C"
    speed_mps: float = 20.0
    scale: float = 0.2
    seed: int = 0

    def psd(self, n: np.ndarray) -> np.ndarray:
        """Displacement PSD Gd(n) in m³ (one-sided, per cycle/m), before ``scale``."""
        return ISO8608_GD0[self.road_class] * (n / ISO8608_N0) ** -2.0

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Road displacement and velocity on a uniform grid ``t`` that starts at 0."""
        if t[0] != 0.0:
            raise ValueError("Iso8608Road.sample expects a uniform grid starting at t = 0")
        dt = float(t[1] - t[0])
        n_pts = len(t)
        nfft = 1 << math.ceil(math.log2(max(n_pts, 2)))
        f = np.fft.rfftfreq(nfft, dt)
        n = f / self.speed_mps
        df = f[1] - f[0]
        band = (n >= ISO8608_BAND[0]) & (n <= ISO8608_BAND[1])
        amp = np.zeros_like(f)
        amp[band] = np.sqrt(2.0 * self.psd(n[band]) * df / self.speed_mps) * self.scale
        phase = np.random.default_rng(self.seed).uniform(0.0, 2 * math.pi, len(f))
        # z(t) = Σ a_i cos(2π f_i t + φ_i): an inverse real FFT evaluates the sum.
        spec = amp * np.exp(1j * phase) * (nfft / 2.0)
        z = np.fft.irfft(spec, nfft)[:n_pts]
        zdot = np.fft.irfft(spec * (2j * math.pi * f), nfft)[:n_pts]
        return z, zdot


@dataclass(frozen=True)
class SpeedProfile:
    """Vehicle speed v(t), piecewise linear through ``(times_s[i], speeds_mps[i])`` and
    constant outside them; one knot is a constant speed."""

    times_s: tuple[float, ...] = (0.0,)
    speeds_mps: tuple[float, ...] = (20.0,)

    @property
    def constant(self) -> bool:
        return len(set(self.speeds_mps)) == 1

    def speed(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self.times_s, self.speeds_mps)

    def distance(self, t: np.ndarray) -> np.ndarray:
        """s(t) = ∫₀ᵗ v dt, exactly (piecewise quadratic)."""
        tk = np.asarray(self.times_s, dtype=float)
        vk = np.asarray(self.speeds_mps, dtype=float)
        if tk[0] > 0.0:  # constant from t = 0 to the first knot
            tk, vk = np.r_[0.0, tk], np.r_[vk[0], vk]
        slope = np.r_[np.diff(vk) / np.diff(tk), 0.0]
        cum = np.r_[0.0, np.cumsum(vk[:-1] * np.diff(tk) + 0.5 * slope[:-1] * np.diff(tk) ** 2)]
        t = np.asarray(t, dtype=float)
        i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, None)
        dt = t - tk[i]
        return cum[i] + vk[i] * dt + 0.5 * slope[i] * dt**2


@dataclass(frozen=True)
class VehicleRoad:
    """Left and right ISO 8608 wheel tracks, coherent (see the module text), on a spatial
    grid of ``ds_m`` over ``length_m``, driven at ``speed``."""

    road_class: str = "C"
    scale: float = 0.2
    seed: int = 0
    speed: SpeedProfile = field(default_factory=SpeedProfile)
    track_m: float = 1.5
    coherence_decay: float = 1.0
    ds_m: float = 1e-3
    length_m: float = 400.0

    def coherence(self, n: np.ndarray) -> np.ndarray:
        """The model's magnitude-squared coherence γ²(n) = exp(−2α·n·B)."""
        return np.exp(-2.0 * self.coherence_decay * np.asarray(n) * self.track_m)

    def psd(self, n: np.ndarray) -> np.ndarray:
        """Each track's displacement PSD Gd(n) in m³ after ``scale``."""
        return ISO8608_GD0[self.road_class] * (n / ISO8608_N0) ** -2.0 * self.scale**2

    @property
    def nfft(self) -> int:
        return 1 << math.ceil(math.log2(max(self.length_m / self.ds_m, 2.0)))

    def harmonics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Wavenumbers n (cycles/m) and the complex amplitudes of the left and right tracks:
        ``z(s) = Σ Re(c_i·e^{2πi·n_i·s})``."""
        nfft = self.nfft
        n = np.fft.rfftfreq(nfft, self.ds_m)
        band = (n >= ISO8608_BAND[0]) & (n <= ISO8608_BAND[1])
        amp = np.zeros_like(n)
        amp[band] = np.sqrt(2.0 * self.psd(n[band]) * (n[1] - n[0]))
        rng = np.random.default_rng(self.seed)
        phi = rng.uniform(0.0, 2 * math.pi, len(n))
        theta = rng.uniform(0.0, 2 * math.pi, len(n))
        g = np.sqrt(self.coherence(n))
        left = amp * np.exp(1j * phi)
        right = amp * (g * np.exp(1j * phi) + np.sqrt(1.0 - g**2) * np.exp(1j * theta))
        return n, left, right

    def profile(self, side: str, behind_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """One track on the grid ``s_j = j·ds``: ``z(s_j − behind_m)`` and ``dz/ds`` there
        (the shift applied to every harmonic, so exact for any ``behind_m``)."""
        if side not in ("L", "R"):
            raise ValueError(f"side {side!r}: expected 'L' or 'R'")
        n, left, right = self.harmonics()
        c = (left if side == "L" else right) * np.exp(-2j * math.pi * n * behind_m)
        spec = c * (self.nfft / 2.0)
        return (np.fft.irfft(spec, self.nfft), np.fft.irfft(spec * (2j * math.pi * n), self.nfft))

    def track(self, side: str, behind_m: float = 0.0) -> TrackRoad:
        """The road one wheel sees: ``side`` "L" or "R", ``behind_m`` behind the front axle."""
        return TrackRoad(self, side, behind_m)


@dataclass(frozen=True)
class TrackRoad:
    """One wheel's road on a :class:`VehicleRoad`: ``zr(t) = z(s(t) − behind_m)``,
    ``żr = z'(s(t) − behind_m)·v(t)``."""

    road: VehicleRoad
    side: str
    behind_m: float = 0.0

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z, dz = self.road.profile(self.side, self.behind_m)
        grid = np.arange(len(z)) * self.road.ds_m
        s = self.road.speed.distance(t)
        if s[-1] > grid[-1]:
            raise ValueError(f"the road's grid ends at {grid[-1]:g} m, the run reaches {s[-1]:g} m")
        return np.interp(s, grid, z), np.interp(s, grid, dz) * self.road.speed.speed(t)


Road = SineRoad | FlatRoad | Iso8608Road | TrackRoad


# ----------------------------------------------------------------------------- duty cycle
@dataclass(frozen=True)
class DutySchedule:
    """Duty cycle u(t) ∈ [0, 1], held between samples.

    kinds: ``constant`` (value), ``steps`` (times_s, values: u = values[i] from times_s[i]),
    ``switching`` (random levels in [low, high] with exponential dwell, mean_dwell_s, seed),
    ``sweep`` (triangle between low and high with period_s).
    """

    kind: str = "constant"
    value: float = 0.1
    times_s: tuple[float, ...] = ()
    values: tuple[float, ...] = ()
    low: float = 0.0
    high: float = 1.0
    mean_dwell_s: float = 0.25
    period_s: float = 4.0
    seed: int = 0

    def sample(self, t: np.ndarray) -> np.ndarray:
        if self.kind == "constant":
            u = np.full_like(t, self.value)
        elif self.kind == "steps":
            idx = np.searchsorted(np.asarray(self.times_s), t, side="right") - 1
            u = np.where(idx >= 0, np.asarray(self.values)[np.clip(idx, 0, None)], self.values[0])
        elif self.kind == "switching":
            rng = np.random.default_rng(self.seed)
            u = np.empty_like(t)
            t_next, level, i = 0.0, 0.0, 0
            for i, ti in enumerate(t):
                if ti >= t_next:
                    level = rng.uniform(self.low, self.high)
                    t_next = ti + rng.exponential(self.mean_dwell_s)
                u[i] = level
        elif self.kind == "sweep":
            phase = (t / self.period_s) % 1.0
            tri = 1.0 - np.abs(2.0 * phase - 1.0)
            u = self.low + (self.high - self.low) * tri
        else:  # pragma: no cover - rejected when the scenario is loaded
            raise ConfigError(f"unknown duty kind {self.kind!r}")
        return np.clip(u, 0.0, 1.0)


# ----------------------------------------------------------------------------- sensors, damper
Pair = tuple[float, float]


@dataclass(frozen=True)
class SensorEffects:
    """The two accelerometers as they are: ``y = LP(z̈)(t − d) + b + β + n`` per axis
    (sprung, unsprung). ``cutoff_hz`` None is an ideal (infinite-bandwidth) sensor."""

    offset_mps2: Pair = (0.0, 0.0)
    drift_mps2_per_sqrt_s: Pair = (0.0, 0.0)
    cutoff_hz: tuple[float | None, float | None] = (None, None)
    order: tuple[int, int] = (1, 1)
    delay_s: Pair = (0.0, 0.0)

    @property
    def ideal(self) -> bool:
        return self == SensorEffects()


@dataclass(frozen=True)
class DamperModel:
    """The real damper beyond the model's tanh: rebound/compression factors on c0 and a
    Bouc–Wen hysteretic force ``fh·w`` (Dahl: β = 1, γ = 0, n = 1), see the module text."""

    rebound: float = 1.0
    compression: float = 1.0
    hysteresis: str = "none"
    hysteresis_force_n: float = 0.0
    hysteresis_deflection_m: float = 1e-3
    hysteresis_beta: float = 1.0
    hysteresis_gamma: float = 0.0
    hysteresis_exponent: float = 1.0

    @property
    def asymmetric(self) -> bool:
        return self.rebound != 1.0 or self.compression != 1.0

    @property
    def hysteretic(self) -> bool:
        return self.hysteresis != "none" and self.hysteresis_force_n != 0.0

    @property
    def ideal(self) -> bool:
        return not (self.asymmetric or self.hysteretic)


# ----------------------------------------------------------------------------- Table 2
#: Table 2's parameters in the order of a vertex's signs and index bits.
TABLE2_ORDER = tuple(UNCERTAINTY)
TABLE2_VERTICES = 2 ** len(TABLE2_ORDER)


def table2_box(nominal: Parameters) -> dict[str, tuple[float, float]]:
    """The Table 2 box around ``nominal``: each parameter's (lower, upper) bound."""
    return {
        n: (getattr(nominal, n) * (1 - r), getattr(nominal, n) * (1 + r))
        for n, r in UNCERTAINTY.items()
    }


def vertex_signs(index: int) -> tuple[int, ...]:
    """Signs (−1/+1) of vertex ``index``: the order of ``itertools.product((-1, 1), repeat=10)``,
    so bit ``9 − i`` of the index set puts parameter ``TABLE2_ORDER[i]`` at its upper bound."""
    if not 0 <= index < TABLE2_VERTICES:
        raise ValueError(f"vertex index {index}: expected 0 … {TABLE2_VERTICES - 1}")
    nb = len(TABLE2_ORDER)
    return tuple(1 if index >> (nb - 1 - i) & 1 else -1 for i in range(nb))


def table2_vertex(nominal: Parameters, vertex: int | str) -> Parameters:
    """The plant at a vertex of the Table 2 box: an index 0 … 1023 or a string of ten
    signs ``+``/``-`` in the order of :data:`TABLE2_ORDER`."""
    if isinstance(vertex, str):
        if len(vertex) != len(TABLE2_ORDER) or set(vertex) - {"+", "-"}:
            raise ValueError(
                f"vertex {vertex!r}: expected {len(TABLE2_ORDER)} signs + or - "
                f"({' '.join(TABLE2_ORDER)})"
            )
        signs = tuple(1 if c == "+" else -1 for c in vertex)
    else:
        signs = vertex_signs(vertex)
    return nominal.replace(
        **{
            n: getattr(nominal, n) * (1 + s * UNCERTAINTY[n])
            for n, s in zip(TABLE2_ORDER, signs, strict=True)
        }
    )


def table2_draw(nominal: Parameters, rng: np.random.Generator | int) -> Parameters:
    """A plant drawn uniformly in the Table 2 box around ``nominal`` (seed or generator)."""
    rng = np.random.default_rng(rng) if isinstance(rng, int) else rng
    return nominal.replace(
        **{n: getattr(nominal, n) * (1 + rng.uniform(-r, r)) for n, r in UNCERTAINTY.items()}
    )


# ----------------------------------------------------------------------------- vehicle
VEHICLE_CORNERS = ("FL", "FR", "RL", "RR")
_SPREADS = ("draw", "none")


@dataclass(frozen=True)
class VehicleModel:
    """Four quarter cars on one road: geometry, speed, each corner's plant and sensors."""

    wheelbase_m: float = 2.6
    track_m: float = 1.5
    road: VehicleRoad = field(default_factory=VehicleRoad)
    corners: tuple[str, ...] = VEHICLE_CORNERS
    spread: str = "draw"
    spread_seed: int = 0
    parameters: Mapping[str, Parameters] = field(default_factory=dict)  #: per corner
    sensors: Mapping[str, SensorEffects] = field(default_factory=dict)  #: per corner

    @property
    def speed(self) -> SpeedProfile:
        return self.road.speed

    def road_of(self, corner: str) -> TrackRoad:
        """The road under ``corner``: its side's track, a wheelbase behind at the rear."""
        return self.road.track(corner[1], self.wheelbase_m if corner[0] == "R" else 0.0)


def _vehicle_corner(sc: Scenario, corner: str) -> Scenario:
    v = sc.vehicle
    assert v is not None
    if corner not in v.corners:
        raise ConfigError(
            f"{sc.name}: corner {corner} is not one of the vehicle's ({', '.join(v.corners)})"
        )
    i = VEHICLE_CORNERS.index(corner)
    duty = (
        sc.duty
        if sc.duty.kind != "switching"
        else dataclasses.replace(sc.duty, seed=sc.duty.seed + i)
    )
    note = f"draw {v.spread_seed}/{corner}" if v.spread == "draw" else sc.plant
    return dataclasses.replace(
        sc,
        name=f"{sc.name}-{corner}",
        seed=sc.seed + 1000 * i,
        road=v.road_of(corner),
        duty=duty,
        parameters=v.parameters[corner],
        sensors=v.sensors[corner],
        plant=note,
        vehicle=None,
    )


# ----------------------------------------------------------------------------- scenario
@dataclass(frozen=True)
class Scenario:
    """Everything that defines one simulated run of the plant."""

    name: str = "scenario"
    duration_s: float = 15.0
    sample_rate_hz: float = 1000.0
    plant_rate_hz: float = 10000.0
    noise_rms_mps2: float = 0.05
    seed: int = 0
    road: Road = field(default_factory=SineRoad)
    duty: DutySchedule = field(default_factory=DutySchedule)
    parameters: Parameters = field(default_factory=Parameters)
    sensors: SensorEffects = field(default_factory=SensorEffects)
    actuator_delay_s: float = 0.0
    damper: DamperModel = field(default_factory=DamperModel)
    plant: str = ""  #: how [plant] chose the parameters ("vertex ++-…", …)
    faults: Any = None  #: gateway.sim.faults.FaultPlan from the [faults] table, if any
    vehicle: VehicleModel | None = None  #: the [vehicle] table: four corners, one road

    @property
    def corners(self) -> tuple[str, ...]:
        """The vehicle's corners (empty: a one-corner scenario)."""
        return self.vehicle.corners if self.vehicle is not None else ()

    def corner(self, corner: str) -> Scenario:
        """One corner of a vehicle scenario as a scenario of its own: that corner's road,
        parameters, sensors, noise seed (and switching seed); faults stay shared (each
        fault says its corner)."""
        if self.vehicle is None:
            return self
        return _vehicle_corner(self, corner)

    def effects(self) -> tuple[str, ...]:
        """What this scenario adds to the model's own plant, by name (empty: none)."""
        s, d = self.sensors, self.damper
        out = [
            name
            for name, on in (
                ("offset", any(s.offset_mps2)),
                ("drift", any(s.drift_mps2_per_sqrt_s)),
                ("low-pass", any(c is not None for c in s.cutoff_hz)),
                ("sensor delay", any(s.delay_s)),
                ("actuator delay", self.actuator_delay_s > 0),
                ("asymmetry", d.asymmetric),
                ("hysteresis", d.hysteretic),
                ("plant", bool(self.plant)),
            )
            if on
        ]
        return tuple(out)

    def with_overrides(
        self,
        *,
        seed: int | None = None,
        duration_s: float | None = None,
        noise_rms_mps2: float | None = None,
    ) -> Scenario:
        """This scenario with command-line overrides; a new seed reseeds the road too."""
        if duration_s is not None and duration_s <= 0:
            raise ConfigError(f"duration {duration_s!r} s: expected > 0")
        if noise_rms_mps2 is not None and noise_rms_mps2 < 0:
            raise ConfigError(f"noise {noise_rms_mps2!r} m/s²: expected >= 0")
        if seed is not None and seed < 0:
            raise ConfigError(f"seed {seed!r}: expected an integer >= 0")
        changes: dict = {
            k: v
            for k, v in (
                ("seed", seed),
                ("duration_s", duration_s),
                ("noise_rms_mps2", noise_rms_mps2),
            )
            if v is not None
        }
        if seed is not None and isinstance(self.road, Iso8608Road):
            changes["road"] = dataclasses.replace(self.road, seed=seed)
        elif seed is not None and isinstance(self.road, TrackRoad):
            changes["road"] = dataclasses.replace(
                self.road, road=dataclasses.replace(self.road.road, seed=seed)
            )
        if seed is not None and self.vehicle is not None:
            changes["vehicle"] = dataclasses.replace(
                self.vehicle, road=dataclasses.replace(self.vehicle.road, seed=seed)
            )
        if duration_s is not None and self.vehicle is not None:
            changes["vehicle"] = _with_length(changes.get("vehicle", self.vehicle), duration_s)
        return dataclasses.replace(self, **changes)

    @property
    def substeps(self) -> int:
        """Plant integration steps per sample (the plant runs at ≥ plant_rate_hz)."""
        return max(1, math.ceil(self.plant_rate_hz / self.sample_rate_hz - 1e-9))


_ROAD_KEYS = {
    "sine": {"amplitude_m", "frequency_hz"},
    "flat": set(),
    "iso8608": {"class", "speed_mps", "scale", "seed"},
}
_DUTY_KEYS = {
    "constant": {"value"},
    "steps": {"times_s", "values"},
    "switching": {"low", "high", "mean_dwell_s", "seed"},
    "sweep": {"low", "high", "period_s"},
}
#: the tables a scenario may have ([road], [duty], …): each must be a TOML table
_TABLES = (
    "road",
    "duty",
    "parameters",
    "sensors",
    "actuator",
    "damper",
    "plant",
    "faults",
    "vehicle",
)
_TOP_KEYS = {
    "name",
    "duration_s",
    "sample_rate_hz",
    "plant_rate_hz",
    "noise_rms_mps2",
    "seed",
} | set(_TABLES)
_VEHICLE_KEYS = {
    "wheelbase_m",
    "track_m",
    "speed_mps",
    "speed_profile",
    "corners",
    "spread",
    "spread_seed",
    "coherence_decay",
    "sensors",
}
_SENSOR_KEYS = {"offset_mps2", "drift_mps2_per_sqrt_s", "cutoff_hz", "order", "delay_ms"}
_DAMPER_KEYS = {
    "rebound",
    "compression",
    "hysteresis",
    "hysteresis_force_n",
    "hysteresis_deflection_m",
    "hysteresis_beta",
    "hysteresis_gamma",
    "hysteresis_exponent",
}
_HYSTERESIS = ("none", "dahl", "bouc-wen")
MAX_SENSOR_ORDER = 8
MAX_DELAY_MS = 100.0


def _number(
    source: str,
    key: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    strict_lo: bool = False,
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{source}: {key} = {value!r}: expected a finite number")
    if lo is not None and (value < lo or (strict_lo and value == lo)):
        raise ConfigError(
            f"{source}: {key} = {value!r}: expected {'>' if strict_lo else '>='} {lo}"
        )
    if hi is not None and value > hi:
        raise ConfigError(f"{source}: {key} = {value!r}: expected <= {hi}")
    return float(value)


def _seed(source: str, key: str, value: Any) -> int:
    """A random seed: an integer >= 0 (numpy's generators refuse a negative one)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{source}: {key} = {value!r}: expected a seed (an integer >= 0)")
    return value


def _name(source: str, value: Any) -> str:
    """A scenario's name: it names files (``demo``'s plots and recording directories), so
    one path component: no ``/`` or ``\\``, no control character, not ``.`` or ``..``."""
    if not isinstance(value, str):
        raise ConfigError(f"{source}: name = {value!r}: expected a string")
    if (
        not value.strip()
        or value in (".", "..")
        or any(c in "/\\" or ord(c) < 32 or ord(c) == 127 for c in value)
    ):
        raise ConfigError(
            f"{source}: name = {value!r}: expected a plain name (it names files: no '/', "
            "'\\', control characters, '.' or '..')"
        )
    return value


def _check_keys(source: str, table: str, got: Mapping[str, Any], allowed: set[str]) -> None:
    extra = sorted(set(got) - allowed)
    if extra:
        raise ConfigError(
            f"{source}: unknown key '{table}{extra[0]}' "
            f"(expected one of {', '.join(sorted(allowed)) or 'none'})"
        )


def _road(source: str, t: Mapping[str, Any], seed: int) -> Road:
    kind = t.get("kind")
    if kind not in _ROAD_KEYS:
        raise ConfigError(
            f"{source}: road.kind = {kind!r}: expected one of {', '.join(_ROAD_KEYS)}"
        )
    _check_keys(source, "road.", {k: v for k, v in t.items() if k != "kind"}, _ROAD_KEYS[kind])
    if kind == "sine":
        return SineRoad(
            _number(source, "road.amplitude_m", t.get("amplitude_m", 0.015), lo=0),
            _number(source, "road.frequency_hz", t.get("frequency_hz", 2.0), lo=0, strict_lo=True),
        )
    if kind == "flat":
        return FlatRoad()
    cls = t.get("class", "C")
    if cls not in ISO8608_GD0:
        raise ConfigError(f"{source}: road.class = {cls!r}: expected one of A … H")
    return Iso8608Road(
        cls,
        _number(source, "road.speed_mps", t.get("speed_mps", 20.0), lo=0, strict_lo=True),
        _number(source, "road.scale", t.get("scale", 0.2), lo=0, strict_lo=True),
        _seed(source, "road.seed", t.get("seed", seed)),
    )


def _duty(source: str, t: Mapping[str, Any], seed: int) -> DutySchedule:
    kind = t.get("kind", "constant")
    if kind not in _DUTY_KEYS:
        raise ConfigError(
            f"{source}: duty.kind = {kind!r}: expected one of {', '.join(_DUTY_KEYS)}"
        )
    _check_keys(source, "duty.", {k: v for k, v in t.items() if k != "kind"}, _DUTY_KEYS[kind])
    u = lambda key, default: _number(source, f"duty.{key}", t.get(key, default), lo=0, hi=1)  # noqa: E731
    if kind == "constant":
        return DutySchedule("constant", value=u("value", 0.1))
    if kind == "steps":
        times, values = t.get("times_s"), t.get("values")
        if (
            not isinstance(times, list)
            or not isinstance(values, list)
            or not times
            or len(times) != len(values)
        ):
            raise ConfigError(f"{source}: duty.times_s and duty.values must be lists of one length")
        times_f = tuple(_number(source, f"duty.times_s[{i}]", v, lo=0) for i, v in enumerate(times))
        if any(b <= a for a, b in itertools.pairwise(times_f)):
            raise ConfigError(f"{source}: duty.times_s must be strictly increasing")
        vals = tuple(
            _number(source, f"duty.values[{i}]", v, lo=0, hi=1) for i, v in enumerate(values)
        )
        return DutySchedule("steps", times_s=times_f, values=vals)
    low, high = u("low", 0.0), u("high", 1.0)
    if high < low:
        raise ConfigError(f"{source}: duty.low = {low} is above duty.high = {high}")
    if kind == "switching":
        return DutySchedule(
            "switching",
            low=low,
            high=high,
            mean_dwell_s=_number(
                source, "duty.mean_dwell_s", t.get("mean_dwell_s", 0.25), lo=0, strict_lo=True
            ),
            seed=_seed(source, "duty.seed", t.get("seed", seed)),
        )
    return DutySchedule(
        "sweep",
        low=low,
        high=high,
        period_s=_number(source, "duty.period_s", t.get("period_s", 4.0), lo=0, strict_lo=True),
    )


def _pair(source: str, key: str, value: Any, **limits: Any) -> Pair:
    """One number for both axes, or [sprung, unsprung]."""
    if isinstance(value, list):
        if len(value) != 2:
            raise ConfigError(
                f"{source}: {key} = {value!r}: expected one number or [sprung, unsprung]"
            )
        return (
            _number(source, f"{key}[0]", value[0], **limits),
            _number(source, f"{key}[1]", value[1], **limits),
        )
    v = _number(source, key, value, **limits)
    return (v, v)


def _sensors(source: str, t: Mapping[str, Any], table: str = "sensors") -> SensorEffects:
    try:
        return _sensors_in(source, t)
    except ConfigError as err:
        if table == "sensors":
            raise
        raise ConfigError(str(err).replace("sensors.", f"{table}.")) from None


def _sensors_in(source: str, t: Mapping[str, Any]) -> SensorEffects:
    _check_keys(source, "sensors.", t, _SENSOR_KEYS)
    cut = t.get("cutoff_hz")
    cutoff: tuple[float | None, float | None] = (None, None)
    if cut is not None:
        cutoff = _pair(source, "sensors.cutoff_hz", cut, lo=0, strict_lo=True)
    order = _pair(source, "sensors.order", t.get("order", 1), lo=1, hi=MAX_SENSOR_ORDER)
    if any(o != int(o) for o in order):
        raise ConfigError(f"{source}: sensors.order = {t['order']!r}: expected a whole number")
    if "order" in t and cut is None:
        raise ConfigError(f"{source}: sensors.order without sensors.cutoff_hz")
    delay = _pair(source, "sensors.delay_ms", t.get("delay_ms", 0.0), lo=0, hi=MAX_DELAY_MS)
    return SensorEffects(
        offset_mps2=_pair(source, "sensors.offset_mps2", t.get("offset_mps2", 0.0)),
        drift_mps2_per_sqrt_s=_pair(
            source, "sensors.drift_mps2_per_sqrt_s", t.get("drift_mps2_per_sqrt_s", 0.0), lo=0
        ),
        cutoff_hz=cutoff,
        order=(int(order[0]), int(order[1])),
        delay_s=(delay[0] * 1e-3, delay[1] * 1e-3),
    )


def _damper(source: str, t: Mapping[str, Any]) -> DamperModel:
    _check_keys(source, "damper.", t, _DAMPER_KEYS)
    kind = t.get("hysteresis", "none")
    if kind not in _HYSTERESIS:
        raise ConfigError(
            f"{source}: damper.hysteresis = {kind!r}: expected one of {', '.join(_HYSTERESIS)}"
        )
    shape = {"hysteresis_beta", "hysteresis_gamma", "hysteresis_exponent"} & set(t)
    if shape and kind != "bouc-wen":
        raise ConfigError(
            f"{source}: damper.{sorted(shape)[0]} is for hysteresis = "
            f'"bouc-wen" only (dahl is β = 1, γ = 0, n = 1)'
        )
    if kind == "none" and {"hysteresis_force_n", "hysteresis_deflection_m"} & set(t):
        raise ConfigError(
            f'{source}: damper.hysteresis_force_n needs damper.hysteresis = "dahl" or "bouc-wen"'
        )
    num = lambda key, default, **kw: _number(source, f"damper.{key}", t.get(key, default), **kw)  # noqa: E731
    beta, gamma = (
        (num("hysteresis_beta", 0.5), num("hysteresis_gamma", 0.5))
        if kind == "bouc-wen"
        else (1.0, 0.0)
    )
    if kind == "bouc-wen" and not (beta > 0 and -beta <= gamma <= beta):
        raise ConfigError(
            f"{source}: damper.hysteresis_beta = {beta}, hysteresis_gamma = "
            f"{gamma}: expected β > 0 and −β ≤ γ ≤ β (a bounded loop)"
        )
    return DamperModel(
        rebound=num("rebound", 1.0, lo=0),
        compression=num("compression", 1.0, lo=0),
        hysteresis=kind,
        hysteresis_force_n=num("hysteresis_force_n", 0.0, lo=0),
        hysteresis_deflection_m=num("hysteresis_deflection_m", 1e-3, lo=0, strict_lo=True),
        hysteresis_beta=beta,
        hysteresis_gamma=gamma,
        hysteresis_exponent=num("hysteresis_exponent", 1.0, lo=0.5, hi=10)
        if kind == "bouc-wen"
        else 1.0,
    )


def _plant(source: str, t: Mapping[str, Any], base: Parameters) -> tuple[Parameters, str]:
    """Resolve [plant] (vertex, draw or relative) into the true parameters."""
    _check_keys(source, "plant.", t, {"vertex", "draw", "relative"})
    if len(t) > 1:
        raise ConfigError(
            f"{source}: [plant] takes one of vertex, draw, relative (found {', '.join(sorted(t))})"
        )
    if "vertex" in t:
        v = t["vertex"]
        if isinstance(v, bool) or not isinstance(v, (int, str)):
            raise ConfigError(
                f"{source}: plant.vertex = {v!r}: expected an index 0 … "
                f"{TABLE2_VERTICES - 1} or {len(TABLE2_ORDER)} signs + or -"
            )
        try:
            p = table2_vertex(base, v)
        except ValueError as err:
            raise ConfigError(f"{source}: plant.{err}") from None
        signs = v if isinstance(v, str) else "".join("+" if s > 0 else "-" for s in vertex_signs(v))
        return p, f"vertex {signs}"
    if "draw" in t:
        d = t["draw"]
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise ConfigError(f"{source}: plant.draw = {d!r}: expected a seed (an integer >= 0)")
        return table2_draw(base, d), f"draw {d}"
    if "relative" in t:
        r = t["relative"]
        if not isinstance(r, dict) or not r:
            raise ConfigError(f"{source}: plant.relative must be a table of parameter = change")
        unknown = sorted(set(r) - set(TABLE2_ORDER))
        if unknown:
            raise ConfigError(
                f"{source}: unknown parameter plant.relative.{unknown[0]} "
                f"(expected one of {', '.join(TABLE2_ORDER)})"
            )
        ch = {
            n: getattr(base, n)
            * (1 + _number(source, f"plant.relative.{n}", v, lo=-1, strict_lo=True))
            for n, v in r.items()
        }
        note = "relative " + " ".join(f"{n} {100 * v:+g} %" for n, v in r.items())
        return base.replace(**ch), note
    return base, ""


def _grid(
    speed: SpeedProfile, duration_s: float, wheelbase_m: float, step_s: float
) -> tuple[float, float]:
    """The vehicle road's spatial step (the distance of one RK4 stage at the top speed: at a
    constant speed the stage times fall on the grid) and its length (run + wheelbase)."""
    ds = max(speed.speeds_mps) * step_s
    length = float(speed.distance(np.array([duration_s]))[0]) + wheelbase_m + 2 * ds
    return ds, length


def _with_length(v: VehicleModel, duration_s: float) -> VehicleModel:
    ds, length = _grid(v.speed, duration_s, v.wheelbase_m, v.road.ds_m / max(v.speed.speeds_mps))
    return dataclasses.replace(v, road=dataclasses.replace(v.road, ds_m=ds, length_m=length))


def _speed(source: str, t: Mapping[str, Any], road: Mapping[str, Any]) -> SpeedProfile:
    if "speed_mps" in t and "speed_profile" in t:
        raise ConfigError(f"{source}: vehicle.speed_mps and vehicle.speed_profile: give one")
    if "speed_profile" in t:
        prof = t["speed_profile"]
        if (
            not isinstance(prof, dict)
            or set(prof) != {"times_s", "speeds_mps"}
            or not isinstance(prof["times_s"], list)
            or not isinstance(prof["speeds_mps"], list)
            or not prof["times_s"]
            or len(prof["times_s"]) != len(prof["speeds_mps"])
        ):
            raise ConfigError(
                f"{source}: vehicle.speed_profile: expected {{times_s = [...], "
                "speeds_mps = [...]}, lists of one length"
            )
        times = tuple(
            _number(source, f"vehicle.speed_profile.times_s[{i}]", v, lo=0)
            for i, v in enumerate(prof["times_s"])
        )
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ConfigError(
                f"{source}: vehicle.speed_profile.times_s must be strictly increasing"
            )
        speeds = tuple(
            _number(source, f"vehicle.speed_profile.speeds_mps[{i}]", v, lo=0, strict_lo=True)
            for i, v in enumerate(prof["speeds_mps"])
        )
        return SpeedProfile(times, speeds)
    if "speed_mps" in t:
        if "speed_mps" in road:
            raise ConfigError(f"{source}: vehicle.speed_mps and road.speed_mps: give one")
        v = _number(source, "vehicle.speed_mps", t["speed_mps"], lo=0, strict_lo=True)
    else:
        v = _number(source, "road.speed_mps", road.get("speed_mps", 20.0), lo=0, strict_lo=True)
    return SpeedProfile((0.0,), (v,))


def _vehicle(
    source: str, t: Mapping[str, Any], data: Mapping[str, Any], sc: Scenario
) -> VehicleModel:
    """Validate [vehicle] against the rest of the scenario ``sc``."""
    _check_keys(source, "vehicle.", t, _VEHICLE_KEYS)
    road = data.get("road", {})
    if not isinstance(sc.road, Iso8608Road):
        raise ConfigError(
            f'{source}: [vehicle] needs road.kind = "iso8608" (found {road.get("kind", "sine")!r})'
        )
    num = lambda key, default, **kw: _number(source, f"vehicle.{key}", t.get(key, default), **kw)  # noqa: E731
    wheelbase = num("wheelbase_m", 2.6, lo=0, strict_lo=True)
    track = num("track_m", 1.5, lo=0, strict_lo=True)
    decay = num("coherence_decay", 1.0, lo=0)
    corners = t.get("corners", list(VEHICLE_CORNERS))
    if (
        not isinstance(corners, list)
        or not corners
        or not all(isinstance(c, str) and c in VEHICLE_CORNERS for c in corners)
        or len(set(corners)) != len(corners)
    ):
        raise ConfigError(
            f"{source}: vehicle.corners = {corners!r}: expected distinct corners "
            f"among {', '.join(VEHICLE_CORNERS)}"
        )
    spread = t.get("spread", "draw")
    if spread not in _SPREADS:
        raise ConfigError(
            f"{source}: vehicle.spread = {spread!r}: expected one of {', '.join(_SPREADS)}"
        )
    if spread == "draw" and "plant" in data:
        raise ConfigError(
            f'{source}: vehicle.spread = "draw" draws each corner in the '
            "Table 2 box around [parameters]: leave out [plant] (or spread = "
            '"none")'
        )
    seed = t.get("spread_seed", sc.seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"{source}: vehicle.spread_seed = {seed!r}: expected an integer >= 0")
    sens = t.get("sensors", {})
    if not isinstance(sens, dict) or not all(isinstance(v, dict) for v in sens.values()):
        raise ConfigError(f"{source}: vehicle.sensors must be tables [vehicle.sensors.<corner>]")
    unknown = sorted(set(sens) - set(corners))
    if unknown:
        raise ConfigError(
            f"{source}: unknown corner vehicle.sensors.{unknown[0]} (the "
            f"vehicle's corners: {', '.join(corners)})"
        )
    shared = data.get("sensors", {})
    sensors = {
        c: _sensors(source, {**shared, **sens[c]}, f"vehicle.sensors.{c}")
        if c in sens
        else sc.sensors
        for c in corners
    }
    rng = np.random.default_rng(seed)
    draws = {c: table2_draw(sc.parameters, rng) for c in VEHICLE_CORNERS}  # FL FR RL RR
    params = {c: draws[c] if spread == "draw" else sc.parameters for c in corners}
    speed = _speed(source, t, road)
    ds, length = _grid(speed, sc.duration_s, wheelbase, 0.5 / (sc.sample_rate_hz * sc.substeps))
    assert isinstance(sc.road, Iso8608Road)
    vroad = VehicleRoad(
        sc.road.road_class, sc.road.scale, sc.road.seed, speed, track, decay, ds, length
    )
    return VehicleModel(wheelbase, track, vroad, tuple(corners), spread, seed, params, sensors)


def scenario_from_mapping(data: Mapping[str, Any], *, source: str = "scenario") -> Scenario:
    """Validate a scenario table (as read from TOML) into a :class:`Scenario`."""
    _check_keys(source, "", data, _TOP_KEYS)
    seed = _seed(source, "seed", data.get("seed", 0))
    for table in _TABLES:
        if table in data and not isinstance(data[table], dict):
            raise ConfigError(f"{source}: [{table}] must be a table")
    try:
        params = Parameters.from_mapping(
            data.get("parameters", {}), source=f"{source}: [parameters]"
        )
        params, plant_note = _plant(source, data.get("plant", {}), params)
    except ParameterError as err:
        raise ConfigError(str(err)) from None
    actuator = data.get("actuator", {})
    _check_keys(source, "actuator.", actuator, {"delay_ms"})
    sc = Scenario(
        name=_name(source, data.get("name", Path(source).stem)),
        duration_s=_number(
            source, "duration_s", data.get("duration_s", 15.0), lo=0, strict_lo=True
        ),
        sample_rate_hz=_number(
            source, "sample_rate_hz", data.get("sample_rate_hz", 1000.0), lo=1, hi=100000
        ),
        plant_rate_hz=_number(
            source, "plant_rate_hz", data.get("plant_rate_hz", 10000.0), lo=1000, hi=1e6
        ),
        noise_rms_mps2=_number(source, "noise_rms_mps2", data.get("noise_rms_mps2", 0.05), lo=0),
        seed=seed,
        road=_road(source, data.get("road", {"kind": "sine"}), seed),
        duty=_duty(source, data.get("duty", {}), seed),
        parameters=params,
        sensors=_sensors(source, data.get("sensors", {})),
        actuator_delay_s=1e-3
        * _number(
            source, "actuator.delay_ms", actuator.get("delay_ms", 0.0), lo=0, hi=MAX_DELAY_MS
        ),
        damper=_damper(source, data.get("damper", {})),
        plant=plant_note,
    )
    step_rate = sc.sample_rate_hz * sc.substeps
    for cut in sc.sensors.cutoff_hz:
        if cut is not None and cut >= 0.45 * step_rate:
            raise ConfigError(
                f"{source}: sensors.cutoff_hz = {cut:g}: expected below "
                f"{0.45 * step_rate:g} Hz (0.45 of the plant's {step_rate:g} Hz "
                "step; raise plant_rate_hz)"
            )
    if "faults" in data:
        from gateway.sim.faults import faults_from_mapping

        sc = dataclasses.replace(sc, faults=faults_from_mapping(data["faults"], source=source))
    if "vehicle" in data:
        sc = dataclasses.replace(sc, vehicle=_vehicle(source, data["vehicle"], data, sc))
    return sc


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario TOML file, or a shipped scenario by name (``iso-c``, ``sine``, …)."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and p.name in shipped_scenarios():
        text = (
            resources.files("gateway.data")
            .joinpath("scenarios")
            .joinpath(f"{p.name}.toml")
            .read_text("utf-8")
        )
        source = f"{p.name} (shipped)"
    else:
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError(
                f"{p}: cannot read scenario: {err.strerror} "
                f"(shipped scenarios: {', '.join(shipped_scenarios())})"
            ) from None
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    data.setdefault("name", p.stem)
    return scenario_from_mapping(data, source=source)


def shipped_scenarios() -> list[str]:
    """Names of the scenario files shipped in ``gateway/data/scenarios``."""
    root = resources.files("gateway.data").joinpath("scenarios")
    return sorted(e.name[:-5] for e in root.iterdir() if e.name.endswith(".toml"))
