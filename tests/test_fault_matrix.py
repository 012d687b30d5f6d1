"""Faults beyond the fault table: receive timestamps, E2E edge payloads, a failing bus."""

import functools
import json
import logging
import math
import random
import struct
import threading
import time
from dataclasses import asdict, replace
from pathlib import Path

import can
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from gateway.bus.codec import COUNTER_MODULO, E2EStatus, NetworkCodec, Status
from gateway.config import BusConfig, Config
from gateway.observer import ObserverFile
from gateway.recording.reader import Frame, Recording, read_recordings
from gateway.recording.replay import rerun
from gateway.recording.writer import McapRecorder, open_recorder
from gateway.runtime import CLOCK_BACK_FRAMES, REOPEN_AFTER_S, Gateway
from gateway.runtime.gateway import _recordable
from gateway.sim import load_scenario
from gateway.sim.emulator import Emulator
from gateway.sim.faults import frame_stream
from gateway.sim.plant import simulate

e2e_p01 = pytest.importorskip("e2e.p01")

DBCS = ["dbc/damper_bench.dbc", "dbc/damper_bench_fd.dbc"]
A = 1.0  # fault start


@functools.cache
def _sim():
    return simulate(replace(load_scenario("iso-c"), duration_s=2.0))


def _run(mutate=None):
    """The ISO C frames through a fresh gateway, ``mutate(t, msg)`` applied to every frame
    received from ``A`` on: (sample index, force payload) of each answer, the gateway."""
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    out = []
    for t, msg, k in frame_stream(_sim(), loop.accel, loop.duty, None):
        if mutate is not None and t >= A:
            mutate(t, msg)
        r = gw.handle(msg, t)
        if r is not None:
            out.append((k, bytes(r.data)))
    return out, gw


def _nrmse_after(out, gw, lo=A + 0.1):
    loop = gw.corners["RL"]
    sim = _sim()
    k = np.array([a for a, _ in out])
    f = np.array([loop.force.decode(d)["DamperForce"] for _, d in out])
    m = k >= round(lo * 1000)
    e = f[m] - sim.force_n[k[m]]
    return float(np.sqrt(np.mean(e * e)) / np.ptp(sim.force_n))


@functools.cache
def _clean():
    return _run()


@pytest.mark.parametrize("stamp", [None, float("nan"), float("inf"), -float("inf")])
def test_frames_without_a_receive_timestamp_are_judged_by_their_counter(stamp, caplog):
    def untimed(t, msg):
        msg.timestamp = stamp

    with caplog.at_level(logging.WARNING, "gateway.daemon"):
        out, gw = _run(untimed)
    c = gw.corners["RL"].counters
    assert c.errors == c.resets == c.rejected == c.lost == 0
    assert c.untimed > 1000  # every frame from A on, both kinds
    assert out == _clean()[0]  # the same answers, bit for bit
    assert "without a usable receive timestamp" in caplog.text


@pytest.mark.parametrize("shift_s", [-A, -3600.0, 0.0])
def test_timestamps_that_go_back_or_freeze_do_not_lock_the_sensor_out(shift_s, caplog):
    """From A on every frame's timestamp is moved back (``shift_s`` < 0: a clock stepped
    back, then runs on), or frozen at A (0: an interface that stopped timestamping)."""

    def shifted(t, msg):
        msg.timestamp = A if shift_s == 0.0 else msg.timestamp + shift_s

    with caplog.at_level(logging.WARNING, "gateway.daemon"):
        out, gw = _run(shifted)
    c = gw.corners["RL"].counters
    assert c.errors == c.resets == 0
    assert c.clock_back == 1 and c.rejected <= CLOCK_BACK_FRAMES
    assert c.accel >= len(_sim().time_s) - CLOCK_BACK_FRAMES  # answered on, not locked out
    assert _nrmse_after(out, gw) <= 1.1 * _nrmse_after(*_clean())
    assert "receive timestamps of 0x102 went back" in caplog.text


def _corner_payloads(codec, rng):
    yield bytes(codec.length)
    yield b"\xff" * codec.length
    for _ in range(400):
        yield bytes(rng.randrange(256) for _ in range(codec.length))


