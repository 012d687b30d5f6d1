"""``damper-gateway busload``: the bus load of a configuration, from the DBC.

Exit status 3 (:attr:`ExitStatus.CHECK_FAILED`) when the load is above the budget, so a
script or CI job can gate a configuration on it.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from can.cli import add_bus_arguments

from gateway.bus.busload import LoadRow, bitrates, bus_load
from gateway.bus.codec import NetworkCodec
from gateway.cli.common import check_config_inputs
from gateway.config import bus_overrides, load_config
from gateway.errors import ExitStatus

LIMIT = 0.60


def _fraction(text: str) -> float:
    try:
        percent = text.endswith("%")
        value = float(text[:-1] if percent else text) / (100.0 if percent else 1.0)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a fraction or a percentage, got {text!r}"
        ) from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(
            f"expected a budget in (0, 1] or (0 %, 100 %], got {text!r}"
        )
    return value


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "busload",
        parents=parents,
        help="bus load of a configuration",
        description="Worst-case bus load (bit stuffing included) of the enabled "
        "corners' frames at their DBC cycle times: classic CAN, or CAN FD with the "
        "arbitration at the nominal and the data phase at the data bitrate (the bus's, "
        "else the DBC's Baudrate/BaudrateCANFD). Prints the bench figure (with the plant "
        "truth) and the vehicle's (without). Exit status 3 when the load is above the budget.",
    )
    p.add_argument("--config", metavar="FILE", help="gateway configuration (TOML)")
    p.add_argument(
        "--no-truth",
        action="store_true",
        help="leave out the bench's plant-truth frames (the vehicle network)",
    )
    p.add_argument(
        "--budget",
        type=_fraction,
        default=LIMIT,
        metavar="FRACTION",
        help=f"the largest acceptable load, e.g. 0.6 or 60%% (default {LIMIT * 100:.0f}%%)",
    )
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def _rows_json(rows: list[LoadRow]) -> list[dict[str, Any]]:
    return [
        {
            "name": r.name,
            "frame_id": r.frame_id,
            "length": r.length,
            "cycle_ms": r.cycle_ms,
            "fd": r.fd,
            "bitrate_switch": r.bitrate_switch,
            "bits": r.bits,
            "frame_us": r.time_s * 1e6,
            "bits_per_s": r.bits_per_s,
            "load": r.load,
        }
        for r in rows
    ]


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config, overrides=bus_overrides(args))
    check_config_inputs(config)
    codec = NetworkCodec(config.dbc)
    rates = bitrates(config, codec)
    rows, load = bus_load(config, truth=not args.no_truth, codec=codec)
    over = load > args.budget
    fd = any(r.fd for r in rows)
    vehicle_load = load if args.no_truth else bus_load(config, truth=False, codec=codec)[1]
    network = f"{rates.nominal / 1000:g} kbit/s" + (
        f" nominal, {rates.data / 1000:g} kbit/s data (CAN FD)" if fd else ""
    )
    if args.json:
        print(
            json.dumps(
                {
                    "bitrate": rates.nominal,
                    "data_bitrate": rates.data if fd else None,
                    "fd": fd,
                    "corners": list(config.corners),
                    "truth": not args.no_truth,
                    "load": load,
                    "vehicle_load": vehicle_load,
                    "budget": args.budget,
                    "over_budget": over,
                    "bits_per_s": sum(r.bits_per_s for r in rows),
                    "messages": _rows_json(rows),
                }
            )
        )
        return ExitStatus.CHECK_FAILED if over else ExitStatus.OK
    print(
        f"{'message':12s} {'id':>6s} {'bytes':>5s} {'frame':>9s} {'cycle':>8s} {'bits':>5s} "
        f"{'µs':>6s} {'load':>6s}"
    )
    for r in rows:
        kind = "FD+BRS" if r.bitrate_switch else "FD" if r.fd else "classic"
        print(
            f"{r.name:12s} {r.frame_id:#6x} {r.length:5d} {kind:>9s} {r.cycle_ms:6g}ms "
            f"{r.bits:5d} {r.time_s * 1e6:6.1f} {r.load:6.1%}"
        )
    verdict = f"ABOVE the {args.budget:.0%} budget" if over else "ok"
    corners = "/".join(config.corners)
    what = "vehicle, no truth frames" if args.no_truth else "bench, with truth"
    print(f"{corners} ({what}) on {network}: {load:.1%} ({verdict})")
    if not args.no_truth:
        print(
            f"{corners} (vehicle, no truth frames) on {network}: {vehicle_load:.1%}"
            f" ({'ABOVE the budget' if vehicle_load > args.budget else 'ok'})"
        )
    if over and len(config.corners) > 1 and not fd:
        print(
            "four corners at 1 kHz do not fit classic CAN: the four-corner bench network "
            "is CAN FD (gateway.dbc = dbc/damper_bench_fd.dbc, configs/vehicle-fd.toml)"
        )
    return ExitStatus.CHECK_FAILED if over else ExitStatus.OK
