"""What the loop says of its corners: the counters, the one rule for how often a fault is
logged, the HEALTH frame's values, the status line, the warning of a silent sensor, another
sender of the corner's force frames and the counters logged at the end."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

from gateway.bus.codec import COUNTER_MODULO, E2EStatus, FrameCodec, Status

if TYPE_CHECKING:
    from gateway.observer import Observer
    from gateway.runtime.plausibility import SensorFault

log = logging.getLogger("gateway.daemon")  # the name it has always logged under

#: the HEALTH frame: message name, signals, period; Observer.health().adaptation → value
HEALTH_MESSAGE = "HEALTH_{corner}"
HEALTH_SIGNALS = (
    "FaultFlags",
    "NormalizedInnovation",
    "SprungOffset",
    "UnsprungOffset",
    "AdaptedMs",
    "AdaptedC0",
    "Adaptation",
)
HEALTH_PERIOD_S = 0.1
ADAPTATION = {"off": 0, "adapting": 1, "converged": 2, "frozen": 3}
#: warn when no valid accelerometer frame came for this long
SILENT_WARNING_S = 3.0
#: FaultFlags: bit 3, the observer converges after a reset (bits 0-2: ``SensorFault``)
FAULT_RESET = 8
#: FaultFlags' two values that are codes, not bits (a reset with railed and implausible
#: values is sent without bit 3, its force frames say RESET): no valid accelerometer frame
#: for ``stale_after_s`` (the corner is STALE) …
NO_SENSOR_FRAMES = 15
#: … and another sender of this corner's force frame ID on the bus (takes precedence)
OTHER_SENDER = 14
#: another sender's force frame counts in the HEALTH frame and the status this long; one
#: after a longer quiet is a new occurrence (logged)
OTHER_SENDER_HOLD_S = 1.0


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
    #: frames with this corner's force frame ID from another sender (never our own: the
    #: bus does not hand the gateway its own frames)
    other_sender: int = 0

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

    def reject(self, status: E2EStatus) -> None:
        """One frame rejected by its E2E check or its sequence, counted by its reason."""
        name = REJECT_COUNTER[status]
        setattr(self, name, getattr(self, name) + 1)


#: the counter of each reason a frame is rejected for
REJECT_COUNTER = {
    E2EStatus.WRONG_LENGTH: "wrong_length",
    E2EStatus.BAD_CRC: "bad_crc",
    E2EStatus.BAD_COUNTER: "bad_counter",
    E2EStatus.REPEATED: "repeated",
    E2EStatus.LATE: "late",
    E2EStatus.UNEXPECTED: "unexpected",
}


def worth_logging(count: int, every: int | None = 10000) -> bool:
    """Whether the ``count``-th occurrence of a fault is logged: the 1st, 10th, 100th,
    1000th and every ``every``-th (None: none after the 1000th); a fault on every frame
    must not flood the journal."""
    return count in (1, 10, 100, 1000) or (every is not None and count % every == 0)


@dataclass
class HealthFrame:
    """A corner's HEALTH frame: its codec (``HEALTH_<corner>``, if the DBC has it) and the
    next E2E counter."""

    codec: FrameCodec
    counter: int = 0

    def payload(self, values: dict[str, float]) -> bytes:
        """The next frame's payload for these values."""
        payload = self.codec.encode(values, self.counter)
        self.counter = (self.counter + 1) % COUNTER_MODULO
        return payload


def health_values(
    observer: Observer, flags: SensorFault, status: Status, other_sender: bool = False
) -> dict[str, float]:
    """The HEALTH frame's values: ``Observer.health()`` (averaged NIS, offsets, the ms
    and c0 in use, the adaptation's state) and the loop's fault flags (the sensor's
    ``SensorFault`` bits, 8 while the observer converges after a reset; the codes
    ``OTHER_SENDER`` while another sender of the force frame is heard, else
    ``NO_SENSOR_FRAMES`` while the corner is STALE)."""
    p = observer.file.parameters
    h = observer.health()
    values: dict[str, float] = {
        "NormalizedInnovation": float(h.nis),
        "SprungOffset": float(h.offsets_mps2[0]),
        "UnsprungOffset": float(h.offsets_mps2[1]),
        "AdaptedMs": float(h.parameters.get("ms", p.ms)),
        "AdaptedC0": float(h.parameters.get("c0", p.c0)),
        "Adaptation": ADAPTATION.get(str(h.adaptation), 0),
    }
    fault = int(flags) | (FAULT_RESET if status is Status.RESET else 0)
    if other_sender:
        fault = OTHER_SENDER
    elif status is Status.STALE:
        fault = NO_SENSOR_FRAMES
    elif fault >= OTHER_SENDER:  # the codes' values: the force frames say RESET
        fault &= ~FAULT_RESET
    values["FaultFlags"] = fault
    for k, v in values.items():
        if not math.isfinite(v):
            values[k] = 0.0
    return values


class OtherSender:
    """Frames with a corner's force frame ID that someone else sent (two gateways on one
    bus: its consumers see the E2E counters of both, interleaved): counted, logged once per
    occurrence (a first frame after ``OTHER_SENDER_HOLD_S`` without; occurrences throttled
    by :func:`worth_logging`), in the HEALTH frame and the status while they come."""

    def __init__(self, corner: str, force: FrameCodec, counters: Counters) -> None:
        self.corner, self.force, self.counters = corner, force, counters
        self.last: float | None = None  #: loop time of the last one heard
        self.occurrences = 0

    def heard(self, _data: bytes, now: float, _timestamp: float | None = None) -> None:
        """One received force frame of this corner's ID (the loop's dispatch hands it here)."""
        k = self.counters
        k.other_sender += 1
        if self.last is None or now - self.last >= OTHER_SENDER_HOLD_S:
            self.occurrences += 1
            if worth_logging(self.occurrences, every=1000):
                log.warning(
                    "corner %s: %s (0x%X) sent by another node (%d frames, occurrence %d): "
                    "another gateway on this bus? Its consumers see two senders' counters",
                    self.corner,
                    self.force.name,
                    self.force.frame_id,
                    k.other_sender,
                    self.occurrences,
                )
        self.last = now

    def active(self, now: float) -> bool:
        """One was heard within ``OTHER_SENDER_HOLD_S``."""
        return self.last is not None and now - self.last < OTHER_SENDER_HOLD_S
