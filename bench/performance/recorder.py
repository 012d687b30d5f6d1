"""Recording cost: the recorder's sustained rate, and the loop with and without it.

    python bench/performance/recorder.py [--frames N]

1. Sustained rate: N accelerometer frames pushed as fast as possible into an MCAP recorder
   (with their decoded channels), timed until the writer process has written them all;
   and the writer's CPU time per frame (its rusage, less that of a writer started and
   finished with no frame: start-up and summary apart), the figure the machine's load
   moves least.
2. The gateway loop on the virtual bus (receive → decode → step → encode → send, as in
   bench/performance/loop.py; ``bench.common.harness.loop_times``), per frame, alternating
   blocks without and with a recorder attached, in one process: the ratio is what recording
   adds to the loop.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

from gateway.bus.codec import NetworkCodec
from gateway.recording.writer import McapRecorder
from gateway.runtime.recorder import NullRecorder

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common.harness import alternate, frames, loop_times, on_bus, report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    args = ap.parse_args()
    codec = NetworkCodec()
    msgs = frames(args.frames, codec)
    tmp = tempfile.mkdtemp(prefix="bench-recorder-")

    cpu0 = _children_cpu()
    McapRecorder(tmp, channel="bench", prefix="empty").stop()
    overhead = _children_cpu() - cpu0  # a writer's start-up and finish
    rec = McapRecorder(tmp, channel="bench", prefix="sustained")
    accel = [m for m in msgs if m.arbitration_id == codec["ACCEL_RL"].frame_id]
    for m in accel:
        m.timestamp = time.time()
    t0 = time.perf_counter()
    for m in accel:
        rec.frame(m, "rx")
        rec.flush()
    cpu0 = _children_cpu()
    rec.stop()
    dt = time.perf_counter() - t0
    writer = _children_cpu() - cpu0 - overhead
    size = sum(p.stat().st_size for p in rec.files)
    print(
        f"recorder: {len(accel)} frames (+ decoded) in {dt:.2f} s = "
        f"{len(accel) / dt:,.0f} frames/s "
        f"sustained, {size / len(accel):.0f} bytes/frame on disk, dropped {rec.dropped}; "
        f"the writer's CPU {writer / len(accel) * 1e6:.1f} µs a frame (start-up and finish "
        f"apart: {overhead:.2f} s)"
    )

    with on_bus("bench-recorder", codec) as (gw, src):
        loop_times(gw, src, msgs[:2000], None)  # warm-up
        state_names = gw.corners["RL"].observer.file.state_names
        rec = McapRecorder(tmp, channel="bench", prefix="loop", state_names=state_names)
        for label, rate, n in (
            ("paced at 1 kHz, as on the bench", 1000.0, min(len(msgs), 11000)),
            ("flat out (the writer saturated)", None, len(msgs)),
        ):
            a, b = alternate(gw, src, msgs[:n], rec, rate)
            print(f"loop, {label}: {len(a)} + {len(b)} accelerometer frames")
            report(("without recording", "with recording"), a, b, "target < 1.10")
        rec.stop()
        print(f"recorder took {rec.sent} records, dropped {rec.dropped}")
        gw.recorder = NullRecorder()
    return 0


def _children_cpu() -> float:
    """CPU time of the exited child processes (the writers), in s."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


if __name__ == "__main__":
    sys.exit(main())
