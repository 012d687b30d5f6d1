"""Resident memory of review, replay and export against the recording's length.

    python bench/performance/recording_memory.py [--minutes 1 3] [--corners FL,FR,RL,RR]

For each length, a four-corner recording at 1 kHz is written by the real writer
(:class:`gateway.recording.sink.McapSink`: accelerometer, truth and duty-cycle frames, the
gateway's force frames and estimates, every decoded channel), then each command runs in a
child process and its own resident high-water mark (``bench/common/resident.py``) is printed,
with the in-memory reader (``read_recordings``, the baseline) beside it. The growth per
minute between the two lengths gives the figure for 30 minutes, next to the goal (200 MB).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from gateway.bus.codec import NetworkCodec
from gateway.config import Config
from gateway.observer import ObserverFile
from gateway.recording import records as pipe
from gateway.recording.sink import McapSink

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common.harness import Gateway
from bench.common.resident import run_measured

GOAL_MB = 200.0


def _header(
    directory: Path, corners: tuple[str, ...], codec: NetworkCodec, observer_file: ObserverFile
) -> dict:
    """The writer's header as the daemon gives it (the DBC and the observer attached)."""
    dbc = Path(codec.path).read_bytes()
    header = {
        "directory": str(directory),
        "channel": "bench",
        "prefix": "memory",
        "flush_interval_s": 0.25,
        "rotate_bytes": None,
        "rotate_s": None,
        "corners": list(corners),
        "state_names": list(observer_file.state_names),
        "time_mode": "sample",
        "sample_rate_hz": 1000.0,
        "metadata": {
            "version": "bench",
            "channel": "bench",
            "corners": ",".join(corners),
            "time": "sample",
            "sample_rate_hz": "1000.0",
            "dbc": "damper_bench.dbc",
        },
        "attachments": {},
    }
    import base64

    header["attachments"] = {
        "damper_bench.dbc": ["text/plain", base64.b64encode(dbc).decode()],
        "observer.json": [
            "application/json",
            base64.b64encode(json.dumps(observer_file.to_dict()).encode()).decode(),
        ],
    }
    return header


