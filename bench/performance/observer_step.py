"""Time of one ``Observer.step`` (correct, output, predict, NIS) per kernel, and the
daemon's start-up with the compiled kernel.

    python bench/performance/observer_step.py [--samples N] [--no-startup] [OBSERVER.json ...]

Each observer (default: the shipped bank of certified gains, and its nominal gain alone)
steps over the same simulated ISO 8608 class D samples, timed per call with
``perf_counter_ns``, interleaved in rounds: the compiled kernel (numba, the members'
nonzeros packed), the same compiled loops over the dense matrices (``numba-dense``, what
the packed path is measured against), the numpy reference, and a plain numpy loop of the
same matrices (the ten-line step a user would write: ``nu = y - C @ xp; x = xp + M @ nu;
…``, every member for a bank) as the baseline. Prints median and p99 in µs and the ratios
to the baseline in the same process; the cost per member and sample of both compiled
paths (the step's median / K, and ``Observer.run``'s CPU time / (samples · K), which no
other process's load inflates); the nonzeros packed; then the other calls the daemon
makes per frame.

Start-up: ``damper-gateway run`` on python-can's virtual bus with ``NOTIFY_SOCKET`` and
``CACHE_DIRECTORY`` as systemd sets them: the time from ``exec`` to ``READY=1`` and the
resident memory then (VmRSS, VmHWM), with an empty cache (first start: numba compiles)
and again (second start: from the cache), and with ``DAMPER_GATEWAY_KERNEL=reference``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gateway.observer import Observer, ObserverFile, kernel, layout
from gateway.sim import load_scenario, simulate

GOALS = {"ready_s": 2.0, "rss_mb": 120.0}


def single_gain(observer_file: ObserverFile) -> ObserverFile:
    """The same file without its adaptation bank: the nominal gain alone."""
    return dataclasses.replace(observer_file, members=[], adaptation={"mode": "off"})


def plain_numpy_step(obs: Observer) -> Callable[[float, float, float], float]:
    """The naive per-sample numpy step of the same matrices (every member of a bank)."""
    mats = [m for _, m in obs.members]
    F = [m["F"] for m in mats]
    G = [m["G"] for m in mats]
    M = [m["M"] for m in mats]
    C = [m["C"] for m in mats]
    B = [m["B_phi"][:, 0] for m in mats]
    Gam = [m["Gamma"][0] for m in mats]
    H = [m["H"][0] for m in mats]
    xp = [np.asarray(obs.file.x0, dtype=float).copy() for _ in mats]

    def step(a: float, b: float, u: float) -> float:
        y = np.array((a, b))
        force = 0.0
        for k in range(len(mats)):
            nu = y - C[k] @ xp[k]
            x = xp[k] + M[k] @ nu
            xp[k] = F[k] @ x + G[k] @ y + B[k] * (u * math.tanh(float(Gam[k] @ x)))
            if k == 0:
                force = float(H[k] @ x)
        return force

    return step


def time_calls(step: Callable[..., float], accel: np.ndarray, duty: np.ndarray) -> np.ndarray:
    clock = time.perf_counter_ns
    out = np.empty(len(duty))
    for k in range(len(duty)):
        a, b, u = float(accel[k, 0]), float(accel[k, 1]), float(duty[k])
        t0 = clock()
        step(a, b, u)
        out[k] = clock() - t0
    return out / 1000.0


def per_call_ns(fn: Callable[[], object], n: int = 20000) -> float:
    t0 = time.perf_counter_ns()
    for _ in range(n):
        fn()
    return (time.perf_counter_ns() - t0) / n


def run_ns_per_member_sample(
    observer_file: ObserverFile, path: str, accel: np.ndarray, duty: np.ndarray, rounds: int
) -> float:
    """``Observer.run`` over the samples: the least thread CPU time of ``rounds`` runs, per
    sample and member."""
    best = math.inf
    for _ in range(rounds):
        obs = Observer(observer_file, kernel=path)
        t0 = time.thread_time_ns()
        obs.run(accel, duty)
        best = min(best, time.thread_time_ns() - t0)
    return best / (len(duty) * len(obs.members))


PATHS = ("numba", kernel.DENSE, "reference", "plain numpy")


def steps(observer_files: dict[str, ObserverFile], samples: int, rounds: int = 3) -> None:
    sc = load_scenario("iso-d-switching")
    sim = simulate(sc.with_overrides(duration_s=samples / sc.sample_rate_hz))
    print(f"per step, {samples} samples × {rounds} rounds, interleaved (µs):")
    print(
        f"{'observer':24s} {'gains':>5s} {'path':>11s} {'median':>8s} {'p99':>8s} "
        f"{'/ plain numpy (median, p99)':>28s}"
    )
    for name, observer_file in observer_files.items():
        runs: dict[str, list[np.ndarray]] = {p: [] for p in PATHS}
        K = 1
        for _ in range(rounds):
            for path in runs:
                obs = Observer(observer_file, kernel="reference" if path == "plain numpy" else path)
                K = len(obs.members)
                fn = plain_numpy_step(obs) if path == "plain numpy" else obs.step
                runs[path].append(time_calls(fn, sim.accel, sim.duty_cycle))
        base = np.concatenate(runs["plain numpy"])
        b50, b99 = float(np.median(base)), float(np.percentile(base, 99))
        med = {}
        for path, us in runs.items():
            t = np.concatenate(us)
            med[path], p99 = float(np.median(t)), float(np.percentile(t, 99))
            print(
                f"{name:24s} {K:5d} {path:>11s} {med[path]:8.2f} {p99:8.2f} "
                f"{b50 / med[path]:13.1f}x {b99 / p99:8.1f}x faster"
            )
        obs = Observer(observer_file, kernel="numba")
        n = observer_file.nstates
        nz = layout.nonzeros(obs._P, K, n)
        dense = {"F": n * n, "G": 2 * n, "B_phi": n, "Gamma": n, "C": 2 * n, "H": n, "M": 2 * n}
        print(
            f"{'':24s} packed (nonzeros/stored/dense): "
            + ", ".join(f"{m} {nz[m][0]}/{nz[m][1]}/{K * dense[m]}" for m in dense)
            + f"; {len(obs._P)} values (dense {len(layout.flatten(obs._stacked))})"
        )
        cpu = {
            p: run_ns_per_member_sample(observer_file, p, sim.accel, sim.duty_cycle, rounds)
            for p in ("numba", kernel.DENSE)
        }
        print(
            f"{'':24s} per member and sample (ns): "
            + ", ".join(
                f"{p} step {1000 * med[p] / K:.0f}, run {cpu[p]:.0f} CPU"
                for p in ("numba", kernel.DENSE)
            )
            + f"; packed/dense {med['numba'] / med[kernel.DENSE]:.2f} (step), "
            f"{cpu['numba'] / cpu[kernel.DENSE]:.2f} (run)"
        )
        obs.run(sim.accel[:1000], sim.duty_cycle[:1000])
        st = obs.snapshot()
        calls = {
            "innovation_for": lambda o=obs: o.innovation_for(0.1, 0.2),
            "bounded": lambda o=obs: o.bounded(1e4),
            "force_n": lambda o=obs: o.force_n,
            "skip": lambda o=obs: o.skip(0.2),
            "snapshot": obs.snapshot,
            "restore": lambda o=obs, s=st: o.restore(s),
        }
        print(
            f"{'':24s} other calls (ns): "
            + ", ".join(f"{k} {per_call_ns(f):.0f}" for k, f in calls.items())
        )


def _status_kb(pid: int) -> dict[str, float]:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = float(value.split()[0]) / 1024.0
    return out


def start_once(cache: Path, env_extra: dict[str, str]) -> tuple[float, float, float]:
    """Seconds from exec to READY=1, and VmRSS and VmHWM (MB) then."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "notify")
        s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        s.bind(path)
        s.settimeout(30.0)
        env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "DAMPER_"))}
        env.update(NOTIFY_SOCKET=path, CACHE_DIRECTORY=str(cache), **env_extra)
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-m", "gateway", "run", "-i", "virtual", "-c", f"bench{os.getpid()}"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            while True:
                msg = s.recv(4096).decode()
                if "READY=1" in msg:
                    ready = time.perf_counter() - t0
                    mem = _status_kb(proc.pid)
                    break
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=30)
            s.close()
    return ready, mem["VmRSS"], mem["VmHWM"]


