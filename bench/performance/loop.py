"""Per-frame processing time of the gateway loop, against the loop a user would write.

    python bench/performance/loop.py [--frames N] [--observer FILE]

First table: each accelerometer frame of a simulated ISO 8608 run is sent on one
python-can virtual bus handle; the gateway's handle receives it, checks and decodes it,
steps the observer, encodes the force frame and sends it, timed per frame with
``perf_counter_ns``. The baseline, in the same process, is the bus alone (receive and
send the same frame back): the ratio is what the gateway adds on top of python-can.

Second table, no bus, interleaved frame by frame on the same frames (receive timestamps
at 1 kHz): ``Gateway.handle`` (the compiled path, ``gateway.runtime.fastpath``, for every plain
frame: E2E check and sequence, decode, plausibility, observer step, encode), the same
with every frame through Python (``Corner.set_fast(False)``), that with the observer's
step taken out (timed inside it and subtracted) and with every observer call answered at
once by a stand-in (no estimate: what the Python loop costs whatever the observer; a numpy
step also slows the code around it, through its allocations and the caches it evicts),
the kernel's step alone (called from Python on an observer of its own), and two naive
anchors with the same libraries, no E2E and no checks: ``cantools`` ``decode_message``, a
numpy step, ``encode_message``; (a) of the nominal gain alone, (b) of the observer as
shipped (its adaptation bank: every member stacked in one numpy step, the lowest averaged
NIS gives the force). The goals: ≥ 4× faster than the naive loop at the median, ≥ 3× at
p99.

Third and fourth tables: where the time of ``Gateway.handle`` goes on the compiled path
and through Python, median per accelerometer frame (each part timed inside a wrapper,
the timer's own cost subtracted; "the rest" is the loop's own code between the parts).
Figures depend on the machine's load: compare the ratios, which come from the same run.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from gateway.bus.codec import NetworkCodec
from gateway.config import Config
from gateway.observer import Observer, ObserverFile

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common.harness import Gateway, frames, on_bus

GOAL_MEDIAN, GOAL_P99 = 4.0, 3.0


def stats(ns: list[int] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(ns) / 1000.0
    return float(np.median(a)), float(np.percentile(a, 99))


class NaiveNominal:
    """The ten-line loop: cantools decode, one numpy step of the nominal gain, encode."""

    def __init__(self, codec: NetworkCodec, observer: ObserverFile) -> None:
        m = observer.matrices
        self.F, self.G, self.M, self.C = m["F"], m["G"], m["M"], m["C"]
        self.B, self.Gam, self.H = m["B_phi"][:, 0], m["Gamma"][0], m["H"][0]
        self.xp = np.zeros(observer.nstates)
        self.db = codec.db
        self.accel_id = codec["ACCEL_RL"].frame_id
        self.force_id = codec["FORCE_RL"].frame_id

    def __call__(self, data: bytes | bytearray, u: float) -> bytes:
        v = self.db.decode_message(self.accel_id, data, decode_choices=False)
        y = np.array((v["SprungAccel"], v["UnsprungAccel"]))
        x = self.xp + self.M @ (y - self.C @ self.xp)
        self.xp = self.F @ x + self.G @ y + self.B * (u * math.tanh(float(self.Gam @ x)))
        return self.encode(float(self.H @ x), x)

    def encode(self, f: float, x: np.ndarray) -> bytes:
        return self.db.encode_message(
            self.force_id,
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


class NaiveBank(NaiveNominal):
    """The same loop for the observer as shipped: every member of its bank in one stacked
    numpy step, the member of lowest averaged NIS gives the force."""

    def __init__(self, codec: NetworkCodec, observer: ObserverFile) -> None:
        super().__init__(codec, observer)
        mats = [m for _, m in observer.members] or [observer.matrices]
        st = lambda key: np.stack([m[key] for m in mats])  # noqa: E731
        self.F, self.G, self.M, self.C = st("F"), st("G"), st("M"), st("C")
        self.B, self.Gam, self.H = st("B_phi")[:, :, 0], st("Gamma")[:, 0], st("H")[:, 0]
        self.S_inv = np.linalg.inv(st("S")) if "S" in mats[0] else np.eye(2)[None]
        self.alpha = observer.sample_time_s / float(observer.adaptation.get("nis_time_s", 1.0))
        self.xp = np.zeros((len(mats), observer.nstates))
        self.nis = np.full(len(mats), 2.0)

    def __call__(self, data: bytes | bytearray, u: float) -> bytes:
        v = self.db.decode_message(self.accel_id, data, decode_choices=False)
        y = np.array((v["SprungAccel"], v["UnsprungAccel"]))
        nu = y - np.einsum("kij,kj->ki", self.C, self.xp)
        x = self.xp + np.einsum("kij,kj->ki", self.M, nu)
        phi = u * np.tanh(np.einsum("kj,kj->k", self.Gam, x))
        self.xp = np.einsum("kij,kj->ki", self.F, x) + self.G @ y + self.B * phi[:, None]
        self.nis += self.alpha * (np.einsum("ki,kij,kj->k", nu, self.S_inv, nu) - self.nis)
        k = int(np.argmin(self.nis))
        return self.encode(float(self.H[k] @ x[k]), x[k])


def bus_table(msgs: list[can.Message], codec: NetworkCodec, observer: ObserverFile) -> None:
    with on_bus("bench-loop", codec, observer) as (gw, src):
        base, total = _bus_times(gw, src, msgs)
    bm, bp = stats(base)
    tm, tp = stats(total)
    print(f"{len(total)} accelerometer frames, python-can {can.__version__} virtual bus")
    print(f"{'':34s} {'median µs':>10s} {'p99 µs':>8s}")
    print(f"{'bus alone (baseline)':34s} {bm:10.1f} {bp:8.1f}")
    print(
        f"{'receive → handle → send':34s} {tm:10.1f} {tp:8.1f}   ratio {tm / bm:.2f} (median), "
        f"{tp / bp:.2f} (p99)"
    )
    print(f"budget at 1 kHz: 1000 µs per sample; p99 uses {tp / 10:.1f} %")


def _bus_times(gw: Gateway, src: can.BusABC, msgs: list[can.Message]) -> tuple[list, list]:
    """Per frame, in turn: the bus alone (receive the frame, send it back) and the gateway
    (receive, handle, send the answer), ns; the gateway's of the accelerometer frames."""
    assert gw.bus is not None
    accel_id = gw.corners["RL"].accel.frame_id
    base, total = [], []
    for msg in msgs[:2000]:  # warm-up
        src.send(msg)
        out = gw.handle(gw.bus.recv(), time.monotonic())
        if out is not None:
            gw.bus.send(out)
    for msg in msgs:
        src.send(msg)  # baseline: the bus alone
        t0 = time.perf_counter_ns()
        m = gw.bus.recv()
        gw.bus.send(m)
        base.append(time.perf_counter_ns() - t0)
        src.recv(timeout=0.0)
        src.send(msg)  # the gateway
        t0 = time.perf_counter_ns()
        m = gw.bus.recv()
        out = gw.handle(m, time.monotonic())
        if out is not None:
            gw.bus.send(out)
        t1 = time.perf_counter_ns()
        if m.arbitration_id == accel_id:
            total.append(t1 - t0)
        src.recv(timeout=0.0)
    return base, total


