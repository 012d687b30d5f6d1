"""The daemon at four corners × 1 kHz on python-can's virtual bus: its CPU time and latency.

    python bench/performance/corners.py [--seconds 10] [--observer FILE] [--no-recording] [--parts]

``Gateway.run`` runs in its own thread, as the daemon does, on a virtual bus channel. A
feeder thread sends, on an absolute 1 ms schedule of the monotonic clock, what a vehicle
sends: 4 accelerometer frames a millisecond (one per corner, FL, FR, RL, RR) and a
duty-cycle frame per corner every 10 ms: 4 000 + 400 frames a second in; the gateway
answers each sample with a force frame, 4 000 a second out. The feeder's handle also
captures the force frames, read after the run. Twice: recording off, then on (MCAP into a temporary
directory, the writer in its own process as the daemon runs it).

Figures:

- **the gateway's CPU time** as a share of one core: the CPU clock of the gateway's own
  thread (``pthread_getcpuclockid``, read by the bench thread at the start and the end of
  the feed), so the feeder, the capture and the bench's bookkeeping, which share the
  process, are not counted; the whole process's (``getrusage``) beside it for scale, and
  with recording on the writer process's (its children's rusage once it has exited) and
  the records the recorder handed to it or dropped (a writer behind: its CPU reads low).
  Goals: ≤ 15 % of a core; with recording, no more than 10 % above that.
- **latency**, accelerometer frame in → its force frame out: the feeder notes
  ``time.time()`` as it sends each frame, the gateway's bus stamps each force frame when
  it is sent; the n-th force frame of a corner answers its n-th accelerometer frame. The
  frames carry their scheduled time as receive timestamp (``preserve_timestamps``), as the
  kernel stamps a frame when the bus delivers it, so a stall of the feeder thread does not
  read to the gateway's sequence check as a burst from another sender. p50 and p99 over
  all corners, from the second second on (after INIT). In one process the feeder and the
  gateway share the interpreter lock, so the latency includes waiting for the feeder's
  burst of four frames.
- **unanswered** accelerometer frames (sent less answered; the gateway's rejection and
  loss counters beside it), STALE frames (the feed stalled beyond ``stale_after_s``), and
  the backlog: how long after the feed the gateway took to handle every frame (its CPU
  time until then counts; a share of a core above what the machine gives the thread
  shows as a backlog and as latency).

``--parts``: one more run, recording off and then on, where the gateway's thread times its
own parts with its CPU clock (``time.thread_time_ns`` around ``Gateway.handle``, the
bus's ``recv`` and ``send``, the recorder's calls; each timer's own cost, calibrated,
taken off, and each wrapper's call too): where its time goes, per accelerometer frame;
"the loop" is the rest (the run loop's own code). The timers slow that run: its total is
not the figure above.

The baseline, in the same process on the same feed: the bus alone, a thread that
receives every frame and sends one back per accelerometer frame through the same
python-can calls (``recv``, ``send``; the virtual bus deep-copies every frame it delivers),
so the gateway's own part is the difference. The machine's load moves every figure:
these are what one run measured.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np

from gateway.bus.codec import NetworkCodec, Status
from gateway.config import BusConfig, Config
from gateway.observer import ObserverFile
from gateway.recording.writer import open_recorder
from gateway.sim import load_scenario
from gateway.sim.plant import simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common.harness import Gateway, Threaded

CORNERS = ("FL", "FR", "RL", "RR")
RATE_HZ = 1000.0
GOAL_CPU = 0.15  #: of one core
GOAL_RECORDING = 0.10  #: at most this much more CPU with recording on (relative)


@dataclass
class Result:
    wall_s: float  #: the feed
    drain_s: float  #: after the feed, until every frame was handled (a backlog)
    gateway_cpu_s: float
    process_cpu_s: float
    writer_cpu_s: float
    latency_us: np.ndarray
    sent: int
    answered: int
    stale: int
    rejected: int
    lost: int
    recorded: int = 0  #: records the recorder handed to its writer
    dropped: int = 0  #: records it dropped (the writer behind)

    @property
    def share(self) -> float:
        return self.gateway_cpu_s / self.wall_s


def feed_frames(codec: NetworkCodec, seconds: float) -> list[list[can.Message]]:
    """Per millisecond, the frames the vehicle sends in it (each corner its own stretch of
    one simulated ISO 8608 D run with the duty cycle switching)."""
    n = round(seconds * RATE_HZ)
    sim = simulate(replace(load_scenario("iso-d-switching"), duration_s=n / RATE_HZ + 4.0))
    ticks: list[list[can.Message]] = [[] for _ in range(n)]
    for j, corner in enumerate(CORNERS):
        accel, duty = codec[f"ACCEL_{corner}"], codec[f"DUTY_{corner}"]
        off = j * 1000  # a second apart: the corners do not move alike
        for k in range(n):
            i = off + k
            if k % 10 == 0:
                data = duty.encode({"DutyCycle": float(sim.duty_cycle[i])}, k // 10)
                ticks[k].append(
                    can.Message(arbitration_id=duty.frame_id, is_extended_id=False, data=data)
                )
            data = accel.encode(
                {"SprungAccel": float(sim.accel[i, 0]), "UnsprungAccel": float(sim.accel[i, 1])},
                k,
            )
            ticks[k].append(
                can.Message(arbitration_id=accel.frame_id, is_extended_id=False, data=data)
            )
    return ticks


class Echo:
    """The bus alone: receive every frame, send a force frame back per accelerometer frame
    (what any gateway on python-can pays before it computes anything)."""

    def __init__(self, config: Config, codec: NetworkCodec) -> None:
        self.bus = config.bus.open()
        self.answers = {
            codec[f"ACCEL_{c}"].frame_id: codec[f"FORCE_{c}"].frame(bytearray(8)) for c in CORNERS
        }
        self.counters = {"accel": 0}
        self._stop = threading.Event()
        self.ready = threading.Event()

    def run(self) -> None:
        bus, answers, counters = self.bus, self.answers, self.counters
        self.ready.set()
        while not self._stop.is_set():
            msg = bus.recv(0.025)
            if msg is not None and (out := answers.get(msg.arbitration_id)) is not None:
                bus.send(out, timeout=0.001)
                counters["accel"] += 1
        bus.shutdown()

    def stop(self) -> None:
        self._stop.set()


def _open(
    config: Config,
    codec: NetworkCodec,
    observer: ObserverFile,
    echo: bool,
    instrument: Callable[[Gateway], None] | None,
) -> Gateway | Echo:
    """The gateway (opened, instrumented), or the echo of the bus alone."""
    gw: Gateway | Echo
    if echo:
        gw = Echo(config, codec)
    else:
        gw = Gateway(
            config,
            codec=codec,
            observer=observer,
            recorder=open_recorder(config, codec, observer),
        )
        gw.open()
        if instrument is not None:
            instrument(gw)
    return gw


def _feed(
    send: Callable[[can.Message], None],
    codec: NetworkCodec,
    ticks: list[list[can.Message]],
    start: float,
    wall0: float,
) -> dict[int, list[float]]:
    """Send the ticks' frames on an absolute schedule from ``start``; when each accelerometer
    frame went out, per ID."""
    period = 1.0 / RATE_HZ
    now = time.time
    accel_ids = _accel_ids(codec)
    sent_at: dict[int, list[float]] = {i: [] for i in accel_ids}
    for k, frames in enumerate(ticks):  # an absolute schedule: t0 + k·T, never drifting
        left = start + k * period - time.monotonic()
        if left > 0:
            time.sleep(left)
        stamp = wall0 + k * period  # received when the bus delivers it, as the kernel does
        for m in frames:
            m.timestamp = stamp
            send(m)
            if m.arbitration_id in accel_ids:
                sent_at[m.arbitration_id].append(now())
    return sent_at


def _answers(
    frames: list[can.Message],
    codec: NetworkCodec,
    sent_at: dict[int, list[float]],
    wall0: float,
    wall: float,
) -> tuple[list[float], int, int, int]:
    """From the frames captured: the latencies (s, after INIT), force frames answered, STALE
    during the feed, accelerometer frames sent."""
    latency, answered, stale, sent = [], 0, 0, 0
    t_from = wall0 + 1.0  # after INIT
    for corner in CORNERS:
        accel, force = codec[f"ACCEL_{corner}"], codec[f"FORCE_{corner}"]
        t_in = sent_at[accel.frame_id]
        t_out = [
            m.timestamp
            for m in frames
            if m.arbitration_id == force.frame_id and force.decode(m.data)["Status"] != Status.STALE
        ]
        stale += sum(  # during the feed (after it, every corner goes STALE, as it should)
            1
            for m in frames
            if m.arbitration_id == force.frame_id
            and force.decode(m.data)["Status"] == Status.STALE
            and m.timestamp < wall0 + wall
        )
        sent += len(t_in)
        answered += len(t_out)
        latency += [b - a for a, b in zip(t_in, t_out, strict=False) if a >= t_from]
    return latency, answered, stale, sent


def _rejected(counters: dict[str, dict[str, int]]) -> int:
    """Frames the corners rejected, all corners."""
    return sum(
        c["wrong_length"]
        + c["bad_crc"]
        + c["bad_counter"]
        + c["repeated"]
        + c["late"]
        + c["unexpected"]
        for c in counters.values()
    )


def run(
    codec: NetworkCodec,
    observer: ObserverFile,
    ticks: list[list[can.Message]],
    record_dir: Path | None,
    *,
    echo: bool = False,
    instrument: Callable[[Gateway], None] | None = None,
) -> Result:
    channel = f"bench-corners-{os.getpid()}-{'echo' if echo else 'rec' if record_dir else 'gw'}"
    config = Config(bus=BusConfig("virtual", channel), corners=CORNERS, record_dir=record_dir)
    # one handle feeds and captures (another would cost the gateway a copy of every frame)
    feeder = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    gw = _open(config, codec, observer, echo, instrument)
    with Threaded(gw, join_s=60.0) as thread:
        assert thread.ident is not None
        clock = time.pthread_getcpuclockid(thread.ident)
        children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        self0 = resource.getrusage(resource.RUSAGE_SELF)
        cpu0 = time.clock_gettime(clock)
        start = time.monotonic() + 0.05
        wall0 = start + (time.time() - time.monotonic())
        sent_at = _feed(feeder.send, codec, ticks, start, wall0)
        wall = time.monotonic() - start
        sent_accel = sum(1 for f in ticks for m in f if m.arbitration_id in _accel_ids(codec))
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and _handled(gw) < sent_accel:
            time.sleep(0.01)  # a backlog is drained: its CPU time counts
        drained = time.monotonic() - start - wall
        cpu1 = time.clock_gettime(clock)
        self1 = resource.getrusage(resource.RUSAGE_SELF)
    children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    frames = []
    while (got := feeder.recv(timeout=0.0)) is not None:
        frames.append(got)
    feeder.shutdown()
    latency, answered, stale, sent = _answers(frames, codec, sent_at, wall0, wall)
    counters = gw.counters() if isinstance(gw, Gateway) else {}
    return Result(
        wall,
        drained,
        cpu1 - cpu0,
        (self1.ru_utime + self1.ru_stime) - (self0.ru_utime + self0.ru_stime),
        (children1.ru_utime + children1.ru_stime) - (children0.ru_utime + children0.ru_stime),
        np.asarray(latency) * 1e6,
        sent,
        answered,
        stale,
        _rejected(counters),
        sum(c["lost"] for c in counters.values()),
        gw.recorder.sent if isinstance(gw, Gateway) else 0,
        gw.recorder.dropped if isinstance(gw, Gateway) else 0,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--observer", type=Path, help="observer file (default: the shipped one)")
    ap.add_argument("--no-recording", action="store_true", help="skip the run with recording")
    ap.add_argument(
        "--parts", action="store_true", help="then where the gateway thread's time goes"
    )
    args = ap.parse_args()
    codec = NetworkCodec()
    observer = ObserverFile.load(args.observer)
    members = len(observer.members) or 1
    results: dict[str, Result] = {}
    ticks = feed_frames(codec, args.seconds)
    results["bus alone"] = run(codec, observer, ticks, None, echo=True)
    results["recording off"] = run(codec, observer, ticks, None)
    if not args.no_recording:
        with tempfile.TemporaryDirectory(prefix="bench-corners-") as tmp:
            results["recording on"] = run(codec, observer, ticks, Path(tmp))
    n_accel = sum(1 for f in ticks for m in f if m.arbitration_id in _accel_ids(codec))
    print(
        f"4 corners × {RATE_HZ:g} Hz for {args.seconds:g} s on python-can "
        f"{can.__version__}'s virtual bus ({n_accel} accelerometer + "
        f"{sum(len(f) for f in ticks) - n_accel} duty-cycle frames in), observer "
        f"{observer.method} with {members} member(s)"
    )
    print(
        f"{'':14s} {'gateway CPU':>11s} {'of a core':>9s} {'process':>8s} {'writer':>7s} "
        f"{'p50 µs':>7s} {'p99 µs':>7s} {'sent':>6s} {'answered':>8s} {'unanswered':>10s} "
        f"{'STALE':>5s} {'rejected':>8s} {'lost':>5s} {'backlog':>7s}"
    )
    for name, r in results.items():
        p50, p99 = (
            (np.percentile(r.latency_us, q) for q in (50, 99))
            if len(r.latency_us)
            else (
                float("nan"),
                float("nan"),
            )
        )
        print(
            f"{name:14s} {r.gateway_cpu_s:10.2f}s {r.share:9.1%} "
            f"{r.process_cpu_s / r.wall_s:8.1%} {r.writer_cpu_s / r.wall_s:7.1%} "
            f"{p50:7.0f} {p99:7.0f} {r.sent:6d} {r.answered:8d} {r.sent - r.answered:10d} "
            f"{r.stale:5d} {r.rejected:8d} {r.lost:5d} {r.drain_s:6.2f}s"
        )
    off, bus = results["recording off"], results["bus alone"]
    verdict = "met" if off.share <= GOAL_CPU else "not met"
    print(
        f"goal: the gateway ≤ {GOAL_CPU:.0%} of a core: {off.share:.1%}, {verdict} (the bus "
        f"alone {bus.share:.1%}: the gateway's own part {off.share - bus.share:.1%})"
    )
    if "recording on" in results:
        on = results["recording on"]
        more = on.share / off.share - 1.0
        verdict = "met" if more <= GOAL_RECORDING else "not met"
        print(
            f"goal: recording on ≤ {GOAL_RECORDING:.0%} more: {more:+.1%} "
            f"({on.share:.1%} of a core; the writer process {on.writer_cpu_s / on.wall_s:.1%} "
            f"more; {on.recorded} records to it, {on.dropped} dropped), {verdict}"
        )
    if args.parts:
        n_accel = sum(1 for f in ticks for m in f if m.arbitration_id in _accel_ids(codec))
        runs = [("recording off", None)] + ([] if args.no_recording else [("recording on", 1)])
        for name, rec in runs:
            with tempfile.TemporaryDirectory(prefix="bench-corners-") as tmp:
                parts = Parts()
                r = run(codec, observer, ticks, Path(tmp) if rec else None, instrument=parts)
            parts.report(name, r, n_accel)
    return 0


class Parts:
    """The gateway thread's CPU time per part: its bound methods wrapped in timers."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = {}
        self.calls: dict[str, int] = {}
        clock = time.thread_time_ns
        n = 20000
        t = clock()
        for _ in range(n):
            clock()
            clock()
        self.timer_ns = (clock() - t) / n  # a pair of readings, inside each timed part

        def nop() -> None:
            pass

        timed = self._timed("calibration", nop)
        t = clock()
        for _ in range(n):
            nop()
        direct = clock() - t
        t = clock()
        for _ in range(n):
            timed()
        # what a wrapper adds outside its timed window (its call, its bookkeeping): it
        # would read as the loop's
        self.wrapper_ns = max(0.0, (clock() - t - direct) / n - self.timer_ns)
        del self.ns["calibration"], self.calls["calibration"]

    def __call__(self, gw: Gateway) -> None:
        assert gw.bus is not None
        gw.handle = self._timed("Gateway.handle", gw.handle)  # type: ignore[method-assign]
        gw.bus.recv = self._timed("bus.recv", gw.bus.recv)  # type: ignore[method-assign]
        gw.bus.send = self._timed("bus.send", gw.bus.send)  # type: ignore[method-assign]
        rec = gw.recorder
        if rec.active:
            for name in ("step", "frame", "flush", "counters"):
                setattr(rec, name, self._timed(f"recorder.{name}", getattr(rec, name)))
            for loop in gw.corners.values():
                loop.step_record = self._timed(  # type: ignore[method-assign]
                    "Corner.step_record", loop.step_record
                )

    def _timed(self, name: str, f: Callable) -> Callable:
        clock, ns, calls = time.thread_time_ns, self.ns, self.calls
        ns[name] = calls[name] = 0

        def timed(*args, **kwargs):
            t = clock()
            try:
                return f(*args, **kwargs)
            finally:
                ns[name] += clock() - t
                calls[name] += 1

        return timed

    def report(self, name: str, r: Result, n_accel: int) -> None:
        total = r.gateway_cpu_s * 1e9
        print(
            f"where the gateway thread's time goes, {name} (timed run: {r.share:.1%} of a "
            f"core, {total / 1e3 / n_accel:.1f} µs per accelerometer frame; a timer pair "
            f"{self.timer_ns:.0f} ns and a wrapper's call {self.wrapper_ns:.0f} ns taken off)"
        )
        rest = total
        for part, ns in self.ns.items():
            own = ns - self.calls[part] * self.timer_ns
            rest -= own + self.calls[part] * self.wrapper_ns
            print(
                f"  {part:20s} {self.calls[part]:7d} calls {own / 1e3 / n_accel:6.1f} µs "
                f"per accelerometer frame {own / total:6.1%}"
            )
        print(
            f"  {'the loop':20s} {'':13s} {rest / 1e3 / n_accel:6.1f} µs per accelerometer "
            f"frame {rest / total:6.1%}"
        )
        timers = sum(self.calls.values()) * (self.timer_ns + self.wrapper_ns)
        print(
            f"  {'(the timers)':20s} {'':13s} {timers / 1e3 / n_accel:6.1f} µs per "
            f"accelerometer frame {timers / total:6.1%}"
        )


def _handled(gw: Gateway | Echo) -> int:
    """Accelerometer frames the gateway has taken (accepted or rejected) so far."""
    if isinstance(gw, Echo):
        return gw.counters["accel"]
    return sum(loop.counters.accel + loop.counters.rejected for loop in gw.corners.values())


def _accel_ids(codec: NetworkCodec) -> set[int]:
    return {codec[f"ACCEL_{c}"].frame_id for c in CORNERS}


if __name__ == "__main__":
    sys.exit(main())
