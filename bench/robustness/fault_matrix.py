"""Bus and sensor faults beyond the fault table, through a real gateway, case by case.

    python bench/robustness/fault_matrix.py [--duration S] [--only TEXT] [--network classic|fd|both]
                                 [--json OUT]

Each case changes the frames of a simulated ISO 8608 class C run (corner RL, 1 kHz, frames
received 50 µs after their sample instant, ``gateway.sim.faults.frame_stream``) from ``A`` =
1 s on, on the classic bench network (``dbc/damper_bench.dbc``) or the four-corner CAN FD
one (``dbc/damper_bench_fd.dbc``, frames flagged FD and BRS as it says), and feeds them
through ``Gateway.handle`` with their receive timestamps, the corner's STALE timer
(``Corner.tick``) between frames as the daemon's loop runs it. Per case:

- *frames*: frames fed; *answered*: force frames sent (with the STALE ones);
- *reported*: what the gateway said: its counters that moved (but the samples, duty-cycle
  frames and frames sent), and the statuses other than INIT/OK its force frames carried;
- *finite*: every force frame and the observer's state finite;
- *NRMSE ×*: force NRMSE over the answered samples from ``A`` + 0.5 s to the end (the
  window's end + 0.5 s for a fault over a window), as a multiple of the clean run's over
  the same samples;
- *verdict*: PASS when no frame's processing failed (``errors`` 0, no reset), every
  estimate is finite, NRMSE × is within the case's bound, and the case's own check holds
  (what it must report, or that it must change nothing).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can
import numpy as np

from gateway.bus.codec import COUNTER_MODULO, FrameCodec, NetworkCodec, Status, crc8_0x1d
from gateway.config import Config
from gateway.sim import load_scenario
from gateway.sim.plant import Simulation, simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.common
from bench.common import faultrun
from bench.common.faultrun import CORNER, Stream, nrmse
from bench.common.harness import Corner, Run

A = 1.0  #: the faults start here
NETWORKS = {"classic": "dbc/damper_bench.dbc", "fd": "dbc/damper_bench_fd.dbc"}
QUIET = {"accel", "duty", "sent"}  # counters every run moves


@dataclass
class Ctx:
    """What a case's change needs: the corner's codecs, the run's length."""

    accel: FrameCodec
    duty: FrameCodec
    end_s: float


@dataclass
class Case:
    name: str
    change: Callable[[Stream, Ctx], Stream]
    #: the case's own check on the result (what it must report), True if none
    check: Callable[[dict[str, Any]], bool] = lambda r: True
    max_ratio: float = 1.5  #: NRMSE × bound
    until_s: float = A  #: the fault's end (NRMSE × is taken from here + 0.5 s)
    same: bool = False  #: the answers must be the clean run's, bit for bit
    note: str = ""


@dataclass
class Result:
    network: str
    case: str
    frames: int
    answered: int
    reported: dict[str, int]
    statuses: list[str]
    finite: bool
    ratio: float
    verdict: str
    why: list[str] = field(default_factory=list)


# -- building blocks of the cases ---------------------------------------------------------


def _is(msg: can.Message, codec: FrameCodec) -> bool:
    return msg.arbitration_id == codec.frame_id and not msg.is_extended_id


def _like(msg: can.Message, data: bytes | bytearray, **kw: Any) -> can.Message:
    """A frame as ``msg`` (ID, time, flags) with another payload."""
    args: dict[str, Any] = {
        "timestamp": msg.timestamp,
        "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id,
        "is_fd": msg.is_fd,
        "bitrate_switch": msg.bitrate_switch,
        "data": bytes(data),
        "check": False,
    }
    args.update(kw)
    return can.Message(**args)


def each(
    codec_of: Callable[[Ctx], FrameCodec],
    f: Callable[[float, can.Message, int, Ctx], list[tuple[float, can.Message, int]]],
    lo: float = A,
    hi: float = math.inf,
) -> Callable[[Stream, Ctx], Stream]:
    """Apply ``f`` to every frame of one message in [lo, hi); the others as they are."""

    def change(stream: Stream, ctx: Ctx) -> Stream:
        codec = codec_of(ctx)
        out: Stream = []
        for t, m, k in stream:
            if lo <= t < hi and _is(m, codec):
                out.extend(f(t, m, k, ctx))
            else:
                out.append((t, m, k))
        out.sort(key=lambda e: e[0])
        return out

    return change


def _accel(ctx: Ctx) -> FrameCodec:
    return ctx.accel


def _duty(ctx: Ctx) -> FrameCodec:
    return ctx.duty


