"""The bench's plant truth on the bus: one frame per corner, or one for the four corners.

The single-corner bench (``dbc/damper_bench.dbc``, classic CAN) sends ``TRUTH_<corner>``
with ``TrueDamperForce`` and ``RoadDisplacement``. The four-corner bench on CAN FD
(``dbc/damper_bench_fd.dbc``) sends one ``TRUTH`` frame per sample from the bench node with
``TrueDamperForce_<corner>`` and ``RoadDisplacement_<corner>`` of every corner and
``CornerValid`` (bit i: corner i of FL, FR, RL, RR carries truth): four frames' arbitration
and CRC overhead become one. Every reader takes a corner's view through :func:`corner_truth`,
every sender builds the values with :func:`truth_values`, whichever layout the DBC has.
"""

from __future__ import annotations

from collections.abc import Mapping

from gateway.bus.codec import FrameCodec
from gateway.config import CORNERS

FORCE = "TrueDamperForce"
ROAD = "RoadDisplacement"
VALID = "CornerValid"


def is_shared(codec: FrameCodec) -> bool:
    """Whether the truth message carries several corners (``TrueDamperForce_<corner>``)."""
    return FORCE not in codec.signal_names and any(
        n.startswith(FORCE + "_") for n in codec.signal_names
    )


def truth_values(codec: FrameCodec, truth: Mapping[str, tuple[float, float]]) -> dict[str, float]:
    """The signal values of the truth frame for ``truth``: corner → (force N, road m).
    A per-corner message takes exactly one corner."""
    if not is_shared(codec):
        ((force, road),) = truth.values()
        return {FORCE: force, ROAD: road}
    values: dict[str, float] = {VALID: 0}
    valid = 0
    for corner, (force, road) in truth.items():
        values[f"{FORCE}_{corner}"] = force
        values[f"{ROAD}_{corner}"] = road
        valid |= 1 << CORNERS.index(corner)
    values[VALID] = valid
    return values


def corner_truth(
    codec: FrameCodec, decoded: Mapping[str, float], corner: str
) -> dict[str, float] | None:
    """``{"TrueDamperForce": …, "RoadDisplacement": …}`` of ``corner`` from a decoded truth
    frame, None when the frame carries no truth of that corner."""
    if not is_shared(codec):
        return {FORCE: decoded[FORCE], ROAD: decoded[ROAD]}
    if corner not in CORNERS or f"{FORCE}_{corner}" not in decoded:
        return None
    if VALID in decoded and not int(decoded[VALID]) >> CORNERS.index(corner) & 1:
        return None
    return {FORCE: decoded[f"{FORCE}_{corner}"], ROAD: decoded[f"{ROAD}_{corner}"]}
