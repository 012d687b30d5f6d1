"""The emulator and the gateway together in one process, on python-can's virtual bus.

The gateway runs in a thread with its own bus handle, the emulator in the caller's thread
with another, and a third handle captures every frame, as a bus logger would. Used by
``damper-gateway demo``, the bus tests and the loop benchmark.

A vehicle scenario runs every configured corner (``Config.corners``; without a config, the
vehicle's corners) through :class:`gateway.sim.emulator.VehicleEmulator`, one observer per
corner in the gateway; a one-corner scenario runs the first configured corner, as before.
"""

from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass, field, replace
from typing import Any

import can
import numpy as np

from gateway.bus.codec import NetworkCodec, Status
from gateway.bus.truth import corner_truth
from gateway.config import Config
from gateway.errors import ConfigError
from gateway.observer import ObserverFile
from gateway.recording.writer import open_recorder
from gateway.runtime import Gateway
from gateway.sim.emulator import Emulator, VehicleEmulator
from gateway.sim.scenario import Scenario

_channels = itertools.count()
#: the STALE and DEGRADED timeouts of a lockstep run's default configuration
LOCKSTEP_TIMEOUT_S = 1.0


@dataclass
class CornerRun:
    """One corner's frames of a run, decoded."""

    force_n: np.ndarray  #: DamperForce of each FORCE frame answering a sample
    status: np.ndarray  #: its Status
    true_force_n: np.ndarray  #: TrueDamperForce of each TRUTH frame
    road_m: np.ndarray  #: RoadDisplacement of each TRUTH frame


@dataclass
class LockstepRun:
    """What crossed the bus during one run, decoded (``force_n`` … : the first corner's)."""

    frames: list[can.Message]
    force_n: np.ndarray  #: DamperForce of each FORCE frame answering a sample
    status: np.ndarray  #: its Status
    true_force_n: np.ndarray  #: TrueDamperForce of each TRUTH frame
    gateway: Gateway
    emulator: Emulator  #: the first corner's
    corners: dict[str, CornerRun] = field(default_factory=dict)  #: every corner's frames
    vehicle: VehicleEmulator | None = None  #: all corners' emulators (vehicle scenarios)

    def frames_by_id(self) -> dict[int, int]:
        out: dict[int, int] = {}
        for m in self.frames:
            out[m.arbitration_id] = out.get(m.arbitration_id, 0) + 1
        return out


def run_lockstep(
    scenario: Scenario,
    config: Config | None = None,
    observer: ObserverFile | None = None,
    samples: int | None = None,
    recorder: Any = None,
) -> LockstepRun:
    """Run ``scenario`` through emulator → bus → gateway → bus in lockstep.

    In lockstep the emulator is the clock, so the default configuration here allows 1 s
    before STALE and before DEGRADED (a busy machine must not make the run
    nondeterministic: both follow the wall clock). ``recorder`` is handed to the gateway
    (see :class:`gateway.runtime.Gateway`).
    """
    default = Config(stale_after_s=LOCKSTEP_TIMEOUT_S, duty_timeout_s=LOCKSTEP_TIMEOUT_S)
    if scenario.vehicle is not None:
        corners = config.corners if config is not None else scenario.corners
        missing = [c for c in corners if c not in scenario.corners]
        if missing:
            raise ConfigError(
                f"{scenario.name}: corner {missing[0]} is configured but not one "
                f"of the vehicle's ({', '.join(scenario.corners)})"
            )
        config = replace(config or default, corners=tuple(corners))
    # the emulator is the clock: the recording is in sample time, the run's own
    config = replace(config or default, record_time="sample")
    if config.bus.interface == "virtual":  # a channel of its own: runs never mix
        config = replace(
            config, bus=replace(config.bus, channel=f"{config.bus.channel}-{next(_channels)}")
        )
    codec = NetworkCodec(config.dbc)
    # lockstep: arrival times follow the loop, not the sender's period, and may look paced
    # (four corners at ≈ 1 ms a sample): the counter alone decides (rule 2 of
    # gateway.bus.sequence would read a slow iteration as a 15-frame loss)
    if recorder is None:  # config.record_dir set: the MCAP recorder, else none
        recorder = open_recorder(config, codec, observer or ObserverFile.load(config.observer))
    gateway = Gateway(
        config, observer=observer, codec=codec, recorder=recorder, arrival_check=False
    )
    corners = config.corners if scenario.vehicle is not None else config.corners[:1]
    force_ids = [codec[config.message("force", c)].frame_id for c in corners]
    capture = config.bus.open(receive_own_messages=False)
    gateway.open()
    thread = threading.Thread(target=gateway.run, name="gateway", daemon=True)
    thread.start()
    emu_bus = config.bus.open(can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in force_ids])
    vehicle = None
    try:
        if scenario.vehicle is None:
            emulator = Emulator(scenario, config, emu_bus, corner=corners[0], codec=codec)
            emulator.run(samples)
        else:
            vehicle = VehicleEmulator(scenario, config, emu_bus, corners=corners, codec=codec)
            emulator = vehicle.corners[corners[0]]
            vehicle.run(samples)
    finally:
        gateway.stop()
        thread.join(timeout=5.0)
        emu_bus.shutdown()
    frames = []
    while (m := capture.recv(timeout=0.0)) is not None:
        frames.append(m)
    capture.shutdown()
    runs = {c: _corner_run(frames, codec, config, c) for c in corners}
    first = runs[corners[0]]
    return LockstepRun(
        frames, first.force_n, first.status, first.true_force_n, gateway, emulator, runs, vehicle
    )


def _corner_run(
    frames: list[can.Message], codec: NetworkCodec, config: Config, corner: str
) -> CornerRun:
    force = codec[config.message("force", corner)]
    truth = codec[config.message("truth", corner)]
    forces = [
        f
        for f in (force.decode(m.data) for m in frames if m.arbitration_id == force.frame_id)
        if f["Status"] != Status.STALE
    ]
    truths = [
        t
        for m in frames
        if m.arbitration_id == truth.frame_id
        and (t := corner_truth(truth, truth.decode(m.data), corner)) is not None
    ]
    return CornerRun(
        np.array([f["DamperForce"] for f in forces]),
        np.array([f["Status"] for f in forces], dtype=int),
        np.array([t["TrueDamperForce"] for t in truths]),
        np.array([t["RoadDisplacement"] for t in truths]),
    )