def startup() -> None:
    print(
        f"\ndaemon start-up, exec → READY=1 "
        f"(goal ≤ {GOALS['ready_s']:g} s, ≤ {GOALS['rss_mb']:g} MB):"
    )
    with tempfile.TemporaryDirectory(prefix="bench-cache-") as tmp:
        cache = Path(tmp)
        for label, extra in (
            ("numba, empty cache", {}),
            ("numba, from the cache", {}),
            ("reference kernel", {"DAMPER_GATEWAY_KERNEL": "reference"}),
        ):
            ready, rss, hwm = start_once(cache, extra)
            print(f"  {label:24s} {ready:6.2f} s   VmRSS {rss:5.0f} MB   VmHWM {hwm:5.0f} MB")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="observer files (default: the shipped one)")
    ap.add_argument("--samples", type=int, default=5000)
    ap.add_argument("--no-startup", action="store_true", help="leave out the start-up runs")
    args = ap.parse_args()
    observer_files: dict[str, ObserverFile] = {}
    for f in args.files or [None]:
        of = ObserverFile.load(f)
        observer_files[Path(f).name if f else "shipped (bank)"] = of
        if of.members:
            observer_files[(Path(f).name if f else "shipped") + ", nominal gain"] = single_gain(of)
    steps(observer_files, args.samples)
    if not args.no_startup:
        startup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
