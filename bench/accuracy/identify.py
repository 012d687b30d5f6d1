"""``identify`` on a damper of another structure than its models: the phenomenological MR
damper of Spencer, Dyke, Sain & Carlson (1997, J. Eng. Mech. 123(3)) with its published
parameters, on synthetic dyno records.

    python bench/accuracy/identify.py [--seeds N] [--duration S] [--noise F] [--json OUT]

Spencer's model (x the deflection, y an internal one, z the Bouc–Wen state, n = 2)::

    F = c1·ẏ + k1·(x − x0),    ẏ = (α·z + c0·ẋ + k0·(x − y)) / (c0 + c1)
    ż = −γ·|ẋ − ẏ|·z·|z| − β·(ẋ − ẏ)·z² + A·(ẋ − ẏ)
    α, c0, c1 affine in ū,     u̇ = −η·(ū − v)   (v the command, volts)

integrated by RK4 at 30 times the record's rate (z is stiff: its time constant at 0.5 m/s
is ≈ 40 µs). Each record: a deflection band-limited to 50 Hz (2 mm rms), a random
piecewise-constant command of 0 … 2.25 V held 0.05 … 0.4 s, 3 kHz, white force noise of
``--noise`` times the span; identified through the CLI (``--command-range 0,2.25``, the
velocity differentiated). Printed: each model's validation NRMSE, the noise floor, which
model identify chose, and the time it took.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.signal

from gateway.cli import main

#: Spencer et al. 1997, Table 1, in SI units (N, m, s, V)
SPENCER = {
    "c0a": 2100.0,
    "c0b": 350.0,
    "k0": 4690.0,
    "c1a": 28300.0,
    "c1b": 295.0,
    "k1": 500.0,
    "x0": 0.143,
    "alpha_a": 14000.0,
    "alpha_b": 69500.0,
    "gamma": 3.63e6,
    "beta": 3.63e6,
    "A": 301.0,
    "eta": 190.0,
}
V_MAX = 2.25
RATE = 3000.0
SUBSTEPS = 30


def _spencer_rhs(s, x, xd, v, p):
    y, z, ub = s
    c0 = p[0] + p[1] * ub
    c1 = p[3] + p[4] * ub
    alpha = p[7] + p[8] * ub
    yd = (alpha * z + c0 * xd + p[2] * (x - y)) / (c0 + c1)
    r = xd - yd
    zd = -p[9] * abs(r) * z * abs(z) - p[10] * r * z * z + p[11] * r
    return np.array([yd, zd, -p[12] * (ub - v)]), yd, c1


def _simulate(x, xd, v, h, p):
    n = len(x)
    f = np.empty(n)
    s = np.array([x[0], 0.0, v[0]])
    for k in range(n):
        _, yd, c1 = _spencer_rhs(s, x[k], xd[k], v[k], p)
        f[k] = c1 * yd + p[5] * (x[k] - p[6])
        if k + 1 == n:
            break
        for j in range(SUBSTEPS):  # inputs linear over the sample
            a = j / SUBSTEPS
            b = (j + 0.5) / SUBSTEPS
            c = (j + 1) / SUBSTEPS
            dx, dd = x[k + 1] - x[k], xd[k + 1] - xd[k]
            xa, xb, xc = x[k] + a * dx, x[k] + b * dx, x[k] + c * dx
            da, db, dc = xd[k] + a * dd, xd[k] + b * dd, xd[k] + c * dd
            k1 = _spencer_rhs(s, xa, da, v[k], p)[0]
            k2 = _spencer_rhs(s + 0.5 * h * k1, xb, db, v[k], p)[0]
            k3 = _spencer_rhs(s + 0.5 * h * k2, xb, db, v[k], p)[0]
            k4 = _spencer_rhs(s + h * k3, xc, dc, v[k], p)[0]
            s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return f


def _compiled():
    try:
        import numba
    except ImportError:
        return _simulate
    global _spencer_rhs
    _spencer_rhs = numba.njit(cache=False)(_spencer_rhs)
    return numba.njit(cache=False)(_simulate)


def record(seed: int, duration: float, noise: float) -> tuple[dict, float]:
    """A Spencer-damper dyno record and the noise's NRMSE floor on its last 40 %."""
    rng = np.random.default_rng(seed)
    n, burn = int(RATE * duration), int(RATE)
    sos = scipy.signal.butter(4, 50.0, fs=RATE, output="sos")
    x = scipy.signal.sosfilt(sos, rng.standard_normal(n + burn))[burn:]
    x *= 0.002 / np.std(x)
    t = np.arange(n) / RATE
    xd = np.gradient(x, t)
    holds = rng.uniform(0.05, 0.4, int(duration / 0.05) + 1)
    volts = rng.uniform(0.0, V_MAX, len(holds) + 1)[np.searchsorted(np.cumsum(holds), t)]
    p = np.array(list(SPENCER.values()))
    f = SIMULATE(x, xd, volts, 1.0 / (RATE * SUBSTEPS), p)
    sigma = noise * float(np.ptp(f))
    f = f + sigma * rng.standard_normal(n)
    floor = sigma / float(np.ptp(f[round(0.6 * n) :]))
    return {"time_s": t, "deflection_m": x, "duty_cycle": volts, "force_n": f}, floor


SIMULATE = _compiled()


def run_one(seed: int, duration: float, noise: float, directory: Path) -> dict:
    cols, floor = record(seed, duration, noise)
    path = directory / f"spencer-{seed}.csv"
    rows = np.column_stack(list(cols.values()))
    path.write_text(
        ",".join(cols) + "\n" + "\n".join(",".join(f"{v:.10g}" for v in r) for r in rows) + "\n"
    )
    out = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out):
        toml = str(directory / f"{seed}.toml")
        volts = f"0,{V_MAX}"
        status = main(["identify", str(path), "-o", toml, "--json", "--command-range", volts])
    if status != 0:
        raise SystemExit(f"identify failed on seed {seed}")
    res = json.loads(out.getvalue())
    return {
        "seed": seed,
        "floor": floor,
        "chosen": res["chosen"],
        "seconds": time.perf_counter() - t0,
        **{f"{m}_validation": v["validation_nrmse"] for m, v in res["models"].items()},
        **{f"{m}_train": v["train_nrmse"] for m, v in res["models"].items()},
    }


def main_(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="records, seeds 1 … N (default 3)")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds a record (20)")
    ap.add_argument("--noise", type=float, default=0.01, help="noise, fraction of span (0.01)")
    ap.add_argument("--json", metavar="OUT", help="write the rows as JSON")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'seed':>4} {'floor':>7} {'paper':>7} {'bouc-wen':>9} {'spencer':>8}  chosen   time")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(1, args.seeds + 1):
            r = run_one(seed, args.duration, args.noise, Path(tmp))
            rows.append(r)
            print(
                f"{seed:>4} {r['floor']:>7.4f} {r['paper_validation']:>7.4f} "
                f"{r['bouc-wen_validation']:>9.4f} {r['spencer_validation']:>8.4f}  "
                f"{r['chosen']:<8} {r['seconds']:.1f} s",
                flush=True,
            )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main_())
