"""``damper-gateway busload``: the bus load of a configuration, from the DBC."""

from __future__ import annotations

import argparse

from can.cli import add_bus_arguments

from gateway.busload import bus_load
from gateway.config import bus_overrides, load_config

LIMIT = 0.60


def add_subparser(sub: argparse._SubParsersAction, parents: list) -> None:
    p = sub.add_parser("busload", parents=parents, help="bus load of a configuration",
                       description="Worst-case bus load (bit stuffing included) of the enabled "
                                   "corners' frames at their DBC cycle times.")
    p.add_argument("--config", metavar="FILE", help="gateway configuration (TOML)")
    p.add_argument("--no-truth", action="store_true",
                   help="leave out the bench's plant-truth frames (the vehicle network)")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config, overrides=bus_overrides(args))
    rows, load = bus_load(config, truth=not args.no_truth)
    print(f"{'message':12s} {'id':>6s} {'bytes':>5s} {'cycle':>8s} {'bits':>5s} {'kbit/s':>8s}")
    for r in rows:
        print(f"{r.name:12s} {r.frame_id:#6x} {r.length:5d} {r.cycle_ms:6g}ms {r.bits:5d} "
              f"{r.bits_per_s / 1000:8.1f}")
    verdict = "ok" if load <= LIMIT else f"ABOVE the {LIMIT:.0%} budget"
    print(f"total {sum(r.bits_per_s for r in rows) / 1000:.1f} kbit/s on "
          f"{config.bus.nominal_bitrate / 1000:g} kbit/s: {load:.1%} ({verdict})")
    return 0
