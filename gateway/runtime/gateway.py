"""The gateway: bus → corners → bus.

One :class:`~gateway.runtime.corner.Corner` per enabled corner (the frame checks, the
observer, the force frame: ``gateway.runtime.corner``). The gateway owns the bus: it opens
it (kernel filters on the IDs it needs, real-time scheduling if configured), hands each
received frame to its corner by frame ID and sends the answer, rides out a failing bus
(reopened after ``REOPEN_AFTER_S``), and between frames does the periodic work: each
corner's STALE timer, the watchdog, the status, the HEALTH frames, the recorder's
hand-over to its writer.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from gateway.bus.codec import FrameCodec, NetworkCodec, Status
from gateway.config import Config
from gateway.errors import ConfigError, ExitStatus
from gateway.observer import Observer, ObserverFile
from gateway.runtime import health as _health
from gateway.runtime.corner import ACCEL_SIGNALS, DUTY_SIGNALS, FORCE_SIGNALS, Corner
from gateway.runtime.health import (
    HEALTH_MESSAGE,
    HEALTH_PERIOD_S,
    HEALTH_SIGNALS,
    HealthFrame,
    worth_logging,
)
from gateway.runtime.notify import Notifier
from gateway.runtime.recorder import NullRecorder, Recorder
from gateway.runtime.status import log_counters, status_line, warn_if_silent
from gateway.util.busopen import bus_hint

log = logging.getLogger("gateway.daemon")  # the name it has always logged under

#: each corner's STALE timer is looked at this often while frames keep the loop busy
TICK_S = 0.001
#: the recorder hands its records to the writer this often (one write for all of them):
#: a daemon killed loses at most this much of the recording, the writer keeps the rest
RECORD_FLUSH_S = 0.01
#: python-can interfaces that hand a process its own frames back whatever it asks
#: (udp_multicast: the group's loopback): another sender's force frames cannot be told there
ECHOING_INTERFACES = frozenset({"udp_multicast"})
#: a recording's log times are unsigned 64-bit nanoseconds: receive timestamps from here
#: on (and negative ones, None, NaN) are recorded at the wall time of their receipt
LOG_TIME_END_S = 2.0**64 / 1e9
#: a send waits this long for room in the transmit queue
SEND_TIMEOUT_S = 0.001
#: receives failing this long: the bus is closed and opened again, as often as this
REOPEN_AFTER_S = 1.0

FrameStep = Callable[[can.Message, float], bool]


def _recordable(timestamp: object, wall: Callable[[], float]) -> float:
    """A receive timestamp a recording can hold (MCAP log times: unsigned 64-bit ns), as
    it is; else (None, NaN, ±inf, before 1970, after 2554) the wall time now."""
    if isinstance(timestamp, (int, float)) and 0.0 <= timestamp < LOG_TIME_END_S:
        return float(timestamp)
    return wall()


#: the observer's arithmetic (:attr:`Observer.kernel`), as the start-up line names it
KERNEL_NAMES = {
    "aot": "kernel compiled ahead of time",
    "numba": "kernel compiled by numba",
    "numba-dense": "dense kernel compiled by numba",
    "reference": "numpy reference kernel",
}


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
        self._by_force: dict[int, Corner] = {}  #: force frame ID → its corner
        self._recorded_only: set[int] = set()
        #: a bus that hands back our own frames (receive_own_messages) cannot tell another
        #: sender's force frames from ours: not listened for there
        hears_others = (
            not config.bus.kwargs.get("receive_own_messages", False)
            and config.bus.interface not in ECHOING_INTERFACES
        )
        for name in config.corners:
            codecs = self._codecs(config, name)
            corner = Corner(
                name,
                Observer(observer_file),
                *codecs,
                config,
                arrival_check=arrival_check,
            )
            self.corners[name] = corner
            health = config.messages.get("health", HEALTH_MESSAGE).format(corner=name)
            if health in self.codec.by_name:
                corner.health_out = HealthFrame(self.codec.require(health, HEALTH_SIGNALS))
            self._dispatch[corner.accel.frame_id] = (corner, corner.on_accel)
            self._dispatch[corner.duty.frame_id] = (corner, corner.on_duty)
            if hears_others:  # our own frames never come back: one with our force ID is
                # another sender's, counted (one dict entry: the same lookup per frame)
                self._dispatch[corner.force.frame_id] = (corner, corner.other_sender.heard)
            self._by_force[corner.force.frame_id] = corner
        self._stamp_sent = False  # set the send time on sent frames (only a recording reads it)
        self.recorder: Recorder = recorder or NullRecorder()
        if self.recorder.active:  # the bench's truth goes into the recording too
            for name in config.corners:
                truth = config.message("truth", name)
                if truth in self.codec.by_name:
                    self._recorded_only.add(self.codec.by_name[truth].frame_id)
        self.observer_file = observer_file
        self.bus: can.BusABC | None = None
        self.notifier = notifier or Notifier()
        self._stop = threading.Event()
        self.ready = threading.Event()
        #: what ``run`` exits with: ``ExitStatus.CHECK_FAILED`` when another sender of a
        #: FORCE frame ID stopped it (``gateway.other_sender = "exit"``)
        self.exit_status = ExitStatus.OK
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
    def can_filters(self) -> list[dict[str, Any]]:
        """Exact-match filters on the IDs the loop needs (SocketCAN applies them in the kernel)."""
        ids = sorted(set(self._dispatch) | self._recorded_only)
        return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in ids]

    def open(self) -> None:
        self._realtime()
        self.bus = self._open_bus()
        kernels = sorted(
            {KERNEL_NAMES.get(c.observer.kernel, c.observer.kernel) for c in self.corners.values()}
        )
        log.info(
            "bus %s:%s open, corners %s, observer %s (%s, %s)",
            self.config.bus.interface,
            self.config.bus.channel,
            ",".join(self.corners),
            self.observer_file.method,
            self.observer_file.sha256[:12],
            " and ".join(kernels) or "no corner",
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

    def run(self) -> None:
        """Loop until :meth:`stop`; opens the bus if needed and shuts it down at the end.

        systemd: ``READY=1`` once the bus is open and the observers initialised;
        ``WATCHDOG=1`` from the loop's own periodic work, every half ``WATCHDOG_USEC`` on
        the monotonic clock whatever the traffic: it means the loop is alive (a hung loop
        stops it and gets the service restarted), not that the sensors speak; their silence
        is said in ``STATUS=`` (every second), the log (once per silence) and the corner's
        HEALTH frame (``FaultFlags``: ``health.NO_SENSOR_FRAMES``).

        A frame costs its receive, its step (:meth:`_frame_step`: :meth:`handle`, its send
        and with a recording its record) and one comparison: everything periodic
        (:class:`_Periodic`: each corner's STALE timer, the watchdog, the HEALTH frames, the
        status, the stop flag every ``TICK_S``, the recorder's hand-over to its writer every
        ``RECORD_FLUSH_S``) waits for the earliest of its deadlines; a silent bus wakes the
        loop every ``stale_after_s / 2``, or sooner when the watchdog is due.
        """
        if self.bus is None:
            self.open()
        self._started_loop()
        on_frame = self._frame_step()
        stopped, monotonic = self._stop.is_set, time.monotonic
        assert self.bus is not None
        bus_recv = self.bus.recv
        periodic = _Periodic(self, monotonic())
        next_due = periodic.next_due
        wait = periodic.wait  # a receive's timeout: by the watchdog's deadline at the latest
        timeout = wait(next_due)
        try:
            while True:
                try:
                    msg = bus_recv(timeout)
                except (can.CanError, OSError) as err:  # riding it out: it may come back
                    if self._recv_failed(err, timeout):  # reopened
                        assert self.bus is not None
                        bus_recv = self.bus.recv
                    msg = None
                else:
                    if self._bus_down:
                        self._bus_back()
                now = monotonic()
                if msg is not None:
                    on_frame(msg, now)
                    if now < next_due:
                        continue
                # the periodic part: once its earliest deadline has passed (about every TICK_S)
                if stopped():
                    break
                next_due = periodic(now)
                timeout = wait(now)
        finally:
            self.close()

    def _started_loop(self) -> None:
        """The loop starts: start-up's garbage frozen, ready (``READY=1``)."""
        # start-up's objects (numpy, cantools, the observers: ~10⁵) out of the collector's
        # reach: a full collection over them would cost tens of samples, the loop's own
        # objects are few and short-lived
        gc.freeze()
        self._started = time.monotonic()
        self.ready.set()
        self.notifier.ready(self.status_line())
        # the recorder's activity is decided once: no Step built, no send time set if not
        self._stamp_sent = self.recorder.active

    def _frame_step(self) -> FrameStep:
        """One received frame's work: :meth:`handle`, the answer sent to the bus; True if
        there was one. With a recording (:attr:`Recorder.active`, read here once) each
        sample recorded as a :class:`~gateway.runtime.recorder.Step`, and the frames not
        answered that the bus's filters would pass as frames."""
        handle, send, by_force = self.handle, self._send, self._by_force
        if not self.recorder.active:

            def on_frame(msg: can.Message, now: float) -> bool:
                out = handle(msg, now)
                if out is None:
                    return False
                send(by_force[out.arbitration_id], out)
                return True

            return on_frame
        recorder, monotonic, wall = self.recorder, time.monotonic, time.time
        # the frames recorded when not answered: those the bus's filters would pass
        recorded = frozenset(self._dispatch) | frozenset(self._recorded_only)

        def on_recorded_frame(msg: can.Message, now: float) -> bool:
            out = handle(msg, now)
            untimed = False
            ts = msg.timestamp  # a timestamp a recording cannot hold: at wall time
            if ts.__class__ is not float or not 0.0 <= ts < LOG_TIME_END_S:
                # none usable (None, NaN, ±inf): recorded as such, replay judges it by its
                # counter alone as the loop did
                untimed = not (isinstance(ts, (int, float)) and math.isfinite(ts))
                msg.timestamp = _recordable(ts, wall)
            if out is not None:
                corner = by_force[out.arbitration_id]
                send(corner, out)  # the send time set on it
                step = corner.step_record(msg, out, monotonic() - now)
                step.untimed = untimed
                recorder.step(step)
                return True
            if msg.arbitration_id in recorded and not msg.is_extended_id:
                if untimed:
                    recorder.untimed_frame(msg)
                else:
                    recorder.frame(msg, "rx")
            return False

        return on_recorded_frame

    def handle(self, msg: can.Message, now: float) -> can.Message | None:
        """Process one received frame; return the frame to send, if any."""
        entry = self._dispatch.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        corner, on_frame = entry
        try:
            return on_frame(msg.data, now, msg.timestamp)
        except Exception as err:  # one frame's failure never ends the loop
            self._failed(corner, msg, err)
            return None

    def _failed(self, corner: Corner, msg: can.Message, err: Exception) -> None:
        corner.counters.errors += 1
        if worth_logging(corner.counters.errors, every=1000):
            log.error(
                "corner %s: frame 0x%X failed (%d so far), corner reset: %s: %s",
                corner.corner,
                msg.arbitration_id,
                corner.counters.errors,
                type(err).__name__,
                err,
                exc_info=log.isEnabledFor(logging.DEBUG),
            )
        corner.reset("failed")

    def _send(self, corner: Corner, msg: can.Message) -> None:
        assert self.bus is not None, "send before open()"
        try:
            self.bus.send(msg, timeout=self.send_timeout_s)
        except (can.CanError, OSError) as err:  # a full queue, an interface gone
            self._send_failed(corner, err)
            return
        self.send_timeout_s = SEND_TIMEOUT_S
        corner.counters.sent += 1
        if self._stamp_sent:
            msg.timestamp = time.time()

    def _send_failed(self, corner: Corner, err: Exception) -> None:
        """A send failed: counted, logged at a limited rate, and the next sends do not wait
        for the transmit queue (a bus that cannot send, bus-off or unplugged, would
        otherwise cost ``SEND_TIMEOUT_S`` a frame) until one succeeds again."""
        self.send_timeout_s = 0.0
        corner.counters.send_errors += 1
        if worth_logging(corner.counters.send_errors, every=None):
            log.warning(
                "corner %s: send failed (%d so far): %s",
                corner.corner,
                corner.counters.send_errors,
                err,
            )

    def _every_second(self, now: float) -> None:
        """The link's state, the silence warnings, ``STATUS=``, the recorder's counters."""
        self._watch_link()
        self._warn_if_silent(now)
        self.notifier.status(self.status_line())
        self.recorder.counters(self.counters(), time.time())
        if self.config.other_sender == "exit":
            self._exit_on_other_sender()

    def _exit_on_other_sender(self) -> None:
        """Stop, exit status 3, when another node sends a corner's FORCE frames."""
        heard = [c for c in self.corners.values() if c.counters.other_sender]
        if heard and self.exit_status == ExitStatus.OK:
            log.error(
                'another sender of %s on the bus (gateway.other_sender = "exit"): stopping',
                ", ".join(c.force.name for c in heard),
            )
            self.exit_status = ExitStatus.CHECK_FAILED
            self.stop()

    def _send_stale(self, corner: Corner, payload: bytearray) -> None:
        """The STALE force frame of a corner without samples (``Corner.tick``)."""
        msg = corner.force.frame(payload)
        self._send(corner, msg)
        self.recorder.frame(msg, "tx")

    def _send_health(self, now: float) -> None:
        """HEALTH_<corner> of every corner that has samples, is STALE (none yet, for
        ``SILENT_WARNING_S``: it says so, ``health.NO_SENSOR_FRAMES``) or hears another
        sender of its force frame (``health.OTHER_SENDER``), every ``HEALTH_PERIOD_S``."""
        for corner in self.corners.values():
            quiet = corner.samples == 0 and corner.status is not Status.STALE
            if quiet and not corner.other_sender.active(now):
                continue
            payload = corner.health_frame(now)
            if payload is None or corner.health_out is None:
                continue
            msg = corner.health_out.codec.frame(bytearray(payload))
            self._send(corner, msg)
            self.recorder.frame(msg, "tx")

    def _warn_if_silent(self, now: float) -> None:
        """Once per silence: no valid accelerometer frame for ``SILENT_WARNING_S`` (since
        start or the last one), with the likely causes."""
        if self._started is None:
            self._started = now
        warn_if_silent(self.corners.values(), self._started, now, self.config.bus)

    def status_line(self) -> str:
        """The one-line health summary (systemd's STATUS=)."""
        now = time.monotonic()
        return status_line(self.corners, now, self._started if self._started is not None else now)

    def _watch_link(self) -> None:
        up = self._link_up()
        if up is None or up == self._link_was_up:
            return
        if not up:
            log.warning(
                "link %s is down: waiting for it (no restart needed; `ip link set up %s`)",
                self.config.bus.channel,
                self.config.bus.channel,
            )
            self.notifier.status(f"link {self.config.bus.channel} down")
        elif self._link_was_up is False:
            log.info("link %s is up again: resuming", self.config.bus.channel)
        self._link_was_up = up

    def _link_up(self) -> bool | None:
        """SocketCAN: is the interface administratively up (``IFF_UP``)? None elsewhere."""
        if self.config.bus.interface != "socketcan":
            return None
        try:
            flags = int(Path(f"/sys/class/net/{self.config.bus.channel}/flags").read_text(), 16)
        except (OSError, ValueError):
            return None
        return bool(flags & 0x1)

    def _recv_failed(self, err: Exception, timeout: float) -> bool:
        """A receive failed (``can.CanError``, or an ``OSError`` some interfaces let
        through: a USB adapter unplugged): the bus is down (an interface going down and up
        again); said once, then a pause before the next try, and from ``REOPEN_AFTER_S``
        on the bus reopened (:meth:`_reopen`). True if it was: the loop takes the new one."""
        for corner in self.corners.values():
            corner.counters.recv_errors += 1
        now = time.monotonic()
        if not self._bus_down:
            hint = bus_hint(err, self.config.bus.interface, self.config.bus.channel)
            log.warning(
                "bus error: %s; waiting for the interface to come back%s",
                err,
                f" ({hint})" if hint else "",
            )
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

    def stop(self) -> None:
        self._stop.set()

    def counters(self) -> dict[str, dict[str, int]]:
        return {c: corner.counters.as_dict() for c, corner in self.corners.items()}

    def close(self) -> None:
        self.notifier.stopping()
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        if self.recorder.active:
            self._close_recording()
        self.notifier.close()
        log_counters(self.corners.values())

    def _close_recording(self) -> None:
        """The last counters recorded, the recorder's files completed, its figures said."""
        recorder = self.recorder
        recorder.counters(self.counters(), time.time())
        recorder.flush()
        recorder.stop()
        # a failure was logged (once, as an error) when it happened: named here, not again
        log.info(
            "recording: %d records to the writer, %d dropped, files: %s%s",
            recorder.sent,
            recorder.dropped,
            " ".join(str(f) for f in recorder.files) or "none",
            "" if recorder.failed is None else f"; it had failed: {recorder.failed}",
        )


