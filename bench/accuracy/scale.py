"""The design at every scale, and "never worse than the accelerometers".

    python bench/accuracy/scale.py [--before] [--duration S] [VEHICLE ...]

For each vehicle (the paper's 1/5-scale bench, configs/car-passenger.toml,
configs/car-stiff.toml, configs/suv.toml) the observer is designed with the defaults
derived from its parameters (``design.defaults``; ``--before``: also with the bench's
fixed defaults, as the design had them before they were derived) and run on three plants
around the design model, ISO 8608 C at 20 m/s with the duty cycle switching at random
over [0, 1] (the road at the derived road scale): ``model`` (the design model itself),
``fc -30 %`` (the real damper's controllable force 30 % below the model's) and ``dahl``
(a Dahl hysteresis the model lacks, 20 % of fc built up over 1 mm × the length scale).

Printed: synthesis time and verification, then the force NRMSE (rms(F̂ − F)/(max F −
min F) after 0.5 s) of

* ``observer``: the designed observer's estimate;
* ``kinematic``: ``F_kin = −ms·(z̈s − b̂s) − ks·x̂1 + d̂``, the force the sprung mass's
  equation gives from the measured acceleration, with the observer's own deflection,
  offset and body-force estimates (``ms z̈s = −ks x1 − Fd + d`` in this model);
* ``model only``: the paper's damper model driven by the *true* kinematics and duty cycle
  (``k0 x1 + c0 ẋ1 + Fer``, ``τ Ḟer + Fer = fc u tanh(k1 x1 + c1 ẋ1)``, exact per sample).

Exit status 1 when a full-scale vehicle's derived design is worse than the kinematic
estimate on any plant. The bench keeps its defaults (those of the shipped observer, which
trusts the bench's model: a damper unlike it costs there, pass ``--er-psd`` to trade).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from design.defaults import VehicleFiles, derive_defaults, read_parameter_files
from design.spec import DesignSpec
from design.synthesize import design
from gateway.model import Parameters
from gateway.observer import Observer, ObserverFile
from gateway.sim import Simulation, simulate
from gateway.sim.scenario_file import scenario_from_mapping
from gateway.util.metrics import nrmse

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
VEHICLES = {
    "bench": None,
    "passenger": CONFIGS / "car-passenger.toml",
    "stiff": CONFIGS / "car-stiff.toml",
    "suv": CONFIGS / "suv.toml",
}


def vehicle(name: str) -> VehicleFiles:
    path = VEHICLES[name]
    return VehicleFiles() if path is None else read_parameter_files([path])


def derived_spec(files: VehicleFiles) -> DesignSpec:
    """The design the CLI makes from these parameter files with every default."""
    return DesignSpec(
        parameters=files.parameters, **{d.name: d.value for d in derive_defaults(files)}
    )


def scenarios(p: Parameters, road_scale: float, duration_s: float) -> dict[str, Any]:
    """The three plants, as scenarios: the model's, fc − 30 %, a Dahl hysteresis."""
    length = (p.ms / Parameters().ms) ** (1.0 / 3.0)  # the length scale against the bench

    def scenario(extra: dict) -> Any:
        data = {
            "name": "scale",
            "duration_s": duration_s,
            "sample_rate_hz": 1000.0,
            "noise_rms_mps2": 0.05,
            "seed": 7,
            "road": {"kind": "iso8608", "class": "C", "speed_mps": 20.0, "scale": road_scale},
            "duty": {"kind": "switching", "low": 0.0, "high": 1.0, "mean_dwell_s": 0.5},
            "parameters": p.as_dict(),
            **extra,
        }
        return scenario_from_mapping(data)

    dahl = {
        "hysteresis": "dahl",
        "hysteresis_force_n": 0.2 * p.fc,
        "hysteresis_deflection_m": 0.001 * length,
    }
    return {
        "model": scenario({}),
        "fc -30 %": scenario({"plant": {"relative": {"fc": -0.3}}}),
        "dahl": scenario({"damper": dahl}),
    }


