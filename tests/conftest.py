"""Shared fixtures: simulated runs are cached per session (the plant is the slow part)."""

from __future__ import annotations

import functools

import pytest

from gateway.observer import ObserverFile
from gateway.sim import DutySchedule, Iso8608Road, Scenario, SineRoad
from gateway.sim.plant import Simulation, simulate


@functools.cache
def short_run(kind: str = "iso", duration_s: float = 3.0) -> Simulation:
    road = Iso8608Road("C", 20.0, 0.2, seed=11) if kind == "iso" else SineRoad()
    duty = DutySchedule("switching", seed=11) if kind == "iso" else DutySchedule("constant", 0.1)
    return simulate(Scenario(name=kind, duration_s=duration_s, seed=11, road=road, duty=duty))


@pytest.fixture(scope="session")
def default_observer() -> ObserverFile:
    return ObserverFile.load()


@pytest.fixture(scope="session")
def published_observer() -> ObserverFile:
    from design.paper import published_observer

    return published_observer()
