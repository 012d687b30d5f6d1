"""The MCAP recorder: the loop packs records into a pipe, a writer process writes the file.

The loop's side (:class:`McapRecorder`) packs each sample (both frames and the estimate)
into a few bytes and writes them to a non-blocking pipe: it never waits on the disk, and
the writer's JSON encoding and compression do not share the loop's interpreter lock. A
full pipe drops the record and counts it. The writer process
(``python -m gateway.recording.sink``) decodes, serialises and writes; every
``flush_interval_s`` it closes the chunk in progress and flushes the file, so a ``kill -9``
of the writer loses at most that much, and the file reads back without its summary. When the loop closes the pipe (stop,
SIGTERM, or the daemon dying), the writer drains it and finishes the file with summary and
index. If writing fails (disk full, file-size limit) the writer exits with one logged
error; the loop sees the broken pipe, sets ``failed`` and goes on estimating. Files rotate
by size and by duration.

Pipe records: ``kind (1 byte) | length (4 bytes, little endian) | payload``; the writer
process is :mod:`gateway.recording.sink`.
"""

from __future__ import annotations

import base64
import fcntl
import json
import logging
import os
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import numpy as np

if sys.byteorder != "little":  # pragma: no cover - the pipe carries native float64
    raise ImportError("gateway.recording needs a little-endian machine")

from gateway import __version__

log = logging.getLogger(__name__)

HEADER, RX, TX, ESTIMATE, COUNTERS, STEP = range(6)
_REC = struct.Struct("<BI")
_FRAME = struct.Struct("<dIBB")           # timestamp, id, flags, dlc; then the data bytes
_EST_HEAD = struct.Struct("<dBBIdd")      # timestamp, corner, status, samples, latency µs, force
#: rx timestamp, id, length; tx timestamp, id, length; corner, status, samples, latency, force;
#: then the rx data, the tx data, the innovation and the states (float64, native = little endian)
_STEP_HEAD = struct.Struct("<dIBdIBBBIdd")
_F_EXT, _F_REMOTE, _F_ERROR, _F_FD = 1, 2, 4, 8
PIPE_BYTES = 1 << 20