def model_only(p: Parameters, sim: Simulation) -> np.ndarray:
    """The damper model's force from the true kinematics and the duty cycle applied."""
    x = sim.states
    v = x[:, 1] - x[:, 3]
    u = sim.duty_applied if sim.duty_applied is not None else sim.duty_cycle
    dt = float(np.median(np.diff(sim.time_s)))
    a = math.exp(-dt / p.tau)
    target = p.fc * u * np.tanh(p.k1 * x[:, 0] + p.c1 * v)
    fer = np.empty(len(v))
    f = 0.0
    for k, tk in enumerate(target):
        fer[k] = f
        f = a * f + (1 - a) * tk
    return p.k0 * x[:, 0] + p.c0 * v + fer


def kinematic(obs: ObserverFile, p: Parameters, sim: Simulation, states: np.ndarray) -> np.ndarray:
    """``−ms·(z̈s − b̂s) − ks·x̂1 + d̂`` with the observer's own estimates."""
    names = obs.state_names
    b = (
        states[:, names.index("sprung_accel_offset_mps2")]
        if "sprung_accel_offset_mps2" in names
        else 0.0
    )
    d = states[:, names.index("body_force_n")] if "body_force_n" in names else 0.0
    return -p.ms * (sim.accel[:, 0] - b) - p.ks * states[:, 0] + d


def evaluate(spec: DesignSpec, sims: dict[str, Simulation]) -> dict[str, Any]:
    t0 = time.perf_counter()
    result = design(spec)
    seconds = time.perf_counter() - t0
    obs = result.observer
    p = spec.parameters
    rows = {}
    for name, sim in sims.items():
        force, states = Observer(obs).run(sim.accel, sim.duty_cycle)
        rows[name] = tuple(
            nrmse(f, sim.force_n, sim.time_s)
            for f in (force, kinematic(obs, p, sim, states), model_only(p, sim))
        )
    passed = result.verification is not None and result.verification.passed
    return {"seconds": seconds, "verified": passed, "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vehicles", nargs="*", metavar="VEHICLE", help=", ".join(VEHICLES))
    ap.add_argument("--before", action="store_true", help="also the bench's fixed defaults")
    ap.add_argument("--duration", type=float, default=10.0, metavar="S")
    args = ap.parse_args()
    unknown = sorted(set(args.vehicles) - set(VEHICLES))
    if unknown:
        ap.error(f"unknown vehicle {unknown[0]!r} (expected one of {', '.join(VEHICLES)})")
    worse = 0
    print(
        f"{'vehicle':10s} {'defaults':8s} {'design':>8s} {'verified':>8s}  {'plant':9s}"
        f" {'observer':>9s} {'kinematic':>9s} {'model only':>10s}"
    )
    for v in args.vehicles or VEHICLES:
        files = vehicle(v)
        after = derived_spec(files)
        sims = {
            k: simulate(s)
            for k, s in scenarios(files.parameters, after.road_scale, args.duration).items()
        }
        specs = {"derived": after}
        if args.before:
            specs = {"bench": replace(DesignSpec(), parameters=files.parameters), **specs}
        for label, spec in specs.items():
            r = evaluate(spec, sims)
            for i, (plant, (o, k, m)) in enumerate(r["rows"].items()):
                ok = "yes" if r["verified"] else "NO"
                head = f"{v:10s} {label:8s} {r['seconds']:7.2f}s {ok:>8s}" if i == 0 else " " * 36
                flag = "  worse than kinematic" if o > k else ""
                worse += label == "derived" and v != "bench" and o > k
                print(f"{head}  {plant:9s} {o:9.4f} {k:9.4f} {m:10.4f}{flag}")
    return 1 if worse else 0


if __name__ == "__main__":
    sys.exit(main())
