"""The MCAP writer process: pipe records in (from :mod:`gateway.recording.writer`), files out.

Run as ``python -m gateway.recording.sink`` with the pipe on standard input; prints the path
of each file it starts on standard output. See :mod:`gateway.recording.writer`.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import struct
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import BinaryIO

from mcap.writer import CompressionType, Writer

from gateway import __version__
from gateway.codec import NetworkCodec, Status
from gateway.recording.writer import (_EST_HEAD, _F_ERROR, _F_EXT, _F_FD, _F_REMOTE, _FRAME,
                                      _REC, _STEP_HEAD, COUNTERS, ESTIMATE, RX, STEP, TX)

log = logging.getLogger("gateway.recording")

FRAME_SCHEMA = {
    "title": "can_msgs/Frame", "type": "object",
    "description": "A CAN frame, as ROS can_msgs/Frame; data is base64",
    "properties": {
        "id": {"type": "integer"}, "is_extended": {"type": "boolean"},
        "is_remote": {"type": "boolean"}, "is_error": {"type": "boolean"},
        "is_fd": {"type": "boolean"}, "dlc": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"}},
}
STATUS_NAMES = tuple(s.name for s in Status)


def observer_schema(state_names: list[str]) -> dict:
    return {"title": "damper_gateway/Estimate", "type": "object", "properties": {
        "corner": {"type": "string"}, "force_n": {"type": "number"},
        "status": {"type": "string"}, "status_code": {"type": "integer"},
        "states": {"type": "object", "properties": {n: {"type": "number"} for n in state_names}},
        "innovation_mps2": {"type": "array", "items": {"type": "number"}},
        "latency_us": {"type": "number"}, "samples": {"type": "integer"}}}


class McapSink:
    """The writer process: pipe records in, MCAP files out."""

    def __init__(self, header: dict) -> None:
        self.h = header
        self.directory = Path(header["directory"])
        self.channel = header["channel"]
        self.attachments = {n: (mt, base64.b64decode(d)) for n, (mt, d) in header["attachments"].items()}
        dbc = self.attachments.get("damper_bench.dbc")
        self.codec = NetworkCodec("damper_bench.dbc", text=dbc[1].decode()) if dbc else NetworkCodec()
        self.corners = header["corners"]
        self.state_names = header["state_names"]
        self.files: list[Path] = []
        self.writer = None
        self.fh: BinaryIO | None = None
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}

    def open(self) -> None:
        stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
        path = self.directory / f"{self.h['prefix']}-{stamp}-{len(self.files):03d}.mcap"
        self.fh = open(path, "wb")
        self.writer = Writer(self.fh, compression=CompressionType.ZSTD, chunk_size=512 * 1024)
        self.writer.start(profile="", library=f"damper-gateway {__version__}")
        self.channels.clear()
        self.schemas.clear()
        now = time.time_ns()
        for name, (media_type, data) in self.attachments.items():
            self.writer.add_attachment(create_time=now, log_time=now, name=name,
                                       media_type=media_type, data=data)
        self.writer.add_metadata("damper-gateway", self.h["metadata"])
        self.files.append(path)
        self.opened_at = time.monotonic()
        print(path, flush=True)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.finish()
            self.fh.close()
            self.writer, self.fh = None, None

    def _channel(self, topic: str, schema_name: str, schema: dict) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            sid = self.schemas.get(schema_name)
            if sid is None:
                sid = self.writer.register_schema(schema_name, "jsonschema", json.dumps(schema).encode())
                self.schemas[schema_name] = sid
            cid = self.writer.register_channel(topic, "json", sid)
            self.channels[topic] = cid
        return cid

    def write(self, topic: str, schema_name: str, schema: dict, payload: dict, t_ns: int) -> None:
        self.writer.add_message(self._channel(topic, schema_name, schema), log_time=t_ns,
                                publish_time=t_ns,
                                data=json.dumps(payload, separators=(",", ":")).encode())

    def record(self, kind: int, payload: bytes) -> None:
        if kind == STEP:
            (t_rx, id_rx, n_rx, t_tx, id_tx, n_tx, corner, status, samples, latency,
             force) = _STEP_HEAD.unpack_from(payload)
            o = _STEP_HEAD.size
            self.record(RX, _FRAME.pack(t_rx, id_rx, 0, n_rx) + payload[o:o + n_rx])
            self.record(TX, _FRAME.pack(t_tx, id_tx, 0, n_tx) + payload[o + n_rx:o + n_rx + n_tx])
            self.record(ESTIMATE, _EST_HEAD.pack(t_rx, corner, status, samples, latency, force)
                        + payload[o + n_rx + n_tx:])
        elif kind in (RX, TX):
            ts, ident, flags, dlc = _FRAME.unpack_from(payload)
            data = payload[_FRAME.size:_FRAME.size + dlc]
            t_ns = int(ts * 1e9)
            self.write(f"/can/{self.channel}/{'rx' if kind == RX else 'tx'}", "can_msgs/Frame",
                       FRAME_SCHEMA, {"id": ident, "is_extended": bool(flags & _F_EXT),
                                      "is_remote": bool(flags & _F_REMOTE),
                                      "is_error": bool(flags & _F_ERROR),
                                      "is_fd": bool(flags & _F_FD), "dlc": dlc,
                                      "data": base64.b64encode(data).decode()}, t_ns)
            codec = self.codec.by_id.get(ident)
            if codec is not None and not flags & _F_EXT and len(data) == codec.length:
                values = codec.decode(data)
                self.write(f"/can/{self.channel}/decoded/{codec.name}", codec.name,
                           {"type": "object", "properties": {k: {"type": "number"} for k in values}},
                           values, t_ns)
        elif kind == ESTIMATE:
            ts, corner, status, samples, latency, force = _EST_HEAD.unpack_from(payload)
            rest = struct.unpack_from(f"<{(len(payload) - _EST_HEAD.size) // 8}d", payload, _EST_HEAD.size)
            name = self.corners[corner]
            self.write(f"/observer/{name}", "damper_gateway/Estimate", observer_schema(self.state_names), {
                "corner": name, "force_n": force, "status": STATUS_NAMES[status],
                "status_code": status, "states": dict(zip(self.state_names, rest[2:])),
                "innovation_mps2": list(rest[:2]), "latency_us": latency, "samples": samples},
                int(ts * 1e9))
        elif kind == COUNTERS:
            (ts,) = struct.unpack_from("<d", payload)
            self.write("/gateway/counters", "damper_gateway/Counters", {"type": "object"},
                       json.loads(payload[8:]), int(ts * 1e9))

    def due_rotation(self) -> bool:
        if self.h["rotate_s"] and time.monotonic() - self.opened_at >= self.h["rotate_s"]:
            return True
        return bool(self.h["rotate_bytes"]) and self.fh.tell() >= self.h["rotate_bytes"]


#: The writer sleeps between reads instead of waiting on the pipe: a waiting reader would be
#: woken by every write, and the scheduler may run it on the loop's own core.
POLL_S = 0.05


def main() -> int:
    """Read records from stdin until EOF, then finish the file."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    fd = sys.stdin.fileno()
    buf = bytearray()
    sink = None
    eof = False
    try:
        while not eof:
            eof = _read_available(fd, buf, block=sink is None)
            pos = 0
            while len(buf) - pos >= _REC.size:
                kind, n = _REC.unpack_from(buf, pos)
                if len(buf) - pos - _REC.size < n:
                    break
                payload = bytes(buf[pos + _REC.size:pos + _REC.size + n])
                pos += _REC.size + n
                if sink is None:
                    sink = McapSink(json.loads(payload))
                    sink.open()
                    next_flush = time.monotonic() + float(sink.h["flush_interval_s"])
                else:
                    sink.record(kind, payload)
            del buf[:pos]
            if sink is None:
                continue
            now = time.monotonic()
            if now >= next_flush or eof:
                sink.writer.flush()
                next_flush = now + float(sink.h["flush_interval_s"])
                if sink.due_rotation() and not eof:
                    sink.close()
                    sink.open()
            if not eof:
                time.sleep(POLL_S)
        if sink is not None:
            sink.close()
    except OSError as err:
        log.error("recording stopped: %s", os.strerror(err.errno) if err.errno else err)
        return 1
    return 0


def _read_available(fd: int, buf: bytearray, *, block: bool) -> bool:
    """Append what the pipe holds to ``buf``; True at end of file."""
    os.set_blocking(fd, block)
    while True:
        try:
            chunk = os.read(fd, 1 << 20)
        except BlockingIOError:
            return False
        if not chunk:
            return True
        buf += chunk
        if block:
            return False
        os.set_blocking(fd, False)


if __name__ == "__main__":
    sys.exit(main())
