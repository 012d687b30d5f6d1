"""``damper-gateway emulate``: the plant emulator on the bus."""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from can.cli import add_bus_arguments

from gateway.bus.codec import NetworkCodec
from gateway.cli.common import (
    STOP_SIGNALS,
    check_config_inputs,
    check_scenario_size,
    finite,
    load_scenario_checked,
)
from gateway.config import bus_overrides, load_config
from gateway.recording.live import add_live_argument, check_live, watch_bus
from gateway.sim import (
    Emulator,
    FaultPlan,
    Scenario,
    VehicleEmulator,
    parse_fault_flag,
    scenario_from_mapping,
)

log = logging.getLogger("gateway.emulator")


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "emulate",
        parents=parents,
        help="replay a road scenario onto the bus",
        description="Integrate the nonlinear plant over a scenario and send its accelerometer, "
        "duty-cycle and plant-truth frames for one corner.",
    )
    p.add_argument(
        "--scenario",
        metavar="FILE",
        help="scenario TOML file or shipped name; without it the flags below describe one",
    )
    g = p.add_argument_group("scenario flags")
    g.add_argument("--road", choices=("iso8608", "sine", "flat"), default="iso8608")
    g.add_argument("--road-class", default="C", help="ISO 8608 class A … H (default C)")
    g.add_argument("--speed", type=finite, default=20.0, help="m/s (default 20)")
    g.add_argument("--duty", type=finite, default=0.1, help="constant duty cycle (default 0.1)")
    g.add_argument("--noise", type=finite, help="sensor noise rms, m/s² (default 0.05)")
    g.add_argument("--duration", type=finite, help="seconds (default 15)")
    g.add_argument("--seed", type=int, help="random seed")
    p.add_argument(
        "--pacing",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="realtime: monotonic absolute schedule; lockstep: wait for each force frame",
    )
    p.add_argument(
        "--corner",
        help="corner to emulate (default: the first configured; a "
        "vehicle scenario: every corner of the vehicle, in one process)",
    )
    f = p.add_argument_group("fault injection (added to the scenario's [faults])")
    f.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND[:KEY=VALUE,…]",
        help="e.g. drop:rate=0.1,burst=3  stuck:start_s=2,duration_s=1  "
        "restart_counter:start_s=5  (kinds: see gateway.sim.faults); repeatable",
    )
    f.add_argument("--fault-seed", type=int, help="seed of the faults' randomness")
    p.add_argument("--config", metavar="FILE", help="configuration (TOML): bus and messages")
    add_live_argument(p)
    add_bus_arguments(p)
    p.set_defaults(func=run)


def _scenario(args: argparse.Namespace) -> Scenario:
    if args.scenario:
        sc = load_scenario_checked(args.scenario)
    else:
        road = {"kind": args.road}
        if args.road == "iso8608":
            road.update({"class": args.road_class, "speed_mps": args.speed})
        sc = scenario_from_mapping(
            {"name": "flags", "road": road, "duty": {"kind": "constant", "value": args.duty}},
            source="command line",
        )
    return sc.with_overrides(seed=args.seed, duration_s=args.duration, noise_rms_mps2=args.noise)


def _faults(sc: Scenario, args: argparse.Namespace) -> FaultPlan | None:
    plan = sc.faults or FaultPlan()
    extra = tuple(parse_fault_flag(text) for text in args.fault)
    seed = plan.seed if args.fault_seed is None else args.fault_seed
    plan = FaultPlan(plan.faults + extra, seed)
    return plan if plan else None


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config, overrides=bus_overrides(args))
    config.bus.require_chosen("emulate")
    check_live(args)
    check_config_inputs(config)
    sc = _scenario(args)
    check_scenario_size(sc)
    corners = (args.corner,) if args.corner else (sc.corners or config.corners[:1])
    codec = NetworkCodec(config.dbc)
    force_ids = [codec[config.message("force", c)].frame_id for c in corners]
    bus = live = None
    emu: Emulator | VehicleEmulator
    try:
        bus = config.bus.open(can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in force_ids])
        if args.live is not None:
            live = watch_bus(args.live, config, codec, corners[0])
        if len(corners) == 1:
            emu = Emulator(
                sc,
                config,
                bus,
                corner=corners[0],
                pacing=args.pacing,
                codec=codec,
                faults=_faults(sc, args),
            )
        else:
            emu = VehicleEmulator(
                sc,
                config,
                bus,
                corners=corners,
                pacing=args.pacing,
                codec=codec,
                faults=_faults(sc, args),
            )
        for signum in STOP_SIGNALS:  # a hang-up too: the emulator stops, its bus closed
            signal.signal(signum, lambda *_: emu.stop())
        log.info(
            "%s: %d samples at %g Hz on %s:%s, %s pacing, corners %s",
            sc.name,
            emu.samples,
            sc.sample_rate_hz,
            config.bus.interface,
            config.bus.channel,
            args.pacing,
            ",".join(corners),
        )
        stats = emu.run()
    finally:
        if live is not None:
            live.stop()
        if bus is not None:
            bus.shutdown()
    print(
        f"{sc.name}: {stats.samples} samples, {stats.frames} frames sent, "
        f"{stats.late} late (max {stats.max_lateness_s * 1e3:.2f} ms)",
        file=sys.stderr,
    )
    return 0
