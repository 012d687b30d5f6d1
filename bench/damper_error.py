"""Which state absorbs the damper-model error: force NRMSE of design variants on the damper
scenarios (and the Table 2 vertices they trade against), plus the error trace of each.

    python bench/damper_error.py [--out DIR]

Variants (all with the shipped design's offsets and sensor model, no adaptation): the
default (ER-force noise 1 N²/s, body force 0.3 N), more ER-force noise (10 N²/s: the ER
state as a force residual), no body-force state, a stronger body force (0.5 N). Writes
``DIR/damper-error.png`` (bars per scenario; the force error over time on the Dahl case)
and prints the table.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from design.spec import DesignSpec
from design.synthesize import design
from gateway.metrics import nrmse
from gateway.observer import Observer
from gateway.plant import simulate
from gateway.scenarios import load_scenario

VARIANTS = {
    "default (er 1, body 0.3 N)": {},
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out")
    args = ap.parse_args()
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
