"""Review of a recording: the summary a person reads at a glance, and the plot.

One pass over the recording (:meth:`RecordingSource.events`), memory independent of its
length but for 4 bytes a sample (the latencies, for exact percentiles) and, with a plot,
the plotted corner's series. The message names, the corners, the DBC and the sample rate
come from the recording's metadata and attachments (defaults: the bench's).
"""

from __future__ import annotations

import json
import math
from array import array
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gateway.bus.codec import FrameCodec, NetworkCodec, Status
from gateway.bus.truth import corner_truth
from gateway.recording.reader import (
    DEFAULT_MESSAGES,
    Counters,
    Estimate,
    Frame,
    Recording,
    RecordingSource,
    Restart,
)
from gateway.util.metrics import nrmse

ALL_CORNERS = ("FL", "FR", "RL", "RR")
SKIP_S = 0.5  #: the NRMSE leaves out the observer's initial transient


def bus_force_nrmse(force_n: np.ndarray, true_force_n: np.ndarray, rate_hz: float) -> float:
    """NRMSE of the force frames against the truth frames, paired sample by sample
    (the demo and the review both use this, so their figures agree)."""
    n = min(len(force_n), len(true_force_n))
    return nrmse(force_n[:n], true_force_n[:n], np.arange(n) / rate_hz)


class StreamingNrmse:
    """:func:`bus_force_nrmse` one pair at a time: ``rms(F̂ − F)/(max F − min F)`` over the
    pairs ``i ≥ f_s·0.5 s`` (Neumaier-compensated sum of squares)."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.i = 0
        self.n = 0
        self.s = self.c = 0.0
        self.lo, self.hi = math.inf, -math.inf

    def restart(self) -> None:
        """The observer started again (a restart of the gateway): its transient is left out
        again; the pairs so far stay in."""
        self.i = 0

    def add(self, estimate: float, truth: float) -> None:
        i, self.i = self.i, self.i + 1
        if i / self.rate_hz < SKIP_S:
            return
        e = (estimate - truth) ** 2
        t = self.s + e
        self.c += (self.s - t) + e if abs(self.s) >= e else (e - t) + self.s
        self.s = t
        self.n += 1
        self.lo, self.hi = min(self.lo, truth), max(self.hi, truth)

    @property
    def value(self) -> float | None:
        if self.n == 0 or self.hi <= self.lo:
            return None
        return math.sqrt((self.s + self.c) / self.n) / (self.hi - self.lo)


@dataclass
class ForceSeries:
    t: np.ndarray
    force_n: np.ndarray
    status: np.ndarray
    true_force_n: np.ndarray | None
    road_m: np.ndarray | None
    duty: tuple[np.ndarray, np.ndarray] | None


class LogHistogram:
    """Counts of values in bins of equal ratio (``per_octave`` a doubling, 2^(1/512): 0.14 %
    wide), in memory that does not grow with their number: quantiles of a recording of any
    length within 0.07 % (a bin's geometric middle, kept within the exact minimum and
    maximum); ``lo``/``hi`` bound the bins (beyond them, the end bins)."""

    def __init__(self, lo: float = 1e-3, hi: float = 1e9, per_octave: int = 512) -> None:
        self.lo, self.per_octave = lo, per_octave
        self.counts = [0] * (math.ceil(math.log2(hi / lo) * per_octave) + 2)
        self.n = 0
        self.min, self.max = math.inf, -math.inf

    def add(self, value: float) -> None:
        v = float(value)
        if not math.isfinite(v):
            return
        last = len(self.counts) - 1
        k = 0 if v <= self.lo else min(last, 1 + int(math.log2(v / self.lo) * self.per_octave))
        self.counts[k] += 1
        self.n += 1
        self.min, self.max = min(self.min, v), max(self.max, v)

    def quantile(self, q: float) -> float:
        """The value of rank q·(n − 1) (as ``numpy.percentile``), to the bin's resolution."""
        if not self.n:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self.counts), q * (self.n - 1), side="right"))
        middle = self.lo * 2.0 ** ((k - 0.5) / self.per_octave) if k else self.lo
        return min(max(middle, self.min), self.max)


