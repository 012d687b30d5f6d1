"""``damper-gateway design``: synthesize, verify and write an observer file.

Needs the design toolchain (cvxpy, Clarabel): the ``design`` extra.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from design.defaults import Derived, VehicleFiles, derive_defaults, read_parameter_files
from design.spec import ADAPT_C0, ADAPT_MS, METHODS, DesignSpec
from gateway.cli.common import finite
from gateway.errors import DesignError, ParameterError
from gateway.model import SensorDynamics
from gateway.util.deps import install_hint
from gateway.util.fsutil import check_output_path


def _epsilon(text: str) -> float | str:
    if text == "free":
        return "free"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'free', got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected > 0, got {text!r}")
    return value


def _cutoff(text: str) -> float | str:
    if text.lower() in ("none", "inf", "ideal"):
        return "none"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a frequency in Hz or 'none', got {text!r}"
        ) from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected > 0, got {text!r}")
    return value


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    d = DesignSpec()
    p = sub.add_parser(
        "design",
        parents=parents,
        help="synthesize and verify an observer",
        description="Solve the observer LMIs, verify the solution numerically and write the "
        "observer file the runtime loads. Every option left out takes its value "
        "from --spec FILE.toml if given, else its default.",
    )
    _add_synthesis_options(p, d)
    _add_road_options(p, d)
    _add_noise_options(p, d)
    _add_sensor_options(p, d)
    _add_adaptation_options(p, d)
    p.add_argument(
        "--epsilon", type=_epsilon, default=None, help="Theorem 1's ε, or 'free' (paper; default 2)"
    )
    p.add_argument(
        "--parameters",
        metavar="FILE.toml",
        action="append",
        help="model parameters (default Table 1); repeatable, later files overriding "
        "earlier keys (a car file, then a damper file); the noise and model-error "
        "defaults are derived from them and printed",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the result (file, hash, report, checks) as one JSON object",
    )
    p.set_defaults(func=run)


def _add_synthesis_options(p: argparse.ArgumentParser, d: DesignSpec) -> None:
    """The specification file, the method, the rate and the output file."""
    p.add_argument(
        "--spec",
        metavar="FILE.toml",
        help="design specification: the options below as top-level keys "
        "(rate_hz, decay_rate, offset_drift, …), [sensor], [adaptation] "
        "(ms, c0 grids and the selection settings) and [parameters]",
    )
    p.add_argument(
        "--method",
        choices=METHODS,
        default=None,
        help="h2 (default): certified discrete-time H2 filter; hinf: its H∞ twin; "
        "kalman: nominal Kalman filter, certified; paper: Theorem 1 as "
        "published; published: the paper's printed gain",
    )
    p.add_argument(
        "--rate",
        type=finite,
        default=None,
        metavar="HZ",
        help=f"loop sample rate, 200 … 2000 Hz (default {d.rate_hz:g})",
    )
    p.add_argument(
        "--out", metavar="FILE", help="observer file to write (default observer-METHOD-RATEhz.json)"
    )


def _add_road_options(p: argparse.ArgumentParser, d: DesignSpec) -> None:
    """The range of u certified, and the design road."""
    p.add_argument(
        "--u-max",
        type=finite,
        default=None,
        help=f"certify for u in [0, U_MAX] (default {d.u_max:g})",
    )
    p.add_argument(
        "--road-class",
        default=None,
        help=f"ISO 8608 class of the design road (default {d.road_class})",
    )
    p.add_argument(
        "--speed",
        type=finite,
        default=None,
        metavar="M/S",
        help=f"design speed (default {d.speed_mps:g})",
    )
    p.add_argument(
        "--road-scale",
        type=finite,
        default=None,
        help=f"road amplitude scale (default {d.road_scale:g})",
    )


def _add_noise_options(p: argparse.ArgumentParser, d: DesignSpec) -> None:
    """The noise, the model errors and the required decay."""
    p.add_argument(
        "--noise",
        type=finite,
        nargs="+",
        default=None,
        metavar="M/S2",
        help="accelerometer noise rms, one value or sprung and unsprung "
        f"(default {d.noise_rms_mps2[0]:g})",
    )
    p.add_argument(
        "--er-psd",
        type=finite,
        default=None,
        metavar="N2/S",
        help=f"PSD of the ER-force model error on dFer/dt (default {d.er_force_psd:g})",
    )
    p.add_argument(
        "--body-force-rms",
        type=finite,
        default=None,
        metavar="N",
        help="rms of the unknown body force the observer estimates as a sixth state "
        f"(default {d.body_force_rms:g}; 0: five states only)",
    )
    p.add_argument(
        "--body-force-bandwidth",
        type=finite,
        default=None,
        metavar="RAD/S",
        help=f"its bandwidth (default {d.body_force_bandwidth:g})",
    )
    p.add_argument(
        "--decay-rate",
        type=finite,
        default=None,
        metavar="1/S",
        help=f"slowest allowed error decay rate (default {d.decay_rate:g}/s)",
    )


def _add_sensor_options(p: argparse.ArgumentParser, d: DesignSpec) -> None:
    """The accelerometers: offset drift, low-pass and delay."""
    p.add_argument(
        "--offset-drift",
        type=finite,
        default=None,
        metavar="M/S2/SQRT(S)",
        help="random-walk intensity of each accelerometer's offset, estimated as a "
        f"state (default {d.offset_drift:g}; 0: no offset states)",
    )
    p.add_argument(
        "--sensor-cutoff-hz",
        type=_cutoff,
        default=None,
        metavar="HZ",
        help="the accelerometers' low-pass cut-off, or 'none' for an ideal sensor "
        "(default none: a common sensor lag cannot be told from the data, and "
        "one assumed costs on every sensor without it; say what yours is to "
        "gain more)",
    )
    p.add_argument(
        "--sensor-order",
        type=int,
        default=None,
        metavar="N",
        help=f"order of that Butterworth low-pass, 1 … 4 (default {d.sensor.order})",
    )
    p.add_argument(
        "--sensor-delay-ms",
        type=finite,
        default=None,
        metavar="MS",
        help="the accelerometers' transport delay (default 0)",
    )


def _add_adaptation_options(p: argparse.ArgumentParser, d: DesignSpec) -> None:
    """The bank of gains over ms and c0 (--adapt)."""
    p.add_argument(
        "--adapt",
        action="store_true",
        help="adapt ms and c0 online: a bank of certified gains over the Table 2 box "
        "(ms × 0.5 … 1.5, c0 × 0.8 … 1.2), the best-fitting one runs; and identify the "
        "damper's rebound/compression asymmetry online",
    )
    p.add_argument(
        "--switch-ratio",
        type=finite,
        default=None,
        metavar="R",
        help="the bank switches to a member whose averaged NIS is below R times "
        f"the running one's (default {d.selection['switch_ratio']:g})",
    )


#: The options whose defaults are derived from the vehicle (design.defaults), by field.
_DERIVED_OPTIONS = {
    "er_force_psd": "er_psd",
    "body_force_rms": "body_force_rms",
    "road_scale": "road_scale",
    "noise_rms_mps2": "noise",
    "offset_drift": "offset_drift",
}


def _spec(args: argparse.Namespace) -> tuple[DesignSpec, list[Derived]]:
    """The DesignSpec of the command line: --spec (or the defaults), then each option
    given; every option given by neither takes its value derived from the parameters
    (returned, to be printed)."""
    from design.spec import spec_and_keys_from_toml

    base, given = spec_and_keys_from_toml(args.spec) if args.spec else (DesignSpec(), set())
    if args.parameters:  # a device would never end; a pipe is read once
        files = read_parameter_files(args.parameters)
    else:
        files = VehicleFiles(base.parameters)
    derived = [
        d
        for d in derive_defaults(files)
        if d.name not in given and getattr(args, _DERIVED_OPTIONS[d.name]) is None
    ]
    base = replace(base, parameters=files.parameters, **{d.name: d.value for d in derived})
    kw: dict[str, Any] = {}
    for option, name in (
        ("method", "method"),
        ("rate", "rate_hz"),
        ("u_max", "u_max"),
        ("road_class", "road_class"),
        ("speed", "speed_mps"),
        ("road_scale", "road_scale"),
        ("er_psd", "er_force_psd"),
        ("body_force_rms", "body_force_rms"),
        ("body_force_bandwidth", "body_force_bandwidth"),
        ("decay_rate", "decay_rate"),
        ("offset_drift", "offset_drift"),
    ):
        if getattr(args, option) is not None:
            kw[name] = getattr(args, option)
    if args.epsilon is not None:
        kw["epsilon"] = None if args.epsilon == "free" else args.epsilon
    if args.noise is not None:
        if len(args.noise) not in (1, 2):
            raise DesignError("--noise takes one value or two (sprung, unsprung)")
        kw["noise_rms_mps2"] = (args.noise[0], args.noise[-1])
    s = base.sensor
    if (
        args.sensor_cutoff_hz is not None
        or args.sensor_order is not None
        or args.sensor_delay_ms is not None
    ):
        cutoff = s.cutoff_hz if args.sensor_cutoff_hz is None else args.sensor_cutoff_hz
        try:
            kw["sensor"] = SensorDynamics(
                None if cutoff == "none" else cutoff,
                s.order if args.sensor_order is None else args.sensor_order,
                s.delay_s if args.sensor_delay_ms is None else args.sensor_delay_ms * 1e-3,
            )
        except ParameterError as err:
            raise DesignError(f"--sensor-…: {err}") from None
    if args.adapt:
        kw["adapt_ms"], kw["adapt_c0"] = ADAPT_MS, ADAPT_C0
        kw["sensor_hypotheses"] = kw.get("sensor", base.sensor).ideal
        kw["asymmetry"] = True
    if args.switch_ratio is not None:
        kw["selection"] = {**base.selection, "switch_ratio": args.switch_ratio}
    return (replace(base, **kw) if kw else base), derived


def run(args: argparse.Namespace) -> int:
    try:
        from design.synthesize import design
    except ImportError as err:
        raise DesignError(
            f"the design toolchain is not installed ({err.name} missing): {install_hint('design')}"
        ) from None
    spec, derived = _spec(args)
    out = Path(args.out or f"observer-{spec.method}-{spec.rate_hz:g}hz.json")
    check_output_path(
        out, DesignError, "observer file", inputs=(*(args.parameters or ()), args.spec)
    )
    if not args.json:
        for d in derived:
            print(f"default {d}")
    result = design(spec)
    try:
        result.observer.save(out)
    except OSError as err:
        raise DesignError(f"{out}: cannot write the observer file: {err.strerror}") from None
    if args.json:
        ver = result.verification
        print(
            json.dumps(
                {
                    "output": str(out),
                    "sha256": result.observer.sha256,
                    "method": spec.method,
                    "rate_hz": spec.rate_hz,
                    "report": result.report,
                    "verification": None
                    if ver is None
                    else {"passed": ver.passed, "checks": ver.as_dict()},
                    "seconds": result.seconds,
                    "defaults": {d.name: {"value": d.value, "from": d.origin} for d in derived},
                }
            )
        )
        return 0
    for line in result.report:
        print(line)
    if result.verification is not None:
        for check in result.verification.checks:
            print(f"  {check}")
    print(f"wrote {out} (sha256 {result.observer.sha256[:16]}…) in {result.seconds:.2f} s")
    return 0
