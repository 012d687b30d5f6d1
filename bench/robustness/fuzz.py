"""Fuzz the real loop: random frames and valid-CRC frames with random values, recording on.

    python bench/robustness/fuzz.py [--random 1000000] [--valid 100000] [--seed 1]

The gateway daemon runs (``Gateway.run``, its own thread, recording to a temporary
directory) on python-can's virtual bus; another handle sends ``--random`` frames with the
gateway's own IDs, any DLC 0 … 8, random payloads and flags (extended, remote, error), then
``--valid`` accelerometer and duty-cycle frames with a valid E2E CRC, random counters and
random values over the DBC range. Checks: no exception escaped (``errors`` counter), every
observer state finite, and the counters consistent: each standard data frame with a
handled ID counted exactly once (accepted or rejected with its reason); the recording
reads back. Prints the counters and the rate. (``tests/test_fuzz.py`` runs a short one.)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

from gateway.bus.codec import NetworkCodec
from gateway.config import BusConfig, Config
from gateway.recording.writer import open_recorder

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common.harness import Gateway, Threaded, drain

_COUNTED = (
    "accel",
    "duty",
    "wrong_length",
    "bad_crc",
    "bad_counter",
    "repeated",
    "late",
    "unexpected",
    "duty_range",
    "non_finite",
    "errors",
)


def fuzz(random_frames: int, valid_frames: int, *, record_dir: Path, seed: int = 1) -> dict:
    rng = np.random.default_rng(seed)
    config = Config(
        bus=BusConfig("virtual", f"fuzz-{seed}-{time.monotonic_ns()}"),
        corners=("FL", "RL"),
        stale_after_s=0.05,
        record_dir=Path(record_dir),
    )
    codec = NetworkCodec()
    gw = Gateway(config, codec=codec, recorder=open_recorder(config, codec))
    gw.open()
    with Threaded(gw, join_s=30.0):
        src = config.bus.open()
        expected, elapsed = _send_frames(gw, config, codec, src, rng, random_frames, valid_frames)
    src.shutdown()
    counters = gw.counters()
    counted = sum(k[name] for k in counters.values() for name in _COUNTED)
    finite = all(bool(np.all(np.isfinite(loop.observer.x))) for loop in gw.corners.values())
    recorded = 0
    files = sorted(Path(record_dir).rglob("*.mcap"))
    if files:
        from gateway.recording.reader import read_recordings

        recorded = len(read_recordings([str(f) for f in files]).frames)
    return {
        "frames": random_frames + valid_frames,
        "expected_counted": expected,
        "counted": counted,
        "consistent": counted == expected,
        "finite": finite,
        "errors": sum(k["errors"] for k in counters.values()),
        "recorded_frames": recorded,
        "files": len(files),
        "seconds": elapsed,
        "counters": counters,
    }


def _send_frames(
    gw: Gateway,
    config: Config,
    codec: NetworkCodec,
    src: can.BusABC,
    rng: np.random.Generator,
    random_frames: int,
    valid_frames: int,
) -> tuple[int, float]:
    """Send the random frames, then the valid ones, in batches the gateway takes before the
    next; the standard data frames with a handled ID sent, and the seconds it took."""
    handled = sorted(
        {loop.accel.frame_id for loop in gw.corners.values()}
        | {loop.duty.frame_id for loop in gw.corners.values()}
    )
    ids = (
        handled
        + [codec[config.message("truth", c)].frame_id for c in config.corners]
        + [codec[config.message("force", c)].frame_id for c in config.corners]
        + [0x000, 0x7FF]
    )
    expected = 0
    t0 = time.perf_counter()
    batch = 5000
    for start in range(0, random_frames, batch):
        n = min(batch, random_frames - start)
        fid = rng.choice(ids, n)
        dlc = rng.integers(0, 9, n)
        flags = rng.random((n, 3)) < (0.05, 0.02, 0.01)  # extended, remote, error
        payload = rng.integers(0, 256, (n, 8), dtype=np.uint8)
        for i in range(n):
            ext, rtr, err = (bool(v) for v in flags[i])
            msg = can.Message(
                arbitration_id=int(fid[i]),
                is_extended_id=ext,
                is_remote_frame=rtr,
                is_error_frame=err,
                data=None if rtr else bytes(payload[i, : dlc[i]]),
                dlc=int(dlc[i]),
            )
            src.send(msg)
            expected += int(fid[i]) in handled and not (ext or rtr or err)
        drain(gw)
    kinds = [(loop.accel, ("SprungAccel", "UnsprungAccel")) for loop in gw.corners.values()] + [
        (loop.duty, ("DutyCycle",)) for loop in gw.corners.values()
    ]
    for start in range(0, valid_frames, batch):
        n = min(batch, valid_frames - start)
        for _ in range(n):
            c, names = kinds[rng.integers(len(kinds))]
            values = {}
            for name in names:
                s = c.message.get_signal_by_name(name)
                values[name] = float(rng.uniform(s.minimum, s.maximum))
            src.send(
                can.Message(
                    arbitration_id=c.frame_id,
                    is_extended_id=False,
                    data=c.encode(values, int(rng.integers(0, 15))),
                )
            )
            expected += 1
        drain(gw)
    return expected, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=1_000_000)
    ap.add_argument("--valid", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = fuzz(args.random, args.valid, record_dir=Path(tmp), seed=args.seed)
    print(
        f"{r['frames']} frames in {r['seconds']:.1f} s ({r['frames'] / r['seconds']:.0f}/s): "
        f"exceptions {r['errors']}, states finite: {r['finite']}, counters consistent: "
        f"{r['consistent']} ({r['counted']} counted of {r['expected_counted']} handled), "
        f"recording read back: {r['recorded_frames']} frames in {r['files']} file(s)"
    )
    for corner, k in r["counters"].items():
        print(f"  {corner}: " + " ".join(f"{n}={v}" for n, v in k.items() if v))
    ok = r["errors"] == 0 and r["finite"] and r["consistent"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
