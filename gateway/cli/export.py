"""``damper-gateway export FILE … -o OUT``: the recorded frames for other tools, in any
format python-can writes (``-`` for standard output)."""

from __future__ import annotations

import argparse
import json
import sys

from gateway.recording.export import check_not_input, export, output_format, output_formats
from gateway.recording.reader import RecordingSource


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "export",
        parents=parents,
        help="export recorded frames (candump, ASC, BLF, CSV, TRC, …)",
        description="Write the recorded frames, streaming, through python-can's "
        "writers; the format follows the output's name "
        f"({', '.join(output_formats())}; .gz after a text format), "
        "or --format; '-o -' writes a text format to standard "
        "output (candump .log by default).",
    )
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument("-o", "--output", required=True, metavar="OUT")
    p.add_argument("--format", metavar="EXT", help="format, e.g. log, asc (default: from OUT)")
    p.add_argument("--channel", help="channel name to write (default: the recorded one)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    fmt = output_format(args.output, args.format)  # before any work
    check_not_input(args.output, args.files)
    src = RecordingSource(args.files, desc="export")
    n = export(src, args.output, channel=args.channel, fmt=fmt)
    for note in src.unfinished:
        print(f"warning: {note}", file=sys.stderr)
    out = sys.stderr if args.output == "-" else sys.stdout
    if args.json:
        print(
            json.dumps(
                {
                    "frames": n,
                    "output": args.output,
                    "format": fmt.suffix + (".gz" if fmt.gzip else ""),
                }
            ),
            file=out,
        )
    else:
        print(f"{n} frames -> {args.output}", file=out)
    return 0
