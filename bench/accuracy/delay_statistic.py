"""Can a common delay of both accelerometers be identified online, and what would knowing it
give? The statistic and the ceilings, measured with the shipped observer.

    python bench/accuracy/delay_statistic.py [--json OUT.json] [SCENARIO ...]

The duty cycle u is the one input that is not delayed: accelerometer samples d old are
those of the plant driven by u(t − d), so the observer's ER-force state tracks an ER force
that lags the model's, driven by x̂ and u(t). The statistic is the slope of that ER-force
residual on the model ER force's sensitivity to a shift of u::

    r = x̂_Fer − F_m,    F_m,ₖ₊₁ = α F_m,ₖ + (1 − α)·fc·uₖ·tanh(k1 x̂1 + c1 v̂)
    s = D / T,          Dₖ₊₁   = α Dₖ   + (1 − α)·fc·(uₖ − uₖ₋₁)·tanh(k1 x̂1 + c1 v̂)
    r ≈ −κ·d·s  ⇒  ℓ = −Σ s r̃ / Σ s²     (the shift the ER state took, in ms; r̃: r less
                                           its 0.3 s mean; samples after 0.5 s, |s| ≥ S_MIN)

printed with its standard error (blocks of ``BLOCK_S``, each a cluster: r̃ and s are
correlated over the ER lag τ) and the correlation of r̃ and s. For each case with a sensor
delay it also prints what a compensation could reach at best, knowing the true d:

- ``F̂+dḞ``: the estimate predicted d forward with the model's own derivative at x̂ (the
  force row on ẋ̂, the ER rate with uₖ): the cheapest compensation;
- ``model``: the TRUE plant state of t − d propagated d forward through the nominal model
  with the known u (the road velocity over the last d unknown, so zero): the ceiling of
  every prediction from the delayed data, and of a design told the delay (for a delay of
  whole samples only: the true state is kept at the samples);
- ``road``: the same with the true road velocity of t − d held over d (what a road-velocity
  state would bring, were it known exactly);
- ``preview``: the same with the true road velocity over the last d (a road preview: what
  is left is the prediction's own discretization);

and, for each pure sensor-delay case, its *actuator twin*: the same road, seed and duty
cycle with the delay moved to the actuator (the damper applying u(t − d)), whose data are
those of the sensor case with the road d earlier, which no observer can tell from the
road it does not know.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from gateway.model import QuarterCar
from gateway.observer import Observer, ObserverFile
from gateway.sim import Scenario, Simulation, load_scenario, simulate
from gateway.util.metrics import nrmse
from gateway.util.progress import progress

S_MIN = 20.0  #: N/s: samples with |s| below this (no duty-cycle change) do not count
MEAN_S = 0.3  #: averaging time of the mean of r taken off (s)
SKIP_S = 0.5  #: the observer's start-up, left out (s)
BLOCK_S = 0.25  #: block length of the standard error (s): about one duty-cycle event
DEFAULT = (
    "iso-c-sensor-delay-1ms",
    "iso-d-sensor-delay-3ms",
    "iso-c-actuator-delay-2ms",
    "iso-d-actuator-delay-10ms",
    "iso-c",
    "iso-c-steps",
    "iso-d-switching",
    "iso-e-sweep",
    "sine",
    "iso-c-lowpass-150",
    "iso-d-lowpass-100-2nd",
    "iso-c-asymmetry",
    "iso-d-asymmetry-large",
    "iso-c-hysteresis-dahl",
    "iso-d-hysteresis-bouc-wen",
    "iso-c-off-nominal",
    "iso-d-vertex-light",
    "realistic",
    "iso-d-everything",
)


def actuator_twin(sc: Scenario) -> Scenario:
    """The scenario with its sensor delay moved to the actuator (same road, seed, u)."""
    d = sc.sensors.delay_s[0]
    return dataclasses.replace(
        sc,
        name=f"{sc.name} → actuator",
        sensors=dataclasses.replace(sc.sensors, delay_s=(0.0, 0.0)),
        actuator_delay_s=d,
    )


def statistic(ob: ObserverFile, X: np.ndarray, u: np.ndarray) -> dict[str, float]:
    """ℓ (ms), its standard error (ms) and corr(r̃, s) from the observer's estimates X."""
    p, T = ob.parameters, ob.sample_time_s
    alpha = math.exp(-T / p.tau)
    b = (1.0 - alpha) * p.fc
    th = np.tanh(p.k1 * X[:, 0] + p.c1 * (X[:, 1] - X[:, 3]))
    n = len(u)
    fm, D = np.empty(n), np.empty(n)
    f = d = 0.0
    du = np.diff(u, prepend=u[0])
    drives = zip((b * u * th).tolist(), (b * du * th).tolist(), strict=True)
    for k, (drive, shift) in enumerate(drives):
        fm[k], D[k] = f, d
        f, d = alpha * f + drive, alpha * d + shift
    r, s = X[:, 4] - fm, D / T
    beta, mean, rm = min(1.0, T / MEAN_S), 0.0, np.empty(n)
    for k, rk in enumerate(r.tolist()):  # the causal mean, as an online estimator has it
        mean += beta * (rk - mean)
        rm[k] = mean
    rt = r - rm
    keep = (np.arange(n) * T >= SKIP_S) & (np.abs(s) >= S_MIN)
    if keep.sum() < 10:
        return {"lag_ms": float("nan"), "se_ms": float("nan"), "corr": float("nan"), "n": 0}
    ss, rr = s[keep], rt[keep]
    g = float(ss @ rr / (ss @ ss))
    blocks = (np.flatnonzero(keep) * T // BLOCK_S).astype(int)
    score = np.bincount(blocks, ss * (rr - g * ss))  # each block's Σ s e
    se = float(np.sqrt(score @ score) / (ss @ ss))
    corr = float(ss @ rr / math.sqrt((ss @ ss) * (rr @ rr)))
    return {"lag_ms": -1e3 * g, "se_ms": 1e3 * se, "corr": corr, "n": int(keep.sum())}


def predicted(ob: ObserverFile, F: np.ndarray, X: np.ndarray, u: np.ndarray, d: float):
    """F̂ + d·Ḟ, Ḟ the model's derivative at x̂ (with the body force x̂5 on the sprung mass)."""
    p = ob.parameters
    v, fer = X[:, 1] - X[:, 3], X[:, 4]
    fd = p.k0 * X[:, 0] + p.c0 * v + fer
    rel = -(p.ks * X[:, 0] + fd) * (1 / p.ms + 1 / p.mus) + p.kt / p.mus * X[:, 2]
    if ob.state_names[5:6] == ("body_force_n",):
        rel = rel + X[:, 5] / p.ms
    th = np.tanh(p.k1 * X[:, 0] + p.c1 * v)
    rate = p.k0 * v + p.c0 * rel + (p.fc * u * th - fer) / p.tau
    return F + d * rate


def propagated(ob: ObserverFile, sim: Simulation, D: int, road: str) -> np.ndarray:
    """The true state of t − d propagated D samples through the nominal model, u known, the
    road velocity ``road``: ``"none"`` (zero), ``"held"`` (the true one of t − d, held),
    ``"true"`` (the true one at every sample)."""
    qc = QuarterCar(ob.parameters)
    Ad, Bd, Ed = qc.discretize(ob.sample_time_s)
    G, n, u = qc.Gamma[0], len(sim.duty_cycle), sim.duty_cycle
    x = np.r_[np.repeat(sim.states[:1, :5], D, 0), sim.states[: n - D, :5]]
    velocity = np.gradient(sim.road_m, ob.sample_time_s)
    for j in range(D):
        uj = np.r_[np.zeros(D - j), u[: n - (D - j)]]  # u at k − D + j
        i = D if road == "held" else D - j
        vr = np.zeros(n) if road == "none" else np.r_[np.zeros(i), velocity[: n - i]]
        x = x @ Ad.T + np.outer(uj * np.tanh(x @ G), Bd[:, 0]) + np.outer(vr, Ed[:, 0])
    return x @ qc.H[0]


def evaluate(ob: ObserverFile, sc: Scenario) -> dict:
    sim = simulate(sc)
    F, X = Observer(ob).run(sim.accel, sim.duty_cycle)
    truth, t = sim.force_n, sim.time_s
    row: dict = {
        "scenario": sc.name,
        "sensor_delay_ms": 1e3 * sc.sensors.delay_s[0],
        "actuator_delay_ms": 1e3 * sc.actuator_delay_s,
        "nrmse": nrmse(F, truth, t),
        **statistic(ob, X, sim.duty_cycle),
    }
    d = sc.sensors.delay_s[0]
    if d > 0:
        D = d / ob.sample_time_s
        whole = abs(D - round(D)) < 1e-9  # the true state of t − d is a sample's
        nan = float("nan")
        row["oracle"] = {
            "F̂+dḞ": nrmse(predicted(ob, F, X, sim.duty_cycle, d), truth, t),
            **{
                key: nrmse(propagated(ob, sim, round(D), road), truth, t) if whole else nan
                for key, road in (("model", "none"), ("road", "held"), ("preview", "true"))
            },
        }
    return row


def _fmt(value: float, spec: str) -> str:
    """A figure, or a dash where there is none (no duty-cycle change: nothing to fit)."""
    width = int(spec.strip("+").split(".")[0])
    return format(value, spec) if math.isfinite(value) else "–".rjust(width)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help="scenario files or shipped names")
    ap.add_argument("--observer", help="observer file (default: the shipped one)")
    ap.add_argument("--json", metavar="OUT.json", help="also write the figures as JSON")
    args = ap.parse_args()
    ob = ObserverFile.load(args.observer)
    cases: list[Scenario] = []
    for name in args.scenarios or DEFAULT:
        sc = load_scenario(name)
        cases.append(sc)
        pure = dataclasses.replace(sc.sensors, delay_s=(0.0, 0.0)).ideal  # the delay alone
        if sc.sensors.delay_s[0] > 0 and sc.actuator_delay_s == 0 and pure:
            cases.append(actuator_twin(sc))
    rows = [evaluate(ob, sc) for sc in progress(cases, desc="delay", unit="case")]
    print(
        f"{'scenario':34s} {'sensor':>6s} {'act.':>5s} {'NRMSE':>7s} {'ℓ ms':>7s} {'± se':>6s} "
        f"{'corr':>6s} | known d: {'F̂+dḞ':>7s} {'model':>7s} {'road':>7s} {'preview':>7s}"
    )
    for r in rows:
        o = r.get("oracle")
        keys = ("F̂+dḞ", "model", "road", "preview")
        tail = "" if o is None else " ".join(_fmt(o[k], "7.4f") for k in keys)
        print(
            f"{r['scenario']:34s} {r['sensor_delay_ms']:6.1f} {r['actuator_delay_ms']:5.1f} "
            f"{r['nrmse']:7.4f} {_fmt(r['lag_ms'], '+7.3f')} {_fmt(r['se_ms'], '6.3f')} "
            f"{_fmt(r['corr'], '+6.2f')} | "
            f"{'':9s}{tail}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, ensure_ascii=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
