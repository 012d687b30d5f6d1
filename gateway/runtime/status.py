"""What the loop says of its corners as a whole: the status line (systemd's ``STATUS=``),
the warning of a silent corner, the counters at the end of a run."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

from gateway.bus.codec import Status
from gateway.config import BusConfig
from gateway.runtime import health
from gateway.runtime.health import log

if TYPE_CHECKING:
    from gateway.runtime.corner import Corner


def status_line(
    corners: Mapping[str, Corner], now: float | None = None, started: float | None = None
) -> str:
    """The one-line health summary (systemd's STATUS=); given the loop's time and its
    start, a corner without valid accelerometer frames (none yet, or STALE) says for how
    long, all of them at once in front, and another sender of a force frame is named."""
    parts, silent = [], []
    for c, corner in corners.items():
        k = corner.counters
        part = f"{c} {corner.status.name}"
        if now is not None and started is not None:
            since = corner.last_accel if corner.last_accel is not None else started
            if corner.last_accel is None or corner.status is Status.STALE:
                silent.append(now - since)
                part += f": no sensor frames for {now - since:.1f} s,"
            if corner.other_sender.active(now):
                part += f" another sender of {corner.force.name} ({k.other_sender} frames),"
        parts.append(
            f"{part} {k.accel} samples, {k.rejected} "
            f"rejected, {k.lost} lost, F={corner.force_n:.1f} N"
        )
    line = "; ".join(parts)
    if len(silent) == len(corners) > 1:
        line = f"no sensor frames on any corner for {min(silent):.1f} s: {line}"
    return line


def warn_if_silent(corners: Iterable[Corner], started: float, now: float, bus: BusConfig) -> None:
    """Once per silence: no valid accelerometer frame for ``SILENT_WARNING_S`` (since
    ``started`` or the last one), with the likely causes."""
    for corner in corners:
        since = corner.last_accel if corner.last_accel is not None else started
        silent = now - since >= health.SILENT_WARNING_S
        if silent and not corner.silence.warned:
            corner.silence.warned = True
            rejected = corner.counters.rejected
            why = (
                f"{rejected} frames with its ID were rejected (wrong DBC or data ID, "
                "another sender?)"
                if rejected
                else "likely causes: wrong channel or bitrate, no sender on the bus, the "
                "sensor's ID not the DBC's (the kernel filters pass only the DBC's IDs)"
            )
            if bus.interface == "virtual":
                why += "; python-can's virtual bus carries frames within this process only"
            log.warning(
                "corner %s: no valid %s frame (0x%X) for %.0f s on %s:%s; %s",
                corner.corner,
                corner.accel.name,
                corner.accel.frame_id,
                now - since,
                bus.interface,
                bus.channel,
                why,
            )
        elif not silent:
            corner.silence.warned = False


def log_counters(corners: Iterable[Corner]) -> None:
    """Every corner's counters, one line each (at the end of a run)."""
    for corner in corners:
        log.info(
            "corner %s: %s",
            corner.corner,
            " ".join(f"{k}={v}" for k, v in corner.counters.as_dict().items()),
        )
