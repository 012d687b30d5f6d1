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
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import ConfigError, ParameterError
from gateway.model import Parameters

#: Geometric mean of each ISO 8608 class, Gd(n0) in m³ at n0 = 0.1 cycles/m.
ISO8608_GD0 = {c: 16e-6 * 4 ** i for i, c in enumerate("ABCDEFGH")}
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
        nfft = 1 << int(math.ceil(math.log2(max(n_pts, 2))))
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


Road = SineRoad | FlatRoad | Iso8608Road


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
    faults: Any = None          #: gateway.faults.FaultPlan from the [faults] table, if any

    def with_overrides(self, *, seed: int | None = None, duration_s: float | None = None,
                       noise_rms_mps2: float | None = None) -> Scenario:
        """This scenario with command-line overrides; a new seed reseeds the road too."""
        if duration_s is not None and duration_s <= 0:
            raise ConfigError(f"duration {duration_s!r} s: expected > 0")
        if noise_rms_mps2 is not None and noise_rms_mps2 < 0:
            raise ConfigError(f"noise {noise_rms_mps2!r} m/s²: expected >= 0")
        changes: dict = {k: v for k, v in (("seed", seed), ("duration_s", duration_s),
                                           ("noise_rms_mps2", noise_rms_mps2)) if v is not None}
        if seed is not None and hasattr(self.road, "seed"):
            changes["road"] = dataclasses.replace(self.road, seed=seed)
        return dataclasses.replace(self, **changes)

    @property
    def substeps(self) -> int:
        """Plant integration steps per sample (the plant runs at ≥ plant_rate_hz)."""
        return max(1, math.ceil(self.plant_rate_hz / self.sample_rate_hz - 1e-9))


_ROAD_KEYS = {"sine": {"amplitude_m", "frequency_hz"}, "flat": set(),
              "iso8608": {"class", "speed_mps", "scale", "seed"}}
_DUTY_KEYS = {"constant": {"value"}, "steps": {"times_s", "values"},
              "switching": {"low", "high", "mean_dwell_s", "seed"},
              "sweep": {"low", "high", "period_s"}}
_TOP_KEYS = {"name", "duration_s", "sample_rate_hz", "plant_rate_hz", "noise_rms_mps2",
             "seed", "road", "duty", "parameters", "faults"}


