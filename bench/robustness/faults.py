"""The loop under bus and sensor faults: a fault matrix, row by row, next to the goals.

    python bench/robustness/faults.py [--duration S] [--only TEXT] [--observer FILE]
                           [--scenario NAME] [--plot out/faults-loss.png | --no-plot]

Each row (a :class:`Spec` of :func:`specs`: the faults, the goal and its check) injects its
faults (``gateway.sim.faults``) into the frames of a simulated ISO 8608 class C run (1 kHz,
or ``--scenario``'s: ``iso-d-lowpass-100-2nd`` bridges a second-order sensor's members,
frames received 50 µs after their sample instant) and feeds them through
``Gateway.handle`` with their receive timestamps, as the daemon and the replay do. Figures:

- *reaction*: from the fault's start to the first force frame with the status that says so;
- *NRMSE ×*: force NRMSE over the answered samples, as a multiple of the reference run's
  (fault-free, or the row's background faults) over the same samples: during the fault
  window (the whole run for a fault all along), and after it (window end + 0.5 s → end);
- *recovery*: from the window's end until the force error stays within the reference
  run's error + 1 % of the true force span for good (and the status is back to OK);
- *SF frames*: force frames sent with status SENSOR_FAULT (0 for a plausible signal);
- the loop's counters that the fault should move.

The first rows are the goals the loop was built to; the rest are variants of them (bursty
loss, reordering by more than one frame, late frames, random restarts, sensor faults per
axis, spikes, offsets, drift, combinations), each with the handling judged right for it.

The plot is the force NRMSE against the loss rate: the gateway as built (prediction and
the gain switched on loss, ``gateway.observer.bridging``), without the gain switch (interpolated
steps for gaps up to 3 samples, prediction beyond), and prediction alone.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

import gateway.runtime.corner as daemon
from gateway.bus.codec import Status
from gateway.observer import ObserverFile
from gateway.observer.bridging import LossGain
from gateway.sim import load_scenario
from gateway.sim.faults import Fault
from gateway.sim.plant import Simulation, simulate
from gateway.util.progress import progress

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common.faultrun import CORNER, nrmse, run
from bench.common.harness import Run


def _ratio(r: Run, base: Run, sim: Simulation, lo: float, hi: float) -> float:
    b = nrmse(base, sim, lo, hi)
    return nrmse(r, sim, lo, hi) / b if b > 0 else math.nan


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


@dataclass(frozen=True)
class Spec:
    """One row of the fault matrix: the faults, the goal (text and check), what to measure.

    ``window``: the fault's window (s) for the during/after figures and the recovery,
    None: the whole run (a fault all along); ``status``: the status whose first frame
    after the window's start is the reaction; ``keys``: the counters shown; ``check``:
    the goal on the row's figures (``nrmse_during_x``, ``reaction_s``, ``recovery_s``,
    ``counters``, ``max_abs_force_n``, ``fault_frames``: force frames sent with
    SENSOR_FAULT, ``resets``). The reference run has the ``background`` faults (none: the
    fault-free run), so a combination's figures are what the windowed fault adds."""

    name: str
    faults: tuple[Fault, ...]
    goal: str
    check: Callable[[dict[str, Any]], bool]
    window: tuple[float, float] | None = None
    status: Status | None = None
    keys: tuple[str, ...] = ()
    background: tuple[Fault, ...] = ()  #: faults of the reference run too (combinations)


A, W = 2.0, 1.0  #: the fault window [A, A + W) of the windowed rows
LOSS = ("lost", "bridged", "resets", "sensor_faults")
SENSOR = ("sensor_faults", "sensor_fault_frames", "resets")


def _flagged(at_most_s: float, recovery_s: float = 0.5) -> Callable[[dict[str, Any]], bool]:
    return lambda e: e["reaction_s"] <= at_most_s and e["recovery_s"] <= recovery_s


def _not_flagged(at_most_x: float) -> Callable[[dict[str, Any]], bool]:
    """A plausible signal: no SENSOR_FAULT frame, no reset, NRMSE within the bound."""
    return lambda e: (
        e["fault_frames"] == 0 and e["resets"] == 0 and e["nrmse_during_x"] <= at_most_x
    )


def _loss(at_most_x: float) -> Callable[[dict[str, Any]], bool]:
    return lambda e: (
        e["nrmse_during_x"] <= at_most_x and e["fault_frames"] == 0 and e["resets"] == 0
    )


