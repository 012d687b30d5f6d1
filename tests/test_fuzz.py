"""Property-based tests of the receive check and the frame handler, and a fuzz run of the
real loop with recording on (``bench/robustness/fuzz.py`` runs the full 1e6 + 1e5 frames)."""

import os
import sys

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.bus.codec import COUNTER_MODULO, E2EStatus, NetworkCodec, Status
from gateway.bus.sequence import SequenceMonitor
from gateway.config import Config
from gateway.runtime import Gateway

CODEC = NetworkCodec()
ACCEL = CODEC["ACCEL_RL"]
T = 1e-3


@given(st.binary(min_size=0, max_size=64), st.floats(-1e9, 1e9))
def test_any_payload_gets_a_verdict(data, t):
    status, lost, _ = SequenceMonitor(ACCEL, T).check(data, t)
    assert isinstance(status, E2EStatus) and lost >= 0
    if len(data) != ACCEL.length:
        assert status is E2EStatus.WRONG_LENGTH


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 60), min_size=1, max_size=40))
def test_drops_of_any_length_are_counted_exactly_with_regular_timing(gaps):
    """Frames at k·T with gaps of any length (aliasing the 4-bit counter): lost = dropped."""
    mon = SequenceMonitor(ACCEL, T)
    k = 0
    for _ in range(60):  # the clock is trusted once it has been regular
        assert mon.check(ACCEL.encode({}, k % COUNTER_MODULO), k * T)[0] is E2EStatus.OK
        k += 1
    for gap in gaps:
        k += gap
        status, lost, _ = mon.check(ACCEL.encode({}, k % COUNTER_MODULO), k * T + 2e-5)
        assert status.accepted and lost == gap, (gap, status, lost)
        k += 1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 15), st.floats(0, 0.05)), min_size=1, max_size=80))
def test_counter_logic_accounts_for_every_frame(frames):
    """Whatever the counters and arrival times: every frame gets one verdict, accepted
    frames never report a negative loss, rejected ones never a loss."""
    mon = SequenceMonitor(ACCEL, T)
    t = 0.0
    accepted = 0
    for counter, dt in frames:
        t += dt
        data = bytearray(ACCEL.encode({}, 0))
        data[1] = counter
        data[0] = ACCEL.crc(data)
        status, lost, c = mon.check(data, t)
        if counter == 15:
            assert status is E2EStatus.BAD_COUNTER
        if status.accepted:
            accepted += 1
            assert mon.last == c == counter and lost >= 0
        else:
            assert lost == 0
    assert accepted >= 1 or all(c == 15 for c, _ in frames)


_frame = st.tuples(
    st.sampled_from([ACCEL.frame_id, CODEC["DUTY_RL"].frame_id, 0x7FF]),
    st.integers(0, 14),
    st.floats(-200, 200),
    st.floats(-200, 200),
    st.floats(0, 0.004),
    st.booleans(),
)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(st.lists(_frame, min_size=1, max_size=200))
def test_the_handler_never_raises_and_never_sends_nonsense(frames):
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    t = 0.0
    for fid, counter, a, b, dt, corrupt in frames:
        t += dt
        codec = CODEC.by_id.get(fid)
        if codec is None:
            data = bytes(8)
        else:
            data = bytearray(
                codec.encode(
                    {"SprungAccel": a, "UnsprungAccel": b, "DutyCycle": abs(a) / 200}, counter
                )
            )
            if corrupt:
                data[-1] ^= 0x01
        out = gw.handle(
            can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False, timestamp=t), t
        )
        assert np.all(np.isfinite(loop.observer.x))
        if out is not None:
            ok, _ = loop.force.check(out.data)
            v = loop.force.decode(out.data)
            assert ok and abs(v["DamperForce"]) <= loop.force_limit_n + 0.01
            assert v["Status"] in {int(s) for s in Status}
    assert loop.counters.errors == 0


@pytest.mark.slow
def test_fuzz_the_real_loop_with_recording_on(tmp_path):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "bench", "robustness"))
    from fuzz import fuzz

    result = fuzz(random_frames=20_000, valid_frames=5_000, record_dir=tmp_path, seed=4)
    assert result["errors"] == 0 and result["finite"] and result["consistent"], result
    assert result["recorded_frames"] > 0
