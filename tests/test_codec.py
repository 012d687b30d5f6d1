import canmatrix.formats
import cantools
import pytest

from gateway.bus.busload import bus_load, frame_bits
from gateway.bus.codec import COUNTER_MODULO, E2EStatus, NetworkCodec, crc8_j1850
from gateway.bus.sequence import SequenceMonitor
from gateway.config import Config, load_config
from gateway.errors import ConfigError

DBC = "dbc/damper_bench.dbc"


def test_crc8_sae_j1850_check_value():
    assert crc8_j1850(b"123456789") == 0x4B


def test_every_frame_round_trips_with_counter_and_crc():
    net = NetworkCodec(DBC)
    assert len(net.by_name) == 20
    for codec in net.by_name.values():
        values = {}
        for s in codec.message.signals:
            if s.name in ("CRC", "Counter"):
                continue
            lo, hi = s.minimum, s.maximum
            values[s.name] = lo + 0.37 * (hi - lo) if s.name != "Status" else 1
        data = codec.encode(values, counter=7)
        assert len(data) == codec.length
        assert codec.check(data) == (True, 7)
        got = codec.decode(data)
        for name, v in values.items():
            scale = codec.message.get_signal_by_name(name).scale
            assert got[name] == pytest.approx(v, abs=scale), (codec.name, name)


def test_a_flipped_bit_fails_the_crc():
    codec = NetworkCodec(DBC)["ACCEL_RL"]
    data = bytearray(codec.encode({"SprungAccel": 1.0, "UnsprungAccel": -3.0}, 2))
    for byte in range(1, codec.length):
        for bit in range(8):
            bad = bytearray(data)
            bad[byte] ^= 1 << bit
            assert codec.check(bad)[0] is False


def test_values_are_clamped_to_the_dbc_range():
    codec = NetworkCodec(DBC)["ACCEL_RL"]
    assert codec.decode(codec.encode({"UnsprungAccel": 400.0}, 0))[
        "UnsprungAccel"
    ] == pytest.approx(163.835)


def test_counter_monitor_without_a_clock():
    codec = NetworkCodec(DBC)["ACCEL_RL"]
    mon = SequenceMonitor(codec)  # no period: the counter alone decides
    frame = lambda c: codec.encode({"SprungAccel": 0.1 * c}, c)  # noqa: E731
    assert mon.check(frame(3), 0.0)[:2] == (E2EStatus.OK, 0)
    assert mon.check(frame(4), 0.0)[:2] == (E2EStatus.OK, 0)
    assert mon.check(frame(4), 0.0)[:2] == (E2EStatus.REPEATED, 0)
    assert mon.check(frame(8), 0.0)[:2] == (E2EStatus.LOST, 3)
    assert mon.check(frame((8 + 1) % COUNTER_MODULO), 0.0)[:2] == (E2EStatus.OK, 0)
    assert mon.check(frame(14), 0.0)[:2] == (E2EStatus.LOST, 4)
    assert mon.check(frame(0), 0.0)[:2] == (E2EStatus.OK, 0)
    assert mon.check(frame(13), 0.0)[:2] == (E2EStatus.LATE, 0)  # behind by 2


def test_quantization_adds_under_10_percent_to_sensor_noise():
    scale = NetworkCodec(DBC)["ACCEL_RL"].message.get_signal_by_name("SprungAccel").scale
    total = (0.05**2 + scale**2 / 12) ** 0.5
    assert total < 1.10 * 0.05


def test_dbc_loads_in_canmatrix_too():
    cm = canmatrix.formats.loadp_flat(DBC)
    db = cantools.database.load_file(DBC)
    assert sorted(f.arbitration_id.id for f in cm.frames) == sorted(m.frame_id for m in db.messages)
    frame = cm.frame_by_name("FORCE_RL")
    assert {s.name for s in frame.signals} >= {"DamperForce", "Status", "CRC", "Counter"}
    assert int(frame.attributes["GenMsgCycleTime"]) == 1


def test_bus_load_of_the_shipped_configurations():
    bench = Config()  # 1 Mbit/s, with plant truth
    _, load = bus_load(bench)
    assert load <= 0.60
    vehicle = load_config("systemd/gateway.toml")  # 500 kbit/s, no truth frames
    _, load = bus_load(vehicle, truth=False)
    assert vehicle.bus.bitrate == 500_000 and load <= 0.60
    assert frame_bits(8) == 135 and frame_bits(6) == 115


def test_unknown_message_is_a_clear_error():
    with pytest.raises(Exception, match="no message 'ACCEL_XX' in the DBC"):
        NetworkCodec(DBC)["ACCEL_XX"]


