"""Recording cost: the recorder's sustained rate, and the loop with and without it.

    python bench/recorder.py [--frames N]

1. Sustained rate: N accelerometer frames pushed as fast as possible into an MCAP recorder
   (with their decoded channels), timed until the writer process has written them all.
2. The gateway loop on the virtual bus (receive → decode → step → encode → send, as in
   bench/loop.py), per frame, alternating blocks without and with a recorder attached, in
   one process: the ratio is what recording adds to the loop.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time

import numpy as np

from gateway.codec import NetworkCodec
from gateway.config import BusConfig, Config
from gateway.daemon import Gateway
from gateway.recording.recorder import NullRecorder, Step
from gateway.recording.writer import McapRecorder

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from loop import frames


def loop_times(
    gw: Gateway, src, msgs, recorder: McapRecorder | None, rate_hz: float | None = None
) -> list[int]:
    """Per accelerometer frame: receive → … → send (+ recording); paced at ``rate_hz``
    on an absolute monotonic schedule, or flat out when None."""
    out_ns = []
    accel_id = gw.corners["RL"].accel.frame_id
    loop = gw.corners["RL"]
    start = time.monotonic()
    k = 0
    for msg in msgs:
        if rate_hz is not None and msg.arbitration_id == accel_id:
            k += 1
            delay = start + k / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        src.send(msg)
        t0 = time.perf_counter_ns()
        m = gw.bus.recv()
        out = gw.handle(m, time.monotonic())
        if out is not None:
            gw._send(loop, out)
            if recorder is not None:
                obs = loop.observer
                recorder.step(
                    Step(
                        m,
                        out,
                        loop.corner,
                        loop.force_n,
                        int(loop.status),
                        loop.samples,
                        (time.perf_counter_ns() - t0) / 1e3,
                        obs.innovation,
                        obs.x,
                    )
                )
        elif recorder is not None:
            recorder.frame(m, "rx")
        if recorder is not None:
            recorder.flush()
        if m.arbitration_id == accel_id:
            out_ns.append(time.perf_counter_ns() - t0)
        src.recv(timeout=0.0)
    return out_ns


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    args = ap.parse_args()
    codec = NetworkCodec()
    msgs = frames(args.frames, codec)
    tmp = tempfile.mkdtemp(prefix="bench-recorder-")

    rec = McapRecorder(tmp, channel="bench", prefix="sustained")
    accel = [m for m in msgs if m.arbitration_id == codec["ACCEL_RL"].frame_id]
    for m in accel:
        m.timestamp = time.time()
    t0 = time.perf_counter()
    for m in accel:
        rec.frame(m, "rx")
        rec.flush()
    rec.stop()
    dt = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in rec.files)
    print(
        f"recorder: {len(accel)} frames (+ decoded) in {dt:.2f} s = "
        f"{len(accel) / dt:,.0f} frames/s "
        f"sustained, {size / len(accel):.0f} bytes/frame on disk, dropped {rec.dropped}"
    )

    config = Config(bus=BusConfig("virtual", "bench-recorder"), stale_after_s=10.0)
    gw = Gateway(config, codec=codec)
    gw.open()
    src = config.bus.open()
    loop_times(gw, src, msgs[:2000], None)  # warm-up
    rec = McapRecorder(
        tmp, channel="bench", prefix="loop", state_names=gw.corners["RL"].observer.file.state_names
    )
    for label, rate, n in (
        ("paced at 1 kHz, as on the bench", 1000.0, min(len(msgs), 11000)),
        ("flat out (the writer saturated)", None, len(msgs)),
    ):
        without, with_rec = [], []
        block = 1100
        for i in range(0, n, block):  # alternate: same conditions
            without += loop_times(gw, src, msgs[i : i + block], None, rate)
            with_rec += loop_times(gw, src, msgs[i : i + block], rec, rate)
        a, b = np.asarray(without) / 1e3, np.asarray(with_rec) / 1e3
        print(f"loop, {label}: {len(a)} + {len(b)} accelerometer frames")
        for name, x in (("without recording", a), ("with recording", b)):
            print(f"  {name:30s} median {np.median(x):6.1f} µs, p99 {np.percentile(x, 99):6.1f} µs")
        print(
            f"  ratio with/without: median {np.median(b) / np.median(a):.3f}, "
            f"p99 {np.percentile(b, 99) / np.percentile(a, 99):.3f}  (target < 1.10)"
        )
    rec.stop()
    print(f"recorder took {rec.sent} records, dropped {rec.dropped}")
    gw.recorder = NullRecorder()
    gw.close()
    src.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