@pytest.mark.parametrize("dbc", DBCS)
def test_acceptance_agrees_with_the_reference_on_any_payload(dbc):
    """All-zero, all-0xFF and random payloads, each with its CRC wrong and right (as the
    reference computes it), every counter value: ours accepts exactly what profile 1 does."""
    net = NetworkCodec(dbc)
    rng = random.Random(7)
    both = e2e_p01.E2E_P01_DATAID_BOTH
    accepted = 0
    for codec in net.by_name.values():
        unpack = codec.unpacker(tuple(s for s in codec.signal_names if s not in ("CRC", "Counter")))
        for raw in _corner_payloads(codec, rng):
            for fix in (False, True):
                data = bytearray(raw)
                if fix:
                    e2e_p01.e2e_p01_protect(
                        data,
                        codec.data_id,
                        length=codec.length,
                        increment_counter=False,
                        data_id_mode=both,
                    )
                ref = e2e_p01.e2e_p01_check(
                    bytearray(data), codec.data_id, length=codec.length, data_id_mode=both
                )
                status, _ = codec.verify(data)
                assert (status is E2EStatus.OK) == ref, (codec.name, data.hex(), status)
                assert (unpack(data) is not None) == ref, (codec.name, data.hex())
                accepted += ref
    assert accepted > 1000


@pytest.mark.parametrize("dbc", DBCS)
def test_the_counter_wraps_from_14_to_0_as_the_reference_counts(dbc):
    net = NetworkCodec(dbc)
    both = e2e_p01.E2E_P01_DATAID_BOTH
    for codec in net.by_name.values():
        ours = bytearray(codec.encode({}, 13))
        for expected in (14, 0, 1):
            e2e_p01.e2e_p01_protect(ours, codec.data_id, length=codec.length, data_id_mode=both)
            assert codec.verify(ours) == (E2EStatus.OK, expected), codec.name
            assert bytes(ours) == codec.encode(codec.decode(ours), expected), codec.name


@pytest.mark.parametrize("dbc", DBCS)
def test_a_frame_protected_with_another_messages_data_id_is_never_accepted(dbc):
    """Masquerading: the CRC start after the data ID differs for every message of a length
    (so, the CRC-8 step being a permutation, their CRCs differ for every payload)."""
    net = NetworkCodec(dbc)
    codecs = list(net.by_name.values())
    rng = random.Random(3)
    for a in codecs:
        for b in codecs:
            if a is b or a.length != b.length:
                continue
            assert a.id_crc != b.id_crc, (a.name, b.name)
            for _ in range(20):
                data = bytearray(b.encode({}, rng.randrange(COUNTER_MODULO)))
                data[2:] = bytes(rng.randrange(256) for _ in range(b.length - 2))
                data[0] = 0
                e2e_p01.e2e_p01_protect(data, b.data_id, length=b.length, increment_counter=False)
                assert a.verify(data)[0] is E2EStatus.BAD_CRC, (a.name, b.name)


class FailingBus(VirtualBus):
    """A virtual bus whose receives raise ``OSError`` (as an unplugged adapter's can) from
    ``fail_from`` received frames on, ``fail_count`` times, and whose sends fail with a full
    transmit queue every ``send_fail_every``-th time."""

    def __init__(
        self,
        *args,
        fail_from=50,
        fail_count=5,
        send_fail_every=7,
        send_error=lambda: can.CanOperationError("Transmit buffer full"),
        **kwargs,
    ):
        super().__init__(*args, **kwargs)
        self.received = 0
        self.fail_from, self.fail_count = fail_from, fail_count
        self.send_fail_every, self.sends, self.send_error = send_fail_every, 0, send_error

    def _recv_internal(self, timeout):
        if self.received >= self.fail_from and self.fail_count > 0:
            self.fail_count -= 1
            raise OSError(19, "No such device")
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None:
            self.received += 1
        return msg, filtered

    def send(self, msg, timeout=None):
        self.sends += 1
        if self.sends % self.send_fail_every == 0:
            raise self.send_error()
        super().send(msg, timeout)


