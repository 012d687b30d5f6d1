"""The emulator and the gateway together in one process, on python-can's virtual bus.

The gateway runs in a thread with its own bus handle, the emulator in the caller's thread
with another, and a third handle captures every frame, as a bus logger would. Used by
``damper-gateway demo``, the bus tests and the loop benchmark.
"""

from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass, replace
from typing import Any

import can
import numpy as np

from gateway.codec import NetworkCodec, Status
from gateway.config import Config
from gateway.daemon import Gateway
from gateway.emulator import Emulator
from gateway.observer import ObserverFile
from gateway.scenarios import Scenario

_channels = itertools.count()


@dataclass
class LockstepRun:
    """What crossed the bus during one run, decoded."""

    frames: list[can.Message]
    force_n: np.ndarray            #: DamperForce of each FORCE frame answering a sample
    status: np.ndarray             #: its Status
    true_force_n: np.ndarray       #: TrueDamperForce of each TRUTH frame
    gateway: Gateway
    emulator: Emulator

    def frames_by_id(self) -> dict[int, int]:
        out: dict[int, int] = {}
        for m in self.frames:
            out[m.arbitration_id] = out.get(m.arbitration_id, 0) + 1
        return out


def run_lockstep(scenario: Scenario, config: Config | None = None,
                 observer: ObserverFile | None = None, samples: int | None = None,
                 recorder: Any = None) -> LockstepRun:
    """Run ``scenario`` through emulator → bus → gateway → bus in lockstep.

    In lockstep the emulator is the clock, so the default configuration here allows 1 s
    before STALE (a busy machine must not make the run nondeterministic). ``recorder`` is
    handed to the gateway (see :class:`gateway.daemon.Gateway`).
    """
    # the emulator is the clock: the recording is in sample time, the run's own
    config = replace(config or Config(stale_after_s=1.0), record_time="sample")
    if config.bus.interface == "virtual":      # a channel of its own: runs never mix
        config = replace(config, bus=replace(config.bus,
                                             channel=f"{config.bus.channel}-{next(_channels)}"))
    codec = NetworkCodec(config.dbc)
    gateway = Gateway(config, observer=observer, codec=codec, recorder=recorder)
    corner = config.corners[0]
    force = codec[config.message("force", corner)]
    truth = codec[config.message("truth", corner)]
    capture = config.bus.open(receive_own_messages=False)
    gateway.open()
    thread = threading.Thread(target=gateway.run, name="gateway", daemon=True)
    thread.start()
    emu_bus = config.bus.open(can_filters=[{"can_id": force.frame_id, "can_mask": 0x7FF}])
    try:
        emulator = Emulator(scenario, config, emu_bus, corner=corner, codec=codec)
        emulator.run(samples)
    finally:
        gateway.stop()
        thread.join(timeout=5.0)
        emu_bus.shutdown()
    frames = []
    while (m := capture.recv(timeout=0.0)) is not None:
        frames.append(m)
    capture.shutdown()
    forces = [f for f in (force.decode(m.data) for m in frames
                          if m.arbitration_id == force.frame_id) if f["Status"] != Status.STALE]
    truths = [truth.decode(m.data)["TrueDamperForce"] for m in frames
              if m.arbitration_id == truth.frame_id]
    return LockstepRun(frames, np.array([f["DamperForce"] for f in forces]),
                       np.array([f["Status"] for f in forces], dtype=int), np.array(truths),
                       gateway, emulator)
