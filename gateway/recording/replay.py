"""Replay: the observer re-run offline over a recording, and frames back onto a bus.

Both stream: the re-run compares each force frame as soon as both the recorded one and the
re-computed one are there, so memory does not grow with the recording.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import can

from gateway.bus.codec import FrameCodec, NetworkCodec, Status
from gateway.config import Config
from gateway.errors import ExitStatus, RecordingError
from gateway.observer import ObserverFile
from gateway.recording.reader import (
    DEFAULT_MESSAGES,
    Frame,
    Recording,
    RecordingSource,
    Restart,
)
from gateway.recording.review import ALL_CORNERS
from gateway.runtime import Gateway

#: exit status of ``damper-gateway replay`` when force frames differ (2: an error)
EXIT_DIFFER = ExitStatus.CHECK_FAILED


@dataclass
class ReplayResult:
    compared: int  #: pairs of force frames compared
    identical: int
    max_abs_diff_n: float
    worst_index: int  #: force frame of the largest difference (-1: none differs)
    worst_time_s: float
    status_differs: int = 0  #: frames whose Status differs (it depends on the run's clock)
    recorded_only: int = 0  #: recorded force frames the re-run did not produce
    produced_only: int = 0  #: force frames the re-run produced beyond the recorded ones
    truncated: bool = False  #: the recording is unfinished: its last samples are cut
    first_diff_index: int = -1
    stale_frames: int = 0  #: recorded STALE frames (timer, not samples): not compared
    fields_differ: dict[str, int] = field(default_factory=dict)  #: signal → frames
    restarts: int = 0  #: runs of the gateway after the first (each re-run from a fresh start)

    @property
    def differ(self) -> int:
        """Differences: compared pairs that differ, and unmatched frames unless the
        recording was cut (then the re-run's frames past its end are not compared)."""
        extra = self.recorded_only + (0 if self.truncated else self.produced_only)
        return self.compared - self.identical + extra

    @property
    def all_identical(self) -> bool:
        return self.compared > 0 and self.differ == 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "compared": self.compared,
            "identical": self.identical,
            "differ": self.differ,
            "all_identical": self.all_identical,
            "max_abs_diff_n": self.max_abs_diff_n,
            "worst_index": self.worst_index,
            "worst_time_s": self.worst_time_s,
            "first_diff_index": self.first_diff_index,
            "status_differs": self.status_differs,
            "recorded_only": self.recorded_only,
            "produced_only": self.produced_only,
            "truncated": self.truncated,
            "stale_frames": self.stale_frames,
            "fields_differ": self.fields_differ,
            "restarts": self.restarts,
        }


def _recorded_config(meta: object) -> dict[str, Any]:
    """The effective configuration the recording carries (``config.json``), or nothing."""
    data = getattr(meta, "attachments", {}).get("config.json")
    try:
        config = json.loads(data) if data else {}
    except (ValueError, UnicodeDecodeError):
        return {}
    return config if isinstance(config, dict) else {}


def _loop_names(info: dict[str, str]) -> tuple[object, ...]:
    """What a run's metadata says of the frames replay feeds and compares: its corners and
    the names of its accelerometer, duty-cycle and force messages."""
    try:
        m = json.loads(info.get("messages") or "{}")
    except ValueError:
        m = {}
    m = m if isinstance(m, dict) else {}
    return (info.get("corners"), *(m.get(k) for k in ("accel", "duty", "force")))


def rerun(
    rec: RecordingSource | Recording,
    observer: ObserverFile,
    codec: NetworkCodec,
    corners: tuple[str, ...] | None = None,
    messages: dict[str, str] | None = None,
    *,
    session_observer: bool = True,
    session_codec: bool = True,
) -> ReplayResult:
    """Feed the recorded received frames through a fresh gateway (no bus) and compare its
    force frames with the recorded ones, frame by frame: force, deflection, deflection
    velocity and counter must be equal to the last bit of the frame. The Status is counted
    apart: it follows the wall clock of the original run (timeouts), not the samples.

    ``observer`` and ``codec`` re-run the first run; each later run of the gateway (a
    :class:`Restart`) is re-run from its own attachments: its observer file
    (``session_observer``), its DBC (``session_codec``) and its configuration; False keeps
    the ones given (an observer or DBC named on the command line) for every run."""
    meta = rec.source if isinstance(rec, Recording) and rec.source is not None else rec
    messages = messages or getattr(meta, "messages", None) or dict(DEFAULT_MESSAGES)
    run = _Rerun(meta, observer, codec, _corners(meta, codec, corners, messages), messages)
    for f in rec.events():
        if type(f) is Restart:  # another run of the gateway: it started afresh
            run.restart(f, session_observer=session_observer, session_codec=session_codec)
        elif type(f) is Frame:
            run.frame(f)
    truncated = bool(getattr(meta, "unfinished", None) or getattr(rec, "unfinished", None))
    return run.result(truncated)


