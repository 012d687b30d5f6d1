"""Fleet review rate: recordings/s in this process, on a local dask cluster of 1 and 2
worker processes, and the scheduler's share of the traffic.

    python bench/performance/fleet.py [--recordings 200] [--batch 1] [--repeat 2] [--cache DIR]

The recordings are lockstep runs of the emulator and the gateway with recording on (a few
distinct runs, each copied to many files, as a fleet of short recordings), made once into
the cache directory. Each timed pass starts after its cluster is up and its workers have
imported the reviewer and read one recording. Traffic: the task arguments and the results,
serialized, and the bytes the workers report sending out of their memory
(``transfer_outgoing_bytes_total``, the results the scheduler gathers), against the bytes of
the recordings the workers read where they lie. "cores got" is the workers' CPU time over
the pass's wall time: on a shared machine, what the other load left to the workers; "CPU
ms/rec" is the workers' CPU time per recording (the per-task work, and what contention adds
to it); "load" is the machine's 1-minute load average (``uptime``) at the end of the pass,
this benchmark's own workers included.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from gateway.config import Config  # noqa: E402
from gateway.offline.fleet import (  # noqa: E402
    FleetResult,
    find_recordings,
    review_on_client,
    review_path,
    review_serial,
    to_csv,
)
from gateway.sim import load_scenario, run_lockstep  # noqa: E402
from gateway.util.parallel import local_client  # noqa: E402

RUNS = (
    ("iso-c", 1),
    ("iso-c", 2),
    ("sine", 1),
    ("iso-c-steps", 1),
    ("iso-d-switching", 1),
    ("iso-e-sweep", 1),
    ("iso-c-off-nominal", 1),
    ("iso-d-switching", 2),
)


def fingerprint() -> str:
    """A digest of the code that writes a recording (the emulator, the loop, the recorder):
    a cache made by other code is made again."""
    h = hashlib.sha256()
    for f in sorted(
        [
            *(ROOT / "gateway" / "recording").glob("*.py"),
            ROOT / "gateway" / "runtime" / "recorder.py",
            ROOT / "gateway" / "sim" / "loopback.py",
        ]
    ):
        h.update(f.read_bytes())
    return h.hexdigest()[:10]


def make_fleet(cache: Path, n: int, duration_s: float) -> list[Path]:
    """``n`` recordings in ``cache/fleet-N-Ds-<fingerprint>`` (made once; reused when
    complete)."""
    fleet = cache / f"fleet-{n}-{duration_s:g}s-{fingerprint()}"
    done = fleet / ".complete"
    if done.exists():
        return find_recordings([fleet])
    shutil.rmtree(fleet, ignore_errors=True)
    runs = fleet / "runs"
    sources = []
    t0 = time.perf_counter()
    for name, seed in RUNS:
        sc = replace(load_scenario(name), duration_s=duration_s).with_overrides(seed=seed)
        run = run_lockstep(sc, Config(stale_after_s=1.0, record_dir=runs / f"{name}-{seed}"))
        sources.extend(run.gateway.recorder.files)
    for k in range(n):
        dst = fleet / f"car{k // 10:03d}" / f"run{k % 10}.mcap"
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(sources[k % len(sources)], dst)
    shutil.rmtree(runs)
    done.touch()
    print(
        f"made {n} recordings ({len(sources)} distinct runs of {duration_s:g} s) in {fleet} "
        f"in {time.perf_counter() - t0:.0f} s",
        file=sys.stderr,
    )
    return find_recordings([fleet])


def _cpu_s() -> float:
    """This worker process's CPU time (user + system), seconds."""
    t = os.times()
    return t.user + t.system


def uptime() -> str:
    """The machine's ``uptime`` line (the load averages over 1, 5 and 15 minutes)."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        one, five, fifteen = os.getloadavg()
        return f"load average: {one:.2f}, {five:.2f}, {fifteen:.2f}"


def on_cluster(
    recordings: list[Path], workers: int, batch: int | None
) -> tuple[FleetResult, float, dict]:
    t0 = time.perf_counter()
    with local_client(workers) as client:
        client.wait_for_workers(workers)
        warm = client.run(review_path, str(recordings[0]))  # each worker imports and reads once
        assert len(warm) == workers
        startup_s = time.perf_counter() - t0
        cpu0, here0 = client.run(_cpu_s), _cpu_s()
        res = review_on_client(client, recordings, f"LocalCluster({workers})", batch)
        cpu1, here1 = client.run(_cpu_s), _cpu_s()
        out = client.run(
            lambda dask_worker: (
                dask_worker.transfer_outgoing_bytes_total,
                dask_worker.transfer_outgoing_count_total,
            )
        )
    metrics = {
        "worker_bytes_out": sum(b for b, _ in out.values()),
        "worker_transfers": sum(c for _, c in out.values()),
        "cores": sum(cpu1[w] - cpu0[w] for w in cpu1) / res.elapsed_s,
        "cpu_ms": 1e3 * sum(cpu1[w] - cpu0[w] for w in cpu1) / len(recordings),
        "here_cpu_ms": 1e3 * (here1 - here0) / len(recordings),
    }
    return res, startup_s, metrics


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=200)
    ap.add_argument("--duration", type=float, default=2.0, help="seconds per recording")
    ap.add_argument("--repeat", type=int, default=2, help="passes per worker count (interleaved)")
    ap.add_argument(
        "--batch",
        type=int,
        help="recordings per task (default: gateway.util.parallel.size_batches, ≥ 1 MB a task)",
    )
    ap.add_argument(
        "--cache", type=Path, default=Path(tempfile.gettempdir()) / "damper-gateway-bench"
    )
    return ap.parse_args()


def in_process(recordings: list[Path], loads: list[float]) -> FleetResult:
    """The baseline, in this process: the table's head and its row."""
    c0 = _cpu_s()
    base = review_serial(recordings)
    cpu_ms0 = 1e3 * (_cpu_s() - c0) / len(recordings)
    rate0 = base.recordings / base.elapsed_s
    loads.append(os.getloadavg()[0])
    print(
        f"{'engine':<18} {'startup':>8} {'review':>8} {'recordings/s':>13} {'× 1 worker':>11} "
        f"{'cores got':>10} {'CPU ms/rec':>11} {'load':>6}"
    )
    print(
        f"{'in-process':<18} {'':>8} {base.elapsed_s:7.1f}s {rate0:13.1f} {'':>11} {'':>10} "
        f"{cpu_ms0:11.1f} {loads[-1]:6.2f}"
    )
    return base