def _sender(channel):
    accel = NetworkCodec()["ACCEL_RL"]
    bus = can.Bus(interface="virtual", channel=channel)
    counter = [0]

    def send(n):
        for _ in range(n):
            v = {"SprungAccel": 0.1 * (counter[0] % 7), "UnsprungAccel": -0.2 * (counter[0] % 5)}
            bus.send(accel.frame(bytearray(accel.encode(v, counter[0] % COUNTER_MODULO))))
            counter[0] += 1
            time.sleep(0.001)

    return bus, send


def _answers(bus, force_id, wait_s=0.3, at_least=None):
    """The force frames received within ``wait_s``; with ``at_least``, until that many came
    (``wait_s`` then a generous deadline, not a timing)."""
    n, end = 0, time.monotonic() + wait_s
    while time.monotonic() < end and (at_least is None or n < at_least):
        m = bus.recv(0.02)
        n += m is not None and m.arbitration_id == force_id
    return n


def _wait_for(condition, deadline_s=10.0):
    """Whether ``condition()`` became true within the deadline (polled every 10 ms)."""
    end = time.monotonic() + deadline_s
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.01)
    return True


def test_the_loop_rides_out_os_errors_from_receive_and_full_send_queues(caplog):
    channel = "fault-matrix-oserror"
    gw = Gateway(Config(bus=BusConfig("virtual", channel), stale_after_s=1.0))
    gw.bus = FailingBus(channel=channel)
    sender, send = _sender(channel)
    loop = threading.Thread(target=gw.run, daemon=True)
    try:
        with caplog.at_level(logging.WARNING, "gateway.daemon"):
            loop.start()
            assert gw.ready.wait(5)
            send(200)
            answered = _answers(sender, gw.corners["RL"].force.frame_id, 10.0, at_least=101)
            assert loop.is_alive()
            # the loop may still be working through the frames sent: wait, not a timing
            assert _wait_for(lambda: gw.corners["RL"].counters.accel > 150)
        c = gw.corners["RL"].counters
        assert c.recv_errors == 5 and c.send_errors > 0 and c.errors == 0
        assert answered > 100
        assert "bus error: [Errno 19] No such device" in caplog.text
        assert "send failed" in caplog.text
    finally:
        gw.stop()
        loop.join(5)
        sender.shutdown()
    assert not loop.is_alive()


def test_a_bus_shut_down_under_the_loop_is_reopened(caplog):
    channel = "fault-matrix-reopen"
    gw = Gateway(Config(bus=BusConfig("virtual", channel), stale_after_s=1.0))
    gw.open()
    sender, send = _sender(channel)
    force_id = gw.corners["RL"].force.frame_id
    loop = threading.Thread(target=gw.run, daemon=True)
    try:
        with caplog.at_level(logging.INFO, "gateway.daemon"):
            loop.start()
            assert gw.ready.wait(5)
            send(50)
            assert _answers(sender, force_id, 10.0, at_least=41) > 40
            first = gw.bus
            assert first is not None
            t_down = time.monotonic()
            first.shutdown()  # from outside: every receive fails from now on
            assert _wait_for(lambda: gw.bus is not first)
            assert time.monotonic() - t_down >= REOPEN_AFTER_S  # not before REOPEN_AFTER_S
            assert loop.is_alive()
            send(50)
            assert _answers(sender, force_id, 10.0, at_least=41) > 40
        assert "bus reopened after receive errors" in caplog.text
        assert gw.corners["RL"].counters.errors == 0
    finally:
        gw.stop()
        loop.join(5)
        sender.shutdown()
    assert not loop.is_alive()


def _duty_run(change):
    """The ISO C frames through a fresh gateway, each duty-cycle frame from A on replaced by
    ``change(t, msg, duty codec)`` (None: dropped): the status and duty cycle after each
    accelerometer frame, with its time, and the gateway."""
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    trace = []
    for t, msg, _ in frame_stream(_sim(), loop.accel, loop.duty, None):
        if t >= A and msg.arbitration_id == loop.duty.frame_id:
            msg = change(t, msg, loop.duty)
            if msg is None:
                continue
        if gw.handle(msg, t) is not None:
            trace.append((t, loop.status, loop.u))
    return trace, gw


