"""The plant emulator: the nonlinear quarter car on the bus, as the bench's sensors see it.

For each sample k of a scenario it sends, for one corner: the duty-cycle frame when the
duty cycle changed or its 10 ms cycle is due, the plant-truth frame (true damper force,
road displacement) and the accelerometer frame (the scenario's sensors: dynamics, offset,
drift, noise; DBC quantization), then integrates the plant to sample k + 1 (RK4, ≥ 10 kHz).
Samples come from :class:`gateway.sim.plant.Plant`, the one path from a scenario to
measurements, so the emulator, ``simulate`` and the benchmarks see the same effects.

A vehicle scenario (``[vehicle]``) has four corners: :class:`Emulator` for one ``corner``
samples that corner's plant (its parameters, sensors and road, ``Scenario.corner``), and
:class:`VehicleEmulator` runs every corner on one bus in lockstep: sample k of each corner,
then every corner's force frame before sample k + 1. Where the DBC has one truth message
for every corner (the four-corner CAN FD bench's ``TRUTH``, :mod:`gateway.bus.truth`), the
vehicle sends it once per sample with every corner's truth, before the corners' frames;
one corner alone sends it with its own corner marked valid. Frames go out as CAN FD, with
the bit-rate switch, where the DBC says so.

Pacing:

``lockstep``  after each accelerometer frame, wait for the gateway's force frame: as fast
              as the loop allows and deterministic (tests, the demo);
``realtime``  an absolute schedule on the monotonic clock, ``t0 + k·T``, never
              ``sleep(T)`` (no drift); late samples are sent at once and counted.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from dataclasses import dataclass

import can

from gateway.bus.codec import FrameCodec, NetworkCodec, Status
from gateway.bus.truth import is_shared, truth_values
from gateway.config import Config
from gateway.errors import DamperGatewayError
from gateway.sim.faults import FaultInjector, FaultPlan
from gateway.sim.plant import Plant, PlantSample
from gateway.sim.scenario import Scenario
from gateway.util.busopen import bus_hint

log = logging.getLogger("gateway.emulator")  # the name it has always logged under

DUTY_CYCLE_S = 0.010  # the DUTY frame's GenMsgCycleTime


class LockstepTimeout(DamperGatewayError, TimeoutError):  # noqa: N818 - the public name
    """The gateway did not answer an accelerometer frame in time."""


@dataclass
class EmulatorStats:
    samples: int = 0
    frames: int = 0
    late: int = 0
    max_lateness_s: float = 0.0
    send_errors: int = 0
    unanswered: int = 0  #: lockstep with faults: samples the gateway did not answer


class Emulator:
    """Replays one scenario onto ``bus`` for ``corner``; step it, or :meth:`run` it."""

    def __init__(
        self,
        scenario: Scenario,
        config: Config,
        bus: can.BusABC,
        *,
        corner: str | None = None,
        pacing: str = "lockstep",
        reply_timeout_s: float = 2.0,
        codec: NetworkCodec | None = None,
        faults: FaultPlan | None = None,
        fault_reply_timeout_s: float = 0.05,
    ) -> None:
        """``faults``: injected into the frames and values (the scenario's ``[faults]`` when
        None); in lockstep a faulted sample may go unanswered: waited for briefly, counted."""
        if pacing not in ("lockstep", "realtime"):
            raise DamperGatewayError(f"pacing {pacing!r}: expected 'lockstep' or 'realtime'")
        self.scenario = scenario
        self.bus = bus
        self.bus_config = config.bus  #: what the send errors' hints name
        self.pacing = pacing
        self.reply_timeout_s = reply_timeout_s
        corner = corner or (scenario.corners[0] if scenario.corners else config.corners[0])
        scenario = scenario.corner(corner)  # a vehicle's corner; itself otherwise
        self.corner = corner
        codec = codec or NetworkCodec(config.dbc)
        self.accel = codec[config.message("accel", corner)]
        self.duty = codec[config.message("duty", corner)]
        self.truth = codec[config.message("truth", corner)]
        self.force = codec[config.message("force", corner)]
        self.plant = Plant(scenario)
        self.ex = self.plant.ex
        self.stats = EmulatorStats()
        self._counters = {"accel": 0, "duty": 0, "truth": 0}
        self._last_duty: tuple[float, float] | None = None  # (value, time sent)
        self._stop = threading.Event()
        plan = faults if faults is not None else getattr(scenario, "faults", None)
        self.injector = FaultInjector(plan, corner) if plan else None
        self._pending: list[tuple[float, int, can.Message]] = []  # delayed frames
        self._seq = itertools.count()
        self._answer_expected = False
        self.fault_reply_timeout_s = fault_reply_timeout_s

    @property
    def k(self) -> int:
        """The next sample to send (the plant's)."""
        return self.plant.k

    @property
    def samples(self) -> int:
        return self.plant.samples

    @property
    def done(self) -> bool:
        return self.plant.done

    def _send(self, codec: FrameCodec, values: dict[str, float], kind: str, t: float = 0.0) -> None:
        inj = self.injector
        if inj is not None and inj.restart_counter(t, kind):
            self._counters[kind] = 0
        data = codec.encode(values, self._counters[kind])
        self._counters[kind] = (self._counters[kind] + 1) % 15
        msg = can.Message(
            arbitration_id=codec.frame_id,
            data=data,
            is_extended_id=False,
            is_fd=codec.fd,
            bitrate_switch=codec.bitrate_switch,
        )
        if inj is None:
            self._put(msg)
            return
        for ts, m in inj.frames(t, kind, msg, codec):
            heapq.heappush(self._pending, (ts, next(self._seq), m))

    def _flush(self, t: float) -> None:
        """Send the faulted frames due by scenario time ``t`` (in lockstep: all of them)."""
        while self._pending and (self.pacing == "lockstep" or self._pending[0][0] <= t + 1e-12):
            _, _, m = heapq.heappop(self._pending)
            if m.arbitration_id == self.accel.frame_id:
                self._answer_expected = True
            self._put(m)

    def _put(self, msg: can.Message) -> None:
        for attempt in (1, 2):  # a socket reports a past link-down on its next send: once more
            try:
                self.bus.send(msg)
                self.stats.frames += 1
                return
            except (can.CanError, OSError) as err:  # a full queue, an interface gone
                if attempt == 2:
                    self._send_failed(err)

    def _send_failed(self, err: Exception) -> None:
        self.stats.send_errors += 1
        n = self.stats.send_errors
        if n in (1, 10, 100, 1000):
            hint = bus_hint(err, self.bus_config.interface, self.bus_config.channel)
            log.warning("send failed (%d so far): %s%s", n, err, f" ({hint})" if hint else "")

    def send_sample(self, sample: PlantSample | None = None, *, truth: bool = True) -> None:
        """Send the frames of sample k (``sample``: the plant's sample k, taken already) and
        integrate the plant to k + 1; ``truth`` False leaves out the truth frame (the
        vehicle sends a shared one)."""
        ex = self.ex
        s = self.plant.sample() if sample is None else sample
        t, u = s.time_s, s.duty_cycle
        if (
            self._last_duty is None
            or u != self._last_duty[0]
            or t - self._last_duty[1] >= DUTY_CYCLE_S - 1e-9
        ):
            self._send(self.duty, {"DutyCycle": u}, "duty", t)
            self._last_duty = (u, t)
        if truth:
            values = truth_values(self.truth, {self.corner: (s.force_n, s.road_m)})
            self._send(self.truth, values, "truth", t)
        zs, zus = s.accel
        if self.injector is not None:
            zs, zus = self.injector.values(t, zs, zus, self.accel)
            for ts, m in self.injector.babble(
                t, t + ex.h * ex.substeps, self.accel.frame_id, self.accel.length
            ):
                heapq.heappush(self._pending, (ts, next(self._seq), m))
        self._send(self.accel, {"SprungAccel": zs, "UnsprungAccel": zus}, "accel", t)
        if self.injector is not None:
            self._flush(t)
        self.plant.advance()
        self.stats.samples += 1

    def wait_for_reply(self) -> can.Message:
        """Lockstep: the gateway's next force frame for this corner that answers a sample
        (STALE frames come from the gateway's timer, not from a sample: skipped)."""
        deadline = time.monotonic() + self.reply_timeout_s
        while True:
            left = deadline - time.monotonic()
            msg = self.bus.recv(timeout=max(left, 0.0)) if left > 0 else None
            if msg is None:
                raise LockstepTimeout(
                    f"no {self.force.name} frame from the gateway within "
                    f"{self.reply_timeout_s:g} s of sample {self.k - 1}"
                )
            if (
                msg.arbitration_id == self.force.frame_id
                and self.force.check(msg.data)[0]
                and self.force.decode(msg.data)["Status"] != Status.STALE
            ):
                return msg

    def run(self, samples: int | None = None) -> EmulatorStats:
        """Send ``samples`` samples (all remaining when None) with the chosen pacing."""
        end = self.samples if samples is None else min(self.samples, self.k + samples)
        period = 1.0 / self.scenario.sample_rate_hz
        t0 = time.monotonic() - self.k * period
        while self.k < end and not self._stop.is_set():
            if self.pacing == "realtime":
                target = t0 + self.k * period
                delay = target - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    self.stats.late += 1
                    self.stats.max_lateness_s = max(self.stats.max_lateness_s, -delay)
            self.send_sample()
            if self.pacing == "lockstep":
                if self.injector is None:
                    self.wait_for_reply()
                elif self._answer_expected:
                    self._answer_expected = False
                    try:
                        self._wait(min(self.reply_timeout_s, self.fault_reply_timeout_s))
                    except LockstepTimeout:
                        self.stats.unanswered += 1
        if self.injector is not None and self.k >= self.samples:
            self._flush(float("inf"))
        return self.stats

    def _wait(self, timeout_s: float) -> can.Message:
        keep, self.reply_timeout_s = self.reply_timeout_s, timeout_s
        try:
            return self.wait_for_reply()
        finally:
            self.reply_timeout_s = keep

    def stop(self) -> None:
        self._stop.set()


class VehicleEmulator:
    """Every corner of a vehicle scenario on one bus: :class:`Emulator` per corner, in step.

    Each sample sends sample k of every corner, then (lockstep) waits for every corner's
    force frame; a faulted corner's unanswered sample is waited for briefly and counted in
    that corner's ``stats.unanswered``, as :class:`Emulator` does for one corner.
    """

    def __init__(
        self,
        scenario: Scenario,
        config: Config,
        bus: can.BusABC,
        *,
        corners: tuple[str, ...] | None = None,
        pacing: str = "lockstep",
        reply_timeout_s: float = 2.0,
        codec: NetworkCodec | None = None,
        faults: FaultPlan | None = None,
        fault_reply_timeout_s: float = 0.05,
    ) -> None:
        corners = corners or scenario.corners or config.corners[:1]
        codec = codec or NetworkCodec(config.dbc)
        self.scenario = scenario
        self.pacing = pacing
        self.bus = bus
        self.reply_timeout_s = reply_timeout_s
        self.fault_reply_timeout_s = fault_reply_timeout_s
        self.corners = {
            c: Emulator(
                scenario,
                config,
                bus,
                corner=c,
                pacing=pacing,
                reply_timeout_s=reply_timeout_s,
                codec=codec,
                faults=faults,
                fault_reply_timeout_s=fault_reply_timeout_s,
            )
            for c in corners
        }
        emus = list(self.corners.values())
        #: one truth message for every corner: sent once per sample by the vehicle
        self.shared_truth = (
            emus[0].truth
            if len(emus) > 1
            and all(e.truth is emus[0].truth for e in emus)
            and is_shared(emus[0].truth)
            else None
        )
        self._truth_counter = 0
        self.late = 0
        self.max_lateness_s = 0.0
        self._stop = threading.Event()

    @property
    def k(self) -> int:
        """The next sample to send (every corner's, in step)."""
        return min(e.k for e in self.corners.values())

    @property
    def samples(self) -> int:
        return min(e.samples for e in self.corners.values())

    @property
    def done(self) -> bool:
        return self.k >= self.samples

    @property
    def stats(self) -> EmulatorStats:
        """The corners' statistics summed (``samples`` is per corner)."""
        per = [e.stats for e in self.corners.values()]
        return EmulatorStats(
            samples=min(s.samples for s in per),
            frames=sum(s.frames for s in per),
            late=self.late,
            max_lateness_s=self.max_lateness_s,
            send_errors=sum(s.send_errors for s in per),
            unanswered=sum(s.unanswered for s in per),
        )

    def run(self, samples: int | None = None) -> EmulatorStats:
        """Send ``samples`` samples of every corner (all remaining when None)."""
        end = self.samples if samples is None else min(self.samples, self.k + samples)
        period = 1.0 / self.scenario.sample_rate_hz
        t0 = time.monotonic() - self.k * period
        emus = list(self.corners.values())
        while self.k < end and not self._stop.is_set():
            if self.pacing == "realtime":
                delay = t0 + self.k * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    self.late += 1
                    self.max_lateness_s = max(self.max_lateness_s, -delay)
            if self.shared_truth is None:
                for e in emus:
                    e.send_sample()
            else:
                taken = [e.plant.sample() for e in emus]
                self._send_truth(emus, taken)
                for e, s in zip(emus, taken, strict=True):
                    e.send_sample(s, truth=False)
            if self.pacing == "lockstep":
                self._collect(emus)
        if self.k >= self.samples:
            for e in emus:
                if e.injector is not None:
                    e._flush(float("inf"))
        return self.stats

    def _send_truth(self, emus: list[Emulator], samples: list[PlantSample]) -> None:
        """The shared truth frame of sample k, every corner's force and road in it (the
        bench's own frame: the corners' bus faults leave it alone)."""
        codec = self.shared_truth
        assert codec is not None
        values = truth_values(
            codec, {e.corner: (s.force_n, s.road_m) for e, s in zip(emus, samples, strict=True)}
        )
        data = codec.encode(values, self._truth_counter)
        self._truth_counter = (self._truth_counter + 1) % 15
        msg = can.Message(
            arbitration_id=codec.frame_id,
            data=data,
            is_extended_id=False,
            is_fd=codec.fd,
            bitrate_switch=codec.bitrate_switch,
        )
        emus[0]._put(msg)  # counted with the first corner's frames

    def _collect(self, emus: list[Emulator]) -> None:
        """Wait for every corner's answer to the sample just sent (see the class text)."""
        now = time.monotonic()
        waiting: dict[int, tuple[Emulator, float]] = {}
        for e in emus:
            if e.injector is None:
                waiting[e.force.frame_id] = (e, now + self.reply_timeout_s)
            elif e._answer_expected:
                e._answer_expected = False
                waiting[e.force.frame_id] = (
                    e,
                    now + min(self.reply_timeout_s, self.fault_reply_timeout_s),
                )
        while waiting:
            now = time.monotonic()
            for fid, (e, deadline) in list(waiting.items()):
                if deadline <= now:
                    if e.injector is None:
                        raise LockstepTimeout(
                            f"no {e.force.name} frame from the gateway within "
                            f"{self.reply_timeout_s:g} s of sample {self.k - 1}"
                        )
                    e.stats.unanswered += 1
                    del waiting[fid]
            if not waiting:
                return
            left = min(d for _, d in waiting.values()) - now
            msg = self.bus.recv(timeout=max(left, 0.0))
            if msg is None:
                continue
            hit = waiting.get(msg.arbitration_id)
            if (
                hit is not None
                and hit[0].force.check(msg.data)[0]
                and hit[0].force.decode(msg.data)["Status"] != Status.STALE
            ):
                del waiting[msg.arbitration_id]

    def stop(self) -> None:
        self._stop.set()
