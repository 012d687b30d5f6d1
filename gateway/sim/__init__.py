"""Simulation: ISO 8608 scenarios, the quarter-car plant and its sensors, fault injection,
the plant emulator and the in-process lockstep of emulator and gateway.

Modules: ``roads`` (road profiles), ``duty`` (duty-cycle schedules), ``effects`` (what the
real sensors and damper add), ``table2`` (the Table 2 box of plants), ``scenario`` (the
:class:`Scenario` type, one corner or a vehicle's four), ``scenario_file`` (the TOML format,
its validation, the shipped scenarios), ``plant`` (the nonlinear plant, RK4, the sensors),
``faults``, ``emulator``, ``loopback``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gateway._lazy import lazy_exports

if TYPE_CHECKING:
    from gateway.sim.duty import DutySchedule
    from gateway.sim.effects import DamperModel, SensorEffects
    from gateway.sim.emulator import Emulator, VehicleEmulator
    from gateway.sim.faults import (
        Fault,
        FaultInjector,
        FaultPlan,
        faults_from_mapping,
        frame_stream,
        parse_fault_flag,
    )
    from gateway.sim.loopback import run_lockstep
    from gateway.sim.plant import Plant, Simulation, simulate
    from gateway.sim.roads import (
        ISO8608_GD0,
        ISO8608_N0,
        FlatRoad,
        Iso8608Road,
        Road,
        SineRoad,
        SpeedProfile,
        TrackRoad,
        VehicleRoad,
    )
    from gateway.sim.scenario import VEHICLE_CORNERS, Scenario, VehicleModel
    from gateway.sim.scenario_file import load_scenario, scenario_from_mapping, shipped_scenarios
    from gateway.sim.table2 import TABLE2_ORDER, table2_box, table2_draw, table2_vertex

#: imported when first asked for: a scenario needs neither the plant (scipy.signal) nor the
#: emulator and its bus (python-can)
_WHERE = {
    "DutySchedule": "duty",
    "DamperModel": "effects",
    "SensorEffects": "effects",
    "Emulator": "emulator",
    "VehicleEmulator": "emulator",
    "Fault": "faults",
    "FaultInjector": "faults",
    "FaultPlan": "faults",
    "faults_from_mapping": "faults",
    "frame_stream": "faults",
    "parse_fault_flag": "faults",
    "run_lockstep": "loopback",
    "Plant": "plant",
    "Simulation": "plant",
    "simulate": "plant",
    "ISO8608_GD0": "roads",
    "ISO8608_N0": "roads",
    "FlatRoad": "roads",
    "Iso8608Road": "roads",
    "Road": "roads",
    "SineRoad": "roads",
    "SpeedProfile": "roads",
    "TrackRoad": "roads",
    "VehicleRoad": "roads",
    "VEHICLE_CORNERS": "scenario",
    "Scenario": "scenario",
    "VehicleModel": "scenario",
    "load_scenario": "scenario_file",
    "scenario_from_mapping": "scenario_file",
    "shipped_scenarios": "scenario_file",
    "TABLE2_ORDER": "table2",
    "table2_box": "table2",
    "table2_draw": "table2",
    "table2_vertex": "table2",
}


__getattr__ = lazy_exports(__name__, _WHERE)


__all__ = [
    "ISO8608_GD0",
    "ISO8608_N0",
    "TABLE2_ORDER",
    "VEHICLE_CORNERS",
    "DamperModel",
    "DutySchedule",
    "Emulator",
    "Fault",
    "FaultInjector",
    "FaultPlan",
    "FlatRoad",
    "Iso8608Road",
    "Plant",
    "Road",
    "Scenario",
    "SensorEffects",
    "Simulation",
    "SineRoad",
    "SpeedProfile",
    "TrackRoad",
    "VehicleEmulator",
    "VehicleModel",
    "VehicleRoad",
    "faults_from_mapping",
    "frame_stream",
    "load_scenario",
    "parse_fault_flag",
    "run_lockstep",
    "scenario_from_mapping",
    "shipped_scenarios",
    "simulate",
    "table2_box",
    "table2_draw",
    "table2_vertex",
]