def _timed(fn: Callable, acc: list[int]) -> Callable:
    clock = time.perf_counter_ns

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        r = fn(*args, **kwargs)
        acc.append(clock() - t0)
        return r

    return timed


def _timer_cost() -> float:
    """What a wrapper's own clock reads add to the time it measures (ns)."""
    acc: list[int] = []
    f = _timed(lambda: None, acc)
    for _ in range(20000):
        f()
    return float(np.median(acc))


class FreeObserver:
    """A stand-in for the observer whose every call the loop makes is answered at once (no
    estimate: zero innovation and state): Gateway.handle with it is what the loop costs
    whatever the observer, the floor a faster observer brings it towards."""

    def __init__(self, observer: Any) -> None:
        self.file = observer.file
        self.x = np.zeros(observer.file.nstates)
        self.force_n = 0.0
        self.innovation = np.zeros(2)

    def innovation_for(self, sprung_accel: float, unsprung_accel: float) -> tuple[float, float]:
        return 0.0, 0.0

    def step(self, *args: Any, **kwargs: Any) -> float:
        return 0.0

    def skip(self, duty_cycle: float) -> None:
        pass

    def bounded(self, limit: float) -> bool:
        return True

    def snapshot(self, into: Any = None) -> None:
        return None

    def reset(self) -> None:
        pass


