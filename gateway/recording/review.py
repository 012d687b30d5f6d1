"""Review of a recording: the summary a person reads at a glance, and the plot."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gateway.codec import NetworkCodec, Status
from gateway.metrics import nrmse
from gateway.recording.reader import Recording


def bus_force_nrmse(force_n: np.ndarray, true_force_n: np.ndarray, rate_hz: float) -> float:
    """NRMSE of the force frames against the truth frames, paired sample by sample
    (the demo and the review both use this, so their figures agree)."""
    n = min(len(force_n), len(true_force_n))
    return nrmse(force_n[:n], true_force_n[:n], np.arange(n) / rate_hz)


@dataclass
class ForceSeries:
    t: np.ndarray
    force_n: np.ndarray
    status: np.ndarray
    true_force_n: np.ndarray | None
    road_m: np.ndarray | None
    duty: tuple[np.ndarray, np.ndarray] | None


def force_series(rec: Recording, codec: NetworkCodec, corner: str) -> ForceSeries:
    """The corner's force frames (those answering a sample), each with the truth frame the
    gateway had received last before it (file order), and the duty cycle."""
    force, truth, duty = (codec[f"{k}_{corner}"] for k in ("FORCE", "TRUTH", "DUTY"))
    t, f, st, tf, road, dt, du = [], [], [], [], [], [], []
    last_truth: dict | None = None
    for fr in rec.frames:
        if fr.id == force.frame_id and fr.direction == "tx":
            v = force.decode(fr.data)
            if v["Status"] != Status.STALE:
                t.append(fr.t), f.append(v["DamperForce"]), st.append(int(v["Status"]))
                tf.append(last_truth["TrueDamperForce"] if last_truth else np.nan)
                road.append(last_truth["RoadDisplacement"] if last_truth else np.nan)
        elif fr.id == truth.frame_id and fr.direction == "rx" and truth.check(fr.data)[0]:
            last_truth = truth.decode(fr.data)
        elif fr.id == duty.frame_id and fr.direction == "rx" and duty.check(fr.data)[0]:
            dt.append(fr.t), du.append(duty.decode(fr.data)["DutyCycle"])
    has_truth = bool(tf) and not np.all(np.isnan(tf))
    return ForceSeries(np.asarray(t), np.asarray(f), np.asarray(st, dtype=int),
                       np.asarray(tf) if has_truth else None,
                       np.asarray(road) if has_truth else None,
                       (np.asarray(dt), np.asarray(du)) if dt else None)


def summarize(rec: Recording, codec: NetworkCodec, rate_hz: float = 1000.0) -> dict:
    """Duration, frames per ID, rejects, gaps, status shares, latency, force NRMSE."""
    names = {c.frame_id: c.name for c in codec.by_id.values()}
    per_id = Counter((f.direction, f.id) for f in rec.frames)
    frames = {f"{d} {names.get(i, hex(i))}": n for (d, i), n in sorted(per_id.items())}
    s: dict = {"files": [str(p) for p in rec.files], "unfinished": rec.unfinished,
               "duration_s": rec.duration_s, "frames": frames,
               "counters": rec.counters[-1] if rec.counters else {}, "corners": {}}
    for corner, records in rec.estimates.items():
        accel = codec[f"ACCEL_{corner}"].frame_id
        ta = np.array([f.t for f in rec.frames if f.id == accel and f.direction == "rx"])
        gaps = np.diff(ta) if len(ta) > 1 else np.zeros(0)
        big = gaps > 1.5 / rate_hz
        status = Counter(r["status"] for r in records)
        lat = np.array([r["latency_us"] for r in records])
        c = {"samples": len(records),
             "status_share": {k: v / len(records) for k, v in sorted(status.items())},
             "latency_us": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                            "max": float(lat.max())} if len(lat) else {},
             "gaps": {"count": int(big.sum()), "longest_s": float(gaps.max()) if len(gaps) else 0.0}}
        series = force_series(rec, codec, corner)
        if series.true_force_n is not None and len(series.force_n) > int(rate_hz):
            c["force_nrmse"] = bus_force_nrmse(series.force_n, series.true_force_n, rate_hz)
        s["corners"][corner] = c
    return s


def format_summary(s: dict) -> str:
    lines = [f"{len(s['files'])} file(s), {s['duration_s']:.2f} s"]
    lines += [f"  warning: {u}" for u in s["unfinished"]]
    lines.append("frames: " + ", ".join(f"{k} {v}" for k, v in s["frames"].items()))
    for corner, counters in s["counters"].items():
        lines.append(f"corner {corner} counters: " + " ".join(f"{k}={v}" for k, v in counters.items()))
    for corner, c in s["corners"].items():
        shares = ", ".join(f"{k} {100 * v:.1f} %" for k, v in c["status_share"].items())
        lines.append(f"corner {corner}: {c['samples']} samples; status {shares}")
        if c["latency_us"]:
            la = c["latency_us"]
            lines.append(f"  processing latency: median {la['median']:.0f} µs, p99 {la['p99']:.0f} µs, "
                         f"max {la['max']:.0f} µs")
        lines.append(f"  gaps in accelerometer frames: {c['gaps']['count']} "
                     f"(longest {c['gaps']['longest_s'] * 1e3:.1f} ms)")
        if "force_nrmse" in c:
            lines.append(f"  force NRMSE against the plant truth: {c['force_nrmse']:.5f}")
    return "\n".join(lines)


def plot_review(rec: Recording, codec: NetworkCodec, corner: str, path: Path) -> Path:
    """Road, estimated vs true force, duty cycle, status (the paper's Fig. 12/13)."""
    from gateway.plotting import _pyplot, save_figure
    plt = _pyplot()
    s = force_series(rec, codec, corner)
    t0 = s.t[0] if len(s.t) else 0.0
    fig, ax = plt.subplots(4, 1, figsize=(11, 9), sharex=True,
                           gridspec_kw={"height_ratios": [1.2, 2.5, 1, 0.8]})
    if s.road_m is not None:
        ax[0].plot(s.t - t0, s.road_m * 1e3, color="tab:brown", lw=0.8)
    ax[0].set_ylabel("road (mm)")
    if s.true_force_n is not None:
        ax[1].plot(s.t - t0, s.true_force_n, color="0.15", lw=1.2, label="true force")
    ax[1].plot(s.t - t0, s.force_n, color="tab:red", lw=0.8, label="estimated force")
    ax[1].set_ylabel("force (N)")
    ax[1].legend(loc="upper right")
    if s.duty is not None:
        ax[2].step(s.duty[0] - t0, s.duty[1], where="post", color="tab:blue", lw=1.0)
    ax[2].set_ylabel("duty cycle")
    ax[2].set_ylim(-0.05, 1.05)
    ax[3].plot(s.t - t0, s.status, drawstyle="steps-post", color="tab:green")
    ax[3].set_yticks([int(v) for v in Status], [v.name for v in Status])
    ax[3].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
    title = f"{rec.files[0].name}" + (f" (+{len(rec.files) - 1} files)" if len(rec.files) > 1 else "")
    ax[0].set_title(f"{title}: corner {corner}")
    fig.tight_layout()
    return save_figure(fig, path)
