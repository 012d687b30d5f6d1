"""SensorCheck against a plain reading of its rules: the same verdicts and the same state,
bit for bit, on random and faulty frames (values at the rails, beyond the limits, stuck,
NaN and infinite; innovations far off, widened gates, resets)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.bus.codec import NetworkCodec
from gateway.runtime.plausibility import (
    BURST_FRAMES,
    BURST_LIMIT,
    CLEAR_FRAMES,
    LEARN_CLIP,
    NIS_LIMIT,
    RAIL_MARGIN,
    SPRUNG_LIMIT_MPS2,
    STUCK_FRAMES,
    UNSPRUNG_LIMIT_MPS2,
    SensorCheck,
    SensorFault,
)

ACCEL = NetworkCodec()["ACCEL_RL"]


class PlainCheck:
    """The rules of ``gateway.runtime.plausibility`` read plainly: lists per channel, a loop over
    the channels, flags built with ``|=``."""

    def __init__(self) -> None:
        self.rails = []
        for name in ("SprungAccel", "UnsprungAccel"):
            s = ACCEL.message.get_signal_by_name(name)
            margin = RAIL_MARGIN * (s.maximum - s.minimum) / 2
            self.rails.append((s.minimum + margin, s.maximum - margin))
        self.limits = (SPRUNG_LIMIT_MPS2, UNSPRUNG_LIMIT_MPS2)
        scale = min(
            ACCEL.message.get_signal_by_name(n).scale for n in ("SprungAccel", "UnsprungAccel")
        )
        self.floor = (2 * scale) ** 2
        self.reset()

    def reset(self) -> None:
        self.flags = SensorFault.NONE
        self.last: tuple[float, float] | None = None
        self.same = [0, 0]
        self.good = 0
        self.run = 0
        self.forget_innovation()

    def forget_innovation(self) -> None:
        self.var = [0.0, 0.0]
        self.seen = 0
        self.burst = 1.0
        self.nis = 1.0

    def check_values(self, zs: float, zus: float) -> SensorFault:
        flags = SensorFault.NONE
        for i, v in enumerate((zs, zus)):
            lo, hi = self.rails[i]
            if v <= lo or v >= hi:
                flags |= SensorFault.RAILED
            elif abs(v) > self.limits[i]:
                flags |= SensorFault.IMPLAUSIBLE
            if self.last is not None and v == self.last[i]:
                self.same[i] += 1
            else:
                self.same[i] = 0
            if self.same[i] >= STUCK_FRAMES - 1:
                flags |= SensorFault.STUCK
        self.last = (zs, zus)
        return flags

    def plausible(self, zs: float, zus: float) -> bool:
        for i, v in enumerate((zs, zus)):
            lo, hi = self.rails[i]
            if v <= lo or v >= hi or abs(v) > self.limits[i]:
                return False
        return True

    def check_innovation(self, nu_s: float, nu_us: float, scale=(1.0, 1.0)) -> SensorFault:
        flags = SensorFault.NONE
        if not (math.isfinite(nu_s) and math.isfinite(nu_us)):
            return SensorFault.NONE
        if self.seen >= 256:
            q = 0.0
            for i, nu in enumerate((nu_s, nu_us)):
                r = nu * nu / (max(self.var[i], self.floor) * scale[i])
                if r > NIS_LIMIT:
                    flags |= SensorFault.IMPLAUSIBLE
                q += min(r, NIS_LIMIT)
            self.burst += (0.5 * q - self.burst) / BURST_FRAMES
            if self.burst > BURST_LIMIT:
                flags |= SensorFault.IMPLAUSIBLE
        return flags

    def learn(self, nu_s: float, nu_us: float) -> None:
        if not (math.isfinite(nu_s) and math.isfinite(nu_us)):
            return
        if self.seen >= 256:
            nis = 0.5 * (
                nu_s * nu_s / max(self.var[0], self.floor)
                + nu_us * nu_us / max(self.var[1], self.floor)
            )
            self.nis += (nis - self.nis) / 256.0
        self.seen += 1
        w = 1.0 / min(self.seen, 256)
        for i, nu in enumerate((nu_s, nu_us)):
            q = nu * nu
            if self.seen > 256:
                q = min(q, LEARN_CLIP * max(self.var[i], self.floor))
            self.var[i] += (q - self.var[i]) * w

    def update(self, flags: SensorFault) -> tuple[bool, bool]:
        if flags:
            self.run = self.run + 1 if self.flags else 1
            self.flags = flags
            self.good = 0
            return True, False
        if self.flags:
            self.good += 1
            if self.flags == SensorFault.STUCK or self.run == 1 or self.good >= CLEAR_FRAMES:
                self.flags = SensorFault.NONE
                return False, True
            return True, False
        return False, False


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def same_state(fast: SensorCheck, plain: PlainCheck) -> None:
    assert fast.flags == plain.flags and type(fast.flags) is SensorFault
    assert fast.faulted == bool(plain.flags)
    assert fast.stuck_frames == max(plain.same)
    assert bits(fast.nis) == bits(plain.nis)
    assert bits(fast.noise_ratio) == bits(max(1.0, plain.burst))


LO, HI = ACCEL.message.get_signal_by_name("SprungAccel").minimum, 160.0
value = st.one_of(
    st.floats(-3.0, 3.0),
    st.sampled_from([0.0, -0.0, LO, -LO, 100.0, 100.005, -150.0, 150.01, HI, -HI]),
    st.floats(-200.0, 200.0),
    st.sampled_from([math.nan, math.inf, -math.inf]),
)
innovation = st.one_of(
    st.floats(-0.5, 0.5),
    st.floats(-50.0, 50.0),
    st.sampled_from([0.0, -0.0, 1e-160, 1e200, math.nan, math.inf, -math.inf]),
)
scale = st.one_of(
    st.just((1.0, 1.0)),
    st.tuples(st.floats(1.0, 1e3), st.floats(1.0, 1e3)),
    st.just((math.inf, 1.0)),
)
frame = st.tuples(
    st.sampled_from(["new", "new", "new", "repeat", "plausible", "forget", "reset"]),
    st.integers(1, 25),
    value,
    value,
    innovation,
    innovation,
    scale,
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    warmup=st.integers(0, 400),
    noise=st.floats(1e-3, 1.0),
    seed=st.integers(0, 2**32 - 1),
    spikes=st.lists(st.integers(0, 400), max_size=2),
    frames=st.lists(frame, max_size=60),
)
def test_the_check_decides_as_the_plain_rules(warmup, noise, seed, spikes, frames):
    fast, plain = SensorCheck(ACCEL), PlainCheck()
    rng = np.random.default_rng(seed)
    learnt = rng.normal(0.0, noise, (warmup, 2))
    learnt[[k for k in spikes if k < warmup]] = 1e200  # ν² overflows: σ̂² ∞, then NaN
    for nu in learnt.tolist():  # the learnt scale
        fast.learn(*nu)
        plain.learn(*nu)
    same_state(fast, plain)
    zs = zus = 0.0
    for op, repeats, a, b, nu_s, nu_us, widen in frames:
        if op == "forget":
            fast.forget_innovation()
            plain.forget_innovation()
        elif op == "reset":
            fast.reset()
            plain.reset()
        elif op == "plausible":
            assert fast.plausible(a, b) == plain.plausible(a, b)
        else:
            if op == "new":
                zs, zus, repeats = a, b, 1
            for _ in range(repeats):  # the loop's order of calls on one frame
                flags = fast.check_values(zs, zus)
                assert flags == plain.check_values(zs, zus)
                if not flags:
                    flags = fast.check_innovation(nu_s, nu_us, widen)
                    assert flags == plain.check_innovation(nu_s, nu_us, widen)
                    if not flags:
                        fast.learn(nu_s, nu_us)
                        plain.learn(nu_s, nu_us)
                assert fast.update(flags) == plain.update(flags)
                same_state(fast, plain)
        same_state(fast, plain)


def test_a_stuck_value_a_rail_and_an_outlier_are_flagged():
    check = SensorCheck(ACCEL)
    assert not check.check_values(0.1, 0.2)
    for _ in range(STUCK_FRAMES - 2):
        assert not check.check_values(0.1, 0.3)
    assert check.check_values(0.1, 0.4) == SensorFault.STUCK and check.stuck_frames == 19
    assert check.check_values(LO, 0.5) == SensorFault.RAILED
    assert check.check_values(0.0, 151.0) == SensorFault.IMPLAUSIBLE
    for nu in np.random.default_rng(3).normal(0.0, 0.05, (300, 2)).tolist():
        check.learn(*nu)
    assert not check.check_innovation(0.1, -0.1)
    assert check.check_innovation(1.0, 0.0) == SensorFault.IMPLAUSIBLE  # 20 σ
    assert not check.check_innovation(1.0, 0.0, (10.0, 1.0))  # a widened gate lets it in