def _counted(n: int) -> Callable[[dict[str, Any]], bool]:
    return lambda e: e["counters"]["lost"] == n and e["counters"]["repeated"] == 0


def _goals_loss() -> list[Spec]:
    """The goals: random loss, swapped neighbours, gaps."""
    rows = [
        Spec(
            "10 % of accel frames lost at random",
            (Fault("drop", rate=0.1),),
            "≤ ×1.5",
            _loss(1.5),
            keys=LOSS,
        ),
        Spec(
            "30 % of accel frames lost at random",
            (Fault("drop", rate=0.3),),
            "≤ ×3",
            _loss(3.0),
            keys=LOSS,
        ),
        Spec(
            "1 % of accel frames swapped with their neighbour",
            (Fault("reorder", rate=0.01),),
            "≤ ×1.2, a late frame costs ≤ 1 sample",
            _loss(1.2),
            keys=("late", "lost", "repaired"),
        ),
    ]
    for n in (14, 29):
        rows.append(
            Spec(
                f"a gap of {n} frames",
                (Fault("drop", start_s=A, duration_s=(n - 0.5) * 1e-3),),
                f"lost = {n}",
                _counted(n),
                window=(A, A + n * 1e-3),
                keys=("lost", "repeated"),
            )
        )
    return rows


def _goals_protocol() -> list[Spec]:
    """The goals: a counter restart, valid CRCs with counter 15, a wrong DLC."""
    return [
        Spec(
            "sender restarts its counter, nothing lost",
            (Fault("restart_counter", start_s=A),),
            "≤ 1 sample disturbed",
            lambda e: e["counters"]["bridged"] <= 1,
            window=(A, A + 0.01),
            keys=("restarts", "lost", "bridged", "late"),
        ),
        Spec(
            "valid CRC, counter 15 (ACCEL, 1 %)",
            (Fault("bad_counter", rate=0.01),),
            "rejected, counted",
            lambda e: e["counters"]["bad_counter"] > 0 and e["counters"]["bad_crc"] == 0,
            keys=("bad_counter", "bad_crc"),
        ),
        Spec(
            "valid CRC, counter 15 (DUTY, all)",
            (Fault("bad_counter", message="duty"),),
            "rejected, counted; DEGRADED",
            lambda e: e["counters"]["duty"] == 0 and e["counters"]["bad_counter"] > 0,
            status=Status.DEGRADED,
            keys=("bad_counter", "duty"),
        ),
        Spec(
            "wrong DLC (1 %)",
            (Fault("wrong_length", rate=0.01),),
            "counted as wrong length",
            lambda e: e["counters"]["wrong_length"] > 0 and e["counters"]["bad_crc"] == 0,
            keys=("wrong_length", "bad_crc"),
        ),
    ]


def _goals_sensor_and_duty(span_n: float) -> list[Spec]:
    """The goals: values stuck or railed, the duty-cycle frames stopped."""
    w = (A, A + W)
    return [
        Spec(
            "accel values stuck for 1 s",
            (Fault("stuck", start_s=A, duration_s=W),),
            "flagged ≤ 50 ms; recovery ≤ 0.5 s",
            _flagged(0.05),
            window=w,
            status=Status.SENSOR_FAULT,
            keys=SENSOR,
        ),
        Spec(
            "values railed at full scale for 0.2 s",
            (Fault("railed", start_s=A, duration_s=0.2),),
            "flagged at once; |F| plausible; recovery ≤ 0.5 s",
            lambda e: _flagged(0.0011)(e) and e["max_abs_force_n"] <= 2 * span_n,
            window=(A, A + 0.2),
            status=Status.SENSOR_FAULT,
            keys=SENSOR,
        ),
        Spec(
            "duty-cycle frames stopped for 0.5 s",
            (Fault("duty_stop", start_s=A, duration_s=0.5),),
            "DEGRADED ≈ 101 ms after the last",
            lambda e: 0.09 <= e["reaction_s"] <= 0.112,
            window=(A, A + 0.5),
            status=Status.DEGRADED,
            keys=("duty",),
        ),
    ]


