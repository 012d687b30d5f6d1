"""The shared state's slots (``gateway.bus.slots.Slot``): each kind through the array, and the
corner's slots as the compiled path reads them."""

import math
import struct
from typing import cast

import numpy as np
import pytest
from conftest import short_run
from hypothesis import given
from hypothesis import strategies as st

from gateway.bus.codec import E2EStatus, NetworkCodec
from gateway.bus.sequence import LAST, SequenceMonitor
from gateway.bus.slots import Slot
from gateway.config import Config
from gateway.observer import KernelUnavailableError, kernel
from gateway.runtime import Corner, Gateway, fastpath
from gateway.runtime.plausibility import FAULTED, SensorCheck
from gateway.sim.faults import frame_stream

try:
    kernel.compiled()
    COMPILED = True
except KernelUnavailableError:
    COMPILED = False


class Owner:
    """Every kind, in slots 1 … 7 of 9 (0 and 8 must stay untouched)."""

    x = Slot(1, float, "a float")
    n = Slot(2, int)
    flag = Slot(3, bool)
    k = Slot(4, int, optional=True)
    t = Slot(5, float, optional=True)
    _limit = Slot(6, float, mirrored=True)
    count = Slot(7, int, mirrored=True)
    ro = Slot(7, int, readonly=True)

    def __init__(self) -> None:
        self.state = np.full(9, 0.25)
        self._m = cast("memoryview[float]", self.state.data)


def bits(v: float) -> bytes:
    return struct.pack("<d", v)


def untouched(o: Owner) -> bool:
    return bool(o.state[0] == 0.25 and o.state[8] == 0.25)


@given(st.floats(width=64))
def test_a_float_slot_holds_the_value_bit_for_bit(v):
    o = Owner()
    o.x = v
    assert bits(o.state[1]) == bits(v) and bits(o.x) == bits(v) and untouched(o)


@given(st.integers(-(2**53), 2**53))
def test_an_int_slot_reads_back_the_integer(v):
    o = Owner()
    o.n = v
    assert o.state[2] == v and type(o.n) is int and o.n == v and untouched(o)


@given(st.booleans())
def test_a_bool_slot_holds_one_or_zero(v):
    o = Owner()
    o.flag = v
    assert o.state[3] == (1.0 if v else 0.0) and o.flag is v and untouched(o)


@given(st.one_of(st.none(), st.integers(0, 2**53)))
def test_an_optional_int_slot_holds_none_as_minus_one(v):
    o = Owner()
    o.k = v
    assert o.state[4] == (-1.0 if v is None else v) and o.k == v and untouched(o)
    o.state[4] = -3.0  # any negative value, as the compiled path leaves it, reads as None
    assert o.k is None


@given(st.one_of(st.none(), st.floats(allow_nan=False, width=64)))
def test_an_optional_float_slot_holds_none_as_nan(v):
    o = Owner()
    o.t = v
    assert math.isnan(o.state[5]) if v is None else bits(o.state[5]) == bits(v)
    assert o.t == v and untouched(o)


@given(st.floats(allow_nan=False, width=64), st.integers(0, 2**53))
def test_a_mirrored_slot_keeps_its_plain_copy_and_the_slot_in_step(limit, count):
    o = Owner()
    o._limit, o.count = limit, count
    assert vars(o)["_limit_v"] is limit and vars(o)["_count_v"] is count  # as set
    assert o._limit is limit and o.count is count
    assert bits(o.state[6]) == bits(limit) and o.state[7] == count and untouched(o)


def test_a_read_only_slot_refuses_a_value_and_reads_what_the_owner_wrote():
    o = Owner()
    with pytest.raises(AttributeError, match="'ro'"):
        o.ro = 3  # type: ignore[assignment]
    o._m[7] = 12.0
    assert o.ro == 12


