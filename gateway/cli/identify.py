"""``damper-gateway identify RECORD -o damper.toml``: fit the damper from a dyno record."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any

from gateway.errors import DataError

if TYPE_CHECKING:
    from gateway.damper.fit import Fit
    from gateway.damper.record import Record

CHOICES = ("auto", "paper", "bouc-wen", "spencer")


def _fraction(text: str) -> float:
    from gateway.cli.common import finite

    value = finite(text)
    if not 0.05 <= value <= 0.9:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0.05, 0.9], got {text!r}")
    return value


def _rate(text: str) -> float:
    from gateway.cli.common import finite

    value = finite(text)
    if value < 50:
        raise argparse.ArgumentTypeError(f"expected a rate of 50 Hz or more, got {text!r}")
    return value


def add_record_options(p: argparse.ArgumentParser) -> None:
    """The options that read a record (identify and predict)."""
    p.add_argument(
        "--column",
        action="append",
        metavar="NAME=HEADER",
        help="read column NAME (time_s, deflection_m, velocity_mps, duty_cycle, force_n) "
        "from the file's column HEADER; repeatable or comma-separated",
    )
    p.add_argument(
        "--units",
        action="append",
        metavar="SIGNAL=UNIT",
        help="units of the file's signals: time=s|ms, deflection=m|mm|cm|in, "
        "velocity=m/s|mm/s|cm/s|in/s, force=N|kN|lbf (default SI)",
    )
    p.add_argument(
        "--command-range",
        metavar="LO,HI",
        help="the command column is in volts (or amperes) from LO to HI, not a duty cycle 0..1",
    )


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "identify",
        parents=parents,
        help="fit the damper's force model from a characterization record",
        description="Fit the paper's damper model and two hysteretic ones (Bouc-Wen, and "
        "Spencer's: Bouc-Wen across an internal displacement; command-dependent, with the "
        "command's lag) to a dyno record: columns time_s, deflection_m, "
        "velocity_mps (optional: differentiated when absent), duty_cycle, force_n. The last "
        "--validation-fraction of the record is kept back; the simplest model within 2 %% of "
        "the lowest validation NRMSE is chosen. Writes a parameter file for "
        "'design --parameters' and 'predict'.",
    )
    p.add_argument("record", metavar="RECORD", help="the characterization record (CSV)")
    p.add_argument("-o", "--output", metavar="DAMPER.toml", required=True, help="output file")
    p.add_argument("--plot", metavar="OUT.png", help="force against velocity and against time")
    p.add_argument(
        "--validation-fraction",
        type=_fraction,
        default=0.4,
        help="the last part of the record kept back for validation (default 0.4)",
    )
    p.add_argument(
        "--model",
        choices=CHOICES,
        default="auto",
        help="auto: the best by validation (default); paper: the paper's alone; bouc-wen, "
        "spencer: that hysteretic model (the paper's is fitted too, for [parameters]; "
        "Spencer's starts from Bouc-Wen's fit)",
    )
    p.add_argument(
        "--max-rate",
        type=_rate,
        default=2000.0,
        metavar="HZ",
        help="fit at this rate or below: faster records are low-passed and decimated "
        "(default 2000)",
    )
    add_record_options(p)
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.set_defaults(func=run)


def record_arguments(args: argparse.Namespace) -> dict[str, Any]:
    from gateway.damper.record import parse_mapping, parse_range, parse_units

    return {
        "columns": parse_mapping(args.column, "--column"),
        "units": parse_units(args.units),
        "command_range": parse_range(args.command_range),
    }


def _table(fits: list[Fit], chosen: Fit, record_flags: list[str]) -> str:
    lines = [f"{'model':<10} {'train NRMSE':>12} {'validation NRMSE':>17}  flags"]
    for f in fits:
        mark = "*" if f is chosen else " "
        lines.append(
            f"{f.model + mark:<10} {f.train_nrmse:>12.5f} {f.validation_nrmse:>17.5f}  "
            f"{len(f.flags) or '-'}"
        )
    for text in record_flags:
        lines.append(f"record: {text}")
    for f in fits:
        lines += [f"{f.model}: {text}" for text in f.flags]
    lines.append(f"{chosen.model}: " + ", ".join(f"{k} {v:.6g}" for k, v in chosen.theta.items()))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from gateway.damper.file import damper_toml
    from gateway.damper.fit import (
        REFINED_STARTS,
        choose,
        fit_model,
        record_flags,
        spencer_starts,
    )
    from gateway.damper.record import condition, read_record
    from gateway.util.fsutil import atomic_write_text, check_output_path
    from gateway.util.plotting import check_plot_path, plot_damper
    from gateway.util.progress import progress

    check_output_path(args.output, DataError, "damper file", inputs=(args.record,))
    if args.plot:
        check_plot_path(args.plot, inputs=(args.record, args.output))
    raw = read_record(args.record, **record_arguments(args))
    rec = condition(raw, args.max_rate)
    split = round((1.0 - args.validation_fraction) * len(rec))
    flags = record_flags(rec, split)
    names = {"paper": 1, "bouc-wen": 2}.get(args.model, 3)
    fits: list[Fit] = []
    with progress(total=REFINED_STARTS * names, desc="identify", unit="fit") as bar:
        for name in ("paper", "bouc-wen", "spencer")[:names]:
            initial = spencer_starts(fits[1].theta) if name == "spencer" else None
            fits.append(fit_model(name, rec, split, tick=lambda: bar.update(1), initial=initial))
    if args.model == "auto":
        chosen = choose(fits)
    else:
        chosen = next(f for f in fits if f.model == args.model)
    header = (
        f"damper-gateway identify {args.record}: {len(raw)} samples at {raw.rate_hz:.6g} Hz, "
        f"fitted at {rec.rate_hz:.6g} Hz\n"
        f"validation: the last {args.validation_fraction:g} of the record; chosen {chosen.model}"
    )
    text = damper_toml(fits, chosen, source=str(args.record), rate_hz=rec.rate_hz, header=header)
    if args.plot:
        assert rec.f is not None
        plot_damper(
            args.plot,
            rec.time_s,
            rec.v,
            rec.f,
            {f.model: (f.force, f.validation_nrmse) for f in fits},
            float(rec.time_s[split]),
            title=f"{args.record}: chosen {chosen.model}",
        )
    atomic_write_text(args.output, text)
    if args.json:
        print(json.dumps(_summary(args, raw, rec, fits, chosen, flags)))
    else:
        print(_table(fits, chosen, flags))
    print(
        f"{len(raw)} samples at {raw.rate_hz:.6g} Hz"
        + (" (velocity differentiated)" if raw.differentiated else "")
        + f", fitted at {rec.rate_hz:.6g} Hz; chosen {chosen.model} -> {args.output}"
        + (f"; plot -> {args.plot}" if args.plot else ""),
        file=sys.stderr,
    )
    return 0


def _summary(
    args: argparse.Namespace,
    raw: Record,
    rec: Record,
    fits: list[Fit],
    chosen: Fit,
    flags: list[str],
) -> dict[str, Any]:
    return {
        "record": str(args.record),
        "output": str(args.output),
        "samples": len(raw),
        "sample_rate_hz": raw.rate_hz,
        "fit_rate_hz": rec.rate_hz,
        "velocity_differentiated": raw.differentiated,
        "chosen": chosen.model,
        "record_flags": flags,
        "models": {
            f.model: {
                "train_nrmse": f.train_nrmse,
                "validation_nrmse": f.validation_nrmse,
                "coefficients": f.theta,
                "flags": f.flags,
                "model_error_rms_n": f.residual_rms_n,
                "model_error_psd": f.residual_psd,
            }
            for f in fits
        },
        "plot": args.plot,
    }
