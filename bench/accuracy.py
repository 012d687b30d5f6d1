"""Force-estimation accuracy: the project's observer against the paper's published gain.

    python bench/accuracy.py [--observer FILE] [--json OUT.json] [SCENARIO ...]

For each scenario (default: every shipped one) the nonlinear plant is simulated once and
both observers run over the same samples; the figure is the force NRMSE
rms(F̂ − F)/(max F − min F) after the first 0.5 s. The paper's L runs through the same
exact (ZOH) discretization at the same rate.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from design.paper import published_observer
from gateway.metrics import nrmse
from gateway.observer import Observer, ObserverFile
from gateway.plant import simulate
from gateway.scenarios import load_scenario, shipped_scenarios

PAPER_BEST = 0.0234      # the paper's best simulated figure (Table 3, sinusoidal bumps)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help="scenario files or shipped names (default all)")
    ap.add_argument("--observer", help="observer file (default: the shipped one)")
    ap.add_argument("--json", help="also write the figures as JSON")
    args = ap.parse_args()
    ours = ObserverFile.load(args.observer)
    paper = published_observer(ours.sample_rate_hz, ours.parameters)
    names = args.scenarios or shipped_scenarios()
    rows = []
    print(f"observer {ours.method} ({ours.sha256[:12]}) vs the paper's published L, "
          f"both at {ours.sample_rate_hz:g} Hz")
    print(f"{'scenario':22s} {'nominal':>7s} {'ours':>9s} {'paper L':>9s} {'ratio':>7s}  verdict")
    for name in names:
        sc = load_scenario(name)
        t0 = time.perf_counter()
        sim = simulate(sc)
        f_ours, _ = Observer(ours).run(sim.accel, sim.duty_cycle)
        f_paper, _ = Observer(paper).run(sim.accel, sim.duty_cycle)
        a = nrmse(f_ours, sim.force_n, sim.time_s)
        b = nrmse(f_paper, sim.force_n, sim.time_s)
        nominal = sc.parameters == ours.parameters
        verdict = "better" if a < b else "WORSE"
        if nominal and a > PAPER_BEST:
            verdict += f", above {PAPER_BEST}"
        rows.append({"scenario": sc.name, "nominal": nominal, "nrmse": a, "nrmse_paper": b,
                     "seconds": time.perf_counter() - t0})
        print(f"{sc.name:22s} {'yes' if nominal else 'no':>7s} {a:9.5f} {b:9.5f} {a / b:7.3f}  {verdict}")
    better = sum(r["nrmse"] < r["nrmse_paper"] for r in rows)
    worse = sum(r["nrmse"] > r["nrmse_paper"] for r in rows)
    print(f"better on {better} of {len(rows)}, worse on {worse}; nominal worst "
          f"{max((r['nrmse'] for r in rows if r['nominal']), default=float('nan')):.5f} "
          f"(target <= {PAPER_BEST})")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"observer": ours.sha256, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