def _corners(
    meta: object,
    codec: NetworkCodec,
    corners: tuple[str, ...] | None,
    messages: dict[str, str],
) -> tuple[str, ...]:
    """The corners re-run: those given, else the recording's; a trace file does not say:
    every corner the DBC has (those with no frames stay silent)."""
    return tuple(
        corners
        or getattr(meta, "corners", None)
        or tuple(
            c
            for c in ALL_CORNERS
            if all(
                messages[k].format(corner=c) in codec.by_name for k in ("accel", "duty", "force")
            )
        )
        or ("RL",)
    )


class _Rerun:
    """A re-run in progress: the gateway of the current run of the recording, and the
    force frames recorded and re-computed not yet compared."""

    def __init__(
        self,
        meta: object,
        observer: ObserverFile,
        codec: NetworkCodec,
        corners: tuple[str, ...],
        messages: dict[str, str],
    ) -> None:
        self.meta = meta
        self.observer, self.codec = observer, codec
        self.corners, self.messages = corners, messages
        # a lockstep run (logged in sample time) judged its frames by their counters alone
        self.lockstep = getattr(meta, "time_mode", "wall") == "sample"
        self.recorded_config = _recorded_config(meta)
        # a recording that names its run (``session``) was made by a gateway that starts a
        # new duty-cycle sequence after a silence; one made before did not
        first_info = getattr(meta, "metadata", {}).get("damper-gateway", {})
        self.silence_reset = "session" in first_info
        self.names = _loop_names(first_info)  # the first run's
        self.recorded: deque[Frame] = deque()
        self.produced: deque[can.Message] = deque()
        self.r = ReplayResult(0, 0, 0.0, -1, 0.0)
        self.t_start: float | None = None
        self.worst = -1.0
        self.n_recorded = 0
        self._fresh_gateway()

    def _fresh_gateway(self) -> None:
        """The gateway as the run started it (again after each restart of the run)."""
        gw = Gateway(
            Config(
                corners=tuple(self.corners),
                stale_after_s=1e9,
                duty_timeout_s=1e9,
                messages=dict(self.messages),
            ),
            observer=self.observer,
            codec=self.codec,
            arrival_check=not self.lockstep,
        )
        recorded_config = self.recorded_config
        if "stale_after_s" in recorded_config:  # the longest gap bridged follows it
            for corner in gw.corners.values():
                corner.bridge_for(float(recorded_config["stale_after_s"]))
        # a duty-cycle frame after the run's silence started a new sequence: the same here
        silence = recorded_config.get("duty_timeout_s", Config().duty_timeout_s)
        for corner in gw.corners.values():
            corner.new_sequence_after(float(silence) if self.silence_reset else 1e9)
        self.gw = gw
        self.corner_by_id = {corner.force.frame_id: corner for corner in gw.corners.values()}

    def restart(self, f: Restart, *, session_observer: bool, session_codec: bool) -> None:
        """Another run of the gateway: what is not compared yet stays unmatched, and a
        fresh gateway with the run's own observer file, DBC and configuration."""
        r = self.r
        r.recorded_only += len(self.recorded)
        r.produced_only += len(self.produced)
        self.recorded.clear()
        self.produced.clear()
        self.silence_reset = True  # a restart is a run that names its session
        if _loop_names(f.info) != self.names:
            raise RecordingError(
                f"{f.path}: this run of the gateway names its messages or corners "
                "otherwise than the first one's: replay the runs apart"
            )
        if f.attachments:  # the run's own observer file, DBC and configuration
            self.recorded_config = _recorded_config(f)
            self.lockstep = f.info.get("time", "wall") == "sample"
            if session_observer:
                self.observer = f.observer()
            if session_codec:
                self.codec = f.codec()
        self._fresh_gateway()
        r.restarts += 1

    def frame(self, f: Frame) -> None:
        """A recorded frame: a force frame kept for the comparison (a STALE one counted),
        a received one fed to the gateway; then every pair there is compared."""
        if self.t_start is None:
            self.t_start = f.t
        corner = self.corner_by_id.get(f.id)
        if corner is not None and not f.is_extended:
            self._force_frame(f, corner.force)
        elif f.direction == "rx":  # the receive timestamp the loop saw, whatever the log time
            now = f.t if f.wall_t is None else f.wall_t
            msg = can.Message(arbitration_id=f.id, data=f.data, is_extended_id=f.is_extended)
            msg.timestamp = f.rx_timestamp  # type: ignore[assignment]  # None: as the loop saw it
            out = self.gw.handle(msg, now)
            if out is not None:
                self.produced.append(out)
        while self.recorded and self.produced:
            self._compare(self.recorded.popleft(), self.produced.popleft())

    def _force_frame(self, f: Frame, fc: FrameCodec) -> None:
        """A recorded force frame: compared once re-computed, unless the run's timer sent
        it (STALE: it took a counter value)."""
        if len(f.data) != fc.length:
            where = getattr(self.meta, "current", None)
            assert self.t_start is not None
            raise RecordingError(
                f"{where or 'recording'}: force frame {self.n_recorded} "
                f"(t = {f.t - self.t_start:.3f} s): {fc.name} (0x{f.id:X}) has "
                f"{len(f.data)} bytes, the DBC says {fc.length}"
            )
        self.n_recorded += 1
        if fc.decode(f.data)["Status"] != Status.STALE:
            self.recorded.append(f)
        else:
            self.corner_by_id[f.id].force_frame_sent()
            self.r.stale_frames += 1

    def _compare(self, a: Frame, b: can.Message) -> None:
        """A recorded force frame and the re-computed one: the estimate compared to the
        bit, the status apart (it depends on the wall clock of the run)."""
        r = self.r
        i = r.compared
        r.compared += 1
        codec_f = self.corner_by_id[a.id].force
        va, vb = codec_f.decode(a.data), codec_f.decode(b.data)
        r.status_differs += va.pop("Status") != vb.pop("Status")
        va.pop("CRC"), vb.pop("CRC")
        if va == vb and a.id == b.arbitration_id:
            r.identical += 1
            return
        if r.first_diff_index < 0:
            r.first_diff_index = i
        for k in va:
            if va[k] != vb.get(k):
                r.fields_differ[k] = r.fields_differ.get(k, 0) + 1
        d = abs(va["DamperForce"] - vb["DamperForce"])
        if d > self.worst:
            assert self.t_start is not None
            self.worst, r.worst_index, r.max_abs_diff_n = d, i, d
            r.worst_time_s = a.t - self.t_start

    def result(self, truncated: bool) -> ReplayResult:
        """The result, the frames left unmatched counted."""
        r = self.r
        r.recorded_only += len(self.recorded)
        r.produced_only += len(self.produced)
        r.truncated = truncated
        return r


