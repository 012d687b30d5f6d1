"""How the benchmarks feed a gateway: the frames of a simulated run, and the three ways
they put frames through it.

- :func:`feed`: in this thread, frame by frame through ``Gateway.handle`` with the frames'
  receive timestamps (and the corner's STALE timer, ``Corner.tick``, between frames, as
  the daemon's loop runs it, when asked), the force frames collected as a :class:`Run`;
- :class:`Threaded`: ``Gateway.run`` in a thread of its own on python-can's virtual bus, as
  the daemon runs it, fed from another handle of the bus;
- :func:`on_bus` opens a gateway on a channel of the virtual bus and a handle to feed it
  from, and :func:`loop_times` runs the gateway's loop there in this thread (receive →
  decode → step → encode → send), each accelerometer frame timed, with or without a
  recorder (an MCAP recorder, a live view: anything with the
  :class:`gateway.runtime.recorder.Recorder` interface) fed as the daemon feeds it;
  :func:`alternate` runs it in blocks alternating without and with the recorder.

The benchmarks take :class:`Gateway` (and :class:`Corner`) from here.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Protocol

import can
import numpy as np

from gateway.bus.codec import NetworkCodec
from gateway.config import BusConfig, Config
from gateway.observer import ObserverFile
from gateway.runtime import RECORD_FLUSH_S, Corner, Gateway
from gateway.runtime.recorder import Recorder
from gateway.sim import load_scenario
from gateway.sim.plant import simulate

__all__ = [
    "Corner",
    "Gateway",
    "Run",
    "Threaded",
    "alternate",
    "drain",
    "feed",
    "frames",
    "loop_times",
    "on_bus",
    "report",
]

#: (receive time, frame, sample index k or −1): ``gateway.sim.faults.frame_stream``'s form
Stream = Iterable[tuple[float, can.Message, int]]


def frames(n: int, codec: NetworkCodec) -> list[can.Message]:
    """n accelerometer frames of ACCEL_RL and a DUTY_RL frame every 10, receive
    timestamps at 1 kHz."""
    sim = simulate(replace(load_scenario("iso-d-switching"), duration_s=n / 1000.0))
    accel, duty = codec["ACCEL_RL"], codec["DUTY_RL"]
    out = []
    for k in range(len(sim.time_s)):
        t = k * 1e-3
        if k % 10 == 0:
            out.append(
                can.Message(
                    timestamp=t,
                    arbitration_id=duty.frame_id,
                    is_extended_id=False,
                    data=duty.encode({"DutyCycle": sim.duty_cycle[k]}, k // 10),
                )
            )
        out.append(
            can.Message(
                timestamp=t + 5e-5,
                arbitration_id=accel.frame_id,
                is_extended_id=False,
                data=accel.encode(
                    {"SprungAccel": sim.accel[k, 0], "UnsprungAccel": sim.accel[k, 1]}, k
                ),
            )
        )
    return out


# -- in this thread, through Gateway.handle -------------------------------------------------


@dataclass
class Run:
    """The force frames a gateway sent for a stream of frames."""

    k: np.ndarray  #: sample index of the frame each force frame answered (−1: not a sample)
    t: np.ndarray  #: its receive time
    force: np.ndarray
    status: np.ndarray  #: of each force frame answering a frame
    stale: np.ndarray  #: the status of each force frame the STALE timer sent
    payloads: list[bytes]  #: of each force frame answering a frame
    gateway: Gateway
    frames: int  #: frames fed


def feed(gw: Gateway, corner: str, stream: Stream, *, tick: bool = False) -> Run:
    """Every frame of ``stream`` through ``gw.handle`` with its receive time; ``tick``: the
    corner's STALE timer before each frame, as the daemon's loop runs it."""
    loop = gw.corners[corner]
    force = loop.force
    ks, ts, fs, ss, ps, stale = [], [], [], [], [], []
    n = 0
    for t, msg, k in stream:
        n += 1
        if tick and (frame := loop.tick(t)) is not None:
            stale.append(int(force.decode(frame)["Status"]))
        out = gw.handle(msg, t)
        if out is not None:
            v = force.decode(out.data)
            ks.append(k)
            ts.append(t)
            fs.append(v["DamperForce"])
            ss.append(int(v["Status"]))
            ps.append(bytes(out.data))
    ticked = np.array(stale, dtype=int)
    if not ks:
        return Run(np.zeros(0, int), np.zeros(0), np.zeros(0), np.zeros(0, int), ticked, ps, gw, n)
    return Run(np.array(ks), np.array(ts), np.array(fs), np.array(ss), ticked, ps, gw, n)


# -- Gateway.run in a thread of its own -----------------------------------------------------


class Loop(Protocol):
    """What :class:`Threaded` runs: a gateway, or a stand-in with the same loop calls."""

    ready: threading.Event

    def run(self) -> None: ...

    def stop(self) -> None: ...


class Threaded:
    """``with Threaded(gw) as thread:`` the loop ``gw.run`` (a gateway already opened) in a
    thread of its own, started and ready; on leaving, stopped and joined."""

    def __init__(self, gw: Loop, *, join_s: float = 60.0) -> None:
        self.gw = gw
        self.join_s = join_s
        self.thread = threading.Thread(target=gw.run, name="gateway", daemon=True)

    def __enter__(self) -> threading.Thread:
        self.thread.start()
        self.gw.ready.wait(5.0)
        return self.thread

    def __exit__(
        self,
        kind: type[BaseException] | None,
        err: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.gw.stop()
        self.thread.join(timeout=self.join_s)


def drain(gw: Gateway, timeout_s: float = 120.0) -> None:
    """Until the frames queued on the gateway's end of the virtual bus are taken."""
    deadline = time.monotonic() + timeout_s
    while gw.bus is not None and gw.bus.queue.qsize() and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)


