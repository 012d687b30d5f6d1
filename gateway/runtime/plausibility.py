"""Sensor plausibility of one corner's accelerometer frames: stuck, railed, implausible.

Checked on every accepted accelerometer frame, from its raw signal values and the observer's
innovation, counted in frames (never in wall time), so a replay decides the same:

``railed``       a value at or within ``RAIL_MARGIN`` of the DBC range (the sensor or its
                 converter saturated): flagged on that frame;
``implausible``  beyond the physical limits (``SPRUNG_LIMIT_MPS2``, ``UNSPRUNG_LIMIT_MPS2``),
                 or a normalized innovation far beyond its expected value: ν² / σ̂² > ``NIS_LIMIT``
                 on either channel, σ̂² an exponential mean of ν² over the plausible frames
                 (1/256, each frame's ν² clipped at ``LEARN_CLIP`` σ̂², so that a burst of
                 noise cannot teach the scale its own size), floored by the DBC quantization;
                 or sustained: the mean of ν²/σ̂² over the recent frames (1/``BURST_FRAMES``,
                 each clipped at ``NIS_LIMIT``) above ``BURST_LIMIT`` (a noise burst, an
                 interference: every frame a few σ off, none alone beyond the limit);
``stuck``        a raw value unchanged for ``STUCK_FRAMES`` frames while the counter advances
                 (sensor noise and quantization make equal consecutive readings rare:
                 P ≈ 0.03 a frame at 0.05 m/s² of noise, 0.03²⁰ for twenty).

A fault clears after ``CLEAR_FRAMES`` consecutive plausible frames (stuck: as soon as the
value moves again; a single faulted frame, an outlier: on the next plausible one).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from gateway.bus.codec import FrameCodec
from gateway.bus.slots import Slot

RAIL_MARGIN = 0.02  #: fraction of the range's half width counted as "at the rail"
SPRUNG_LIMIT_MPS2 = 100.0  #: |z̈s| beyond this is not a car body (10 g)
UNSPRUNG_LIMIT_MPS2 = 150.0  #: |z̈us| beyond this is not a wheel on a road (15 g)
#: ν²/σ̂² above this (10 σ) on one channel: off-model. Clean runs of every shipped
#: scenario stay below 27 (5.2 σ; Gaussian odds of 10 σ: 1e-23 a frame), and one frame
#: of 10 σ stepped on moves the slow velocity states for seconds: refused, and bridged
NIS_LIMIT = 100.0
LEARN_CLIP = 9.0  #: a frame teaches the innovation scale at most 3 σ̂
BURST_FRAMES = 32  #: frames of the sustained-innovation mean
BURST_LIMIT = 25.0  #: its limit: 5 σ̂ on average (1 when the data fit)
STUCK_FRAMES = 20  #: 20 ms at 1 kHz
CLEAR_FRAMES = 10


class SensorFault(enum.IntFlag):
    """Fault flags (the HEALTH frame's ``FaultFlags``)."""

    NONE = 0
    STUCK = 1
    RAILED = 2
    IMPLAUSIBLE = 4


# the verdicts the checks return, bound once (the good path builds no flag)
_NONE, _IMPLAUSIBLE = SensorFault.NONE, SensorFault.IMPLAUSIBLE
_STUCK_BIT, _RAILED_BIT, _IMPLAUSIBLE_BIT = (
    int(f) for f in (SensorFault.STUCK, SensorFault.RAILED, SensorFault.IMPLAUSIBLE)
)
_UNIT = (1.0, 1.0)
_STUCK_AT = STUCK_FRAMES - 1  # repeats that make a channel stuck
_W_STEADY = 1.0 / 256  # the learning weight 1 / min(seen, 256) once 256 frames were seen
_isfinite = math.isfinite


#: The check's state is one float64 array (``SensorCheck.state``), read and written by the
#: compiled loop too (``gateway.runtime.fastpath``): the changing values first, then the constants
#: (the rails, the limits, the innovation floor). ``LAST_*`` NaN before the first frame.
(
    LAST_S,
    LAST_US,
    SAME_S,
    SAME_US,
    STUCK,
    SEEN,
    VAR_S,
    VAR_US,
    BURST,
    NIS,
    FAULTED,
    LO_S,
    HI_S,
    LO_US,
    HI_US,
    LIMIT_S,
    LIMIT_US,
    FLOOR,
) = range(18)
SLOTS = 18


@dataclass
class SensorCheck:
    """Plausibility state of the two accelerometer channels of one corner.

    Per channel (``_s`` sprung, ``_us`` unsprung), read by every frame: the rails and the
    physical limit, the last value and how many frames it has repeated, the innovation
    scale σ̂², in one float64 array of ``SLOTS`` values (``state``: a view on a larger one
    when given, shared with the compiled loop). The checks are the module's rules, float
    operation for float operation (tests/test_plausibility.py holds them against a plain
    reading of the rules)."""

    codec: FrameCodec
    sprung: str = "SprungAccel"
    unsprung: str = "UnsprungAccel"
    state: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.state is None:
            self.state = np.zeros(SLOTS)
        if self.state.shape != (SLOTS,) or self.state.dtype != np.float64:
            raise ValueError(f"SensorCheck: state of {SLOTS} float64 values expected")
        self._a: np.ndarray = self.state
        self._m = cast("memoryview[float]", self.state.data)  # the same values, as floats
        rails = []
        for name in (self.sprung, self.unsprung):
            s = self.codec.message.get_signal_by_name(name)
            margin = RAIL_MARGIN * (s.maximum - s.minimum) / 2
            rails.append((s.minimum + margin, s.maximum - margin))
        (self._lo_s, self._hi_s), (self._lo_us, self._hi_us) = rails
        self._limit_s, self._limit_us = SPRUNG_LIMIT_MPS2, UNSPRUNG_LIMIT_MPS2
        scale = min(
            self.codec.message.get_signal_by_name(n).scale for n in (self.sprung, self.unsprung)
        )
        self._floor = (2 * scale) ** 2
        self._a[LO_S : FLOOR + 1] = (
            self._lo_s,
            self._hi_s,
            self._lo_us,
            self._hi_us,
            self._limit_s,
            self._limit_us,
            self._floor,
        )
        self.reset()

    def reset(self) -> None:
        self.flags: SensorFault = _NONE
        self.faulted = False  #: any flag raised (``flags`` is not NONE)
        # the last values; NaN before the first frame (no value equals it)
        a = self._m
        a[LAST_S] = a[LAST_US] = math.nan
        a[SAME_S] = a[SAME_US] = 0.0  # frames each channel repeated its value
        a[STUCK] = 0.0
        self._good = 0
        self._run = 0  # faulted frames in a row in this episode
        self.forget_innovation()

    def forget_innovation(self) -> None:
        """Learn the innovation scale afresh (after the observer was reset)."""
        a = self._m
        a[VAR_S] = a[VAR_US] = 0.0  # σ̂² of the innovation per channel (0: not yet known)
        a[SEEN] = 0.0
        a[BURST] = 1.0  # mean ν²/σ̂² over the recent frames (1/BURST_FRAMES)
        a[NIS] = 1.0

    faulted = Slot(FAULTED, bool, "Any flag raised (``flags`` is not NONE).")
    stuck_frames = Slot(
        STUCK, int, "How many frames the stuck channel has repeated its value.", readonly=True
    )
    nis = Slot(NIS, float, "Mean ν²/σ̂² over the channels, exponential (1/256).", readonly=True)
    _seen = Slot(SEEN, int, readonly=True)
    _var_s = Slot(VAR_S, float, readonly=True)
    _var_us = Slot(VAR_US, float, readonly=True)
    _burst = Slot(BURST, float, readonly=True)

    @property
    def noise_ratio(self) -> float:
        """How many times its expected size the recent innovation is (the mean ν²/σ̂² over
        about ``BURST_FRAMES`` frames, at least 1): the sensor noise the recent frames show
        against the steady state's, e.g. between the flagged frames of a noise burst."""
        return max(1.0, self._m[BURST])

    def check_values(self, zs: float, zus: float) -> SensorFault:
        """Flags raised by the values alone (railed, beyond physical limits, stuck)."""
        a = self._m
        same_s = int(a[SAME_S]) + 1 if zs == a[LAST_S] else 0
        same_us = int(a[SAME_US]) + 1 if zus == a[LAST_US] else 0
        stuck = same_s if same_s > same_us else same_us
        a[LAST_S], a[LAST_US] = zs, zus
        a[SAME_S], a[SAME_US], a[STUCK] = same_s, same_us, stuck
        if (
            self._lo_s < zs < self._hi_s
            and self._lo_us < zus < self._hi_us
            and abs(zs) <= self._limit_s
            and abs(zus) <= self._limit_us
            and stuck < _STUCK_AT
        ):
            return _NONE  # within the rails and the limits, moving: no flag to build
        return SensorFault(
            self._value_flags(zs, self._lo_s, self._hi_s, self._limit_s, same_s)
            | self._value_flags(zus, self._lo_us, self._hi_us, self._limit_us, same_us)
        )

    @staticmethod
    def _value_flags(v: float, lo: float, hi: float, limit: float, same: int) -> int:
        """One channel's flags: railed, else beyond its limit; stuck."""
        flags = 0
        if v <= lo or v >= hi:
            flags = _RAILED_BIT
        elif abs(v) > limit:
            flags = _IMPLAUSIBLE_BIT
        if same >= _STUCK_AT:
            flags |= _STUCK_BIT
        return flags

    def plausible(self, zs: float, zus: float) -> bool:
        """Within the rails and the physical limits (no state is changed)."""
        return not (
            zs <= self._lo_s
            or zs >= self._hi_s
            or abs(zs) > self._limit_s
            or zus <= self._lo_us
            or zus >= self._hi_us
            or abs(zus) > self._limit_us
        )

    def check_innovation(
        self, nu_s: float, nu_us: float, scale: tuple[float, float] = _UNIT
    ) -> SensorFault:
        """Flag an innovation far beyond its running scale σ̂², widened by ``scale`` (the
        observer's innovation variance over its steady state's: > 1 after a gap or refused
        frames, ``LossGain.innovation_scale``): r = ν² / (max(σ̂², floor)·scale) per channel,
        and the sustained mean of min(r, ``NIS_LIMIT``)."""
        a = self._m
        seen, var_s, var_us, burst = a[SEEN], a[VAR_S], a[VAR_US], a[BURST]
        if seen < 256 or not (_isfinite(nu_s) and _isfinite(nu_us)):
            return _NONE  # not yet learnt; or the observer's state is broken, not the data:
            #               the loop's divergence check resets it
        floor = self._floor
        r_s = nu_s * nu_s / ((floor if floor > var_s else var_s) * scale[0])  # max(σ̂², floor)
        r_us = nu_us * nu_us / ((floor if floor > var_us else var_us) * scale[1])
        # q = 0.0 + min(r_s, NIS_LIMIT) + min(r_us, NIS_LIMIT), summed in that order
        q = (
            0.0
            + (NIS_LIMIT if r_s > NIS_LIMIT else r_s)
            + (NIS_LIMIT if r_us > NIS_LIMIT else r_us)
        )
        a[BURST] = burst = burst + (0.5 * q - burst) / BURST_FRAMES
        if r_s > NIS_LIMIT or r_us > NIS_LIMIT or burst > BURST_LIMIT:
            return _IMPLAUSIBLE
        return _NONE

    def learn(self, nu_s: float, nu_us: float) -> None:
        """Update the innovation scale with a plausible frame's innovation, and the mean
        normalized innovation squared (NIS, ≈ 1 when the innovations keep their scale);
        only in the steady state (not while a gap's uncertainty widens the gate):
        σ̂² ← σ̂² + (min(ν², ``LEARN_CLIP`` σ̂²) − σ̂²) / min(seen, 256)."""
        if not (_isfinite(nu_s) and _isfinite(nu_us)):
            return
        a = self._m
        seen, var_s, var_us = int(a[SEEN]), a[VAR_S], a[VAR_US]
        floor = self._floor
        top_s = floor if floor > var_s else var_s  # max(σ̂², floor)
        top_us = floor if floor > var_us else var_us
        q_s, q_us = nu_s * nu_s, nu_us * nu_us
        if seen >= 256:
            nis = a[NIS]
            a[NIS] = nis + (0.5 * (q_s / top_s + q_us / top_us) - nis) / 256.0
            clip = LEARN_CLIP * top_s  # from 257 frames on: ν² clipped at LEARN_CLIP σ̂²
            if clip < q_s:
                q_s = clip
            clip = LEARN_CLIP * top_us
            if clip < q_us:
                q_us = clip
            w = _W_STEADY
        else:
            w = 1.0 / (seen + 1)
        a[SEEN] = seen + 1
        a[VAR_S] = var_s + (q_s - var_s) * w
        a[VAR_US] = var_us + (q_us - var_us) * w

    def update(self, flags: SensorFault) -> tuple[bool, bool]:
        """Fold this frame's flags into the state: (faulted now, cleared on this frame)."""
        if flags:
            self._run = self._run + 1 if self.faulted else 1
            self.flags = flags
            self.faulted = True
            self._good = 0
            return True, False
        if self.faulted:
            self._good += 1
            if self.flags == SensorFault.STUCK or self._run == 1 or self._good >= CLEAR_FRAMES:
                self.flags = _NONE
                self.faulted = False
                return False, True
            return True, False
        return False, False
