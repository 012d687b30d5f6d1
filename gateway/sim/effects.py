"""What the real sensors and damper add to the model: offsets, drift, low-pass and delay
of each accelerometer, the damper's asymmetry and hysteresis; the [sensors] and [damper]
tables of a scenario file.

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

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gateway.errors import ConfigError
from gateway.sim.values import Pair, check_keys, read_number, read_pair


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


def sensors_from_table(source: str, t: Mapping[str, Any], table: str = "sensors") -> SensorEffects:
    try:
        return _sensors_in(source, t)
    except ConfigError as err:
        if table == "sensors":
            raise
        raise ConfigError(str(err).replace("sensors.", f"{table}.")) from None


def _sensors_in(source: str, t: Mapping[str, Any]) -> SensorEffects:
    check_keys(source, "sensors.", t, _SENSOR_KEYS)
    cut = t.get("cutoff_hz")
    cutoff: tuple[float | None, float | None] = (None, None)
    if cut is not None:
        cutoff = read_pair(source, "sensors.cutoff_hz", cut, lo=0, strict_lo=True)
    order = read_pair(source, "sensors.order", t.get("order", 1), lo=1, hi=MAX_SENSOR_ORDER)
    if any(o != int(o) for o in order):
        raise ConfigError(f"{source}: sensors.order = {t['order']!r}: expected a whole number")
    if "order" in t and cut is None:
        raise ConfigError(f"{source}: sensors.order without sensors.cutoff_hz")
    delay = read_pair(source, "sensors.delay_ms", t.get("delay_ms", 0.0), lo=0, hi=MAX_DELAY_MS)
    return SensorEffects(
        offset_mps2=read_pair(source, "sensors.offset_mps2", t.get("offset_mps2", 0.0)),
        drift_mps2_per_sqrt_s=read_pair(
            source, "sensors.drift_mps2_per_sqrt_s", t.get("drift_mps2_per_sqrt_s", 0.0), lo=0
        ),
        cutoff_hz=cutoff,
        order=(int(order[0]), int(order[1])),
        delay_s=(delay[0] * 1e-3, delay[1] * 1e-3),
    )


def damper_from_table(source: str, t: Mapping[str, Any]) -> DamperModel:
    check_keys(source, "damper.", t, _DAMPER_KEYS)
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

    def num(key: str, default: float, **kw: Any) -> float:
        return read_number(source, f"damper.{key}", t.get(key, default), **kw)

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
