"""A call into the ahead-of-time compiled module against one through numba's dispatcher.

    python bench/performance/aot.py [--rounds 15] [--calls 2000] [--observer FILE]

Uses the module in ``DAMPER_GATEWAY_AOT_DIR`` when it holds one for these sources, else
builds one into a temporary directory first (``damper-gateway compile --aot``, about 15 s).
In one process, interleaved in rounds (``perf_counter_ns`` around ``--calls`` calls): the
kernel's ``step`` of the observer's bank and of its nominal gain alone, and the loop's
``finish`` where it returns at once (a state over its bound: the call's own cost). Prints
the medians over the rounds and the ratio module / JIT (the same bits: tests/test_aot.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gateway.observer import Observer, ObserverFile, aot, kernel
from gateway.runtime import aot_build, fastpath


def _time(fn, args: tuple, calls: int) -> float:
    t0 = time.perf_counter_ns()
    for _ in range(calls):
        fn(*args)
    return (time.perf_counter_ns() - t0) / calls


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--observer", type=Path, help="observer file (default: the shipped one)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-aot-") as tmp:
        try:
            aot.load()
        except aot.AotUnavailableError as err:
            print(f"{err}: building one")
            os.environ[aot.AOT_DIR_ENV] = tmp
            print(aot_build.build(tmp).summary())
        A, J = kernel.aot(), kernel.compiled()
        FA, FJ = fastpath.ahead_of_time(), fastpath.compiled()
        print(f"the module: {A.module.__file__}")
        f = ObserverFile.load(args.observer) if args.observer else ObserverFile.load()
        single = dataclasses.replace(f, members=[], adaptation={"mode": "off"})
        print(f"{args.rounds} rounds × {args.calls} calls, interleaved; medians, ns a call")
        print(f"{'':34s} {'JIT':>8s} {'module':>8s} {'module/JIT':>10s}")
        for name, of in ((f"step, bank of {len(f.members) or 1}", f), ("step, one gain", single)):
            obs = Observer(of, kernel="numba")
            P, nogain = obs._P, obs._nogain
            C = np.zeros(fastpath.FORCE_TABLE)
            C[fastpath.STATE_BOUND] = -1.0  # finish sees a diverged state: returns at once
            t: dict[str, list[float]] = {k: [] for k in ("sj", "sa", "fj", "fa")}
            for _ in range(args.rounds):
                S = obs._S.copy()
                t["sj"].append(_time(J.step, (P, S, nogain, 0.1, 0.2, 0.3, 0), args.calls))
                S = obs._S.copy()
                t["sa"].append(_time(A.step, (P, S, nogain, 0.1, 0.2, 0.3, 0), args.calls))
                t["fj"].append(_time(FJ.finish, (S, C, 1.0, 0), args.calls))
                t["fa"].append(_time(FA.finish, (S, C, 1.0, 0), args.calls))
            m = {k: statistics.median(v) for k, v in t.items()}
            print(f"{name:34s} {m['sj']:8.0f} {m['sa']:8.0f} {m['sa'] / m['sj']:10.2f}")
            if of is f:
                print(
                    f"{'finish, returning at once':34s} {m['fj']:8.0f} {m['fa']:8.0f} "
                    f"{m['fa'] / m['fj']:10.2f}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