def on_clusters(
    recordings: list[Path], args: argparse.Namespace, base: FleetResult, loads: list[float]
) -> tuple[dict[int, list[float]], dict[int, list[float]], FleetResult, dict]:
    """1 and 2 workers, interleaved (a shared machine drifts), a row each: the rates, the
    rates per core the workers got, the last 2-worker pass and its metrics."""
    rates: dict[int, list[float]] = {1: [], 2: []}
    per_core: dict[int, list[float]] = {1: [], 2: []}  # recordings/s per core the workers got
    for _ in range(args.repeat):
        for n in (1, 2):
            res, startup, metrics = on_cluster(recordings, n, args.batch)
            loads.append(os.getloadavg()[0])
            assert to_csv(res) == to_csv(base), (
                "the cluster's table differs from the in-process one"
            )
            rates[n].append(res.recordings / res.elapsed_s)
            per_core[n].append(rates[n][-1] / metrics["cores"])
            print(
                f"{res.engine:<18} {startup:7.1f}s {res.elapsed_s:7.1f}s {rates[n][-1]:13.1f} "
                f"{rates[n][-1] / rates[1][-1]:10.2f}× {metrics['cores']:10.2f} "
                f"{metrics['cpu_ms']:11.1f} {loads[-1]:6.2f}"
            )
            if n == 2:
                last, last_metrics = res, metrics
    return rates, per_core, last, last_metrics


def print_summary(
    rates: dict[int, list[float]],
    per_core: dict[int, list[float]],
    last: FleetResult,
    last_metrics: dict,
    repeat: int,
    loads: list[float],
) -> None:
    """The scheduler's traffic and CPU, the work per core, 2 workers against 1, the load."""
    r1, r2 = statistics.median(rates[1]), statistics.median(rates[2])
    moved = last.bytes_sent + last.bytes_returned
    print(
        f"\ntraffic through the scheduler (2 workers): "
        f"task arguments {last.bytes_sent / 1e3:.1f} kB "
        f"+ results {last.bytes_returned / 1e3:.1f} kB serialized "
        f"(workers report {last_metrics['worker_bytes_out'] / 1e3:.1f} kB sent in "
        f"{last_metrics['worker_transfers']} transfers)"
    )
    print(
        f"read by the workers where the recordings lie: {last.bytes_read / 1e6:.1f} MB; "
        f"the scheduler's share: {100 * moved / last.bytes_read:.3f} %"
    )
    print(
        f"CPU of the scheduler, client and nannies (this process): "
        f"{last_metrics['here_cpu_ms']:.1f} ms a recording, "
        f"{100 * last_metrics['here_cpu_ms'] / last_metrics['cpu_ms']:.1f} % of the workers'"
    )
    e1, e2 = (statistics.median(per_core[n]) for n in (1, 2))
    print(
        f"per core got: {e1:.2f} (1 worker) and {e2:.2f} (2 workers) recordings/s, medians: "
        f"2 workers do {100 * e2 / e1:.0f} % of 1 worker's work per CPU second "
        f"(were each worker to get a core: ≈ {2 * e2 / e1:.2f}× 1 worker)"
    )
    print(
        f"2 workers / 1 worker: {r2 / r1:.2f}× (median of {repeat} interleaved passes each: "
        f"{r1:.1f} and {r2:.1f} recordings/s; goal ≥ 1.6× on 2 cores)"
    )
    print(
        f"load average (1 min) over the passes: {min(loads):.2f} … {max(loads):.2f} on "
        f"{os.cpu_count()} cores, this benchmark's workers included; after: {uptime()}"
    )


def main() -> int:
    args = parse_args()
    recordings = make_fleet(args.cache, args.recordings, args.duration)
    size = sum(p.stat().st_size for p in recordings)
    print(
        f"{len(recordings)} recordings, {size / 1e6:.1f} MB, {args.duration:g} s each; "
        f"{args.batch or 'size_batches'} a task; {os.cpu_count()} cores"
    )
    print(f"before: {uptime()}")
    loads = [os.getloadavg()[0]]
    base = in_process(recordings, loads)
    rates, per_core, last, last_metrics = on_clusters(recordings, args, base, loads)
    print_summary(rates, per_core, last, last_metrics, args.repeat, loads)
    return 0


if __name__ == "__main__":
    sys.exit(main())
