"""Per-frame processing time of the gateway loop on python-can's virtual bus.

    python bench/loop.py [--frames N]

Each accelerometer frame of a simulated ISO 8608 run is sent on one bus handle; the
gateway's handle receives it, checks and decodes it, steps the observer, encodes the force
frame and sends it. Timed per frame with ``perf_counter_ns``: receive → decode → step →
encode → send, and its parts. The baseline, in the same process, is the bus alone (receive
and send the same frame back); the ratio is what the gateway adds on top of python-can.

Second table, no bus, interleaved frame by frame on the same frames: ``Gateway.handle``
(E2E check and sequence, decode, plausibility, observer step, encode) against the loop a
user would write with the same libraries: ``cantools`` ``decode_message``, a numpy step of
the same observer matrices, ``encode_message`` (no E2E, no checks).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import can
import numpy as np

from gateway.codec import NetworkCodec
from gateway.config import BusConfig, Config
from gateway.daemon import Gateway
from gateway.plant import simulate
from gateway.scenarios import load_scenario


def frames(n: int, codec: NetworkCodec) -> list[can.Message]:
    sim = simulate(replace(load_scenario("iso-d-switching"), duration_s=n / 1000.0))
    accel, duty = codec["ACCEL_RL"], codec["DUTY_RL"]
    out = []
    for k in range(len(sim.time_s)):
        if k % 10 == 0:
            out.append(
                can.Message(
                    arbitration_id=duty.frame_id,
                    is_extended_id=False,
                    data=duty.encode({"DutyCycle": sim.duty_cycle[k]}, k // 10),
                )
            )
        out.append(
            can.Message(
                arbitration_id=accel.frame_id,
                is_extended_id=False,
                data=accel.encode(
                    {"SprungAccel": sim.accel[k, 0], "UnsprungAccel": sim.accel[k, 1]}, k
                ),
            )
        )
    return out


def stats(ns: list[int]) -> tuple[float, float]:
    a = np.asarray(ns) / 1000.0
    return float(np.median(a)), float(np.percentile(a, 99))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    args = ap.parse_args()
    codec = NetworkCodec()
    config = Config(bus=BusConfig("virtual", "bench-loop"), stale_after_s=10.0)
    gw = Gateway(config, codec=codec)
    gw.open()
    src = config.bus.open()
    msgs = frames(args.frames, codec)
    loop = gw.corners["RL"]
    accel_id = loop.accel.frame_id

    base, total, parts = [], [], {"check+decode": [], "step": [], "encode": []}
    for msg in msgs[:2000]:  # warm-up
        src.send(msg)
        out = gw.handle(gw.bus.recv(), time.monotonic())
        if out is not None:
            gw.bus.send(out)
    for msg in msgs:
        # baseline: the bus alone
        src.send(msg)
        t0 = time.perf_counter_ns()
        m = gw.bus.recv()
        gw.bus.send(m)
        base.append(time.perf_counter_ns() - t0)
        src.recv(timeout=0.0)
        # the gateway
        src.send(msg)
        t0 = time.perf_counter_ns()
        m = gw.bus.recv()
        out = gw.handle(m, time.monotonic())
        if out is not None:
            gw.bus.send(out)
        t1 = time.perf_counter_ns()
        if m.arbitration_id == accel_id:
            total.append(t1 - t0)
        src.recv(timeout=0.0)
    # the parts, on the same frames (observer state carries on; only timing matters)
    for msg in msgs:
        if msg.arbitration_id != accel_id:
            continue
        t0 = time.perf_counter_ns()
        loop.accel.check(msg.data)
        v = loop.accel.decode(msg.data)
        t1 = time.perf_counter_ns()
        f = loop.observer.step(v["SprungAccel"], v["UnsprungAccel"], 0.5)
        t2 = time.perf_counter_ns()
        loop.force.encode(
            {"DamperForce": f, "Deflection": 0.0, "DeflectionVelocity": 0.0, "Status": 1}, 0
        )
        t3 = time.perf_counter_ns()
        parts["check+decode"].append(t1 - t0)
        parts["step"].append(t2 - t1)
        parts["encode"].append(t3 - t2)
    naive, ours = naive_vs_handle(msgs, codec)
    gw.close()
    src.shutdown()
    bm, bp = stats(base)
    tm, tp = stats(total)
    print(f"{len(total)} accelerometer frames, python-can {can.__version__} virtual bus")
    print(f"{'':28s} {'median µs':>10s} {'p99 µs':>8s}")
    print(f"{'bus alone (baseline)':28s} {bm:10.1f} {bp:8.1f}")
    print(
        f"{'receive→decode→step→send':28s} {tm:10.1f} {tp:8.1f}   ratio {tm / bm:.2f} (median), "
        f"{tp / bp:.2f} (p99)"
    )
    for name, ns in parts.items():
        m, p = stats(ns)
        print(f"{'  ' + name:28s} {m:10.1f} {p:8.1f}")
    print(f"budget at 1 kHz: 1000 µs per sample; p99 uses {tp / 10:.1f} %")
    nm, np_ = stats(naive)
    om, op = stats(ours)
    print(f"\nper frame, no bus, interleaved ({len(ours)} accelerometer frames)")
    print(f"{'':28s} {'median µs':>10s} {'p99 µs':>8s}")
    print(f"{'naive cantools + numpy':28s} {nm:10.1f} {np_:8.1f}")
    print(
        f"{'Gateway.handle':28s} {om:10.1f} {op:8.1f}   speed-up {nm / om:.2f}× (median), "
        f"{np_ / op:.2f}× (p99); goal ≥ 4× / ≥ 3×"
    )
    return 0


def naive_vs_handle(msgs: list[can.Message], codec: NetworkCodec) -> tuple[list[int], list[int]]:
    """Per accelerometer frame: the naive loop and Gateway.handle, alternating."""
    import math

    gw = Gateway(Config(stale_after_s=10.0), codec=codec)
    obs = gw.corners["RL"].observer
    F, G, B, M, C, Gam, H = obs.F, obs.G, obs.B_phi, obs.M, obs.C, obs.Gamma, obs.H
    db = codec.db
    accel_id = gw.corners["RL"].accel.frame_id
    duty_id = gw.corners["RL"].duty.frame_id
    force_id = gw.corners["RL"].force.frame_id
    xp = obs.x_prior.copy()
    u = 0.0
    naive, ours = [], []
    for i, msg in enumerate(msgs):
        t = i * 1e-3
        msg.timestamp = t
        if msg.arbitration_id == duty_id:
            u = db.decode_message(duty_id, msg.data)["DutyCycle"]
            gw.handle(msg, t)
            continue
        t0 = time.perf_counter_ns()
        v = db.decode_message(accel_id, msg.data, decode_choices=False)
        y = np.array((v["SprungAccel"], v["UnsprungAccel"]))
        x = xp + M @ (y - C @ xp)
        xp = F @ x + G @ y + B * (u * math.tanh(float(Gam @ x)))
        f = float(H @ x)
        db.encode_message(
            force_id,
            {
                "CRC": 0,
                "Counter": 0,
                "Status": 1,
                "DamperForce": f,
                "Deflection": float(x[0]),
                "DeflectionVelocity": float(x[1] - x[3]),
            },
            strict=False,
        )
        t1 = time.perf_counter_ns()
        gw.handle(msg, t)
        t2 = time.perf_counter_ns()
        naive.append(t1 - t0)
        ours.append(t2 - t1)
    return naive, ours


if __name__ == "__main__":
    sys.exit(main())
