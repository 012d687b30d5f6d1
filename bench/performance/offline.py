"""Offline estimation: samples/s end to end and of the array API, resident high-water mark.

    python bench/performance/offline.py                  # 1 M rows (quick)
    python bench/performance/offline.py --rows 7000000   # the 200 MB-class CSV of the goal

Generates an input CSV (a simulated ISO 8608 run, tiled with continuous time, four
columns), then measures, each in a fresh subprocess started from a small launcher so that
its resident high-water mark is its own (``bench/common/resident.py``):

- I/O alone: the chunked reader and writer over the same input and an output of the same
  shape as ``estimate``'s (3 + nstates columns), no observer;
- ``damper-gateway estimate IN.csv -o OUT.csv`` end to end;
- the same with the nominal gain alone (the file without its adaptation bank);

and, in this process, the array API (``Observer.run`` over (n, 2) arrays) with the compiled
kernel and the numpy reference next to a plain per-sample numpy loop of the same matrices,
interleaved, and the compiled bank's cost per member and sample next to ``tanh`` alone.
Each goal is printed next to its figure (CPU of every thread, and wall), then the details,
then where ``estimate``'s time goes: its stages run one after the other in one thread over
the first rows of the input (parse, the compiled kernel, the bank's decisions, the
asymmetry, the rest of the estimator, the output table, formatting, writing), CPU time
per row of each.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gateway.observer import Observer, ObserverFile
from gateway.offline import FORMAT_ROWS, CsvWriter, SampleReader, StreamingEstimator
from gateway.offline.csvformat import format_fast
from gateway.sim import load_scenario, simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common.resident import run_measured
from bench.performance.observer_step import plain_numpy_step, single_gain

#: in-process figures: this thread's CPU time (the machine is shared: wall time would count
#: the other processes' work too)
clock = time.thread_time
GOALS = {"end_to_end": 1e6, "array": 5e6, "seconds_7m": 10.0, "rss_mb": 200.0}

IO_ONLY = r"""
import sys, numpy as np
from gateway.offline import SampleReader, CsvWriter
ncols = int(sys.argv[3])  # the columns estimate writes
names = ["time_s"] + [f"c{i}" for i in range(1, ncols)]
with SampleReader(sys.argv[1]) as r, CsvWriter(sys.argv[2]) as w:
    for c in r:
        a = c.accel
        x = [c.time_s, a[:, 0], a[:, 1], c.duty_cycle, a[:, 0] * 2, a[:, 1] * 3]
        w.write(dict(zip(names, (x[i % 6] * (1 + i // 6) for i in range(ncols)))))
"""


def make_input(path: Path, rows: int) -> int:
    """A CSV of ``rows`` samples at 1 kHz: a simulated 20 s run tiled, 5 significant digits."""
    sim = simulate(load_scenario("iso-c").with_overrides(duration_s=20.0))
    n0 = len(sim.time_s)
    base = np.column_stack([sim.accel, sim.duty_cycle])
    block = 200_000
    with CsvWriter(path) as w:
        for start in range(0, rows, block):
            k = np.arange(start, min(rows, start + block))
            x = base[k % n0]
            w.write(
                {
                    "time_s": np.round(k * 1e-3, 3),
                    "sprung_accel_mps2": np.round(x[:, 0], 3),
                    "unsprung_accel_mps2": np.round(x[:, 1], 3),
                    "duty_cycle": np.round(x[:, 2], 4),
                }
            )
    return path.stat().st_size


def run_child(argv: list[str]) -> tuple[float, float, float]:
    """Wall time and CPU time (s, user + system, every thread) of the child, and its own
    resident high-water mark (MB; :func:`bench.common.resident.run_measured`)."""
    r = run_measured(argv)
    if r["returncode"]:
        raise SystemExit(f"{argv[2:4]} failed ({r['returncode']}): {r['stderr']}")
    return r["wall_s"], r["cpu_s"], r["resident_mb"]


def array_api(
    observer_file: ObserverFile, n: int, naive_n: int, rounds: int = 3
) -> dict[str, float]:
    """Median samples/s of ``Observer.run`` (compiled, reference) and of the plain
    per-sample numpy loop of the same matrices (every member of a bank), interleaved."""
    rng = np.random.default_rng(0)
    accel = rng.standard_normal((n, 2))
    duty = rng.uniform(0, 1, n)
    ref_n = min(n, naive_n)
    out: dict[str, list[float]] = {"numba": [], "reference": [], "plain numpy": []}
    for _ in range(rounds):
        obs = Observer(observer_file, kernel="numba")
        t0 = clock()
        obs.run(accel, duty)
        out["numba"].append(n / (clock() - t0))
        obs = Observer(observer_file, kernel="reference")
        t0 = clock()
        obs.run(accel[:ref_n], duty[:ref_n])
        out["reference"].append(ref_n / (clock() - t0))
        step = plain_numpy_step(obs)
        t0 = clock()
        for k in range(naive_n):
            step(accel[k, 0], accel[k, 1], duty[k])
        out["plain numpy"].append(naive_n / (clock() - t0))
    return {k: float(np.median(v)) for k, v in out.items()}


def _tanh_sum(z: np.ndarray) -> float:
    s = 0.0
    for v in z:
        s += math.tanh(v)
    return s


def kernel_profile(observer_file: ObserverFile, n: int = 100_000) -> tuple[float, float]:
    """ns per member per sample of the compiled run, and of ``tanh`` alone (compiled, the
    same libm call), the floor of a member's step."""
    from gateway.observer import jit

    obs = Observer(observer_file, kernel="numba")
    rng = np.random.default_rng(1)
    accel, duty = rng.standard_normal((n, 2)), rng.uniform(0, 1, n)
    obs.run(accel[:100], duty[:100])
    t0 = clock()
    obs.run(accel, duty)
    per_member = (clock() - t0) / n / len(obs.members) * 1e9
    tanh_sum = jit.numba_module().njit(_tanh_sum)
    z = rng.standard_normal(n)
    tanh_sum(z[:10])
    t0 = clock()
    tanh_sum(z)
    return per_member, (clock() - t0) / n * 1e9


def io_parts(
    inp: Path, tmp: Path, rows: int = 200_000, columns: int = 9
) -> dict[str, tuple[float, float]] | dict[str, Any]:
    """Rows/s of the reader and the writer, each against the plain way, interleaved.

    Reader: :class:`SampleReader` against ``csv.reader`` + ``float`` per cell (the way of a
    ten-line script); writer: :class:`CsvWriter` of ``columns`` columns (estimate's) against
    ``np.savetxt``.
    """
    import csv
    import io
    import itertools

    from gateway.offline import SampleReader

    head = tmp / "head.csv"
    with open(inp, "rb") as src, open(head, "wb") as dst:
        dst.writelines(itertools.islice(src, rows + 1))
    data = np.random.default_rng(2).standard_normal((rows, columns)) * 10
    cols = {f"c{i}": data[:, i] for i in range(columns)}
    out: dict[str, list[float]] = {"read": [], "read_plain": [], "write": [], "write_plain": []}
    for _ in range(3):
        t0 = clock()
        n = sum(len(c) for c in SampleReader(head))
        out["read"].append(n / (clock() - t0))
        t0 = clock()
        with open(head, newline="") as fh:
            r = csv.reader(fh)
            next(r)
            n = len([[float(v) for v in row] for row in r])
        out["read_plain"].append(n / (clock() - t0))
        t0 = clock()
        with CsvWriter(tmp / "w.csv") as w:
            w.write(cols)
        out["write"].append(rows / (clock() - t0))
        t0 = clock()
        np.savetxt(io.StringIO(), data, fmt="%.9g", delimiter=",")
        out["write_plain"].append(rows / (clock() - t0))
    med = {k: float(np.median(v)) for k, v in out.items()}
    return {
        "read": (med["read"], med["read_plain"]),
        "write": (med["write"], med["write_plain"]),
        "columns": columns,
    }


STAGES = (
    "parse",
    "kernel",
    "decision",
    "asymmetry",
    "estimator",
    "table",
    "format",
    "write",
)


class _Timed:
    """An observer's collaborator with one method timed into ``totals[key]``."""

    def __init__(self, inner: Any, method: str, key: str, totals: dict[str, float]) -> None:
        self._inner = inner
        fn = getattr(inner, method)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[key] += clock() - t0

        setattr(self, method, timed)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def stages(inp: Path, observer_file: ObserverFile, out: Path) -> tuple[int, dict[str, float]]:
    """``estimate``'s stages one after the other in this thread (what its three threads
    share out): rows, and the CPU seconds of each stage (:data:`STAGES`)."""
    T = dict.fromkeys(STAGES, 0.0)
    est = StreamingEstimator(observer_file)
    obs = est.observer
    obs._k = _Timed(_Timed(obs._k, "run", "kernel", T), "output", "decision", T)  # type: ignore[assignment]
    obs._decide = _Timed(obs, "_decide", "decision", T)._decide  # type: ignore[method-assign]
    obs.asymmetry = _Timed(obs.asymmetry, "run", "asymmetry", T)  # type: ignore[assignment]
    buf = np.empty(20 * FORMAT_ROWS * (3 + observer_file.nstates), dtype=np.uint8)
    rows = 0
    with SampleReader(inp) as reader, open(out, "wb") as fh:
        chunks = iter(reader)
        while True:
            t0 = clock()
            chunk = next(chunks, None)
            T["parse"] += clock() - t0
            if chunk is None:
                break
            t0 = clock()
            e = est.feed(chunk)
            T["estimator"] += clock() - t0
            t0 = clock()
            table = e.table()
            T["table"] += clock() - t0
            for k in range(0, len(table), FORMAT_ROWS):
                t0 = clock()
                text = format_fast(table[k : k + FORMAT_ROWS], buf)
                t1 = clock()
                fh.write(text)
                T["format"] += t1 - t0
                T["write"] += clock() - t1
            rows += len(chunk)
    T["estimator"] -= T["kernel"] + T["decision"] + T["asymmetry"]
    return rows, T


@dataclass
class Figures:
    """What :func:`measure` measured (its parts as :func:`main` prints them)."""

    rows: int
    io: tuple[float, float, float]  #: I/O alone: wall s, CPU s, resident MB
    out_mb: float
    est: dict[str, tuple[float, float, float]]  #: estimate per observer: wall, CPU, MB
    arrays: dict[str, dict[str, float]]
    profile: tuple[float, float]
    parts: dict[str, Any]
    staged: dict[str, tuple[int, dict[str, float]]]


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000, help="input rows (default 1 M)")
    ap.add_argument("--input", type=Path, help="an existing input CSV instead of a generated one")
    ap.add_argument("--array-samples", type=int, default=200_000)
    ap.add_argument("--keep", action="store_true", help="keep the generated files")
    ap.add_argument("--profile-rows", type=int, default=300_000, help="rows of the stage profile")
    return ap.parse_args()


def the_input(args: argparse.Namespace, tmp_path: Path) -> tuple[Path, int]:
    """The input CSV (generated unless ``--input``) and its rows."""
    inp = args.input or tmp_path / "bench-in.csv"
    if args.input is None:
        t0 = time.perf_counter()
        size = make_input(inp, args.rows)
        print(
            f"input: {args.rows} rows, {size / 1e6:.1f} MB ({inp}), generated in "
            f"{time.perf_counter() - t0:.1f} s"
        )
    else:
        size = inp.stat().st_size
    if args.input is None:
        rows = args.rows
    else:
        with open(inp, "rb") as fh:
            rows = sum(1 for _ in fh) - 1
    return inp, rows


def measure(
    args: argparse.Namespace, bank: ObserverFile, observers: dict[str, ObserverFile], tmp: str
) -> Figures:
    """Every figure: the children (I/O alone, estimate with each observer), the array API,
    the compiled bank, the reader and writer alone, the stages."""
    tmp_path = Path((args.keep and ".") or tmp)
    inp, rows = the_input(args, tmp_path)
    single_path = tmp_path / "single-gain.json"
    observers["single"].save(single_path)
    out = tmp_path / "bench-out.csv"
    io = run_child([sys.executable, "-c", IO_ONLY, str(inp), str(out), str(3 + bank.nstates)])
    out_mb = out.stat().st_size / 1e6
    est = {
        "bank": run_child([sys.executable, "-m", "gateway", "estimate", str(inp), "-o", str(out)]),
        "single": run_child(
            [
                *(sys.executable, "-m", "gateway", "estimate", str(inp), "-o", str(out)),
                *("--observer", str(single_path)),
            ]
        ),
    }
    arrays = {
        name: array_api(
            of, args.array_samples, min(args.array_samples, 20_000 // len(of.members or [0]))
        )
        for name, of in observers.items()
    }
    profile = kernel_profile(bank)
    parts = io_parts(inp, tmp_path, min(rows, 200_000), 3 + bank.nstates)
    head = tmp_path / "profile-in.csv"
    with open(inp, "rb") as src, open(head, "wb") as dst:
        for k, line in enumerate(src):
            if k > args.profile_rows:
                break
            dst.write(line)
    staged = {
        name: stages(head, of, tmp_path / "profile-out.csv") for name, of in observers.items()
    }
    return Figures(rows, io, out_mb, est, arrays, profile, parts, staged)


def print_goals(f: Figures, label: dict[str, str]) -> None:
    """Each goal next to its figure."""
    rows, est = f.rows, f.est
    scale = 7e6 / rows
    print(f"\n{'goal':52s} {'measured':>34s}")
    for name, (est_s, est_cpu, _) in est.items():
        row = f"estimate end to end >= {GOALS['end_to_end']:.0e} /s, {label[name]}"
        got = f"{rows / est_cpu:.3g} /s CPU, {rows / est_s:.3g} /s wall"
        print(f"{row:52s} {got:>34s}  {_met(rows / max(est_cpu, est_s), GOALS['end_to_end'])}")
    for name, r in f.arrays.items():
        row = f"array API >= {GOALS['array']:.0e} /s, {label[name]}"
        print(f"{row:52s} {r['numba']:29.3g} /s  {_met(r['numba'], GOALS['array'])}")
    for name, (est_s, est_cpu, _) in est.items():
        row = f"7 M rows (200 MB CSV) <= {GOALS['seconds_7m']:g} s, {label[name]}"
        how = "" if rows >= 7e6 else f" ({rows / 1e6:g} M rows x {scale:.2g})"
        got = f"{est_cpu * scale:.1f} s CPU, {est_s * scale:.1f} s wall{how}"
        print(f"{row:52s} {got:>34s}  {_met(GOALS['seconds_7m'], max(est_cpu, est_s) * scale)}")
    peak = max(mb for _, _, mb in est.values())
    row = f"estimate resident <= {GOALS['rss_mb']:g} MB ({rows / 1e6:g} M rows)"
    print(f"{row:52s} {peak:31.0f} MB  {_met(GOALS['rss_mb'], peak)}")


def print_details(f: Figures, label: dict[str, str], nstates: int) -> None:
    """The figures behind the goals: I/O alone, each run, the kernels, reader and writer."""
    rows, (io_s, io_cpu, io_mb), parts, profile = f.rows, f.io, f.parts, f.profile
    print(f"\n{'figure':48s} {'measured':>14s}")
    print(
        f"{'I/O alone (read + write, no observer)':48s} {rows / io_cpu:11.3g} /s   "
        f"CPU {io_cpu:.2f} s (wall {io_s:.2f} s), {3 + nstates} columns out, "
        f"{f.out_mb:.0f} MB, resident {io_mb:.0f} MB"
    )
    for name, (est_s, est_cpu, est_mb) in f.est.items():
        print(
            f"{'estimate end to end, ' + label[name]:48s} {rows / est_cpu:11.3g} /s   "
            f"CPU {est_cpu:.2f} s, wall {est_s:.2f} s (start-up included); "
            f"resident {est_mb:.0f} MB"
        )
    for name, r in f.arrays.items():
        print(
            f"{'array API Observer.run, ' + label[name]:48s} {r['numba']:11.3g} /s   "
            f"reference {r['reference']:.3g} /s, plain numpy loop "
            f"{r['plain numpy']:.3g} /s: {r['numba'] / r['plain numpy']:.0f}x, "
            f"{r['numba'] / r['reference']:.0f}x the reference"
        )
    print(
        f"{'compiled bank, per member and sample':48s} {profile[0]:10.1f} ns   "
        f"(tanh alone {profile[1]:.1f} ns: the floor of a member's step)"
    )
    (rd, rd0), (wr, wr0) = parts["read"], parts["write"]
    print(
        f"{'reader alone (4 columns), rows/s':48s} {rd:11.3g} /s   "
        f"(csv.reader + float: {rd0:.3g} /s, {rd / rd0:.1f}x)"
    )
    print(
        f"{'writer alone (' + str(parts['columns']) + ' columns), rows/s':48s} {wr:11.3g} /s   "
        f"(np.savetxt: {wr0:.3g} /s, {wr / wr0:.1f}x)"
    )


def print_stages(staged: dict[str, tuple[int, dict[str, float]]], label: dict[str, str]) -> None:
    """Where estimate's time goes, stage by stage; the load average."""
    print("\nwhere estimate's time goes (its stages in one thread, CPU per row, ns):")
    print(f"{'stage':12s} " + " ".join(f"{label[name]:>24s}" for name in staged))
    for stage in STAGES:
        cells = []
        for n_rows, T in staged.values():
            total = sum(T.values())
            cells.append(f"{T[stage] / n_rows * 1e9:10.0f} ns {100 * T[stage] / total:5.1f} %")
        print(f"{stage:12s} " + " ".join(f"{c:>24s}" for c in cells))
    cells = [f"{n_rows / sum(T.values()):.3g} rows/s" for n_rows, T in staged.values()]
    print(f"{'one thread':12s} " + " ".join(f"{c:>24s}" for c in cells))
    print(
        f"\nload average {' '.join(f'{v:.2f}' for v in os.getloadavg())} (2 cores here: wall "
        "figures count the other processes' work too; CPU figures and the ratios against the "
        "baselines of the same run count)"
    )


def main() -> None:
    args = parse_args()
    bank = ObserverFile.load()
    observers = {"bank": bank, "single": single_gain(bank)}
    with tempfile.TemporaryDirectory(prefix="bench-offline-", dir=os.environ.get("TMPDIR")) as tmp:
        figures = measure(args, bank, observers, tmp)
    label = {"bank": f"{len(bank.members)}-member bank", "single": "nominal gain alone"}
    print_goals(figures, label)
    print_details(figures, label, bank.nstates)
    print_stages(figures.staged, label)


def _met(value: float, bound: float) -> str:
    """'met' when value >= bound (a rate against its goal, or a goal against a cost)."""
    return "met" if value >= bound else "missed"


if __name__ == "__main__":
    main()
