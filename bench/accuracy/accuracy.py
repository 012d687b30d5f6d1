"""Force-estimation accuracy under every scenario effect: an observer, the paper's gain and
the 0.1.0 default, on the same samples.

    python bench/accuracy/accuracy.py [--observer FILE] [--json OUT.json] [--check] [SCENARIO ...]

For each scenario (default: every shipped one) the plant (:class:`gateway.sim.plant.Plant`:
sensors, actuator, real damper, true parameters) is simulated once and three observers run
over the same measured samples: the observer under test (``--observer``, default the
shipped one), the paper's published L (same exact ZOH discretization, same rate) and
``bench/data/observer-0.1.0.json``, a frozen copy of the default observer as it was
before the scenario effects existed (release 0.1.0). The figure is the force NRMSE
rms(F̂ − F)/(max F − min F) after the first 0.5 s, against the real damper force.

Groups, from what the scenario adds to the model (``Scenario.effects()``): ``model`` (none:
the model's own plant, possibly with other ``[parameters]``), ``single`` (one effect),
``combined`` (more). Targets:

- every case: no worse than the paper's gain;
- ``single`` and ``combined``: NRMSE ≤ 0.0234 (the paper's best simulated figure);
- ``model``: no more than 10 % above the 0.1.0 default;
- cases with an offset or a drift: the mean force error over every 1 s window from 3 s
  on is under 1 % of the force span.

``--check`` exits with status 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from design.paper import published_observer
from gateway.observer import Observer, ObserverFile
from gateway.sim import Simulation, load_scenario, shipped_scenarios, simulate
from gateway.util.metrics import nrmse

PAPER_BEST = 0.0234  #: the paper's best simulated figure (Table 3, sinusoidal bumps)
REGRESSION = 1.10  #: the model cases may lose at most 10 % against 0.1.0
OFFSET_SETTLE_S = 3.0  #: offsets must be absorbed within this time …
OFFSET_WINDOW_S = 1.0  #: … judged on the mean error over windows this long
OFFSET_TOLERANCE = 0.01  #: … as a fraction of the force span
OBSERVER_0_1_0 = Path(__file__).resolve().parents[1] / "data" / "observer-0.1.0.json"


def group(effects: tuple[str, ...]) -> str:
    return "model" if not effects else "single" if len(effects) == 1 else "combined"


def offset_error(force: np.ndarray, sim: Simulation) -> float:
    """The largest |mean(F̂ − F)| over the 1 s windows from 3 s on, over the force span."""
    err = force - sim.force_n
    span = float(np.ptp(sim.force_n))
    fs = sim.scenario.sample_rate_hz
    start, width = round(OFFSET_SETTLE_S * fs), round(OFFSET_WINDOW_S * fs)
    means = [
        abs(float(np.mean(err[i : i + width]))) for i in range(start, len(err) - width + 1, width)
    ]
    return max(means, default=float("nan")) / span


def evaluate(name: str, observers: dict[str, ObserverFile], corner: str | None = None) -> dict:
    """One case: simulate once, run every observer on the same samples (``corner``: that
    corner of a vehicle scenario)."""
    sc = load_scenario(name).corner(corner) if corner else load_scenario(name)
    t0 = time.perf_counter()
    sim = simulate(sc)
    effects = sc.effects()
    row: dict = {
        "scenario": sc.name,
        "effects": list(effects),
        "group": group(effects),
        "plant": sc.plant,
        "nrmse": {},
        "offset_error": {},
    }
    for key, ob in observers.items():
        force, _ = Observer(ob).run(sim.accel, sim.duty_cycle)
        row["nrmse"][key] = nrmse(force, sim.force_n, sim.time_s)
        if {"offset", "drift"} & set(effects):
            row["offset_error"][key] = offset_error(force, sim)
    row["seconds"] = time.perf_counter() - t0
    row["misses"] = misses(row)
    return row


def misses(row: dict) -> list[str]:
    """The targets the observer under test misses on this case."""
    a, out = row["nrmse"]["observer"], []
    if a > row["nrmse"]["paper"]:
        out.append("worse than the paper's L")
    if row["group"] != "model" and a > PAPER_BEST:
        out.append(f"above {PAPER_BEST}")
    if row["group"] == "model" and a > REGRESSION * row["nrmse"]["v0.1.0"]:
        out.append(f"{a / row['nrmse']['v0.1.0']:.2f}× 0.1.0")
    off = row["offset_error"].get("observer")
    if off is not None and not off < OFFSET_TOLERANCE:
        out.append(f"mean error {100 * off:.1f} % of span after {OFFSET_SETTLE_S:g} s")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help="scenario files or shipped names (default all)")
    ap.add_argument("--observer", help="observer file under test (default: the shipped one)")
    ap.add_argument("--json", metavar="OUT.json", help="also write the figures as JSON")
    ap.add_argument("--check", action="store_true", help="exit 1 when a target is missed")
    ap.add_argument(
        "--corner",
        choices=("FL", "FR", "RL", "RR"),
        help="the corner of each vehicle scenario (default: each of its corners, a case each)",
    )
    args = ap.parse_args()
    ours = ObserverFile.load(args.observer)
    observers = {
        "observer": ours,
        "paper": published_observer(ours.sample_rate_hz, ours.parameters),
        "v0.1.0": ObserverFile.load(OBSERVER_0_1_0),
    }
    names = args.scenarios or shipped_scenarios()
    print(
        f"observer {ours.method} ({ours.sha256[:12]}) vs the paper's published L and the "
        f"0.1.0 default ({observers['v0.1.0'].sha256[:12]}), at {ours.sample_rate_hz:g} Hz"
    )
    head = (
        f"{'scenario':26s} {'group':8s} {'observer':>9s} {'paper L':>9s} {'0.1.0':>9s} "
        f"{'offset':>7s}  effects; misses"
    )
    print(head)
    rows = []
    cases = [
        (name, c)
        for name in names
        for c in ((args.corner,) if args.corner else load_scenario(name).corners) or (None,)
    ]
    for name, corner in cases:
        r = evaluate(name, observers, corner)
        rows.append(r)
        n = r["nrmse"]
        off = r["offset_error"].get("observer")
        off_s = f"{100 * off:6.2f}%" if off is not None else ""
        what = ", ".join(r["effects"]) or "-"
        if r["plant"]:
            what = what.replace("plant", r["plant"])
        print(
            f"{r['scenario']:26s} {r['group']:8s} {n['observer']:9.5f} {n['paper']:9.5f} "
            f"{n['v0.1.0']:9.5f} {off_s:>7s}  {what}"
            + (f"; MISSES: {'; '.join(r['misses'])}" if r["misses"] else "")
        )
    failed = [r for r in rows if r["misses"]]
    by_group = {
        g: [r["nrmse"]["observer"] for r in rows if r["group"] == g]
        for g in ("model", "single", "combined")
    }
    print(
        f"targets met on {len(rows) - len(failed)} of {len(rows)} cases; worst NRMSE: "
        + ", ".join(f"{g} {max(v):.5f}" for g, v in by_group.items() if v)
        + f" (target {PAPER_BEST} for single and combined); "
        f"{sum(r['nrmse']['observer'] <= r['nrmse']['paper'] for r in rows)} of {len(rows)} "
        "no worse than the paper's L"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(
                {
                    "observer": ours.sha256,
                    "v0.1.0": observers["v0.1.0"].sha256,
                    "targets": {
                        "paper_best": PAPER_BEST,
                        "regression": REGRESSION,
                        "offset_settle_s": OFFSET_SETTLE_S,
                        "offset_tolerance": OFFSET_TOLERANCE,
                    },
                    "rows": rows,
                    "met": len(rows) - len(failed),
                },
                fh,
                indent=1,
            )
    return 1 if args.check and failed else 0


if __name__ == "__main__":
    sys.exit(main())
