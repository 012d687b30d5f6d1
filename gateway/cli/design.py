"""``damper-gateway design``: synthesize, verify and write an observer file.

Needs the design toolchain (cvxpy, Clarabel): ``pip install 'damper-gateway[design]'``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from design.spec import METHODS, DesignSpec
from gateway.cli import finite
from gateway.errors import DesignError
from gateway.fsutil import check_output_path
from gateway.model import Parameters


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
    out = Path(args.out or f"observer-{args.method}-{args.rate:g}hz.json")
    check_output_path(out, DesignError, "observer file", inputs=(args.parameters,))
    params = Parameters.from_toml(args.parameters) if args.parameters else Parameters()
    spec = DesignSpec(method=args.method, rate_hz=args.rate, u_max=args.u_max,
                      road_class=args.road_class, speed_mps=args.speed,
                      road_scale=args.road_scale, noise_rms_mps2=noise,
                      er_force_psd=args.er_psd, body_force_rms=args.body_force_rms,
                      body_force_bandwidth=args.body_force_bandwidth, decay_rate=args.decay_rate,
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