def interleaved(
    msgs: list[can.Message], codec: NetworkCodec, observer: ObserverFile
) -> tuple[dict[str, np.ndarray], float]:
    """Per accelerometer frame, in turn on each frame: both naive loops, Gateway.handle
    (the compiled path for plain frames), Gateway.handle through Python alone, the same on
    a twin gateway whose observer step is timed from inside, on one whose observer calls
    are free, and the kernel's step alone on an observer of its own; and the share of the
    frames the compiled path took."""
    config = Config(stale_after_s=10.0)
    gw, slow, twin, free = (Gateway(config, codec=codec, observer=observer) for _ in range(4))
    for g in (slow, twin, free):
        g.corners["RL"].set_fast(False)
    free.corners["RL"].observer = FreeObserver(free.corners["RL"].observer)  # type: ignore
    step_ns: list[int] = []
    obs = twin.corners["RL"].observer
    obs.step = _timed(obs.step, step_ns)  # type: ignore[method-assign]
    cost = _timer_cost()
    naive_a, naive_b = NaiveNominal(codec, observer), NaiveBank(codec, observer)
    fast = gw.corners["RL"]
    accel_id, duty_id = fast.accel.frame_id, fast.duty.frame_id
    python_frames = [0]
    python = fast._on_accel

    def counted(*args: Any) -> Any:
        python_frames[0] += 1
        return python(*args)

    fast._on_accel = counted  # type: ignore[method-assign,assignment]
    alone = Observer(observer)  # the kernel's step alone, on its own state
    kstep, P, S, nogain = alone._step_k, alone._P, alone._S, alone._nogain
    unpack = fast.accel.unpacker(("SprungAccel", "UnsprungAccel"))
    db = codec.db
    u = 0.0
    keys = ("a", "b", "handle", "python", "no step", "free", "kernel")
    out: dict[str, list[float]] = {k: [] for k in keys}
    clock = time.perf_counter_ns
    handle, handle_slow = gw.handle, slow.handle
    handle_twin, handle_free = twin.handle, free.handle
    for msg in msgs:
        t = msg.timestamp
        if msg.arbitration_id == duty_id:
            u = db.decode_message(duty_id, msg.data)["DutyCycle"]
            for h in (handle, handle_slow, handle_twin, handle_free):
                h(msg, t)
            continue
        if msg.arbitration_id != accel_id:
            continue
        decoded = unpack(msg.data)
        assert decoded is not None
        zs, zus = decoded[1:]
        t0 = clock()
        naive_a(msg.data, u)
        t1 = clock()
        naive_b(msg.data, u)
        t2 = clock()
        handle(msg, t)
        t3 = clock()
        handle_slow(msg, t)
        t4 = clock()
        step_ns.clear()
        handle_twin(msg, t)
        t5 = clock()
        handle_free(msg, t)
        t6 = clock()
        kstep(P, S, nogain, zs, zus, u, alone._sel)
        t7 = clock()
        out["a"].append(t1 - t0)
        out["b"].append(t2 - t1)
        out["handle"].append(t3 - t2)
        out["python"].append(t4 - t3)
        out["no step"].append(t5 - t4 - sum(step_ns) - len(step_ns) * cost)
        out["free"].append(t6 - t5)
        out["kernel"].append(t7 - t6)
    share = 1.0 - python_frames[0] / max(1, fast.counters.accel + fast.counters.rejected)
    return {k: np.asarray(v) for k, v in out.items()}, share


def sections(
    msgs: list[can.Message], codec: NetworkCodec, observer: ObserverFile, *, fast: bool
) -> tuple[dict[str, float], float, float]:
    """Median ns per accelerometer frame in each part of Gateway.handle, in the rest of it
    (the whole less the parts, frame by frame) and in the whole; ``fast``: the compiled
    path's parts, else the Python path's."""
    gw = Gateway(Config(stale_after_s=10.0), codec=codec, observer=observer)
    loop = gw.corners["RL"]
    loop.set_fast(fast)
    obs, sensor = loop.observer, loop.sensor
    acc: dict[str, list[int]] = {}

    def wrap(group: str, obj: Any, name: str) -> None:
        setattr(obj, name, _timed(getattr(obj, name), acc.setdefault(group, [])))

    if fast:
        wrap("compiled: E2E, decode, sequence, plausibility, step", loop, "_check_step")
        wrap("Observer.after_step (bank, asymmetry)", obs, "after_step")
        wrap("compiled: bound, clamp, encode", loop, "_finish")
        wrap("the Python path (frames not plain)", loop, "_on_accel")
    else:
        wrap("observer: step", obs, "step")
        for name in ("innovation_for", "bounded", "snapshot"):
            wrap("observer: innovation_for, bounded, snapshot", obs, name)
        for name in ("check_values", "check_innovation", "learn", "update"):
            wrap("plausibility (SensorCheck)", sensor, name)
        wrap("E2E check + decode (generated)", loop, "_unpack_accel")
        wrap("sequence (counter, arrival time)", loop.accel_seq, "order")
        wrap("encode (generated) + can.Message", loop, "_frame_force")
    cost = _timer_cost()
    outer = _wrapper_cost(cost)
    accel_id = loop.accel.frame_id
    parts: dict[str, list[float]] = {k: [] for k in acc}
    rest, whole = [], []
    clock = time.perf_counter_ns
    for msg in msgs:
        is_accel = msg.arbitration_id == accel_id
        for v in acc.values():
            v.clear()
        t0 = clock()
        gw.handle(msg, msg.timestamp)
        t1 = clock()
        if is_accel:
            calls = sum(len(v) for v in acc.values())
            inner = {k: sum(v) - len(v) * cost for k, v in acc.items()}
            total = t1 - t0 - calls * outer  # what the wrappers added taken out
            for k, ns in inner.items():
                parts[k].append(ns)
            rest.append(total - sum(inner.values()))
            whole.append(total)
    return (
        {k: float(np.median(v)) for k, v in parts.items()},
        float(np.median(rest)),
        float(np.median(whole)),
    )