class McapRecorder(can.Listener):
    """The loop's side: packs records and hands them to the writer process, never waiting."""

    def __init__(self, directory: str | Path, *, channel: str = "can0",
                 attachments: dict[str, tuple[str, bytes]] | None = None,
                 metadata: dict[str, Any] | None = None, corners: tuple[str, ...] = ("RL",),
                 state_names: tuple[str, ...] = (), flush_interval_s: float = 0.25,
                 rotate_bytes: int | None = None, rotate_s: float | None = None,
                 prefix: str = "damper-gateway") -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.corners = {c: i for i, c in enumerate(corners)}
        self.dropped = 0
        self.sent = 0
        self.failed: BaseException | None = None
        self._buf = bytearray()
        self._pending = 0
        read_end, self._fd = os.pipe()
        try:
            self.process = subprocess.Popen([sys.executable, "-m", "gateway.recording.sink"],
                                            stdin=read_end, stdout=subprocess.PIPE)
        finally:
            os.close(read_end)
        try:
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        except OSError:                      # not Linux, or above the pipe-max-size limit
            pass
        header = {"directory": str(self.directory), "channel": channel, "prefix": prefix,
                  "flush_interval_s": flush_interval_s, "rotate_bytes": rotate_bytes,
                  "rotate_s": rotate_s, "corners": list(corners), "state_names": list(state_names),
                  "metadata": {"version": __version__, "channel": channel,
                               **{k: str(v) for k, v in (metadata or {}).items()}},
                  "attachments": {n: [mt, base64.b64encode(d).decode()]
                                  for n, (mt, d) in (attachments or {}).items()}}
        body = json.dumps(header).encode()
        data = _REC.pack(HEADER, len(body)) + body
        while data:                                   # blocking, once
            data = data[os.write(self._fd, data):]
        os.set_blocking(self._fd, False)
        self.files: list[Path] = []       #: the files written, known once stopped

    @classmethod
    def for_gateway(cls, config, codec, spec) -> McapRecorder:
        """A recorder for the daemon: DBC, observer file and effective configuration attached."""
        import dataclasses
        effective = {k: (str(v) if isinstance(v, Path) else v)
                     for k, v in dataclasses.asdict(config).items()}
        return cls(config.record_dir, channel=str(config.bus.channel), corners=config.corners,
                   state_names=spec.state_names,
                   attachments={
                       "damper_bench.dbc": ("text/plain", codec.text.encode() if codec.text
                                            else Path(codec.path).read_bytes()),
                       "observer.json": ("application/json",
                                         json.dumps(spec.to_dict(), indent=1).encode()),
                       "config.json": ("application/json",
                                       json.dumps(effective, indent=1, default=str).encode())},
                   metadata={"observer_sha256": spec.sha256, "observer_method": spec.method,
                             "sample_rate_hz": spec.sample_rate_hz,
                             "corners": ",".join(config.corners)},
                   flush_interval_s=config.record_flush_s,
                   rotate_bytes=int(config.record_rotate_mb * 2 ** 20) if config.record_rotate_mb else None,
                   rotate_s=config.record_rotate_s)

    # the loop calls these; each appends to a buffer, then one non-blocking write
    @staticmethod
    def _pack_frame(msg: can.Message) -> bytes:
        data = bytes(msg.data)
        flags = (_F_EXT * msg.is_extended_id) | (_F_REMOTE * msg.is_remote_frame) \
            | (_F_ERROR * msg.is_error_frame) | (_F_FD * msg.is_fd)
        return _FRAME.pack(msg.timestamp, msg.arbitration_id, flags, len(data)) + data

    def frame(self, msg: can.Message, direction: str) -> None:
        self._push(RX if direction == "rx" else TX, self._pack_frame(msg))

    def step(self, rx: can.Message, tx: can.Message, corner: str, force: float, status: int,
             samples: int, latency_us: float, innovation: np.ndarray, states: np.ndarray) -> None:
        """One sample in one record (standard-ID data frames, the loop's hot path): the
        accelerometer frame, the force frame and the estimate, packed in one call."""
        rxd, txd = rx.data, tx.data
        payload = _STEP_HEAD.pack(rx.timestamp, rx.arbitration_id, len(rxd), tx.timestamp,
                                  tx.arbitration_id, len(txd), self.corners[corner], status,
                                  samples, latency_us, force)
        payload += rxd
        payload += txd
        payload += innovation.tobytes()
        payload += states.tobytes()
        self._push(STEP, payload)

    def on_message_received(self, msg: can.Message) -> None:   # python-can Listener
        self.frame(msg, "rx")

    def counters(self, record: dict[str, Any], timestamp: float) -> None:
        self._push(COUNTERS, struct.pack("<d", timestamp) + json.dumps(record).encode())

    def _push(self, kind: int, payload: bytes) -> None:
        """Queue one record; :meth:`flush` hands the queue to the pipe."""
        if self.failed is None:
            self._buf += _REC.pack(kind, len(payload))
            self._buf += payload
            self._pending += 1

    def flush(self) -> None:
        """One non-blocking write of what is queued (the loop calls it once per frame)."""
        if not self._buf or self.failed is not None:
            return
        try:
            n = os.write(self._fd, self._buf)
        except BlockingIOError:
            n = 0
        except OSError as err:                       # EPIPE: the writer has gone
            self.failed = err
            log.error("recording stopped: the writer process is gone (%s); estimation goes on",
                      os.strerror(err.errno) if err.errno else err)
            return
        if n:
            del self._buf[:n]                        # a partial write keeps the rest in order
            self.sent += self._pending
            self._pending = 0
        elif len(self._buf) > PIPE_BYTES:            # the writer is far behind: drop the queue
            self.dropped += self._pending
            self._pending = 0
            self._buf.clear()

    def stop(self, timeout: float = 30.0) -> None:
        """Close the pipe; the writer drains it and finishes the file (summary, index)."""
        if self._fd < 0:
            return
        if self._buf and self.failed is None:
            os.set_blocking(self._fd, True)
            try:
                while self._buf:
                    del self._buf[:os.write(self._fd, self._buf)]
            except OSError:
                pass
        os.close(self._fd)
        self._fd = -1
        try:
            out, _ = self.process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            out, _ = self.process.communicate()
        self.files = [Path(line) for line in out.decode().split("\n") if line]
        if self.process.returncode != 0 and self.failed is None:
            self.failed = RuntimeError(f"the MCAP writer exited with status {self.process.returncode}")
