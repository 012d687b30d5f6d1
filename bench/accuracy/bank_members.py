"""Which member of the adaptation bank the estimate needs, and which one the bank takes.

    python bench/accuracy/bank_members.py [--observer FILE] [--json OUT.json] SCENARIO ...
    python bench/accuracy/bank_members.py --heldout SEED [--kinds K,…] [-n N] [--json OUT.json]

For each scenario (files or shipped names; or, with ``--heldout``, the first N cases of each
kind ``bench/accuracy/heldout.py`` draws from that seed, redrawn as it does when the
accelerations leave the sensor's range) the plant is simulated once and, on the same
samples, force NRMSE after 0.5 s (:func:`gateway.util.metrics.nrmse`) of:

- ``bank``: the observer under test (default: the shipped one), its own choice;
- ``paper``: the paper's published L;
- ``nominal``: the bank's nominal member held as the output from the first sample;
- ``best``: the member of lowest NRMSE held (in hindsight: what a perfect choice could give);
- ``true``: the ideal-sensor member nearest the plant's true (ms, c0) in log, held;
- ``fit:nis``, ``fit:likelihood``, ``fit:pem``: the member held that predicts the
  measurements best over those samples by each measure of fit (:func:`fit_criteria`: the
  mean NIS, the Gaussian likelihood, the prediction-error criterion), among the members of
  the sensor hypothesis the bank ends on, with hindsight over the whole run (what a choice
  on that measure could at best give).

Every member steps on every sample whatever the choice (the choice only selects an output),
so a member held is the member alone: :func:`member_file` makes it an observer file of its
own (its matrices, the file's asymmetry identification), the same arithmetic bit for bit.
Beside the figures: the member the bank ends on, the member of lowest averaged NIS then, and
the NIS of the ``best`` member over that lowest one (1: the NIS would choose it; large: the
NIS points elsewhere). ``best`` far below ``bank`` with a ratio near 1 says the loss is the
choice; a ratio far from 1 that the NIS itself points away from the good member (the model
is what is wrong; then the ``fit:`` columns far above ``best`` say that no measure of how well
a member predicts the measurements finds it either); ``best`` near ``bank`` that no member
of the grid does better.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from design.paper import published_observer
from gateway.errors import DamperGatewayError
from gateway.observer import Observer, ObserverFile
from gateway.offline import ACCEL_RANGE_MPS2
from gateway.sim import Scenario, Simulation, load_scenario, scenario_from_mapping, simulate
from gateway.util.metrics import nrmse

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.accuracy
from bench.accuracy.heldout import draw_scenario, to_toml

DEFAULT_KINDS = ("combo-damper", "combo-all")


def member_file(observer_file: ObserverFile, k: int) -> ObserverFile:
    """Member ``k`` of a bank as an observer file of its own (no bank; the file's asymmetry
    identification and nominal parameters kept, which it runs on in the bank too): the
    output the bank gives while ``k`` is selected."""
    mats = observer_file.members[k][1]
    keep = {k: v for k, v in observer_file.adaptation.items() if k == "asymmetry"}
    return dataclasses.replace(
        observer_file,
        matrices=dict(mats),
        members=[],
        adaptation={"mode": "off", **keep},
    )


def member_runs(observer_file: ObserverFile, sim: Simulation) -> tuple[np.ndarray, np.ndarray]:
    """Every member of the bank held from the first sample: its force (K, samples) and its
    innovations νₖ = yₖ − C x̂ₖ⁻ (K, samples, 2), recovered exactly from the corrected state
    (x̂ = x̂⁻ + M ν, so y − C x̂ = (I − C M) ν); NaN for the noise probe, which has no model
    of the motion (its unsprung axis is left out: I − C M is singular)."""
    sensors = observer_file.adaptation.get("member_sensor") or [0] * len(observer_file.members)
    forces, innovations = [], []
    for k in range(len(observer_file.members)):
        force, states = Observer(member_file(observer_file, k)).run(sim.accel, sim.duty_cycle)
        forces.append(force)
        if sensors[k] < 0:
            innovations.append(np.full(sim.accel.shape, np.nan))
            continue
        m = observer_file.members[k][1]
        residual = sim.accel - states @ m["C"].T
        innovations.append(np.linalg.solve(np.eye(2) - m["C"] @ m["M"], residual.T).T)
    return np.array(forces), np.array(innovations)


def member_forces(observer_file: ObserverFile, sim: Simulation) -> np.ndarray:
    """The force of every member of the bank held from the first sample: (K, samples)."""
    return member_runs(observer_file, sim)[0]


#: the measures of fit :func:`fit_criteria` computes (lower: a better fit)
CRITERIA = ("nis", "likelihood", "pem")


def fit_criteria(
    observer_file: ObserverFile, innovations: np.ndarray, members: list[int]
) -> dict[str, np.ndarray]:
    """How well each of ``members`` predicts the measurements, over the given samples:

    - ``nis``: the mean normalized innovation squared, mean νᵀ S⁻¹ ν (what the bank averages);
    - ``likelihood``: minus twice the Gaussian log-likelihood per sample, up to a constant,
      mean νᵀ S⁻¹ ν + log det S (the NIS alone favours a member of larger S);
    - ``pem``: the prediction-error criterion log det( mean ν νᵀ ), which needs no noise model
      (consistent for any innovation covariance).
    """
    S = np.array([observer_file.members[k][1]["S"] for k in members])
    nu = innovations[members]
    nis = np.einsum("kti,kij,ktj->k", nu, np.linalg.inv(S), nu) / nu.shape[1]
    cov = np.einsum("kti,ktj->kij", nu, nu) / nu.shape[1]
    return {
        "nis": nis,
        "likelihood": nis + np.linalg.slogdet(S)[1],
        "pem": np.linalg.slogdet(cov)[1],
    }


def label(observer_file: ObserverFile, k: int) -> str:
    """Member ``k`` as ``ms × a, c0 × b`` relative to the file's nominal parameters, and its
    sensor hypothesis when it is not the ideal sensor's."""
    p, nominal = observer_file.members[k][0], observer_file.parameters
    text = f"({p.ms / nominal.ms:.2f}, {p.c0 / nominal.c0:.2f})"
    sensors = observer_file.adaptation.get("member_sensor")
    if sensors and sensors[k] > 0:
        s = observer_file.adaptation["sensors"][sensors[k]]
        text += f" {s['cutoff_hz']:g} Hz/{s['order']}"
    elif sensors and sensors[k] < 0:
        text += " probe"
    return text


