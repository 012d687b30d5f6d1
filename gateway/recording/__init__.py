"""MCAP recording of the bus and the observers, and its offline review, replay, export and
recovery.

Topics of a recording (JSON messages with a ``jsonschema`` schema each, so Foxglove plots
every field with no converter):

``/can/<channel>/rx``, ``/can/<channel>/tx``   raw frames, as ROS ``can_msgs/Frame``
``/can/<channel>/decoded/<MESSAGE>``            the DBC message's physical values
``/observer/<corner>``                           force, states, status, innovation, latency
``/gateway/counters``                            the loop's counters, every second

The DBC, the observer file and the effective configuration are attachments; a metadata
record ``damper-gateway`` holds the version, the observer's hash, the bus channel, the
corners, the message names (JSON), the DBC attachment's name, the sample rate and the time
mode (``wall``: bus time; ``sample``: the sample clock, bus time as ``publish_time``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gateway._lazy import lazy_exports
from gateway.errors import RecordingError

if TYPE_CHECKING:
    from gateway.recording.reader import Recording, RecordingSource, read_recordings
    from gateway.recording.writer import McapRecorder, open_recorder

#: imported when first asked for: the writer process (``gateway.recording.sink``) needs
#: none of them, and the reader's imports (the observer, numpy, scipy) would cost it 0.4 s
_WHERE = {
    "Recording": "reader",
    "RecordingSource": "reader",
    "read_recordings": "reader",
    "open_recorder": "writer",
    "McapRecorder": "writer",
}


__getattr__ = lazy_exports(__name__, _WHERE)


__all__ = [
    "McapRecorder",
    "Recording",
    "RecordingError",
    "RecordingSource",
    "open_recorder",
    "read_recordings",
]
