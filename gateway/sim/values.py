"""Checked values of a scenario file's tables: every error names the file and the key."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from gateway.errors import ConfigError

#: a value per accelerometer axis: (sprung, unsprung)
Pair = tuple[float, float]


def read_number(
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


def read_seed(source: str, key: str, value: Any) -> int:
    """A random seed: an integer >= 0 (numpy's generators refuse a negative one)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{source}: {key} = {value!r}: expected a seed (an integer >= 0)")
    return value


def check_keys(source: str, table: str, got: Mapping[str, Any], allowed: set[str]) -> None:
    extra = sorted(set(got) - allowed)
    if extra:
        raise ConfigError(
            f"{source}: unknown key '{table}{extra[0]}' "
            f"(expected one of {', '.join(sorted(allowed)) or 'none'})"
        )


def read_pair(source: str, key: str, value: Any, **limits: Any) -> Pair:
    """One number for both axes, or [sprung, unsprung]."""
    if isinstance(value, list):
        if len(value) != 2:
            raise ConfigError(
                f"{source}: {key} = {value!r}: expected one number or [sprung, unsprung]"
            )
        return (
            read_number(source, f"{key}[0]", value[0], **limits),
            read_number(source, f"{key}[1]", value[1], **limits),
        )
    v = read_number(source, key, value, **limits)
    return (v, v)
