"""A held-out evaluation of an observer, as an outside scorer would run it: scenarios the
project does not ship, generated from a seed, scored through ``damper-gateway estimate``.

    python bench/accuracy/heldout.py [--seed S] [-n N | --quick] [--kinds K,…] [--observer FILE]
                            [--json OUT.json] [--save-failing DIR]

For each effect kind, N scenarios are drawn (:func:`draw_scenario`; scenario ``i`` of a kind
depends only on the seed, the kind and ``i``, so ``--quick`` runs the first two of the full
run): a new ISO 8608 road (class B – E, 10 – 30 m/s, a road seed the shipped scenarios do
not use, 1/5 scale), a duty-cycle pattern over [0, 1] (random switching, random steps or
a triangle sweep) and the kind's effect at a level drawn within its stated range:

==================  =====================================================================
``none``            the model's own plant (nominal parameters), the reference
``offset``          constant offsets of ±0.05 – 0.3 m/s² on each axis
``drift``           random-walk offsets, 0.003 – 0.06 m/s²/√s per axis (shipped: 0.005, 0.02)
``low-pass-1``      both sensors first-order, 100 Hz – 4 kHz (1/f uniform)
``low-pass-2``      both sensors second-order Butterworth, 100 – 200 Hz
``actuator-delay``  0 – 10 ms
``asymmetry``       c0 × (1 ± a) in rebound / compression, a = 0.1 – 0.5, either way
``dahl``            Dahl hysteresis, weak (≈ 2 N over 1 mm) and strong (≈ 5 N over 2 mm)
``bouc-wen``        Bouc–Wen hysteresis at the same two strengths, β + γ = 1, n ∈ {1, 2}
``vertex``          a Table 2 vertex (index 0 … 1023)
``draw``            a uniform random plant in the Table 2 box
``combo-sensors``   offsets, drift, a first-order 100 – 1000 Hz sensor, an actuator delay
``combo-damper``    asymmetry, hysteresis (Dahl or Bouc–Wen) and a random plant
``combo-all``       offsets, a low-pass (either order), an actuator delay, asymmetry,
                    hysteresis and a vertex or a random plant
``sensor-delay``    a sensor transport delay of 0 – 3 ms: a known limit, reported apart
==================  =====================================================================

A scenario whose measurements leave the accelerometer's range (the DBC's ±163.84 m/s²,
which ``estimate`` refuses: ISO E at 1/5 scale reaches it from about 15 m/s, the wheel's
acceleration) cannot be measured by the sensor; it is drawn again (road, speed and all,
``attempt`` 1, 2, …) and the rejected draws are counted in the report.

Each scenario is written as TOML text and loaded back through
:func:`gateway.sim.scenario_file.scenario_from_mapping` (what is run is what the TOML says),
simulated with :func:`gateway.sim.plant.simulate` (the plant ``damper-gateway simulate`` runs),
and its measurements are written as the documented ``estimate`` CSV (``time_s``,
``sprung_accel_mps2``, ``unsprung_accel_mps2``, ``duty_cycle``; 17 significant digits, so
the file holds the simulated floats exactly; no truth column). ``damper-gateway estimate``
runs on it in a subprocess with the default observer (``--observer`` another), one at a
time. The figures are the force NRMSE of the CLI's output against the simulated truth
after 0.5 s (:func:`gateway.util.metrics.nrmse`) and the paper's published gain on the same
samples (``design.paper.published_observer``, as ``bench/accuracy/accuracy.py`` runs it), with
``bench/accuracy/accuracy.py``'s targets: ≤ 0.0234 and no worse than the paper's gain. Beside them,
in-process and for diagnosis only, the observer file's nominal gain alone (its adaptation
bank dropped: what the bank's choice costs or gains) and the parameters the bank ended on.

Every case also checks the CLI against the in-process :class:`gateway.observer.estimator.Observer`
on the same samples: ``estimate`` writes 9 significant digits, so the check is that every
output value is the in-process one to within 1e-9 N beyond that rounding (half a unit of
the ninth digit), and that the time column is the input's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from design.paper import published_observer
from gateway.observer import Observer, ObserverFile
from gateway.offline import ACCEL_RANGE_MPS2
from gateway.sim import Scenario, Simulation, scenario_from_mapping, simulate
from gateway.util.metrics import nrmse
from gateway.util.progress import progress

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.accuracy
from bench.accuracy.accuracy import PAPER_BEST, group, offset_error

DURATION_S = 10.0  #: as the shipped effect scenarios
SAMPLE_RATE_HZ = 1000.0
NOISE_RMS_MPS2 = 0.05  #: the design's sensor noise (a quieter sensor is another limit)
AGREEMENT_N = 1e-9  #: CLI against the in-process observer, beyond the 9-digit rounding
CSV_DIGITS = 9  #: significant digits ``estimate`` writes
INPUT_COLUMNS = ("time_s", "sprung_accel_mps2", "unsprung_accel_mps2", "duty_cycle")
KNOWN_LIMITS = ("sensor-delay",)  #: kinds reported apart, not counted against the targets

MAX_ATTEMPTS = 5  #: draws of a case whose measurements leave the sensor's range
Draw = Callable[[np.random.Generator, int], dict[str, dict[str, Any]]]


# ----------------------------------------------------------------------------- drawing
def _r(x: float, digits: int = 4) -> float:
    """A drawn level rounded to ``digits`` significant digits: the TOML says it exactly."""
    return float(f"{x:.{digits}g}")


def _signed(rng: np.random.Generator, lo: float, hi: float) -> float:
    return _r(float(rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi)))


def _offsets(rng: np.random.Generator) -> list[float]:
    return [_signed(rng, 0.05, 0.3), _signed(rng, 0.05, 0.3)]


def _drift(rng: np.random.Generator) -> list[float]:
    return [_r(math.exp(rng.uniform(math.log(0.003), math.log(0.06)))) for _ in range(2)]


def _first_order(rng: np.random.Generator, top_hz: float = 4000.0) -> dict[str, Any]:
    return {"cutoff_hz": _r(100.0 / rng.uniform(100.0 / top_hz, 1.0)), "order": 1}


def _second_order(rng: np.random.Generator) -> dict[str, Any]:
    return {"cutoff_hz": _r(rng.uniform(100.0, 200.0)), "order": 2}


def _asymmetry(rng: np.random.Generator) -> dict[str, Any]:
    a = rng.uniform(0.1, 0.5)
    up, down = (1 + a, 1 - a) if rng.random() < 0.5 else (1 - a, 1 + a)
    return {"rebound": _r(up), "compression": _r(down)}


def _hysteresis(rng: np.random.Generator, kind: str, strong: bool) -> dict[str, Any]:
    """Weak ≈ 2 N over 1 mm, strong ≈ 5 N over 2 mm (the shipped levels), ±25 %."""
    fh, delta = (5.0, 2e-3) if strong else (2.0, 1e-3)
    out: dict[str, Any] = {
        "hysteresis": kind,
        "hysteresis_force_n": _r(fh * rng.uniform(0.75, 1.25), 3),
        "hysteresis_deflection_m": _r(delta * rng.uniform(0.75, 1.25), 3),
    }
    if kind == "bouc-wen":
        beta = _r(rng.uniform(0.5, 0.9), 3)
        out |= {
            "hysteresis_beta": beta,
            "hysteresis_gamma": _r(1.0 - beta, 3),
            "hysteresis_exponent": float(rng.choice((1.0, 2.0))),
        }
    return out


def _plant(rng: np.random.Generator, how: str) -> dict[str, Any]:
    if how == "vertex":
        return {"vertex": int(rng.integers(0, 1024))}
    return {"draw": int(rng.integers(1000, 2**31))}


def _combo_sensors(rng: np.random.Generator, i: int) -> dict[str, dict[str, Any]]:
    return {
        "sensors": {"offset_mps2": _offsets(rng), "drift_mps2_per_sqrt_s": _drift(rng)}
        | _first_order(rng, 1000.0),
        "actuator": {"delay_ms": _r(rng.uniform(0.0, 10.0), 3)},
    }


def _combo_damper(rng: np.random.Generator, i: int) -> dict[str, dict[str, Any]]:
    kind = "dahl" if rng.random() < 0.5 else "bouc-wen"
    return {
        "damper": _asymmetry(rng) | _hysteresis(rng, kind, strong=bool(i % 2)),
        "plant": _plant(rng, "draw"),
    }


def _combo_all(rng: np.random.Generator, i: int) -> dict[str, dict[str, Any]]:
    lp = _first_order(rng, 1000.0) if rng.random() < 0.5 else _second_order(rng)
    kind = "dahl" if rng.random() < 0.5 else "bouc-wen"
    return {
        "sensors": {"offset_mps2": _offsets(rng)} | lp,
        "actuator": {"delay_ms": _r(rng.uniform(0.0, 10.0), 3)},
        "damper": _asymmetry(rng) | _hysteresis(rng, kind, strong=bool(i % 2)),
        "plant": _plant(rng, "vertex" if rng.random() < 0.5 else "draw"),
    }


#: Effect kind → its tables, drawn from (rng, index within the kind).
KINDS: dict[str, Draw] = {
    "none": lambda rng, i: {},
    "offset": lambda rng, i: {"sensors": {"offset_mps2": _offsets(rng)}},
    "drift": lambda rng, i: {"sensors": {"drift_mps2_per_sqrt_s": _drift(rng)}},
    "low-pass-1": lambda rng, i: {"sensors": _first_order(rng)},
    "low-pass-2": lambda rng, i: {"sensors": _second_order(rng)},
    "actuator-delay": lambda rng, i: {"actuator": {"delay_ms": _r(rng.uniform(0.0, 10.0), 3)}},
    "asymmetry": lambda rng, i: {"damper": _asymmetry(rng)},
    "dahl": lambda rng, i: {"damper": _hysteresis(rng, "dahl", strong=bool(i % 2))},
    "bouc-wen": lambda rng, i: {"damper": _hysteresis(rng, "bouc-wen", strong=bool(i % 2))},
    "vertex": lambda rng, i: {"plant": _plant(rng, "vertex")},
    "draw": lambda rng, i: {"plant": _plant(rng, "draw")},
    "combo-sensors": _combo_sensors,
    "combo-damper": _combo_damper,
    "combo-all": _combo_all,
    "sensor-delay": lambda rng, i: {"sensors": {"delay_ms": _r(rng.uniform(0.0, 3.0), 3)}},
}


def _duty(rng: np.random.Generator) -> dict[str, Any]:
    """u over [0, 1]: random switching, random steps (0 and 1 among them) or a sweep."""
    pattern = rng.choice(("switching", "steps", "sweep"))
    if pattern == "switching":
        return {
            "kind": "switching",
            "low": 0.0,
            "high": 1.0,
            "mean_dwell_s": _r(rng.uniform(0.05, 1.0), 3),
            "seed": int(rng.integers(1000, 2**31)),
        }
    if pattern == "steps":
        times = np.cumsum(rng.uniform(0.3, 2.0, 16))
        times = np.r_[0.0, times[times < DURATION_S]]
        values = rng.choice((0.0, 1.0, -1.0), len(times), p=(0.2, 0.2, 0.6))
        values = np.where(values < 0, rng.uniform(0.0, 1.0, len(times)), values)
        return {
            "kind": "steps",
            "times_s": [_r(t) for t in times],
            "values": [_r(v, 3) for v in values],
        }
    return {"kind": "sweep", "low": 0.0, "high": 1.0, "period_s": _r(rng.uniform(0.5, 8.0), 3)}


def draw_scenario(seed: int, kind: str, index: int, attempt: int = 0) -> dict[str, Any]:
    """Held-out scenario ``index`` of ``kind``: a scenario table (as TOML reads it).

    Its random stream is ``(seed, kind's position in KINDS, index, attempt)``: the same
    scenario whatever N and whichever other kinds run.
    """
    rng = np.random.default_rng([seed, list(KINDS).index(kind), index, attempt])
    road_class = str(rng.choice(list("BCDE")))
    speed = rng.uniform(5.0, 12.0) if road_class == "E" else rng.uniform(10.0, 30.0)
    data: dict[str, Any] = {
        "name": f"heldout-{seed}-{kind}-{index}" + (f"-{attempt}" if attempt else ""),
        "duration_s": DURATION_S,
        "sample_rate_hz": SAMPLE_RATE_HZ,
        "noise_rms_mps2": NOISE_RMS_MPS2,
        "seed": int(rng.integers(1000, 2**31)),
        "road": {
            "kind": "iso8608",
            "class": road_class,
            "speed_mps": _r(speed, 3),
            "scale": 0.2,
            "seed": int(rng.integers(1000, 2**31)),
        },
        "duty": _duty(rng),
    }
    data |= KINDS[kind](rng, index)
    return data


# ----------------------------------------------------------------------------- TOML
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {v!r}")


def to_toml(data: Mapping[str, Any]) -> str:
    """A scenario table as TOML text (scalars and lists, one level of tables)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]", *(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())]
    return "\n".join(lines) + "\n"