def diagnose(sc: Scenario, ours: ObserverFile, paper: ObserverFile) -> dict[str, Any]:
    """One scenario: the figures of the module docstring."""
    sim = simulate(sc)
    obs = Observer(ours)
    force, _ = obs.run(sim.accel, sim.duty_cycle)
    state = obs.snapshot()
    assert state.bank is not None  # main() refuses a file without a bank
    nis = np.asarray(state.nis)
    sensors = ours.adaptation.get("member_sensor") or [0] * len(ours.members)
    ideal = [k for k, s in enumerate(sensors) if s == 0]
    modelled = [k for k, s in enumerate(sensors) if s >= 0]
    forces, innovations = member_runs(ours, sim)
    score = [nrmse(f, sim.force_n, sim.time_s) for f in forces]
    best = min(modelled, key=score.__getitem__)
    nominal = next(k for k in ideal if ours.members[k][0] == ours.parameters)
    true = sc.parameters
    nearest = min(
        ideal,
        key=lambda k: (
            math.log(ours.members[k][0].ms / true.ms) ** 2
            + math.log(ours.members[k][0].c0 / true.c0) ** 2
        ),
    )
    sel = int(state.bank[0])
    group = [k for k in modelled if sensors[k] == sensors[sel]]
    lowest = min(group, key=lambda k: float(nis[k]))
    # within the selected sensor hypothesis, as the bank chooses: a low-passed member fits
    # a lag-free sensor's measurements as well or better (design.hypotheses), so no fit
    # tells the hypotheses apart
    after = sim.time_s >= sim.time_s[0] + 0.5  # the samples nrmse scores
    fit = fit_criteria(ours, innovations[:, after], group)
    by_fit = {c: group[int(np.argmin(v))] for c, v in fit.items()}
    return {
        "scenario": sc.name,
        "effects": list(sc.effects()),
        "true_ms_ratio": true.ms / ours.parameters.ms,
        "true_c0_ratio": true.c0 / ours.parameters.c0,
        "true_fc_ratio": true.fc / ours.parameters.fc,
        "nrmse": {
            "bank": nrmse(force, sim.force_n, sim.time_s),
            "paper": nrmse(
                Observer(paper).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s
            ),
            "nominal": score[nominal],
            "best": score[best],
            "true": score[nearest],
            **{f"fit:{c}": score[k] for c, k in by_fit.items()},
        },
        "fit_members": {c: label(ours, k) for c, k in by_fit.items()},
        "selected": label(ours, sel),
        "best_member": label(ours, best),
        "true_member": label(ours, nearest),
        "lowest_nis_member": label(ours, lowest),
        "best_nis_over_lowest": float(nis[best] / nis[lowest]),
    }


