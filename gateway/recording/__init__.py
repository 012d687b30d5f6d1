"""MCAP recording of the bus and the observers, and its offline review, replay and export.

Topics of a recording (JSON messages with a ``jsonschema`` schema each, so Foxglove plots
every field with no converter):

``/can/<channel>/rx``, ``/can/<channel>/tx``   raw frames, as ROS ``can_msgs/Frame``
``/can/<channel>/decoded/<MESSAGE>``            the DBC message's physical values
``/observer/<corner>``                           force, states, status, innovation, latency
``/gateway/counters``                            the loop's counters, every second

The DBC, the observer file and the effective configuration are attachments; a metadata
record ``damper-gateway`` holds the version, the observer's hash and the bus channel.
"""

from gateway.recording.reader import Recording, RecordingError, read_recordings
from gateway.recording.writer import McapRecorder

__all__ = ["McapRecorder", "Recording", "RecordingError", "read_recordings"]