def extra(make: Callable[[can.Message, Ctx], can.Message | None], every: int = 50):
    """Beside every ``every``-th accelerometer frame from A on, a frame ``make`` builds."""

    def f(t: float, m: can.Message, k: int, ctx: Ctx) -> list[tuple[float, can.Message, int]]:
        out = [(t, m, k)]
        if k % every == 0:
            x = make(m, ctx)
            if x is not None:
                x.timestamp = m.timestamp + 1e-5
                out.append((t + 1e-5, x, -1))
        return out

    return each(_accel, f)


def values(
    g: Callable[[int, float, float], tuple[float, float]], lo: float = A, hi: float = math.inf
):
    """The accelerometer values (zs, zus) of sample k replaced by ``g(k, zs, zus)``, the
    frame re-encoded with its counter (CRC valid)."""

    def f(t: float, m: can.Message, k: int, ctx: Ctx) -> list[tuple[float, can.Message, int]]:
        v = ctx.accel.decode(m.data)
        zs, zus = g(k, v["SprungAccel"], v["UnsprungAccel"])
        data = ctx.accel.encode({"SprungAccel": zs, "UnsprungAccel": zus}, m.data[1] & 15)
        return [(t, _like(m, data), k)]

    return each(_accel, f, lo, hi)


def recounted(codec_of: Callable[[Ctx], FrameCodec], counter: Callable[[int, int], int]):
    """Every frame of one message from A on re-protected with counter ``counter(i, c)``
    (i the frame's index from A, c its counter), CRC valid."""

    def change(stream: Stream, ctx: Ctx) -> Stream:
        codec = codec_of(ctx)
        out: Stream = []
        i = 0
        for t, m, k in stream:
            if t >= A and _is(m, codec):
                data = bytearray(m.data)
                data[1] = (data[1] & 0xF0) | (counter(i, data[1] & 15) & 15)
                data[0] = crc8_0x1d(data[1 : codec.length], codec.id_crc)
                m = _like(m, data)
                i += 1
            out.append((t, m, k))
        return out

    return change


def stamps(g: Callable[[float], Any]):
    """Every frame's receive timestamp from A on replaced by ``g(timestamp)``."""

    def change(stream: Stream, ctx: Ctx) -> Stream:
        for t, m, _ in stream:
            if t >= A:
                m.timestamp = g(m.timestamp)
        return stream

    return change


def flags(**kw: Any):
    """Every frame from A on with these flags (``is_fd``, ``bitrate_switch``, …)."""

    def change(stream: Stream, ctx: Ctx) -> Stream:
        for t, m, _ in stream:
            if t >= A:
                for key, v in kw.items():
                    setattr(m, key, v)
        return stream

    return change


def drop(keep: Callable[[float, can.Message, int, Ctx], bool]):
    def change(stream: Stream, ctx: Ctx) -> Stream:
        return [(t, m, k) for t, m, k in stream if keep(t, m, k, ctx)]

    return change


def _gap(n: int, at: int = 1000):
    return drop(lambda t, m, k, ctx: not (at <= k < at + n and _is(m, ctx.accel)))


def _counted(**want: int) -> Callable[[dict[str, Any]], bool]:
    """The counters are exactly these."""
    return lambda r: all(r["reported"].get(k, 0) == v for k, v in want.items())


def _moved(*names: str) -> Callable[[dict[str, Any]], bool]:
    """These counters moved, or the force frames carried these statuses."""
    return lambda r: all(r["reported"].get(n, 0) > 0 or n in r["statuses"] for n in names)


def _masquerade(m: can.Message, ctx: Ctx) -> can.Message:
    data = bytearray(ctx.accel.encode({"SprungAccel": 0.3, "UnsprungAccel": -0.2}, 0))
    data[1] = m.data[1]
    data[0] = crc8_0x1d(data[1 : ctx.accel.length], ctx.duty.id_crc)  # DUTY's data ID
    return _like(m, data)


def _counter15(m: can.Message, ctx: Ctx) -> can.Message:
    data = bytearray(m.data)
    data[1] |= 0x0F
    data[0] = crc8_0x1d(data[1 : ctx.accel.length], ctx.accel.id_crc)
    return _like(m, data)


def _stale_counter(m: can.Message, ctx: Ctx) -> can.Message:
    """The CRC right, the counter the previous frame's, the values far off."""
    c = ((m.data[1] & 15) - 1) % COUNTER_MODULO
    return _like(m, ctx.accel.encode({"SprungAccel": 60.0, "UnsprungAccel": -90.0}, c))


