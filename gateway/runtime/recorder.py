"""What the loop records through: the :class:`Recorder` interface, and one that records nothing.

The MCAP recorder (:func:`gateway.recording.open_recorder`) implements it; the runtime never
imports the recording package. The daemon holds a recorder always (:class:`NullRecorder`
when recording is off) and reads :attr:`Recorder.active` once, before its loop: off,
nothing is built for it (no :class:`Step`, no send timestamps), on, its loop reads straight::

    out = gateway.handle(msg, now)
    if out is not None:
        recorder.step(loop.step_record(msg, out, latency_s))   # one sample
    else:
        recorder.frame(msg, "rx")
    ...
    recorder.flush()   # every RECORD_FLUSH_S (10 ms), not once a frame
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np


@dataclass(slots=True)
class Step:
    """One sample as the loop saw it: the accelerometer frame, the force frame it answered
    with, and the estimate behind it."""

    rx: can.Message  #: the accelerometer frame
    tx: can.Message  #: the force frame sent for it
    corner: str
    force_n: float
    status: int  #: :class:`gateway.bus.codec.Status`
    samples: int  #: samples processed so far on this corner
    latency_us: float  #: receive → send
    innovation: np.ndarray  #: measured − predicted accelerations (m/s²)
    states: np.ndarray  #: the observer's state after the step
    #: the accelerometer frame came without a usable receive timestamp (None, NaN, ±inf):
    #: ``rx.timestamp`` is the wall time at receipt
    untimed: bool = False


class Recorder:
    """The interface: every method is the loop's, none may block. This base records nothing.

    Its figures (:attr:`sent`, :attr:`dropped`, :attr:`failed`, :attr:`files`) are read-only
    for the loop; a recorder keeps them as plain attributes or computes them."""

    #: False for a recorder that writes nothing: the loop, which reads it once when it
    #: starts, then skips the work only a recording needs (fixed for a recorder's life)
    active: bool = False

    @property
    def sent(self) -> int:
        """Records handed on."""
        return 0

    @property
    def dropped(self) -> int:
        """Records dropped (the writer fell behind)."""
        return 0

    @property
    def failed(self) -> BaseException | None:
        """The error that stopped the recording, if one did."""
        return None

    @property
    def files(self) -> list[Path]:
        """The files written (complete once :meth:`stop` has returned)."""
        return []

    def step(self, step: Step) -> None:
        """One sample: both frames and the estimate."""

    def frame(self, msg: can.Message, direction: str) -> None:
        """A frame that is not part of a sample (``"rx"`` or ``"tx"``)."""

    def untimed_frame(self, msg: can.Message) -> None:
        """A received frame, not part of a sample, that came without a usable receive
        timestamp (``msg.timestamp`` is the wall time at receipt); a recorder that does not
        mark it records it as any frame."""
        self.frame(msg, "rx")

    def counters(self, record: dict[str, Any], timestamp: float) -> None:
        """The loop's counters (once a second)."""

    def flush(self) -> None:
        """Hand on what is queued, without waiting (the loop calls it every
        ``RECORD_FLUSH_S``: every record since the last call in one write)."""

    def stop(self, timeout: float = 30.0) -> None:
        """Finish: the files are complete (summary, index) when this returns."""


class NullRecorder(Recorder):
    """Recording off: every call does nothing."""
