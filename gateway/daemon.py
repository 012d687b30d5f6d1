"""The gateway loop: bus → codec → observers → codec → bus.

One observer per enabled corner. The accelerometer frame is the sample clock: each valid
one is one observer step, and the force frame goes out right after it. The latest duty
cycle is held between duty-cycle frames. Every frame's CRC and rolling counter are
checked; a bad CRC or a repeated counter is rejected and counted, never estimated on; a
counter jump (lost frames) is bridged by propagating the observer over the missing
samples. Status of each corner, in this order of precedence:

``STALE``     no valid accelerometer frame for ``stale_after_s``: a force frame with this
              status and the last estimate is sent every ``stale_after_s`` meanwhile;
``DEGRADED``  no valid duty-cycle frame for ``pwm_timeout_s`` (or none yet): the last
              received duty cycle is held, 0 (the damper's passive state) if none ever
              came; the observer stays certified for any u in [0, 1];
``INIT``      fewer than ``init_s`` of samples since start: the estimate is converging;
``OK``.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import can

from gateway.codec import CounterMonitor, E2EStatus, FrameCodec, NetworkCodec, Status
from gateway.config import Config
from gateway.notify import Notifier
from gateway.observer import Observer, ObserverFile
from gateway.recording.writer import McapRecorder

log = logging.getLogger(__name__)


@dataclass
class Counters:
    """What the loop has seen and done, per corner."""

    accel: int = 0
    duty: int = 0
    sent: int = 0
    bad_crc: int = 0
    repeated: int = 0
    lost: int = 0
    bridged: int = 0
    stale_events: int = 0
    send_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class CornerLoop:
    """The observer of one corner and the state that goes with it."""

    corner: str
    observer: Observer
    accel: FrameCodec
    duty: FrameCodec
    force: FrameCodec
    config: Config
    counters: Counters = field(default_factory=Counters)

    def __post_init__(self) -> None:
        self.u = 0.0
        self.last_pwm: float | None = None
        self.last_accel: float | None = None
        self.last_stale_sent = 0.0
        self.samples = 0
        self.force_n = 0.0
        self.force_counter = 0
        self.accel_monitor = CounterMonitor()
        self.duty_monitor = CounterMonitor()
        self.init_samples = int(round(self.config.init_s * self.observer.spec.sample_rate_hz))
        self.max_bridge = max(1, int(round(self.config.stale_after_s
                                           * self.observer.spec.sample_rate_hz)))
        self.status = Status.INIT

    def _status(self, now: float) -> Status:
        if self.last_accel is None or now - self.last_accel > self.config.stale_after_s:
            return Status.STALE if self.last_accel is not None else Status.INIT
        if self.last_pwm is None or now - self.last_pwm > self.config.pwm_timeout_s:
            return Status.DEGRADED
        if self.samples < self.init_samples:
            return Status.INIT
        return Status.OK

    def _set_status(self, status: Status) -> None:
        if status != self.status:
            log.info("corner %s: %s -> %s", self.corner, self.status.name, status.name)
            if status == Status.STALE:
                self.counters.stale_events += 1
            self.status = status

    def on_duty(self, data: bytes, now: float) -> None:
        ok, counter = self.duty.check(data)
        if not ok:
            self.counters.bad_crc += 1
            return
        state, _ = self.duty_monitor.update(counter)
        if state is E2EStatus.REPEATED:
            self.counters.repeated += 1
            return
        u = self.duty.decode(data)["DutyCycle"]
        self.u = min(max(u, 0.0), 1.0)
        self.last_pwm = now
        self.counters.duty += 1

    def on_accel(self, data: bytes, now: float) -> bytes | None:
        """One sample: returns the force frame's payload, or None if the frame was rejected."""
        ok, counter = self.accel.check(data)
        if not ok:
            self.counters.bad_crc += 1
            return None
        state, lost = self.accel_monitor.update(counter)
        if state is E2EStatus.REPEATED:
            self.counters.repeated += 1
            return None
        if state is E2EStatus.LOST:
            self.counters.lost += lost
            for _ in range(min(lost, self.max_bridge)):
                self.observer.skip(self.u)
                self.counters.bridged += 1
        values = self.accel.decode(data)
        force = self.observer.step(values["SprungAccel"], values["UnsprungAccel"], self.u)
        self.force_n = force
        self.samples += 1
        self.counters.accel += 1
        self.last_accel = now
        self._set_status(self._status(now))
        return self._force_frame(force)

    def _force_frame(self, force: float) -> bytes:
        x = self.observer.x
        payload = self.force.encode({"DamperForce": force, "Deflection": x[0],
                                     "DeflectionVelocity": x[1] - x[3],
                                     "Status": int(self.status)}, self.force_counter)
        self.force_counter = (self.force_counter + 1) % 15
        return payload

    def record(self, recorder: McapRecorder, rx: can.Message, tx: can.Message,
               latency_s: float) -> None:
        """Hand the last step to the recorder: both frames and ``/observer/<corner>``."""
        obs = self.observer
        recorder.step(rx, tx, self.corner, self.force_n, int(self.status), self.samples,
                      latency_s * 1e6, obs.innovation, obs.x)

    def tick(self, now: float) -> bytes | None:
        """Without a sample: the STALE frame when due."""
        status = self._status(now)
        if status is Status.STALE:
            self._set_status(status)
            if now - self.last_stale_sent >= self.config.stale_after_s:
                self.last_stale_sent = now
                return self._force_frame(self.force_n)
        return None


