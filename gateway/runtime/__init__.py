"""The vehicle loop: the gateway (bus -> corners -> bus), the compiled frame path, the
sensor plausibility rules and the service manager's notifications.

``gateway.runtime.gateway``   :class:`Gateway`: the bus, the dispatch by frame ID, the loop
``gateway.runtime.corner``    :class:`Corner`: one wheel's frames, observer and force frame
``gateway.runtime.health``    the counters, the HEALTH frame, the status line, fault logging
``gateway.runtime.fastpath``  the compiled path of the plain accelerometer frame
``gateway.runtime.recorder``  the loop's recording hook (:class:`Recorder`, :class:`Step`)

The names below are imported when first asked for: the recording's writer process imports
``gateway.runtime.recorder`` alone, and importing a submodule runs this module first.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gateway._lazy import lazy_exports

if TYPE_CHECKING:
    from gateway.runtime.corner import CLOCK_BACK_FRAMES, Corner
    from gateway.runtime.gateway import RECORD_FLUSH_S, REOPEN_AFTER_S, Gateway
    from gateway.runtime.health import Counters
    from gateway.runtime.notify import Notifier
    from gateway.runtime.recorder import NullRecorder, Recorder, Step

_WHERE = {
    "CLOCK_BACK_FRAMES": "corner",
    "Corner": "corner",
    "Counters": "health",
    "Gateway": "gateway",
    "RECORD_FLUSH_S": "gateway",
    "REOPEN_AFTER_S": "gateway",
    "Notifier": "notify",
    "NullRecorder": "recorder",
    "Recorder": "recorder",
    "Step": "recorder",
}


__getattr__ = lazy_exports(__name__, _WHERE)


__all__ = [
    "CLOCK_BACK_FRAMES",
    "RECORD_FLUSH_S",
    "REOPEN_AFTER_S",
    "Corner",
    "Counters",
    "Gateway",
    "Notifier",
    "NullRecorder",
    "Recorder",
    "Step",
]
