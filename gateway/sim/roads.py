"""Road profiles: a sine, a flat road, ISO 8608 random roads, a vehicle's two coherent
wheel tracks under a speed profile, and the [road] table of a scenario file.

ISO 8608: ``Gd(n) = Gd(n0)·(n/n0)^-2`` with ``n0 = 0.1`` cycles/m, generated as a sum of
harmonics with uniform random phases, amplitude ``sqrt(2·Gd(n_i)·Δn)``, band 0.011–10
cycles/m, then multiplied by ``scale``.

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
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from gateway.errors import ConfigError
from gateway.sim.values import check_keys, read_number, read_seed
from gateway.util.arrays import FloatArray

#: Geometric mean of each ISO 8608 class, Gd(n0) in m³ at n0 = 0.1 cycles/m.
ISO8608_GD0 = {c: 16e-6 * 4**i for i, c in enumerate("ABCDEFGH")}
ISO8608_N0 = 0.1
ISO8608_BAND = (0.011, 10.0)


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
        return cast(FloatArray, ISO8608_GD0[self.road_class] * (n / ISO8608_N0) ** -2.0)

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
        return cast(FloatArray, np.interp(t, self.times_s, self.speeds_mps))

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
        return cast(FloatArray, cum[i] + vk[i] * dt + 0.5 * slope[i] * dt**2)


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
        return cast(FloatArray, np.exp(-2.0 * self.coherence_decay * np.asarray(n) * self.track_m))

    def psd(self, n: np.ndarray) -> np.ndarray:
        """Each track's displacement PSD Gd(n) in m³ after ``scale``."""
        return cast(
            FloatArray, ISO8608_GD0[self.road_class] * (n / ISO8608_N0) ** -2.0 * self.scale**2
        )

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

_ROAD_KEYS = {
    "sine": {"amplitude_m", "frequency_hz"},
    "flat": set(),
    "iso8608": {"class", "speed_mps", "scale", "seed"},
}


def road_from_table(source: str, t: Mapping[str, Any], seed: int) -> Road:
    kind = t.get("kind")
    if kind not in _ROAD_KEYS:
        raise ConfigError(
            f"{source}: road.kind = {kind!r}: expected one of {', '.join(_ROAD_KEYS)}"
        )
    check_keys(source, "road.", {k: v for k, v in t.items() if k != "kind"}, _ROAD_KEYS[kind])
    if kind == "sine":
        return SineRoad(
            read_number(source, "road.amplitude_m", t.get("amplitude_m", 0.015), lo=0),
            read_number(
                source, "road.frequency_hz", t.get("frequency_hz", 2.0), lo=0, strict_lo=True
            ),
        )
    if kind == "flat":
        return FlatRoad()
    cls = t.get("class", "C")
    if cls not in ISO8608_GD0:
        raise ConfigError(f"{source}: road.class = {cls!r}: expected one of A … H")
    return Iso8608Road(
        cls,
        read_number(source, "road.speed_mps", t.get("speed_mps", 20.0), lo=0, strict_lo=True),
        read_number(source, "road.scale", t.get("scale", 0.2), lo=0, strict_lo=True),
        read_seed(source, "road.seed", t.get("seed", seed)),
    )