def _goals_more() -> list[Spec]:
    """The goals: duplicates, jitter, corrupted CRCs, an offset, a noise burst, babbling
    nodes."""
    w = (A, A + W)
    return [
        Spec(
            "5 % of accel frames duplicated",
            (Fault("duplicate", rate=0.05),),
            "no effect",
            _loss(1.01),
            keys=("repeated",),
        ),
        Spec(
            "jitter 0 … 0.9 ms on accel frames",
            (Fault("delay", jitter_s=0.9e-3),),
            "≤ ×1.2",
            _loss(1.2),
            keys=("late", "lost", "unexpected"),
        ),
        Spec(
            "1 % corrupted CRC",
            (Fault("corrupt_crc", rate=0.01),),
            "rejected, ≈ 1 % loss",
            lambda e: e["counters"]["bad_crc"] > 0 and _loss(1.2)(e),
            keys=("bad_crc", "bridged"),
        ),
        Spec(
            "offset +20 m/s² on z̈s for 1 s",
            (Fault("offset", start_s=A, duration_s=W, value=20.0, channel="sprung"),),
            "flagged at once; recovery ≤ 0.5 s",
            _flagged(0.0011),
            window=w,
            status=Status.SENSOR_FAULT,
            keys=SENSOR,
        ),
        Spec(
            "noise burst 5 m/s² rms for 0.3 s",
            (Fault("noise_burst", start_s=A, duration_s=0.3, value=5.0),),
            "flagged; recovery ≤ 0.5 s",
            _flagged(0.05),
            window=(A, A + 0.3),
            status=Status.SENSOR_FAULT,
            keys=SENSOR,
        ),
        Spec(
            "babbling node (ID 0x001), 3 kHz, 1 s",
            (Fault("babble", start_s=A, duration_s=W, rate_hz=3000, frame_id=0x001),),
            "estimate unharmed",
            _loss(1.01),
            window=w,
            keys=("bad_crc", "lost"),
        ),
        Spec(
            "babbling node on the accel ID, 2 kHz, 1 s",
            (Fault("babble", start_s=A, duration_s=W, rate_hz=2000),),
            "rejected (1/256 pass the CRC)",
            lambda e: e["counters"]["bad_crc"] > 1000,
            window=w,
            keys=("bad_crc", "bad_counter", "late", "repeated", "sensor_faults"),
        ),
    ]


def _variants_bus_loss() -> list[Spec]:
    """Variants, bus: bursty loss, DUTY frames lost."""
    rows: list[Spec] = []
    # a burst of n frames is a gap of n frames (the rows above): what it costs is the
    # prediction over the gap; goals: no flag, no reset, and the NRMSE bound given
    for rate, burst, goal in ((0.05, 4, 1.5), (0.1, 4, 3.0), (0.1, 20, 5.0), (0.3, 8, 6.0)):
        rows.append(
            Spec(
                f"bursty loss {rate:.0%}, bursts of {burst} (Gilbert–Elliott)",
                (Fault("bursty_drop", rate=rate, burst=burst),),
                f"≤ ×{goal:g}",
                _loss(goal),
                keys=LOSS,
            )
        )
    rows += [
        Spec(
            "30 % of DUTY frames lost",
            (Fault("drop", rate=0.3, message="duty"),),
            "≤ ×1.05, status OK",
            _not_flagged(1.05),
            keys=("duty_lost", "duty"),
        ),
        Spec(
            "DUTY frames lost in bursts of 8 (10 %)",
            (Fault("bursty_drop", rate=0.1, burst=8, message="duty"),),
            "≤ ×1.05, status OK",
            _not_flagged(1.05),
            keys=("duty_lost", "duty"),
        ),
    ]
    return rows


