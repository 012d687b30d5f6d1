"""The gateway loop: bus → codec → observers → codec → bus.

One observer per enabled corner. The accelerometer frame is the sample clock: each valid
one is one observer step, and the force frame goes out right after it. The latest duty
cycle is held between duty-cycle frames. Every frame's CRC and rolling counter are
checked; a bad CRC or a repeated counter is rejected and counted, never estimated on; a
counter jump (lost frames) is bridged by propagating the observer over the missing
samples. Status of each corner, in this order of precedence:

``STALE``     no valid accelerometer frame for ``stale_after_s`` (none at all for
              ``SILENT_WARNING_S`` since the loop started): a force frame with this
              status and the last estimate is sent every ``stale_after_s`` meanwhile;
``DEGRADED``  no valid duty-cycle frame for ``duty_timeout_s`` (or none yet): the last
              received duty cycle is held, 0 (the damper's passive state) if none ever
              came; the observer stays certified for any u in [0, 1];
``INIT``      fewer than ``init_s`` of samples since start: the estimate is converging;
``OK``.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import cast

import can

from gateway.bus.codec import COUNTER_MODULO, E2EStatus, FrameCodec, NetworkCodec, Status
from gateway.bus.sequence import SLOTS as SEQUENCE_SLOTS
from gateway.bus.sequence import SequenceMonitor
from gateway.bus.slots import Slot
from gateway.config import Config
from gateway.errors import ConfigError
from gateway.observer import Observer, ObserverFile, ObserverState
from gateway.observer.bridging import LossGain, loss_gain
from gateway.runtime import fastpath as _fastpath
from gateway.runtime.notify import Notifier
from gateway.runtime.plausibility import SLOTS as SENSOR_SLOTS
from gateway.runtime.plausibility import STUCK_FRAMES, SensorCheck, SensorFault
from gateway.runtime.recorder import NullRecorder, Recorder, Step

log = logging.getLogger("gateway.daemon")  # the name it has always logged under


@dataclass
class Counters:
    """What the loop has seen and done, per corner (rejections of both frame kinds)."""

    accel: int = 0
    duty: int = 0
    sent: int = 0
    wrong_length: int = 0
    bad_crc: int = 0
    bad_counter: int = 0
    repeated: int = 0
    late: int = 0
    unexpected: int = 0
    lost: int = 0
    duty_lost: int = 0
    duty_range: int = 0  #: duty-cycle frames with a value beyond the DBC's range, refused
    non_finite: int = 0  #: accelerometer frames with a NaN or infinite value, refused
    restarts: int = 0
    bridged: int = 0
    interpolated: int = 0
    gain_switched: int = 0
    repaired: int = 0
    stale_events: int = 0
    sensor_faults: int = 0
    sensor_fault_frames: int = 0
    resets: int = 0
    errors: int = 0
    send_errors: int = 0
    recv_errors: int = 0
    untimed: int = 0  #: frames without a usable receive timestamp (None, NaN, ±inf)
    clock_back: int = 0  #: receive timestamps went back: judged by the counters for a while

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def rejected(self) -> int:
        return (
            self.wrong_length
            + self.bad_crc
            + self.bad_counter
            + self.repeated
            + self.late
            + self.unexpected
            + self.duty_range
            + self.non_finite
        )


_REJECT_COUNTER = {
    E2EStatus.WRONG_LENGTH: "wrong_length",
    E2EStatus.BAD_CRC: "bad_crc",
    E2EStatus.BAD_COUNTER: "bad_counter",
    E2EStatus.REPEATED: "repeated",
    E2EStatus.LATE: "late",
    E2EStatus.UNEXPECTED: "unexpected",
}

ACCEL_SIGNALS = ("SprungAccel", "UnsprungAccel")
DUTY_SIGNALS = ("DutyCycle",)
FORCE_SIGNALS = ("DamperForce", "Status", "Deflection", "DeflectionVelocity")
_FORCE_PACKED = ("DamperForce", "Deflection", "DeflectionVelocity", "Status")  # pack's order
HEALTH_SIGNALS = (
    "FaultFlags",
    "NormalizedInnovation",
    "SprungOffset",
    "UnsprungOffset",
    "AdaptedMs",
    "AdaptedC0",
    "Adaptation",
)


def _worth_logging(count: int) -> bool:
    """Whether the ``count``-th occurrence of a fault is logged: the 1st, 10th, 100th,
    1000th and every 10000th (a fault on every frame must not flood the journal)."""
    return count in (1, 10, 100, 1000) or count % 10000 == 0


#: without a gain switched on loss (an observer file without the design's noise model),
#: gaps up to this many samples are bridged with the measurements interpolated between the
#: last received frame and the current one (corrected steps); longer ones by prediction
INTERPOLATE_MAX = 3
#: the HEALTH frame: message name, period; Observer.health().adaptation → signal value
HEALTH_MESSAGE = "HEALTH_{corner}"
HEALTH_PERIOD_S = 0.1
ADAPTATION = {"off": 0, "adapting": 1, "converged": 2, "frozen": 3}
#: warn when no valid accelerometer frame came for this long
SILENT_WARNING_S = 3.0
#: each corner's STALE timer is looked at this often while frames keep the loop busy
TICK_S = 0.001
#: the recorder hands its records to the writer this often (one write for all of them):
#: a daemon killed loses at most this much of the recording, the writer keeps the rest
RECORD_FLUSH_S = 0.01
#: this many accelerometer frames in a row rejected with a receive timestamp not after the
#: last accepted frame's (a clock stepped back, frozen timestamps): the arrival times are
#: not trusted until they are regular again (``SequenceMonitor.distrust_timing``)
CLOCK_BACK_FRAMES = 3
#: a recording's log times are unsigned 64-bit nanoseconds: receive timestamps from here
#: on (and negative ones, None, NaN) are recorded at the wall time of their receipt
LOG_TIME_END_S = 2.0**64 / 1e9
#: a send waits this long for room in the transmit queue
SEND_TIMEOUT_S = 0.001
#: receives failing this long: the bus is closed and opened again, as often as this
REOPEN_AFTER_S = 1.0
#: an observer state beyond this (m, m/s, N) is diverged: reset
STATE_BOUND = 1e4
#: the plausible damper force: |F| ≤ fc + c0·V + k0·X with these V (m/s) and X (m)
PLAUSIBLE_VELOCITY_MPS = 1.5
PLAUSIBLE_DEFLECTION_M = 0.05

# the hot path compares enum members by identity, bound once
_E2E_OK, _E2E_LOST, _E2E_RESTART = E2EStatus.OK, E2EStatus.LOST, E2EStatus.RESTART
_E2E_LATE, _E2E_REPEATED = E2EStatus.LATE, E2EStatus.REPEATED
_INIT, _OK, _STALE, _DEGRADED = Status.INIT, Status.OK, Status.STALE, Status.DEGRADED
_SENSOR_FAULT, _RESET = Status.SENSOR_FAULT, Status.RESET
_STUCK = SensorFault.STUCK
_isfinite = math.isfinite
_from_bytes = int.from_bytes
_Message = can.Message
_WHY, _KERNEL_F = _fastpath.WHY, _fastpath.KERNEL_F
# the state array's slots the Python path reads (gateway.runtime.fastpath)
_FORCE_COUNTER = _fastpath.FORCE_COUNTER
_FORCE_N = _fastpath.FORCE_N
_HAS_Y = _fastpath.HAS_Y
_LAST_DUTY = _fastpath.LAST_DUTY
_SAMPLES = _fastpath.SAMPLES
_SINCE_RESET = _fastpath.SINCE_RESET
_SNAPSHOT_DUE = _fastpath.SNAPSHOT_DUE
_STATUS_RAW = _fastpath.STATUS_RAW
_Y_S = _fastpath.Y_S
_Y_US = _fastpath.Y_US
_WHY_SNAPSHOT, _WHY_STEPPED = _fastpath.WHY_SNAPSHOT, _fastpath.WHY_STEPPED


@dataclass
class Corner:
    """The observer of one corner and the state that goes with it."""

    corner: str
    observer: Observer
    accel: FrameCodec
    duty: FrameCodec
    force: FrameCodec
    config: Config
    counters: Counters = field(default_factory=Counters)
    #: judge gaps by arrival time too (``gateway.bus.sequence``); off where the arrival times
    #: follow the loop rather than the sender (lockstep), the counter alone decides
    arrival_check: bool = True
    #: run the plain accelerometer frames through the compiled path (``gateway.runtime.fastpath``)
    #: where the observer runs the compiled kernel; False: every frame through Python
    #: (the same results, bit for bit)
    fast: bool = True

    def __post_init__(self) -> None:
        # the hot path's codecs: E2E check and decode, encode and frame, each generated once
        self._unpack_accel = self.accel.unpacker(ACCEL_SIGNALS)
        self._unpack_duty = self.duty.unpacker(DUTY_SIGNALS)
        self._frame_force = self.force.framer(_FORCE_PACKED)
        # one state array for both paths: the sequence's, the sensor check's, the corner's
        tabs = _fastpath.tables(self.accel, self.force, ACCEL_SIGNALS, _FORCE_PACKED)
        self._tables = tabs
        C = self._C = _fastpath.new_state(self.accel, self.force, tabs, self.observer.file.nstates)
        self._m = cast("memoryview[float]", C.data)  # the same values, as floats
        C[_fastpath.STATE_BOUND] = STATE_BOUND
        self.u = 0.0
        duty = self.duty.message.get_signal_by_name(DUTY_SIGNALS[0])
        # the duty cycle's range: the DBC's, within the observer's certified [0, 1]
        self._duty_lo = 0.0 if duty.minimum is None else max(0.0, float(duty.minimum))
        self._duty_hi = 1.0 if duty.maximum is None else min(1.0, float(duty.maximum))
        self.last_duty = None
        self.last_accel: float | None = None
        self.last_stale_sent = 0.0
        self.samples = 0
        self.force_n = 0.0
        self.force_counter = 0
        rate = self.observer.file.sample_rate_hz
        seq = slice(_fastpath.SEQ, _fastpath.SEQ + SEQUENCE_SLOTS)
        self.accel_seq = SequenceMonitor(
            self.accel, 1.0 / rate if self.arrival_check else None, state=C[seq]
        )
        self.duty_seq = SequenceMonitor(self.duty)  # cyclic and on change: no clock
        sensor = slice(_fastpath.SENSOR, _fastpath.SENSOR + SENSOR_SLOTS)
        self.sensor = SensorCheck(self.accel, state=C[sensor])
        self.init_samples = round(self.config.init_s * rate)
        self.max_bridge = max(1, round(self.config.stale_after_s * rate))
        p = self.observer.file.parameters
        self.force_limit_n = p.fc + p.c0 * PLAUSIBLE_VELOCITY_MPS + p.k0 * PLAUSIBLE_DEFLECTION_M
        self.status = Status.INIT
        self._status_raw = int(Status.INIT)  # the Status signal's value, kept with status
        self._stale_after_s = self.config.stale_after_s
        self._duty_timeout_s = self.config.duty_timeout_s
        #: a duty-cycle frame after a longer silence (s, by receive timestamps) starts a new
        #: sequence; ``duty_timeout_s`` unless set apart (replay: the status timeout follows
        #: the wall clock, the silence the recorded timestamps)
        self.duty_silence_s = self.config.duty_timeout_s
        self.y_last = None  # the last measurement stepped on
        self.since_reset = None  # samples since a reset (None: none)
        self._snapshot: ObserverState | None = None  # the state before a stuck run
        self._snapshot_due = False  # the observer's state is the snapshot, not yet copied
        self.silent_warned = False
        #: loop time a corner without any sample counts as silent from (None: never)
        self.silent_from: float | None = None
        self.loss_gain = loss_gain(self.observer)  # None: interpolation and prediction
        self.health_codec: FrameCodec | None = None  # HEALTH_<corner>, if the DBC has it
        self.health_counter = 0
        self._repair: tuple | None = None  # the state before a one-sample bridge
        self._rejected: tuple[float, float] | None = None  # the values of a late frame
        self._behind = 0  # frames rejected in a row with a timestamp not after the last's
        self._plain = True  # nothing held in Python the compiled path does not see
        self._accel_length = self.accel.length
        self._force_id, self._force_fd = self.force.frame_id, self.force.fd
        self._force_brs = self.force.bitrate_switch
        self._frame_view = _fastpath.frame_view(C, self.force.length)
        self.set_fast(self.fast)

    def set_fast(self, fast: bool) -> None:
        """Run the plain frames through the compiled path (if it can run here: the
        observer on the compiled kernel, codecs it can run), or every frame through Python."""
        self.fast = fast
        path = None
        if fast and self._tables is not None:
            path = _fastpath.select(getattr(self.observer, "kernel", ""))
        self._check_step: Callable[..., float] | None = None if path is None else path.check_step
        self._plain = self._is_plain()
        # called only after check_step (the interpreted one when there is none, unused)
        self._finish: Callable[..., int] = _fastpath.finish if path is None else path.finish

    @property
    def fast_active(self) -> bool:
        """The compiled path is in use (``fast`` and it can run here)."""
        return self._check_step is not None

    # -- the state the compiled path shares (slots of the state array) --------------------

    samples = Slot(_SAMPLES, int)
    force_n = Slot(
        _FORCE_N, float, "The force sent with the last sample (clamped to the plausible range)."
    )
    force_counter = Slot(_FORCE_COUNTER, int, "The next force frame's E2E counter.")
    _status_raw = Slot(_STATUS_RAW, int)
    last_duty = Slot(
        _LAST_DUTY,
        float,
        "The loop's time of the last valid duty-cycle frame (None: none yet).",
        optional=True,
    )
    since_reset = Slot(_SINCE_RESET, int, "Samples since a reset (None: none).", optional=True)
    _snapshot_due = Slot(_SNAPSHOT_DUE, bool)
    # constants of the compiled path; the Python path reads their plain copies, _<name>_v
    init_samples = Slot(
        _fastpath.INIT_SAMPLES,
        int,
        "Samples of status INIT after start (and RESET after a reset).",
        mirrored=True,
    )
    _duty_timeout_s = Slot(_fastpath.DUTY_TIMEOUT_S, float, mirrored=True)
    force_limit_n = Slot(
        _fastpath.FORCE_LIMIT_N,
        float,
        "The plausible damper force: fc + c0·V + k0·X (``PLAUSIBLE_*``).",
        mirrored=True,
    )
    _init_samples_v: int = field(init=False, repr=False, compare=False)
    _duty_timeout_s_v: float = field(init=False, repr=False, compare=False)
    _force_limit_n_v: float = field(init=False, repr=False, compare=False)

    @property
    def y_last(self) -> tuple[float, float] | None:
        """The last measurement stepped on."""
        C = self._m
        if C[_HAS_Y] == 0.0:
            return None
        return (C[_Y_S], C[_Y_US])

    @y_last.setter
    def y_last(self, value: tuple[float, float] | None) -> None:
        C = self._m
        if value is None:
            C[_HAS_Y] = 0.0
        else:
            C[_Y_S], C[_Y_US] = value
            C[_HAS_Y] = 1.0

    def _set_status(self, status: Status) -> None:
        if status is not self.status:
            log.info("corner %s: %s -> %s", self.corner, self.status.name, status.name)
            if status is _STALE:
                self.counters.stale_events += 1
            self.status = status
            self._status_raw = int(status)

    def _reject(self, status: E2EStatus) -> None:
        name = _REJECT_COUNTER[status]
        setattr(self.counters, name, getattr(self.counters, name) + 1)

    def _untimed(self, seq: SequenceMonitor, timestamp: object) -> float:
        """A receive timestamp that is not a float: an int as it is; None, NaN, ±inf:
        the frame judged by its counter alone (``SequenceMonitor.stamp``), counted."""
        t = seq.stamp(timestamp)
        if not (isinstance(timestamp, (int, float)) and math.isfinite(timestamp)):
            self.counters.untimed += 1
            if _worth_logging(self.counters.untimed):
                log.warning(
                    "corner %s: frame 0x%X without a usable receive timestamp (%r, %d so "
                    "far): judged by its counter alone",
                    self.corner,
                    seq.codec.frame_id,
                    timestamp,
                    self.counters.untimed,
                )
        return t

    def on_duty(self, data: bytes | bytearray, now: float, timestamp: float = 0.0) -> None:
        if timestamp.__class__ is not float or timestamp - timestamp != 0.0:
            timestamp = self._untimed(self.duty_seq, timestamp)
        r = self._unpack_duty(data)
        if r is None:
            self._reject(self.duty.verify(data)[0])
            return
        seq = self.duty_seq
        if seq.last is not None and timestamp - seq.last_t > self.duty_silence_s:
            seq.reset()  # after a silence the counter relates to nothing: a new sequence
        status, lost = seq.order(r[0], timestamp)
        if status is not _E2E_OK:
            if status is _E2E_LOST:
                self.counters.duty_lost += lost
            elif status is _E2E_RESTART:
                self.counters.restarts += 1
                self.counters.duty_lost += lost
            else:
                self._reject(status)
                return
        u = r[1]
        if not self._duty_lo <= u <= self._duty_hi:  # beyond the DBC's range: not a duty cycle
            self._duty_out_of_range(u)
            return
        self.u = min(max(u, 0.0), 1.0)
        self.last_duty = now
        self.counters.duty += 1

    def _duty_out_of_range(self, u: float) -> None:
        """A duty-cycle frame whose value is beyond the DBC's range (its protection valid):
        refused, the last duty cycle held (``DEGRADED`` once none came for the timeout)."""
        c = self.counters
        c.duty_range += 1
        if _worth_logging(c.duty_range):
            log.warning(
                "corner %s: %s (0x%X) DutyCycle = %g beyond the DBC's [%g, %g] (%d so far): "
                "refused, the last duty cycle held",
                self.corner,
                self.duty.name,
                self.duty.frame_id,
                u,
                self._duty_lo,
                self._duty_hi,
                c.duty_range,
            )

    def on_accel(
        self, data: bytes | bytearray, now: float, timestamp: float = 0.0
    ) -> can.Message | None:
        """One sample: returns the force frame, or None if the frame was rejected.

        A plain frame (``gateway.runtime.fastpath``) goes through the compiled check and step, the
        observer's hooks, the compiled encode; any other through :meth:`_on_accel`."""
        if timestamp.__class__ is not float or timestamp - timestamp != 0.0:
            timestamp = self._untimed(self.accel_seq, timestamp)
        check_step = self._check_step
        if check_step is None:  # no compiled path here
            return self._on_accel_python(data, now, timestamp)
        if not self._plain or len(data) != self._accel_length:
            return self._on_accel(data, now, timestamp)
        obs = self.observer
        C = self._C
        u = self.u
        payload = _from_bytes(data, "little", signed=True)
        force = check_step(obs._P, obs._S, C, payload, timestamp, u, obs._sel, now)
        if force != force:  # handed back (NaN)
            why = C[_WHY]
            if why == _WHY_SNAPSHOT:  # copy the snapshot due, then the same frame again
                self._keep_snapshot()
                force = check_step(obs._P, obs._S, C, payload, timestamp, u, obs._sel, now)
                if force == force:
                    return self._stepped(force, now)
                why = C[_WHY]
            if why == _WHY_STEPPED:  # stepped, F̂ not finite: on in Python from there
                return self._conclude(obs.after_step(C.item(_KERNEL_F), u), False, now)
            return self._on_accel(data, now, timestamp)  # not plain: nothing changed yet
        force = obs.after_step(force, u)
        if self._finish(obs._S, C, force, obs._sel):  # diverged: reset, in Python
            return self._conclude(force, False, now)
        self.last_accel = now
        self.counters.accel += 1
        return _Message(
            0.0,
            self._force_id,
            False,
            False,
            False,
            None,
            None,
            bytearray(self._frame_view),
            self._force_fd,
            True,
            self._force_brs,
        )

    def _stepped(self, force: float, now: float) -> can.Message | None:
        """The compiled path's end after its step, for a frame called again (a snapshot)."""
        obs = self.observer
        force = obs.after_step(force, self.u)
        if self._finish(obs._S, self._C, force, obs._sel):
            return self._conclude(force, False, now)
        self.last_accel = now
        self.counters.accel += 1
        return self.force.frame(bytearray(self._frame_view))

    def _on_accel(
        self, data: bytes | bytearray, now: float, timestamp: float = 0.0
    ) -> can.Message | None:
        """One sample through Python (every frame the compiled path does not take)."""
        if self._check_step is None:
            return self._on_accel_python(data, now, timestamp)
        try:
            return self._on_accel_python(data, now, timestamp)
        finally:
            self._plain = self._is_plain()

    def _is_plain(self) -> bool:
        """Nothing held in Python that the compiled path does not see: no repair or late
        frame held, no bridging after a gap."""
        gain = self.loss_gain
        return (
            self._repair is None
            and self._rejected is None
            and self._behind == 0
            and (gain is None or not gain.active)
        )

    def _on_accel_python(
        self, data: bytes | bytearray, now: float, timestamp: float
    ) -> can.Message | None:
        r = self._unpack_accel(data)
        if r is None:  # wrong length, CRC or counter 15
            self._reject(self.accel.verify(data)[0])
            self._repair = self._rejected = None
            return None
        counter, zs, zus = r
        if not (_isfinite(zs) and _isfinite(zus)):  # a float signal's NaN or ±inf
            self._non_finite(zs, zus)
            self._repair = self._rejected = None
            return None
        status, lost = self.accel_seq.order(counter, timestamp)
        if status is not _E2E_OK and not status.accepted:
            status, lost = self._clock_back(status, lost, counter, timestamp)
        else:
            self._behind = 0
        if status is not _E2E_OK:
            self._keep_snapshot()  # a late frame's repair, a gap's bridge: the state moves
            if status is not _E2E_LOST and status is not _E2E_RESTART:
                self._reject(status)
                if status is _E2E_LATE or status is _E2E_REPEATED:
                    self._late(counter, zs, zus)
                else:
                    self._repair = self._rejected = None
                return None
            rejected = self._rejected
            self._rejected = self._repair = None
            self._gap(status, lost, counter, zs, zus, rejected)
        elif self._rejected is not None or self._repair is not None:
            self._rejected = self._repair = None
        obs = self.observer
        sensor = self.sensor
        flags = sensor.check_values(zs, zus)
        moved = sensor.stuck_frames == 0  # both values changed: a stuck run would start here
        if flags or not moved:
            self._keep_snapshot()  # the state moves on without becoming the snapshot
        if flags:
            if (
                flags & _STUCK
                and sensor.stuck_frames == STUCK_FRAMES - 1
                and self._snapshot is not None
                and not sensor.faulted
            ):
                self._undo_stuck()
        else:
            nu_s, nu_us = obs.innovation_for(zs, zus)
            gain = self.loss_gain
            if gain is not None and gain.active:  # after a gap: the gate widened, gain K
                flags = sensor.check_innovation(nu_s, nu_us, gain.innovation_scale())
                if not flags:
                    force = self._switched_step(gain, zs, zus, self.u)
            else:
                flags = sensor.check_innovation(nu_s, nu_us)
                if not flags:  # off-model frames are never stepped on
                    force = obs.step(zs, zus, self.u)
                    sensor.learn(nu_s, nu_us)
            if not flags:
                m = self._m  # y_last = (zs, zus), through the shared state's slots
                m[_Y_S], m[_Y_US], m[_HAS_Y] = zs, zus, 1.0
                if moved:  # the snapshot is this state, copied when it next moves
                    m[_SNAPSHOT_DUE] = 1.0
        was_faulted = sensor.faulted
        # update changes nothing on a plausible frame of a sensor that is not faulted
        faulted = sensor.update(flags)[0] if flags or was_faulted else False
        if faulted:  # the model alone steps on (after this frame's step, if one was taken)
            self._keep_snapshot()
            force = self._faulted(was_faulted)
        return self._conclude(force, faulted, now)

    def _non_finite(self, zs: float, zus: float) -> None:
        """A frame whose protection is valid but whose values are not numbers (a DBC with
        float signals): refused before its counter is taken, so it is a lost sample."""
        c = self.counters
        c.non_finite += 1
        if _worth_logging(c.non_finite):
            log.warning(
                "corner %s: %s (0x%X) with values that are not finite (%r, %r; %d so far): "
                "refused, the sample bridged",
                self.corner,
                self.accel.name,
                self.accel.frame_id,
                zs,
                zus,
                c.non_finite,
            )

    def _clock_back(
        self, status: E2EStatus, lost: int, counter: int, timestamp: float
    ) -> tuple[E2EStatus, int]:
        """A frame the sequence rejected (early, late, repeated): if it is the
        ``CLOCK_BACK_FRAMES``-th in a row whose receive timestamp is not after the last
        accepted frame's, the timestamps went back or froze (a clock stepped, an interface
        that stopped timestamping), not the sender: the arrival times are distrusted and
        the frame judged again by its counter."""
        seq = self.accel_seq
        if not (timestamp <= seq.last_t and seq.regular):  # irregular: the counter decides
            self._behind = 0
            return status, lost
        self._behind += 1
        if self._behind < CLOCK_BACK_FRAMES:
            return status, lost
        self._behind = 0
        self.counters.clock_back += 1
        if self.counters.clock_back in (1, 10, 100) or self.counters.clock_back % 1000 == 0:
            log.warning(
                "corner %s: receive timestamps of 0x%X went back (%d frames in a row at "
                "or before %.6f s, %d times so far): judged by their counters until the "
                "timing is regular again",
                self.corner,
                self.accel.frame_id,
                CLOCK_BACK_FRAMES,
                seq.last_t,
                self.counters.clock_back,
            )
        seq.distrust_timing()
        return seq.order(counter, timestamp)

    def _conclude(self, force: float, faulted: bool, now: float) -> can.Message:
        """A sample's end, after its step (or the model's): the divergence check, the
        force clamped, the counters, the status, the force frame."""
        obs = self.observer
        if not obs.bounded(STATE_BOUND):
            self._reset_observer("diverged")
            force = self.force_n
        m = self._m  # since_reset, force_n, samples, last_duty: the shared state's slots
        since = m[_SINCE_RESET]  # −1: none
        if since >= 0.0:
            m[_SINCE_RESET] = since = since + 1.0
        limit = self._force_limit_n_v
        m[_FORCE_N] = force = -limit if force < -limit else limit if force > limit else force
        m[_SAMPLES] = samples = m[_SAMPLES] + 1.0
        self.counters.accel += 1
        self.last_accel = now
        # the status, in the module's order of precedence: not STALE with this sample
        # (STALE is the timer's: tick); faulted is update's verdict
        last_duty = m[_LAST_DUTY]  # NaN: none yet
        init_samples = self._init_samples_v
        if faulted:
            status_now = _SENSOR_FAULT
        elif since >= 0.0 and since < init_samples:
            status_now = _RESET
        elif last_duty != last_duty or now - last_duty > self._duty_timeout_s_v:
            status_now = _DEGRADED
        elif samples < init_samples:
            status_now = _INIT
        else:
            status_now = _OK
        if status_now is not self.status:
            self._set_status(status_now)
        return self._force_frame(force)

    def _keep_snapshot(self) -> None:
        """Copy the state a stuck run goes back to (``Observer.snapshot``) before the observer
        leaves it. That state is the one after a step on moving values, copied lazily:
        every change of the observer comes after this call, but the next such step (which
        makes the next snapshot)."""
        if self._snapshot_due:
            self._snapshot = self.observer.snapshot(into=self._snapshot)  # restore copies
            self._snapshot_due = False

    def _gap(
        self,
        status: E2EStatus,
        lost: int,
        counter: int,
        zs: float,
        zus: float,
        rejected: tuple[float, float] | None,
    ) -> None:
        """An accepted frame after a gap (``LOST``) or a counter restart: the samples
        missing before it, bridged (the gain switched on loss, or ``INTERPOLATE_MAX``)."""
        c = self.counters
        obs = self.observer
        if status is _E2E_RESTART:
            c.restarts += 1
            if (
                lost == 1
                and rejected is not None
                and not self.sensor.faulted
                and self.sensor.plausible(*rejected)
                and self._step_plain(*rejected)
            ):
                lost = 0  # the first frame of the new sequence, held back as late: stepped
        gain = self.loss_gain
        if lost:
            c.lost += lost
            if lost == 1 and self.y_last is not None and not self.sensor.faulted:
                self._repair = (
                    obs.snapshot(),
                    None if gain is None else gain.save(),
                    (counter - 1) % COUNTER_MODULO,
                    zs,
                    zus,
                    self.u,
                )
            if gain is not None:  # prediction and the gain switched on loss (bridging)
                n = min(lost, self.max_bridge)
                for _ in range(n):
                    obs.skip(self.u)
                gain.gap(n)
                c.bridged += lost
                c.gain_switched += 1
            else:
                self._bridge(lost, zs, zus)

    def _undo_stuck(self) -> None:
        """The value has not moved since the snapshot: undo the steps taken on it."""
        obs, gain = self.observer, self.loss_gain
        assert self._snapshot is not None
        obs.restore(self._snapshot)
        for _ in range(STUCK_FRAMES - 2):
            obs.skip(self.u)
        if gain is not None:
            gain.gap(STUCK_FRAMES - 2)

    def _faulted(self, was_faulted: bool) -> float:
        """A frame while the sensor is faulted: the model alone; the force it gives."""
        c = self.counters
        if not was_faulted:
            c.sensor_faults += 1
            if c.sensor_faults in (1, 10, 100) or c.sensor_faults % 1000 == 0:
                log.warning(
                    "corner %s: sensor fault (%s, %d so far): estimating on the model alone",
                    self.corner,
                    self.sensor.flags.name,
                    c.sensor_faults,
                )
        c.sensor_fault_frames += 1
        obs = self.observer
        obs.skip(self.u)
        if self.loss_gain is not None:
            self.loss_gain.gap(1)
        return obs.force_n

    def _step_plain(self, zs: float, zus: float) -> bool:
        """A corrected step on a frame that is not answered (its force frame is not sent);
        undone (False) if its innovation is off the model."""
        obs = self.observer
        if self.sensor.check_innovation(*obs.innovation_for(zs, zus)):
            return False
        obs.step(zs, zus, self.u)
        self.y_last = (zs, zus)
        return True

    def _late(self, counter: int, zs: float, zus: float) -> None:
        """A frame rejected as late or repeated: if it is the one sample just bridged (a
        swap with its successor), redo that step and the next on the true values (the
        force frame already sent stays, the state is as if nothing was late); keep it
        in case it starts a restarted sequence."""
        repair, self._repair = self._repair, None
        self._rejected = (zs, zus)
        if repair is None or counter != repair[2] or self.sensor.faulted:
            return
        state, saved, _, zs1, zus1, u = repair
        if not (self.sensor.plausible(zs, zus)):  # not plausible: keep the bridge
            return
        obs, gain = self.observer, self.loss_gain
        obs.restore(state)
        if gain is not None:
            gain.restore(saved)
        for a, b in ((zs, zus), (zs1, zus1)):
            self._switched_step(gain, a, b, u)
        self.y_last = (zs1, zus1)
        self.counters.repaired += 1

    def _switched_step(self, gain: LossGain | None, zs: float, zus: float, u: float) -> float:
        """One corrected step: with the gain switched on loss while a gap's covariance is
        not back (``LossGain.step``, every member's gain), else the designed M. During a
        sensor-fault episode the sample's noise is taken as large as the recent
        innovations say (``SensorCheck.noise_ratio``: the frames between a noise burst's
        flagged ones are not clean)."""
        if gain is None or not gain.active:
            return self.observer.step(zs, zus, u)
        noise = self.sensor.noise_ratio if self.sensor.faulted else 1.0  # a burst not over
        return gain.step(self.observer, zs, zus, u, noise_scale=noise)

    def _bridge(self, lost: int, zs: float, zus: float) -> None:
        """The samples missing before this one: corrected steps on the measurements
        interpolated between the last one stepped on and this one (short gaps), the
        model's prediction (longer gaps, at most ``stale_after_s`` of them)."""
        obs = self.observer
        if lost <= INTERPOLATE_MAX and self.y_last is not None and not self.sensor.faulted:
            s0, u0 = self.y_last
            for j in range(1, lost + 1):
                a = j / (lost + 1)
                obs.step(s0 + a * (zs - s0), u0 + a * (zus - u0), self.u)
            self.counters.interpolated += lost
        else:
            for _ in range(min(lost, self.max_bridge)):
                obs.skip(self.u)
        self.counters.bridged += lost

    def _reset_observer(self, why: str) -> None:
        """Restart the observer from its initial state (status RESET while it converges)."""
        self.counters.resets += 1
        if self.counters.resets in (1, 10, 100) or self.counters.resets % 1000 == 0:
            log.warning(
                "corner %s: observer %s: reset (%d so far)", self.corner, why, self.counters.resets
            )
        self.observer.reset()
        self.sensor.forget_innovation()
        if self.loss_gain is not None:
            self.loss_gain.reset()
        self.since_reset = 0
        self.y_last = None
        self._snapshot = None
        self._snapshot_due = False

    def reset(self, why: str) -> None:
        """After a failure in this corner's processing: observer, sequences, plausibility."""
        self._reset_observer(why)
        self.accel_seq.reset()
        self.duty_seq.reset()
        self.sensor.reset()
        self._behind = 0
        self._plain = self._repair is None and self._rejected is None  # the gain was reset

    def health(self) -> dict[str, float]:
        """The HEALTH frame's values: ``Observer.health()`` (averaged NIS, offsets, the ms
        and c0 in use, the adaptation's state) and the loop's fault flags (the sensor's
        ``SensorFault`` bits, 8 while the observer converges after a reset)."""
        p = self.observer.file.parameters
        h = self.observer.health()
        values: dict[str, float] = {
            "NormalizedInnovation": float(h.nis),
            "SprungOffset": float(h.offsets_mps2[0]),
            "UnsprungOffset": float(h.offsets_mps2[1]),
            "AdaptedMs": float(h.parameters.get("ms", p.ms)),
            "AdaptedC0": float(h.parameters.get("c0", p.c0)),
            "Adaptation": ADAPTATION.get(str(h.adaptation), 0),
        }
        flags = int(self.sensor.flags) | (8 if self.status is Status.RESET else 0)
        values["FaultFlags"] = flags
        for k, v in values.items():
            if not math.isfinite(v):
                values[k] = 0.0
        return values

    def health_frame(self) -> bytes | None:
        if self.health_codec is None:
            return None
        payload = self.health_codec.encode(self.health(), self.health_counter)
        self.health_counter = (self.health_counter + 1) % COUNTER_MODULO
        return payload

    def _force_frame(self, force: float) -> can.Message:
        """The force frame of this sample: F̂ (0 with the state if any is not finite), the
        deflection x₁ and its velocity x₂ − x₄, the status, the next counter."""
        x = self.observer.x.tolist()  # floats: x₁ − x₃ as numpy subtracts them
        deflection, velocity = x[0], x[1] - x[3]
        if not (_isfinite(deflection) and _isfinite(velocity) and _isfinite(force)):
            deflection = velocity = 0.0
            force = 0.0
        m = self._m
        counter = int(m[_FORCE_COUNTER])
        m[_FORCE_COUNTER] = (counter + 1) % COUNTER_MODULO
        return self._frame_force(counter, force, deflection, velocity, int(m[_STATUS_RAW]))

    def step_record(self, rx: can.Message, tx: can.Message, latency_s: float) -> Step:
        """The last sample for the recorder: both frames and ``/observer/<corner>``."""
        obs = self.observer
        return Step(
            rx,
            tx,
            self.corner,
            self.force_n,
            int(self.status),
            self.samples,
            latency_s * 1e6,
            obs.innovation,
            obs.x,
        )

    def tick(self, now: float) -> bytearray | None:
        """Without a sample: the STALE frame when due (status ``STALE``, a frame every
        ``stale_after_s``); for a corner that never had one, from ``silent_from`` +
        ``stale_after_s`` on (the loop sets it: ``SILENT_WARNING_S`` after its start)."""
        last = self.last_accel
        if last is None:  # none yet: stale once the loop has run a while without (run)
            last = self.silent_from
        if last is None or now - last <= self._stale_after_s:
            return None  # not stale (what _status decides first), at a comparison's cost
        self._set_status(_STALE)
        if now - self.last_stale_sent >= self._stale_after_s:
            self.last_stale_sent = now
            return self._force_frame(self.force_n).data
        return None


