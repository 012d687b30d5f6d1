"""The design's defaults derived from the vehicle: parameter files merged, and the noise and
model-error levels that follow from the car's mass, the damper's force range and the sensor.

Parameter files (``design --parameters`` repeated, later files overriding earlier keys,
e.g. a car file then a damper file) hold ``[parameters]`` (the model's, any subset) and
optionally ``model_error_psd`` (N²/s, at the top level or in ``[identification]``: the
damper model's residual, as an identification writes it) and ``[sensor]``
(``noise_rms_mps2``: one number or [sprung, unsprung]; ``offset_drift``, m/s²/√s).
Other tables (what an identification reports besides) are left to their readers.

The derived defaults, each with where it came from (:func:`derive_defaults`):

* ER-force model error PSD ``q``: the damper file's ``model_error_psd``; else, for the
  paper's bench (Table 1 exactly), 1 N²/s (its model fits its damper); else
  ``q = 2 (ε F)² / τ`` with ``F = fc + c0·v_ref`` the damper's force range, ``ε`` the
  relative error of a damper model that was not identified on the damper (5 %: the
  paper's model leaves 6 % of a real MR damper's span) and ``τ`` its time constant (the
  error moves as fast as the force does). Large enough that the observer leans on the
  accelerometers where the model is wrong (the kinematic estimate, bench/accuracy/scale.py).
* body-force rms: 0.15 N per 2.27 kg of sprung mass (the bench's 0.15 N, 0.66 % of the
  corner's weight); its bandwidth is kept (5 rad/s, the body's own motion).
* road scale: geometric similarity, lengths as the cube root of the mass: 0.2 for the
  bench's 2.27 kg (the paper's 1/5 scale), 1 from about 280 kg on.
* noise and offset drift: the sensor's (``[sensor]``); else the bench's accelerometers,
  0.05 m/s² and 0.003 m/s²/√s: accelerations, which do not scale with the car (their
  force equivalent ms·b does, and the offset states remove it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gateway.errors import DesignError, ParameterError
from gateway.model import Parameters
from gateway.util.fsutil import check_input_file, read_toml

#: The bench's defaults (the paper's Table 1 rig), reproduced exactly for its parameters.
BENCH = Parameters()
BENCH_ER_PSD = 1.0  #: N²/s
BENCH_BODY_FORCE_RMS = 0.15  #: N, for ms = 2.27 kg
BENCH_ROAD_SCALE = 0.2  #: the bench is 1/5 scale
BENCH_NOISE = 0.05  #: m/s², the bench's accelerometers
BENCH_OFFSET_DRIFT = 0.003  #: m/s²/√s
#: Relative error of a damper model not identified on the damper (ε), and the damper
#: velocity at which its viscous part is counted in the force range (v_ref).
MODEL_ERROR_FRACTION = 0.05
V_REF = 0.5  #: m/s


@dataclass(frozen=True)
class VehicleFiles:
    """Parameter files merged: the parameters (validated once) and what else they said."""

    parameters: Parameters = field(default_factory=Parameters)
    sources: tuple[str, ...] = ()
    model_error_psd: tuple[float, str] | None = None  #: (N²/s, file)
    noise_rms_mps2: tuple[tuple[float, float], str] | None = None
    offset_drift: tuple[float, str] | None = None


def _number(path: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DesignError(f"{path}: {key} = {value!r}: expected a finite number")
    if value <= 0:
        raise DesignError(f"{path}: {key} = {value!r}: expected > 0")
    return float(value)


def read_parameter_files(paths: Sequence[str | Path]) -> VehicleFiles:
    """Merge parameter files in order (later keys win) and validate the result once."""
    merged: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for p in paths:
        path = str(p)
        check_input_file(path, DesignError, "parameters", pipe=True)
        data = read_toml(path, ParameterError, "parameters")
        ident = data.get("identification", {})
        sensor = data.get("sensor", {})
        if not isinstance(ident, dict) or not isinstance(sensor, dict):
            raise DesignError(f"{path}: [identification] and [sensor] must be tables")
        if "parameters" in data:
            table = data["parameters"]
            if not isinstance(table, dict):
                raise ParameterError(f"{path}: [parameters] must be a table")
        else:  # a flat file: its numbers are parameters
            table = {
                k: v
                for k, v in data.items()
                if k not in ("model_error_psd", "identification", "sensor", "name", "model")
            }
        known = set(Parameters().as_dict())
        unknown = sorted(set(table) - known)
        if unknown:  # named with its file, before the merge
            raise ParameterError(
                f"{path}: unknown parameter {unknown[0]!r} (expected one of "
                f"{', '.join(sorted(known))})"
            )
        merged.update(table)
        psd = data.get("model_error_psd", ident.get("model_error_psd"))
        if psd is not None:
            extra["model_error_psd"] = (_number(path, "model_error_psd", psd), path)
        if "noise_rms_mps2" in sensor:
            v = sensor["noise_rms_mps2"]
            v = v if isinstance(v, list) else [v]
            if len(v) not in (1, 2):
                raise DesignError(f"{path}: [sensor] noise_rms_mps2: one number or two")
            pair = tuple(_number(path, "[sensor] noise_rms_mps2", x) for x in v)
            extra["noise_rms_mps2"] = ((pair[0], pair[-1]), path)
        if "offset_drift" in sensor:
            extra["offset_drift"] = (
                _number(path, "[sensor] offset_drift", sensor["offset_drift"]),
                path,
            )
    sources = tuple(str(p) for p in paths)
    params = Parameters.from_mapping(merged, source=" + ".join(sources) or "parameters")
    return VehicleFiles(params, sources, **extra)


@dataclass(frozen=True)
class Derived:
    """One derived default: the DesignSpec field, its value and where it came from."""

    name: str
    value: Any
    origin: str

    def __str__(self) -> str:
        v = self.value
        text = ", ".join(f"{x:.4g}" for x in v) if isinstance(v, tuple) else f"{v:.4g}"
        unit = _UNITS[self.name]
        return f"{self.name} = {text}{' ' if unit else ''}{unit}: {self.origin}"


_UNITS = {
    "er_force_psd": "N²/s",
    "body_force_rms": "N",
    "road_scale": "",
    "noise_rms_mps2": "m/s²",
    "offset_drift": "m/s²/√s",
}


def force_range(p: Parameters) -> float:
    """The damper's force range F = fc + c0·v_ref, N."""
    return p.fc + p.c0 * V_REF


