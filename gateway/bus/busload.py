"""Bus load of a configuration, computed from the DBC: classic CAN and CAN FD frames.

Worst-case bit stuffing throughout (Davis et al. 2007 for classic CAN; ISO 11898-1:2015
for CAN FD).

Classic CAN: a data frame of n bytes takes ``8n + g + 13 + ⌊(g + 8n − 1)/4⌋`` bit times,
g = 34 for 11-bit IDs and 54 for 29-bit IDs (SOF to CRC; then CRC delimiter, ACK slot and
delimiter, 7 bits EOF and the 3-bit interframe space).

CAN FD: the frame is ``a`` arbitration bits (SOF, ID, RRS, IDE, FDF, res, BRS: a = 17 for
11-bit IDs, 36 for 29-bit IDs with SRR and the 18-bit extension), then ESI, DLC and the
data (5 + 8n bits), all under dynamic stuffing (at worst one stuff bit after the first
five bits and every four after: ``⌊(a + 5 + 8n − 1)/4⌋``, of which ``⌊(a − 1)/4⌋`` fall in the
arbitration bits); then the stuff count (4 bits), the CRC (17 bits up to 16 data bytes,
21 above) with fixed stuff bits (one before the stuff count and one every four bits after:
6 with CRC-17, 7 with CRC-21), and the 13 bits CRC delimiter … interframe space. With the
bit-rate switch (BRS) the data phase, ESI to the CRC, runs at the data bitrate, the rest
at the nominal one::

    T = (a + ⌊(a − 1)/4⌋ + 13) / f_nominal
      + (5 + 8n + s_data + 4 + CRC + FSB) / f_data

(the switch happens at the sample points of BRS and of the CRC delimiter; both bits are
counted at the nominal rate, a fraction of a bit on the safe side). Without the switch
every bit runs at the nominal rate. A CAN FD payload is 0 … 8, 12, 16, 20, 24, 32, 48 or
64 bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

from gateway.bus.codec import FrameCodec, NetworkCodec
from gateway.config import BENCH_DATA_BITRATE, Config
from gateway.errors import ConfigError

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_TAIL_BITS = 13  # CRC delimiter, ACK slot, ACK delimiter, EOF (7), interframe space (3)


def frame_bits(length: int, extended: bool = False) -> int:
    """Bit times of a classic CAN data frame of ``length`` bytes, worst-case stuffing."""
    g = 54 if extended else 34
    return 8 * length + g + 13 + (g + 8 * length - 1) // 4


def fd_frame_bits(length: int, extended: bool = False) -> tuple[int, int]:
    """(nominal-phase bits, data-phase bits) of a CAN FD data frame of ``length`` bytes,
    worst-case stuffing; the data phase is the part a bit-rate switch speeds up."""
    if length not in FD_LENGTHS:
        raise ValueError(f"{length} bytes is no CAN FD payload length ({FD_LENGTHS})")
    a = 36 if extended else 17
    stuffed = a + 5 + 8 * length
    stuff = (stuffed - 1) // 4
    stuff_arbitration = (a - 1) // 4
    crc, fixed = (17, 6) if length <= 16 else (21, 7)
    nominal = a + stuff_arbitration + _TAIL_BITS
    data = 5 + 8 * length + (stuff - stuff_arbitration) + 4 + crc + fixed
    return nominal, data


@dataclass(frozen=True)
class LoadRow:
    """One message on the bus: its frame, cycle time and time on the wire."""

    name: str
    frame_id: int
    length: int
    cycle_ms: float
    bits: int  #: bit times of one frame, both phases
    time_s: float  #: duration of one frame on the bus
    fd: bool = False
    bitrate_switch: bool = False

    @property
    def bits_per_s(self) -> float:
        return self.bits * 1000.0 / self.cycle_ms

    @property
    def load(self) -> float:
        """The share of the bus this message takes: frame time / cycle time."""
        return self.time_s * 1000.0 / self.cycle_ms


@dataclass(frozen=True)
class Bitrates:
    """The bus's nominal (arbitration) and data-phase bitrates, and where each came from."""

    nominal: int
    data: int
    nominal_source: str
    data_source: str


def bitrates(config: Config, codec: NetworkCodec) -> Bitrates:
    """The configured bitrates, else the DBC's (``Baudrate``, ``BaudrateCANFD``), else the
    bench's 1 Mbit/s nominal and 5 Mbit/s data."""
    bus = config.bus
    dbc = codec.db.dbc.attributes if codec.db.dbc else {}
    configured_nominal = bus.bitrate or (bus.timing is not None and bus.nominal_bitrate)
    if configured_nominal:
        nominal, n_src = int(configured_nominal), bus.where("bitrate")
    elif "Baudrate" in dbc:
        nominal, n_src = int(dbc["Baudrate"].value), f"{codec.path}: Baudrate"
    else:
        nominal, n_src = bus.nominal_bitrate, "the bench's default"
    if bus.data_phase_bitrate:
        data, d_src = bus.data_phase_bitrate, bus.where("data_bitrate")
    elif "BaudrateCANFD" in dbc:
        data, d_src = int(dbc["BaudrateCANFD"].value), f"{codec.path}: BaudrateCANFD"
    else:
        data, d_src = BENCH_DATA_BITRATE, "the bench's default"
    for value, where in ((nominal, n_src), (data, d_src)):
        if value <= 0:
            raise ConfigError(f"{where}: bitrate {value!r}: expected a positive bitrate")
    return Bitrates(nominal, data, n_src, d_src)


def _row(c: FrameCodec, rates: Bitrates) -> LoadRow | None:
    m = c.message
    if not m.cycle_time:
        return None
    if not c.fd:
        bits = frame_bits(c.length, m.is_extended_frame)
        return LoadRow(
            c.name, c.frame_id, c.length, float(m.cycle_time), bits, bits / rates.nominal
        )
    try:
        nominal, data = fd_frame_bits(c.length, m.is_extended_frame)
    except ValueError as err:
        raise ConfigError(f"message {c.name} ({c.frame_id:#x}): {err}") from None
    data_rate = rates.data if c.bitrate_switch else rates.nominal
    return LoadRow(
        c.name,
        c.frame_id,
        c.length,
        float(m.cycle_time),
        nominal + data,
        nominal / rates.nominal + data / data_rate,
        fd=True,
        bitrate_switch=c.bitrate_switch,
    )


def bus_load(
    config: Config, *, truth: bool = True, codec: NetworkCodec | None = None
) -> tuple[list[LoadRow], float]:
    """Rows per message of the enabled corners (a message shared by several corners, as
    the four-corner bench's ``TRUTH``, once), and the load: Σ frame time / cycle time."""
    codec = codec or NetworkCodec(config.dbc)
    rates = bitrates(config, codec)
    kinds = ("accel", "duty", "force") + (("truth",) if truth else ())
    names: list[str] = []
    for corner in config.corners:
        names += [config.message(kind, corner) for kind in kinds]
        health = config.messages.get("health", "HEALTH_{corner}").format(corner=corner)
        if health in codec.by_name:  # the gateway's trust message, if defined
            names.append(health)
    rows = [r for name in dict.fromkeys(names) if (r := _row(codec[name], rates)) is not None]
    fd = [r.name for r in rows if r.fd]
    if fd and not config.bus.fd and config.bus.interface != "virtual":
        raise ConfigError(
            f"{codec.path}: {', '.join(fd[:3])}{' …' if len(fd) > 3 else ''} are CAN FD "
            f"frames but the bus is classic CAN ({config.bus.where('fd')} is false): set "
            "[bus] fd = true (and data_bitrate)"
        )
    return rows, sum(r.load for r in rows)
