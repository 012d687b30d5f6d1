"""``damper-gateway replay FILE …``: re-run the observer, or replay onto a bus.

Exit status: 0 every force frame identical, 3 some differ (or none to compare), 2 an error.
"""

from __future__ import annotations

import argparse
import json
import math

from can.cli import add_bus_arguments

from gateway.cli.review import corners_arg
from gateway.config import bus_overrides, load_config
from gateway.errors import DamperGatewayError
from gateway.recording.reader import RecordingSource, input_formats
from gateway.recording.replay import EXIT_DIFFER, format_result, rerun, to_bus


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "replay",
        parents=parents,
        help="re-run the observer over a recording",
        description="Feed the recorded accelerometer and duty-cycle frames through "
        "the gateway offline and compare with the recorded force "
        "frames (force, deflection, deflection velocity); with --bus, "
        "send the recorded frames onto a bus with their original "
        "timing instead. Reads MCAP recordings and trace files "
        f"({', '.join(input_formats())}). Exit status: 0 identical, "
        f"{EXIT_DIFFER} force frames differ, 2 an error.",
    )
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument(
        "--observer",
        metavar="FILE",
        help="observer file (default: the one attached to the recording)",
    )
    p.add_argument("--bus", action="store_true", help="replay onto the bus given by -i/-c/-b")
    p.add_argument("--speed", type=float, default=1.0, help="time scale of --bus (default 1)")
    p.add_argument("--dbc", metavar="FILE")
    p.add_argument("--corners", metavar="LIST", help="corners, e.g. FL,FR (default: recorded)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise DamperGatewayError(f"--speed {args.speed:g}: expected a number > 0")
    config = None
    if args.bus:  # the bus first: no recording read for frames no process could receive
        config = load_config(overrides=bus_overrides(args))
        config.bus.require_chosen("replay --bus")
    src = RecordingSource(args.files, desc="replay")
    if config is not None:
        bus = config.bus.open()
        try:
            n = to_bus(src, bus, speed=args.speed)
        finally:
            bus.shutdown()
        if args.json:
            print(
                json.dumps(
                    {
                        "frames": n,
                        "interface": config.bus.interface,
                        "channel": str(config.bus.channel),
                    }
                )
            )
        else:
            print(f"replayed {n} frames onto {config.bus.interface}:{config.bus.channel}")
        return 0
    codec = src.codec(args.dbc)
    obs = src.observer(args.observer)
    r = rerun(
        src,
        obs,
        codec,
        corners_arg(args.corners),
        session_observer=args.observer is None,
        session_codec=args.dbc is None,
    )
    if args.json:
        print(
            json.dumps(
                {
                    **r.as_dict(),
                    "observer_method": obs.method,
                    "observer_sha256": obs.sha256,
                    "unfinished": src.unfinished,
                    "first_part": src.info.get("part"),
                },
                indent=1,
            )
        )
    else:
        for note in src.unfinished:
            print(f"warning: {note}")
        part = src.info.get("part")
        if part not in (None, "0"):
            print(
                f"warning: {src.files[0]}: part {part} of its run, without the run's first "
                "file: the re-run starts there from the observer's initial state, so the "
                "first force frames differ"
            )
        print(format_result(r, obs))
    return 0 if r.all_identical else EXIT_DIFFER