def _variants_bus_order() -> list[Spec]:
    """Variants, bus: swaps, late frames, duplicates, jitter."""
    return [
        Spec(
            "5 % of accel frames swapped with their neighbour",
            (Fault("reorder", rate=0.05),),
            "≤ ×1.2",
            _loss(1.2),
            keys=("late", "lost", "repaired"),
        ),
        Spec(
            "1 % of accel frames 2 late",
            (Fault("reorder", rate=0.01, distance=2),),
            "≤ ×1.2",
            _loss(1.2),
            keys=("late", "lost", "repaired"),
        ),
        Spec(
            "1 % of accel frames 3 late",
            (Fault("reorder", rate=0.01, distance=3),),
            "≤ ×1.2",
            _loss(1.2),
            keys=("late", "lost", "repaired"),
        ),
        Spec(
            "20 % of accel frames duplicated",
            (Fault("duplicate", rate=0.2),),
            "no effect",
            _loss(1.01),
            keys=("repeated",),
        ),
        Spec(
            "1 % of accel frames 2.5 ms late",
            (Fault("delay", rate=0.01, delay_s=2.5e-3),),
            "≤ ×1.2",
            _loss(1.2),
            keys=("late", "lost", "unexpected"),
        ),
        Spec(
            "jitter 0 … 1.5 ms on accel frames",
            (Fault("delay", jitter_s=1.5e-3),),
            "≤ ×1.5",
            _loss(1.5),
            keys=("late", "lost", "unexpected"),
        ),
        Spec(
            "jitter 0 … 3 ms on accel frames",
            (Fault("delay", jitter_s=3e-3),),
            "≤ ×3",
            _loss(3.0),
            keys=("late", "lost", "unexpected"),
        ),
    ]


def _variants_bus_protocol() -> list[Spec]:
    """Variants, bus: random counter restarts, corrupted CRCs, wrong DLCs."""
    return [
        Spec(
            "counter restarts at random (0.1 %)",
            (Fault("restart_counter", rate=1e-3),),
            "≤ 1 sample per restart; ≤ ×1.1",
            lambda e: e["counters"]["bridged"] <= e["counters"]["restarts"] and _loss(1.1)(e),
            keys=("restarts", "lost", "bridged", "late"),
        ),
        Spec(
            "DUTY counter restarts at random (1 %)",
            (Fault("restart_counter", rate=1e-2, message="duty"),),
            "status OK; ≤ ×1.01",
            _not_flagged(1.01),
            keys=("restarts", "duty"),
        ),
        Spec(
            "5 % corrupted CRC",
            (Fault("corrupt_crc", rate=0.05),),
            "≈ 5 % loss: ≤ ×1.5",
            _loss(1.5),
            keys=("bad_crc", "bridged"),
        ),
        Spec(
            "5 % wrong DLC",
            (Fault("wrong_length", rate=0.05),),
            "≈ 5 % loss: ≤ ×1.5",
            lambda e: e["counters"]["bad_crc"] == 0 and _loss(1.5)(e),
            keys=("wrong_length", "bad_crc"),
        ),
    ]


def _variants_sensor_stuck(span_n: float) -> list[Spec]:
    """Variants, sensor: stuck per axis, stuck at zero, railed."""
    w = (A, A + W)
    rows: list[Spec] = []
    for ch in ("sprung", "unsprung", "both"):
        for d in (0.2, 3.0):
            rows.append(
                Spec(
                    f"stuck {d:g} s, {ch}",
                    (Fault("stuck", start_s=A, duration_s=d, channel=ch),),
                    "flagged ≤ 50 ms; recovery ≤ 0.5 s",
                    _flagged(0.05),
                    window=(A, A + d),
                    status=Status.SENSOR_FAULT,
                    keys=SENSOR,
                )
            )
    for ch in ("sprung", "both"):
        rows.append(
            Spec(
                f"stuck at zero 1 s, {ch}",
                (Fault("constant", start_s=A, duration_s=W, channel=ch),),
                "flagged ≤ 50 ms; recovery ≤ 0.5 s",
                _flagged(0.05),
                window=w,
                status=Status.SENSOR_FAULT,
                keys=SENSOR,
            )
        )
    for v, ch in ((1.0, "unsprung"), (-1.0, "sprung"), (-1.0, "both")):
        rows.append(
            Spec(
                f"railed at {'+' if v > 0 else '−'} full scale 0.2 s, {ch}",
                (Fault("railed", start_s=A, duration_s=0.2, value=v, channel=ch),),
                "flagged at once; |F| plausible; recovery ≤ 0.5 s",
                lambda e: _flagged(0.0011)(e) and e["max_abs_force_n"] <= 2 * span_n,
                window=(A, A + 0.2),
                status=Status.SENSOR_FAULT,
                keys=SENSOR,
            )
        )
    for v, ch in ((30.0, "sprung"), (-60.0, "unsprung")):
        rows.append(
            Spec(
                f"single spike {v:+g} m/s² on {ch}",
                (Fault("offset", start_s=A, duration_s=0.9e-3, value=v, channel=ch),),
                "flagged at once; ≤ ×1.05 over the run",
                lambda e: e["reaction_s"] <= 0.0011 and e["nrmse_whole_x"] <= 1.05,
                window=(A, A + 1e-3),
                status=Status.SENSOR_FAULT,
                keys=SENSOR,
            )
        )
    return rows