def describe(data: Mapping[str, Any]) -> str:
    """One line: road, duty cycle and the effect tables' keys."""
    road, duty = data["road"], data["duty"]
    u = {
        "switching": lambda: f"u switching {duty['mean_dwell_s']:g} s",
        "steps": lambda: f"u {len(duty['values'])} steps",
        "sweep": lambda: f"u sweep {duty['period_s']:g} s",
    }[duty["kind"]]()
    parts = [f"ISO {road['class']} {road['speed_mps']:g} m/s, {u}"]
    for table in ("sensors", "actuator", "damper", "plant"):
        if table in data:
            parts.append(
                f"{table} "
                + " ".join(
                    f"{k}={'/'.join(f'{x:g}' for x in v) if isinstance(v, list) else v}"
                    for k, v in data[table].items()
                )
            )
    return "; ".join(parts)


# ----------------------------------------------------------------------------- the CLI
def cli_command() -> list[str]:
    """``damper-gateway`` as installed beside this interpreter (else ``python -m gateway``)."""
    script = Path(sys.executable).parent / "damper-gateway"
    if script.exists():
        return [str(script)]
    found = shutil.which("damper-gateway")
    return [found] if found else [sys.executable, "-m", "gateway"]


def write_input(path: Path, sim: Simulation) -> None:
    """The documented ``estimate`` input: the four columns, 17 significant digits."""
    table = np.column_stack((sim.time_s, sim.accel[:, 0], sim.accel[:, 1], sim.duty_cycle))
    np.savetxt(path, table, fmt="%.17g", delimiter=",", header=",".join(INPUT_COLUMNS), comments="")


