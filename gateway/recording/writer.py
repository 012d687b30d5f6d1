"""The MCAP recorder: the loop packs records into a pipe, a writer process writes the file.

The loop's side (:class:`McapRecorder`) packs each sample (both frames and the estimate)
into a few bytes and writes them to a non-blocking pipe: it never waits on the disk, and
the writer's JSON encoding and compression do not share the loop's interpreter lock. A
full pipe drops the record and counts it. The writer process
(``python -m gateway.recording.sink``) decodes, serialises and writes; every
``flush_interval_s`` it closes the chunk in progress and flushes the file, so a ``kill -9``
of the writer loses at most that much, and the file reads back without its summary
(``damper-gateway recover`` rewrites it finished).

Stops: the writer ignores SIGINT, SIGTERM and SIGHUP (a Ctrl-C or a hang-up to the
terminal's process group, or ``systemctl stop`` signalling the whole control group, reaches
it too) and finishes the file with summary and index when its pipe closes: when the loop
stops (SIGTERM, SIGINT, SIGHUP) or dies.
If writing fails (disk full, file-size limit) the writer logs one error, keeps reading the
pipe and resumes into a new file when it can (:mod:`gateway.recording.sink`); a writer that
has gone (killed) is one logged error here, ``failed`` set, and estimation goes on. Files
rotate by size and by duration; the retention limits (``keep_bytes``, ``keep_files``,
``min_free_bytes``) delete the oldest finished recordings (:mod:`gateway.recording.retention`).

Time: ``time_mode="wall"`` logs each frame at its bus timestamp; ``"sample"`` (lockstep runs,
where the emulator is the clock) logs it at the sample clock ``t₀ + k/f_s``, ``k`` counted by
the accelerometer frames' E2E counters, with the wall time kept as ``publish_time``.

The pipe's record layout: :mod:`gateway.recording.records`.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import json
import logging
import os
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import can
import numpy as np

from gateway._version import __version__
from gateway.errors import RecordingError
from gateway.recording import records as pipe
from gateway.runtime.recorder import NullRecorder, Recorder, Step

if TYPE_CHECKING:
    from gateway.bus.codec import NetworkCodec
    from gateway.config import Config
    from gateway.observer import ObserverFile

log = logging.getLogger(__name__)

TIME_MODES = ("wall", "sample")

#: the writer process: SIGINT, SIGTERM and SIGHUP ignored before anything is imported, and
#: SIGXFSZ (a file-size limit: the write fails with EFBIG instead of killing the writer)
SINK_COMMAND = (
    "import signal as s\n"
    "s.signal(s.SIGINT, s.SIG_IGN)\n"
    "s.signal(s.SIGTERM, s.SIG_IGN)\n"
    "s.signal(s.SIGHUP, s.SIG_IGN)\n"
    "s.signal(s.SIGXFSZ, s.SIG_IGN)\n"
    "from gateway.recording.sink import main\n"
    "raise SystemExit(main())"
)


def recording_directory(directory: str | Path) -> Path:
    """``directory``, created if need be, where recordings can be written; RecordingError
    saying why not (checked by ``run`` before any work, and by the recorder)."""
    path = Path(directory)
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK | os.X_OK):
            raise PermissionError(13, "not writable")
    except FileExistsError:
        raise RecordingError(f"{path}: cannot record there: not a directory") from None
    except OSError as err:
        raise RecordingError(f"{path}: cannot record there: {err.strerror or err}") from None
    return path


class McapRecorder(can.Listener, Recorder):
    """The loop's side: packs records and hands them to the writer process, never waiting."""

    active = True
    sent: int = 0
    dropped: int = 0
    failed: BaseException | None = None

    def __init__(
        self,
        directory: str | Path,
        *,
        channel: str = "can0",
        attachments: dict[str, tuple[str, bytes]] | None = None,
        metadata: dict[str, Any] | None = None,
        corners: tuple[str, ...] = ("RL",),
        state_names: tuple[str, ...] = (),
        flush_interval_s: float = 0.25,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        prefix: str = "damper-gateway",
        time_mode: str = "wall",
        sample_rate_hz: float = 1000.0,
        keep_bytes: int | None = None,
        keep_files: int | None = None,
        min_free_bytes: int | None = None,
    ) -> None:
        if time_mode not in TIME_MODES:
            raise ValueError(f"time_mode {time_mode!r}: expected one of {', '.join(TIME_MODES)}")
        self.directory = recording_directory(directory)
        self.corners = {c: i for i, c in enumerate(corners)}
        self._files: list[Path] = []
        self._buf = bytearray()
        self._pending = 0
        self._skip = 0  # _buf's first record boundary (a record partly in the pipe before it)
        read_end, self._fd = os.pipe()
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-c", SINK_COMMAND], stdin=read_end, stdout=subprocess.PIPE
            )
        finally:
            os.close(read_end)
        with contextlib.suppress(OSError):  # not Linux, or above the pipe-max-size limit
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, pipe.PIPE_BYTES)
        header = {
            "directory": str(self.directory),
            "channel": channel,
            "prefix": prefix,
            "flush_interval_s": flush_interval_s,
            "rotate_bytes": rotate_bytes,
            "rotate_s": rotate_s,
            "keep_bytes": keep_bytes,
            "keep_files": keep_files,
            "min_free_bytes": min_free_bytes,
            "corners": list(corners),
            "state_names": list(state_names),
            "time_mode": time_mode,
            "sample_rate_hz": float(sample_rate_hz),
            "metadata": {
                "version": __version__,
                "channel": channel,
                "corners": ",".join(corners),
                "time": time_mode,
                "sample_rate_hz": repr(float(sample_rate_hz)),
                **{k: str(v) for k, v in (metadata or {}).items()},
            },
            "attachments": {
                n: [mt, base64.b64encode(d).decode()] for n, (mt, d) in (attachments or {}).items()
            },
        }
        data = pipe.record(pipe.HEADER, pipe.pack_header(header))
        while data:  # blocking, once
            data = data[os.write(self._fd, data) :]
        os.set_blocking(self._fd, False)

    @classmethod
    def for_gateway(
        cls,
        config: Config,
        codec: NetworkCodec,
        observer_file: ObserverFile,
        *,
        time_mode: str | None = None,
    ) -> McapRecorder:
        """A recorder for the daemon: DBC, observer file and effective configuration attached;
        the message names, corners and sample rate in the metadata. ``time_mode`` defaults to
        ``config.record_time`` when the configuration has it, else ``"wall"``."""
        import dataclasses

        effective = {
            k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(config).items()
        }
        time_mode = time_mode or getattr(config, "record_time", None) or "wall"
        dbc_name = Path(codec.path).name if codec.path else "network.dbc"
        return cls(
            cast(Path, config.record_dir),  # called only when the daemon records
            channel=str(config.bus.channel),
            corners=config.corners,
            state_names=observer_file.state_names,
            attachments={
                dbc_name: (
                    "text/plain",
                    codec.text.encode() if codec.text else Path(codec.path).read_bytes(),
                ),
                "observer.json": (
                    "application/json",
                    json.dumps(observer_file.to_dict(), indent=1).encode(),
                ),
                "config.json": (
                    "application/json",
                    json.dumps(effective, indent=1, default=str).encode(),
                ),
            },
            metadata={
                "observer_sha256": observer_file.sha256,
                "observer_method": observer_file.method,
                "dbc": dbc_name,
                "messages": json.dumps(dict(config.messages), sort_keys=True),
            },
            flush_interval_s=config.record_flush_s,
            rotate_bytes=int(config.record_rotate_mb * 2**20) if config.record_rotate_mb else None,
            rotate_s=config.record_rotate_s,
            time_mode=time_mode,
            sample_rate_hz=observer_file.sample_rate_hz,
            keep_bytes=_mib(getattr(config, "record_keep_mb", None)),
            keep_files=getattr(config, "record_keep_files", None),
            min_free_bytes=_mib(getattr(config, "record_min_free_mb", None)),
        )

    # the loop calls these; each appends to a buffer, then one non-blocking write
    @staticmethod
    def _pack_frame(msg: can.Message, untimed: bool = False) -> bytes:
        return pipe.pack_frame(
            msg.timestamp,
            msg.arbitration_id,
            pipe.frame_flags(
                msg.is_extended_id,
                msg.is_remote_frame,
                msg.is_error_frame,
                msg.is_fd,
                msg.bitrate_switch,
            )
            | pipe.F_UNTIMED * untimed,
            bytes(msg.data),
        )

    def frame(self, msg: can.Message, direction: str) -> None:
        self._push(pipe.RX if direction == "rx" else pipe.TX, self._pack_frame(msg))

    def untimed_frame(self, msg: can.Message) -> None:
        self._push(pipe.RX, self._pack_frame(msg, untimed=True))

    def step(self, step: Step | can.Message, *args: Any) -> None:
        """One sample in one record (standard-ID data frames, classic or CAN FD; the loop's
        hot path): the accelerometer frame, the force frame and the estimate, in one call.

        Takes a :class:`Step`; the nine positional arguments of earlier versions
        (``rx, tx, corner, force, status, samples, latency_us, innovation, states``) still work.
        """
        s = step if isinstance(step, Step) else Step(step, *args)
        rx, tx = s.rx, s.tx
        payload = pipe.pack_step(
            rx.timestamp,
            rx.arbitration_id,
            pipe.F_FD * rx.is_fd
            | pipe.F_BRS * (rx.is_fd and rx.bitrate_switch)
            | pipe.F_UNTIMED * s.untimed,
            rx.data,
            tx.timestamp,
            tx.arbitration_id,
            pipe.F_FD * tx.is_fd | pipe.F_BRS * (tx.is_fd and tx.bitrate_switch),
            tx.data,
            self.corners[s.corner],
            s.status,
            s.samples,
            s.latency_us,
            s.force_n,
            np.asarray(s.innovation, dtype=np.float64).tobytes(),
            np.asarray(s.states, dtype=np.float64).tobytes(),
        )
        self._push(pipe.STEP, payload)

    def on_message_received(self, msg: can.Message) -> None:  # python-can Listener
        self.frame(msg, "rx")

    def counters(self, record: dict[str, Any], timestamp: float) -> None:
        self._push(pipe.COUNTERS, pipe.pack_counters(timestamp, record))

    def _push(self, kind: int, payload: bytes) -> None:
        """Queue one record; :meth:`flush` hands the queue to the pipe."""
        if self.failed is None:
            self._buf += pipe.RECORD.pack(kind, len(payload))
            self._buf += payload
            self._pending += 1

    def flush(self) -> None:
        """One non-blocking write of what is queued (the loop calls it every 10 ms)."""
        if not self._buf or self.failed is not None:
            return
        try:
            n = os.write(self._fd, self._buf)
        except BlockingIOError:
            n = 0
        except OSError as err:  # EPIPE: the writer has gone
            self.failed = err
            self._writer_gone(err)
            return
        if n:
            # a partial write keeps the rest in order (the walk to the next record boundary
            # only then: the pipe was nearly full)
            self._skip = (
                pipe.boundary_after(self._buf, self._skip, n) - n if n < len(self._buf) else 0
            )
            del self._buf[:n]
            self.sent += self._pending
            self._pending = 0
        elif len(self._buf) > pipe.PIPE_BYTES:  # the writer is far behind: drop the queue,
            self.dropped += self._pending  # all but the end of a record begun in the pipe
            self._pending = 0
            del self._buf[self._skip :]

    def _writer_gone(self, err: OSError) -> None:
        """Say once that the writer has gone: an error when it was killed (a signal, or
        still exiting), a debug line when it exited by itself (it logged why)."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=0.05)  # its pipe closes just before it exits
        status = self.process.returncode
        level = logging.DEBUG if status is not None and status > 0 else logging.ERROR
        log.log(
            level,
            "recording stopped: the writer process is gone (%s%s); estimation goes on",
            os.strerror(err.errno) if err.errno else err,
            "" if status is None else f", exit status {status}",
        )

    @property
    def files(self) -> list[Path]:
        """The files written, in order (known once :meth:`stop` has returned)."""
        return self._files

    def stop(self, timeout: float = 30.0) -> None:
        """Close the pipe; the writer drains it and finishes the file (summary, index)."""
        if self._fd < 0:
            return
        if self._buf and self.failed is None:
            os.set_blocking(self._fd, True)
            try:
                while self._buf:
                    del self._buf[: os.write(self._fd, self._buf)]
            except OSError:
                pass
        os.close(self._fd)
        self._fd = -1
        try:
            out, _ = self.process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            out, _ = self.process.communicate()
        self._files = [Path(line) for line in out.decode().split("\n") if line]
        if self.process.returncode != 0 and self.failed is None:
            self.failed = RuntimeError(
                f"the MCAP writer exited with status {self.process.returncode}"
            )


def _mib(mb: float | None) -> int | None:
    return None if mb is None else int(mb * 2**20)


def open_recorder(
    config: Any,
    codec: Any = None,
    observer_file: Any = None,
    *,
    time_mode: str | None = None,
) -> Recorder:
    """The gateway's recorder for ``config``: an MCAP recorder when ``config.record_dir`` is
    set, else a :class:`~gateway.runtime.recorder.NullRecorder`. ``codec`` and
    ``observer_file`` default to the configuration's DBC and observer file."""
    if getattr(config, "record_dir", None) is None:
        return NullRecorder()
    if codec is None:
        from gateway.bus.codec import NetworkCodec

        codec = NetworkCodec(config.dbc)
    if observer_file is None:
        from gateway.observer import ObserverFile

        observer_file = ObserverFile.load(config.observer)
    return McapRecorder.for_gateway(config, codec, observer_file, time_mode=time_mode)
