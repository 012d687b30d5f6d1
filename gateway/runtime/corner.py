"""One corner of the vehicle: its observer, the checks of its frames and the force frame it
answers with.

The accelerometer frame is the sample clock: each valid one is one observer step, and the
force frame goes out right after it. The latest duty cycle is held between duty-cycle
frames. Every frame's CRC and rolling counter are checked; a bad CRC or a repeated counter
is rejected and counted, never estimated on; a counter jump (lost frames) is bridged by
propagating the observer over the missing samples. Status of each corner, in this order of
precedence:

``STALE``     no valid accelerometer frame for ``stale_after_s`` (none at all for
              ``SILENT_WARNING_S`` since the loop started): a force frame with this
              status and the last estimate is sent every ``stale_after_s`` meanwhile;
``DEGRADED``  no valid duty-cycle frame for ``duty_timeout_s`` (or none yet): the last
              received duty cycle is held, 0 (the damper's passive state) if none ever
              came; the observer stays certified for any u in [0, 1];
``INIT``      fewer than ``init_s`` of samples since start: the estimate is converging;
``OK``.

A frame's path, top to bottom: :meth:`Corner.on_duty`; :meth:`Corner.on_accel` (the
compiled path, ``gateway.runtime.fastpath``), else :meth:`Corner._on_accel_python` with
the repair of a late frame, the bridging of a gap and the sensor's faults, then
:meth:`Corner._conclude` (divergence, status) and :meth:`Corner._force_frame`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import can

from gateway.bus.codec import COUNTER_MODULO, E2EStatus, FrameCodec, Status
from gateway.bus.sequence import SLOTS as SEQUENCE_SLOTS
from gateway.bus.sequence import SequenceMonitor
from gateway.bus.slots import Slot
from gateway.config import Config
from gateway.observer import Observer, ObserverState
from gateway.observer.bridging import LossGain, loss_gain
from gateway.runtime import fastpath as _fastpath
from gateway.runtime.health import (
    Counters,
    HealthFrame,
    OtherSender,
    health_values,
    worth_logging,
)
from gateway.runtime.plausibility import SLOTS as SENSOR_SLOTS
from gateway.runtime.plausibility import STUCK_FRAMES, SensorCheck, SensorFault
from gateway.runtime.recorder import Step

log = logging.getLogger("gateway.daemon")  # the name it has always logged under

ACCEL_SIGNALS = ("SprungAccel", "UnsprungAccel")
DUTY_SIGNALS = ("DutyCycle",)
FORCE_SIGNALS = ("DamperForce", "Status", "Deflection", "DeflectionVelocity")
_FORCE_PACKED = ("DamperForce", "Deflection", "DeflectionVelocity", "Status")  # pack's order

#: without a gain switched on loss (an observer file without the design's noise model),
#: gaps up to this many samples are bridged with the measurements interpolated between the
#: last received frame and the current one (corrected steps); longer ones by prediction
INTERPOLATE_MAX = 3
#: this many accelerometer frames in a row rejected with a receive timestamp not after the
#: last accepted frame's (a clock stepped back, frozen timestamps): the arrival times are
#: not trusted until they are regular again (``SequenceMonitor.distrust_timing``)
CLOCK_BACK_FRAMES = 3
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
class Silence:
    """A corner's silence: no valid accelerometer frame for a while (the loop's timers)."""

    #: the loop has warned of this silence (``SILENT_WARNING_S``)
    warned: bool = False
    #: loop time a corner without any sample counts as silent from (None: never)
    since: float | None = None
    #: loop time of the last STALE force frame sent
    stale_sent: float = 0.0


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
        self._force_message = self.force.frame  # the compiled path's packed payload → frame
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
        self.silence = Silence()
        self.other_sender = OtherSender(self.corner, self.force, self.counters)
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
        self.bridge_for(self.config.stale_after_s)  # max_bridge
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
        self.loss_gain = loss_gain(self.observer)  # None: interpolation and prediction
        self.health_out: HealthFrame | None = None  # HEALTH_<corner>, if the DBC has it
        self._repair: tuple[Any, ...] | None = None  # the state before a one-sample bridge
        self._rejected: tuple[float, float] | None = None  # the values of a late frame
        self._behind = 0  # frames rejected in a row with a timestamp not after the last's
        self._plain = True  # nothing held in Python the compiled path does not see
        self._accel_length = self.accel.length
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

    # -- a frame's path: the duty cycle, then the sample ----------------------------------

    def _untimed(self, seq: SequenceMonitor, timestamp: object) -> float:
        """A receive timestamp that is not a float: an int as it is; None, NaN, ±inf:
        the frame judged by its counter alone (``SequenceMonitor.stamp``), counted."""
        t = seq.stamp(timestamp)
        if not (isinstance(timestamp, (int, float)) and math.isfinite(timestamp)):
            self.counters.untimed += 1
            if worth_logging(self.counters.untimed):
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
            self.counters.reject(self.duty.verify(data)[0])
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
                self.counters.reject(status)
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
        if worth_logging(c.duty_range):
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
        return self._force_message(bytearray(self._frame_view))

    def _stepped(self, force: float, now: float) -> can.Message | None:
        """The compiled path's end after its step, for a frame called again (a snapshot)."""
        obs = self.observer
        force = obs.after_step(force, self.u)
        if self._finish(obs._S, self._C, force, obs._sel):
            return self._conclude(force, False, now)
        self.last_accel = now
        self.counters.accel += 1
        return self._force_message(bytearray(self._frame_view))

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
            self.counters.reject(self.accel.verify(data)[0])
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
                self.counters.reject(status)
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
        if worth_logging(c.non_finite):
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
        if worth_logging(self.counters.clock_back, every=1000):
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

    def _keep_snapshot(self) -> None:
        """Copy the state a stuck run goes back to (``Observer.snapshot``) before the observer
        leaves it. That state is the one after a step on moving values, copied lazily:
        every change of the observer comes after this call, but the next such step (which
        makes the next snapshot)."""
        if self._snapshot_due:
            self._snapshot = self.observer.snapshot(into=self._snapshot)  # restore copies
            self._snapshot_due = False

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

    def _step_plain(self, zs: float, zus: float) -> bool:
        """A corrected step on a frame that is not answered (its force frame is not sent);
        undone (False) if its innovation is off the model."""
        obs = self.observer
        if self.sensor.check_innovation(*obs.innovation_for(zs, zus)):
            return False
        obs.step(zs, zus, self.u)
        self.y_last = (zs, zus)
        return True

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

    def _undo_stuck(self) -> None:
        """The value has not moved since the snapshot: undo the steps taken on it."""
        obs, gain = self.observer, self.loss_gain
        assert self._snapshot is not None
        obs.restore(self._snapshot)
        for _ in range(STUCK_FRAMES - 2):
            obs.skip(self.u)
        if gain is not None:
            gain.gap(STUCK_FRAMES - 2)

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

    def _faulted(self, was_faulted: bool) -> float:
        """A frame while the sensor is faulted: the model alone; the force it gives."""
        c = self.counters
        if not was_faulted:
            c.sensor_faults += 1
            if worth_logging(c.sensor_faults, every=1000):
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

    def _reset_observer(self, why: str) -> None:
        """Restart the observer from its initial state (status RESET while it converges)."""
        self.counters.resets += 1
        if worth_logging(self.counters.resets, every=1000):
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

    def _set_status(self, status: Status) -> None:
        if status is not self.status:
            log.info("corner %s: %s -> %s", self.corner, self.status.name, status.name)
            if status is _STALE:
                self.counters.stale_events += 1
            self.status = status
            self._status_raw = int(status)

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

    # -- without a sample: the STALE timer, a reset, the HEALTH frame, the record ---------

    def tick(self, now: float) -> bytearray | None:
        """Without a sample: the STALE frame when due (status ``STALE``, a frame every
        ``stale_after_s``); for a corner that never had one, from ``silence.since`` +
        ``stale_after_s`` on (the loop sets it: ``SILENT_WARNING_S`` after its start)."""
        last = self.last_accel
        if last is None:  # none yet: stale once the loop has run a while without (run)
            last = self.silence.since
        if last is None or now - last <= self._stale_after_s:
            return None  # not stale (what _status decides first), at a comparison's cost
        self._set_status(_STALE)
        silence = self.silence
        if now - silence.stale_sent >= self._stale_after_s:
            silence.stale_sent = now
            return self._force_frame(self.force_n).data
        return None

    def reset(self, why: str) -> None:
        """After a failure in this corner's processing: observer, sequences, plausibility."""
        self._reset_observer(why)
        self.accel_seq.reset()
        self.duty_seq.reset()
        self.sensor.reset()
        self._behind = 0
        self._plain = self._repair is None and self._rejected is None  # the gain was reset

    def health(self, now: float | None = None) -> dict[str, float]:
        """The HEALTH frame's values (``gateway.runtime.health.health_values``) at loop time
        ``now`` (another sender heard lately; None: none counts)."""
        other = now is not None and self.other_sender.active(now)
        return health_values(self.observer, self.sensor.flags, self.status, other)

    def health_frame(self, now: float | None = None) -> bytes | None:
        """The next HEALTH frame's payload (None: the DBC has no HEALTH frame for it)."""
        if self.health_out is None:
            return None
        return self.health_out.payload(self.health(now))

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

    # -- what a replay sets to run as the recorded gateway ran ----------------------------

    def bridge_for(self, stale_after_s: float) -> None:
        """Bridge gaps up to ``stale_after_s`` of samples (the configuration's
        ``stale_after_s`` unless set otherwise: a replay follows the recorded one)."""
        rate = self.observer.file.sample_rate_hz
        self.max_bridge = max(1, round(float(stale_after_s) * rate))

    def new_sequence_after(self, silence_s: float) -> None:
        """A duty-cycle frame after a silence longer than ``silence_s`` (by receive
        timestamps) starts a new sequence (:attr:`duty_silence_s`)."""
        self.duty_silence_s = float(silence_s)

    def force_frame_sent(self) -> None:
        """A force frame of this corner's was sent that is not a sample's answer (a STALE
        frame of the recorded run): it took the next counter value."""
        self.force_counter = (self.force_counter + 1) % COUNTER_MODULO