def run_cli(csv_in: Path, csv_out: Path, observer: str | None) -> tuple[dict[str, Any], np.ndarray]:
    """``damper-gateway estimate IN -o OUT --json``: its JSON and the output table."""
    cmd = [*cli_command(), "estimate", str(csv_in), "-o", str(csv_out), "--json"]
    if observer:
        cmd += ["--observer", observer]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(
            f"{' '.join(cmd)}: exit status {proc.returncode}: {proc.stderr.strip()[-2000:]}"
        )
    with csv_out.open(encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
    table = np.loadtxt(csv_out, delimiter=",", skiprows=1, ndmin=2)
    if header[:2] != ["time_s", "damper_force_n"] or table.shape[1] != len(header):
        raise RuntimeError(f"{csv_out}: unexpected estimate output header {header[:3]}")
    return json.loads(proc.stdout), table


def half_unit(x: np.ndarray, digits: int = CSV_DIGITS) -> np.ndarray:
    """Half a unit of the last of ``digits`` significant digits of each value."""
    a = np.abs(x)
    exp = np.floor(np.log10(np.where(a > 0, a, 1.0)))
    return np.where(a > 0, 0.5 * 10.0 ** (exp - (digits - 1)), 0.0)


def agreement(cli: np.ndarray, api: np.ndarray) -> tuple[float, float]:
    """max |CLI − API| and its largest excess over the 9-digit rounding (≤ 0 when exact)."""
    d = np.abs(cli - api)
    return float(d.max()), float((d - half_unit(api)).max())


# ----------------------------------------------------------------------------- one case
class OutOfRangeError(Exception):
    """The simulated measurements leave the accelerometer's range: not a measurable case."""


def evaluate(
    data: Mapping[str, Any],
    kind: str,
    ours: ObserverFile,
    paper: ObserverFile,
    workdir: Path,
    nominal: ObserverFile | None = None,
    observer_path: str | None = None,
) -> dict[str, Any]:
    """Simulate one scenario table, estimate through the CLI, score it, check the CLI."""
    t0 = time.perf_counter()
    text = to_toml(data)
    sc: Scenario = scenario_from_mapping(tomllib.loads(text), source=str(data["name"]))
    sim = simulate(sc)
    peak = float(np.abs(sim.accel).max())
    lo, hi = ACCEL_RANGE_MPS2
    if not (lo <= sim.accel.min() and sim.accel.max() <= hi):
        raise OutOfRangeError(f"{sc.name}: |acceleration| up to {peak:.1f} m/s² ({describe(data)})")
    csv_in, csv_out = workdir / f"{sc.name}.csv", workdir / f"{sc.name}-estimate.csv"
    write_input(csv_in, sim)
    report, table = run_cli(csv_in, csv_out, observer_path)
    api = Observer(ours)
    api_force, _ = api.run(sim.accel, sim.duty_cycle)
    adapted = api.health().parameters
    paper_force, _ = Observer(paper).run(sim.accel, sim.duty_cycle)
    cli_t, cli_force = table[:, 0], table[:, 1]
    if len(cli_force) != len(sim.time_s):
        raise RuntimeError(f"{csv_out}: {len(cli_force)} rows for {len(sim.time_s)} samples")
    agree_max, agree_excess = agreement(cli_force, api_force)
    _, t_excess = agreement(cli_t, sim.time_s)
    effects = sc.effects()
    row: dict[str, Any] = {
        "kind": kind,
        "scenario": sc.name,
        "description": describe(data),
        "effects": list(effects),
        "group": group(effects),
        "toml": text,
        "nrmse": nrmse(cli_force, sim.force_n, sim.time_s),
        "nrmse_api": nrmse(api_force, sim.force_n, sim.time_s),
        "paper": nrmse(paper_force, sim.force_n, sim.time_s),
        "adapted_ms_ratio": adapted["ms"] / ours.parameters.ms,
        "adapted_c0_ratio": adapted["c0"] / ours.parameters.c0,
        "true_ms_ratio": sc.parameters.ms / ours.parameters.ms,
        "true_c0_ratio": sc.parameters.c0 / ours.parameters.c0,
        "agreement_max_n": agree_max,
        "agreement_excess_n": agree_excess,
        "agrees": agree_excess <= AGREEMENT_N and t_excess <= 0.0,
        "cli_samples": report["samples"],
        "cli_bridged": report["bridged"],
        "force_span_n": float(np.ptp(sim.force_n)),
        "peak_accel_mps2": peak,
    }
    if nominal is not None:
        nominal_force, _ = Observer(nominal).run(sim.accel, sim.duty_cycle)
        row["nominal_gain"] = nrmse(nominal_force, sim.force_n, sim.time_s)
    if {"offset", "drift"} & set(effects):
        row["offset_error"] = offset_error(cli_force, sim)
    row["meets_target"] = row["nrmse"] <= PAPER_BEST
    row["beats_paper"] = row["nrmse"] <= row["paper"]
    row["seconds"] = time.perf_counter() - t0
    csv_in.unlink()
    csv_out.unlink()
    return row


# ----------------------------------------------------------------------------- summary
def summarize(rows: Iterable[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per kind: pass rates, medians, the worst case."""
    by_kind: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_kind.setdefault(r["kind"], []).append(r)
    out = {}
    for kind, rs in by_kind.items():
        worst = max(rs, key=lambda r: r["nrmse"])
        out[kind] = {
            "n": len(rs),
            "meets_target": sum(r["meets_target"] for r in rs),
            "beats_paper": sum(r["beats_paper"] for r in rs),
            "median": float(np.median([r["nrmse"] for r in rs])),
            "median_paper": float(np.median([r["paper"] for r in rs])),
            "median_nominal_gain": float(np.median([r.get("nominal_gain", np.nan) for r in rs])),
            "worst": worst["nrmse"],
            "worst_paper": worst["paper"],
            "worst_scenario": worst["scenario"],
            "worst_description": worst["description"],
            "agrees": all(r["agrees"] for r in rs),
            "agreement_max_n": max(r["agreement_max_n"] for r in rs),
            "known_limit": kind in KNOWN_LIMITS,
        }
    return out


def print_table(summary: Mapping[str, Mapping[str, Any]]) -> None:
    head = (
        f"{'kind':15s} {'n':>3s} {'≤0.0234':>8s} {'≤paper':>7s} {'median':>8s} "
        f"{'paper':>8s} {'nominal':>8s} {'worst':>8s} {'paper':>8s}  CLI=API  worst case"
    )
    for limits in (False, True):
        kinds = [k for k, s in summary.items() if s["known_limit"] == limits]
        if not kinds:
            continue
        print("known limit, reported apart:" if limits else head)
        for k in kinds:
            s = summary[k]
            print(
                f"{k:15s} {s['n']:3d} {s['meets_target']:>4d}/{s['n']:<3d} "
                f"{s['beats_paper']:>3d}/{s['n']:<3d} {s['median']:8.4f} {s['median_paper']:8.4f} "
                f"{s['median_nominal_gain']:8.4f} "
                f"{s['worst']:8.4f} {s['worst_paper']:8.4f}  {'yes' if s['agrees'] else 'NO':7s}  "
                f"{s['worst_scenario']}: {s['worst_description']}"
            )


def parse_args(argv: list[str] | None) -> tuple[argparse.Namespace, list[str], int]:
    """The arguments, the kinds chosen and the scenarios per kind."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2026, help="the held-out set's seed")
    ap.add_argument("-n", type=int, default=8, help="scenarios per kind (default 8)")
    ap.add_argument("--quick", action="store_true", help="2 scenarios per kind")
    ap.add_argument("--kinds", help=f"comma-separated kinds (default all: {', '.join(KINDS)})")
    ap.add_argument("--observer", help="observer file under test (default: the shipped one)")
    ap.add_argument("--json", metavar="OUT.json", help="also write every case as JSON")
    ap.add_argument(
        "--save-failing",
        metavar="DIR",
        help="write the TOML of every case that misses a target (known limits excepted)",
    )
    args = ap.parse_args(argv)
    kinds = args.kinds.split(",") if args.kinds else list(KINDS)
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        ap.error(f"unknown kind {unknown[0]!r} (expected one of {', '.join(KINDS)})")
    n = 2 if args.quick else args.n
    if n < 1:
        ap.error(f"-n {n}: expected at least 1")
    return args, kinds, n


def run_cases(
    args: argparse.Namespace,
    cases: list[tuple[str, int]],
    ours: ObserverFile,
    paper: ObserverFile,
    nominal: ObserverFile | None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[str]]:
    """Every case (kind, index), drawn again when it leaves the sensor's range: the rows, the
    command line's failures, the draws rejected."""
    rows: list[dict[str, Any]] = []
    failures: list[dict[str, Any]] = []
    rejected: list[str] = []
    with tempfile.TemporaryDirectory(prefix="heldout-") as tmp:
        for kind, i in progress(cases, desc="held-out", unit="case"):
            for attempt in range(MAX_ATTEMPTS):
                data = draw_scenario(args.seed, kind, i, attempt)
                try:
                    rows.append(
                        evaluate(data, kind, ours, paper, Path(tmp), nominal, args.observer)
                    )
                except OutOfRangeError as err:
                    rejected.append(str(err))
                    continue
                except RuntimeError as err:  # the CLI failed: a finding, keep going
                    failures.append({"kind": kind, "scenario": data["name"], "error": str(err)})
                    print(f"FAILED {data['name']}: {err}", file=sys.stderr)
                break
    return rows, failures, rejected


def print_report(
    rows: list[dict[str, Any]],
    missed: list[dict[str, Any]],
    rejected: list[str],
    elapsed: float,
) -> None:
    """The counts, the draws drawn again, the cases that miss a target."""
    scored = [r for r in rows if r["kind"] not in KNOWN_LIMITS]
    print(
        f"{len(rows)} cases in {elapsed:.0f} s; targets met (≤ {PAPER_BEST} and ≤ paper) on "
        f"{len(scored) - len(missed)} of {len(scored)} outside the known limits; "
        f"CLI = in-process observer on {sum(r['agrees'] for r in rows)} of {len(rows)} "
        f"(largest difference {max((r['agreement_max_n'] for r in rows), default=0.0):.2e} N, "
        f"the output's 9 digits)"
    )
    if rejected:
        print(f"{len(rejected)} draws left the accelerometer's range and were drawn again:")
        for line in rejected:
            print(f"  {line}")
    for r in sorted(missed, key=lambda r: -r["nrmse"]):
        bank = (
            f", nominal gain alone {r['nominal_gain']:.4f}; bank ends on ms ×"
            f"{r['adapted_ms_ratio']:.2f} c0 ×{r['adapted_c0_ratio']:.2f}, true ×"
            f"{r['true_ms_ratio']:.2f} ×{r['true_c0_ratio']:.2f}"
            if "nominal_gain" in r
            else ""
        )
        print(
            f"  miss {r['scenario']}: {r['nrmse']:.4f} (paper {r['paper']:.4f}{bank}) "
            f"{r['description']}"
        )


def save_failing(out: Path, missed: list[dict[str, Any]], seed: int, ours: ObserverFile) -> None:
    """The TOML of every case that misses a target, with a header line of its figures."""
    out.mkdir(parents=True, exist_ok=True)
    for r in missed:
        head = (
            f"# held-out case (bench/accuracy/heldout.py --seed {seed}): force NRMSE "
            f"{r['nrmse']:.4f}, paper's L {r['paper']:.4f}, observer {ours.sha256[:12]}\n"
        )
        (out / f"{r['scenario']}.toml").write_text(head + r["toml"], encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    args, kinds, n = parse_args(argv)
    ours = ObserverFile.load(args.observer)
    paper = published_observer(ours.sample_rate_hz, ours.parameters)
    nominal = (
        dataclasses.replace(ours, members=[], adaptation={"mode": "off"}) if ours.members else None
    )
    print(
        f"held-out seed {args.seed}, {n} per kind, {len(kinds)} kinds; observer "
        f"{ours.method} ({ours.sha256[:12]}) through {' '.join(cli_command())} estimate, "
        f"against the paper's published L, at {ours.sample_rate_hz:g} Hz",
        flush=True,
    )
    cases = [(k, i) for k in kinds for i in range(n)]
    t0 = time.perf_counter()
    rows, failures, rejected = run_cases(args, cases, ours, paper, nominal)
    elapsed = time.perf_counter() - t0
    summary = summarize(rows)
    print_table(summary)
    missed = [
        r
        for r in rows
        if r["kind"] not in KNOWN_LIMITS and not (r["meets_target"] and r["beats_paper"])
    ]
    print_report(rows, missed, rejected, elapsed)
    if args.save_failing:
        save_failing(Path(args.save_failing), missed, args.seed, ours)
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "seed": args.seed,
                    "per_kind": n,
                    "observer": ours.sha256,
                    "targets": {"paper_best": PAPER_BEST, "agreement_n": AGREEMENT_N},
                    "seconds": elapsed,
                    "summary": summary,
                    "rows": rows,
                    "cli_failures": failures,
                    "out_of_range": rejected,
                },
                indent=1,
            ),
            encoding="utf-8",
        )
    return 1 if failures or not all(r["agrees"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