def _step(
    sink: McapSink,
    gw: Gateway,
    codec: NetworkCodec,
    loop: Any,
    i: int,
    k: int,
    t: float,
    rng: np.random.Generator,
    counters: dict[str, int],
) -> None:
    """Sample ``k`` of corner ``i`` (``loop``): its duty-cycle frame (every 10th), its truth
    frame, its accelerometer frame through the gateway and the step's record."""
    c = loop.corner
    if k % 10 == 0:
        d = loop.duty.encode({"DutyCycle": 0.1 + 0.8 * (k // 1000 % 2)}, k // 10)
        sink.record(pipe.RX, pipe.pack_frame(t, loop.duty.frame_id, 0, d))
        gw.handle(can.Message(arbitration_id=loop.duty.frame_id, data=d, is_extended_id=False), t)
    truth = codec[f"TRUTH_{c}"]
    sink.record(
        pipe.RX,
        pipe.pack_frame(
            t,
            truth.frame_id,
            0,
            truth.encode(
                {
                    "TrueDamperForce": float(rng.normal(0, 200)),
                    "RoadDisplacement": float(rng.normal(0, 0.01)),
                },
                k,
            ),
        ),
    )
    a = loop.accel.encode(
        {"SprungAccel": float(rng.normal(0, 2)), "UnsprungAccel": float(rng.normal(0, 10))},
        counters[c],
    )
    counters[c] = (counters[c] + 1) % 15
    rx = can.Message(arbitration_id=loop.accel.frame_id, data=a, timestamp=t, is_extended_id=False)
    out = gw.handle(rx, t)
    obs = loop.observer
    payload = (
        pipe.STEP_HEAD.pack(
            t,
            rx.arbitration_id,
            0,
            len(a),
            t,
            out.arbitration_id,
            0,
            len(out.data),
            i,
            int(loop.status),
            loop.samples,
            80.0,
            loop.force_n,
        )
        + a
        + bytes(out.data)
        + np.asarray(obs.innovation, float).tobytes()
        + np.asarray(obs.x, float).tobytes()
    )
    sink.record(pipe.STEP, payload)


def write_recording(directory: Path, minutes: float, corners: tuple[str, ...]) -> Path:
    """A recording as the daemon makes it, samples from a random walk of accelerations."""
    codec = NetworkCodec()
    observer_file = ObserverFile.load()
    gw = Gateway(
        Config(corners=corners, stale_after_s=1e9, duty_timeout_s=1e9),
        observer=observer_file,
        codec=codec,
    )
    sink = McapSink(_header(directory, corners, codec, observer_file))
    sink.open()
    rng = np.random.default_rng(1)
    n = int(minutes * 60 * 1000)
    loops = [gw.corners[c] for c in corners]
    counters = dict.fromkeys(corners, 0)
    t0 = time.time()
    for k in range(n):
        t = t0 + k * 1e-3
        for i, loop in enumerate(loops):
            _step(sink, gw, codec, loop, i, k, t, rng, counters)
        if k % 1000 == 999:
            sink.writer.flush()
    sink.close()
    return sink.files[0]


def peak_mb(argv: list[str]) -> tuple[float, float, int]:
    """(resident high-water mark in MB, seconds, exit status) of a child process, its own
    (:func:`bench.common.resident.run_measured`: not this process's image it was forked from)."""
    r = run_measured(argv)
    return r["resident_mb"], r["wall_s"], int(r["returncode"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs=2, default=[1.0, 3.0])
    ap.add_argument("--corners", default="FL,FR,RL,RR")
    ap.add_argument("--keep", metavar="DIR", help="write the recordings here and keep them")
    args = ap.parse_args()
    corners = tuple(args.corners.split(","))
    exe = str(Path(sys.executable).parent / "damper-gateway")
    work = Path(args.keep or tempfile.mkdtemp(prefix="recording-memory-"))
    commands = {
        "review": lambda f: [exe, "review", str(f), "--json"],
        "replay": lambda f: [exe, "replay", str(f), "--json"],
        "export .blf": lambda f: [exe, "export", str(f), "-o", str(f.with_suffix(".blf"))],
        "export .asc": lambda f: [exe, "export", str(f), "-o", str(f.with_suffix(".asc"))],
        "baseline: read_recordings (in memory)": lambda f: [
            sys.executable,
            "-c",
            "import sys; from gateway.recording.reader import "
            "read_recordings; r = read_recordings([sys.argv[1]]); print(len(r.frames))",
            str(f),
        ],
    }
    results: dict[str, list[float]] = {k: [] for k in commands}
    print(f"{len(corners)} corners at 1 kHz; resident high-water mark of each command")
    for minutes in args.minutes:
        d = work / f"{minutes:g}min"
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        path = write_recording(d, minutes, corners)
        size = path.stat().st_size / 2**20
        print(
            f"\n{minutes:g} min: {path.name}, {size:.0f} MiB, written in "
            f"{time.perf_counter() - t0:.0f} s"
        )
        for name, argv in commands.items():
            mb, s, rc = peak_mb(argv(path))
            results[name].append(mb)
            print(f"  {name:40s} {mb:7.1f} MB  {s:6.1f} s  exit {rc}")
    m0, m1 = args.minutes
    print(
        f"\nat 30 minutes (from the growth between {m0:g} and {m1:g} min), goal ≤ {GOAL_MB:.0f} MB:"
    )
    for name, (a, b) in results.items():
        slope = (b - a) / (m1 - m0)
        at30 = b + slope * (30 - m1)
        verdict = (
            ""
            if name.startswith("baseline")
            else ("  meets the goal" if at30 <= GOAL_MB else "  OVER the goal")
        )
        print(f"  {name:40s} {slope:6.2f} MB/min → {at30:7.1f} MB{verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
