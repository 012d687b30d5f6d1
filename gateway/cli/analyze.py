"""``damper-gateway analyze``: error frequency responses, the robustness study and the
sensitivity to each effect a vehicle adds."""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Collection
from pathlib import Path
from typing import TYPE_CHECKING

from gateway.cli.common import check_scenario_size, finite, load_observer, load_scenario_checked
from gateway.cli.fleet import quiet_cluster_logs
from gateway.errors import DesignError
from gateway.util.deps import install_hint, require
from gateway.util.fsutil import ensure_directory

if TYPE_CHECKING:
    from gateway.sim import Scenario

_HOST = r"(?:\[[0-9A-Fa-f:.]+\]|[^\s/:\[\]]+)"
#: a dask scheduler address: PROTOCOL://HOST[:PORT], HOST:PORT (tcp), or inproc://…
SCHEDULER_ADDRESS = re.compile(
    rf"(?:tcp|tls|ucx|ws|wss)://{_HOST}(?::\d{{1,5}})?/?|{_HOST}:\d{{1,5}}|inproc://\S+"
)


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "analyze",
        parents=parents,
        help="frequency responses and robustness of an observer",
        description="Plot the estimation-error frequency responses (road and sensor noise to "
        "each state and the force) and run the robustness study over the Table 2 "
        "uncertainty (every vertex, and random plants through the nonlinear "
        "model), against the paper's published gain; with --sensitivity, the force "
        "NRMSE against each effect a vehicle adds, one at a time.",
    )
    p.add_argument("--observer", metavar="FILE", help="observer file (default: the shipped one)")
    p.add_argument(
        "--reference",
        metavar="FILE",
        help="observer to compare with (default: the paper's published gain)",
    )
    p.add_argument(
        "--out", metavar="DIR", default="analysis", help="output directory (default analysis/)"
    )
    _add_draw_options(p)
    _add_sensitivity_options(p)
    p.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object on stdout"
    )
    p.set_defaults(func=run)


def _add_draw_options(p: argparse.ArgumentParser) -> None:
    """The random plants and where they run (dask)."""
    d = p.add_argument_group(
        "random plants in the Table 2 box (robustness.png, draws.csv), on dask when installed"
    )
    d.add_argument("--draws", type=int, default=20, help="random plants to simulate (default 20)")
    d.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        help="the effects the plants run under (sensors, actuator, damper, road, duty "
        "cycle; a one-corner scenario; default: ISO C, u switching, ideal sensors, 5 s)",
    )
    d.add_argument(
        "--draw-duration",
        type=finite,
        metavar="S",
        help="seconds simulated per plant (default: the scenario's; 5 s without one)",
    )
    where = d.add_mutually_exclusive_group()
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running dask scheduler, tcp://HOST:PORT (its workers need damper-gateway[design])",
    )
    where.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the local cluster (default: the cores; 0: in this process)",
    )
    d.add_argument(
        "--connect-timeout",
        type=finite,
        default=10.0,
        metavar="S",
        help="how long to try to reach the scheduler and one of its workers (default 10 s)",
    )


def _add_sensitivity_options(p: argparse.ArgumentParser) -> None:
    """The one-at-a-time sensitivity study."""
    g = p.add_argument_group("sensitivity to each effect a vehicle adds (sensitivity.png, .json)")
    g.add_argument(
        "--sensitivity",
        action="store_true",
        help="sweep each effect alone: offsets, cut-off, sensor and actuator delay, "
        "each Table 2 parameter, damper asymmetry and hysteresis",
    )
    g.add_argument(
        "--effects",
        metavar="NAME,…",
        help="only these effects (sprung_offset, unsprung_offset, cutoff, "
        "sensor_delay, actuator_delay, asymmetry, hysteresis, ms, mus, ks, kt, "
        "k0, c0, k1, c1, fc, tau)",
    )
    g.add_argument("--points", type=int, default=5, help="values per sweep (default 5)")
    g.add_argument(
        "--duration",
        type=finite,
        default=6.0,
        metavar="S",
        help="seconds simulated per value (default 6)",
    )


