"""``damper-gateway run``: the gateway daemon."""

from __future__ import annotations

import argparse
import logging
import os
import signal
from types import FrameType
from typing import Any

from can.cli import add_bus_arguments

from gateway.bus.codec import NetworkCodec
from gateway.cli.common import STOP_SIGNALS, check_config_inputs, load_observer
from gateway.cli.compile import prepare
from gateway.config import bus_overrides, load_config
from gateway.observer import KERNEL_ENV, KernelUnavailableError, jit, kernel
from gateway.recording.live import add_live_argument, check_live, recorder_for
from gateway.recording.writer import open_recorder
from gateway.runtime import Gateway, Notifier

log = logging.getLogger("gateway.daemon")

#: how long systemd is asked to wait (``EXTEND_TIMEOUT_USEC``, beyond ``TimeoutStartSec=``
#: only) while the compiled kernel loads, or compiles on a machine's first start
COMPILE_TIMEOUT_S = 300


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "run",
        parents=parents,
        help="run the gateway daemon",
        description="Decode accelerometer and duty-cycle frames, run one observer per corner "
        "and send estimated-force frames. Stops cleanly on SIGINT, SIGTERM or SIGHUP (a "
        "terminal or ssh session hung up): the counters logged, the recording finished.",
    )
    p.add_argument("--config", metavar="FILE", help="configuration (TOML)")
    p.add_argument("--observer", metavar="FILE", help="observer file (overrides gateway.observer)")
    p.add_argument("--dbc", metavar="FILE", help="DBC file (overrides gateway.dbc)")
    p.add_argument("--corners", metavar="LIST", help="enabled corners, e.g. RL or FL,FR,RL,RR")
    p.add_argument("--record", metavar="DIR", help="record MCAP files into DIR (record.dir)")
    add_live_argument(p)
    add_bus_arguments(p)
    p.set_defaults(func=run)


def gateway_overrides(args: argparse.Namespace) -> dict[str, Any]:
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


def compiled_kernel(notifier: Notifier) -> None:
    """The compiled kernel, the loop's compiled path and the bank's decision loaded before
    the observers are built (which then take them), or compiled on a machine's first start,
    systemd told (``STATUS=``, ``EXTEND_TIMEOUT_USEC=``) and the log saying which. Nothing
    to load on the module compiled ahead of time, or where numba cannot be imported (the
    observers then run the reference, and say why)."""
    name = os.environ.get(KERNEL_ENV) or "auto"
    if name == "reference":
        return
    if name in ("auto", "aot"):
        try:
            kernel.aot()  # compiled ahead of time: loaded at once, nothing to compile
            return
        except KernelUnavailableError as err:
            if name == "aot":
                return  # the observers say why, as an error
            log.debug("observer kernel: no ahead-of-time module: %s", err)
    try:
        jit.numba_module()
    except KernelUnavailableError:
        return
    notifier.send(
        "STATUS=loading the compiled observer kernel (a machine's first start compiles it)",
        f"EXTEND_TIMEOUT_USEC={COMPILE_TIMEOUT_S * 1_000_000}",
    )
    prepared = prepare()
    if prepared is not None:
        log.debug("observer kernel: %s", prepared.summary())


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config, overrides=gateway_overrides(args))
    config.bus.require_chosen("run")
    check_live(args)
    check_config_inputs(config)
    if config.record_dir is not None:  # before the kernel is loaded or compiled
        from gateway.recording.writer import recording_directory

        recording_directory(config.record_dir)
    observer_file = load_observer(config.observer)
    notifier = Notifier()
    compiled_kernel(notifier)
    codec = NetworkCodec(config.dbc)
    if args.live is None:
        gateway = Gateway(
            config,
            observer=observer_file,
            codec=codec,
            recorder=open_recorder(config, codec, observer_file),
            notifier=notifier,
        )
    else:  # the live view beside the recording: the daemon is handed both
        gateway = Gateway(
            config,
            observer=observer_file,
            codec=codec,
            recorder=recorder_for(config, codec, observer_file, args.live),
            notifier=notifier,
        )

    def _stop(signum: int, _frame: FrameType | None) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        gateway.stop()

    # a hang-up (the terminal or ssh session gone) stops it as SIGTERM does: no reload
    for signum in STOP_SIGNALS:
        signal.signal(signum, _stop)
    gateway.run()
    return gateway.exit_status
