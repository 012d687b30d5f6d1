"""The four-corner vehicle: one correlated road, four plants, every corner in lockstep."""

from __future__ import annotations

import dataclasses
import math

import can
import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.config import Config
from gateway.errors import ConfigError
from gateway.model import UNCERTAINTY, Parameters
from gateway.recording.review import bus_force_nrmse
from gateway.sim import (
    TABLE2_ORDER,
    SpeedProfile,
    TrackRoad,
    VehicleRoad,
    load_scenario,
    scenario_from_mapping,
    table2_box,
)
from gateway.sim.loopback import run_lockstep
from gateway.sim.plant import Plant

#: the single-corner envelope on ISO C over the Table 2 box, force NRMSE over the bus:
#: 0.0239 at the shipped vertex ``iso-c-vertex-heavy`` (README), 0.028 for the heaviest of
#: ``vehicle-iso-c``'s draws (RL, ms +48 %) run alone as one corner
SINGLE_CORNER_ISO_C = 0.03


def vehicle(**changes) -> dict:
    v = {"wheelbase_m": 2.6, "track_m": 1.5, "speed_mps": 20.0, "spread_seed": 3}
    v.update(changes)
    return {
        "duration_s": 1.0,
        "road": {"kind": "iso8608", "class": "C", "seed": 2},
        "duty": {"kind": "switching", "seed": 4},
        "vehicle": v,
    }