def test_a_duty_cycle_beyond_the_dbc_range_is_refused_and_the_last_one_held(caplog):
    """Valid protection, DutyCycle raw 0xFFFF (6.55, the DBC says [0, 1]) for 0.5 s."""

    def out_of_range(t, msg, duty):
        if t >= A + 0.5:
            return msg
        data = bytearray(msg.data)
        data[2:4] = b"\xff\xff"
        data[0] = duty.crc(data)
        return can.Message(
            arbitration_id=msg.arbitration_id,
            is_extended_id=False,
            data=data,
            timestamp=msg.timestamp,
        )

    with caplog.at_level(logging.WARNING, "gateway.daemon"):
        trace, gw = _duty_run(out_of_range)
    c = gw.corners["RL"].counters
    assert c.duty_range == 50 and c.errors == 0
    held = [u for t, _, u in trace if A <= t < A + 0.5]
    assert len(set(held)) == 1 and held[0] < 1.0  # the last valid one, held
    statuses = {s.name for t, s, _ in trace if A <= t < A + 0.5}
    assert "DEGRADED" in statuses  # once none came for the timeout
    assert trace[-1][1].name == "OK"
    assert "DutyCycle = 6.5535 beyond the DBC's [0, 1]" in caplog.text


@pytest.mark.parametrize("gap_frames", range(40, 55))
def test_the_first_duty_frame_after_a_silence_is_taken_whatever_its_counter(gap_frames):
    """No duty-cycle frame for ``gap_frames`` cycles (10 ms): the counter has moved on by
    any value mod 15; the first frame after the silence ends DEGRADED at once (it came
    before the sample of its instant)."""
    end = A + gap_frames * 0.01

    def silent(t, msg, duty):
        return msg if t >= end - 1e-9 else None

    trace, gw = _duty_run(silent)
    c = gw.corners["RL"].counters
    assert c.late == c.repeated == c.unexpected == c.errors == 0
    before = [s.name for t, s, _ in trace if t < end]
    assert before[-1] == "DEGRADED"
    assert {s.name for t, s, _ in trace if t >= end} == {"OK"}  # from the frame on


def _as_recorded(gw, frames, session="run-1"):
    """``frames`` (time, message) through ``gw`` as a run records them: each received frame
    at its receive timestamp, each answer, the effective configuration attached and the run
    named in the metadata (``session``; None: as recordings were made before that)."""
    rec = Recording(
        attachments={"config.json": json.dumps(asdict(gw.config), default=str).encode()},
        metadata={"damper-gateway": {"session": session}} if session else {},
    )
    for t, msg in frames:
        out = gw.handle(msg, t)
        rx = Frame(t, "rx", msg.arbitration_id, bytes(msg.data), wall_t=msg.timestamp)
        rec.frames.append(rx)
        if out is not None:
            rec.frames.append(Frame(t, "tx", out.arbitration_id, bytes(out.data)))
    return rec


def _duty_rebooted(loop, start):
    """The frames of ``_sim()`` with the duty-cycle controller silent for 300 ms from ``A``,
    then back with u = 0.8 and its counter from ``start``: (time, message) each."""
    frames, n = [], start
    for t, msg, _ in frame_stream(_sim(), loop.accel, loop.duty, None):
        if msg.arbitration_id == loop.duty.frame_id and t >= A:
            if t < A + 0.3:
                continue
            data = loop.duty.encode({"DutyCycle": 0.8}, n)
            msg = can.Message(
                arbitration_id=msg.arbitration_id,
                data=data,
                timestamp=msg.timestamp,
                is_extended_id=False,
            )
            n = (n + 1) % COUNTER_MODULO
        frames.append((t, msg))
    return frames