def test_a_slot_keeps_its_docstring_and_declaration():
    assert Owner.x.__doc__ == "a float" and (Owner.x.index, Owner.x.kind) == (1, float)
    assert Corner.force_n.__doc__ and "force sent" in Corner.force_n.__doc__
    assert SequenceMonitor.last.__doc__ == "Counter of the last accepted frame."
    assert repr(SequenceMonitor.last) == "Slot(0, int, optional=True, readonly=True): last"
    assert repr(Corner.init_samples).endswith("int, mirrored=True): init_samples")


@pytest.mark.parametrize(
    ("kind", "kw", "what"),
    [
        (str, {}, "kind str"),
        (bool, {"optional": True}, "optional bool"),
        (bool, {"mirrored": True}, "mirrored"),
        (int, {"mirrored": True, "readonly": True}, "mirrored"),
    ],
)
def test_a_slot_of_no_kind_is_refused_where_declared(kind, kw, what):
    with pytest.raises(TypeError, match=what):
        Slot(3, kind, **kw)


def test_the_monitor_and_the_check_read_their_views_of_the_corners_array():
    loop = Gateway(Config()).corners["RL"]
    C = loop._C
    assert loop.accel_seq.last is None and C[fastpath.SEQ + LAST] == -1.0
    C[fastpath.SEQ + LAST] = 7.0
    assert loop.accel_seq.last == 7
    loop.sensor.faulted = True
    assert C[fastpath.SENSOR + FAULTED] == 1.0 and loop.sensor.faulted is True
    own = SensorCheck(NetworkCodec()["ACCEL_RL"])  # an array of its own
    assert own.state is not None and own.state[FAULTED] == 0.0 and own.faulted is False


def test_the_corners_slots_are_the_arrays():
    loop = Gateway(Config()).corners["RL"]
    C = loop._C
    loop.since_reset, loop.last_duty, loop.force_counter = None, None, 4
    assert C[fastpath.SINCE_RESET] == -1.0 and math.isnan(C[fastpath.LAST_DUTY])
    loop.since_reset, loop.last_duty = 3, 0.5
    assert (C[fastpath.SINCE_RESET], C[fastpath.LAST_DUTY], C[fastpath.FORCE_COUNTER]) == (
        3.0,
        0.5,
        4.0,
    )
    loop.init_samples, loop.force_limit_n = 17, 250.0
    assert (C[fastpath.INIT_SAMPLES], loop._init_samples_v) == (17.0, 17)
    assert (C[fastpath.FORCE_LIMIT_N], loop._force_limit_n_v) == (250.0, 250.0)


@pytest.mark.skipif(not COMPILED, reason="the compiled kernel cannot run here")
def test_a_limit_and_a_counter_set_through_the_slots_are_the_compiled_paths():
    """force_limit_n and force_counter set on both corners: the compiled path clamps at the
    new limit and counts on from the counter set, as the Python path does."""
    gws = [Gateway(Config()), Gateway(Config())]
    gws[1].corners["RL"].set_fast(False)
    loops = [gw.corners["RL"] for gw in gws]
    assert loops[0].fast_active
    stream = frame_stream(_sim(), loops[0].accel, loops[0].duty, None, None)
    for t, msg, _ in stream[:400]:
        for gw in gws:
            gw.handle(msg, t)
    for loop in loops:
        loop.force_limit_n, loop.force_counter = 0.5, 9
    outs: list[list[bytes]] = [[], []]
    for t, msg, _ in stream[400:600]:
        for gw, out in zip(gws, outs, strict=True):
            if (m := gw.handle(msg, t)) is not None:
                out.append(bytes(m.data))
    assert outs[0] == outs[1] and len(outs[0]) > 150
    force = loops[0].force
    assert [force.verify(d) for d in outs[0][:7]] == [(E2EStatus.OK, c % 15) for c in range(9, 16)]
    forces = [abs(force.decode(d)["DamperForce"]) for d in outs[0]]
    assert max(forces) <= 0.5 + 0.005  # within half a quantum (0.01 N) of the new limit
    assert sum(f > 0.49 for f in forces) > 10  # and at it (the road moves the damper more)


def _sim():
    return short_run("iso", 1.0)
