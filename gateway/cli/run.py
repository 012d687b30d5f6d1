"""``damper-gateway run``: the gateway daemon."""

from __future__ import annotations

import argparse
import logging
import signal

from can.cli import add_bus_arguments

from gateway.cli import check_config_inputs, load_observer
from gateway.codec import NetworkCodec
from gateway.config import bus_overrides, load_config
from gateway.daemon import Gateway
from gateway.live import add_live_argument, recorder_for

log = logging.getLogger("gateway.daemon")


def add_subparser(sub: argparse._SubParsersAction, parents: list) -> None:
    p = sub.add_parser(
        "run",
        parents=parents,
        help="run the gateway daemon",
        description="Decode accelerometer and duty-cycle frames, run one observer per corner "
        "and send estimated-force frames. Stops cleanly on SIGINT or SIGTERM.",
    )
    p.add_argument("--config", metavar="FILE", help="configuration (TOML)")
    p.add_argument("--observer", metavar="FILE", help="observer file (overrides gateway.observer)")
    p.add_argument("--dbc", metavar="FILE", help="DBC file (overrides gateway.dbc)")
    p.add_argument("--corners", metavar="LIST", help="enabled corners, e.g. RL or FL,FR,RL,RR")
    p.add_argument("--record", metavar="DIR", help="record MCAP files into DIR (record.dir)")
    add_live_argument(p)
    add_bus_arguments(p)
    p.set_defaults(func=run)


def gateway_overrides(args: argparse.Namespace) -> dict:
    out = bus_overrides(args)
    if args.observer:
        out["gateway.observer"] = args.observer
    if args.dbc:
        out["gateway.dbc"] = args.dbc
    if args.record:
        out["record.dir"] = args.record
    if args.corners:
        out["gateway.corners"] = [c.strip() for c in args.corners.split(",") if c.strip()]
    return out


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config, overrides=gateway_overrides(args))
    check_config_inputs(config)
    observer_file = load_observer(config.observer)
    if args.live is None:
        gateway = Gateway(config, observer=observer_file)
    else:  # the live view beside the recording: the daemon is handed both
        codec = NetworkCodec(config.dbc)
        gateway = Gateway(
            config,
            observer=observer_file,
            codec=codec,
            recorder=recorder_for(config, codec, observer_file, args.live),
        )

    def _stop(signum, _frame):
        log.info("%s: stopping", signal.Signals(signum).name)
        gateway.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    gateway.run()
    return 0
