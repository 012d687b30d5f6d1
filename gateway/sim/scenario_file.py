"""Scenario files: the TOML format, its validation into a :class:`Scenario` (every error
names the file and the key), and the shipped scenarios.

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
    coherence_decay = 1.0            # α of the left/right coherence (gateway.sim.roads)
    [vehicle.sensors.FL]             # per corner: keys of [sensors] over the shared table
    offset_mps2 = [0.1, -0.05]

The roads are described in :mod:`gateway.sim.roads`, what the sensors and the damper add in
:mod:`gateway.sim.effects`.
"""

from __future__ import annotations

import dataclasses
import itertools
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import ConfigError, ParameterError
from gateway.model import Parameters
from gateway.sim.duty import duty_from_table
from gateway.sim.effects import MAX_DELAY_MS, damper_from_table, sensors_from_table
from gateway.sim.roads import Iso8608Road, SpeedProfile, VehicleRoad, road_from_table
from gateway.sim.scenario import VEHICLE_CORNERS, Scenario, VehicleModel, road_grid
from gateway.sim.table2 import plant_from_table, table2_draw
from gateway.sim.values import check_keys, read_number, read_seed

_SPREADS = ("draw", "none")  #: how a vehicle's corners differ: [vehicle] spread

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
            read_number(source, f"vehicle.speed_profile.times_s[{i}]", v, lo=0)
            for i, v in enumerate(prof["times_s"])
        )
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ConfigError(
                f"{source}: vehicle.speed_profile.times_s must be strictly increasing"
            )
        speeds = tuple(
            read_number(source, f"vehicle.speed_profile.speeds_mps[{i}]", v, lo=0, strict_lo=True)
            for i, v in enumerate(prof["speeds_mps"])
        )
        return SpeedProfile(times, speeds)
    if "speed_mps" in t:
        if "speed_mps" in road:
            raise ConfigError(f"{source}: vehicle.speed_mps and road.speed_mps: give one")
        v = read_number(source, "vehicle.speed_mps", t["speed_mps"], lo=0, strict_lo=True)
    else:
        v = read_number(source, "road.speed_mps", road.get("speed_mps", 20.0), lo=0, strict_lo=True)
    return SpeedProfile((0.0,), (v,))


def _vehicle(
    source: str, t: Mapping[str, Any], data: Mapping[str, Any], sc: Scenario
) -> VehicleModel:
    """Validate [vehicle] against the rest of the scenario ``sc``."""
    check_keys(source, "vehicle.", t, _VEHICLE_KEYS)
    road = data.get("road", {})
    if not isinstance(sc.road, Iso8608Road):
        raise ConfigError(
            f'{source}: [vehicle] needs road.kind = "iso8608" (found {road.get("kind", "sine")!r})'
        )

    def num(k: str, default: float, **kw: Any) -> float:
        return read_number(source, f"vehicle.{k}", t.get(k, default), **kw)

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
        c: sensors_from_table(source, {**shared, **sens[c]}, f"vehicle.sensors.{c}")
        if c in sens
        else sc.sensors
        for c in corners
    }
    rng = np.random.default_rng(seed)
    draws = {c: table2_draw(sc.parameters, rng) for c in VEHICLE_CORNERS}  # FL FR RL RR
    params = {c: draws[c] if spread == "draw" else sc.parameters for c in corners}
    speed = _speed(source, t, road)
    ds, length = road_grid(speed, sc.duration_s, wheelbase, 0.5 / (sc.sample_rate_hz * sc.substeps))
    assert isinstance(sc.road, Iso8608Road)
    vroad = VehicleRoad(
        sc.road.road_class, sc.road.scale, sc.road.seed, speed, track, decay, ds, length
    )
    return VehicleModel(wheelbase, track, vroad, tuple(corners), spread, seed, params, sensors)


def scenario_from_mapping(data: Mapping[str, Any], *, source: str = "scenario") -> Scenario:
    """Validate a scenario table (as read from TOML) into a :class:`Scenario`."""
    check_keys(source, "", data, _TOP_KEYS)
    seed = read_seed(source, "seed", data.get("seed", 0))
    for table in _TABLES:
        if table in data and not isinstance(data[table], dict):
            raise ConfigError(f"{source}: [{table}] must be a table")
    try:
        params = Parameters.from_mapping(
            data.get("parameters", {}), source=f"{source}: [parameters]"
        )
        params, plant_note = plant_from_table(source, data.get("plant", {}), params)
    except ParameterError as err:
        raise ConfigError(str(err)) from None
    actuator = data.get("actuator", {})
    check_keys(source, "actuator.", actuator, {"delay_ms"})
    sc = Scenario(
        name=_name(source, data.get("name", Path(source).stem)),
        duration_s=read_number(
            source, "duration_s", data.get("duration_s", 15.0), lo=0, strict_lo=True
        ),
        sample_rate_hz=read_number(
            source, "sample_rate_hz", data.get("sample_rate_hz", 1000.0), lo=1, hi=100000
        ),
        plant_rate_hz=read_number(
            source, "plant_rate_hz", data.get("plant_rate_hz", 10000.0), lo=1000, hi=1e6
        ),
        noise_rms_mps2=read_number(
            source, "noise_rms_mps2", data.get("noise_rms_mps2", 0.05), lo=0
        ),
        seed=seed,
        road=road_from_table(source, data.get("road", {"kind": "sine"}), seed),
        duty=duty_from_table(source, data.get("duty", {}), seed),
        parameters=params,
        sensors=sensors_from_table(source, data.get("sensors", {})),
        actuator_delay_s=1e-3
        * read_number(
            source, "actuator.delay_ms", actuator.get("delay_ms", 0.0), lo=0, hi=MAX_DELAY_MS
        ),
        damper=damper_from_table(source, data.get("damper", {})),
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