def _recordable(timestamp: object, wall: Callable[[], float]) -> float:
    """A receive timestamp a recording can hold (MCAP log times: unsigned 64-bit ns), as
    it is; else (None, NaN, ±inf, before 1970, after 2554) the wall time now."""
    if isinstance(timestamp, (int, float)) and 0.0 <= timestamp < LOG_TIME_END_S:
        return float(timestamp)
    return wall()


class Gateway:
    """The daemon: owns the bus, one :class:`Corner` per enabled corner."""

    def __init__(
        self,
        config: Config,
        *,
        observer: ObserverFile | None = None,
        codec: NetworkCodec | None = None,
        recorder: Recorder | None = None,
        notifier: Notifier | None = None,
        arrival_check: bool = True,
    ) -> None:
        """``arrival_check=False``: the accelerometer frames' gaps are judged by their
        counters alone, not by their receive timestamps (``gateway.bus.sequence``): for a
        lockstep run, whose arrival times follow the loop rather than the sender."""
        self.config = config
        self.codec = codec or NetworkCodec(config.dbc)
        observer_file = observer or ObserverFile.load(config.observer)
        self.corners: dict[str, Corner] = {}
        #: frame ID → (corner, its handler: the frame to answer with, or None), bound once
        self._dispatch: dict[int, tuple[Corner, Callable[..., can.Message | None]]] = {}
        self._recorded_only: set[int] = set()
        for corner in config.corners:
            codecs = self._codecs(config, corner)
            loop = Corner(
                corner,
                Observer(observer_file),
                *codecs,
                config,
                arrival_check=arrival_check,
            )
            self.corners[corner] = loop
            health = config.messages.get("health", HEALTH_MESSAGE).format(corner=corner)
            if health in self.codec.by_name:
                loop.health_codec = self.codec.require(health, HEALTH_SIGNALS)
            self._dispatch[loop.accel.frame_id] = (loop, loop.on_accel)
            self._dispatch[loop.duty.frame_id] = (loop, loop.on_duty)
        self._stamp_sent = False  # set the send time on sent frames (only a recording reads it)
        self.recorder: Recorder = recorder or NullRecorder()
        if self.recorder.active:  # the bench's truth goes into the recording too
            for corner in config.corners:
                name = config.message("truth", corner)
                if name in self.codec.by_name:
                    self._recorded_only.add(self.codec.by_name[name].frame_id)
        self.observer_file = observer_file
        self.bus: can.BusABC | None = None
        self.notifier = notifier or Notifier()
        self._stop = threading.Event()
        self.ready = threading.Event()
        self._bus_down = False  # the last receive failed
        #: the wait for room in the transmit queue (0 after a failed send, until one succeeds)
        self.send_timeout_s = SEND_TIMEOUT_S
        self._reopen_at = 0.0  # monotonic time of the next reopening while it fails
        self._reopen_failed = False  # the last reopening failed (said once)
        self._started: float | None = None  # monotonic time the loop started
        self._link_was_up: bool | None = None  # SocketCAN link state, last seen

    def _codecs(self, config: Config, corner: str) -> tuple[FrameCodec, FrameCodec, FrameCodec]:
        """The corner's accelerometer, duty-cycle and force codecs, every signal the loop
        uses checked at start (a DBC that lacks one is refused, naming message and signal)."""
        accel = self.codec.require(config.message("accel", corner), ACCEL_SIGNALS)
        duty = self.codec.require(config.message("duty", corner), DUTY_SIGNALS)
        force = self.codec.require(config.message("force", corner), FORCE_SIGNALS)
        status = force.message.get_signal_by_name("Status")
        top = max(Status)
        if status.maximum is not None and status.maximum < top:
            raise ConfigError(
                f"{self.codec.path}: message {force.name}: signal 'Status' range "
                f"ends at {status.maximum:g}: expected up to {int(top)} "
                f"({top.name})"
            )
        return accel, duty, force

    @property
    def can_filters(self) -> list[dict]:
        """Exact-match filters on the IDs the loop needs (SocketCAN applies them in the kernel)."""
        ids = sorted(set(self._dispatch) | self._recorded_only)
        return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in ids]

    def handle(self, msg: can.Message, now: float) -> can.Message | None:
        """Process one received frame; return the frame to send, if any."""
        entry = self._dispatch.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        loop, on_frame = entry
        try:
            return on_frame(msg.data, now, msg.timestamp)
        except Exception as err:  # one frame's failure never ends the loop
            self._failed(loop, msg, err)
            return None

    def _failed(self, loop: Corner, msg: can.Message, err: Exception) -> None:
        loop.counters.errors += 1
        if loop.counters.errors in (1, 10, 100) or loop.counters.errors % 1000 == 0:
            log.error(
                "corner %s: frame 0x%X failed (%d so far), corner reset: %s: %s",
                loop.corner,
                msg.arbitration_id,
                loop.counters.errors,
                type(err).__name__,
                err,
                exc_info=log.isEnabledFor(logging.DEBUG),
            )
        loop.reset("failed")

    def _send(self, loop: Corner, msg: can.Message) -> None:
        assert self.bus is not None, "send before open()"
        try:
            self.bus.send(msg, timeout=self.send_timeout_s)
        except (can.CanError, OSError) as err:  # a full queue, an interface gone
            self._send_failed(loop, err)
            return
        self.send_timeout_s = SEND_TIMEOUT_S
        loop.counters.sent += 1
        if self._stamp_sent:
            msg.timestamp = time.time()

    def _send_failed(self, loop: Corner, err: Exception) -> None:
        """A send failed: counted, logged at a limited rate, and the next sends do not wait
        for the transmit queue (a bus that cannot send, bus-off or unplugged, would
        otherwise cost ``SEND_TIMEOUT_S`` a frame) until one succeeds again."""
        self.send_timeout_s = 0.0
        loop.counters.send_errors += 1
        if loop.counters.send_errors in (1, 10, 100, 1000):
            log.warning(
                "corner %s: send failed (%d so far): %s",
                loop.corner,
                loop.counters.send_errors,
                err,
            )

    def open(self) -> None:
        self._realtime()
        self.bus = self._open_bus()
        log.info(
            "bus %s:%s open, corners %s, observer %s (%s)",
            self.config.bus.interface,
            self.config.bus.channel,
            ",".join(self.corners),
            self.observer_file.method,
            self.observer_file.sha256[:12],
        )

    def _open_bus(self) -> can.BusABC:
        bus = self.config.bus.open(can_filters=self.can_filters)
        if type(bus)._apply_filters is can.BusABC._apply_filters:
            # python-can filters this interface's frames in Python, each against every
            # filter in turn (BusABC._matches_filters): the loop's dispatch by ID does the
            # same for one dict lookup. Kernel and hardware filters (SocketCAN, …) stay.
            bus.set_filters(None)
        return bus

    def _realtime(self) -> None:
        prio = self.config.realtime_priority
        if not prio:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            log.info("real-time scheduling: SCHED_FIFO priority %d", prio)
        except (PermissionError, OSError) as err:
            log.warning(
                "real-time priority %d not permitted (%s; see LimitRTPRIO= in the "
                "unit): running with normal scheduling",
                prio,
                err.strerror or err,
            )

    def _link_up(self) -> bool | None:
        """SocketCAN: is the interface administratively up (``IFF_UP``)? None elsewhere."""
        if self.config.bus.interface != "socketcan":
            return None
        try:
            flags = int(Path(f"/sys/class/net/{self.config.bus.channel}/flags").read_text(), 16)
        except (OSError, ValueError):
            return None
        return bool(flags & 0x1)

    def _watch_link(self) -> None:
        up = self._link_up()
        if up is None or up == self._link_was_up:
            return
        if not up:
            log.warning(
                "link %s is down: waiting for it (no restart needed)", self.config.bus.channel
            )
            self.notifier.status(f"link {self.config.bus.channel} down")
        elif self._link_was_up is False:
            log.info("link %s is up again: resuming", self.config.bus.channel)
        self._link_was_up = up

    def _send_health(self, recorder: Recorder) -> None:
        """HEALTH_<corner> of every corner that has samples (``HEALTH_PERIOD_S``)."""
        for loop in self.corners.values():
            if loop.samples == 0:
                continue
            payload = loop.health_frame()
            if payload is None or loop.health_codec is None:
                continue
            msg = loop.health_codec.frame(bytearray(payload))
            self._send(loop, msg)
            recorder.frame(msg, "tx")

    def _warn_if_silent(self, now: float) -> None:
        """Once per silence: no valid accelerometer frame for ``SILENT_WARNING_S`` (since
        start or the last one), with the likely causes."""
        if self._started is None:
            self._started = now
        for loop in self.corners.values():
            since = loop.last_accel if loop.last_accel is not None else self._started
            silent = now - since >= SILENT_WARNING_S
            if silent and not loop.silent_warned:
                loop.silent_warned = True
                b = self.config.bus
                rejected = loop.counters.rejected
                why = (
                    f"{rejected} frames with its ID were rejected (wrong DBC or data ID, "
                    "another sender?)"
                    if rejected
                    else "likely causes: wrong channel or bitrate, no sender on the bus, the "
                    "sensor's ID not the DBC's (the kernel filters pass only the DBC's IDs)"
                )
                log.warning(
                    "corner %s: no valid %s frame (0x%X) for %.0f s on %s:%s; %s",
                    loop.corner,
                    loop.accel.name,
                    loop.accel.frame_id,
                    now - since,
                    b.interface,
                    b.channel,
                    why,
                )
            elif not silent:
                loop.silent_warned = False

    def status_line(self) -> str:
        """The one-line health summary (systemd's STATUS=)."""
        parts = []
        for c, loop in self.corners.items():
            k = loop.counters
            parts.append(
                f"{c} {loop.status.name} {k.accel} samples, {k.rejected} "
                f"rejected, {k.lost} lost, F={loop.force_n:.1f} N"
            )
        return "; ".join(parts)

    def _recv_failed(self, err: Exception, timeout: float) -> bool:
        """A receive failed (``can.CanError``, or an ``OSError`` some interfaces let
        through: a USB adapter unplugged): the bus is down (an interface going down and up
        again); said once, then a pause before the next try, and from ``REOPEN_AFTER_S``
        on the bus reopened (:meth:`_reopen`). True if it was: the loop takes the new one."""
        for loop in self.corners.values():
            loop.counters.recv_errors += 1
        now = time.monotonic()
        if not self._bus_down:
            log.warning("bus error: %s; waiting for the interface to come back", err)
            self.notifier.status(f"bus error: {err}")
            self._reopen_at = now + REOPEN_AFTER_S
        self._bus_down = True
        if now >= self._reopen_at:
            self._reopen_at = now + REOPEN_AFTER_S
            if self._reopen(err):
                return True
        time.sleep(min(timeout, 0.1))
        return False

    def _reopen(self, err: Exception) -> bool:
        """After ``REOPEN_AFTER_S`` of failed receives: the bus closed and opened again (a
        bus object that cannot recover by itself: shut down, an adapter unplugged and
        plugged back). True if it opened."""
        old = self.bus
        if old is not None:
            try:
                old.shutdown()
            except (can.CanError, OSError) as shut_err:
                log.debug("shutting the failed bus down: %s", shut_err)
        try:
            self.bus = self._open_bus()
        except ConfigError as open_err:
            if not self._reopen_failed:
                log.warning("bus still failing (%s): reopening it failed: %s", err, open_err)
            self._reopen_failed = True
            return False
        log.info("bus reopened after receive errors (%s)", err)
        self._reopen_failed = False
        return True

    def _bus_back(self) -> None:
        log.info("bus back")
        self._bus_down = False
        self._reopen_failed = False

    def run(self) -> None:
        """Loop until :meth:`stop`; opens the bus if needed and shuts it down at the end.

        systemd: ``READY=1`` once the bus is open and the observers initialised;
        ``WATCHDOG=1`` only while fresh accelerometer frames are being processed (a silent
        bus or a stalled loop gets the service restarted); ``STATUS=`` every second.

        A frame costs its receive, :meth:`handle`, its send (and with a recording its
        record) and one comparison: everything periodic (each corner's STALE timer, the
        watchdog, the HEALTH frames, the status, the stop flag every ``TICK_S``, the
        recorder's hand-over to its writer every ``RECORD_FLUSH_S``) waits for the
        earliest of its deadlines; a silent bus wakes the loop every ``stale_after_s / 2``.
        """
        if self.bus is None:
            self.open()
        # start-up's objects (numpy, cantools, the observers: ~10⁵) out of the collector's
        # reach: a full collection over them would cost tens of samples, the loop's own
        # objects are few and short-lived
        gc.freeze()
        self.ready.set()
        self.notifier.ready(self.status_line())
        timeout = self.config.stale_after_s / 2
        by_force = {loop.force.frame_id: loop for loop in self.corners.values()}
        ticks = tuple((loop, loop.tick) for loop in self.corners.values())
        recorder = self.recorder
        recording = self._stamp_sent = recorder.active  # decided once: no Step built if not
        # the frames recorded when not answered: those the bus's filters would pass
        recorded = frozenset(self._dispatch) | frozenset(self._recorded_only)
        handle, stopped = self.handle, self._stop.is_set
        assert self.bus is not None
        bus_recv, bus_send, wall = self.bus.recv, self.bus.send, time.time
        monotonic = time.monotonic
        wd_interval = self.notifier.watchdog_interval_s
        next_counters = next_health = last_watchdog = next_tick = next_due = monotonic()
        for loop in self.corners.values():  # no sample by SILENT_WARNING_S: STALE on the bus
            loop.silent_from = next_due + SILENT_WARNING_S - loop.config.stale_after_s
        next_flush = next_due
        fresh = False
        try:
            while True:
                try:
                    msg = bus_recv(timeout)
                except (can.CanError, OSError) as err:  # riding it out: it may come back
                    if self._recv_failed(err, timeout):  # reopened
                        assert self.bus is not None
                        bus_recv, bus_send = self.bus.recv, self.bus.send
                    msg = None
                else:
                    if self._bus_down:
                        self._bus_back()
                now = monotonic()
                if msg is not None:
                    out = handle(msg, now)
                    untimed = False
                    if recording:  # a timestamp a recording cannot hold: at wall time
                        ts = msg.timestamp
                        if ts.__class__ is not float or not 0.0 <= ts < LOG_TIME_END_S:
                            # none usable (None, NaN, ±inf): recorded as such, replay
                            # judges it by its counter alone as the loop did
                            untimed = not (isinstance(ts, (int, float)) and math.isfinite(ts))
                            msg.timestamp = _recordable(ts, wall)
                    if out is not None:
                        fresh = True
                        loop = by_force[out.arbitration_id]
                        try:
                            bus_send(out, self.send_timeout_s)
                        except (can.CanError, OSError) as err:
                            self._send_failed(loop, err)
                        else:
                            self.send_timeout_s = SEND_TIMEOUT_S
                            loop.counters.sent += 1
                            if recording:
                                out.timestamp = wall()
                        if recording:
                            step = loop.step_record(msg, out, monotonic() - now)
                            step.untimed = untimed
                            recorder.step(step)
                    elif recording and msg.arbitration_id in recorded and not msg.is_extended_id:
                        if untimed:
                            recorder.untimed_frame(msg)
                        else:
                            recorder.frame(msg, "rx")
                    if now < next_due:
                        continue
                # the periodic part: once its earliest deadline has passed (about every TICK_S)
                if stopped():
                    break
                if now >= next_tick:  # a silent bus wakes the loop every stale_after_s / 2
                    next_tick = now + TICK_S
                    for loop, tick in ticks:
                        stale = tick(now)
                        if stale is not None:
                            self._send_stale(loop, stale, recorder)
                if wd_interval is not None and fresh and now - last_watchdog >= wd_interval:
                    self.notifier.watchdog()
                    last_watchdog, fresh = now, False
                if now >= next_counters:
                    next_counters = now + 1.0
                    self._watch_link()
                    self._warn_if_silent(now)
                    self.notifier.status(self.status_line())
                    recorder.counters(self.counters(), wall())
                if now >= next_health:
                    next_health = now + HEALTH_PERIOD_S
                    self._send_health(recorder)
                if now >= next_flush:
                    next_flush = now + RECORD_FLUSH_S
                    recorder.flush()  # one write for every record since the last one
                next_due = min(next_tick, next_health, next_counters, next_flush)
        finally:
            self.close()

    def _send_stale(self, loop: Corner, payload: bytearray, recorder: Recorder) -> None:
        """The STALE force frame of a corner without samples (``Corner.tick``)."""
        msg = loop.force.frame(payload)
        self._send(loop, msg)
        recorder.frame(msg, "tx")

    def stop(self) -> None:
        self._stop.set()

    def counters(self) -> dict[str, dict[str, int]]:
        return {c: loop.counters.as_dict() for c, loop in self.corners.items()}

    def close(self) -> None:
        self.notifier.stopping()
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        if self.recorder.active:
            self.recorder.counters(self.counters(), time.time())
            self.recorder.flush()
            self.recorder.stop()
            log.info(
                "recording: %d records to the writer, %d dropped, files: %s",
                self.recorder.sent,
                self.recorder.dropped,
                " ".join(str(f) for f in self.recorder.files) or "none",
            )
            if self.recorder.failed is not None:
                log.error("recording had failed: %s", self.recorder.failed)
        self.notifier.close()
        for loop in self.corners.values():
            log.info(
                "corner %s: %s",
                loop.corner,
                " ".join(f"{k}={v}" for k, v in loop.counters.as_dict().items()),
            )
