"""``damper-gateway analyze``: error frequency responses and the robustness study."""

from __future__ import annotations

import argparse
from pathlib import Path

from gateway.cli import load_observer
from gateway.errors import DesignError
from gateway.fsutil import ensure_directory


def add_subparser(sub: argparse._SubParsersAction, parents: list) -> None:
    p = sub.add_parser(
        "analyze", parents=parents, help="frequency responses and robustness of an observer",
        description="Plot the estimation-error frequency responses (road and sensor noise to "
                    "each state and the force) and run the robustness study over the Table 2 "
                    "uncertainty (every vertex, and random plants through the nonlinear "
                    "model), against the paper's published gain.")
    p.add_argument("--observer", metavar="FILE", help="observer file (default: the shipped one)")
    p.add_argument("--reference", metavar="FILE",
                   help="observer to compare with (default: the paper's published gain)")
    p.add_argument("--out", metavar="DIR", default="analysis", help="output directory (default analysis/)")
    p.add_argument("--draws", type=int, default=20, help="random plants to simulate (default 20)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        from design.analysis import analyze, format_summary
        from design.paper import published_observer
    except ImportError as err:
        raise DesignError(f"analyze needs the design toolchain ({err.name} missing): "
                          "pip install 'damper-gateway[design]'") from None
    if args.draws < 0:
        raise DesignError(f"--draws {args.draws}: expected >= 0")
    obs = load_observer(args.observer)
    if args.reference:
        ref = load_observer(args.reference)
    else:
        ref = published_observer(obs.sample_rate_hz, obs.parameters)
    out = ensure_directory(Path(args.out), DesignError, "output directory (--out)")
    summary = analyze(obs, ref, out, draws=args.draws)
    print(format_summary(summary))
    for name in ("frequency-response.png", "robustness.png", "summary.json", "summary.txt"):
        if (out / name).exists():
            print(f"wrote {out / name}")
    return 0