def _variants_sensor_signal() -> list[Spec]:
    """Variants, sensor: spikes, a smaller noise burst, step offsets, a slow drift."""
    rows: list[Spec] = []
    rows.append(
        Spec(
            "noise burst 1 m/s² rms for 0.3 s",
            (Fault("noise_burst", start_s=A, duration_s=0.3, value=1.0),),
            "flagged ≤ 50 ms; recovery ≤ 0.5 s",
            _flagged(0.05),
            window=(A, A + 0.3),
            status=Status.SENSOR_FAULT,
            keys=SENSOR,
        )
    )
    for v in (0.5, 1.0, 2.0):
        rows.append(
            Spec(
                f"step offset +{v:g} m/s² on z̈s (stays)",
                (Fault("offset", start_s=A, value=v, channel="sprung"),),
                "a plausible offset: not flagged, learnt (≤ ×2 after)",
                lambda e: e["fault_frames"] == 0 and e["nrmse_after_x"] <= 2.0,
                window=(A, A + W),
                keys=SENSOR,
            )
        )
    rows.append(
        Spec(
            "slow drift 0.2 m/s²/s on z̈us (stays)",
            (Fault("drift", start_s=A, value=0.2, channel="unsprung"),),
            "not flagged; ≤ ×2",
            _not_flagged(2.0),
            window=(A, A + W),
            keys=SENSOR,
        )
    )
    return rows


def _combinations() -> list[Spec]:
    """Combinations (the reference run has the background faults)."""
    w = (A, A + W)
    return [
        Spec(
            "5 % loss + 1 % swaps + 1 % duplicates + jitter 0.5 ms",
            (
                Fault("drop", rate=0.05),
                Fault("reorder", rate=0.01),
                Fault("duplicate", rate=0.01),
                Fault("delay", jitter_s=0.5e-3),
            ),
            "≤ ×1.8 (×1.5 · ×1.2)",
            _loss(1.8),
            keys=("lost", "late", "repeated", "repaired"),
        ),
        Spec(
            "10 % loss + stuck 1 s",
            (Fault("drop", rate=0.1), Fault("stuck", start_s=A, duration_s=W)),
            "flagged ≤ 50 ms; recovery ≤ 0.5 s (against 10 % loss alone)",
            _flagged(0.05),
            window=w,
            status=Status.SENSOR_FAULT,
            keys=(*SENSOR, "lost"),
            background=(Fault("drop", rate=0.1),),
        ),
        Spec(
            "bursty loss 10 % + 1 % bad CRC + 0.1 % restarts",
            (
                Fault("bursty_drop", rate=0.1, burst=4),
                Fault("corrupt_crc", rate=0.01),
                Fault("restart_counter", rate=1e-3),
            ),
            "≤ ×3 (as bursty 10 %)",
            _loss(3.0),
            keys=("lost", "bad_crc", "restarts"),
        ),
    ]


def specs(span_n: float) -> list[Spec]:
    """The fault matrix: the rows of the goals first, then the variants."""
    return [
        *_goals_loss(),
        *_goals_protocol(),
        *_goals_sensor_and_duty(span_n),
        *_goals_more(),
        *_variants_bus_loss(),
        *_variants_bus_order(),
        *_variants_bus_protocol(),
        *_variants_sensor_stuck(span_n),
        *_variants_sensor_signal(),
        *_combinations(),
    ]