def toml(data: dict, prefix: str = "") -> str:
    """The few TOML shapes these tests write: numbers, strings, lists, nested tables."""

    def value(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    head = "".join(f"{k} = {value(v)}\n" for k, v in data.items() if not isinstance(v, dict))
    tables = "".join(
        f"[{prefix}{k}]\n" + toml(v, f"{prefix}{k}.")
        for k, v in data.items()
        if isinstance(v, dict)
    )
    return head + tables


def direct_sum(road: VehicleRoad, side: str, s: np.ndarray) -> np.ndarray:
    """z(s) = Σ Re(c_i·e^{2πi·n_i·s}), the harmonics summed one by one (no FFT)."""
    n, left, right = road.harmonics()
    c = left if side == "L" else right
    keep = np.abs(c) > 0
    return np.array([np.sum((c[keep] * np.exp(2j * math.pi * n[keep] * x)).real) for x in s])


# ----------------------------------------------------------------------------- the road
def test_the_rear_road_is_the_front_road_delayed_by_wheelbase_over_speed():
    sc = load_scenario("vehicle-iso-c").with_overrides(duration_s=2.0)
    v = sc.vehicle
    assert v is not None
    delay = v.wheelbase_m / v.speed.speeds_mps[0]  # 0.13 s
    k = round(delay * sc.sample_rate_hz)
    assert k == pytest.approx(delay * sc.sample_rate_hz)
    for side in "LR":
        front = Plant(sc.corner(f"F{side}")).ex
        rear = Plant(sc.corner(f"R{side}")).ex
        scale = np.abs(front.road_m).max()
        np.testing.assert_allclose(rear.road_m[k:], front.road_m[:-k], rtol=0, atol=1e-12 * scale)
        # and the road velocity at every RK4 stage time: 2·substeps stage steps per sample
        m = 2 * sc.substeps * k
        np.testing.assert_allclose(
            rear.road_velocity_fine[m:],
            front.road_velocity_fine[:-m],
            rtol=0,
            atol=1e-10 * np.abs(front.road_velocity_fine).max(),
        )
        assert not np.allclose(rear.road_m, front.road_m)


@settings(max_examples=10, deadline=None)
@given(wheelbase=st.floats(0.3, 4.0), speed=st.floats(3.0, 40.0))
def test_the_rear_reads_its_side_a_wheelbase_behind_at_any_geometry(wheelbase, speed):
    """Off the sample grid too: the rear track at the grid's positions is the harmonic sum
    at s − L, summed term by term."""
    road = VehicleRoad(seed=5, speed=SpeedProfile((0.0,), (speed,)), ds_m=0.01, length_m=60.0)
    rear = road.track("R", wheelbase)
    t = np.arange(0, 1001) * (road.ds_m / speed)
    z, _ = rear.sample(t)
    pick = np.random.default_rng(1).integers(0, len(t), 8)
    s = road.speed.distance(t[pick])
    np.testing.assert_allclose(
        z[pick], direct_sum(road, "R", s - wheelbase), rtol=0, atol=1e-9 * np.abs(z).max()
    )


def test_a_speed_profile_is_integrated_exactly_and_drives_the_road():
    prof = SpeedProfile((0.0, 2.0, 5.0), (10.0, 20.0, 15.0))
    t = np.linspace(0.0, 8.0, 80001)
    s = prof.distance(t)
    np.testing.assert_allclose(s[-1], 0.5 * (10 + 20) * 2 + 0.5 * (20 + 15) * 3 + 15 * 3)
    np.testing.assert_allclose(np.gradient(s, t), prof.speed(t), atol=1e-3)  # kinks: one step
    road = VehicleRoad(seed=1, speed=prof, ds_m=0.005, length_m=200.0)
    z, zdot = road.track("L").sample(t)
    # żr = dz/dt: the road velocity integrates to the road the wheel sees
    integral = scipy.integrate.cumulative_trapezoid(zdot, t, initial=0.0)
    np.testing.assert_allclose(integral, z - z[0], atol=1e-3 * np.abs(z).max())


def test_left_right_coherence_follows_the_model():
    """Welch's magnitude-squared coherence of a generated road against γ²(n) = exp(−2α·n·B)."""
    road = VehicleRoad(seed=9, ds_m=0.02, length_m=20000.0, track_m=1.5, coherence_decay=1.0)
    z_l, _ = road.profile("L")
    z_r, _ = road.profile("R")
    n, coh = scipy.signal.coherence(z_l, z_r, fs=1 / road.ds_m, nperseg=4096)
    band = (n >= 0.05) & (n <= 2.0)
    err = coh[band] - road.coherence(n[band])
    assert np.abs(err).mean() < 0.03 and np.abs(err).max() < 0.15
    # where the model is near 1 and near 0, so is the estimate
    assert coh[(n > 0.02) & (n < 0.05)].mean() > 0.85
    assert coh[(n > 1.5) & (n < 2.0)].mean() < 0.1
    # each track keeps the ISO 8608 PSD: Welch against Gd(n) over the band, in the mean
    for z in (z_l, z_r):
        f, pxx = scipy.signal.welch(z, fs=1 / road.ds_m, nperseg=4096)
        sel = (f >= 0.05) & (f <= 5.0)
        assert np.mean(np.log(pxx[sel] / road.psd(f[sel]))) == pytest.approx(0.0, abs=0.1)


def test_full_coherence_gives_one_road_for_both_sides():
    road = VehicleRoad(seed=3, ds_m=0.01, length_m=50.0, coherence_decay=0.0)
    np.testing.assert_allclose(road.profile("R")[0], road.profile("L")[0], atol=1e-15)


# ----------------------------------------------------------------------------- the corners
def test_each_corner_has_its_own_plant_inside_the_table2_box():
    sc = scenario_from_mapping(vehicle())
    box = table2_box(sc.parameters)
    params = [sc.corner(c).parameters for c in sc.corners]
    for p in params:
        for name in TABLE2_ORDER:
            lo, hi = box[name]
            assert lo <= getattr(p, name) <= hi, name
    for i, a in enumerate(params):
        for b in params[i + 1 :]:
            assert all(getattr(a, n) != getattr(b, n) for n in UNCERTAINTY)
    same = scenario_from_mapping(vehicle(spread="none"))
    assert all(same.corner(c).parameters == Parameters() for c in same.corners)
    # reproducible from the seed, and another seed draws other plants
    assert scenario_from_mapping(vehicle()).corner("RL").parameters == sc.corner("RL").parameters
    assert (
        scenario_from_mapping(vehicle(spread_seed=4)).corner("RL").parameters
        != sc.corner("RL").parameters
    )


def test_each_corner_has_its_own_noise_and_sensors():
    data = vehicle(sensors={"RR": {"offset_mps2": [0.2, -0.1]}})
    data["sensors"] = {"cutoff_hz": 150.0}
    sc = scenario_from_mapping(data)
    rr, fl = sc.corner("RR").sensors, sc.corner("FL").sensors
    assert rr.offset_mps2 == (0.2, -0.1) and rr.cutoff_hz == (150.0, 150.0)
    assert fl.offset_mps2 == (0.0, 0.0) and fl.cutoff_hz == (150.0, 150.0)
    noise = [Plant(sc.corner(c)).ex.noise for c in sc.corners]
    assert all(not np.array_equal(noise[0], other) for other in noise[1:])


def test_overrides_reseed_the_road_and_stretch_it_to_a_longer_run():
    sc = scenario_from_mapping(vehicle())
    longer = sc.with_overrides(duration_s=3.0, seed=7)
    assert longer.vehicle is not None and longer.vehicle.road.seed == 7
    road = Plant(longer.corner("RR")).ex.road_m  # 3 s: the grid grew with the run
    assert len(road) == 3001
    assert not np.allclose(road[:1001], Plant(sc.corner("RR")).ex.road_m)
    track = longer.corner("FL").with_overrides(seed=8).road
    assert isinstance(track, TrackRoad) and track.road.seed == 8


@pytest.mark.slow
def test_a_scenario_without_vehicle_stays_one_corner():
    sc = dataclasses.replace(load_scenario("iso-c"), duration_s=0.3)
    assert sc.vehicle is None and sc.corners == () and sc.corner("FL") is sc
    run = run_lockstep(sc)
    assert list(run.corners) == ["RL"] and list(run.gateway.corners) == ["RL"]


@pytest.mark.parametrize(
    "table, key",
    [
        ({"wheelbase_m": -1.0}, "vehicle.wheelbase_m"),
        ({"track_m": "wide"}, "vehicle.track_m"),
        ({"corners": ["FL", "XX"]}, "vehicle.corners"),
        ({"corners": ["FL", "FL"]}, "vehicle.corners"),
        ({"wheel_base": 2.6}, "vehicle.wheel_base"),
        ({"spread": "vertex"}, "vehicle.spread"),
        ({"spread_seed": -1}, "vehicle.spread_seed"),
        ({"coherence_decay": -0.5}, "vehicle.coherence_decay"),
        (
            {"speed_profile": {"times_s": [0, 2, 1], "speeds_mps": [10, 20, 20]}},
            "vehicle.speed_profile.times_s",
        ),
        (
            {"speed_profile": {"times_s": [0, 2], "speeds_mps": [10, 0]}},
            "vehicle.speed_profile.speeds_mps[1]",
        ),
        (
            {"speed_profile": {"times_s": [0], "speeds_mps": [10]}, "speed_mps": 20.0},
            "vehicle.speed_mps",
        ),
        ({"sensors": {"XX": {"offset_mps2": 0.1}}}, "vehicle.sensors.XX"),
        ({"sensors": {"FL": {"offset_mps2": "big"}}}, "vehicle.sensors.FL.offset_mps2"),
        ({"sensors": {"FL": {"gain": 1.0}}}, "vehicle.sensors.FL.gain"),
    ],
)
def test_a_bad_vehicle_table_names_the_file_and_the_key(tmp_path, table, key):
    f = tmp_path / "car.toml"
    data = vehicle()
    data["vehicle"] = {**data["vehicle"], **table}
    if "speed_profile" in table and "speed_mps" not in table:
        del data["vehicle"]["speed_mps"]
    f.write_text(toml(data))
    with pytest.raises(ConfigError) as err:
        load_scenario(f)
    assert str(f) in str(err.value) and key in str(err.value), str(err.value)


@pytest.mark.parametrize(
    "data, key",
    [
        ({"road": {"kind": "sine"}, "vehicle": {}}, "road.kind"),
        ({"road": {"kind": "iso8608"}, "plant": {"draw": 1}, "vehicle": {}}, "[plant]"),
        (
            {"road": {"kind": "iso8608", "speed_mps": 10.0}, "vehicle": {"speed_mps": 20.0}},
            "road.speed_mps",
        ),
        ({"road": {"kind": "iso8608"}, "vehicle": 3}, "[vehicle]"),
    ],
)
def test_a_vehicle_that_contradicts_the_scenario_is_a_config_error(data, key):
    with pytest.raises(ConfigError, match=r"car\.toml") as err:
        scenario_from_mapping(data, source="car.toml")
    assert key in str(err.value)


def test_a_configured_corner_the_vehicle_lacks_is_a_config_error():
    sc = scenario_from_mapping(vehicle(corners=["FL", "FR"]), source="car.toml")
    with pytest.raises(ConfigError, match="corner RL"):
        run_lockstep(sc, Config(stale_after_s=1.0, corners=("FL", "RL")))


# ----------------------------------------------------------------------------- lockstep
@pytest.fixture(scope="module")
def four_corners():
    sc = load_scenario("vehicle-iso-c")  # the demo's 10 s: the figures it reports
    return sc, run_lockstep(sc)


@pytest.mark.slow
def test_four_corners_run_in_lockstep_and_each_answers_every_sample(four_corners):
    sc, run = four_corners
    n = round(sc.duration_s * sc.sample_rate_hz) + 1
    assert list(run.gateway.corners) == ["FL", "FR", "RL", "RR"] == list(run.corners)
    for corner, cr in run.corners.items():
        assert len(cr.force_n) == len(cr.true_force_n) == n, corner
        assert run.vehicle.corners[corner].stats.samples == n
    assert run.vehicle.stats.unanswered == 0
    # the truth frames carry each corner's own road: the rear's is the front's, delayed
    k = round(sc.vehicle.wheelbase_m / sc.vehicle.speed.speeds_mps[0] * sc.sample_rate_hz)
    for side in "LR":
        front, rear = run.corners[f"F{side}"].road_m, run.corners[f"R{side}"].road_m
        np.testing.assert_allclose(rear[k:], front[:-k], atol=1e-4)  # the DBC's 0.1 mm


@pytest.mark.slow
def test_every_corner_estimates_as_well_as_one_corner_alone(four_corners):
    sc, run = four_corners
    for corner, cr in run.corners.items():
        err = bus_force_nrmse(cr.force_n, cr.true_force_n, sc.sample_rate_hz)
        alone = run_lockstep(sc.corner(corner))
        np.testing.assert_array_equal(cr.force_n, alone.force_n)  # four corners cost nothing
        assert err <= SINGLE_CORNER_ISO_C, (corner, err)


def test_a_fault_of_one_corner_stays_in_that_corner():
    data = vehicle(corners=["FL", "FR"])
    data["duration_s"] = 0.5
    data["faults"] = {"seed": 2, "fault": [{"kind": "drop", "rate": 0.1, "corner": "FR"}]}
    sc = scenario_from_mapping(data, source="car.toml")
    run = run_lockstep(sc)
    fl, fr = run.gateway.corners["FL"].counters, run.gateway.corners["FR"].counters
    assert fr.lost > 10 and fl.lost == 0 and fl.accel == 501
    assert len(run.corners["FL"].force_n) == 501 and len(run.corners["FR"].force_n) == 501 - fr.lost


# ----------------------------------------------------------------------------- emulate
@pytest.mark.parametrize("corner, sent", [(None, ("FL", "FR", "RL", "RR")), ("RR", ("RR",))])
def test_emulate_sends_every_corner_of_a_vehicle_or_the_one_asked(capsys, corner, sent):
    from gateway.bus.codec import NetworkCodec
    from gateway.cli import main

    channel = f"emulate-vehicle-{corner}"
    capture = can.Bus(interface="virtual", channel=channel)
    try:
        args = [
            "emulate",
            "--scenario",
            "vehicle-iso-c",
            "--duration",
            "0.05",
            "--pacing",
            "realtime",
            "-i",
            "virtual",
            "-c",
            channel,
        ]
        args += ["--corner", corner] if corner else []
        assert main(args) == 0
        frames = []
        while (m := capture.recv(timeout=0.0)) is not None:
            frames.append(m)
    finally:
        capture.shutdown()
    codec = NetworkCodec()
    ids = {m.arbitration_id for m in frames}
    for c in ("FL", "FR", "RL", "RR"):
        accel = codec[f"ACCEL_{c}"]
        n = sum(m.arbitration_id == accel.frame_id for m in frames)
        assert n == (51 if c in sent else 0), c
    assert codec["TRUTH_RR"].frame_id in ids
    truth = codec["TRUTH_RR"]
    road = [
        truth.decode(m.data)["RoadDisplacement"]
        for m in frames
        if m.arbitration_id == truth.frame_id
    ]
    expect = Plant(load_scenario("vehicle-iso-c").with_overrides(duration_s=0.05).corner("RR"))
    np.testing.assert_allclose(road, expect.ex.road_m, atol=1e-4)


# ------------------------------------------------------------ the four-corner CAN FD bench
FD_DBC = "dbc/damper_bench_fd.dbc"
FD_CONFIG = "configs/vehicle-fd.toml"


def _stuff(bits: list[int]) -> tuple[list[int], list[int]]:
    """Dynamic bit stuffing (a complementary bit after five equal ones): the stuffed bits,
    and where each input bit went."""
    out: list[int] = []
    where: list[int] = []
    run = 0
    for b in bits:
        run = run + 1 if out and out[-1] == b else 1
        out.append(b)
        where.append(len(out) - 1)
        if run == 5:
            out.append(1 - b)
            run = 1
    return out, where


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def _fd_frame_time(frame_id: int, data: bytes, nominal: float, fast: float) -> float:
    """A CAN FD frame built bit by bit (11-bit ID, BRS): its real time on the bus."""
    from gateway.bus.busload import FD_LENGTHS

    arbitration = [0, *_bits(frame_id, 11), 0, 0, 1, 0, 1]  # SOF ID RRS IDE FDF res BRS
    dlc = FD_LENGTHS.index(len(data))
    data_bits = [0, *_bits(dlc, 4), *(b for byte in data for b in _bits(byte, 8))]  # ESI
    stuffed, where = _stuff(arbitration + data_bits)
    n_arb = where[len(arbitration) - 1] + 1  # up to BRS: the switch follows it
    crc_bits = 17 if len(data) <= 16 else 21
    data_phase = (len(stuffed) - n_arb) + 4 + crc_bits + (6 if crc_bits == 17 else 7)
    return (n_arb + 13) / nominal + data_phase / fast


@settings(max_examples=150, deadline=None)
@given(
    frame_id=st.integers(0, 0x7FF),
    length=st.sampled_from((0, 1, 4, 6, 8, 12, 16, 20, 24, 32, 48, 64)),
    data=st.data(),
)
def test_fd_frame_time_bounds_every_real_frame(frame_id, length, data):
    from gateway.bus.busload import fd_frame_bits, frame_bits

    payload = data.draw(st.binary(min_size=length, max_size=length))
    nominal, data_bits = fd_frame_bits(length)
    for fast in (1e6, 2e6, 5e6, 8e6):
        real = _fd_frame_time(frame_id, payload, 1e6, fast)
        assert real <= nominal / 1e6 + data_bits / fast + 1e-12
    if length <= 8:  # without the switch an FD frame is longer than the classic one
        assert nominal + data_bits > frame_bits(length)
    for zeros in (bytes(length), b"\xf0" * length, b"\x0f" * length):  # near the worst
        assert _fd_frame_time(0, zeros, 1e6, 5e6) <= nominal / 1e6 + data_bits / 5e6 + 1e-12


def test_fd_frame_bits_by_hand():
    from gateway.bus.busload import fd_frame_bits

    # 8 bytes: 17 + 4 stuff + 13 at the nominal rate; 5 + 64 + 17 stuff + 4 + CRC-17 + 6
    assert fd_frame_bits(8) == (34, 113)
    # 20 bytes: CRC-21 and 7 fixed stuff bits; 29-bit IDs: 36 arbitration bits, 8 stuff
    assert fd_frame_bits(20) == (34, 5 + 160 + 41 + 4 + 21 + 7)
    assert fd_frame_bits(8, extended=True) == (36 + 8 + 13, 5 + 64 + (36 + 69 - 1) // 4 - 8 + 27)
    with pytest.raises(ValueError, match="18 bytes"):
        fd_frame_bits(18)
    # and the bound is near what a frame can reach: within 5 % at 1 / 5 Mbit/s
    for n in (6, 8, 20):
        nominal, data = fd_frame_bits(n)
        bound = nominal / 1e6 + data / 5e6
        worst = max(
            _fd_frame_time(fid, (pattern * 8)[:n], 1e6, 5e6)
            for fid in range(0, 0x800, 5)
            for pattern in (bytes(8), b"\x0f\x87\xc3\xe1\xf0\x78\x3c\x1e")
        )
        assert 0.95 * bound <= worst <= bound, n


def test_the_fd_bench_carries_four_corners_within_budget_and_says_the_vehicles(capsys):
    import json

    from gateway.cli import main

    assert main(["busload", "--config", FD_CONFIG, "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["fd"] and fig["bitrate"] == 1_000_000 and fig["data_bitrate"] == 5_000_000
    assert fig["corners"] == ["FL", "FR", "RL", "RR"]
    assert fig["load"] <= 0.60 and fig["vehicle_load"] < fig["load"]
    names = [m["name"] for m in fig["messages"]]
    assert names.count("TRUTH") == 1 and all(m["bitrate_switch"] for m in fig["messages"])
    truth = next(m for m in fig["messages"] if m["name"] == "TRUTH")
    per_corner = next(m for m in fig["messages"] if m["name"] == "ACCEL_FL")  # 6 bytes
    assert truth["load"] < 2 * per_corner["load"]  # one frame for four corners' six bytes
    # the same four corners on the classic bench network do not fit, and it says why
    assert main(["busload", "--config", FD_CONFIG, "--no-truth", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["load"] == pytest.approx(fig["vehicle_load"])
    classic = Config(corners=("FL", "FR", "RL", "RR"))
    from gateway.bus.busload import bus_load

    assert bus_load(classic)[1] > 1.0 and bus_load(classic, truth=False)[1] > 1.0


def test_a_classic_bus_for_fd_frames_is_a_config_error(tmp_path):
    from gateway.bus.busload import bus_load
    from gateway.config import load_config

    cfg = tmp_path / "gw.toml"
    cfg.write_text(
        f'[bus]\ninterface = "socketcan"\nchannel = "vcan0"\n[gateway]\ndbc = "{FD_DBC}"\n'
        '[messages]\ntruth = "TRUTH"\n'
    )
    with pytest.raises(ConfigError, match=r"ACCEL_RL.*CAN FD frames.*bus\.fd"):
        bus_load(load_config(cfg))


def test_the_fd_network_is_the_classic_one_with_the_truth_packed():
    from pathlib import Path

    import canmatrix.formats

    from gateway.bus.codec import NetworkCodec

    classic, fd = NetworkCodec("dbc/damper_bench.dbc"), NetworkCodec(FD_DBC)
    assert {n for n in classic.by_name if not n.startswith("TRUTH_")} | {"TRUTH"} == set(fd.by_name)
    for name, c in fd.by_name.items():
        assert c.fd and c.bitrate_switch, name
        if name == "TRUTH":
            continue
        k = classic[name]
        assert (k.frame_id, k.length, k.data_id, k.message.cycle_time) == (
            c.frame_id,
            c.length,
            c.data_id,
            c.message.cycle_time,
        )
        assert [(s.name, s.start, s.length, s.scale) for s in k.message.signals] == [
            (s.name, s.start, s.length, s.scale) for s in c.message.signals
        ]
    for corner in ("FL", "FR", "RL", "RR"):  # the packed truth: each corner's signals as before
        for sig in ("TrueDamperForce", "RoadDisplacement"):
            a = classic[f"TRUTH_{corner}"].message.get_signal_by_name(sig)
            b = fd["TRUTH"].message.get_signal_by_name(f"{sig}_{corner}")
            assert (a.length, a.scale, a.minimum, a.maximum) == (
                b.length,
                b.scale,
                b.minimum,
                b.maximum,
            )
    db = fd.db  # cantools, strict
    assert db.buses[0].baudrate == 1_000_000 and db.dbc is not None
    assert db.dbc.attributes["BusType"].value == "CAN FD"
    matrix = canmatrix.formats.loadp_flat(FD_DBC)
    assert matrix is not None and all(f.is_fd for f in matrix.frames)  # type: ignore[attr-defined]
    assert len(matrix.frames) == len(fd.by_name)
    assert Path(FD_DBC).read_text() == Path("gateway/data/damper_bench_fd.dbc").read_text()


@pytest.fixture(scope="module")
def fd_run():
    from gateway.config import load_config

    sc = load_scenario("vehicle-iso-c").with_overrides(duration_s=1.0)
    config = dataclasses.replace(load_config(FD_CONFIG), stale_after_s=1.0)
    return sc, run_lockstep(sc, config)


@pytest.mark.slow
def test_four_corners_on_can_fd_estimate_as_on_classic_can(fd_run):
    sc, run = fd_run
    n = 1001
    assert all(m.is_fd and m.bitrate_switch for m in run.frames)
    truth = [m for m in run.frames if m.arbitration_id == 0x130]
    assert len(truth) == n and all(len(m.data) == 20 for m in truth)
    classic = run_lockstep(sc)
    k = round(sc.vehicle.wheelbase_m / sc.vehicle.speed.speeds_mps[0] * sc.sample_rate_hz)
    for corner, cr in run.corners.items():
        ref = classic.corners[corner]
        assert len(cr.force_n) == len(cr.true_force_n) == n, corner
        np.testing.assert_array_equal(cr.force_n, ref.force_n)  # the layout changes nothing
        np.testing.assert_array_equal(cr.true_force_n, ref.true_force_n)
        np.testing.assert_array_equal(cr.road_m, ref.road_m)
    for side in "LR":  # from the one packed frame: the rear road is the front's, delayed
        front, rear = run.corners[f"F{side}"].road_m, run.corners[f"R{side}"].road_m
        np.testing.assert_allclose(rear[k:], front[:-k], atol=1e-4)


@pytest.mark.slow
def test_a_recording_of_the_fd_bench_reviews_every_corner_against_its_truth(tmp_path, capsys):
    import json

    from gateway.cli import main
    from gateway.config import load_config

    sc = load_scenario("vehicle-iso-c").with_overrides(duration_s=1.0)
    config = dataclasses.replace(
        load_config(FD_CONFIG), stale_after_s=1.0, record_dir=tmp_path, corners=("FL", "RR")
    )
    run = run_lockstep(sc, config)
    files = sorted(tmp_path.rglob("*.mcap"))
    assert main(["review", *map(str, files), "--json"]) == 0  # the recording's own DBC
    s = json.loads(capsys.readouterr().out)
    for corner in ("FL", "RR"):
        c = s["corners"][corner]
        want = bus_force_nrmse(
            run.corners[corner].force_n, run.corners[corner].true_force_n, sc.sample_rate_hz
        )
        assert c["force_nrmse"] == pytest.approx(want, rel=1e-9), corner


def test_one_corner_alone_on_the_fd_bench_marks_only_its_truth_valid():
    from gateway.bus.codec import NetworkCodec
    from gateway.bus.truth import corner_truth
    from gateway.config import load_config
    from gateway.sim.emulator import Emulator

    sc = load_scenario("vehicle-iso-c").with_overrides(duration_s=0.01)
    config = load_config(FD_CONFIG)
    codec = NetworkCodec(FD_DBC)
    with (
        can.Bus(interface="virtual", channel="fd-one-corner") as tx,
        can.Bus(interface="virtual", channel="fd-one-corner") as rx,
    ):
        emu = Emulator(sc, config, tx, corner="RL", codec=codec)
        emu.send_sample()
        assert emu.k == emu.plant.k == 1 and emu.samples == emu.plant.samples == 11
        frames = []
        while (m := rx.recv(timeout=0.0)) is not None:
            frames.append(m)
    truth = codec["TRUTH"]
    (frame,) = [m for m in frames if m.arbitration_id == truth.frame_id]
    assert frame.is_fd and frame.bitrate_switch and truth.check(frame.data)[0]
    decoded = truth.decode(frame.data)
    assert decoded["CornerValid"] == 0b0100
    assert corner_truth(truth, decoded, "FL") is None
    rl = corner_truth(truth, decoded, "RL")
    expect = Plant(sc.corner("RL")).sample()
    assert rl is not None and rl["TrueDamperForce"] == pytest.approx(expect.force_n, abs=0.005)


# --------------------------------------------------------------- one corner of a vehicle
def test_simulate_writes_the_corner_asked_of_a_vehicle(tmp_path, capsys):
    from gateway.cli import main
    from gateway.offline import read_samples
    from gateway.sim.plant import simulate

    out = tmp_path / "rr.csv"
    args = ["simulate", "vehicle-iso-c", "--duration", "0.2", "-o", str(out)]
    assert main([*args, "--corner", "RR"]) == 0
    got = read_samples(out).true_force_n
    assert got is not None
    sc = load_scenario("vehicle-iso-c").with_overrides(duration_s=0.2)
    rr, fl = simulate(sc.corner("RR")), simulate(sc.corner("FL"))
    np.testing.assert_allclose(got, rr.force_n, atol=1e-6)
    assert not np.allclose(got, fl.force_n, atol=1e-3)
    capsys.readouterr()
    assert main(args) == 2  # a vehicle needs its corner
    assert "choose it with --corner" in capsys.readouterr().err
    assert main(["simulate", "iso-c", "--corner", "RR", "-o", str(tmp_path / "x.csv")]) == 2
    assert "one-corner scenario" in capsys.readouterr().err


@pytest.mark.slow
def test_the_accuracy_bench_evaluates_each_corner_of_a_vehicle():
    import importlib.util
    from pathlib import Path

    from gateway.observer import ObserverFile

    path = Path(__file__).resolve().parent.parent / "bench" / "accuracy" / "accuracy.py"
    spec = importlib.util.spec_from_file_location("accuracy_bench_corner", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    ob = ObserverFile.load(None)
    sc = load_scenario("vehicle-iso-c")
    small = {"observer": ob, "paper": ob, "v0.1.0": ob}
    rows = {c: bench.evaluate("vehicle-iso-c", small, c) for c in ("FL", "RL")}
    assert rows["FL"]["scenario"] == sc.corner("FL").name != rows["RL"]["scenario"]
    assert rows["FL"]["nrmse"]["observer"] != rows["RL"]["nrmse"]["observer"]


def test_emulate_on_the_fd_bench_sends_fd_frames_and_one_truth_frame_per_sample():
    from gateway.bus.codec import NetworkCodec
    from gateway.bus.truth import corner_truth
    from gateway.cli import main

    channel = "emulate-vehicle-fd"
    capture = can.Bus(interface="virtual", channel=channel)
    try:
        args = ["emulate", "--config", FD_CONFIG, "--scenario", "vehicle-iso-c"]
        args += ["--duration", "0.05", "--pacing", "realtime", "-i", "virtual", "-c", channel]
        assert main(args) == 0
        frames = []
        while (m := capture.recv(timeout=0.0)) is not None:
            frames.append(m)
    finally:
        capture.shutdown()
    codec = NetworkCodec(FD_DBC)
    truth = codec["TRUTH"]
    assert frames and all(m.is_fd and m.bitrate_switch for m in frames)
    packed = [truth.decode(m.data) for m in frames if m.arbitration_id == truth.frame_id]
    assert len(packed) == 51 and all(p["CornerValid"] == 0b1111 for p in packed)
    sc = load_scenario("vehicle-iso-c").with_overrides(duration_s=0.05)
    for corner in ("FL", "RR"):
        road = [corner_truth(truth, p, corner)["RoadDisplacement"] for p in packed]  # type: ignore[index]
        np.testing.assert_allclose(road, Plant(sc.corner(corner)).ex.road_m, atol=1e-4)
