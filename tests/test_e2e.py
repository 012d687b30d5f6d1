"""E2E profile 1 of every message, against an independent implementation (``autosar-e2e``)."""

import random
from pathlib import Path

import pytest

e2e_p01 = pytest.importorskip("e2e.p01")

from gateway.bus.codec import COUNTER_MODULO, NetworkCodec  # noqa: E402
from gateway.errors import ConfigError  # noqa: E402

DBC = "dbc/damper_bench.dbc"
FD_DBC = "dbc/damper_bench_fd.dbc"  # the four-corner bench on CAN FD
P01_MAX_BYTES = 30  # E2E profile 1 protects up to 240 bits


def _random_values(codec, rng):
    values = {}
    for s in codec.message.signals:
        if s.name in codec.signal_names:
            lo, hi = s.minimum, s.maximum
            values[s.name] = (
                rng.uniform(lo, hi) if s.choices is None else rng.choice(list(s.choices))
            )
    return values


@pytest.mark.parametrize("dbc", [DBC, FD_DBC])
def test_every_message_is_accepted_by_the_reference_profile_1_check(dbc):
    net = NetworkCodec(dbc)
    rng = random.Random(12)
    assert len(net.by_name) >= 16
    for codec in net.by_name.values():
        assert codec.length <= P01_MAX_BYTES, codec.name
        for i in range(200):
            data = codec.encode(_random_values(codec, rng), counter=i)
            assert e2e_p01.e2e_p01_check(
                bytearray(data),
                codec.data_id,
                length=codec.length,
                data_id_mode=e2e_p01.E2E_P01_DATAID_BOTH,
            ), (codec.name, data.hex())


@pytest.mark.parametrize("dbc", [DBC, FD_DBC])
def test_frames_protected_by_the_reference_pass_our_check(dbc):
    net = NetworkCodec(dbc)
    rng = random.Random(13)
    for codec in net.by_name.values():
        data = bytearray(codec.encode(_random_values(codec, rng), counter=0))
        for i in range(1, 40):  # the reference increments the counter
            e2e_p01.e2e_p01_protect(
                data, codec.data_id, length=codec.length, data_id_mode=e2e_p01.E2E_P01_DATAID_BOTH
            )
            assert codec.check(data) == (True, i % COUNTER_MODULO), codec.name
            data[2] = rng.randrange(256)  # new payload, CRC stale until protected


def test_a_corrupted_frame_is_rejected_by_both():
    codec = NetworkCodec(DBC)["ACCEL_RL"]
    data = bytearray(codec.encode({"SprungAccel": 1.0, "UnsprungAccel": 2.0}, 5))
    data[3] ^= 0x04
    assert not codec.check(data)[0]
    assert not e2e_p01.e2e_p01_check(data, codec.data_id, length=codec.length)


@pytest.mark.parametrize("dbc", [DBC, FD_DBC])
def test_the_dbc_declares_profile_1_with_data_id_mode_both(tmp_path, dbc):
    text = Path(dbc).read_text()
    assert (
        'BA_DEF_DEF_ "E2EProfile" "P01";' in text and 'BA_DEF_DEF_ "E2EDataIdMode" "BOTH";' in text
    )
    other = tmp_path / "alt.dbc"
    other.write_text(
        text.replace('BA_DEF_DEF_ "E2EDataIdMode" "BOTH";', 'BA_DEF_DEF_ "E2EDataIdMode" "ALT";')
    )
    with pytest.raises(ConfigError, match=r"message ACCEL_FL: E2EDataIdMode = 'ALT'"):
        NetworkCodec(other)
