"""``damper-gateway review FILE.mcap …``: what a recording holds, at a glance."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gateway.codec import NetworkCodec
from gateway.recording.reader import print_progress, read_recordings
from gateway.recording.review import format_summary, plot_review, summarize


def add_subparser(sub: argparse._SubParsersAction, parents: list) -> None:
    p = sub.add_parser("review", parents=parents, help="summarize and plot a recording",
                       description="Summary of one run (one or more MCAP files, finished, "
                                   "unfinished or rotated): duration, frames per ID, rejects, "
                                   "gaps, status shares, latency, force NRMSE against the truth.")
    p.add_argument("files", nargs="+", metavar="FILE.mcap")
    p.add_argument("--plot", metavar="OUT.png", help="road, force, duty cycle and status")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--dbc", metavar="FILE", help="DBC (default: the one attached, else shipped)")
    p.set_defaults(func=run)


def codec_for(rec, dbc: str | None) -> NetworkCodec:
    """The DBC given, or the one the recording carries, or the shipped one."""
    if dbc:
        return NetworkCodec(dbc)
    data = rec.attachments.get("damper_bench.dbc")
    if data is not None:
        return NetworkCodec(f"{rec.files[0]} (attachment damper_bench.dbc)",
                            text=data.decode("utf-8", errors="replace"))
    return NetworkCodec()


def run(args: argparse.Namespace) -> int:
    rec = read_recordings(args.files, progress=print_progress)
    codec = codec_for(rec, args.dbc)
    summary = summarize(rec, codec)
    for note in rec.unfinished:
        print(f"warning: {note}", file=sys.stderr)
    print(json.dumps(summary, indent=1) if args.json else format_summary(summary))
    if args.plot:
        corners = list(rec.estimates) or ["RL"]
        plot_review(rec, codec, corners[0], Path(args.plot))
        print(f"plot -> {args.plot}", file=sys.stderr)
    return 0