def format_result(r: ReplayResult, observer: ObserverFile) -> str:
    obs = f"(observer {observer.method} {observer.sha256[:12]})"
    notes = []
    if r.restarts:
        notes.append(f"{r.restarts + 1} runs of the gateway, each re-run from a fresh start")
    if r.status_differs:
        notes.append(f"{r.status_differs} with another status (timeouts follow the run's clock)")
    if r.truncated and r.produced_only:
        notes.append(
            f"the recording is cut: {r.produced_only} re-computed frame(s) past its "
            "end not compared"
        )
    if r.all_identical:
        return (
            f"identical: {r.identical} of {r.compared} force frames, bit for bit {obs}"
            + "".join(f"; {n}" for n in notes)
        )
    if r.compared == 0:
        return f"nothing to compare: no force frames in the recording {obs}"
    total = r.compared + r.recorded_only + (0 if r.truncated else r.produced_only)
    parts = [f"{r.differ} of {total} force frames differ"]
    if r.worst_index >= 0:
        parts.append(
            f"largest force difference {r.max_abs_diff_n:.4g} N at frame "
            f"{r.worst_index} (t = {r.worst_time_s:.3f} s); first at frame "
            f"{r.first_diff_index}; differing: "
            + ", ".join(f"{k} {n}" for k, n in sorted(r.fields_differ.items()))
        )
    if r.recorded_only:
        parts.append(f"{r.recorded_only} recorded force frame(s) with no re-computed one")
    if r.produced_only and not r.truncated:
        parts.append(f"{r.produced_only} re-computed force frame(s) not in the recording")
    return "; ".join(parts + notes) + f" {obs}"


def to_bus(rec: RecordingSource | Recording, bus: can.BusABC, *, speed: float = 1.0) -> int:
    """Send the recorded received frames with their original timing, like ``canplayer``:
    an absolute schedule on the monotonic clock, never ``sleep(Δt)``."""
    n = 0
    t0 = first = 0.0
    anchor = True
    for f in rec.events():
        if type(f) is Restart:  # the next run follows at once, not after the pause between runs
            anchor = True
            continue
        if type(f) is not Frame or f.direction != "rx":
            continue
        if anchor:
            t0, first, anchor = time.monotonic(), f.t, False
        delay = t0 + (f.t - first) / speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        bus.send(
            can.Message(
                arbitration_id=f.id,
                data=f.data,
                is_extended_id=f.is_extended,
                is_fd=f.is_fd,
                bitrate_switch=f.brs,
            )
        )
        n += 1
    return n
