"""``damper-gateway replay FILE.mcap …``: re-run the observer, or replay onto a bus."""

from __future__ import annotations

import argparse

from can.cli import add_bus_arguments

from gateway.cli.review import codec_for
from gateway.config import bus_overrides, load_config
from gateway.observer import ObserverFile
from gateway.recording.reader import print_progress, read_recordings
from gateway.recording.replay import rerun, to_bus


def add_subparser(sub: argparse._SubParsersAction, parents: list) -> None:
    p = sub.add_parser("replay", parents=parents, help="re-run the observer over a recording",
                       description="Feed the recorded accelerometer and duty-cycle frames through "
                                   "the gateway offline and compare with the recorded force "
                                   "frames (force, deflection, deflection velocity); with --bus, "
                                   "send the recorded frames onto a bus with their original "
                                   "timing instead.")
    p.add_argument("files", nargs="+", metavar="FILE.mcap")
    p.add_argument("--observer", metavar="FILE",
                   help="observer file (default: the one attached to the recording)")
    p.add_argument("--bus", action="store_true", help="replay onto the bus given by -i/-c/-b")
    p.add_argument("--speed", type=float, default=1.0, help="time scale of --bus (default 1)")
    p.add_argument("--dbc", metavar="FILE")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rec = read_recordings(args.files, progress=print_progress)
    codec = codec_for(rec, args.dbc)
    if args.bus:
        config = load_config(overrides=bus_overrides(args))
        bus = config.bus.open()
        try:
            n = to_bus(rec, bus, speed=args.speed)
        finally:
            bus.shutdown()
        print(f"replayed {n} frames onto {config.bus.interface}:{config.bus.channel}")
        return 0
    if args.observer:
        obs = ObserverFile.load(args.observer)
    elif "observer.json" in rec.attachments:
        import json
        obs = ObserverFile.from_dict(json.loads(rec.attachments["observer.json"]),
                                     source=f"{rec.files[0]} (attachment observer.json)")
    else:
        obs = ObserverFile.load()
    corners = tuple(rec.estimates) or ("RL",)
    r = rerun(rec, obs, codec, corners)
    if r.all_identical:
        print(f"identical: {r.identical} of {r.compared} force frames, bit for bit "
              f"(observer {obs.method} {obs.sha256[:12]})"
              + (f"; {r.status_differs} with another status (timeouts follow the run's clock)"
                 if r.status_differs else ""))
    else:
        print(f"{r.compared - r.identical} of {r.compared} force frames differ; largest "
              f"difference {r.max_abs_diff_n:.4g} N at frame {r.worst_index} "
              f"(t = {r.worst_time_s:.3f} s) (observer {obs.method} {obs.sha256[:12]})")
    return 0
