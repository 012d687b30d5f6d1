"""The loop's compiled path (``gateway.runtime.fastpath``) against the Python path, frame by
frame."""

import functools
from dataclasses import replace

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.bus.codec import NetworkCodec
from gateway.config import Config
from gateway.observer import KernelUnavailableError, kernel
from gateway.runtime import Gateway, fastpath
from gateway.sim import load_scenario
from gateway.sim.faults import Fault, FaultInjector, FaultPlan, frame_stream
from gateway.sim.plant import simulate

try:  # where the kernel compiles, the compiled path must build (its tests fail, not skip)
    kernel.compiled()
    COMPILED = True
except KernelUnavailableError:
    COMPILED = False

needs_numba = pytest.mark.skipif(not COMPILED, reason="the compiled kernel cannot run here")


@functools.cache
def _sim(duration_s: float):
    return simulate(replace(load_scenario("iso-c"), duration_s=duration_s))


#: the compiled path's scratch slots (its verdict, the payload it packed last)
_SCRATCH = [fastpath.WHY, fastpath.KERNEL_F, fastpath.FRAME]


def _state(gw: Gateway) -> tuple:
    """Everything a corner carries from frame to frame, as bits."""
    loop = gw.corners["RL"]
    obs = loop.observer
    return (
        obs._S.tobytes(),
        obs.samples,
        obs._sel,
        obs.asymmetry.state(),
        np.delete(loop._C, _SCRATCH).tobytes(),
        loop.duty_seq.state.tobytes(),
        loop.status,
        loop.sensor.flags,
        loop.u,
        loop.last_accel,
    )


def _lockstep(faults, seed: int, duration_s: float, *, every_frame: bool = True, **kw):
    """Run a fast and a Python gateway side by side on the same faulted frames; compare
    frames out and (``every_frame``) the state after each; returns the fast one and the
    numbers of frames each path of it took."""
    fast, slow = Gateway(Config(), **kw), Gateway(Config(), **kw)
    slow.corners["RL"].set_fast(False)
    loop = fast.corners["RL"]
    assert loop.fast_active and not slow.corners["RL"].fast_active
    taken = {"compiled": 0, "python": 0}
    python = loop._on_accel

    def counted(*a):
        taken["python"] += 1
        return python(*a)

    loop._on_accel = counted
    inj = FaultInjector(FaultPlan(tuple(faults), seed), "RL")
    answered = 0
    for t, msg, _ in frame_stream(_sim(duration_s), loop.accel, loop.duty, None, inj):
        a, b = fast.handle(msg, t), slow.handle(msg, t)
        assert (a is None) == (b is None), t
        if a is not None:
            assert a.data == b.data and type(a.data) is bytearray, t
            assert (a.arbitration_id, a.is_fd, a.bitrate_switch, a.dlc) == (
                b.arbitration_id,
                b.is_fd,
                b.bitrate_switch,
                b.dlc,
            )
            answered += 1
        if every_frame:
            assert _state(fast) == _state(slow), t
    assert _state(fast) == _state(slow)
    assert fast.counters() == slow.counters()
    taken["compiled"] = loop.counters.accel + loop.counters.rejected - taken["python"]
    return fast, taken, answered


@needs_numba
def test_plain_frames_take_the_compiled_path_with_the_python_paths_bits():
    _, taken, answered = _lockstep((), 1, 1.5)
    assert answered > 1400
    assert taken["compiled"] > 0.9 * answered  # a held value, a decision: the rest


