"""Live-view cost: the loop with and without a live view that a client is subscribed to.

    python bench/performance/live.py [--frames N]

The gateway loop on the virtual bus (receive → decode → step → encode → send, as in
bench/performance/loop.py; ``bench.common.harness.loop_times``), per accelerometer frame,
paced at 1 kHz, in blocks alternating without and with a
:class:`gateway.recording.live.LiveView` attached, while a WebSocket client on 127.0.0.1 (a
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
from pathlib import Path

import can
import websockets

from gateway.bus.codec import NetworkCodec
from gateway.recording.live import LiveView

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common.harness import Gateway, alternate, frames, loop_times, on_bus, report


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
    with on_bus("bench-live", codec) as (gw, src):
        _measure(gw, src, msgs)
    return 0


def _measure(gw: Gateway, src: can.BusABC, msgs: list[can.Message]) -> None:
    codec = gw.codec
    observer_file = gw.corners["RL"].observer.file
    view = LiveView.for_gateway(("127.0.0.1", 0), gw.config, codec, observer_file)
    mp = multiprocessing.get_context("spawn")
    stop, received = mp.Event(), mp.Value("q", 0)
    client = mp.Process(target=subscriber, args=(view.port, stop, received), daemon=True)
    client.start()
    deadline = time.monotonic() + 20
    while view.subscribed < len(view.topics) and time.monotonic() < deadline:
        time.sleep(0.01)
    subscribed = view.subscribed
    loop_times(gw, src, msgs[:2000], None, 1000.0)  # warm-up
    a, b = alternate(gw, src, msgs, view, 1000.0)
    time.sleep(0.5)
    stop.set()
    client.join(5)
    print(
        f"loop paced at 1 kHz: {len(a)} + {len(b)} accelerometer frames, a client subscribed "
        f"to {subscribed} of {len(view.topics)} topics"
    )
    report(("without the live view", "with the live view"), a, b)
    view.stop()
    print(
        f"live view: {view.sent} records published, {view.dropped} dropped; "
        f"the client received {received.value} messages"
    )


if __name__ == "__main__":
    sys.exit(main())
