"""The loop under bus and sensor faults: one table, fault by fault, next to the goals.

    python bench/faults.py [--duration S] [--plot out/faults-loss.png]

Each row injects one fault (``gateway.faults``) into the frames of a simulated ISO 8608
class C run (1 kHz, frames received 50 µs after their sample instant) and feeds them through
``Gateway.handle`` with their receive timestamps, as the daemon and the replay do. Figures:

- *reaction*: from the fault's start to the first force frame with the status that says so;
- *NRMSE ×*: force NRMSE over the answered samples, as a multiple of the fault-free run's
  over the same samples: during the fault window, and after it (window end + 0.5 s → end);
- *recovery*: from the window's end until the force error stays within the fault-free
  run's error + 1 % of the true force span for good (and the status is back to OK);
- the loop's counters that the fault should move.

The plot is the force NRMSE against the loss rate: the gateway as built (rare short gaps
interpolated, otherwise prediction and the gain switched on loss, ``gateway.bridging``),
without the gain switch, and prediction alone (the loop before).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

import gateway.daemon as daemon
from gateway.bridging import LossGain
from gateway.codec import NetworkCodec, Status
from gateway.config import Config
from gateway.daemon import Gateway
from gateway.faults import Fault, FaultInjector, FaultPlan, frame_stream
from gateway.observer import ObserverFile
from gateway.plant import Simulation, simulate
from gateway.scenarios import load_scenario

CORNER = "RL"


@dataclass
class Run:
    k: np.ndarray  #: sample index of each answered accelerometer frame
    t: np.ndarray  #: its receive time
    force: np.ndarray
    status: np.ndarray
    gateway: Gateway


def run(
    sim: Simulation,
    faults: tuple[Fault, ...] = (),
    *,
    seed: int = 1,
    observer: ObserverFile | None = None,
    config: Config | None = None,
) -> Run:
    """Feed the faulted frames through a fresh gateway."""
    config = config or Config(corners=(CORNER,))
    codec = NetworkCodec()
    gw = Gateway(config, observer=observer, codec=codec)
    loop = gw.corners[CORNER]
    injector = FaultInjector(FaultPlan(faults, seed), CORNER) if faults else None
    stream = frame_stream(sim, loop.accel, loop.duty, None, injector)
    ks, ts, fs, ss = [], [], [], []
    force = loop.force
    for t, msg, k in stream:
        out = gw.handle(msg, t)
        if out is not None:
            v = force.decode(out.data)
            ks.append(k)
            ts.append(t)
            fs.append(v["DamperForce"])
            ss.append(int(v["Status"]))
    return Run(np.array(ks), np.array(ts), np.array(fs), np.array(ss), gw)


def _nrmse(r: Run, sim: Simulation, lo: float, hi: float) -> float:
    span = float(sim.force_n.max() - sim.force_n.min())
    m = (r.t >= lo) & (r.t < hi) & (r.k >= 0)
    if not m.any():
        return math.nan
    e = r.force[m] - sim.force_n[r.k[m]]
    return float(np.sqrt(np.mean(e * e)) / span)


def _ratio(r: Run, base: Run, sim: Simulation, lo: float, hi: float) -> float:
    b = _nrmse(base, sim, lo, hi)
    return _nrmse(r, sim, lo, hi) / b if b > 0 else math.nan


def _reaction(r: Run, status: Status, start: float) -> float:
    m = (r.t >= start) & (r.status == int(status))
    return float(r.t[m][0] - start) if m.any() else math.nan


def _recovery(r: Run, base: Run, sim: Simulation, end: float, final: Status = Status.OK) -> float:
    """From ``end`` until the force error stays within the fault-free run's error at the
    same sample + 1 % of the true force span (what the fault costs, not the observer's own
    error), with the status back to ``final``."""
    span = float(sim.force_n.max() - sim.force_n.min())
    e_base = np.full(len(sim.force_n), np.inf)
    e_base[base.k] = np.abs(base.force - sim.force_n[base.k])
    after = r.t >= end
    e = np.abs(r.force - sim.force_n[r.k])
    bad = after & ((e > e_base[r.k] + 0.01 * span) | (r.status != int(final)))
    if not bad.any():
        return 0.0
    return float(r.t[bad][-1] - end) + 1e-3


def _fmt(v: float, unit: str = "", digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if unit == "ms":
        return f"{v * 1e3:.1f} ms"
    return f"{v:.{digits}f}{unit}"


def table(duration_s: float) -> list[dict]:
    sim = simulate(replace(load_scenario("iso-c"), duration_s=duration_s))
    base = run(sim)
    end_t = float(sim.time_s[-1])
    a, w = 2.0, 1.0  # the fault window [a, a + w) for the windowed rows
    rows = []

    def row(
        name, faults, goal, *, status=None, window=(a, a + w), keys=(), check=None, whole=False
    ):
        r = run(sim, tuple(faults))
        c = r.gateway.corners[CORNER].counters
        lo, hi = (0.5, end_t + 1) if whole else window
        during = _ratio(r, base, sim, lo, hi)
        after = _ratio(r, base, sim, hi + 0.5, end_t + 1) if not whole else math.nan
        entry = {
            "fault": name,
            "goal": goal,
            "reaction_s": _reaction(r, status, window[0]) if status else math.nan,
            "nrmse_during_x": during,
            "nrmse_after_x": after,
            "recovery_s": _recovery(r, base, sim, hi) if not whole else math.nan,
            "counters": {k: getattr(c, k) for k in keys},
            "max_abs_force_n": float(np.max(np.abs(r.force))),
        }
        entry["met"] = check(entry) if check else None
        rows.append(entry)

    row(
        "10 % of accel frames lost at random",
        [Fault("drop", rate=0.1)],
        "≤ ×1.5",
        whole=True,
        keys=("lost", "interpolated", "bridged"),
        check=lambda e: e["nrmse_during_x"] <= 1.5,
    )
    row(
        "30 % of accel frames lost at random",
        [Fault("drop", rate=0.3)],
        "≤ ×3",
        whole=True,
        keys=("lost", "interpolated", "bridged"),
        check=lambda e: e["nrmse_during_x"] <= 3.0,
    )
    row(
        "1 % of accel frames swapped with their neighbour",
        [Fault("reorder", rate=0.01)],
        "≤ ×1.2, a late frame costs ≤ 1 sample",
        whole=True,
        keys=("late", "lost", "bridged"),
        check=lambda e: e["nrmse_during_x"] <= 1.2,
    )
    for n in (14, 29):
        row(
            f"a gap of {n} frames",
            [Fault("drop", start_s=a, duration_s=(n - 0.5) * 1e-3)],
            f"lost = {n}",
            window=(a, a + n * 1e-3),
            keys=("lost", "repeated"),
            check=lambda e, n=n: e["counters"]["lost"] == n and e["counters"]["repeated"] == 0,
        )
    row(
        "sender restarts its counter, nothing lost",
        [Fault("restart_counter", start_s=a)],
        "≤ 1 sample disturbed",
        window=(a, a + 0.01),
        keys=("restarts", "lost", "bridged", "late"),
        check=lambda e: e["counters"]["bridged"] <= 1,
    )
    row(
        "valid CRC, counter 15 (ACCEL, 1 %)",
        [Fault("bad_counter", rate=0.01)],
        "rejected, counted",
        whole=True,
        keys=("bad_counter", "bad_crc"),
        check=lambda e: e["counters"]["bad_counter"] > 0 and e["counters"]["bad_crc"] == 0,
    )
    row(
        "valid CRC, counter 15 (DUTY, all)",
        [Fault("bad_counter", message="duty")],
        "rejected, counted; DEGRADED",
        whole=True,
        keys=("bad_counter", "duty"),
        status=Status.DEGRADED,
        check=lambda e: e["counters"]["duty"] == 0 and e["counters"]["bad_counter"] > 0,
    )
    row(
        "wrong DLC (1 %)",
        [Fault("wrong_length", rate=0.01)],
        "counted as wrong length",
        whole=True,
        keys=("wrong_length", "bad_crc"),
        check=lambda e: e["counters"]["wrong_length"] > 0 and e["counters"]["bad_crc"] == 0,
    )
    row(
        "accel values stuck for 1 s",
        [Fault("stuck", start_s=a, duration_s=w)],
        "flagged ≤ 50 ms; recovery ≤ 0.5 s",
        status=Status.SENSOR_FAULT,
        keys=("sensor_faults",),
        check=lambda e: e["reaction_s"] <= 0.05 and e["recovery_s"] <= 0.5,
    )
    row(
        "values railed at full scale for 0.2 s",
        [Fault("railed", start_s=a, duration_s=0.2)],
        "flagged at once; |F| plausible; recovery ≤ 0.5 s",
        status=Status.SENSOR_FAULT,
        window=(a, a + 0.2),
        keys=("sensor_faults",),
        check=lambda e: (
            e["reaction_s"] <= 0.0011
            and e["recovery_s"] <= 0.5
            and e["max_abs_force_n"] <= 2 * float(sim.force_n.max() - sim.force_n.min())
        ),
    )
    row(
        "duty-cycle frames stopped for 0.5 s",
        [Fault("duty_stop", start_s=a, duration_s=0.5)],
        "DEGRADED ≈ 101 ms after the last",
        status=Status.DEGRADED,
        window=(a, a + 0.5),
        keys=("duty",),
        check=lambda e: 0.09 <= e["reaction_s"] <= 0.112,
    )
    row(
        "5 % of accel frames duplicated",
        [Fault("duplicate", rate=0.05)],
        "no effect",
        whole=True,
        keys=("repeated",),
        check=lambda e: e["nrmse_during_x"] <= 1.01,
    )
    row(
        "jitter 0 … 0.9 ms on accel frames",
        [Fault("delay", jitter_s=0.9e-3)],
        "≤ ×1.2",
        whole=True,
        keys=("late", "lost", "unexpected"),
        check=lambda e: e["nrmse_during_x"] <= 1.2,
    )
    row(
        "1 % corrupted CRC",
        [Fault("corrupt_crc", rate=0.01)],
        "rejected, ≈ 1 % loss",
        whole=True,
        keys=("bad_crc", "bridged"),
        check=lambda e: e["counters"]["bad_crc"] > 0,
    )
    row(
        "offset +20 m/s² on z̈s for 1 s",
        [Fault("offset", start_s=a, duration_s=w, value=20.0, channel="sprung")],
        "flagged",
        status=Status.SENSOR_FAULT,
        keys=("sensor_faults",),
        check=lambda e: not math.isnan(e["reaction_s"]),
    )
    row(
        "noise burst 5 m/s² rms for 0.3 s",
        [Fault("noise_burst", start_s=a, duration_s=0.3, value=5.0)],
        "flagged or bounded",
        status=Status.SENSOR_FAULT,
        window=(a, a + 0.3),
        keys=("sensor_faults",),
        check=lambda e: e["recovery_s"] <= 0.5,
    )
    row(
        "babbling node (ID 0x001), 3 kHz, 1 s",
        [Fault("babble", start_s=a, duration_s=w, rate_hz=3000, frame_id=0x001)],
        "estimate unharmed",
        keys=("bad_crc", "lost"),
        check=lambda e: e["nrmse_during_x"] <= 1.01,
    )
    row(
        "babbling node on the accel ID, 2 kHz, 1 s",
        [Fault("babble", start_s=a, duration_s=w, rate_hz=2000)],
        "rejected (1/256 pass the CRC)",
        keys=("bad_crc", "bad_counter", "late", "repeated", "unexpected", "sensor_faults"),
        check=lambda e: e["counters"]["bad_crc"] > 1000,
    )
    return rows


def _no_loss_gain(observer: Any, *, per_member: bool = False) -> LossGain | None:
    """No gain switched on loss: interpolation and prediction only."""
    return None


def loss_curve(duration_s: float, rates: list[float]) -> dict[str, list[float]]:
    """NRMSE × loss-free against the loss rate: the gateway as built, without the gain
    switched on loss (interpolated steps, then prediction), and prediction alone."""
    sim = simulate(replace(load_scenario("iso-c"), duration_s=duration_s))
    base = run(sim)
    curves: dict[str, list[float]] = {
        "gain switched on loss (as built)": [],
        "interpolated steps, then prediction": [],
        "prediction alone": [],
    }
    keep_gain, keep_interp = daemon.loss_gain, daemon.INTERPOLATE_MAX
    for rate in rates:
        faults = (Fault("drop", rate=rate),) if rate > 0 else ()
        for name, gain, interp in zip(
            curves, (keep_gain, None, None), (keep_interp, keep_interp, 0), strict=True
        ):
            daemon.loss_gain = gain if gain is not None else _no_loss_gain
            daemon.INTERPOLATE_MAX = interp
            try:
                curves[name].append(_ratio(run(sim, faults), base, sim, 0.5, 1e9))
            finally:
                daemon.loss_gain, daemon.INTERPOLATE_MAX = keep_gain, keep_interp
    return curves


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0, help="seconds of ISO C (default 6)")
    ap.add_argument("--plot", default="out/faults-loss.png", help="NRMSE vs loss rate (PNG)")
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args()
    rows = table(args.duration)
    head = (
        f"{'fault':52s} {'reaction':>9s} {'NRMSE× during':>13s} {'after':>6s} "
        f"{'recovery':>9s}  {'met':4s} goal; counters"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        met = {True: "yes", False: "NO", None: ""}[r["met"]]
        counters = " ".join(f"{k}={v}" for k, v in r["counters"].items())
        print(
            f"{r['fault']:52s} {_fmt(r['reaction_s'], 'ms'):>9s} "
            f"{_fmt(r['nrmse_during_x']):>13s} {_fmt(r['nrmse_after_x']):>6s} "
            f"{_fmt(r['recovery_s'], 'ms'):>9s}  {met:4s} {r['goal']}; {counters}; "
            f"max|F| {r['max_abs_force_n']:.1f} N"
        )
    if not args.no_plot:
        rates = [0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5]
        curves = loss_curve(args.duration, rates)
        print("\nforce NRMSE × loss-free against the loss rate")
        print(f"{'loss rate':>9s}  " + "  ".join(f"{n:>36s}" for n in curves))
        for i, q in enumerate(rates):
            print(f"{q:9.2f}  " + "  ".join(f"{c[i]:36.2f}" for c in curves.values()))
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for (name, c), style in zip(curves.items(), ("o-", "s--", "^:"), strict=True):
            ax.plot(np.array(rates) * 100, c, style, label=name)
        ax.axhline(1.5, color="grey", lw=0.8, ls=":")
        ax.axhline(3.0, color="grey", lw=0.8, ls=":")
        ax.set_xlabel("accelerometer frames lost at random (%)")
        ax.set_ylabel("force NRMSE / loss-free")
        ax.set_title("ISO 8608 C, 1 kHz, through Gateway.handle")
        ax.grid(alpha=0.3)
        ax.legend()
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
