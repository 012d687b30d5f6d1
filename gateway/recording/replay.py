"""Replay: the observer re-run offline over a recording, and frames back onto a bus."""

from __future__ import annotations

import time
from dataclasses import dataclass

import can

from gateway.codec import NetworkCodec, Status
from gateway.config import Config
from gateway.daemon import Gateway
from gateway.observer import ObserverFile
from gateway.recording.reader import Recording


@dataclass
class ReplayResult:
    compared: int
    identical: int
    max_abs_diff_n: float
    worst_index: int
    worst_time_s: float
    status_differs: int = 0     #: frames whose Status differs (it depends on the run's clock)

    @property
    def all_identical(self) -> bool:
        return self.compared > 0 and self.identical == self.compared


def rerun(rec: Recording, observer: ObserverFile, codec: NetworkCodec,
          corners: tuple[str, ...]) -> ReplayResult:
    """Feed the recorded received frames through a fresh gateway (no bus) and compare its
    force frames with the recorded ones, frame by frame: force, deflection, deflection
    velocity and counter must be equal to the last bit of the frame. The Status is counted
    apart: it follows the wall clock of the original run (timeouts), not the samples."""
    gw = Gateway(Config(corners=corners, stale_after_s=1e9, pwm_timeout_s=1e9),
                 observer=observer, codec=codec)
    force_ids = {loop.force.frame_id: loop.force for loop in gw.corners.values()}
    recorded = [f for f in rec.frames if f.direction == "tx" and f.id in force_ids
                and force_ids[f.id].decode(f.data)["Status"] != Status.STALE]
    t_start = rec.frames[0].t if rec.frames else 0.0
    produced = []
    for f in rec.frames:
        if f.direction != "rx":
            continue
        out = gw.handle(can.Message(arbitration_id=f.id, data=f.data, is_extended_id=f.is_extended,
                                    timestamp=f.t), f.t)
        if out is not None:
            produced.append(out)
    n = min(len(recorded), len(produced))
    identical, worst, worst_i, status_differs = 0, 0.0, -1, 0
    for i in range(n):
        a, b = recorded[i], produced[i]
        codec_f = force_ids[a.id]
        va, vb = codec_f.decode(a.data), codec_f.decode(b.data)
        # the estimate is compared; the status depends on the wall clock of the run
        status_differs += va.pop("Status") != vb.pop("Status")
        va.pop("CRC"), vb.pop("CRC")
        if va == vb:
            identical += 1
            continue
        d = abs(va["DamperForce"] - vb["DamperForce"])
        if d >= worst:
            worst, worst_i = d, i
    return ReplayResult(max(len(recorded), len(produced)), identical, worst, worst_i,
                        recorded[worst_i].t - t_start if worst_i >= 0 else 0.0, status_differs)


def to_bus(rec: Recording, bus: can.BusABC, *, speed: float = 1.0) -> int:
    """Send the recorded received frames with their original timing, like ``canplayer``:
    an absolute schedule on the monotonic clock, never ``sleep(Δt)``."""
    frames = [f for f in rec.frames if f.direction == "rx"]
    if not frames:
        return 0
    t0, first = time.monotonic(), frames[0].t
    for f in frames:
        delay = t0 + (f.t - first) / speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        bus.send(can.Message(arbitration_id=f.id, data=f.data, is_extended_id=f.is_extended))
    return len(frames)
