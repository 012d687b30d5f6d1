"""``damper-gateway demo``: emulator and gateway together on a virtual bus, in lockstep."""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Callable
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any, cast

import numpy as np

from gateway.bus.codec import NetworkCodec
from gateway.cli.common import check_scenario_size, load_observer, load_scenario_checked
from gateway.config import Config
from gateway.errors import ConfigError, DamperGatewayError
from gateway.observer import Observer, ObserverFile
from gateway.recording.live import (
    Borrowed,
    Fanout,
    LiveView,
    add_live_argument,
    check_live,
    recorder_for,
)
from gateway.recording.reader import read_recordings
from gateway.recording.review import SKIP_S, bus_force_nrmse, plot_review, summarize
from gateway.runtime import Recorder
from gateway.sim import Scenario, Simulation, run_lockstep, simulate
from gateway.util.deps import require
from gateway.util.fsutil import ensure_directory
from gateway.util.metrics import nrmse
from gateway.util.plotting import plot_corners, plot_force

#: The CAN FD bench network's data-phase bitrate (``configs/vehicle-fd.toml``).
FD_DATA_BITRATE = 5_000_000


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "demo",
        parents=parents,
        help="the bus loop end to end on a virtual bus",
        description="Run the plant emulator and the gateway in lockstep on python-can's virtual "
        "bus over each scenario; print the frames exchanged, the force NRMSE over "
        "the bus against the plant truth, the same observer offline on the same "
        "samples, and the paper's gain; plot estimated against true force.",
    )
    p.add_argument(
        "scenarios",
        nargs="*",
        default=["iso-c", "sine"],
        help="scenario files or shipped names (default: iso-c sine); a vehicle "
        "scenario (e.g. vehicle-iso-c) runs its four corners: a line each "
        "and a 2×2 figure",
    )
    p.add_argument("--observer", metavar="FILE", help="observer file (default: the shipped one)")
    p.add_argument(
        "--out",
        metavar="DIR",
        default="out",
        help="where the plots and the MCAP recordings go (default out/)",
    )
    add_live_argument(p)
    p.add_argument(
        "--json",
        action="store_true",
        help="print the figures as one JSON object (a row per scenario and corner) on stdout",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """The table (or, with ``--json``, one JSON object with a row per scenario and corner)."""
    rows: list[dict[str, Any]] = []
    say = _quiet if args.json else print
    require("demo", "plot", "matplotlib")  # its figures: checked before a run
    check_live(args)
    try:
        from design.paper import published_observer
    except ImportError as err:  # pragma: no cover - design/ ships with the package
        raise DamperGatewayError(f"demo needs design/ ({err})") from None
    if not args.debug:  # the table is the demo's output; the daemon's log would interleave
        logging.getLogger("gateway").setLevel(logging.WARNING)
    observer_file = load_observer(args.observer)
    paper = published_observer(observer_file.sample_rate_hz, observer_file.parameters)
    scenarios = _scenarios(args.scenarios)
    out = ensure_directory(args.out, DamperGatewayError, "output directory (--out)")
    say(
        f"observer {observer_file.method} ({observer_file.sha256[:12]}) at "
        f"{observer_file.sample_rate_hz:g} Hz, emulator and gateway in lockstep on a virtual bus"
    )
    live = None  # one live view serves every scenario in turn
    if args.live is not None:
        live = LiveView.for_gateway(args.live, Config(), NetworkCodec(), observer_file)
        say(f"live view: ws://{live.host}:{live.port} (Foxglove: open connection)")
    say(
        f"{'scenario':18s} {'frames':>7s} {'bus NRMSE':>10s} {'offline':>9s} {'paper L':>9s} "
        f"{'time':>6s}  plot"
    )
    reviews = []
    for sc in scenarios:
        record_dir = out / "recordings" / sc.name
        for old in record_dir.glob("*.mcap"):
            old.unlink()
        one = _vehicle if sc.vehicle is not None else _quarter_car
        reviews.append(one(sc, observer_file, paper, out, record_dir, live, say, rows))
    if live is not None:
        live.stop()
        say(f"live view: {live.sent} records published, {live.dropped} dropped")
    say("\nthe recordings, reviewed (damper-gateway review FILE.mcap):")
    reviewed = [row for name, files in reviews for row in _review(name, files, out, say)]
    if args.json:
        print(
            json.dumps(
                {
                    "observer": {"method": observer_file.method, "sha256": observer_file.sha256},
                    "runs": rows,
                    "reviews": reviewed,
                }
            )
        )
    return 0


def _scenarios(names: list[str]) -> list[Scenario]:
    """Every scenario loaded and checked, before any runs."""
    scenarios = [load_scenario_checked(name) for name in names]
    for sc in scenarios:
        check_scenario_size(sc)
        if sc.duration_s <= SKIP_S:
            raise ConfigError(
                f"scenario {sc.name!r}: duration_s = {sc.duration_s:g}: the demo's NRMSE "
                f"leaves out the first {SKIP_S:g} s; expected a longer run"
            )
    return scenarios


def _quarter_car(
    sc: Scenario,
    observer_file: ObserverFile,
    paper: ObserverFile,
    out: Path,
    record_dir: Path,
    live: LiveView | None,
    say: Callable[..., None],
    rows: list[dict[str, Any]],
) -> tuple[str, list[Path]]:
    """A quarter-car scenario in lockstep on the bench network: its line and its plot."""
    t0 = time.perf_counter()
    config = Config(stale_after_s=1.0, record_dir=record_dir)
    result = run_lockstep(
        sc, config, observer=observer_file, recorder=_recorder(config, observer_file, live)
    )
    elapsed = time.perf_counter() - t0
    sim = simulate(sc)  # the same samples, unquantised
    t = sim.time_s[: len(result.force_n)]
    bus = bus_force_nrmse(result.force_n, result.true_force_n, sc.sample_rate_hz)
    offline, ref = (_offline(ob, sim) for ob in (observer_file, paper))
    png = plot_force(
        out / f"demo-{sc.name}.png",
        t,
        result.force_n,
        sim.duty_cycle[: len(t)],
        result.true_force_n[: len(t)],
        nrmse=bus,
        title=f"{sc.name}: force over the bus ({observer_file.method})",
    )
    say(
        f"{sc.name:18s} {len(result.frames):7d} {bus:10.5f} {offline:9.5f} {ref:9.5f} "
        f"{elapsed:5.1f}s  {png}"
    )
    rows.append(
        {
            "scenario": sc.name,
            "corner": config.corners[0],
            "frames": len(result.frames),
            "bus_nrmse": bus,
            "offline_nrmse": offline,
            "paper_nrmse": ref,
            "seconds": elapsed,
            "plot": str(png),
        }
    )
    return sc.name, result.gateway.recorder.files


def _review(
    name: str, files: list[Path], out: Path, say: Callable[..., None]
) -> list[dict[str, Any]]:
    """A scenario's recordings reviewed: a line and a plot per corner; their JSON rows."""
    reviewed = []
    rec = read_recordings(files)
    codec = rec.source.codec() if rec.source is not None else NetworkCodec()  # its own DBC
    summary = summarize(rec, codec)
    many = len(summary["corners"]) > 1
    for cname, corner in summary["corners"].items():
        label = f"{name}/{cname}" if many else name
        png = plot_review(
            rec, codec, cname, out / f"review-{name}{'-' + cname if many else ''}.png"
        )
        say(
            f"{label:18s} {', '.join(str(f) for f in files)}: "
            f"{summary['duration_s']:.1f} s, force NRMSE {_figure(corner.get('force_nrmse'))}, "
            f"latency p99 {corner['latency_us']['p99']:.0f} µs; plot {png}"
        )
        reviewed.append(
            {
                "scenario": name,
                "corner": cname,
                "files": [str(f) for f in files],
                "duration_s": summary["duration_s"],
                "force_nrmse": corner.get("force_nrmse"),
                "latency_p99_us": corner["latency_us"]["p99"],
                "plot": str(png),
            }
        )
    return reviewed


def _recorder(config: Config, observer_file: ObserverFile, live: LiveView | None) -> Fanout | None:
    """With a live view, the run's recorder (as ``config`` says) and the view, fanned out;
    without one, None (the gateway makes its own recorder)."""
    if live is None:
        return None
    return Fanout(
        recorder_for(config, NetworkCodec(), observer_file), cast(Recorder, Borrowed(live))
    )


def _offline(observer_file: ObserverFile, sim: Simulation) -> float:
    """The force NRMSE of ``observer_file`` run offline on the simulation's samples."""
    force, _ = Observer(observer_file).run(sim.accel, sim.duty_cycle)
    return nrmse(force, sim.force_n, sim.time_s)


def _figure(value: float | None) -> str:
    """An NRMSE for the table; a review of less than a second has none."""
    return "n/a (under 1 s)" if value is None else f"{value:.5f}"


def _quiet(*_args: object, **_kwargs: object) -> None:
    """``print`` with ``--json``: the table is not printed."""


def _vehicle(
    sc: Scenario,
    observer_file: ObserverFile,
    paper: ObserverFile,
    out: Path,
    record_dir: Path,
    live: LiveView | None,
    say: Callable[..., None],
    rows: list[dict[str, Any]],
) -> tuple[str, list[Path]]:
    """A vehicle scenario: every corner in lockstep on the four-corner CAN FD bench network
    (the shipped copy of ``dbc/damper_bench_fd.dbc``, as ``configs/vehicle-fd.toml``), one
    line per corner, a 2×2 figure."""
    t0 = time.perf_counter()
    config = Config(stale_after_s=1.0, record_dir=record_dir, corners=sc.corners)
    config = replace(
        config,
        bus=replace(config.bus, fd=True, data_bitrate=FD_DATA_BITRATE),
        dbc=Path(str(resources.files("gateway.data").joinpath("damper_bench_fd.dbc"))),
        messages={**config.messages, "truth": "TRUTH"},
    )
    result = run_lockstep(
        sc, config, observer=observer_file, recorder=_recorder(config, observer_file, live)
    )
    elapsed = time.perf_counter() - t0
    panels = {}
    lines = []
    for corner, run in result.corners.items():
        sim = simulate(sc.corner(corner))
        bus = bus_force_nrmse(run.force_n, run.true_force_n, sc.sample_rate_hz)
        offline, ref = (_offline(ob, sim) for ob in (observer_file, paper))
        panels[corner] = (run.force_n, run.true_force_n, bus)
        lines.append((f"{sc.name}/{corner}", bus, offline, ref))
    time_s = np.arange(len(result.force_n)) / sc.sample_rate_hz
    png = plot_corners(
        out / f"demo-{sc.name}.png",
        time_s,
        panels,
        title=f"{sc.name}: force over the bus, four corners ({observer_file.method}; "
        "road in green)",
        road_m={c: r.road_m for c, r in result.corners.items()},
    )
    frames = len(result.frames)
    for i, (label, bus, offline, ref) in enumerate(lines):
        rows.append(
            {
                "scenario": sc.name,
                "corner": label.rsplit("/", 1)[-1],
                "frames": frames,
                "bus_nrmse": bus,
                "offline_nrmse": offline,
                "paper_nrmse": ref,
                "seconds": elapsed,
                "plot": str(png),
            }
        )
        say(
            f"{label:18s} {frames if i == 0 else '':>7} {bus:10.5f} {offline:9.5f} "
            f"{ref:9.5f} {f'{elapsed:5.1f}s' if i == 0 else '':>6s}  {png}"
        )
    return sc.name, result.gateway.recorder.files