class _Periodic:
    """The loop's periodic work, each part at its deadline (monotonic s): the STALE timers
    every ``TICK_S``, ``WATCHDOG=1`` every half ``WATCHDOG_USEC`` (the loop is alive,
    whatever the traffic), once a second the status, the HEALTH frames every
    ``HEALTH_PERIOD_S``, the recorder's flush every ``RECORD_FLUSH_S``."""

    def __init__(self, gateway: Gateway, now: float) -> None:
        self.gateway = gateway
        self.ticks = tuple((corner, corner.tick) for corner in gateway.corners.values())
        self.watchdog_interval_s = gateway.notifier.watchdog_interval_s
        self.next_tick = self.next_health = self.next_counters = self.next_flush = now
        #: the next WATCHDOG=1 (inf: systemd expects none)
        self.next_watchdog = now if self.watchdog_interval_s is not None else math.inf
        self.next_due = now
        self.recv_timeout_s = gateway.config.stale_after_s / 2
        for corner in gateway.corners.values():  # no sample by SILENT_WARNING_S: STALE on the bus
            corner.silence.since = now + _health.SILENT_WARNING_S - corner.config.stale_after_s

    def wait(self, now: float) -> float:
        """How long a receive may wait for a frame: ``stale_after_s / 2``, less when the
        watchdog is due sooner (a silent bus must not make it late)."""
        return max(0.0, min(self.recv_timeout_s, self.next_watchdog - now))

    def __call__(self, now: float) -> float:
        """The work whose deadline has passed; the next deadline."""
        gw = self.gateway
        if now >= self.next_tick:  # a silent bus wakes the loop every stale_after_s / 2
            self.next_tick = now + TICK_S
            for corner, tick in self.ticks:
                stale = tick(now)
                if stale is not None:
                    gw._send_stale(corner, stale)
        if now >= self.next_watchdog:  # the loop is alive: whatever the bus carries
            assert self.watchdog_interval_s is not None
            self.next_watchdog = now + self.watchdog_interval_s
            gw.notifier.watchdog()
        if now >= self.next_counters:
            self.next_counters = now + 1.0
            gw._every_second(now)
        if now >= self.next_health:
            self.next_health = now + HEALTH_PERIOD_S
            gw._send_health(now)
        if now >= self.next_flush:
            self.next_flush = now + RECORD_FLUSH_S
            gw.recorder.flush()  # one write for every record since the last one
        self.next_due = min(
            self.next_tick,
            self.next_watchdog,
            self.next_health,
            self.next_counters,
            self.next_flush,
        )
        return self.next_due