def _replayed(stream: Stream, ctx: Ctx) -> Stream:
    """Every 100th accelerometer frame from A on sent again 15 frames later (the same
    counter: a wrap-around alias), values of its own time."""
    out: Stream = []
    held: dict[int, can.Message] = {}
    for t, m, k in stream:
        out.append((t, m, k))
        if t >= A and _is(m, ctx.accel):
            if k % 100 == 0:
                held[k + 15] = m
            old = held.pop(k, None)
            if old is not None:
                out.append((t + 1e-5, _like(old, old.data, timestamp=m.timestamp + 1e-5), -1))
    return out


def _with_duty_raw(m: can.Message, raw: int, ctx: Ctx) -> can.Message:
    """The duty-cycle frame ``m`` with DutyCycle's raw value ``raw`` (16 bits), CRC valid."""
    data = bytearray(m.data)
    data[2:4] = raw.to_bytes(2, "little")
    data[0] = crc8_0x1d(data[1 : ctx.duty.length], ctx.duty.id_crc)
    return _like(m, data)


def _duty_raw(raw: int):
    """The duty-cycle frames of [A, A + 0.5) with raw value ``raw``."""
    return each(_duty, lambda t, m, k, ctx: [(t, _with_duty_raw(m, raw, ctx), k)], A, A + 0.5)


def _jump(j: int) -> Callable[[int, int], int]:
    """The counter from A on ahead by ``j`` − 1: one jump by ``j``, nothing lost."""
    return lambda i, c: (c + j - 1) % COUNTER_MODULO


def _random_stamps(stream: Stream, ctx: Ctx) -> Stream:
    """Every receive timestamp from A on moved at random within ±1 h (seeded)."""
    rng = np.random.default_rng(5)
    return stamps(lambda t: t + rng.uniform(-3600.0, 3600.0))(stream, ctx)


def _duty_raw_each(raw: Callable[[int], int]):
    """The duty-cycle frames of [A, A + 0.5) with raw value ``raw(i)``, i their index."""
    i = [0]

    def f(t: float, m: can.Message, k: int, ctx: Ctx) -> list[tuple[float, can.Message, int]]:
        i[0] += 1
        return [(t, _with_duty_raw(m, raw(i[0]), ctx), k)]

    return each(_duty, f, A, A + 0.5)


def _frame_formats() -> list[Case]:
    """Frames of other shapes and formats beside or instead of the accelerometer's: DLC,
    remote and error frames, extended IDs, FD, BRS and ESI flags, echoes."""
    return [
        Case("clean", lambda s, c: s, same=True),
        Case(
            "short DLC (3 bytes), 1 in 50",
            extra(lambda m, c: _like(m, m.data[:3])),
            _moved("wrong_length"),
            same=True,
        ),
        Case(
            "long DLC (8 bytes), 1 in 50",
            extra(lambda m, c: _like(m, bytes(m.data) + b"\0\0")),
            _moved("wrong_length"),
            same=True,
        ),
        Case(
            "DLC 0, 1 in 50", extra(lambda m, c: _like(m, b"")), _moved("wrong_length"), same=True
        ),
        Case(
            "remote frames with the ID",
            extra(
                lambda m, c: can.Message(
                    arbitration_id=m.arbitration_id,
                    is_extended_id=False,
                    is_remote_frame=True,
                    dlc=6,
                )
            ),
            same=True,
        ),
        Case("error frames", extra(lambda m, c: can.Message(is_error_frame=True)), same=True),
        Case(
            "extended ID, same number",
            extra(lambda m, c: _like(m, m.data, is_extended_id=True), every=1),
            same=True,
        ),
        Case(
            "FD flag flipped",
            lambda s, c: flags(is_fd=not c.accel.fd)(s, c),
            same=True,
            note="protected frames accepted in either format",
        ),
        Case("BRS and ESI set", flags(bitrate_switch=True, error_state_indicator=True), same=True),
        Case("is_rx False (an echo)", flags(is_rx=False), same=True),
    ]


def _counters_and_loss() -> list[Case]:
    """Frames repeated, replayed and lost; senders restarting their counter."""
    return [
        Case(
            "every frame twice",
            each(
                _accel,
                lambda t, m, k, c: [
                    (t, m, k),
                    (t + 1e-5, _like(m, m.data, timestamp=m.timestamp + 1e-5), -1),
                ],
            ),
            _moved("repeated"),
            same=True,
        ),
        Case("replayed 15 counters later", _replayed, _moved("repeated"), same=True),
        *(
            Case(f"{n} frames lost", _gap(n), _counted(lost=n), until_s=A + n / 1000)
            for n in (1, 2, 7, 8, 13, 14, 15, 16, 29, 30)
        ),
        Case(
            "100 frames lost",
            _gap(100),
            lambda r: _counted(lost=100)(r) and _moved("STALE")(r),
            until_s=A + 0.1,
        ),
        Case(
            "sender restarts at 0",
            recounted(_accel, lambda i, c: i % COUNTER_MODULO),
            _counted(restarts=1, lost=0),
        ),
        Case(
            "duty sender restarts at 0",
            recounted(_duty, lambda i, c: i % COUNTER_MODULO),
            _counted(lost=0),
        ),
    ]


