"""``damper-gateway estimate IN.csv -o OUT.csv``: offline force estimation, in chunks."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gateway.cli.common import load_observer
from gateway.errors import DataError
from gateway.offline import (
    ACCEL_RANGE_MPS2,
    INPUT_COLUMNS,
    TRUTH_COLUMN,
    CsvWriter,
    SampleReader,
    StreamingEstimator,
    prefetch,
)
from gateway.util.fsutil import check_output_path, is_stdio
from gateway.util.metrics import RunningNrmse
from gateway.util.plotting import check_plot_path, plot_force
from gateway.util.progress import progress

if TYPE_CHECKING:
    from gateway.observer import ObserverFile

#: A plot draws every sample: past this many, the input is too long to be plotted.
MAX_PLOT_SAMPLES = 2_000_000


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "estimate",
        parents=parents,
        help="estimate the damper force over a CSV file",
        description="Run the observer over recorded samples. Input columns (header row, any "
        f"order, extra columns ignored): {', '.join(INPUT_COLUMNS)}; separated by commas, "
        "semicolons or tabs (as the header is). Row k of the "
        "output is the estimate at time_s[k] from input rows 0..k. Reads and "
        "writes in chunks: memory stays bounded whatever the input's length.",
    )
    p.add_argument("input", metavar="IN.csv", help="input samples ('-': standard input)")
    p.add_argument(
        "-o",
        "--output",
        metavar="OUT.csv",
        required=True,
        help="output: time_s, damper_force_n, the estimated states and 'saturated' (1 where "
        "an acceleration is outside the DBC's range) ('-': standard output)",
    )
    p.add_argument("--observer", metavar="FILE", help="observer file (default: the shipped one)")
    p.add_argument(
        "--plot",
        metavar="OUT.png",
        help=f"plot the estimate (against {TRUTH_COLUMN} when the input has it)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the figures as one JSON object on standard output",
    )
    p.set_defaults(func=run)


def _check_outputs(args: argparse.Namespace) -> None:
    """The outputs checked before any work: writable, none of them an input."""
    if args.json and is_stdio(args.output):
        raise DataError("--json prints on standard output: give -o a file name, not '-'")
    if not is_stdio(args.output):
        check_output_path(args.output, DataError, "output", inputs=(args.input, args.observer))
    if args.plot:
        check_plot_path(args.plot, inputs=(args.input, args.observer, args.output))
        if not is_stdio(args.output) and Path(args.plot).resolve() == Path(args.output).resolve():
            raise DataError(f"{args.plot}: the plot and the CSV output are the same file")


def run(args: argparse.Namespace) -> int:
    _check_outputs(args)
    observer_file = load_observer(args.observer)
    est = StreamingEstimator(observer_file)
    score = RunningNrmse(observer_file.sample_rate_hz)
    keep: dict[str, list[np.ndarray]] = {"t": [], "f": [], "u": [], "truth": []}
    with (
        SampleReader(args.input) as reader,
        CsvWriter(args.output, background=True) as writer,
        progress(total=reader.size, desc="estimate", unit="B", unit_scale=True) as bar,
        contextlib.closing(prefetch(reader)) as chunks,
    ):
        # three threads: the next chunk read, this one estimated, the last one written
        for chunk in chunks:
            out = est.feed(chunk)
            writer.write_block(out.names(), out.table())
            if chunk.true_force_n is not None:
                score.update(out.time_s, out.force_n, chunk.true_force_n)
            if args.plot:
                if est.samples > MAX_PLOT_SAMPLES:
                    raise DataError(
                        f"{reader.source}: more than {MAX_PLOT_SAMPLES} samples: "
                        "too many to plot (leave out --plot)"
                    )
                keep["t"].append(out.time_s)
                keep["f"].append(out.force_n)
                keep["u"].append(chunk.duty_cycle)
                if chunk.true_force_n is not None:
                    keep["truth"].append(chunk.true_force_n)
            bar.update(reader.bytes_read - bar.n)
        if est.samples == 0:
            raise DataError(f"{reader.source}: no data rows after the header")
        nrmse = score.value() if reader.has_truth else None
        if args.plot:
            truth = np.concatenate(keep["truth"]) if keep["truth"] else None
            plot_force(
                args.plot,
                np.concatenate(keep["t"]),
                np.concatenate(keep["f"]),
                np.concatenate(keep["u"]),
                truth,
                title=f"{Path(reader.source).name}: observer {observer_file.method}",
                nrmse=nrmse,
            )
    _summary(args, reader.source, est, observer_file, nrmse)
    return 0


def _summary(
    args: argparse.Namespace,
    source: str,
    est: StreamingEstimator,
    observer_file: ObserverFile,
    nrmse: float | None,
) -> None:
    """What was done, on standard error; with ``--json`` the same as JSON on standard output."""
    msg = (
        f"{est.samples} samples at {observer_file.sample_rate_hz:g} Hz, observer "
        f"{observer_file.method} ({observer_file.sha256[:12]}) -> {args.output}"
    )
    if est.bridged:
        msg += f"; {est.bridged} missing samples bridged"
    if est.saturated:
        lo, hi = ACCEL_RANGE_MPS2
        msg += (
            f"; {est.saturated} samples with an acceleration outside the DBC's range "
            f"[{lo:g}, {hi:g}] m/s² (estimated, flagged in column 'saturated')"
        )
    if nrmse is not None:
        msg += f"; force NRMSE {nrmse:.5f} against {TRUTH_COLUMN}"
    print(msg, file=sys.stderr)
    if args.plot:
        print(f"plot -> {args.plot}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {
                    "input": source,
                    "output": str(args.output),
                    "samples": est.samples,
                    "bridged": est.bridged,
                    "saturated": est.saturated,
                    "sample_rate_hz": observer_file.sample_rate_hz,
                    "observer": observer_file.method,
                    "observer_sha256": observer_file.sha256,
                    "force_nrmse": nrmse,
                    "plot": args.plot,
                }
            )
        )
