"""Real-time pacing accuracy of the emulator on this host, against the naive way.

    python bench/performance/pacing.py [--seconds S]

The emulator sends each sample at ``t0 + k·T`` on the monotonic clock. For every
accelerometer frame the lateness against that schedule is measured where it is received
(a second handle on the virtual bus, timestamps from the monotonic clock). The baseline,
in the same process, paces the same sends with ``sleep(T)`` after each one: it drifts,
since every period adds the time the sample took.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import replace

import numpy as np

from gateway.bus.codec import NetworkCodec
from gateway.config import BusConfig, Config
from gateway.sim import Emulator, load_scenario


def run(seconds: float, naive: bool) -> np.ndarray:
    config = Config(bus=BusConfig("virtual", f"pacing-{naive}"))
    codec = NetworkCodec()
    accel_id = codec["ACCEL_RL"].frame_id
    rx = config.bus.open()
    tx = config.bus.open()
    arrivals: list[float] = []
    done = threading.Event()

    def listen() -> None:
        while not done.is_set():
            m = rx.recv(timeout=0.05)
            if m is not None and m.arbitration_id == accel_id:
                arrivals.append(time.monotonic())

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    sc = replace(load_scenario("iso-c"), duration_s=seconds)
    emu = Emulator(sc, config, tx, codec=codec, pacing="realtime")
    start = time.monotonic()
    if naive:
        while not emu.done:
            emu.send_sample()
            time.sleep(1.0 / sc.sample_rate_hz)
    else:
        emu.run()
    time.sleep(0.1)
    done.set()
    t.join()
    rx.shutdown()
    tx.shutdown()
    k = np.arange(len(arrivals))
    return np.asarray(arrivals) - (start + k / sc.sample_rate_hz)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    print(
        f"{'1 kHz pacing, ' + format(args.seconds, 'g') + ' s':28s} {'median ms':>10s} "
        f"{'p99 ms':>8s} {'last ms':>8s}"
    )
    for name, naive in (
        ("absolute monotonic schedule", False),
        ("sleep(T) after each (baseline)", True),
    ):
        late = run(args.seconds, naive) * 1e3
        print(f"{name:28s} {np.median(late):10.3f} {np.percentile(late, 99):8.3f} {late[-1]:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