def _timestamps() -> list[Case]:
    """Receive timestamps moved back, forward, frozen, 0, None, NaN."""
    return [
        Case("timestamps back 1 h", stamps(lambda t: t - 3600), _counted(clock_back=1)),
        Case(
            "timestamps forward 1 h",
            stamps(lambda t: t + 3600),
            _moved("lost"),
            note="counted lost as the clock says: the estimate bridged and on",
        ),
        Case("timestamps frozen", stamps(lambda t: A), _counted(clock_back=1)),
        Case("timestamps 0", stamps(lambda t: 0.0), _counted(clock_back=1)),
        Case("timestamps None", stamps(lambda t: None), _moved("untimed"), same=True),
        Case("timestamps NaN", stamps(lambda t: math.nan), _moved("untimed"), same=True),
    ]


def _signal_values() -> list[Case]:
    """The duty-cycle frames gone or out of range; accelerations at the limits, stuck,
    sign flipped."""
    w = A + 0.3  # the end of the short sensor-fault windows
    return [
        Case(
            "duty frames gone 1 s",
            drop(lambda t, m, k, c: not (A <= t < A + 1 and _is(m, c.duty))),
            _moved("DEGRADED"),
            until_s=A + 1,
        ),
        Case(
            "duty raw 0xFFFF (6.55) 0.5 s", _duty_raw(0xFFFF), _moved("duty_range"), until_s=A + 0.5
        ),
        Case(
            "accelerations at the DBC limits",
            values(lambda k, s, u: (163.835, -163.84), A, w),
            _moved("SENSOR_FAULT"),
            until_s=w,
        ),
        Case(
            "accelerations saturated, sign alternating",
            values(lambda k, s, u: (1e6 * (-1) ** k, -1e6 * (-1) ** k), A, w),
            _moved("SENSOR_FAULT"),
            until_s=w,
        ),
        Case(
            "sprung stuck at 2.5 m/s²",
            values(lambda k, s, u: (2.5, u), A, A + 0.5),
            _moved("SENSOR_FAULT"),
            until_s=A + 0.5,
        ),
        Case(
            "both stuck at their last value",
            values(lambda k, s, u: (0.7, -1.1), A, A + 0.5),
            _moved("SENSOR_FAULT"),
            until_s=A + 0.5,
        ),
        Case(
            "sign flipped",
            values(lambda k, s, u: (-s, -u), A, w),
            _moved("SENSOR_FAULT"),
            until_s=w,
            max_ratio=2.0,
        ),
    ]


def _protection() -> list[Case]:
    """Frames with a valid CRC but another data ID, counter 15, a stale counter; payloads
    of all 0x00 or 0xFF."""
    return [
        Case(
            "ACCEL with DUTY's data ID", extra(_masquerade, every=20), _moved("bad_crc"), same=True
        ),
        Case(
            "counter 15, CRC valid", extra(_counter15, every=20), _moved("bad_counter"), same=True
        ),
        Case(
            "CRC valid, counter stale", extra(_stale_counter, every=20), _moved("late"), same=True
        ),
        Case(
            "all-0x00 and all-0xFF payloads",
            extra(lambda m, c: _like(m, bytes([0xFF * (m.data[1] & 1)]) * len(m.data)), every=10),
            _moved("bad_crc"),
            same=True,
        ),
    ]


def _variants() -> list[Case]:
    """Variants of the rows above: counter jumps, a long gap, random and running-backwards
    timestamps, the unsprung sign, the duty at its ends, a stuck counter."""
    w = A + 0.3  # the end of the short sensor-fault windows
    return [
        *(
            Case(
                f"counter jumps by {j}, none lost",
                recounted(_accel, _jump(j)),
                _counted(repeated=0, unexpected=0),
                note="a skip of the sender's own: at most one sample bridged",
            )
            for j in (2, 3, 7, 8, 14)
        ),
        Case("1000 frames lost (1 s)", _gap(1000), _moved("STALE"), until_s=A + 1.0, max_ratio=2.0),
        Case(
            "timestamps random over ±1 h",
            _random_stamps,
        ),
        Case("timestamps running backwards", stamps(lambda t: 2 * A - t), _counted(clock_back=1)),
        Case(
            "unsprung sign flipped",
            values(lambda k, s, u: (s, -u), A, w),
            _moved("SENSOR_FAULT"),
            until_s=w,
            max_ratio=2.0,
        ),
        Case(
            "duty at exactly 0 and 1",
            _duty_raw_each(lambda i: 10000 * (i % 2)),
            _counted(duty_range=0),
            until_s=A + 0.5,
            max_ratio=3.0,
        ),
        Case(
            "counter stuck 50 frames",
            recounted(_accel, lambda i, c: 3 if i < 50 else c),
            _moved("repeated"),
            until_s=A + 0.05,
        ),
    ]