def _number(source: str, key: str, value: Any, *, lo: float | None = None,
            hi: float | None = None, strict_lo: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{source}: {key} = {value!r}: expected a finite number")
    if lo is not None and (value < lo or (strict_lo and value == lo)):
        raise ConfigError(f"{source}: {key} = {value!r}: expected {'>' if strict_lo else '>='} {lo}")
    if hi is not None and value > hi:
        raise ConfigError(f"{source}: {key} = {value!r}: expected <= {hi}")
    return float(value)


def _check_keys(source: str, table: str, got: Mapping[str, Any], allowed: set[str]) -> None:
    extra = sorted(set(got) - allowed)
    if extra:
        raise ConfigError(f"{source}: unknown key {table}{extra[0]!r} "
                          f"(expected one of {', '.join(sorted(allowed)) or 'none'})")


def _road(source: str, t: Mapping[str, Any], seed: int) -> Road:
    kind = t.get("kind")
    if kind not in _ROAD_KEYS:
        raise ConfigError(f"{source}: road.kind = {kind!r}: expected one of {', '.join(_ROAD_KEYS)}")
    _check_keys(source, "road.", {k: v for k, v in t.items() if k != "kind"}, _ROAD_KEYS[kind])
    if kind == "sine":
        return SineRoad(_number(source, "road.amplitude_m", t.get("amplitude_m", 0.015), lo=0),
                        _number(source, "road.frequency_hz", t.get("frequency_hz", 2.0),
                                lo=0, strict_lo=True))
    if kind == "flat":
        return FlatRoad()
    cls = t.get("class", "C")
    if cls not in ISO8608_GD0:
        raise ConfigError(f"{source}: road.class = {cls!r}: expected one of A … H")
    return Iso8608Road(cls, _number(source, "road.speed_mps", t.get("speed_mps", 20.0),
                                    lo=0, strict_lo=True),
                       _number(source, "road.scale", t.get("scale", 0.2), lo=0, strict_lo=True),
                       int(_number(source, "road.seed", t.get("seed", seed))))


def _duty(source: str, t: Mapping[str, Any], seed: int) -> DutySchedule:
    kind = t.get("kind", "constant")
    if kind not in _DUTY_KEYS:
        raise ConfigError(f"{source}: duty.kind = {kind!r}: expected one of {', '.join(_DUTY_KEYS)}")
    _check_keys(source, "duty.", {k: v for k, v in t.items() if k != "kind"}, _DUTY_KEYS[kind])
    u = lambda key, default: _number(source, f"duty.{key}", t.get(key, default), lo=0, hi=1)  # noqa: E731
    if kind == "constant":
        return DutySchedule("constant", value=u("value", 0.1))
    if kind == "steps":
        times, values = t.get("times_s"), t.get("values")
        if not isinstance(times, list) or not isinstance(values, list) or not times \
                or len(times) != len(values):
            raise ConfigError(f"{source}: duty.times_s and duty.values must be lists of one length")
        times_f = tuple(_number(source, f"duty.times_s[{i}]", v, lo=0) for i, v in enumerate(times))
        if any(b <= a for a, b in zip(times_f, times_f[1:])):
            raise ConfigError(f"{source}: duty.times_s must be strictly increasing")
        vals = tuple(_number(source, f"duty.values[{i}]", v, lo=0, hi=1) for i, v in enumerate(values))
        return DutySchedule("steps", times_s=times_f, values=vals)
    low, high = u("low", 0.0), u("high", 1.0)
    if high < low:
        raise ConfigError(f"{source}: duty.low = {low} is above duty.high = {high}")
    if kind == "switching":
        return DutySchedule("switching", low=low, high=high,
                            mean_dwell_s=_number(source, "duty.mean_dwell_s",
                                                 t.get("mean_dwell_s", 0.25), lo=0, strict_lo=True),
                            seed=int(_number(source, "duty.seed", t.get("seed", seed))))
    return DutySchedule("sweep", low=low, high=high,
                        period_s=_number(source, "duty.period_s", t.get("period_s", 4.0),
                                         lo=0, strict_lo=True))


def scenario_from_mapping(data: Mapping[str, Any], *, source: str = "scenario") -> Scenario:
    """Validate a scenario table (as read from TOML) into a :class:`Scenario`."""
    _check_keys(source, "", data, _TOP_KEYS)
    seed = int(_number(source, "seed", data.get("seed", 0)))
    for table in ("road", "duty", "parameters"):
        if table in data and not isinstance(data[table], dict):
            raise ConfigError(f"{source}: [{table}] must be a table")
    try:
        params = Parameters.from_mapping(data.get("parameters", {}), source=f"{source}: [parameters]")
    except ParameterError as err:
        raise ConfigError(str(err)) from None
    sc = Scenario(
        name=str(data.get("name", Path(source).stem)),
        duration_s=_number(source, "duration_s", data.get("duration_s", 15.0), lo=0, strict_lo=True),
        sample_rate_hz=_number(source, "sample_rate_hz", data.get("sample_rate_hz", 1000.0),
                               lo=1, hi=100000),
        plant_rate_hz=_number(source, "plant_rate_hz", data.get("plant_rate_hz", 10000.0),
                              lo=1000, hi=1e6),
        noise_rms_mps2=_number(source, "noise_rms_mps2", data.get("noise_rms_mps2", 0.05), lo=0),
        seed=seed,
        road=_road(source, data.get("road", {"kind": "sine"}), seed),
        duty=_duty(source, data.get("duty", {}), seed),
        parameters=params,
    )
    if "faults" in data:
        from gateway.faults import faults_from_mapping
        sc = dataclasses.replace(sc, faults=faults_from_mapping(data["faults"], source=source))
    return sc


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario TOML file, or a shipped scenario by name (``iso-c``, ``sine``, …)."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and p.name in shipped_scenarios():
        text = resources.files("gateway.data").joinpath("scenarios").joinpath(f"{p.name}.toml").read_text("utf-8")
        source = f"{p.name} (shipped)"
    else:
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError(f"{p}: cannot read scenario: {err.strerror} "
                              f"(shipped scenarios: {', '.join(shipped_scenarios())})") from None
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