class Gateway:
    """The daemon: owns the bus, one :class:`CornerLoop` per enabled corner."""

    def __init__(self, config: Config, *, observer: ObserverFile | None = None,
                 codec: NetworkCodec | None = None, recorder: McapRecorder | None = None,
                 notifier: Notifier | None = None) -> None:
        self.config = config
        self.recorder = recorder
        self.codec = codec or NetworkCodec(config.dbc)
        spec = observer or ObserverFile.load(config.observer)
        self.corners: dict[str, CornerLoop] = {}
        self._dispatch: dict[int, tuple[CornerLoop, str]] = {}
        self._recorded_only: set[int] = set()
        for corner in config.corners:
            loop = CornerLoop(corner, Observer(spec), self.codec[config.message("accel", corner)],
                              self.codec[config.message("duty", corner)],
                              self.codec[config.message("force", corner)], config)
            self.corners[corner] = loop
            self._dispatch[loop.accel.frame_id] = (loop, "accel")
            self._dispatch[loop.duty.frame_id] = (loop, "duty")
        if recorder is None and config.record_dir is not None:
            self.recorder = McapRecorder.for_gateway(config, self.codec, spec)
        if self.recorder is not None:       # the bench's truth goes into the recording too
            for corner in config.corners:
                name = config.message("truth", corner)
                if name in self.codec.by_name:
                    self._recorded_only.add(self.codec.by_name[name].frame_id)
        self.spec = spec
        self.bus: can.BusABC | None = None
        self.notifier = notifier or Notifier()
        self._stop = threading.Event()
        self.ready = threading.Event()
        self._bus_down = False                   # the last receive failed
        self._link_was_up: bool | None = None    # SocketCAN link state, last seen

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
        loop, kind = entry
        if kind == "duty":
            loop.on_duty(msg.data, now)
            return None
        payload = loop.on_accel(msg.data, now)
        if payload is None:
            return None
        return can.Message(arbitration_id=loop.force.frame_id, data=payload, is_extended_id=False)

    def _send(self, loop: CornerLoop, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.001)
            loop.counters.sent += 1
            msg.timestamp = time.time()
        except can.CanError as err:
            loop.counters.send_errors += 1
            if loop.counters.send_errors in (1, 10, 100, 1000):
                log.warning("corner %s: send failed (%d so far): %s", loop.corner,
                            loop.counters.send_errors, err)

    def open(self) -> None:
        self._realtime()
        self.bus = self.config.bus.open(can_filters=self.can_filters)
        log.info("bus %s:%s open, corners %s, observer %s (%s)", self.config.bus.interface,
                 self.config.bus.channel, ",".join(self.corners), self.spec.method,
                 self.spec.sha256[:12])

    def _realtime(self) -> None:
        prio = self.config.realtime_priority
        if not prio:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            log.info("real-time scheduling: SCHED_FIFO priority %d", prio)
        except (PermissionError, OSError) as err:
            log.warning("real-time priority %d not permitted (%s; see LimitRTPRIO= in the "
                        "unit): running with normal scheduling", prio, err.strerror or err)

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
            log.warning("link %s is down: waiting for it (no restart needed)", self.config.bus.channel)
            self.notifier.status(f"link {self.config.bus.channel} down")
        elif self._link_was_up is False:
            log.info("link %s is up again: resuming", self.config.bus.channel)
        self._link_was_up = up

    def status_line(self) -> str:
        """The one-line health summary (systemd's STATUS=)."""
        parts = []
        for c, loop in self.corners.items():
            k = loop.counters
            parts.append(f"{c} {loop.status.name} {k.accel} samples, {k.bad_crc + k.repeated} "
                         f"rejected, {k.lost} lost, F={loop.force_n:.1f} N")
        return "; ".join(parts)

    def _recv(self, timeout: float) -> can.Message | None:
        """Receive, riding out bus errors (an interface going down and up again)."""
        try:
            msg = self.bus.recv(timeout=timeout)
        except can.CanError as err:
            if not self._bus_down:
                log.warning("bus error: %s; waiting for the interface to come back", err)
                self.notifier.status(f"bus error: {err}")
            self._bus_down = True
            time.sleep(min(timeout, 0.1))
            return None
        if self._bus_down:
            log.info("bus back")
            self._bus_down = False
        return msg

    def run(self) -> None:
        """Loop until :meth:`stop`; opens the bus if needed and shuts it down at the end.

        systemd: ``READY=1`` once the bus is open and the observers initialised;
        ``WATCHDOG=1`` only while fresh accelerometer frames are being processed (a silent
        bus or a stalled loop gets the service restarted); ``STATUS=`` every second.
        """
        if self.bus is None:
            self.open()
        self.ready.set()
        self.notifier.ready(self.status_line())
        timeout = self.config.stale_after_s / 2
        by_force = {loop.force.frame_id: loop for loop in self.corners.values()}
        recorder = self.recorder
        wd_interval = self.notifier.watchdog_interval_s
        next_counters = last_watchdog = time.monotonic()
        fresh = False
        try:
            while not self._stop.is_set():
                msg = self._recv(timeout)
                t0 = time.perf_counter()
                now = time.monotonic()
                if msg is not None:
                    out = self.handle(msg, now)
                    if out is not None:
                        fresh = True
                        loop = by_force[out.arbitration_id]
                        self._send(loop, out)
                        if recorder is not None:
                            loop.record(recorder, msg, out, time.perf_counter() - t0)
                    elif recorder is not None:
                        recorder.frame(msg, "rx")
                    if recorder is not None:
                        recorder.flush()
                if wd_interval is not None and fresh and now - last_watchdog >= wd_interval:
                    self.notifier.watchdog()
                    last_watchdog, fresh = now, False
                if now >= next_counters:
                    next_counters = now + 1.0
                    self._watch_link()
                    self.notifier.status(self.status_line())
                    if recorder is not None:
                        recorder.counters(self.counters(), time.time())
                        recorder.flush()
                for loop in self.corners.values():
                    stale = loop.tick(now)
                    if stale is not None:
                        msg = can.Message(arbitration_id=loop.force.frame_id, data=stale,
                                          is_extended_id=False)
                        self._send(loop, msg)
                        if recorder is not None:
                            recorder.frame(msg, "tx")
                            recorder.flush()
        finally:
            self.close()

    def stop(self) -> None:
        self._stop.set()

    def counters(self) -> dict[str, dict[str, int]]:
        return {c: loop.counters.as_dict() for c, loop in self.corners.items()}

    def close(self) -> None:
        self.notifier.stopping()
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        if self.recorder is not None:
            self.recorder.counters(self.counters(), time.time())
            self.recorder.flush()
            self.recorder.stop()
            log.info("recording: %d records to the writer, %d dropped, files: %s",
                     self.recorder.sent, self.recorder.dropped,
                     " ".join(str(f) for f in self.recorder.files) or "none")
            if self.recorder.failed is not None:
                log.error("recording had failed: %s", self.recorder.failed)
        self.notifier.close()
        for loop in self.corners.values():
            log.info("corner %s: %s", loop.corner,
                     " ".join(f"{k}={v}" for k, v in loop.counters.as_dict().items()))
