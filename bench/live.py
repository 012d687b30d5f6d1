"""Live-view cost: the loop with and without a live view that a client is subscribed to.

    python bench/live.py [--frames N]

The gateway loop on the virtual bus (receive → decode → step → encode → send, as in
bench/loop.py), per accelerometer frame, paced at 1 kHz, in blocks alternating without and
with a :class:`gateway.live.LiveView` attached, while a WebSocket client on 127.0.0.1 (a
process of its own, as the Foxglove app would be) is subscribed to every topic and reads
what it is sent. The ratio is what the live view adds
to the loop; the client's message count shows the view was doing its work.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import sys
import time

import numpy as np
import websockets

from gateway.codec import NetworkCodec
from gateway.config import BusConfig, Config
from gateway.daemon import Gateway
from gateway.live import LiveView

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from loop import frames


def loop_times(gw: Gateway, src, msgs, view: LiveView | None, rate_hz: float) -> list[int]:
    """Per accelerometer frame: receive → … → send (+ the view's calls), on an absolute
    monotonic schedule at ``rate_hz``."""
    out_ns = []
    loop = gw.corners["RL"]
    accel_id = loop.accel.frame_id
    start = time.monotonic()
    k = 0
    for msg in msgs:
        if msg.arbitration_id == accel_id:
            k += 1
            delay = start + k / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        src.send(msg)
        t0 = time.perf_counter_ns()
        m = gw.bus.recv()
        out = gw.handle(m, time.monotonic())
        if out is not None:
            gw._send(loop, out)
            if view is not None:
                loop.record(view, m, out, (time.perf_counter_ns() - t0) / 1e9)
        elif view is not None:
            view.frame(m, "rx")
        if m.arbitration_id == accel_id:
            out_ns.append(time.perf_counter_ns() - t0)
        src.recv(timeout=0.0)
    return out_ns


def subscriber(port: int, stop, received) -> None:
    """A client subscribed to every advertised channel, reading until ``stop``."""

    async def run() -> None:
        async with websockets.connect(
            f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]
        ) as ws:
            subscribed = False
            while not stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, bytes):
                    received.value += 1
                    continue
                msg = json.loads(frame)
                if msg["op"] == "advertise" and not subscribed:
                    await ws.send(
                        json.dumps(
                            {
                                "op": "subscribe",
                                "subscriptions": [
                                    {"id": c["id"], "channelId": c["id"]} for c in msg["channels"]
                                ],
                            }
                        )
                    )
                    subscribed = True

    asyncio.run(run())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=11000)
    args = ap.parse_args()
    codec = NetworkCodec()
    msgs = frames(args.frames, codec)
    config = Config(bus=BusConfig("virtual", "bench-live"), stale_after_s=10.0)
    gw = Gateway(config, codec=codec)
    gw.open()
    src = config.bus.open()
    observer_file = gw.corners["RL"].observer.file
    view = LiveView.for_gateway(("127.0.0.1", 0), config, codec, observer_file)
    mp = multiprocessing.get_context("spawn")
    stop, received = mp.Event(), mp.Value("q", 0)
    client = mp.Process(target=subscriber, args=(view.port, stop, received), daemon=True)
    client.start()
    deadline = time.monotonic() + 20
    while view.subscribed < len(view.topics) and time.monotonic() < deadline:
        time.sleep(0.01)
    subscribed = view.subscribed
    loop_times(gw, src, msgs[:2000], None, 1000.0)  # warm-up
    without, with_view = [], []
    block = 1100
    for i in range(0, len(msgs), block):  # alternate: same conditions
        without += loop_times(gw, src, msgs[i : i + block], None, 1000.0)
        with_view += loop_times(gw, src, msgs[i : i + block], view, 1000.0)
    time.sleep(0.5)
    stop.set()
    client.join(5)
    a, b = np.asarray(without) / 1e3, np.asarray(with_view) / 1e3
    print(
        f"loop paced at 1 kHz: {len(a)} + {len(b)} accelerometer frames, a client subscribed "
        f"to {subscribed} of {len(view.topics)} topics"
    )
    print(
        f"  {'without the live view':26s} median {np.median(a):6.1f} µs, "
        f"p99 {np.percentile(a, 99):6.1f} µs"
    )
    print(
        f"  {'with the live view':26s} median {np.median(b):6.1f} µs, "
        f"p99 {np.percentile(b, 99):6.1f} µs"
    )
    print(
        f"  ratio with/without: median {np.median(b) / np.median(a):.3f}, "
        f"p99 {np.percentile(b, 99) / np.percentile(a, 99):.3f}"
    )
    view.stop()
    print(
        f"live view: {view.sent} records published, {view.dropped} dropped; "
        f"the client received {received.value} messages"
    )
    gw.close()
    src.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
