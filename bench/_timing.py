"""The timing loop bench/live.py and bench/recorder.py share: the gateway loop on the
virtual bus, per accelerometer frame, with or without a recorder (an MCAP recorder, a live
view: anything with the :class:`gateway.runtime.recorder.Recorder` interface) fed as the
daemon feeds it, in blocks alternating without and with it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import can
import numpy as np

from gateway.runtime import RECORD_FLUSH_S, Gateway, Recorder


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
