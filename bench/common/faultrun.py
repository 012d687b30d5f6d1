"""The fault benchmarks' runner (``bench/robustness/faults.py``, ``fault_matrix.py``): the
frames of a simulated run (``gateway.sim.faults.frame_stream``: 1 kHz, received 50 µs after
their sample instant), faulted, through a fresh gateway's ``Gateway.handle`` with their
receive timestamps; and the force NRMSE of what it answered."""

from __future__ import annotations

import math
from collections.abc import Callable

import can
import numpy as np

from bench.common.harness import Corner, Gateway, Run, feed
from gateway.bus.codec import NetworkCodec
from gateway.config import Config
from gateway.observer import ObserverFile
from gateway.sim.faults import Fault, FaultInjector, FaultPlan, frame_stream
from gateway.sim.plant import Simulation

CORNER = "RL"

Stream = list[tuple[float, can.Message, int]]


def run(
    sim: Simulation,
    faults: tuple[Fault, ...] = (),
    *,
    seed: int = 1,
    observer: ObserverFile | None = None,
    config: Config | None = None,
    codec: NetworkCodec | None = None,
    change: Callable[[Stream, Corner], Stream] | None = None,
    tick: bool = False,
) -> Run:
    """Feed the run's frames through a fresh gateway (corner RL): ``faults`` injected
    (``gateway.sim.faults``, seeded), then ``change`` applied to the stream; ``tick``: the
    corner's STALE timer between frames."""
    config = config or Config(corners=(CORNER,))
    gw = Gateway(config, observer=observer, codec=codec or NetworkCodec())
    loop = gw.corners[CORNER]
    injector = FaultInjector(FaultPlan(faults, seed), CORNER) if faults else None
    stream = frame_stream(sim, loop.accel, loop.duty, None, injector)
    if change is not None:
        stream = change(stream, loop)
    return feed(gw, CORNER, stream, tick=tick)


def nrmse(r: Run, sim: Simulation, lo: float, hi: float = math.inf) -> float:
    """Force NRMSE of the answered samples received in [lo, hi)."""
    span = float(sim.force_n.max() - sim.force_n.min())
    m = (r.t >= lo) & (r.t < hi) & (r.k >= 0)
    if not m.any():
        return math.nan
    e = r.force[m] - sim.force_n[r.k[m]]
    return float(np.sqrt(np.mean(e * e)) / span)
