"""damper-gateway: real-time damper-force estimation for a semi-active suspension over CAN.

The runtime package: the quarter-car model (:mod:`gateway.model`), the discrete-time
observer (:mod:`gateway.observer`), plant simulation and scenarios, and the CLI. The
offline observer synthesis lives in the separate :mod:`design` package.

The Python API (docs/api.md) is here, each name imported when first asked for, so that
``import gateway`` imports none of numpy, scipy or python-can::

    from gateway import Observer, ObserverFile, read_samples, estimate

    observer_file = ObserverFile.load()           # the shipped default observer
    force, states = Observer(observer_file).run(accel, duty_cycle)
    table = estimate(read_samples("run.csv"), observer_file).to_dataframe()
"""

from __future__ import annotations

from gateway._lazy import lazy_exports
from gateway._version import __version__

#: typing.TYPE_CHECKING without importing typing (mypy reads any name TYPE_CHECKING so)
TYPE_CHECKING = False
if TYPE_CHECKING:
    from gateway.config import Config, load_config
    from gateway.errors import (
        ConfigError,
        DamperGatewayError,
        DataError,
        ObserverFileError,
        ParameterError,
        RecordingError,
    )
    from gateway.model import Parameters, QuarterCar
    from gateway.observer.estimator import Observer
    from gateway.observer.file import ObserverFile
    from gateway.offline.csvread import Samples, read_samples
    from gateway.offline.estimate import Estimate, estimate
    from gateway.recording.reader import Recording, read_recordings
    from gateway.sim.plant import Simulation, simulate
    from gateway.sim.scenario import Scenario
    from gateway.sim.scenario_file import load_scenario, shipped_scenarios
    from gateway.util.metrics import nrmse

#: where each name of the API lives (imported on first use, as gateway.observer's)
_WHERE = {
    "Config": "config",
    "load_config": "config",
    "ConfigError": "errors",
    "DamperGatewayError": "errors",
    "DataError": "errors",
    "ObserverFileError": "errors",
    "ParameterError": "errors",
    "RecordingError": "errors",
    "Parameters": "model",
    "QuarterCar": "model",
    "Observer": "observer.estimator",
    "ObserverFile": "observer.file",
    "Samples": "offline.csvread",
    "read_samples": "offline.csvread",
    "Estimate": "offline.estimate",
    "estimate": "offline.estimate",
    "Recording": "recording.reader",
    "read_recordings": "recording.reader",
    "Simulation": "sim.plant",
    "simulate": "sim.plant",
    "Scenario": "sim.scenario",
    "load_scenario": "sim.scenario_file",
    "shipped_scenarios": "sim.scenario_file",
    "nrmse": "util.metrics",
}


__getattr__ = lazy_exports(__name__, _WHERE)


def __dir__() -> list[str]:
    return sorted({*globals(), *_WHERE})


__all__ = [
    "Config",
    "ConfigError",
    "DamperGatewayError",
    "DataError",
    "Estimate",
    "Observer",
    "ObserverFile",
    "ObserverFileError",
    "ParameterError",
    "Parameters",
    "QuarterCar",
    "Recording",
    "RecordingError",
    "Samples",
    "Scenario",
    "Simulation",
    "__version__",
    "estimate",
    "load_config",
    "load_scenario",
    "nrmse",
    "read_recordings",
    "read_samples",
    "shipped_scenarios",
    "simulate",
]
