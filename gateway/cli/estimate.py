"""``damper-gateway estimate IN.csv -o OUT.csv``: offline force estimation."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from gateway.csvio import INPUT_COLUMNS, TRUTH_COLUMN, read_samples, write_csv
from gateway.metrics import nrmse
from gateway.observer import ObserverFile
from gateway.offline import estimate
from gateway.plotting import plot_force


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
    p.add_argument("--plot", metavar="OUT.png",
                   help=f"plot the estimate (against {TRUTH_COLUMN} when the input has it)")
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
    score = None
    if samples.true_force_n is not None and np.ptp(samples.true_force_n) > 0:
        score = nrmse(est.force_n, samples.true_force_n, samples.time_s)
        msg += f"; force NRMSE {score:.5f} against {TRUTH_COLUMN}"
    print(msg, file=sys.stderr)
    if args.plot:
        plot_force(args.plot, est.time_s, est.force_n, samples.duty_cycle, samples.true_force_n,
                   title=f"{Path(args.input).name}: observer {spec.method}", nrmse=score)
        print(f"plot -> {args.plot}", file=sys.stderr)
    return 0