def _wrapper_cost(cost: float) -> float:
    """What a timing wrapper adds around a call, beyond the time it reports (ns)."""
    acc: list[int] = []
    noop = _timed(lambda: None, acc)
    clock = time.perf_counter_ns
    plain, wrapped = [], []
    for _ in range(20000):
        t0 = clock()
        (lambda: None)()
        t1 = clock()
        noop()
        t2 = clock()
        plain.append(t1 - t0)
        wrapped.append(t2 - t1)
    return float(np.median(wrapped) - np.median(plain)) - (float(np.median(acc)) - cost)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--observer", type=Path, help="observer file (default: the shipped one)")
    args = ap.parse_args()
    codec = NetworkCodec()
    observer = ObserverFile.load(args.observer)
    msgs = frames(args.frames, codec)
    bus_table(msgs, codec, observer)
    r, share = interleaved(msgs, codec, observer)
    st = {k: stats(v) for k, v in r.items()}
    members = len(observer.members) or 1
    print(f"\nper frame, no bus, interleaved ({len(r['handle'])} accelerometer frames)")
    print(f"{'':44s} {'median µs':>10s} {'p99 µs':>8s}")
    for key, label in (
        ("a", "(a) naive, nominal gain"),
        ("b", f"(b) naive, the {members}-member bank as shipped"),
        ("handle", "Gateway.handle (compiled path)"),
        ("python", "Gateway.handle, every frame through Python"),
        ("no step", "  the same without the observer step"),
        ("free", "  the same, every observer call free"),
        ("kernel", "the kernel's step alone (a call from Python)"),
    ):
        print(f"{label:44s} {st[key][0]:10.1f} {st[key][1]:8.1f}")
    print(f"frames the compiled path took: {share:.1%} (the rest: Python)")
    print(f"\nspeed-up over the naive loop (goal ≥ {GOAL_MEDIAN:g}× median, ≥ {GOAL_P99:g}× p99)")
    for key, name in (
        ("handle", "Gateway.handle"),
        ("python", "  through Python"),
        ("no step", "  without the step"),
        ("free", "  observer free"),
    ):
        m, p = st[key]
        for anchor in ("a", "b"):
            nm, npp = st[anchor]
            ok = "met" if nm / m >= GOAL_MEDIAN and npp / p >= GOAL_P99 else "not met"
            print(f"  {name:22s} vs ({anchor}): {nm / m:5.2f}× median, {npp / p:5.2f}× p99   {ok}")
    for fast, title in ((True, "the compiled path"), (False, "every frame through Python")):
        parts, rest, whole = sections(msgs, codec, observer, fast=fast)
        print(f"\nwhere Gateway.handle's time goes, {title} (median per accelerometer frame)")
        print(f"{'':52s} {'µs':>6s} {'share':>6s}")
        for name, ns in sorted(parts.items(), key=lambda kv: -kv[1]):
            print(f"{name:52s} {ns / 1000:6.2f} {ns / whole:6.0%}")
        label = "the rest: dispatch, status, counters, glue"
        if fast:
            label = "the rest: dispatch, from_bytes, can.Message, glue"
        print(f"{label:52s} {rest / 1000:6.2f} {rest / whole:6.0%}")
        print(f"{'Gateway.handle':52s} {whole / 1000:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
