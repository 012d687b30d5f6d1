"""``damper-gateway simulate SCENARIO -o OUT.csv``: simulate the plant, write sensor data."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from gateway.cli.common import check_scenario_size, finite, load_scenario_checked
from gateway.config import CORNERS
from gateway.errors import ConfigError
from gateway.offline import ACCEL_RANGE_MPS2, TRUTH_COLUMN, write_csv
from gateway.sim import Iso8608Road, Scenario, SineRoad, load_scenario, shipped_scenarios, simulate
from gateway.util.fsutil import check_output_path, is_stdio

#: Bytes a sample takes in the output CSV (15 columns of ≤ 15 characters), for the disk check
CSV_BYTES_PER_SAMPLE = 230


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "simulate",
        parents=parents,
        help="simulate a scenario into an estimate-ready CSV",
        description="Integrate the nonlinear plant over a scenario (a TOML file or the name of "
        "a shipped one: see --list) and write what the accelerometers read (offsets, "
        "drift, low-pass, delay and noise of [sensors] included), the duty cycle "
        f"commanded and the truth ({TRUTH_COLUMN}: the real damper force, asymmetry "
        "and hysteresis included; the true accelerations, the duty cycle the damper "
        "applied, the road, the states).",
    )
    p.add_argument("scenario", nargs="?", help="scenario TOML file or shipped name")
    p.add_argument("-o", "--output", metavar="OUT.csv", help="output CSV ('-': standard output)")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--duration", type=finite, metavar="S", help="override duration_s")
    p.add_argument("--noise", type=finite, metavar="MPS2", help="override noise_rms_mps2")
    p.add_argument(
        "--corner",
        choices=CORNERS,
        help="the corner of a vehicle scenario to write (its plant, sensors and road; "
        "required for a vehicle)",
    )
    p.add_argument(
        "--list",
        action="store_true",
        help="list the shipped scenarios with their road, duty cycle and effects",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the figures as one JSON object on standard output",
    )
    p.set_defaults(func=run)


def _corner(sc: Scenario, corner: str | None) -> Scenario:
    """One corner of a vehicle scenario (``Scenario.corner``); a one-corner scenario as is."""
    if sc.vehicle is None:
        if corner is not None:
            raise ConfigError(
                f"--corner {corner}: {sc.name} is a one-corner scenario (no [vehicle] table)"
            )
        return sc
    if corner is None:
        raise ConfigError(
            f"{sc.name} is a vehicle (corners {', '.join(sc.corners)}): simulate writes one "
            "corner, choose it with --corner"
        )
    return sc.corner(corner)


def _warn_out_of_range(accel: Any) -> None:
    """Say which accelerations a sensor of the DBC's range could not read (``estimate`` and
    the gateway refuse them): the scenario drives the wheel harder than the sensor reads."""
    lo, hi = ACCEL_RANGE_MPS2
    for j, col in enumerate(("sprung_accel_mps2", "unsprung_accel_mps2")):
        out = (accel[:, j] < lo) | (accel[:, j] > hi)
        n = int(out.sum())
        if n:
            first = int(out.argmax())
            print(
                f"warning: {col}: {n} samples outside the accelerometer's range "
                f"[{lo:g}, {hi:g}] m/s² (the first on line {first + 2}, "
                f"{float(accel[first, j]):.6g}); estimate flags them (column saturated), "
                "the gateway on the bus rejects them: lower the road's speed_mps or scale",
                file=sys.stderr,
            )


def run(args: argparse.Namespace) -> int:
    if args.list:
        if args.json:
            print(json.dumps(shipped_scenarios()))
            return 0
        for name in shipped_scenarios():
            sc = load_scenario(name)
            effects = ", ".join(e if e != "plant" else sc.plant for e in sc.effects())
            road = (
                f"ISO 8608 {sc.road.road_class}"
                if isinstance(sc.road, Iso8608Road)
                else "sine"
                if isinstance(sc.road, SineRoad)
                else "flat"
            )
            print(f"{name:26s} {road}, u {sc.duty.kind}" + (f"; {effects}" if effects else ""))
        return 0
    if not args.scenario or not args.output:
        raise ConfigError("simulate needs a SCENARIO and -o OUT.csv (or --list)")
    if args.json and is_stdio(args.output):
        raise ConfigError("--json prints on standard output: give -o a file name, not '-'")
    if not is_stdio(args.output):
        check_output_path(args.output, ConfigError, "output", inputs=(args.scenario,))
    sc = _corner(
        load_scenario_checked(args.scenario).with_overrides(
            seed=args.seed, duration_s=args.duration, noise_rms_mps2=args.noise
        ),
        args.corner,
    )
    check_scenario_size(
        sc,
        output_bytes_per_sample=CSV_BYTES_PER_SAMPLE,
        output=None if is_stdio(args.output) else args.output,
    )
    sim = simulate(sc)
    write_csv(args.output, sim.columns())
    _warn_out_of_range(sim.accel)
    effects = ", ".join(e if e != "plant" else sc.plant for e in sc.effects()) or "none"
    print(
        f"{sc.name}: {len(sim.time_s)} samples at {sc.sample_rate_hz:g} Hz "
        f"({sc.duration_s:g} s), effects: {effects} -> {args.output}",
        file=sys.stderr,
    )
    if args.json:
        print(
            json.dumps(
                {
                    "scenario": sc.name,
                    "samples": len(sim.time_s),
                    "sample_rate_hz": sc.sample_rate_hz,
                    "duration_s": sc.duration_s,
                    "seed": sc.seed,
                    "effects": list(sc.effects()),
                    "output": str(args.output),
                }
            )
        )
    return 0