@needs_numba
@pytest.mark.parametrize(
    "faults",
    [
        [Fault("drop", rate=0.05), Fault("reorder", rate=0.02), Fault("duplicate", rate=0.01)],
        [Fault("corrupt_crc", rate=0.03), Fault("wrong_length", rate=0.02)],
        [Fault("bad_counter", rate=0.02), Fault("restart_counter", rate=0.002)],
        [Fault("stuck", start_s=0.6, duration_s=0.05, channel="sprung")],
        [Fault("railed", start_s=0.7, duration_s=0.01), Fault("noise_burst", start_s=0.9)],
        [Fault("offset", start_s=0.5, duration_s=0.5), Fault("delay", rate=0.02)],
        [Fault("duty_stop", start_s=0.4, duration_s=0.3), Fault("bursty_drop", rate=0.05)],
    ],
    ids=["loss-reorder", "crc-length", "counter", "stuck", "railed-noise", "offset", "duty"],
)
def test_under_faults_every_frame_and_state_is_the_python_paths(faults):
    _, taken, _ = _lockstep(faults, 3, 1.2)
    assert taken["compiled"] > 0 and taken["python"] > 1  # both paths, one after the other


@pytest.mark.slow
@needs_numba
def test_a_long_faulted_run_with_the_counter_alone_agrees_too():
    faults = [
        Fault("drop", rate=0.02),
        Fault("reorder", rate=0.01),
        Fault("stuck", start_s=1.0, duration_s=0.04),
        Fault("corrupt_crc", rate=0.01),
    ]
    _lockstep(faults, 5, 3.0, every_frame=False, arrival_check=False)


@needs_numba
def test_a_diverging_state_is_reset_as_the_python_path_does():
    gws = [Gateway(Config()), Gateway(Config())]
    gws[1].corners["RL"].set_fast(False)
    accel = gws[0].corners["RL"].accel
    outs = []
    for gw in gws:
        out = []
        for i in range(40):
            if i == 20:  # the state blows up between two plain frames
                gw.corners["RL"].observer._S[:, :4] = 1e9
                gw.corners["RL"].observer._k.refresh(
                    gw.corners["RL"].observer._P, gw.corners["RL"].observer._S
                )
            msg = can.Message(
                arbitration_id=accel.frame_id,
                is_extended_id=False,
                data=accel.encode({"SprungAccel": 0.01 * i, "UnsprungAccel": -0.02 * i}, i),
                timestamp=i * 1e-3,
            )
            o = gw.handle(msg, i * 1e-3)
            out.append(None if o is None else bytes(o.data))
        outs.append(out)
    assert outs[0] == outs[1]
    assert gws[0].counters() == gws[1].counters() and gws[0].counters()["RL"]["resets"] == 1
    assert _state(gws[0]) == _state(gws[1])


def same_on_random_frames(paths, frames: int, seed: int) -> int:
    """``check_step`` and ``finish`` of each of ``paths`` on random payloads (a wrong or a
    skipped counter, a flipped bit, an early, late or lost arrival, a snapshot due) and
    states around a real corner's: the same F̂, verdict, C and S bits on every one; returns
    how many frames were stepped (not handed back)."""
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    for t, msg, _ in frame_stream(_sim(0.6), loop.accel, loop.duty, None, None)[:300]:
        gw.handle(msg, t)
    obs = loop.observer
    rng = np.random.default_rng(seed)
    C0, S0 = loop._C.copy(), obs._S.copy()
    last = int(C0[fastpath.SEQ])
    stepped = 0
    for i in range(frames):
        values = {"SprungAccel": rng.normal(0, 3), "UnsprungAccel": rng.normal(0, 20)}
        counter = (last + (1 if i % 4 else int(rng.integers(0, 15)))) % 15
        data = bytearray(loop.accel.encode(values, counter))
        if i % 7 == 0:
            data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
        payload = int.from_bytes(data, "little", signed=True)
        t = float(C0[fastpath.SEQ + 1]) + 1e-3 * float(rng.choice([0.2, 1.0, 1.0, 9.0]))
        results = []
        for path in paths:
            C, S = C0.copy(), S0.copy()
            if i % 5 == 0:
                C[fastpath.SNAPSHOT_DUE] = 0.0
            f = path.check_step(obs._P, S, C, payload, t, 0.3, obs._sel, t)
            code = path.finish(S, C, 12.5 if f != f else f, obs._sel)
            results.append((np.float64(f).tobytes(), code, C.tobytes(), S.tobytes()))
        assert all(r == results[0] for r in results[1:]), i
        stepped += f == f
    return stepped


