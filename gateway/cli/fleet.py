"""``damper-gateway fleet PATH… --out DIR``: review many recordings, on dask when installed."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from gateway.errors import ExitStatus
from gateway.offline import FleetError, review_fleet, write_outputs
from gateway.offline.fleet import summary
from gateway.util.deps import install_hint, missing
from gateway.util.parallel import SCALE_OUT


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "fleet",
        parents=parents,
        help="review many recordings (dask.distributed)",
        description="One row per recording and corner (duration, samples, status shares, "
        "rejected and lost frames, latency, force NRMSE, final estimates) to "
        "DIR/fleet.csv (and fleet.parquet with pyarrow), histograms over the fleet "
        "(DIR/fleet.png) and the worst recordings (DIR/worst.csv). Each recording "
        "is one task on a dask cluster that reads it where it lies. Exit status 0, "
        f"or 3 when a recording could not be read (it is a row with its error). "
        f"Without dask it runs in one process; to scale out: {SCALE_OUT}.",
    )
    p.add_argument(
        "paths",
        nargs="+",
        metavar="PATH",
        help="recordings, or directories searched recursively for *.mcap",
    )
    p.add_argument("--out", metavar="DIR", required=True, help="output directory")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running dask scheduler, tcp://HOST:PORT (every worker must see "
        "the recordings at the same paths)",
    )
    where.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the local cluster (default: the cores; 0: in this process)",
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="how long to try to reach the scheduler (default 10 s)",
    )
    p.add_argument(
        "--worst",
        type=int,
        default=10,
        metavar="N",
        help="how many of the worst rows to list (default 10)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


#: the outputs written only where a library is installed: its module and extra
OPTIONAL_OUTPUTS = {"fleet.png": ("matplotlib", "plot"), "fleet.parquet": ("pyarrow", "parquet")}


def _bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return ""


def format_summary(s: dict[str, Any]) -> str:
    rate = f" ({s['recordings_per_s']:.1f} recordings/s)" if s["recordings_per_s"] else ""
    lines = [
        f"{s['recordings']} recordings, {s['rows']} rows, {s['unreadable']} unreadable; "
        f"{s['engine']}, {s['workers']} worker(s), {s['elapsed_s']:.1f} s{rate}"
    ]
    for key, label, fmt in (
        ("force_nrmse", "force NRMSE", "{:.5f}"),
        ("latency_p99_us", "latency p99 (µs)", "{:.0f}"),
    ):
        if s[key]:
            lines.append(
                f"{label}: " + ", ".join(f"{k} {fmt.format(v)}" for k, v in s[key].items())
            )
    moved = s["bytes_sent"] + s["bytes_returned"]
    share = f" ({100 * moved / s['bytes_read']:.3f} %)" if s["bytes_read"] else ""
    lines.append(
        f"through the scheduler: {_bytes(moved)} of tasks and results; read by the "
        f"workers where the recordings lie: {_bytes(s['bytes_read'])}{share}"
    )
    if s["worst"]:
        lines.append("worst:")
        lines += [
            f"  {w['path']} {w['corner'] or '-'}: {w['why'].removeprefix(w['path'] + ': ')}"
            for w in s["worst"]
        ]
    lines += [f"wrote {p}" for p in s["outputs"].values()]
    return "\n".join(lines)


def _quiet_cluster(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.WARNING or not record.name.startswith(("distributed", "dask"))


def quiet_cluster_logs(args: argparse.Namespace) -> None:
    """dask's own log (the cluster's start and stop) only with ``--debug``."""
    if not getattr(args, "debug", False):
        for handler in logging.getLogger().handlers:
            handler.addFilter(_quiet_cluster)


def run(args: argparse.Namespace) -> int:
    quiet_cluster_logs(args)
    if args.worst < 0:
        raise FleetError(f"--worst {args.worst}: expected >= 0")
    for package, extra, output in (
        ("matplotlib", "plot", "fleet.png"),
        ("pyarrow", "parquet", "fleet.parquet"),
    ):
        if missing(package):  # said before the work; the other outputs are written
            print(
                f"note: no {output}: it needs the {package} package ({install_hint(extra)})",
                file=sys.stderr,
            )
    result = review_fleet(
        args.paths,
        workers=args.workers,
        scheduler=args.scheduler,
        connect_timeout_s=args.connect_timeout,
    )
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    written = write_outputs(result, Path(args.out), n_worst=args.worst)
    s = summary(result, written, args.worst)
    print(json.dumps(s, indent=1) if args.json else format_summary(s))
    return ExitStatus.CHECK_FAILED if result.errors else ExitStatus.OK
