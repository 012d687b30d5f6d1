"""Shared fixtures: simulated runs and the default design are cached per session (per worker
under pytest-xdist: the plant and the LMI solver are the slow parts)."""

from __future__ import annotations

import functools
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from gateway.observer import ObserverFile
from gateway.sim import DutySchedule, Iso8608Road, Scenario, SineRoad
from gateway.sim.plant import Simulation, simulate

T = TypeVar("T")


def wait_for(condition: Callable[[], T], what: str, timeout_s: float = 30.0) -> T:
    """Wait until ``condition()`` is true (polled every 5 ms; a loaded machine lags, so the
    deadline is generous, not a timing) and return its value; fail saying ``what`` was not."""
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        assert time.monotonic() < deadline, f"not within {timeout_s:g} s: {what}"
        time.sleep(0.005)
    return value


def mcap_bytes(directory) -> int:
    """The bytes of the recordings in ``directory`` on disk: they grow as the writer flushes."""
    return sum(p.stat().st_size for p in Path(directory).glob("*.mcap"))


@functools.cache
def short_run(kind: str = "iso", duration_s: float = 3.0) -> Simulation:
    road = Iso8608Road("C", 20.0, 0.2, seed=11) if kind == "iso" else SineRoad()
    duty = DutySchedule("switching", seed=11) if kind == "iso" else DutySchedule("constant", 0.1)
    return simulate(Scenario(name=kind, duration_s=duration_s, seed=11, road=road, duty=duty))


@functools.cache
def default_design():
    """``design(DesignSpec())``, solved once: the tests read it, none changes it."""
    from design.spec import DesignSpec
    from design.synthesize import design

    return design(DesignSpec())


def missing_system_package(what: str) -> str:
    """A skip reason for a test that needs a Debian package that is not installed."""
    if os.environ.get("SKIP_SYSTEM_DEPS"):
        return f"{what} (SKIP_SYSTEM_DEPS is set: `make test` installed no Debian packages)"
    return f"{what} (`make test` installs it as root on Debian unless SKIP_SYSTEM_DEPS=1)"


@pytest.fixture(autouse=True)
def _sigterm_kept():
    """``main`` called in-process makes SIGTERM raise SystemExit (as the command unwinds): the
    test process gets its own handler back, so a SIGTERM still ends the run, not one test."""
    handler = signal.getsignal(signal.SIGTERM)
    yield
    if handler is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)


@pytest.fixture(scope="session")
def default_observer() -> ObserverFile:
    return ObserverFile.load()


@pytest.fixture(scope="session")
def published_observer() -> ObserverFile:
    from design.paper import published_observer

    return published_observer()


def _shared_fixtures(item: pytest.Item) -> list[str]:
    """The fixtures of the item's own module that live longer than one test."""
    module = getattr(item, "module", None)
    info = getattr(item, "_fixtureinfo", None)
    if module is None or info is None:
        return []
    return sorted(
        name
        for name, defs in info.name2fixturedefs.items()
        if any(
            d.scope != "function" and getattr(d.func, "__module__", None) == module.__name__
            for d in defs
        )
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under ``--dist loadgroup`` the tests that share a module's own longer-lived fixture (a
    solved bank, a recording, the vcan bench's run) run on one worker: it is built once, not
    once a worker. Fixtures used together are one group; a module's others may go elsewhere."""
    parent: dict[str, str] = {}

    def root(key: str) -> str:
        while parent.setdefault(key, key) != key:
            key = parent[key]
        return key

    used = [
        (item, [f"{item.module.__name__}:{n}" for n in _shared_fixtures(item)]) for item in items
    ]
    for _, keys in used:
        for key in keys[1:]:
            parent[root(key)] = root(keys[0])
    for item, keys in used:
        if keys:
            item.add_marker(pytest.mark.xdist_group(root(keys[0])))
