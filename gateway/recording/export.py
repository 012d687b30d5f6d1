"""Export of the recorded frames: a can-utils candump log, or python-can's BLF / ASC."""

from __future__ import annotations

from pathlib import Path

import can

from gateway.errors import DamperGatewayError
from gateway.recording.reader import Recording


def export(rec: Recording, path: str | Path, *, channel: str | None = None) -> int:
    """Write every recorded frame, received and sent, in time order; the format follows
    the extension: ``.log`` candump (``(t) vcan0 102#…``), ``.blf``, ``.asc`` via can.Logger."""
    path = Path(path)
    channel = channel or rec.channel
    suffix = path.suffix.lower()
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    try:
        if suffix == ".log":
            with open(tmp, "w", encoding="ascii") as fh:
                for f in rec.frames:
                    ident = f"{f.id:08X}" if f.is_extended else f"{f.id:03X}"
                    fh.write(f"({f.t:.6f}) {channel} {ident}#{f.data.hex().upper()}\n")
        elif suffix in (".blf", ".asc"):
            with can.Logger(str(tmp)) as logger:
                for f in rec.frames:
                    logger.on_message_received(can.Message(
                        timestamp=f.t, arbitration_id=f.id, data=f.data,
                        is_extended_id=f.is_extended, is_rx=f.direction == "rx", channel=channel))
        else:
            raise DamperGatewayError(f"{path}: unknown export format {suffix!r} "
                                     "(expected .log, .blf or .asc)")
        tmp.replace(path)
    except OSError as err:
        raise DamperGatewayError(f"{path}: cannot write: {err.strerror}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return len(rec.frames)