def cases(end_s: float) -> list[Case]:
    """The matrix (module docstring)."""
    return [
        *_frame_formats(),
        *_counters_and_loss(),
        *_timestamps(),
        *_signal_values(),
        *_protection(),
        *_variants(),
    ]


# -- running them --------------------------------------------------------------------------


def run(sim: Simulation, network: str, case: Case | None) -> Run:
    """The run's frames on ``network`` (flagged FD and BRS as its DBC says), changed by
    ``case``, through a fresh gateway, its STALE timer between frames."""
    dbc = Path(NETWORKS[network])

    def change(stream: Stream, loop: Corner) -> Stream:
        for _, m, _ in stream:  # as the DBC says
            m.is_fd, m.bitrate_switch = loop.accel.fd, loop.accel.bitrate_switch
        if case is not None:
            stream = case.change(stream, Ctx(loop.accel, loop.duty, float(sim.time_s[-1])))
        return stream

    config = Config(dbc=dbc, corners=(CORNER,))
    return faultrun.run(sim, config=config, codec=NetworkCodec(dbc), change=change, tick=True)


def evaluate(sim: Simulation, network: str, case: Case, clean: Run) -> Result:
    r = run(sim, network, case)
    loop = r.gateway.corners[CORNER]
    c = loop.counters.as_dict()
    reported = {k: v for k, v in c.items() if v and k not in QUIET}
    sent = np.concatenate([r.status, r.stale])  # the statuses of every force frame sent
    statuses = sorted({Status(s).name for s in sent} - {"INIT", "OK"})
    finite = bool(np.all(np.isfinite(r.force)) and np.all(np.isfinite(loop.observer.x)))
    lo = case.until_s + 0.5
    ratio = nrmse(r, sim, lo) / nrmse(clean, sim, lo)
    why = []
    if c["errors"] or c["resets"]:
        why.append("a frame's processing failed")
    if not finite:
        why.append("not finite")
    if not ratio <= case.max_ratio:
        why.append(f"NRMSE ×{ratio:.2f} > {case.max_ratio}")
    info = {"reported": reported, "statuses": statuses}
    if not case.check(info):
        why.append("not reported as expected")
    if case.same and r.payloads != clean.payloads:
        why.append("answers differ from the clean run's")
    return Result(
        network,
        case.name,
        r.frames,
        len(r.payloads) + int(np.sum(sent == int(Status.STALE))),
        reported,
        statuses,
        finite,
        ratio,
        "PASS" if not why else "FAIL",
        why,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0, help="run length, s (default 3)")
    ap.add_argument("--only", default="", help="only the cases whose name contains this")
    ap.add_argument("--network", choices=("classic", "fd", "both"), default="both")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(message)s")
    sim = simulate(replace(load_scenario("iso-c"), duration_s=args.duration))
    networks = ("classic", "fd") if args.network == "both" else (args.network,)
    results = []
    print(
        f"{'network':8} {'case':42} {'frames':>6} {'answered':>8} {'finite':>6} "
        f"{'NRMSE ×':>7}  verdict  reported"
    )
    for network in networks:
        clean = run(sim, network, None)
        for case in cases(args.duration):
            if args.only not in case.name:
                continue
            r = evaluate(sim, network, case, clean)
            results.append(r)
            said = " ".join([*(f"{k}={v}" for k, v in r.reported.items()), *r.statuses])
            print(
                f"{network:8} {case.name:42} {r.frames:6d} {r.answered:8d} "
                f"{'yes' if r.finite else 'NO':>6} {r.ratio:7.2f}  {r.verdict:7}  "
                f"{said or '—'}{'  (' + '; '.join(r.why) + ')' if r.why else ''}"
            )
    failed = [r for r in results if r.verdict != "PASS"]
    print(f"\n{len(results) - len(failed)} of {len(results)} cases pass")
    if args.json:
        args.json.write_text(json.dumps([r.__dict__ for r in results], indent=1))
    return 3 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
