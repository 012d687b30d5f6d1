"""A scenario: everything that defines one simulated run of the plant, or of a vehicle's
four corners on one road (a scenario per corner)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gateway.errors import ConfigError
from gateway.model import Parameters
from gateway.sim.duty import DutySchedule
from gateway.sim.effects import DamperModel, SensorEffects
from gateway.sim.roads import Iso8608Road, Road, SineRoad, SpeedProfile, TrackRoad, VehicleRoad

VEHICLE_CORNERS = ("FL", "FR", "RL", "RR")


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
        changes: dict[str, Any] = {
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


def road_grid(
    speed: SpeedProfile, duration_s: float, wheelbase_m: float, step_s: float
) -> tuple[float, float]:
    """The vehicle road's spatial step (the distance of one RK4 stage at the top speed: at a
    constant speed the stage times fall on the grid) and its length (run + wheelbase)."""
    ds = max(speed.speeds_mps) * step_s
    length = float(speed.distance(np.array([duration_s]))[0]) + wheelbase_m + 2 * ds
    return ds, length


def _with_length(v: VehicleModel, duration_s: float) -> VehicleModel:
    ds, length = road_grid(
        v.speed, duration_s, v.wheelbase_m, v.road.ds_m / max(v.speed.speeds_mps)
    )
    return dataclasses.replace(v, road=dataclasses.replace(v.road, ds_m=ds, length_m=length))