@needs_numba
def test_the_compiled_functions_are_their_python_source():
    """The compiled check_step and finish against the same source run by the interpreter,
    on random payloads and states around a real corner's."""
    same_on_random_frames((fastpath.compiled(), fastpath.reference()), 400, seed=7)


def test_the_reference_kernel_runs_every_frame_through_python(monkeypatch):
    monkeypatch.setenv("DAMPER_GATEWAY_KERNEL", "reference")
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    assert loop.observer.kernel == "reference" and not loop.fast_active
    for t, msg, _ in frame_stream(_sim(0.05), loop.accel, loop.duty, None, None):
        gw.handle(msg, t)
    assert loop.counters.accel == len(_sim(0.05).time_s) and loop.counters.accel > 40


def test_a_dbc_the_compiled_codec_cannot_run_leaves_the_python_path():
    codec = NetworkCodec()
    force = codec["FORCE_RL"]
    accel = codec["ACCEL_RL"]
    assert fastpath.tables(accel, force, ("SprungAccel", "UnsprungAccel"), ("DamperForce",))
    assert fastpath.tables(accel, force, ("SprungAccel",), ("DamperForce",)) is None
    force._fields, keep = None, force._fields  # as cantools' kind of message
    try:
        assert fastpath.tables(accel, force, ("SprungAccel", "UnsprungAccel"), ()) is None
    finally:
        force._fields = keep


@functools.cache
def _corner_after(frames: int):
    """A corner's state arrays after ``frames`` plain frames (copied for each use)."""
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    for t, msg, _ in frame_stream(_sim(0.6), loop.accel, loop.duty, None, None)[:frames]:
        gw.handle(msg, t)
    return loop


_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@needs_numba
@settings(max_examples=300, deadline=None)
@given(
    force=st.one_of(
        _finite, st.floats(-400, 400), st.integers(-40000, 40000).map(lambda k: k * 0.005)
    ),
    deflection=st.one_of(_finite, st.floats(-0.4, 0.4)),
    velocity=st.one_of(_finite, st.floats(-4, 4)),
    counter=st.integers(0, 14),
    status=st.integers(0, 5),
)
def test_the_compiled_encoder_packs_the_generated_packers_bytes(
    force, deflection, velocity, counter, status
):
    """finish's force frame against FrameCodec.framer's, the values clamped as the loop
    clamps them (halfway raws round half to even in both)."""
    loop = _corner_after(50)
    comp = fastpath.compiled()
    C, S = loop._C.copy(), loop.observer._S.copy()
    n = loop.observer.file.nstates
    sel = loop.observer._sel
    S[sel, n], S[sel, n + 1], S[sel, n + 3] = deflection, velocity, 0.0
    C[fastpath.FORCE_COUNTER], C[fastpath.STATUS_RAW] = counter, status
    assert comp.finish(S, C, force, sel) == 0
    limit = loop.force_limit_n
    clamped = -limit if force < -limit else limit if force > limit else force
    want = loop._frame_force(counter, clamped, deflection, velocity - 0.0, status)
    assert bytes(fastpath.frame_view(C, loop.force.length)) == bytes(want.data)
    assert C[fastpath.FORCE_N] == clamped and C[fastpath.FORCE_COUNTER] == (counter + 1) % 15


def test_the_compiled_path_is_cached_on_the_kernels_source_too():
    if not COMPILED:
        pytest.skip("the compiled kernel cannot run here")
    stamp = fastpath.compiled().check_step._cache._cache_file._source_stamp
    assert fastpath._kernel_digest()[0] in stamp
