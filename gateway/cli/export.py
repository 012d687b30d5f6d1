"""``damper-gateway export FILE.mcap … -o OUT.{log,blf,asc}``: frames for other tools."""

from __future__ import annotations

import argparse

from gateway.recording.export import export
from gateway.recording.reader import print_progress, read_recordings


def add_subparser(sub: argparse._SubParsersAction, parents: list) -> None:
    p = sub.add_parser("export", parents=parents, help="export recorded frames (candump, BLF, ASC)",
                       description="Write the recorded frames as a can-utils candump log (.log) "
                                   "or through python-can's Logger (.blf, .asc).")
    p.add_argument("files", nargs="+", metavar="FILE.mcap")
    p.add_argument("-o", "--output", required=True, metavar="OUT")
    p.add_argument("--channel", help="channel name to write (default: the recorded one)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rec = read_recordings(args.files, progress=print_progress)
    n = export(rec, args.output, channel=args.channel)
    print(f"{n} frames -> {args.output}")
    return 0
