"""Bus load of a configuration, computed from the DBC.

Worst-case bit stuffing, classic CAN (Davis et al. 2007): a data frame of n bytes takes
``8n + g + 13 + ⌊(g + 8n − 1)/4⌋`` bit times, g = 34 for 11-bit IDs and 54 for 29-bit IDs
(SOF to end of frame, plus the 3-bit interframe space).
"""

from __future__ import annotations

from dataclasses import dataclass

from gateway.codec import NetworkCodec
from gateway.config import Config


def frame_bits(length: int, extended: bool = False) -> int:
    g = 54 if extended else 34
    return 8 * length + g + 13 + (g + 8 * length - 1) // 4


@dataclass
class LoadRow:
    name: str
    frame_id: int
    length: int
    cycle_ms: float
    bits: int

    @property
    def bits_per_s(self) -> float:
        return self.bits * 1000.0 / self.cycle_ms


def bus_load(
    config: Config, *, truth: bool = True, codec: NetworkCodec | None = None
) -> tuple[list[LoadRow], float]:
    """Rows per message of the enabled corners, and the load as a fraction of the bitrate."""
    codec = codec or NetworkCodec(config.dbc)
    kinds = ("accel", "duty", "force") + (("truth",) if truth else ())
    rows = []
    for corner in config.corners:
        names = [config.message(kind, corner) for kind in kinds]
        health = config.messages.get("health", "HEALTH_{corner}").format(corner=corner)
        if health in codec.by_name:  # the gateway's trust message, if defined
            names.append(health)
        for name in names:
            c = codec[name]
            cycle = c.message.cycle_time
            if not cycle:
                continue
            rows.append(
                LoadRow(
                    c.name,
                    c.frame_id,
                    c.length,
                    float(cycle),
                    frame_bits(c.length, c.message.is_extended_frame),
                )
            )
    load = sum(r.bits_per_s for r in rows) / config.bus.nominal_bitrate
    return rows, load