@pytest.mark.parametrize("start", [0, 5, 10])
def test_a_duty_controller_rebooted_after_a_silence_replays_bit_for_bit(start):
    """Silent 300 ms, back with its counter at ``start``: live, the frame after the silence
    starts a new sequence (``duty_timeout_s``); the re-run does the same, whatever its
    status timeout."""
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    frames = _duty_rebooted(loop, start)
    rec = _as_recorded(gw, frames)
    assert loop.counters.duty == 171 and loop.counters.late == loop.counters.repeated == 0
    r = rerun(rec, ObserverFile.load(), NetworkCodec())
    assert r.compared == loop.counters.accel and r.differ == 0, r.as_dict()


def test_a_recording_made_before_runs_were_named_replays_with_the_old_duty_rule():
    """A gateway that did not yet start a new duty-cycle sequence after a silence (its
    recordings name no session): the first frame after the silence, counter 5, was late for
    it, and replay judges it so, whatever the recorded ``duty_timeout_s``."""
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    loop.duty_silence_s = 1e9  # as that gateway ran
    frames = _duty_rebooted(loop, 5)
    rec = _as_recorded(gw, frames, session=None)
    assert loop.counters.late == 1  # with the new rule: 0
    r = rerun(rec, ObserverFile.load(), NetworkCodec())
    assert r.compared == loop.counters.accel and r.differ == 0, r.as_dict()


def test_frames_received_untimed_replay_as_the_loop_judged_them(tmp_path):
    """Three accelerometer frames in a row without a receive timestamp: the loop judges them
    by their counters; the recording logs them at the wall time at receipt (here 0.7 ms of
    loop latency each), marked untimed, and the re-run judges them as the loop did."""
    config = Config(record_dir=tmp_path)
    gw = Gateway(config)
    loop = gw.corners["RL"]
    rec = McapRecorder.for_gateway(config, gw.codec, loop.observer.file)
    n = 0
    for t, msg, _ in frame_stream(_sim(), loop.accel, loop.duty, None):
        untimed = msg.arbitration_id == loop.accel.frame_id and t >= A and n < 3
        if untimed:
            n += 1
            msg.timestamp = None  # type: ignore[assignment]  # as an interface may hand it
        out = gw.handle(msg, t)
        if untimed:
            msg.timestamp = _recordable(None, lambda: t + 7e-4 * n)  # noqa: B023
        if out is not None:
            out.timestamp = t
            step = loop.step_record(msg, out, 1e-5)
            step.untimed = untimed
            rec.step(step)
        elif untimed:
            rec.untimed_frame(msg)
        else:
            rec.frame(msg, "rx")
    rec.stop()
    c = loop.counters
    assert c.untimed == 3 and c.lost == c.unexpected == 0 and c.accel == 2001
    read = read_recordings(rec.files)
    assert [f.rx_timestamp for f in read.frames if f.untimed] == [None] * 3
    r = rerun(read, loop.observer.file, gw.codec)
    assert r.compared == 2001 and r.differ == 0, r.as_dict()


