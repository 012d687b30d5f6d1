"""The receive check: one verdict per frame, from its E2E protection, counter and arrival time.

:meth:`SequenceMonitor.check` returns an :class:`~gateway.bus.codec.E2EStatus` and the number of
samples missing before the frame. It is used by every handler (accelerometer and duty-cycle
frames, each with a monitor of its own) and holds only what the frames and their receive
timestamps (``msg.timestamp``) say, so a replay of the same frames decides the same.

Rules, in order (c the frame's counter, c₀ the last accepted one, d = (c − c₀) mod 15):

1. wrong DLC → ``WRONG_LENGTH``; CRC mismatch → ``BAD_CRC``; counter 15 → ``BAD_COUNTER``;
2. *long gap by arrival time* (the sender's timing is known to be regular, see below, and
   n_t = Δt / T ≥ 7.5 periods since the last accepted frame): the counter only gives the
   gap mod 15, the clock the rest, n = d + 15·round((n_t − d)/15) ≥ 1 → ``LOST`` n − 1
   (a 14-frame gap, d = 0, is 14 lost, not a repeat);
3. d = 0 → ``REPEATED`` (a duplicate, or a sender whose counter is stuck);
4. 1 ≤ d ≤ 7 (ahead) but the timing is tight (mean |Δt/T − 1| < 0.1) and the frame came
   less than half a period after the last one (¾ of one for d ≥ 2) → ``UNEXPECTED``:
   another sender on the ID (e.g. a babbling node
   whose random payload passed the CRC), never estimated on;
5. d = 1 → ``OK``;
6. 2 ≤ d ≤ 7 → ``LOST`` d − 1, unless the timing is regular and the frame came one period
   after the last one (n_t < 1.5) with d ≥ 3: a counter restart, ``RESTART``, 0 lost;
7. 8 ≤ d ≤ 14 (behind by 15 − d ≤ 7) → ``LATE``: a late, reordered or delayed duplicate
   frame, dropped (it costs at most its own sample, which its successor already bridged);
   but if it continues the previous rejected frame (c = c_rejected + 1, a period after
   it when the timing is regular), the sender has restarted its counter: ``RESTART``, one
   sample (the first of the new sequence, held back) missing. With regular timing the same
   holds before rules 3 to 6 when the rejected frame came a period after the last
   accepted one (a restart at c₀ = 0 or 1 shows as a repeat or a late frame first).

The timing is *regular* once the mean of |Δt/T − 1| over the recent in-sequence frames is
below 0.25 (an exponential mean, 1/32): frames paced at the period, not a lockstep run
or an unpaced replay, where arrival times say nothing and the counter alone decides.

A frame without a usable receive time (``None``, NaN, ±inf: :meth:`SequenceMonitor.stamp`)
is judged by its counter alone: its time is taken as the last accepted frame's and the
timing as irregular, learnt again from the frames that carry one. So is every frame after
:meth:`SequenceMonitor.distrust_timing` (the loop calls it when receive timestamps stop
moving forward: a clock stepped back, an interface that froze its timestamps).
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np

from gateway.bus.codec import COUNTER_MODULO, E2EStatus, FrameCodec
from gateway.bus.slots import Slot

LONG_GAP_PERIODS = 7.5  #: from this many periods the clock resolves counter aliasing
REGULAR_JITTER = 0.25  #: mean |Δt/T − 1| below which arrival times are trusted
TIGHT_JITTER = 0.1  #: … below which an early frame is another sender's
_HALF = COUNTER_MODULO // 2  # 7: the "ahead" window is 1 … 7, "behind" 8 … 14
_OK, _LOST = E2EStatus.OK, E2EStatus.LOST
_NEXT = (_OK, 0)  # the verdict on the next frame in sequence, built once


#: The monitor's state is one float64 array (``SequenceMonitor.state``), read and written
#: by the compiled loop too (``gateway.runtime.fastpath``): these slots, a counter that is None
#: held as −1, a period that is None as 0.
LAST, LAST_T, REJECTED, REJECTED_T, JITTER, PERIOD = range(6)
SLOTS = 6


class SequenceMonitor:
    """Receiver side of one message: E2E check, counter and arrival-time bookkeeping."""

    def __init__(
        self, codec: FrameCodec, period_s: float | None = None, state: np.ndarray | None = None
    ) -> None:
        """``period_s``: the sender's cycle (None: irregular, the counter alone decides);
        ``state``: the float64 array of ``SLOTS`` values to keep the state in (a view on a
        larger one, shared with the compiled loop), else one of its own."""
        self.codec = codec
        self.state = np.zeros(SLOTS) if state is None else state
        if self.state.shape != (SLOTS,) or self.state.dtype != np.float64:
            raise ValueError(f"SequenceMonitor: state of {SLOTS} float64 values expected")
        self._m = cast("memoryview[float]", self.state.data)  # the same values, as floats
        self.period_s = period_s
        self.reset()

    def reset(self) -> None:
        """Forget the sequence (the next valid frame is accepted as the first)."""
        s = self._m
        s[LAST] = s[REJECTED] = -1.0  # None: no frame accepted, none rejected
        s[LAST_T] = s[REJECTED_T] = 0.0
        s[JITTER] = 1.0  # mean |Δt/T − 1| of in-sequence frames

    @property
    def period_s(self) -> float | None:
        """The sender's cycle (None: irregular)."""
        p = self._m[PERIOD]
        return p if p > 0.0 else None

    @period_s.setter
    def period_s(self, value: float | None) -> None:
        if value is not None and not value > 0.0:
            raise ValueError(f"SequenceMonitor: period_s = {value!r}: expected > 0 or None")
        self._m[PERIOD] = 0.0 if value is None else float(value)

    last = Slot(LAST, int, "Counter of the last accepted frame.", optional=True, readonly=True)
    last_t = Slot(LAST_T, float, "Its receive timestamp.", readonly=True)
    rejected = Slot(
        REJECTED, int, "Counter of the frame just rejected (if any).", optional=True, readonly=True
    )
    rejected_t = Slot(REJECTED_T, float, "Its receive timestamp.", readonly=True)
    jitter = Slot(
        JITTER, float, "Mean |Δt/T − 1| of in-sequence frames (exponential, 1/32).", readonly=True
    )

    def stamp(self, timestamp: object) -> float:
        """``timestamp`` as the receive time to judge a frame by: itself if it is a finite
        number; else (``None``, NaN, ±inf) the last accepted frame's time, and the timing
        taken as irregular (:meth:`distrust_timing`): that frame's counter alone decides."""
        if isinstance(timestamp, (int, float)) and math.isfinite(timestamp):
            return float(timestamp)
        self.distrust_timing()
        return self._m[LAST_T]

    def distrust_timing(self) -> None:
        """Judge by the counters alone until the arrival times are regular again (the
        mean |Δt/T − 1| restarts at 1, as after :meth:`reset`)."""
        s = self._m
        if not s[JITTER] >= 1.0:  # NaN too
            s[JITTER] = 1.0

    @property
    def regular(self) -> bool:
        """Are arrival times trustworthy (the sender paced at its period)?"""
        return self.period_s is not None and self.jitter < REGULAR_JITTER

    def check(self, data: bytes | bytearray, timestamp: float) -> tuple[E2EStatus, int, int]:
        """The verdict on one received payload: (status, samples lost before it, counter)."""
        status, c = self.codec.verify(data)
        if status is not _OK:
            return status, 0, c
        status, lost = self.order(c, timestamp)
        return status, lost, c

    def order(self, c: int, timestamp: float) -> tuple[E2EStatus, int]:
        """Rules 2 – 7 for a frame whose E2E protection passed (rule 1; the loop's
        :meth:`~gateway.bus.codec.FrameCodec.unpacker` checks it while decoding): (status,
        samples lost before it) from its counter ``c`` and receive timestamp."""
        s = self._m
        last_f = s[LAST]
        if last_f < 0:
            self._accept(c, timestamp)
            return _NEXT
        last_t, rejected_f, jitter, period_f = s[LAST_T], s[REJECTED], s[JITTER], s[PERIOD]
        last = int(last_f)
        rejected = None if rejected_f < 0 else int(rejected_f)
        period = period_f if period_f > 0.0 else None
        d = (c - last) % COUNTER_MODULO
        n_t = (timestamp - last_t) / period if period else 0.0
        regular = period is not None and jitter < REGULAR_JITTER
        if regular and n_t >= LONG_GAP_PERIODS:
            n = d + COUNTER_MODULO * round((n_t - d) / COUNTER_MODULO)
            if n < 1:
                n += COUNTER_MODULO
            self._accept(c, timestamp)
            return (_LOST if n > 1 else _OK), n - 1
        if regular and rejected is not None and self._continues(c, timestamp):
            self._accept(c, timestamp)
            return E2EStatus.RESTART, 1
        if d == 0:
            s[REJECTED], s[REJECTED_T] = c, timestamp
            return E2EStatus.REPEATED, 0
        if d <= _HALF and jitter < TIGHT_JITTER and n_t < (0.5 if d == 1 else 0.75):
            return E2EStatus.UNEXPECTED, 0
        if d == 1:  # the next frame: _accept inlined
            s[LAST], s[LAST_T], s[REJECTED] = c, timestamp, -1.0
            if period:
                s[JITTER] = jitter + (abs(n_t - 1.0) - jitter) / 32.0
            return _NEXT
        if d <= _HALF:
            self._accept(c, timestamp)
            if regular and d >= 3 and n_t < 1.5:
                return E2EStatus.RESTART, 0
            return _LOST, d - 1
        if (
            rejected is not None
            and c == (rejected + 1) % COUNTER_MODULO
            and (
                not regular or period is None or 0.5 <= (timestamp - s[REJECTED_T]) / period <= 1.5
            )
        ):
            self._accept(c, timestamp)
            return E2EStatus.RESTART, 1
        s[REJECTED], s[REJECTED_T] = c, timestamp
        return E2EStatus.LATE, 0

    def _continues(self, c: int, timestamp: float) -> bool:
        """Does this frame continue the frame just rejected, which came a sample after the
        last accepted one (not a duplicate of it, not a reordered neighbour) and a sample
        before this one? Then the sender restarted its counter at the rejected frame."""
        period = self.period_s
        rejected = self.rejected
        return (
            period is not None
            and rejected is not None
            and c == (rejected + 1) % COUNTER_MODULO
            and 0.5 <= (self.rejected_t - self.last_t) / period <= 1.5
            and 0.5 <= (timestamp - self.rejected_t) / period <= 1.5
        )

    def _accept(self, counter: int, timestamp: float) -> None:
        s = self._m
        s[LAST], s[LAST_T], s[REJECTED] = counter, timestamp, -1.0