# -- the loop on the bus, in this thread, timed ---------------------------------------------


@contextmanager
def on_bus(
    channel: str, codec: NetworkCodec, observer: ObserverFile | None = None
) -> Iterator[tuple[Gateway, can.BusABC]]:
    """A gateway (corner RL; STALE after 10 s, so that a pause of the feed is none) opened
    on ``channel`` of the virtual bus, and another handle of the channel to feed it from;
    both closed on leaving."""
    config = Config(bus=BusConfig("virtual", channel), stale_after_s=10.0)
    gw = Gateway(config, codec=codec, observer=observer)
    gw.open()
    src = config.bus.open()
    try:
        yield gw, src
    finally:
        gw.close()
        src.shutdown()


def loop_times(
    gw: Gateway,
    src: can.BusABC,
    msgs: Sequence[can.Message],
    recorder: Recorder | None,
    rate_hz: float | None = None,
) -> list[int]:
    """Per accelerometer frame (ns): receive → decode → step → encode → send, and the
    recorder's ``step``/``frame``/``flush`` as in ``Gateway.run``; paced at ``rate_hz`` on an
    absolute monotonic schedule, or flat out when None."""
    assert gw.bus is not None, "open the gateway first"
    out_ns = []
    loop = gw.corners["RL"]
    accel_id = loop.accel.frame_id
    start = time.monotonic()
    next_flush = start  # the recorder writes every RECORD_FLUSH_S, as in Gateway.run
    k = 0
    for msg in msgs:
        if rate_hz is not None and msg.arbitration_id == accel_id:
            k += 1
            delay = start + k / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        src.send(msg)
        t0 = time.perf_counter_ns()
        m = gw.bus.recv()
        assert m is not None
        out = gw.handle(m, time.monotonic())
        if out is not None:
            gw._send(loop, out)
            if recorder is not None:
                recorder.step(loop.step_record(m, out, (time.perf_counter_ns() - t0) / 1e9))
        elif recorder is not None:
            recorder.frame(m, "rx")
        if recorder is not None and (now := time.monotonic()) >= next_flush:
            next_flush = now + RECORD_FLUSH_S
            recorder.flush()
        if m.arbitration_id == accel_id:
            out_ns.append(time.perf_counter_ns() - t0)
        src.recv(timeout=0.0)
    return out_ns


def alternate(
    gw: Gateway,
    src: can.BusABC,
    msgs: Sequence[can.Message],
    recorder: Recorder,
    rate_hz: float | None = None,
    block: int = 1100,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame times (µs) without and with ``recorder``, in alternating blocks of
    ``block`` frames (the same conditions for both)."""
    without: list[int] = []
    with_rec: list[int] = []
    for i in range(0, len(msgs), block):
        without += loop_times(gw, src, msgs[i : i + block], None, rate_hz)
        with_rec += loop_times(gw, src, msgs[i : i + block], recorder, rate_hz)
    return np.asarray(without) / 1e3, np.asarray(with_rec) / 1e3


def report(labels: tuple[str, str], a: np.ndarray, b: np.ndarray, target: str = "") -> None:
    """Median and p99 of each, and their ratios (b over a)."""
    for name, x in zip(labels, (a, b), strict=True):
        print(f"  {name:30s} median {np.median(x):6.1f} µs, p99 {np.percentile(x, 99):6.1f} µs")
    print(
        f"  ratio with/without: median {np.median(b) / np.median(a):.3f}, "
        f"p99 {np.percentile(b, 99) / np.percentile(a, 99):.3f}"
        + (f"  ({target})" if target else "")
    )
