"""Recording retention at the daemon's rate: does the directory stay under ``keep_mb``?

    python bench/robustness/retention.py [--seconds S] [--keep-mb MB] [--rotate-mb MB ...]

Four corners at 1 kHz, paced in real time (the accelerometer frame, the force frame and the
estimate of every sample, noisy as a sensor's: compressed as a real run's), handed to the
real writer process every 10 ms as the loop does, for each rotation setting (``0``: size
rotation off; one larger than the cap included: the cap must hold at any setting). Every
10 ms the recordings' bytes in the directory are summed; prints, per setting, the peak
against the cap, the files written and deleted, and the error lines (none expected).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

from gateway.recording.retention import recordings
from gateway.recording.writer import McapRecorder
from gateway.runtime.recorder import Step

CORNERS = ("FL", "FR", "RL", "RR")


def run(seconds: float, keep_mb: float, rotate_mb: float, out: Path) -> dict:
    out.mkdir(parents=True)
    log = out / "writer.log"
    err = os.dup(2)
    with open(log, "w") as fh:
        os.dup2(fh.fileno(), 2)  # the writer process inherits standard error
        try:
            rec = McapRecorder(
                out / "rec",
                channel="bench",
                corners=CORNERS,
                state_names=tuple(f"x{i}" for i in range(6)),
                rotate_bytes=int(rotate_mb * 2**20) or None,
                keep_bytes=int(keep_mb * 2**20),
            )
        finally:
            os.dup2(err, 2)
            os.close(err)
    rng = np.random.default_rng(1)
    ids = {c: (0x100 + i, 0x200 + i) for i, c in enumerate(CORNERS)}
    peak, k, t0 = 0, 0, time.time()
    while (now := time.time()) - t0 < seconds:
        while k < (now - t0) * 1000:  # every sample due
            noise = rng.bytes(8 * len(CORNERS) * 2)
            for i, c in enumerate(CORNERS):
                rx = can.Message(
                    timestamp=t0 + k / 1000,
                    arbitration_id=ids[c][0],
                    data=noise[16 * i : 16 * i + 6],
                )
                tx = can.Message(
                    timestamp=rx.timestamp,
                    arbitration_id=ids[c][1],
                    data=noise[16 * i + 8 : 16 * i + 12],
                )
                rec.step(
                    Step(
                        rx,
                        tx,
                        c,
                        float(rng.normal(0, 300)),
                        1,
                        k,
                        80.0,
                        rng.normal(size=2),
                        rng.normal(size=6),
                    )
                )
            k += 1
        rec.flush()
        peak = max(peak, sum(size for _, size in recordings(out / "rec", "damper-gateway")))
        time.sleep(0.01)
    rec.stop()
    text = log.read_text()
    return {
        "peak_mib": peak / 2**20,
        "written": len(rec.files),
        "deleted": text.count("recording retention: deleted"),
        "errors": sum(line.startswith("ERROR") for line in text.splitlines()),
        "samples": k,
        "dropped": rec.dropped,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--keep-mb", type=float, default=16.0)
    ap.add_argument("--rotate-mb", type=float, nargs="+", default=[0.0, 2.0, 64.0])
    args = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="bench-retention-"))
    ok = True
    for rotate in args.rotate_mb:
        r = run(args.seconds, args.keep_mb, rotate, base / f"rotate-{rotate:g}")
        held = r["peak_mib"] <= args.keep_mb and not r["errors"]
        ok &= held
        print(
            f"keep_mb {args.keep_mb:g}, rotate_mb {rotate:g}: peak {r['peak_mib']:.2f} MiB "
            f"({100 * r['peak_mib'] / args.keep_mb:.0f} % of the cap), {r['written']} files "
            f"written, {r['deleted']} deleted, {r['samples']} samples x {len(CORNERS)} corners, "
            f"{r['dropped']} dropped, {r['errors']} error lines: {'PASS' if held else 'FAIL'}"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
