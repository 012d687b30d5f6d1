"""``damper-gateway design``: synthesize, verify and write an observer file.

Needs the design toolchain (cvxpy, Clarabel): ``pip install 'damper-gateway[design]'``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from design.spec import ADAPT_C0, ADAPT_MS, METHODS, DesignSpec
from gateway.cli import finite
from gateway.errors import DesignError, ParameterError
from gateway.fsutil import check_output_path
from gateway.model import Parameters, SensorModel


def _epsilon(text: str) -> float | None:
    if text == "free":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'free', got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected > 0, got {text!r}")
    return value


def _cutoff(text: str) -> float | None:
    if text.lower() in ("none", "inf", "ideal"):
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frequency in Hz or 'none', got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected > 0, got {text!r}")
    return value


def add_subparser(sub: argparse._SubParsersAction, parents: list) -> None:
    d = DesignSpec()
    p = sub.add_parser(
        "design", parents=parents, help="synthesize and verify an observer",
        description="Solve the observer LMIs, verify the solution numerically and write the "
                    "observer file the runtime loads.")
    p.add_argument("--method", choices=METHODS, default="h2",
                   help="h2 (default): certified discrete-time H2 filter; hinf: its H∞ twin; "
                        "kalman: nominal Kalman filter, certified; paper: Theorem 1 as "
                        "published; published: the paper's printed gain")
    p.add_argument("--rate", type=finite, default=1000.0, metavar="HZ",
                   help="loop sample rate, 200 … 2000 Hz (default 1000)")
    p.add_argument("--out", metavar="FILE", help="observer file to write "
                   "(default observer-METHOD-RATEhz.json)")
    p.add_argument("--u-max", type=finite, default=1.0, help="certify for u in [0, U_MAX] (default 1)")
    p.add_argument("--road-class", default="C", help="ISO 8608 class of the design road (default C)")
    p.add_argument("--speed", type=finite, default=20.0, metavar="M/S", help="design speed (default 20)")
    p.add_argument("--road-scale", type=finite, default=0.2, help="road amplitude scale (default 0.2)")
    p.add_argument("--noise", type=finite, nargs="+", default=[0.05], metavar="M/S2",
                   help="accelerometer noise rms, one value or sprung and unsprung (default 0.05)")
    p.add_argument("--er-psd", type=finite, default=d.er_force_psd, metavar="N2/S",
                   help=f"PSD of the ER-force model error on dFer/dt (default {d.er_force_psd:g})")
    p.add_argument("--body-force-rms", type=finite, default=d.body_force_rms, metavar="N",
                   help="rms of the unknown body force the observer estimates as a sixth state "
                        f"(default {d.body_force_rms:g}; 0: five states only)")
    p.add_argument("--body-force-bandwidth", type=finite, default=d.body_force_bandwidth,
                   metavar="RAD/S", help=f"its bandwidth (default {d.body_force_bandwidth:g})")
    p.add_argument("--decay-rate", type=finite, default=d.decay_rate, metavar="1/S",
                   help=f"slowest allowed error decay rate (default {d.decay_rate:g}/s)")
    p.add_argument("--offset-drift", type=finite, default=d.offset_drift, metavar="M/S2/SQRT(S)",
                   help="random-walk intensity of each accelerometer's offset, estimated as a "
                        f"state (default {d.offset_drift:g}; 0: no offset states)")
    p.add_argument("--sensor-cutoff-hz", type=_cutoff, default=d.sensor.cutoff_hz, metavar="HZ",
                   help="the accelerometers' low-pass cut-off, or 'none' for an ideal sensor "
                        f"(default {d.sensor.cutoff_hz:g}: a robust middle for an unknown "
                        "sensor; say what yours is to gain more)")
    p.add_argument("--sensor-order", type=int, default=d.sensor.order, metavar="N",
                   help=f"order of that Butterworth low-pass, 1 … 4 (default {d.sensor.order})")
    p.add_argument("--sensor-delay-ms", type=finite, default=d.sensor.delay_s * 1e3, metavar="MS",
                   help="the accelerometers' transport delay (default 0)")
    p.add_argument("--adapt", action="store_true",
                   help="adapt ms and c0 online: a bank of certified gains over the Table 2 box "
                        "(ms × 0.5 … 1.5, c0 × 0.8 … 1.2), the best-fitting one runs")
    p.add_argument("--epsilon", type=_epsilon, default=2.0, help="Theorem 1's ε, or 'free' (paper)")
    p.add_argument("--parameters", metavar="FILE.toml", help="model parameters (default Table 1)")
    p.add_argument("--json", action="store_true",
                   help="print the result (file, hash, report, checks) as one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        from design.synthesize import design
    except ImportError as err:
        raise DesignError(f"the design toolchain is not installed ({err.name} missing): "
                          "pip install 'damper-gateway[design]'") from None
    if len(args.noise) not in (1, 2):
        raise DesignError("--noise takes one value or two (sprung, unsprung)")
    noise = (args.noise[0], args.noise[-1])
    params = Parameters.from_toml(args.parameters) if args.parameters else Parameters()
    try:
        sensor = SensorModel(args.sensor_cutoff_hz, args.sensor_order, args.sensor_delay_ms * 1e-3)
    except ParameterError as err:
        raise DesignError(f"--sensor-…: {err}") from None
    out = Path(args.out or f"observer-{args.method}-{args.rate:g}hz.json")
    check_output_path(out, DesignError, "observer file", inputs=(args.parameters,))
    spec = DesignSpec(method=args.method, rate_hz=args.rate, u_max=args.u_max,
                      road_class=args.road_class, speed_mps=args.speed,
                      road_scale=args.road_scale, noise_rms_mps2=noise,
                      er_force_psd=args.er_psd, body_force_rms=args.body_force_rms,
                      body_force_bandwidth=args.body_force_bandwidth, decay_rate=args.decay_rate,
                      offset_drift=args.offset_drift, sensor=sensor,
                      adapt_ms=ADAPT_MS if args.adapt else (),
                      adapt_c0=ADAPT_C0 if args.adapt else (),
                      epsilon=args.epsilon, parameters=params)
    result = design(spec)
    try:
        result.observer.save(out)
    except OSError as err:
        raise DesignError(f"{out}: cannot write the observer file: {err.strerror}") from None
    if args.json:
        ver = result.verification
        print(json.dumps({"output": str(out), "sha256": result.observer.sha256,
                          "method": args.method, "rate_hz": args.rate, "report": result.report,
                          "verification": None if ver is None else
                          {"passed": ver.passed, "checks": ver.as_dict()},
                          "seconds": result.seconds}))
        return 0
    for line in result.report:
        print(line)
    if result.verification is not None:
        for check in result.verification.checks:
            print(f"  {check}")
    print(f"wrote {out} (sha256 {result.observer.sha256[:16]}…) in {result.seconds:.2f} s")
    return 0