def heldout_scenarios(seed: int, kinds: list[str], n: int) -> list[Scenario]:
    """The first ``n`` cases of each kind ``bench/accuracy/heldout.py --seed`` draws (redrawn, as it
    does, while the accelerations leave the accelerometer's range)."""
    out = []
    lo, hi = ACCEL_RANGE_MPS2
    for kind in kinds:
        for i in range(n):
            for attempt in range(20):
                text = to_toml(draw_scenario(seed, kind, i, attempt))
                sc = scenario_from_mapping(tomllib.loads(text), source=f"{kind} {i}")
                accel = simulate(sc).accel
                if lo <= accel.min() and accel.max() <= hi:
                    out.append(sc)
                    break
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help="scenario files or shipped names")
    ap.add_argument("--observer", help="observer file under test (default: the shipped one)")
    ap.add_argument("--heldout", type=int, metavar="SEED", help="held-out cases of this seed")
    ap.add_argument("--kinds", default=",".join(DEFAULT_KINDS), help="held-out kinds")
    ap.add_argument("-n", type=int, default=10, help="held-out cases per kind")
    ap.add_argument("--json", metavar="OUT.json", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    try:
        ours = ObserverFile.load(args.observer)
        cases = [load_scenario(s) for s in args.scenarios]
    except DamperGatewayError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not ours.members:
        print(
            f"error: {args.observer or 'the observer file'} has no adaptation bank", file=sys.stderr
        )
        return 2
    paper = published_observer(ours.sample_rate_hz, ours.parameters)
    if args.heldout is not None:
        cases += heldout_scenarios(args.heldout, args.kinds.split(","), args.n)
    if not cases:
        ap.error("no scenario: give scenario files or --heldout SEED")
    print(
        f"{'scenario':30s} {'true ms, c0':>12s} | {'bank':>6s} {'paper':>6s} {'nomin.':>6s} "
        f"{'best':>6s} {'true':>6s} | selected; best; lowest NIS (best's NIS / lowest)"
    )
    rows = []
    for sc in cases:
        r = diagnose(sc, ours, paper)
        rows.append(r)
        e = r["nrmse"]
        print(
            f"{r['scenario'][-30:]:30s} ({r['true_ms_ratio']:.2f}, {r['true_c0_ratio']:.2f}) | "
            f"{e['bank']:.4f} {e['paper']:.4f} {e['nominal']:.4f} {e['best']:.4f} "
            f"{e['true']:.4f} | {r['selected']}; {r['best_member']}; "
            f"{r['lowest_nis_member']} ({r['best_nis_over_lowest']:.2f})",
            flush=True,
        )
        print(
            f"{'':30s} {'best fit':>12s} | "
            + "; ".join(f"{c} {e['fit:' + c]:.4f} {r['fit_members'][c]}" for c in CRITERIA)
        )
    for key in ("bank", "paper", "nominal", "best", "true", *(f"fit:{c}" for c in CRITERIA)):
        v = np.array([r["nrmse"][key] for r in rows])
        p = np.array([r["nrmse"]["paper"] for r in rows])
        print(
            f"{key:8s} median {np.median(v):.4f}, worst {v.max():.4f}, "
            f"≤ 0.0234 and ≤ the paper's L: {int(np.sum((v <= 0.0234) & (v <= p)))} of {len(v)}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
