"""What an observer design is asked to do: the one validated specification.

Kept free of cvxpy so that the CLI can show defaults and validate arguments cheaply.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, cast

from gateway.errors import DesignError, ParameterError
from gateway.model import (
    EstimationModel,
    Parameters,
    QuarterCar,
    SensorDynamics,
    estimation_model,
)
from gateway.observer import BANK_DEFAULTS
from gateway.sim import ISO8608_GD0, ISO8608_N0
from gateway.util.fsutil import check_input_file, read_toml

METHODS = ("h2", "hinf", "kalman", "paper", "published")
#: The adaptation grid `design --adapt` uses: ms over Table 2's ±50 %, c0 over ±20 %, in
#: steps that leave any ms within about 10 % of a grid point and c0 within 5 %. The
#: innovations see c0/ms sharply (a member 10 % off in c0 has 1.5 – 3.5 × the NIS of the
#: true plant's, 10 % off in the ER gain fc 1.3 – 1.4 ×, in ks, k0, mus, kt ≤ 1.05 ×), so
#: with c0 in 20 % steps the bank matched c0/ms with a wrong ms (the force scales with
#: ms): 0.0226 / 0.0280 on `vehicle-iso-c` FR / RL, 0.0034 / 0.0265 with the 10 % steps.
ADAPT_MS = (0.5, 0.6, 0.72, 0.86, 1.0, 1.15, 1.3, 1.5)
ADAPT_C0 = (0.8, 0.9, 1.0, 1.1, 1.2)
#: The sensor the default design assumes: ideal. A common lag of both accelerometers cannot
#: be told from the data (a lagged sensor looks like a smoother road; the innovations of
#: designs assuming 300 Hz and none differ by < 3 % on every shipped scenario), so any lag
#: assumed is paid for on every sensor without it: an assumed 800 Hz low-pass brings a
#: 150 Hz sensor from 0.028 to 0.023 but costs ×4 on ideal ones (README, accuracy).
DEFAULT_SENSOR = SensorDynamics()
#: How the runtime picks a member of the adaptation bank (``adaptation`` in the observer
#: file): switch to the member of lowest averaged NIS when it is below ``switch_ratio`` of
#: the running one's. On the shipped scenarios Table 2 parameter errors bring the best
#: member's NIS to 0.02 – 0.13 of the nominal one's, an unmodelled hysteretic damper force
#: to 0.20 – 0.38 (a switch there fits the hysteresis with a wrong ms, c0).
DEFAULT_SELECTION: dict[str, float] = dict(BANK_DEFAULTS)


@dataclass(frozen=True)
class DesignSpec:
    """What a design is asked to do; stored in the observer file's ``design`` table."""

    method: str = "h2"
    rate_hz: float = 1000.0
    u_max: float = 1.0  #: certified for every duty cycle in [0, u_max]
    road_class: str = "C"  #: ISO 8608 class of the design road
    speed_mps: float = 20.0
    road_scale: float = 0.2  #: the bench is 1/5 scale
    noise_rms_mps2: tuple[float, float] = (0.05, 0.05)
    er_force_psd: float = 1.0  #: N²/s, white model error on dFer/dt
    body_force_rms: float = 0.15  #: N, rms of the unknown body force d (0: no d state)
    body_force_bandwidth: float = 5.0  #: rad/s, bandwidth ω_d of d
    decay_rate: float = 0.1  #: 1/s: every error mode decays at least this fast (the
    #: offsets' too: a faster one makes them follow the
    #: body motion of 2 Hz bumps)
    offset_drift: float = 0.003  #: m/s²/√s: random-walk intensity of each accelerometer
    #: offset (0: no offset states)
    #: The sensor the design assumes (default ideal, see ``DEFAULT_SENSOR``); a user who
    #: knows the sensor says so and gains (150 Hz told: about half the error).
    sensor: SensorDynamics = field(default_factory=lambda: DEFAULT_SENSOR)
    #: Online adaptation: relative values of ms and of c0 (× Table 1) over which a bank of
    #: certified gains is designed; () for either: no adaptation of it (both (): off).
    adapt_ms: tuple[float, ...] = ()
    adapt_c0: tuple[float, ...] = ()
    #: With adaptation: members for the sensors of ``design.hypotheses`` too, told apart by
    #: the noise floor (needs the ideal sensor as ``sensor``).
    sensor_hypotheses: bool = False
    #: The damper's rebound/compression asymmetry identified online and added to the force
    #: (``gateway.observer.asymmetry``; the file's ``adaptation.asymmetry``).
    asymmetry: bool = False
    #: The runtime's member selection, written to the file's ``adaptation`` table.
    selection: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_SELECTION))
    epsilon: float | None = 2.0  #: Theorem 1's ε (method paper); None: free
    parameters: Parameters = field(default_factory=Parameters)

    def __post_init__(self) -> None:
        for name, box in (("adapt_ms", 0.5), ("adapt_c0", 0.2)):
            values = getattr(self, name)
            if any(not (1 - box - 1e-9 <= v <= 1 + box + 1e-9) for v in values):
                raise DesignError(
                    f"{name} = {values}: every value must lie in the Table 2 box "
                    f"[{1 - box:g}, {1 + box:g}] (relative to nominal)"
                )
        unknown = sorted(set(self.selection) - set(BANK_DEFAULTS))
        if unknown:
            raise DesignError(
                f"adaptation setting {unknown[0]!r}: expected one of {', '.join(BANK_DEFAULTS)}"
            )
        for key, value in self.selection.items():
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or value <= 0
            ):
                raise DesignError(f"adaptation setting {key} = {value!r}: expected a number > 0")
        if not self.selection.get("switch_ratio", BANK_DEFAULTS["switch_ratio"]) < 1:
            raise DesignError("adaptation setting switch_ratio: expected < 1")
        if self.method not in METHODS:
            raise DesignError(
                f"unknown method {self.method!r} (expected one of {', '.join(METHODS)})"
            )
        if not 200.0 <= self.rate_hz <= 2000.0:
            raise DesignError(f"rate {self.rate_hz:g} Hz: expected 200 … 2000 Hz")
        if not 0.0 < self.u_max <= 1.0:
            raise DesignError(f"u_max = {self.u_max:g}: expected 0 < u_max <= 1")
        if self.road_class not in ISO8608_GD0:
            raise DesignError(f"road class {self.road_class!r}: expected one of A … H")
        if min(self.noise_rms_mps2) <= 0 or self.speed_mps <= 0 or self.road_scale <= 0:
            raise DesignError("noise rms, speed and road scale must be > 0")
        if (
            min(self.er_force_psd, self.decay_rate, self.body_force_rms, self.offset_drift) < 0
            or self.body_force_bandwidth <= 0
            or (self.epsilon is not None and self.epsilon <= 0)
        ):
            raise DesignError(
                "er_force_psd, decay_rate, body_force_rms and offset_drift must be "
                ">= 0, body_force_bandwidth and epsilon > 0"
            )
        if self.er_force_psd == 0 and self.method in ("h2", "hinf", "kalman"):
            raise DesignError(
                f"er_force_psd = 0: the {self.method} design needs the ER force's model "
                "error > 0 (its noise scales the state; 0 makes that scaling singular)"
            )

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def road_velocity_psd(self) -> float:
        """One-sided PSD of the road velocity, (m/s)²/Hz: (2π n0)²·Gd(n0)·V·scale²."""
        return cast(
            float,
            (2 * math.pi * ISO8608_N0) ** 2
            * ISO8608_GD0[self.road_class]
            * self.speed_mps
            * self.road_scale**2,
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["noise_rms_mps2"] = list(self.noise_rms_mps2)
        d["parameters"] = self.parameters.as_dict()
        d["sensor"] = self.sensor.as_dict()
        d["adapt_ms"], d["adapt_c0"] = list(self.adapt_ms), list(self.adapt_c0)
        d["selection"] = {**BANK_DEFAULTS, **self.selection}
        d["road_velocity_psd"] = self.road_velocity_psd
        return d

    def adaptation_grid(self) -> list[Parameters]:
        """The parameter values of the adaptation bank (nominal first; empty: off)."""
        if not (self.adapt_ms or self.adapt_c0):
            return []
        p = self.parameters
        grid = [
            p.replace(ms=p.ms * a, c0=p.c0 * b)
            for a in (self.adapt_ms or (1.0,))
            for b in (self.adapt_c0 or (1.0,))
        ]
        return sorted(grid, key=lambda q: q != p)

    def estimation_model(self) -> EstimationModel:
        """The design model: the quarter car, with the body-force state when asked for."""
        return estimation_model(
            QuarterCar(self.parameters),
            self.body_force_bandwidth if self.body_force_rms > 0 else None,
            offsets=self.offset_drift > 0,
            sensor=self.sensor,
        )

    def input_psd(self) -> tuple[float, ...]:
        """One-sided PSDs of the estimation model's inputs, in its order."""
        psd: tuple[float, ...] = (self.road_velocity_psd, self.er_force_psd)
        if self.body_force_rms > 0:  # ḋ = −ω d + w: var d = q/(2ω) for two-sided q
            psd += (4.0 * self.body_force_bandwidth * self.body_force_rms**2,)
        if self.offset_drift > 0:  # ḃ = w: var b(t) = (q/2)·t = σ²·t
            psd += (2.0 * self.offset_drift**2,) * 2
        return psd


#: Keys of a design TOML's top level (the rest are its tables).
_TOML_SCALARS = (
    "method",
    "rate_hz",
    "u_max",
    "road_class",
    "speed_mps",
    "road_scale",
    "noise_rms_mps2",
    "er_force_psd",
    "body_force_rms",
    "body_force_bandwidth",
    "decay_rate",
    "offset_drift",
    "epsilon",
)
_TOML_TABLES = ("sensor", "adaptation", "parameters")


def spec_from_toml(path: str | Path, **overrides: Any) -> DesignSpec:
    """A design TOML: the top-level keys of :class:`DesignSpec`, ``[sensor]`` (cutoff_hz,
    order, delay_s; no cutoff_hz: no low-pass), ``[adaptation]`` (``ms`` and ``c0``: the
    grid, relative to nominal; ``sensors``, ``asymmetry``; the selection settings
    ``switch_ratio``, ``nis_time_s``, ``decide_every``, ``settle_s``,
    ``excitation_min_mps2``) and ``[parameters]``. Every key
    left out keeps its default; ``overrides`` (DesignSpec fields) win over the file."""
    return spec_and_keys_from_toml(path, **overrides)[0]


def spec_and_keys_from_toml(path: str | Path, **overrides: Any) -> tuple[DesignSpec, set[str]]:
    """:func:`spec_from_toml`, and the top-level keys the file gives (the file is read once:
    it may be a pipe)."""
    check_input_file(path, DesignError, "design specification", pipe=True)
    data = read_toml(path, DesignError, "design specification")
    unknown = sorted(set(data) - set(_TOML_SCALARS) - set(_TOML_TABLES))
    if unknown:
        raise DesignError(
            f"{path}: unknown key {unknown[0]!r} (expected one of "
            f"{', '.join(_TOML_SCALARS + _TOML_TABLES)})"
        )
    kw = _toml_scalars(path, data)
    kw |= _toml_models(path, data)
    kw |= _toml_adaptation(path, dict(data.get("adaptation", {})))
    kw.update(overrides)
    try:
        return DesignSpec(**kw), set(data)
    except DesignError as err:
        raise DesignError(f"{path}: {err}") from None


def _toml_scalars(path: str | Path, data: dict[str, Any]) -> dict[str, Any]:
    """The top-level keys of a design TOML, checked: DesignSpec's fields."""
    kw: dict[str, Any] = {}
    types = {f.name: f.type for f in fields(DesignSpec)}
    for key in _TOML_SCALARS:
        if key not in data:
            continue
        value = data[key]
        if key == "noise_rms_mps2":
            value = [value] if isinstance(value, (int, float)) else value
            if (
                not isinstance(value, list)
                or len(value) not in (1, 2)
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            ):
                raise DesignError(
                    f"{path}: noise_rms_mps2 = {data[key]!r}: expected a number "
                    "or [sprung, unsprung]"
                )
            value = (float(value[0]), float(value[-1]))
        elif types[key] in ("str",):
            if not isinstance(value, str):
                raise DesignError(f"{path}: {key} = {value!r}: expected a string")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DesignError(f"{path}: {key} = {value!r}: expected a number")
        else:
            value = float(value)
        kw[key] = value
    return kw


def _toml_models(path: str | Path, data: dict[str, Any]) -> dict[str, Any]:
    """The tables of a design TOML checked; ``[sensor]`` and ``[parameters]`` read."""
    kw: dict[str, Any] = {}
    for key in _TOML_TABLES:
        if key in data and not isinstance(data[key], dict):
            raise DesignError(f"{path}: [{key}] must be a table")
    if isinstance(data.get("sensor"), dict):  # whole numbers, not truncated to one
        order = data["sensor"].get("order", 1)
        if isinstance(order, bool) or not isinstance(order, int):
            raise DesignError(f"{path}: [sensor] order = {order!r}: expected a whole number")
    try:
        if "sensor" in data:
            kw["sensor"] = SensorDynamics.from_mapping(data["sensor"], source=f"{path}: [sensor]")
        if "parameters" in data:
            kw["parameters"] = Parameters.from_mapping(
                data["parameters"], source=f"{path}: [parameters]"
            )
    except ParameterError as err:
        raise DesignError(str(err)) from None
    return kw


def _toml_adaptation(path: str | Path, adapt: dict[str, Any]) -> dict[str, Any]:
    """The ``[adaptation]`` table of a design TOML (a copy: consumed): the grids, the
    hypotheses and the selection settings."""
    kw: dict[str, Any] = {}
    if "sensors" in adapt:
        sensors = adapt.pop("sensors")
        if not isinstance(sensors, bool):
            raise DesignError(f"{path}: [adaptation] sensors = {sensors!r}: expected true/false")
        kw["sensor_hypotheses"] = sensors
    if "asymmetry" in adapt:
        asymmetry = adapt.pop("asymmetry")
        if not isinstance(asymmetry, bool):
            raise DesignError(
                f"{path}: [adaptation] asymmetry = {asymmetry!r}: expected true/false"
            )
        kw["asymmetry"] = asymmetry
    bad = sorted(set(adapt) - {"ms", "c0"} - set(BANK_DEFAULTS))
    if bad:
        raise DesignError(
            f"{path}: [adaptation]: unknown key {bad[0]!r} (expected ms, c0, sensors, asymmetry, "
            f"{', '.join(BANK_DEFAULTS)})"
        )
    for key, name in (("ms", "adapt_ms"), ("c0", "adapt_c0")):
        if key in adapt:
            grid = adapt.pop(key)
            if not isinstance(grid, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in grid
            ):
                raise DesignError(
                    f"{path}: [adaptation] {key} = {grid!r}: expected a list of "
                    "numbers (relative to nominal)"
                )
            kw[name] = tuple(float(v) for v in grid)
    if adapt:
        kw["selection"] = {**DEFAULT_SELECTION, **adapt}
    return kw
