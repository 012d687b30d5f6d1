"""Time of one ``Observer.step`` (correct, output, predict, NIS), per observer file.

    python bench/observer_step.py [--samples N] [OBSERVER.json ...]

Each file (default: the shipped observer, and the paper's published gain as the baseline
in the same process) steps over the same simulated ISO 8608 samples, timed per call with
``perf_counter_ns``; prints the number of states, median and p99 in µs, and the ratio to
the baseline's median.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from design.paper import published_observer
from gateway.observer import Observer, ObserverFile
from gateway.plant import simulate
from gateway.scenarios import load_scenario


def time_steps(observer_file: ObserverFile, accel: np.ndarray, duty: np.ndarray) -> np.ndarray:
    obs = Observer(observer_file)
    step, clock = obs.step, time.perf_counter_ns
    out = np.empty(len(duty))
    for k in range(len(duty)):
        a, b, u = float(accel[k, 0]), float(accel[k, 1]), float(duty[k])
        t0 = clock()
        step(a, b, u)
        out[k] = clock() - t0
    return out / 1000.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="observer files (default: the shipped one)")
    ap.add_argument("--samples", type=int, default=20000)
    args = ap.parse_args()
    sc = load_scenario("iso-d-switching")
    sim = simulate(sc.with_overrides(duration_s=args.samples / sc.sample_rate_hz))
    observer_files = {"published L (baseline)": published_observer()}
    for f in args.files or [None]:
        observer_files[f or "shipped default"] = ObserverFile.load(f)
    base = None
    print(f"{'observer':34s} {'states':>6s} {'median µs':>10s} {'p99 µs':>8s} {'ratio':>6s}")
    for name, observer_file in observer_files.items():
        us = time_steps(observer_file, sim.accel, sim.duty_cycle)
        med, p99 = float(np.median(us)), float(np.percentile(us, 99))
        base = base or med
        print(f"{name:34s} {observer_file.nstates:6d} {med:10.2f} {p99:8.2f} {med / base:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
