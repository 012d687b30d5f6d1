"""``damper-gateway predict DAMPER.toml INPUT -o OUT.csv``: an identified model's force."""

from __future__ import annotations

import argparse
import csv
import sys

from gateway.errors import DataError

OUTPUT_COLUMN = "damper_force_n"


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    from gateway.cli.identify import add_record_options

    p = sub.add_parser(
        "predict",
        parents=parents,
        help="the force an identified damper model gives for a motion and command",
        description="The force of the model a parameter file chooses ('identify' writes "
        "one; without a [damper] table, the paper's model of [parameters]) from the "
        "columns time_s, deflection_m, velocity_mps (optional: differentiated when absent) "
        f"and duty_cycle. The output is the input's rows with a column {OUTPUT_COLUMN}.",
    )
    p.add_argument("damper", metavar="DAMPER.toml", help="parameter file (from identify)")
    p.add_argument("input", metavar="INPUT", help="input samples (CSV)")
    p.add_argument("-o", "--output", metavar="OUT.csv", required=True, help="output file")
    add_record_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gateway.cli.identify import record_arguments
    from gateway.damper.file import load_damper
    from gateway.damper.record import read_record
    from gateway.util.fsutil import atomic_output, check_input_file, check_output_path

    check_output_path(args.output, DataError, "output", inputs=(args.damper, args.input))
    check_input_file(args.damper, DataError, "parameter file")
    model, theta = load_damper(args.damper)
    rec = read_record(args.input, force=False, **record_arguments(args))
    assert rec.header is not None and rec.rows is not None
    if OUTPUT_COLUMN in rec.header:
        raise DataError(f"{args.input}: already has a column {OUTPUT_COLUMN!r}")
    force = model.force(theta, rec.dt, rec.x, rec.v, rec.u)
    with atomic_output(args.output, "w") as fh:
        out = csv.writer(fh, lineterminator="\n")
        out.writerow([*rec.header, OUTPUT_COLUMN])
        width = len(rec.header)
        for row, value in zip(rec.rows, force, strict=True):
            out.writerow([*row, *[""] * (width - len(row)), f"{value:.9g}"])
    print(
        f"{len(rec)} samples, model {model.name} of {args.damper}"
        + (" (velocity differentiated)" if rec.differentiated else "")
        + f" -> {args.output}",
        file=sys.stderr,
    )
    return 0