def derive_defaults(files: VehicleFiles) -> list[Derived]:
    """The defaults of :class:`design.spec.DesignSpec` that follow from the vehicle."""
    p = files.parameters
    bench = p == BENCH
    out: list[Derived] = []
    if files.model_error_psd is not None:
        q, src = files.model_error_psd
        out.append(Derived("er_force_psd", q, f"model_error_psd of {src}"))
    elif bench:
        out.append(Derived("er_force_psd", BENCH_ER_PSD, "the paper's bench: its model fits"))
    else:
        F = force_range(p)
        q = 2.0 * (MODEL_ERROR_FRACTION * F) ** 2 / p.tau
        out.append(
            Derived(
                "er_force_psd",
                q,
                f"2·({MODEL_ERROR_FRACTION:g}·F)²/tau, F = fc + c0·{V_REF:g} m/s = {F:.4g} N: "
                "a damper model not identified",
            )
        )
    out.append(
        Derived(
            "body_force_rms",
            BENCH_BODY_FORCE_RMS * (p.ms / BENCH.ms),
            f"0.15 N per 2.27 kg of ms = {p.ms:g} kg",
        )
    )
    out.append(
        Derived(
            "road_scale",
            min(1.0, BENCH_ROAD_SCALE * (p.ms / BENCH.ms) ** (1.0 / 3.0)),
            "lengths as (ms / 2.27 kg)^(1/3) of the 1/5-scale bench, at most 1",
        )
    )
    if files.noise_rms_mps2 is not None:
        noise, src = files.noise_rms_mps2
        out.append(Derived("noise_rms_mps2", noise, f"[sensor] of {src}"))
    else:
        out.append(Derived("noise_rms_mps2", (BENCH_NOISE,) * 2, "the bench's accelerometers"))
    if files.offset_drift is not None:
        drift, src = files.offset_drift
        out.append(Derived("offset_drift", drift, f"[sensor] of {src}"))
    else:
        out.append(
            Derived(
                "offset_drift",
                BENCH_OFFSET_DRIFT,
                "the bench's accelerometers; an acceleration, independent of scale",
            )
        )
    return out