def run(args: argparse.Namespace) -> int:
    try:
        from design.analysis import analyze, format_summary
        from design.paper import published_observer
    except ImportError as err:
        raise DesignError(
            f"analyze needs the design toolchain ({err.name} missing): {install_hint('design')}"
        ) from None
    from design.analysis import EFFECTS

    require("analyze", "design", "matplotlib")  # its figures: checked before the work

    base, effects = _checked(args, EFFECTS)
    sensitive = args.sensitivity or effects is not None
    quiet_cluster_logs(args)
    obs = load_observer(args.observer)
    if args.reference:
        ref = load_observer(args.reference)
    else:
        ref = published_observer(obs.sample_rate_hz, obs.parameters)
    out = ensure_directory(Path(args.out), DesignError, "output directory (--out)")
    summary = analyze(
        obs,
        ref,
        out,
        draws=args.draws,
        sensitivity_effects=effects,
        sensitivity_points=args.points if sensitive else 0,
        sensitivity_duration_s=args.duration,
        draw_base=base,
        draw_duration_s=args.draw_duration,
        workers=args.workers,
        scheduler=args.scheduler,
        connect_timeout_s=args.connect_timeout,
    )
    for note in summary["random_draws"].get("notes", []):
        print(f"note: {note}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, default=float))
        return 0
    print(format_summary(summary))
    _print_written(out)
    return 0


def _checked(
    args: argparse.Namespace, known: Collection[str]
) -> tuple[Scenario | None, list[str] | None]:
    """The options checked, in order, before any work: the draws' base scenario (or None)
    and the sensitivity's effects (or None: every one)."""
    if args.draws < 0:
        raise DesignError(f"--draws {args.draws}: expected >= 0")
    if args.workers is not None and args.workers < 0:
        raise DesignError(f"--workers {args.workers}: expected >= 0")
    if not args.connect_timeout > 0:
        raise DesignError(f"--connect-timeout {args.connect_timeout:g}: expected > 0 s")
    if args.scheduler is not None and not SCHEDULER_ADDRESS.fullmatch(args.scheduler):
        raise DesignError(
            f"--scheduler {args.scheduler!r}: expected a dask scheduler address, "
            "tcp://HOST:PORT (or tls://, ucx://, ws://, wss://, inproc://)"
        )
    if args.draw_duration is not None and not args.draw_duration > 1.0:
        raise DesignError(
            f"--draw-duration {args.draw_duration}: expected > 1 s (the first 0.5 s is skipped)"
        )
    base = None
    if args.scenario:
        base = load_scenario_checked(args.scenario)
        if base.vehicle is not None:
            raise DesignError(
                f"--scenario {args.scenario}: a vehicle scenario; the random plants are one "
                "quarter car each: give a one-corner scenario"
            )
    if args.points < 2:
        raise DesignError(f"--points {args.points}: expected >= 2")
    if not args.duration > 1.0:
        raise DesignError(
            f"--duration {args.duration}: expected > 1 s (the first 0.5 s is skipped)"
        )
    effects = _effects(args.effects, known) if args.effects else None
    if base is not None:
        check_scenario_size(base.with_overrides(duration_s=args.draw_duration))
    return base, effects


def _effects(text: str, known: Collection[str]) -> list[str]:
    """The effects ``--effects`` names, each one known."""
    effects = [e.strip() for e in text.split(",") if e.strip()]
    if not effects:
        raise DesignError(
            f"--effects {text!r}: no effect named (expected some of "
            f"{', '.join(known)}, separated by commas)"
        )
    bad = [e for e in effects if e not in known]
    if bad:
        raise DesignError(
            f"--effects: unknown effect {bad[0]!r} (expected one of {', '.join(known)})"
        )
    return effects


def _print_written(out: Path) -> None:
    """A line for each file the analysis wrote."""
    for name in (
        "frequency-response.png",
        "robustness.png",
        "draws.csv",
        "sensitivity.png",
        "sensitivity.json",
        "summary.json",
        "summary.txt",
    ):
        if (out / name).exists():
            print(f"wrote {out / name}")