def test_compiled_codecs_agree_with_cantools_on_every_message_and_a_sweep():
    import random

    net = NetworkCodec(DBC)
    rng = random.Random(11)
    for codec in net.by_name.values():
        assert codec._fields is not None, codec.name  # every bench message compiles
        sigs = [codec.message.get_signal_by_name(n) for n in codec.signal_names]
        for i in range(600):
            values = {}
            for s in sigs:
                values[s.name] = _sweep_value(rng, s)  # the range, its ends, beyond, raw steps
            fast = codec.encode(values, i)
            assert fast == codec.encode_reference(values, i), (codec.name, values)
            assert codec.decode(fast) == codec.decode_reference(fast), codec.name
        for _ in range(300):  # any payload decodes alike
            data = bytes(rng.randrange(256) for _ in range(codec.length))
            assert codec.decode(data) == codec.decode_reference(data), codec.name


@pytest.mark.filterwarnings("ignore:cantools.database.diagnostics.Database is deprecated")
def test_a_diagnostics_database_is_not_taken_for_a_dbc(tmp_path):
    cdd = tmp_path / "ecu.cdd"  # cantools loads a CANdela file as a diagnostics database
    cdd.write_text(
        '<?xml version="1.0" encoding="utf-8"?>\n'
        "<CANDELA><ECUDOC><DATATYPES/><ECU><VAR><DIAGINST/></VAR></ECU></ECUDOC></CANDELA>\n"
    )
    with pytest.raises(ConfigError, match=r"ecu\.cdd: not a CAN database"):
        NetworkCodec(cdd)


def _sweep_value(rng, s):
    lo, hi = s.minimum, s.maximum
    span = hi - lo
    return rng.choice(
        [
            rng.uniform(lo - 0.1 * span, hi + 0.1 * span),
            lo,
            hi,
            lo + s.scale * rng.randrange(int(span / s.scale) + 1),
            0.0,
            -0.5 * s.scale,
            0.5 * s.scale,
        ]
    )


def test_generated_packers_agree_with_cantools_on_every_message_and_a_sweep():
    import random

    net = NetworkCodec(DBC)
    rng = random.Random(12)
    for codec in net.by_name.values():
        names = codec.signal_names
        for subset in (names, names[::-1], names[:1]):  # any order, absent signals as 0
            pack = codec.packer(subset)
            sigs = [codec.message.get_signal_by_name(n) for n in subset]
            for i in range(300):
                values = {s.name: _sweep_value(rng, s) for s in sigs}
                data = pack(i, *(values[n] for n in subset))
                assert isinstance(data, bytearray)
                assert bytes(data) == codec.encode_reference(values, i), (codec.name, values)


def test_generated_unpackers_check_and_decode_as_cantools_on_every_message():
    import random

    net = NetworkCodec(DBC)
    rng = random.Random(13)
    for codec in net.by_name.values():
        names = codec.signal_names[::-1]
        unpack = codec.unpacker(names)
        for i in range(400):
            values = {n: _sweep_value(rng, codec.message.get_signal_by_name(n)) for n in names}
            good = codec.encode(values, i)
            decoded = codec.decode_reference(good)
            assert unpack(good) == (i % COUNTER_MODULO, *(decoded[n] for n in names))
            assert unpack(bytearray(good)) == unpack(good)
            # any payload: None exactly when the E2E check fails, else the values
            noise = bytes(rng.randrange(256) for _ in range(codec.length))
            bad = bytearray(good)
            bad[rng.randrange(codec.length)] ^= 1 << rng.randrange(8)
            for data in (noise, bytes(bad), good[:-1], good + b"\0"):
                status, counter = codec.verify(data)
                got = unpack(data)
                if status is E2EStatus.OK:
                    ref = codec.decode_reference(data)
                    assert got == (counter, *(ref[n] for n in names)), codec.name
                else:
                    assert got is None, (codec.name, status)


@pytest.mark.parametrize("dbc", [DBC, "dbc/damper_bench_fd.dbc"])
def test_a_generated_framer_is_the_frame_of_the_packers_payload(dbc):
    import random

    rng = random.Random(14)
    for codec in NetworkCodec(dbc).by_name.values():
        names = codec.signal_names[::-1]
        pack, frame = codec.packer(names), codec.framer(names)
        for i in range(50):
            values = [_sweep_value(rng, codec.message.get_signal_by_name(n)) for n in names]
            want, got = codec.frame(pack(i, *values)), frame(i, *values)
            assert type(got.data) is bytearray and got.data == want.data, codec.name
            assert (got.arbitration_id, got.is_extended_id, got.dlc, got.timestamp) == (
                want.arbitration_id,
                want.is_extended_id,
                want.dlc,
                want.timestamp,
            )
            assert (got.is_fd, got.bitrate_switch, got.is_rx) == (
                codec.fd,
                codec.bitrate_switch,
                want.is_rx,
            )
    assert any(c.fd and c.bitrate_switch for c in NetworkCodec(dbc).by_name.values()) == (
        "fd" in dbc
    )


def test_a_packer_of_an_unknown_signal_is_a_clear_error():
    codec = NetworkCodec(DBC)["FORCE_RL"]
    with pytest.raises(ConfigError, match="message FORCE_RL has no signal 'Force'"):
        codec.packer(("Force",))
