"""``damper-gateway recover FILE.mcap [-o OUT]``: an unfinished recording made whole."""

from __future__ import annotations

import argparse
import json

from gateway.recording.recover import recover


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "recover",
        parents=parents,
        help="rewrite an unfinished recording as a finished, indexed file",
        description="Read an MCAP recording whose writer did not finish it "
        "(kill -9, power loss) as far as it goes, the part of a "
        "chunk cut short included, and write it as a finished file "
        "with summary and index (default OUT: "
        "FILE-recovered.mcap). The input is never changed.",
    )
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("-o", "--output", metavar="OUT", help="output file")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    r = recover(args.file, args.output)
    if args.json:
        print(json.dumps(r.as_dict()))
    else:
        for note in r.notes or []:
            print(f"note: {note}")
        print(
            f"{r.messages} messages, {r.attachments} attachments, {r.metadata} metadata "
            f"-> {r.output}" + (" (the input was finished)" if r.finished else "")
        )
    return 0