def evaluate(spec: Spec, sim: Simulation, base: Run, observer: ObserverFile | None = None) -> dict:
    """Run one row and measure it (against ``base``, or its background faults' run)."""
    r = run(sim, spec.faults, observer=observer)
    if spec.background:
        base = run(sim, spec.background, observer=observer)
    c = r.gateway.corners[CORNER].counters
    end_t = float(sim.time_s[-1]) + 1.0
    whole = spec.window is None
    lo, hi = spec.window if spec.window is not None else (0.5, end_t)
    entry: dict[str, Any] = {
        "fault": spec.name,
        "goal": spec.goal,
        "reaction_s": _reaction(r, spec.status, lo) if spec.status else math.nan,
        "nrmse_during_x": _ratio(r, base, sim, lo, hi if hi - lo >= 0.05 else lo + 0.05),
        "nrmse_after_x": math.nan if whole else _ratio(r, base, sim, hi + 0.5, end_t),
        "nrmse_whole_x": _ratio(r, base, sim, 0.5, end_t),
        "recovery_s": math.nan if whole else _recovery(r, base, sim, hi),
        "counters": {k: getattr(c, k) for k in spec.keys},
        "max_abs_force_n": float(np.max(np.abs(r.force))),
        "fault_frames": int(np.sum(r.status == int(Status.SENSOR_FAULT))),
        "resets": c.resets,
    }
    entry["met"] = bool(spec.check(entry))
    return entry


def table(
    duration_s: float, observer: ObserverFile | None = None, scenario: str = "iso-c"
) -> list[dict]:
    sim = simulate(replace(load_scenario(scenario), duration_s=duration_s))
    base = run(sim, observer=observer)
    span = float(sim.force_n.max() - sim.force_n.min())
    return [evaluate(s, sim, base, observer) for s in progress(specs(span), desc="faults")]


def _no_loss_gain(observer: Any, *, per_member: bool = False) -> LossGain | None:
    """No gain switched on loss: interpolation and prediction only."""
    return None


def loss_curve(
    duration_s: float,
    rates: list[float],
    observer: ObserverFile | None = None,
    scenario: str = "iso-c",
) -> dict[str, list[float]]:
    """NRMSE × loss-free against the loss rate: the gateway as built, without the gain
    switched on loss (interpolated steps, then prediction), and prediction alone."""
    sim = simulate(replace(load_scenario(scenario), duration_s=duration_s))
    base = run(sim, observer=observer)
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
                r = run(sim, faults, observer=observer)
                curves[name].append(_ratio(r, base, sim, 0.5, 1e9))
            finally:
                daemon.loss_gain, daemon.INTERPOLATE_MAX = keep_gain, keep_interp
    return curves


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0, help="seconds of the run (default 6)")
    ap.add_argument(
        "--scenario",
        default="iso-c",
        help="the run's scenario, a shipped name or FILE.toml (default iso-c); e.g. "
        "iso-d-lowpass-100-2nd for the sensor hypotheses' bridging",
    )
    ap.add_argument("--plot", default="out/faults-loss.png", help="NRMSE vs loss rate (PNG)")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--observer", help="observer file (default: the shipped one)")
    ap.add_argument("--only", default="", help="rows whose name contains this text")
    args = ap.parse_args()
    observer = ObserverFile.load(args.observer) if args.observer else None
    sim = simulate(replace(load_scenario(args.scenario), duration_s=args.duration))
    base = run(sim, observer=observer)
    span = float(sim.force_n.max() - sim.force_n.min())
    chosen = [s for s in specs(span) if args.only.lower() in s.name.lower()]
    rows = [evaluate(s, sim, base, observer) for s in progress(chosen, desc="faults")]
    head = (
        f"{'fault':56s} {'reaction':>9s} {'NRMSE× during':>13s} {'after':>6s} "
        f"{'recovery':>9s} {'SF frames':>9s}  {'met':4s} goal; counters"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        met = {True: "yes", False: "NO", None: ""}[r["met"]]
        counters = " ".join(f"{k}={v}" for k, v in r["counters"].items())
        print(
            f"{r['fault']:56s} {_fmt(r['reaction_s'], 'ms'):>9s} "
            f"{_fmt(r['nrmse_during_x']):>13s} {_fmt(r['nrmse_after_x']):>6s} "
            f"{_fmt(r['recovery_s'], 'ms'):>9s} {r['fault_frames']:9d}  {met:4s} "
            f"{r['goal']}; {counters}; max|F| {r['max_abs_force_n']:.1f} N"
        )
    print(f"\n{sum(r['met'] for r in rows)} of {len(rows)} goals met")
    if not args.no_plot:
        rates = [0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5]
        curves = loss_curve(args.duration, rates, observer, args.scenario)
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
        ax.set_title(f"{sim.scenario.name}, 1 kHz, through Gateway.handle")
        ax.grid(alpha=0.3)
        ax.legend()
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
