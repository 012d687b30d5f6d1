"""``damper-gateway review FILE …``: what a recording holds, at a glance."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from gateway.errors import DamperGatewayError
from gateway.recording.reader import RecordingSource, input_formats
from gateway.recording.review import Review, format_summary, plot_series, plot_title


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "review",
        parents=parents,
        help="summarize and plot a recording",
        description="Summary of one run (MCAP files, finished, unfinished or "
        "rotated, or trace files python-can reads: "
        f"{', '.join(input_formats())}): duration, frames per ID, "
        "malformed frames, gaps, status shares, latency, force NRMSE "
        "against the truth. Message names, corners, DBC and rate come "
        "from the recording (the bench's for trace files).",
    )
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument("--plot", metavar="OUT.png", help="road, force, duty cycle and status")
    p.add_argument("--corner", help="corner to plot (default: the first recorded)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--dbc", metavar="FILE", help="DBC (default: the one attached, else shipped)")
    p.add_argument("--corners", metavar="LIST", help="corners, e.g. FL,FR (default: recorded)")
    p.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="sample rate (default: the recorded one, else 1000)",
    )
    p.set_defaults(func=run)


def corners_arg(text: str | None) -> tuple[str, ...] | None:
    return tuple(c.strip() for c in text.split(",") if c.strip()) if text else None


def check_plot_target(path: Path) -> None:
    """Before any work: the plot's directory exists and matplotlib is there."""
    from gateway.util.plotting import _pyplot

    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise DamperGatewayError(f"{path}: cannot write plot: no directory {parent}")
    if path.is_dir():
        raise DamperGatewayError(f"{path}: cannot write plot: is a directory")
    _pyplot("--plot")


def run(args: argparse.Namespace) -> int:
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise DamperGatewayError(f"--rate {args.rate:g}: expected a number > 0")
    if args.plot:
        check_plot_target(Path(args.plot))
    src = RecordingSource(args.files, desc="review")
    codec = src.codec(args.dbc)
    corners = corners_arg(args.corners)
    plot_corner = args.corner or ((corners or src.corners or ("*",))[0] if args.plot else None)
    review = Review(
        src,
        codec,
        rate_hz=args.rate,
        corners=corners,
        plot_corner=plot_corner,
        session_codec=args.dbc is None,
    ).run()
    summary = review.summary()
    for note in src.unfinished:
        print(f"warning: {note}", file=sys.stderr)
    if args.plot:
        with_series = [n for n, c in review.corners.items() if c.keep_series and c.force_frames]
        if not with_series:
            print("warning: no force frames to plot", file=sys.stderr)
        else:
            corner = with_series[0]
            plot_series(
                review.corners[corner].force_series(),
                plot_title(src.files, corner),
                Path(args.plot),
            )
            summary["plot"] = args.plot
            print(f"plot -> {args.plot}", file=sys.stderr)
    print(json.dumps(summary, indent=1) if args.json else format_summary(summary))
    return 0