class StampBus(VirtualBus):
    """A virtual bus whose received frames carry the receive timestamp ``stamp``."""

    def __init__(self, *args, stamp=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.stamp = stamp

    def _recv_internal(self, timeout):
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None:
            msg.timestamp = self.stamp
        return msg, filtered


@pytest.mark.parametrize("stamp", [None, float("nan"), -5.0, 1e300])
def test_timestamps_a_recording_cannot_hold_neither_stop_the_loop_nor_the_recording(
    tmp_path, stamp
):
    channel = f"fault-matrix-record-{stamp}"
    config = Config(bus=BusConfig("virtual", channel), record_dir=tmp_path, stale_after_s=1.0)
    gw = Gateway(config, recorder=open_recorder(config))
    gw.bus = StampBus(channel=channel, stamp=stamp)
    sender, send = _sender(channel)
    loop = threading.Thread(target=gw.run, daemon=True)
    try:
        loop.start()
        assert gw.ready.wait(5)
        send(100)
        _answers(sender, gw.corners["RL"].force.frame_id, wait_s=0.5)
        assert loop.is_alive()
    finally:
        gw.stop()
        loop.join(5)
        sender.shutdown()
    assert gw.recorder.failed is None
    rec = read_recordings(gw.recorder.files)
    accel = NetworkCodec()["ACCEL_RL"].frame_id
    assert sum(f.id == accel for f in rec.frames) == gw.corners["RL"].counters.accel == 100


@pytest.mark.parametrize("dbc", DBCS)
def test_frames_at_every_signals_range_ends_carry_the_references_crc(dbc):
    """Every signal at its minimum, at its maximum, and beyond both (clamped), for every
    counter value: the CRC our encoder writes is the one the reference computes."""
    net = NetworkCodec(dbc)
    both = e2e_p01.E2E_P01_DATAID_BOTH
    for codec in net.by_name.values():
        signals = [s for s in codec.message.signals if s.name not in ("CRC", "Counter")]
        ends = [
            {s.name: s.minimum for s in signals},
            {s.name: s.maximum for s in signals},
            {s.name: -1e9 for s in signals},
            {s.name: 1e9 for s in signals},
        ]
        for values in ends:
            for counter in range(COUNTER_MODULO):
                data = codec.encode(values, counter)
                ref = bytearray(data)
                e2e_p01.e2e_p01_protect(
                    ref,
                    codec.data_id,
                    length=codec.length,
                    increment_counter=False,
                    data_id_mode=both,
                )
                assert bytes(ref) == data, (codec.name, values, counter)
                assert codec.verify(data) == (E2EStatus.OK, counter)


def test_duplicates_at_one_timestamp_are_not_taken_for_a_clock_going_back():
    """Every accelerometer frame three times at its own timestamp: repeated, and never the
    clock's fault (the timestamps move on with each new counter)."""
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    answers = []
    for t, msg, _ in frame_stream(_sim(), loop.accel, loop.duty, None):
        copies = 3 if msg.arbitration_id == loop.accel.frame_id else 1
        for _ in range(copies):
            r = gw.handle(msg, t)
            if r is not None:
                answers.append(bytes(r.data))
    c = loop.counters
    assert c.clock_back == 0 and c.repeated == 2 * len(_sim().time_s)
    assert answers == [d for _, d in _clean()[0]]


def test_the_emulator_rides_out_failing_sends():
    """The plant emulator on a bus whose sends fail with an ``OSError`` (an interface gone):
    every 7th (retried once, all out), then all (counted): it paces on."""
    scenario = replace(load_scenario("iso-c"), duration_s=0.05)
    for every, sent in ((7, True), (1, False)):
        bus = FailingBus(
            channel="fault-matrix-emulator",
            fail_count=0,
            send_fail_every=every,
            send_error=lambda: OSError(100, "Network is down"),
        )
        try:
            emu = Emulator(scenario, Config(), bus, pacing="realtime")
            stats = emu.run()
        finally:
            bus.shutdown()
        assert stats.samples == emu.samples
        if sent:
            assert stats.send_errors == 0 and stats.frames > 2 * emu.samples
        else:
            assert stats.frames == 0 and stats.send_errors > 2 * emu.samples


_FLOAT_ACCEL = """BO_ 258 ACCEL_RL: 12 ACC_RL
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" GATEWAY
 SG_ Counter : 8|4@1+ (1,0) [0|14] "" GATEWAY
 SG_ SprungAccel : 16|32@1- (1,0) [-163.84|163.835] "m/s^2" GATEWAY
 SG_ UnsprungAccel : 48|32@1- (1,0) [-163.84|163.835] "m/s^2" GATEWAY"""


def _float_dbc(tmp_path):
    """The CAN FD bench network with ACCEL_RL's accelerations as IEEE floats (12 bytes)."""
    text = Path(DBCS[1]).read_text()
    start = text.index("BO_ 258 ACCEL_RL:")
    end = text.index("\n\n", start)
    text = text[:start] + _FLOAT_ACCEL + text[end:]
    at = text.index('BA_DEF_ BO_ "GenMsgCycleTime"')
    float_types = "".join(f"SIG_VALTYPE_ 258 {s} : 1;\n" for s in ("SprungAccel", "UnsprungAccel"))
    path = tmp_path / "float.dbc"
    path.write_text(text[:at] + float_types + text[at:])
    return path


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_float_accelerations_that_are_not_numbers_are_refused(tmp_path, bad):
    """A DBC whose accelerations are IEEE floats: NaN or ±inf on the sprung channel for 10
    frames are refused and bridged as lost samples, not stepped on (a diverged observer)."""
    dbc = _float_dbc(tmp_path)
    gw = Gateway(Config(dbc=dbc), codec=NetworkCodec(dbc))
    loop = gw.corners["RL"]
    forces = []
    for i in range(2000):
        zs, zus = 0.3 * math.sin(i / 30), -0.5 * math.cos(i / 17)
        if 1000 <= i < 1010:
            zs = bad
        data = bytearray(loop.accel.encode({}, i % COUNTER_MODULO))
        data[2:10] = struct.pack("<ff", zs, zus)
        data[0] = loop.accel.crc(data)
        msg = can.Message(
            arbitration_id=loop.accel.frame_id,
            is_extended_id=False,
            is_fd=True,
            data=data,
            timestamp=i * 1e-3,
        )
        out = gw.handle(msg, i * 1e-3)
        if out is not None:
            forces.append(loop.force.decode(out.data)["DamperForce"])
    c = loop.counters
    assert c.resets == c.errors == 0
    assert c.non_finite == 10 and c.lost == 10 and c.accel == 1990
    assert np.all(np.isfinite(forces)) and np.all(np.isfinite(loop.observer.x))


def test_a_corner_whose_sensor_never_sends_says_stale_on_the_bus(monkeypatch):
    """Corners FL and RL, frames from RL's sensor only: FL's force frames say STALE from
    ``SILENT_WARNING_S`` after the start on, every ``stale_after_s``; RL answers as ever."""
    import gateway.runtime.health as health

    monkeypatch.setattr(health, "SILENT_WARNING_S", 0.3)
    channel = "fault-matrix-silent-corner"
    gw = Gateway(Config(bus=BusConfig("virtual", channel), corners=("FL", "RL")))
    gw.open()
    sender, send = _sender(channel)
    fl, rl = gw.corners["FL"].force, gw.corners["RL"].force
    loop = threading.Thread(target=gw.run, daemon=True)
    seen: dict[int, list[tuple[float, float]]] = {fl.frame_id: [], rl.frame_id: []}
    try:
        loop.start()
        assert gw.ready.wait(5)
        send(200)
        end = time.monotonic() + 10.0  # a deadline, not a timing: until enough came
        while time.monotonic() < end and (
            len(seen[fl.frame_id]) < 5 or len(seen[rl.frame_id]) < 190
        ):
            m = sender.recv(0.02)
            if m is not None and m.arbitration_id in seen:
                seen[m.arbitration_id].append((m.timestamp, fl.decode(m.data)["Status"]))
    finally:
        gw.stop()
        loop.join(5)
        sender.shutdown()
    stale = [s for _, s in seen[fl.frame_id]]
    assert len(stale) >= 5 and set(stale) == {Status.STALE}
    sent_at = np.array([t for t, _ in seen[fl.frame_id]])  # the bus's send times
    # one every stale_after_s (50 ms), not more often (the mean spacing of the sends)
    assert (sent_at[-1] - sent_at[0]) / (len(sent_at) - 1) >= 0.045
    assert len(seen[rl.frame_id]) >= 190 and gw.corners["FL"].counters.stale_events == 1


def test_a_notifier_user_reads_the_force_frames_as_the_fd_dbc_says():
    """A python-can application on the four-corner CAN FD network (``can.Notifier`` with a
    ``can.BufferedReader``): the gateway's FORCE and HEALTH frames arrive as CAN FD with
    the bit-rate switch, standard IDs, the DBC's lengths, their E2E protection valid."""
    dbc = Path(DBCS[1])
    net = NetworkCodec(dbc)
    channel = "fault-matrix-notifier"
    gw = Gateway(
        Config(bus=BusConfig("virtual", channel, fd=True), dbc=dbc, corners=("RL",)), codec=net
    )
    gw.open()
    user = can.Bus(interface="virtual", channel=channel, fd=True)
    reader = can.BufferedReader()
    notifier = can.Notifier(user, [reader])
    accel = net["ACCEL_RL"]
    loop = threading.Thread(target=gw.run, daemon=True)
    try:
        loop.start()
        assert gw.ready.wait(5)
        for i in range(250):
            v = {"SprungAccel": 0.01 * (i % 9), "UnsprungAccel": -0.02 * (i % 7)}
            user.send(accel.frame(bytearray(accel.encode(v, i % COUNTER_MODULO))))
            time.sleep(0.001)
        # the loop and the notifier may still be at work: wait for them, not a timing
        assert _wait_for(lambda: gw.corners["RL"].counters.accel == 250)
        assert _wait_for(lambda: reader.buffer.qsize() >= 240)
    finally:
        notifier.stop()
        gw.stop()
        loop.join(5)
        user.shutdown()
    got = []
    while (m := reader.get_message(0)) is not None:
        got.append(m)
    by_id = {net["FORCE_RL"].frame_id: net["FORCE_RL"], net["HEALTH_RL"].frame_id: net["HEALTH_RL"]}
    assert {m.arbitration_id for m in got} == set(by_id)
    for m in got:
        codec = by_id[m.arbitration_id]
        assert m.is_fd and m.bitrate_switch and not m.is_extended_id and m.is_rx
        assert m.dlc == codec.length and codec.verify(m.data)[0] is E2EStatus.OK
    assert sum(m.arbitration_id == net["FORCE_RL"].frame_id for m in got) >= 240


class FullQueueBus(VirtualBus):
    """A virtual bus whose transmit queue is full for sends ``full`` (a range): each of
    those waits its timeout for room, then fails; the timeouts asked for are kept."""

    def __init__(self, *args, full=range(50, 150), **kwargs):
        super().__init__(*args, **kwargs)
        self.full, self.timeouts = full, []

    def send(self, msg, timeout=None):
        self.timeouts.append(timeout)
        if len(self.timeouts) - 1 in self.full:
            time.sleep(timeout or 0.0)
            raise can.CanOperationError("Transmit buffer full")
        super().send(msg, timeout)


def test_a_full_transmit_queue_is_not_waited_for_frame_after_frame():
    channel = "fault-matrix-full-queue"
    gw = Gateway(Config(bus=BusConfig("virtual", channel), stale_after_s=1.0))
    bus = gw.bus = FullQueueBus(channel=channel)
    sender, send = _sender(channel)
    loop = threading.Thread(target=gw.run, daemon=True)
    try:
        loop.start()
        assert gw.ready.wait(5)
        send(300)
        _answers(sender, gw.corners["RL"].force.frame_id, wait_s=0.5)
    finally:
        gw.stop()
        loop.join(5)
        sender.shutdown()
    t = bus.timeouts
    assert len(t) >= 300 and gw.corners["RL"].counters.send_errors == 100
    assert t[50] > 0 and set(t[51:151]) == {0.0}  # one wait, then none while it is full
    assert t[151] > 0  # a send went through: waiting again


def test_the_live_views_fan_out_keeps_the_untimed_mark(tmp_path):
    """With ``--record`` and ``--live`` the daemon's recorder is a fan-out: an unanswered
    frame without a receive timestamp reaches the MCAP file marked untimed."""
    from gateway.recording.live import Fanout

    config = Config(record_dir=tmp_path)
    gw = Gateway(config)
    loop = gw.corners["RL"]
    mcap = McapRecorder.for_gateway(config, gw.codec, loop.observer.file)
    fan = Fanout(mcap)
    msgs = [msg for _, msg, _ in frame_stream(_sim(), loop.accel, loop.duty, None)][:4]
    fan.frame(msgs[0], "rx")
    fan.untimed_frame(msgs[1])
    fan.stop()
    read = read_recordings(mcap.files)
    assert [f.untimed for f in read.frames] == [False, True]
