"""Duty-cycle schedules u(t) and the [duty] table of a scenario file."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from gateway.errors import ConfigError
from gateway.sim.values import check_keys, read_number, read_seed
from gateway.util.arrays import FloatArray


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
        return cast(FloatArray, np.clip(u, 0.0, 1.0))


_DUTY_KEYS = {
    "constant": {"value"},
    "steps": {"times_s", "values"},
    "switching": {"low", "high", "mean_dwell_s", "seed"},
    "sweep": {"low", "high", "period_s"},
}


def duty_from_table(source: str, t: Mapping[str, Any], seed: int) -> DutySchedule:
    kind = t.get("kind", "constant")
    if kind not in _DUTY_KEYS:
        raise ConfigError(
            f"{source}: duty.kind = {kind!r}: expected one of {', '.join(_DUTY_KEYS)}"
        )
    check_keys(source, "duty.", {k: v for k, v in t.items() if k != "kind"}, _DUTY_KEYS[kind])

    def u(key: str, default: float) -> float:
        return read_number(source, f"duty.{key}", t.get(key, default), lo=0, hi=1)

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
        times_f = tuple(
            read_number(source, f"duty.times_s[{i}]", v, lo=0) for i, v in enumerate(times)
        )
        if any(b <= a for a, b in itertools.pairwise(times_f)):
            raise ConfigError(f"{source}: duty.times_s must be strictly increasing")
        vals = tuple(
            read_number(source, f"duty.values[{i}]", v, lo=0, hi=1) for i, v in enumerate(values)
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
            mean_dwell_s=read_number(
                source, "duty.mean_dwell_s", t.get("mean_dwell_s", 0.25), lo=0, strict_lo=True
            ),
            seed=read_seed(source, "duty.seed", t.get("seed", seed)),
        )
    return DutySchedule(
        "sweep",
        low=low,
        high=high,
        period_s=read_number(source, "duty.period_s", t.get("period_s", 4.0), lo=0, strict_lo=True),
    )
