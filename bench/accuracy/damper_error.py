"""Which state absorbs the damper-model error: force NRMSE of design variants on the damper
scenarios (and the Table 2 vertices they trade against), plus the error trace of each.

    python bench/accuracy/damper_error.py [--out DIR]
    python bench/accuracy/damper_error.py --step-cost [--samples N]

Variants (all with the shipped design's offsets and sensor model, no adaptation bank): the
default (ER-force noise 1 N²/s, body force 0.3 N), the default with the damper asymmetry
identified online (``gateway.observer.asymmetry``), more ER-force noise (10 N²/s: the ER state as a
force residual), no body-force state, a stronger body force (0.5 N). Writes
``DIR/damper-error.png`` (bars per scenario; the force error over time on the Dahl case)
and prints the table.

``--step-cost``: what the asymmetry estimator adds to ``Observer.step`` of the shipped
observer, per kernel: the step with it off and on, interleaved in rounds in one process
(median, p99, the difference of the medians), and the estimator's own step against a call
that does nothing.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from design.spec import DesignSpec
from design.synthesize import design
from gateway.observer import KernelUnavailableError, Observer, ObserverFile
from gateway.observer.asymmetry import AsymmetryEstimator, AsymmetrySettings, NoAsymmetry
from gateway.observer.file import _canonical
from gateway.sim import load_scenario, simulate
from gateway.util.metrics import nrmse

VARIANTS: dict[str, dict[str, Any]] = {
    "default (er 1, body 0.3 N)": {},
    "default + asymmetry online": {"asymmetry": True},
    "ER-force noise 10": {"er_force_psd": 10.0},
    "no body force": {"body_force_rms": 0.0},
    "body force 0.5 N": {"body_force_rms": 0.5},
}
SCENARIOS = (
    "iso-c-asymmetry",
    "iso-d-asymmetry-large",
    "iso-c-hysteresis-dahl",
    "iso-d-hysteresis-bouc-wen",
    "iso-c-vertex-heavy",
    "iso-d-vertex-light",
)


def _with_asymmetry(observer_file: ObserverFile, on: bool) -> ObserverFile:
    data = observer_file.to_dict()
    data.pop("sha256")
    data["adaptation"]["asymmetry"] = {} if on else "off"
    data["sha256"] = hashlib.sha256(_canonical(data)).hexdigest()
    return ObserverFile.from_dict(data)


def _median_p99(ns: list[int]) -> str:
    a = np.asarray(ns) / 1e3
    return f"{np.median(a):6.2f} / {np.percentile(a, 99):6.2f} µs"


def step_cost(samples: int, rounds: int = 3) -> int:
    sim = simulate(load_scenario("iso-d-asymmetry-large"))
    shipped = ObserverFile.load()
    files = {"off": _with_asymmetry(shipped, False), "on": _with_asymmetry(shipped, True)}
    pc = time.perf_counter_ns
    acc = sim.accel[:samples].tolist()
    u = sim.duty_cycle[:samples].tolist()
    for kernel in ("numba", "reference"):
        try:
            obs = {k: Observer(f, kernel=kernel) for k, f in files.items()}
        except KernelUnavailableError as err:
            print(f"{kernel}: not available ({err})")
            continue
        times: dict[str, list[int]] = {k: [] for k in obs}
        for _ in range(rounds):
            for k, o in obs.items():
                o.reset()
                step, t = o.step, times[k]
                for (a0, a1), uk in zip(acc, u, strict=True):
                    t0 = pc()
                    step(a0, a1, uk)
                    t.append(pc() - t0)
        med = {k: float(np.median(v)) / 1e3 for k, v in times.items()}
        print(
            f"{kernel:9s} step, asymmetry off {_median_p99(times['off'])}, "
            f"on {_median_p99(times['on'])}: {med['on'] - med['off']:+.2f} µs"
        )
    est = AsymmetryEstimator(shipped.parameters, shipped.sample_time_s, AsymmetrySettings())
    states = np.zeros(shipped.nstates)
    states[1] = 0.1
    est.bind(states)
    nothing = NoAsymmetry()
    own: dict[str, list[int]] = {"estimator": [], "no-op": []}
    for _ in range(rounds):
        for name, f in (("estimator", est.step), ("no-op", nothing.step)):
            t = own[name]
            for uk in u:
                t0 = pc()
                f(1.0, uk)
                t.append(pc() - t0)
    m = {k: float(np.median(v)) / 1e3 for k, v in own.items()}
    print(
        f"AsymmetryEstimator.step {_median_p99(own['estimator'])}, a call that does nothing "
        f"{_median_p99(own['no-op'])}: {m['estimator'] - m['no-op']:+.2f} µs"
    )
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out")
    ap.add_argument("--step-cost", action="store_true", help="time the asymmetry estimator")
    ap.add_argument("--samples", type=int, default=3000, help="samples per round (--step-cost)")
    args = ap.parse_args()
    if args.step_cost:
        return step_cost(args.samples)
    obs = {k: design(replace(DesignSpec(), **v)).observer for k, v in VARIANTS.items()}
    sims = {s: simulate(load_scenario(s)) for s in SCENARIOS}
    table, traces = {}, {}
    print(f"{'scenario':28s}" + "".join(f"{k[:18]:>20s}" for k in obs))
    for s, sim in sims.items():
        row = []
        for k, o in obs.items():
            f, _ = Observer(o).run(sim.accel, sim.duty_cycle)
            row.append(nrmse(f, sim.force_n, sim.time_s))
            if s == "iso-c-hysteresis-dahl":
                traces[k] = (sim.time_s, f - sim.force_n)
        table[s] = row
        print(f"{s:28s}" + "".join(f"{v:20.5f}" for v in row))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 8))
    w = 0.8 / len(obs)
    for i, k in enumerate(obs):
        a.bar(np.arange(len(SCENARIOS)) + i * w, [table[s][i] for s in SCENARIOS], w, label=k)
    a.set_xticks(np.arange(len(SCENARIOS)) + 0.4 - w / 2, SCENARIOS, rotation=15, fontsize=8)
    a.axhline(0.0234, color="k", lw=0.8, ls="--")
    a.set_ylabel("force NRMSE")
    a.legend(fontsize=8)
    for k, (t, e) in traces.items():
        keep = (t > 4) & (t < 5)
        b.plot(t[keep], e[keep], lw=0.8, label=k)
    b.set_xlabel("time (s), iso-c-hysteresis-dahl")
    b.set_ylabel("force error (N)")
    b.legend(fontsize=8)
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "damper-error.png", dpi=110)
    print(f"wrote {out / 'damper-error.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
