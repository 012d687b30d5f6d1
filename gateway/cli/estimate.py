"""``damper-gateway estimate IN.csv -o OUT.csv``: offline force estimation."""

from __future__ import annotations

import argparse
import sys

from gateway.csvio import INPUT_COLUMNS, TRUTH_COLUMN, read_samples, write_csv
from gateway.metrics import nrmse
from gateway.observer import ObserverFile
from gateway.offline import estimate


def add_subparser(sub: argparse._SubParsersAction, parents: list) -> None:
    p = sub.add_parser(
        "estimate", parents=parents, help="estimate the damper force over a CSV file",
        description="Run the observer over recorded samples. Input columns (header row, any "
                    f"order, extra columns ignored): {', '.join(INPUT_COLUMNS)}. Row k of the "
                    "output is the estimate at time_s[k] from input rows 0..k.")
    p.add_argument("input", metavar="IN.csv", help="input samples")
    p.add_argument("-o", "--output", metavar="OUT.csv", required=True,
                   help="output: time_s, damper_force_n and the estimated states")
    p.add_argument("--observer", metavar="FILE", help="observer file (default: the shipped one)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    spec = ObserverFile.load(args.observer)
    samples = read_samples(args.input)
    est = estimate(samples, spec)
    write_csv(args.output, est.columns())
    msg = (f"{len(samples)} samples at {spec.sample_rate_hz:g} Hz, observer {spec.method} "
           f"({spec.sha256[:12]}) -> {args.output}")
    if est.bridged:
        msg += f"; {est.bridged} missing samples bridged"
    if samples.true_force_n is not None and len(samples) > 1:
        msg += f"; force NRMSE {nrmse(est.force_n, samples.true_force_n, samples.time_s):.5f} " \
               f"against {TRUTH_COLUMN}"
    print(msg, file=sys.stderr)
    return 0