@dataclass
class _Corner:
    """What one pass gathers about one corner."""

    name: str
    accel: FrameCodec | None
    force: FrameCodec | None
    truth: FrameCodec | None
    duty: FrameCodec | None
    rate_hz: float
    keep_series: bool = False
    accel_n: int = 0
    last_accel_t: float | None = None
    gaps: int = 0
    longest_gap_s: float = 0.0
    status: Counter[str] = field(default_factory=Counter)
    latency: LogHistogram = field(default_factory=lambda: LogHistogram())
    estimates: int = 0
    last_estimate: dict[str, Any] | None = None  #: the last ``/observer/<corner>`` record
    last_truth: dict[str, Any] | None = None
    nrmse: StreamingNrmse = field(init=False)
    force_frames: int = 0
    series: dict[str, array[float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.nrmse = StreamingNrmse(self.rate_hz)
        if self.keep_series:
            self.series = {k: array("d") for k in ("t", "f", "st", "tf", "road", "dt", "du")}

    def on_accel(self, t: float) -> None:
        self.accel_n += 1
        if self.last_accel_t is not None:
            gap = t - self.last_accel_t
            if gap > 1.5 / self.rate_hz:
                self.gaps += 1
            self.longest_gap_s = max(self.longest_gap_s, gap)
        self.last_accel_t = t

    def on_restart(self) -> None:
        """Another run of the gateway: no gap across the pause, no truth carried over."""
        self.last_accel_t = None
        self.last_truth = None
        self.nrmse.restart()

    def on_force(self, f: Frame) -> None:
        assert self.force is not None
        v = self.force.decode(f.data)
        if v["Status"] == Status.STALE:
            return
        self.force_frames += 1
        truth = self.last_truth
        if truth is not None:
            self.nrmse.add(v["DamperForce"], truth["TrueDamperForce"])
        if self.keep_series:
            s = self.series
            s["t"].append(f.t)
            s["f"].append(v["DamperForce"])
            s["st"].append(v["Status"])
            s["tf"].append(truth["TrueDamperForce"] if truth else math.nan)
            s["road"].append(truth["RoadDisplacement"] if truth else math.nan)

    def on_duty(self, f: Frame) -> None:
        if self.keep_series and self.duty is not None:
            self.series["dt"].append(f.t)
            self.series["du"].append(self.duty.decode(f.data)["DutyCycle"])

    def force_series(self) -> ForceSeries:
        s = {
            k: np.frombuffer(v, dtype=float) if len(v) else np.zeros(0)
            for k, v in self.series.items()
        }
        has_truth = len(s["tf"]) > 0 and not np.all(np.isnan(s["tf"]))
        return ForceSeries(
            s["t"],
            s["f"],
            s["st"].astype(int),
            s["tf"] if has_truth else None,
            s["road"] if has_truth else None,
            (s["dt"], s["du"]) if len(s["dt"]) else None,
        )

    def summary(self) -> dict[str, Any]:
        n = self.estimates
        c: dict[str, Any] = {
            "samples": n if n else self.force_frames,
            "status_share": {k: v / n for k, v in sorted(self.status.items())} if n else {},
            "latency_us": {},
            "gaps": {"count": self.gaps, "longest_s": self.longest_gap_s},
        }
        if self.latency.n:
            c["latency_us"] = {
                "median": self.latency.quantile(0.5),
                "p99": self.latency.quantile(0.99),
                "max": self.latency.max,
            }
        value = self.nrmse.value
        if value is not None and self.force_frames > int(self.rate_hz):
            c["force_nrmse"] = value
        return c


def _source_of(rec: RecordingSource | Recording) -> Any:
    return rec.source if isinstance(rec, Recording) and rec.source is not None else rec


def _corner_list(src: Any, corners: tuple[str, ...] | None) -> tuple[str, ...]:
    if corners:
        return corners
    meta = getattr(src, "corners", None)
    return meta or ALL_CORNERS


def _codec_or_none(codec: NetworkCodec, name: str) -> FrameCodec | None:
    return codec.by_name.get(name)


class Review:
    """One pass over a recording, gathering the summary (and the plot's series)."""

    def __init__(
        self,
        rec: RecordingSource | Recording,
        codec: NetworkCodec,
        *,
        rate_hz: float | None = None,
        corners: tuple[str, ...] | None = None,
        messages: dict[str, str] | None = None,
        plot_corner: str | None = None,
        session_codec: bool = True,
    ) -> None:
        """``codec`` decodes the first run; each later run of the gateway is decoded with
        the DBC it attached (``session_codec``; False: ``codec`` for every run)."""
        src = _source_of(rec)
        self.session_codec = session_codec
        self.rec = rec
        self.codec = codec
        self.rate_hz = rate_hz or getattr(src, "sample_rate_hz", None) or 1000.0
        self.messages = messages or getattr(src, "messages", None) or dict(DEFAULT_MESSAGES)
        self.corners: dict[str, _Corner] = {}
        self.by_id: dict[int, list[tuple[_Corner, str]]] = {}
        for name in _corner_list(src, corners):
            try:
                names = {k: v.format(corner=name) for k, v in self.messages.items()}
            except (KeyError, IndexError, ValueError):
                names = {k: v.format(corner=name) for k, v in DEFAULT_MESSAGES.items()}
            accel, force, truth, duty = (
                _codec_or_none(codec, names.get(k, "")) for k in ("accel", "force", "truth", "duty")
            )
            c = _Corner(
                name,
                accel,
                force,
                truth,
                duty,
                rate_hz=self.rate_hz,
                keep_series=plot_corner in (name, "*"),
            )
            self.corners[name] = c
        self._listed = tuple(self.corners)  #: the corners decoded (not those of estimates only)
        #: frame ID → its message name (a frame already counted keeps its first run's name)
        self.frame_names = {c.frame_id: c.name for c in codec.by_id.values()}
        self._index()
        self.per_id: Counter[tuple[str, int]] = Counter()
        self.malformed: Counter[str] = Counter()
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.counters: dict[str, Any] = {}
        self.counters_before: dict[str, Any] = {}  #: the totals of the runs before the last restart
        self.span_before_s = 0.0  #: the durations of the runs before the last restart
        self.time_mode = getattr(src, "time_mode", "wall")

    def _index(self) -> None:
        """Each frame ID → the corners' frames it is."""
        self.by_id = {}
        for c in self.corners.values():
            for kind in ("accel", "force", "truth", "duty"):
                fc = getattr(c, kind)
                if fc is not None:
                    self.by_id.setdefault(fc.frame_id, []).append((c, kind))

    def _bind(self, codec: NetworkCodec, messages: str | None = None) -> None:
        """Decode with ``codec`` from here on (a run that attached another DBC), with the
        run's message names (``messages``: its metadata's JSON) if it names them."""
        self.codec = codec
        seen = {i for _, i in self.per_id}
        self.frame_names = {
            **{c.frame_id: c.name for c in codec.by_id.values()},
            **{i: n for i, n in self.frame_names.items() if i in seen},
        }
        try:
            named = json.loads(messages) if messages else {}
        except ValueError:
            named = {}
        if isinstance(named, dict):
            self.messages = {**DEFAULT_MESSAGES, **{str(k): str(v) for k, v in named.items()}}
        for name in self._listed:
            c = self.corners[name]
            try:
                names = {k: v.format(corner=name) for k, v in self.messages.items()}
            except (KeyError, IndexError, ValueError):
                names = {k: v.format(corner=name) for k, v in DEFAULT_MESSAGES.items()}
            c.accel, c.force, c.truth, c.duty = (
                _codec_or_none(codec, names.get(k, "")) for k in ("accel", "force", "truth", "duty")
            )
        self._index()

    def run(self) -> Review:
        for e in self.rec.events():
            if type(e) is Frame:
                self.frame(e)
            elif type(e) is Restart:
                self.restart()
                if self.session_codec and e.attachments:
                    self._bind(e.codec(), e.info.get("messages"))
            elif type(e) is Estimate:
                c = self.corners.get(e.corner)
                if c is None:
                    c = self.corners[e.corner] = _Corner(
                        e.corner, None, None, None, None, self.rate_hz
                    )
                c.estimates += 1
                c.last_estimate = e.record
                c.status[str(e.record.get("status", "?"))] += 1
                latency = e.record.get("latency_us")
                if isinstance(latency, (int, float)):
                    c.latency.add(latency)
            elif (
                type(e) is Counters
                and isinstance(e.record, dict)
                and all(isinstance(v, dict) for v in e.record.values())
            ):
                self.counters = e.record
        return self

    def restart(self) -> None:
        """The next run of the gateway: its counters start from 0 and its clock anew, so the
        runs' counters are added and their durations summed (the pause between is no gap)."""
        self.counters_before = _add_counters(self.counters_before, self.counters)
        self.counters = {}
        self.span_before_s += self._span()
        self.first_t = self.last_t = None
        for c in self.corners.values():
            c.on_restart()

    def _span(self) -> float:
        if self.first_t is None or self.last_t is None:
            return 0.0
        return self.last_t - self.first_t

    def frame(self, f: Frame) -> None:
        self.per_id[(f.direction, f.id)] += 1
        if self.first_t is None:
            self.first_t = f.t
        self.last_t = f.t
        targets = self.by_id.get(f.id)
        if not targets or f.is_extended:
            return
        fc: FrameCodec = getattr(targets[0][0], targets[0][1])
        if len(f.data) != fc.length:
            self.malformed[f"{f.direction} {fc.name}"] += 1
            return
        for c, kind in targets:
            if kind == "accel" and f.direction == "rx":
                c.on_accel(f.t)
            elif kind == "force":
                c.on_force(f)
            elif kind == "truth" and fc.check(f.data)[0]:
                c.last_truth = corner_truth(fc, fc.decode(f.data), c.name)
            elif kind == "duty" and fc.check(f.data)[0]:
                c.on_duty(f)

    def summary(self) -> dict[str, Any]:
        names = self.frame_names
        frames = {f"{d} {names.get(i, hex(i))}": n for (d, i), n in sorted(self.per_id.items())}
        src = _source_of(self.rec)
        return {
            "files": [str(p) for p in src.files],
            "unfinished": list(src.unfinished),
            "time": self.time_mode,
            "sample_rate_hz": self.rate_hz,
            "duration_s": self.span_before_s + self._span(),
            "sessions": max(1, getattr(src, "sessions", 1)),
            "frames": frames,
            "malformed": dict(sorted(self.malformed.items())),
            "counters": _add_counters(self.counters_before, self.counters),
            "corners": {
                n: c.summary()
                for n, c in self.corners.items()
                if c.estimates or c.accel_n or c.force_frames
            },
        }


def _add_counters(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Two runs' counters (corner → name → count) added; a count that is not a number is the
    later run's."""
    out = {corner: dict(v) for corner, v in a.items()}
    for corner, counts in b.items():
        mine = out.setdefault(corner, {})
        for k, v in counts.items():
            old = mine.get(k)
            both = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (old, v))
            mine[k] = old + v if both else v
    return out


def summarize(
    rec: RecordingSource | Recording,
    codec: NetworkCodec,
    rate_hz: float | None = None,
    **kwargs: Any,
) -> dict[str, Any]:
    """Duration, frames per ID, malformed frames, gaps, status shares, latency, force NRMSE."""
    return Review(rec, codec, rate_hz=rate_hz, **kwargs).run().summary()


def force_series(rec: RecordingSource | Recording, codec: NetworkCodec, corner: str) -> ForceSeries:
    """The corner's force frames (those answering a sample), each with the truth frame the
    gateway had received last before it (file order), and the duty cycle."""
    return Review(rec, codec, plot_corner=corner).run().corners[corner].force_series()


def format_summary(s: dict[str, Any]) -> str:
    runs = s.get("sessions", 1)
    lines = [
        f"{len(s['files'])} file(s), {s['duration_s']:.2f} s"
        + (" (sample time)" if s.get("time") == "sample" else "")
        + (
            f"; {runs} runs of the gateway (restarted {runs - 1}×; counters added)"
            if runs > 1
            else ""
        )
    ]
    lines += [f"  warning: {u}" for u in s["unfinished"]]
    lines.append("frames: " + ", ".join(f"{k} {v}" for k, v in s["frames"].items()))
    if s.get("malformed"):
        lines.append(
            "malformed frames (length not the DBC's; left out): "
            + ", ".join(f"{k} {v}" for k, v in s["malformed"].items())
        )
    for corner, counters in s["counters"].items():
        lines.append(
            f"corner {corner} counters: " + " ".join(f"{k}={v}" for k, v in counters.items())
        )
    for corner, c in s["corners"].items():
        shares = ", ".join(f"{k} {100 * v:.1f} %" for k, v in c["status_share"].items())
        lines.append(
            f"corner {corner}: {c['samples']} samples" + (f"; status {shares}" if shares else "")
        )
        if c["latency_us"]:
            la = c["latency_us"]
            lines.append(
                f"  processing latency: median {la['median']:.0f} µs, "
                f"p99 {la['p99']:.0f} µs, max {la['max']:.0f} µs"
            )
        lines.append(
            f"  gaps in accelerometer frames: {c['gaps']['count']} "
            f"(longest {c['gaps']['longest_s'] * 1e3:.1f} ms)"
        )
        if "force_nrmse" in c:
            lines.append(f"  force NRMSE against the plant truth: {c['force_nrmse']:.5f}")
    return "\n".join(lines)


def plot_series(s: ForceSeries, title: str, path: Path) -> Path:
    """Road, estimated vs true force, duty cycle, status (the paper's Fig. 12/13)."""
    from gateway.util.plotting import _pyplot, save_figure

    plt = _pyplot()
    t0 = s.t[0] if len(s.t) else 0.0
    fig, ax = plt.subplots(
        4, 1, figsize=(11, 9), sharex=True, gridspec_kw={"height_ratios": [1.2, 2.5, 1, 0.8]}
    )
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
    ax[0].set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_title(files: list[Path], corner: str) -> str:
    title = f"{files[0].name}" + (f" (+{len(files) - 1} files)" if len(files) > 1 else "")
    return f"{title}: corner {corner}"


def plot_review(
    rec: RecordingSource | Recording, codec: NetworkCodec, corner: str, path: Path
) -> Path:
    """Road, estimated vs true force, duty cycle, status (the paper's Fig. 12/13)."""
    return plot_series(
        force_series(rec, codec, corner), plot_title(_source_of(rec).files, corner), path
    )
