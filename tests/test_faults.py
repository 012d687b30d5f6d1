"""The loop under bus and sensor faults, through Gateway.handle with receive timestamps."""

import functools
import math
import time
from dataclasses import replace

import can
import numpy as np
import pytest

from gateway.bus.codec import NetworkCodec, Status
from gateway.config import Config
from gateway.errors import ConfigError
from gateway.recording.writer import open_recorder
from gateway.runtime import Gateway
from gateway.sim import load_scenario
from gateway.sim.faults import (
    Fault,
    FaultInjector,
    FaultPlan,
    faults_from_mapping,
    frame_stream,
    parse_fault_flag,
)
from gateway.sim.plant import simulate

A = 1.0  # fault start in the runs below


@functools.cache
def _sim(duration_s: float = 2.5):
    return simulate(replace(load_scenario("iso-c"), duration_s=duration_s))


def _run(faults=(), *, seed=1, duration_s=2.5, gw=None):
    sim = _sim(duration_s)
    gw = gw or Gateway(Config(), observer=None)
    loop = gw.corners["RL"]
    inj = FaultInjector(FaultPlan(tuple(faults), seed), "RL") if faults else None
    ks, ts, fs, ss = [], [], [], []
    for t, msg, k in frame_stream(sim, loop.accel, loop.duty, None, inj):
        out = gw.handle(msg, t)
        if out is not None:
            v = loop.force.decode(out.data)
            ks.append(k), ts.append(t), fs.append(v["DamperForce"]), ss.append(v["Status"])
    return sim, gw, np.array(ks), np.array(ts), np.array(fs), np.array(ss)


def _err(sim, k, t, f, lo=0.5, hi=1e9):
    m = (t >= lo) & (t < hi) & (k >= 0)
    return float(np.sqrt(np.mean((f[m] - sim.force_n[k[m]]) ** 2)))


@functools.cache
def _base():
    sim, _, k, t, f, _ = _run()
    return _err(sim, k, t, f)


@functools.cache
def _base_error(duration_s: float):
    """|F̂ − F| of the fault-free run, per sample index."""
    sim, _, k, _, f, _ = _run(duration_s=duration_s)
    e = np.full(len(sim.force_n), np.inf)
    e[k] = np.abs(f - sim.force_n[k])
    return e


def _recovery(sim, k, t, f, s, end):
    """From ``end`` until the force error stays within the fault-free run's error + 1 % of
    the true force span (the observer's own error is not the fault's) and the status is OK."""
    span = sim.force_n.max() - sim.force_n.min()
    base = _base_error(float(sim.scenario.duration_s))[k]
    bad = (t >= end) & ((np.abs(f - sim.force_n[k]) > base + 0.01 * span) | (s != Status.OK))
    return float(t[bad][-1] - end) if bad.any() else 0.0


@pytest.mark.slow
def test_random_loss_is_bridged_with_the_gain_switched(monkeypatch):
    import gateway.runtime.corner as corner

    sim, gw, k, t, f, _ = _run([Fault("drop", rate=0.3)])
    c = gw.corners["RL"].counters
    assert c.lost == c.bridged > 600 and c.gain_switched > 0.5 * c.bridged / 2
    ours = _err(sim, k, t, f)
    assert ours <= 3.0 * _base()  # the goal at 30 % loss
    monkeypatch.setattr(corner, "loss_gain", lambda observer_file: None)
    monkeypatch.setattr(corner, "INTERPOLATE_MAX", 0)  # prediction alone, the loop before
    sim, gw, k, t, f, _ = _run([Fault("drop", rate=0.3)])
    assert ours < 0.3 * _err(sim, k, t, f)


def test_random_loss_at_10_percent_costs_at_most_half_again():
    sim, gw, k, t, f, _ = _run([Fault("drop", rate=0.1)])
    c = gw.corners["RL"].counters
    assert c.lost == c.bridged > 150 and c.resets == 0 and c.sensor_faults == 0
    assert _err(sim, k, t, f) <= 1.5 * _base()  # the goal at 10 % loss


def test_rare_single_gaps_cost_less_with_the_switched_gain_than_interpolated(monkeypatch):
    import gateway.runtime.corner as corner

    sim, gw, k, t, f, _ = _run([Fault("drop", rate=0.01)])
    c = gw.corners["RL"].counters
    assert c.lost > 10 and c.interpolated == 0 and 0 < c.gain_switched <= c.lost
    ours = _err(sim, k, t, f)
    monkeypatch.setattr(corner, "loss_gain", lambda observer: None)  # interpolated instead
    sim, gw, k, t, f, _ = _run([Fault("drop", rate=0.01)])
    assert gw.corners["RL"].counters.interpolated > 10
    assert ours < _err(sim, k, t, f) and ours <= 1.15 * _base()


def test_a_swapped_frame_costs_at_most_its_own_sample():
    sim, gw, k, t, f, _ = _run([Fault("reorder", rate=0.01)])
    c = gw.corners["RL"].counters
    assert c.late > 5 and c.lost == c.late and c.repaired == c.late
    assert _err(sim, k, t, f) <= 1.2 * _base()


@pytest.mark.parametrize("n", [14, 15, 29, 44])
def test_long_gaps_are_counted_by_arrival_time(n):
    _, gw, *_ = _run([Fault("drop", start_s=A, duration_s=(n - 0.5) * 1e-3)])
    c = gw.corners["RL"].counters
    assert c.lost == n and c.repeated == 0 and c.late == 0


def test_a_counter_restart_loses_nothing():
    sim, gw, k, t, f, _ = _run([Fault("restart_counter", start_s=A)])
    c = gw.corners["RL"].counters
    assert c.restarts == 1 and c.lost == 0 and c.bridged == 0
    assert len(k) >= len(sim.time_s) - 1  # at most the held-back first frame unanswered
    assert _err(sim, k, t, f) <= 1.02 * _base()


# the last counter before the restart: 9, 13, 2, 0, 1 (sample k carries k mod 15)
@pytest.mark.parametrize("start", [0.9995, 1.0035, 1.0075, 1.0055, 1.0065])
def test_a_restart_at_any_counter_disturbs_at_most_one_sample(start):
    sim, gw, k, t, f, _ = _run([Fault("restart_counter", start_s=start)])
    c = gw.corners["RL"].counters
    assert c.restarts + c.lost >= 1 and c.bridged <= 1
    assert c.repeated + c.late <= 1  # the first of the new sequence, held back at most
    assert _err(sim, k, t, f) <= 1.02 * _base()  # the observer kept the sample clock


def test_counter_restarts_at_random_times_cost_nothing():
    sim, gw, k, t, f, _ = _run([Fault("restart_counter", rate=2e-3)], seed=4)
    c = gw.corners["RL"].counters
    assert c.restarts >= 2 and c.bridged <= c.restarts
    assert _err(sim, k, t, f) <= 1.05 * _base()


@pytest.mark.parametrize("distance", [2, 3])
def test_a_frame_later_than_its_neighbour_costs_at_most_its_own_sample(distance):
    sim, gw, k, t, f, _ = _run([Fault("reorder", rate=0.01, distance=distance)])
    c = gw.corners["RL"].counters
    assert c.late > 5 and c.lost == c.late and c.restarts == 0
    assert _err(sim, k, t, f) <= 1.2 * _base()


def test_bursty_loss_has_the_rate_and_burst_length_asked_for():
    inj = FaultInjector(FaultPlan((Fault("bursty_drop", rate=0.2, burst=5),), 7), "RL")
    gw = Gateway(Config())
    codec = gw.corners["RL"].accel
    msg = can.Message(arbitration_id=codec.frame_id, data=codec.encode({}, 0))
    lost = [not inj.frames(i * 1e-3, "accel", msg, codec) for i in range(40000)]
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, np.array(lost, int), 0])))[::2]
    assert np.mean(lost) == pytest.approx(0.2, abs=0.02)
    assert np.mean(runs) == pytest.approx(5.0, rel=0.1)


def test_bursty_loss_is_bridged_without_a_flag_or_a_reset():
    sim, gw, k, t, f, s = _run([Fault("bursty_drop", rate=0.1, burst=4)])
    c = gw.corners["RL"].counters
    assert c.lost > 150 and c.resets == 0 and not np.any(s == Status.SENSOR_FAULT)
    assert _err(sim, k, t, f) <= 3.0 * _base()


@pytest.mark.parametrize(("value", "channel"), [(30.0, "sprung"), (-60.0, "unsprung")])
def test_a_single_spike_is_refused_on_its_own_frame(value, channel):
    sim, _, k, t, f, s = _run(
        [Fault("offset", start_s=A, duration_s=0.9e-3, value=value, channel=channel)]
    )
    at = int(np.flatnonzero(k == round(A * 1e3))[0])
    assert s[at] == Status.SENSOR_FAULT and np.sum(s == Status.SENSOR_FAULT) == 1
    assert _err(sim, k, t, f) <= 1.05 * _base()


@pytest.mark.parametrize("name", ["iso-d-lowpass-100-2nd", "iso-d-everything"])
def test_no_sensor_fault_on_a_plausible_rough_run(name):
    """The innovation limit (10 σ) leaves the heaviest-tailed shipped scenarios alone."""
    sim = simulate(replace(load_scenario(name), duration_s=3.0))
    gw = Gateway(Config(corners=("RL",)))
    loop = gw.corners["RL"]
    for t, msg, _ in frame_stream(sim, loop.accel, loop.duty, None, None):
        gw.handle(msg, t)
    assert loop.counters.sensor_fault_frames == 0 and loop.counters.resets == 0


@pytest.mark.parametrize("channel", ["sprung", "both"])
def test_a_sensor_stuck_at_zero_is_flagged_within_50_ms(channel):
    sim, _, k, t, f, s = _run([Fault("constant", start_s=A, duration_s=0.5, channel=channel)])
    flagged = t[(t >= A) & (s == Status.SENSOR_FAULT)]
    assert flagged.size and flagged[0] - A <= 0.05
    assert _recovery(sim, k, t, f, s, A + 0.5) <= 0.5


def test_a_drifting_offset_is_added_as_asked():
    inj = FaultInjector(FaultPlan((Fault("drift", start_s=1.0, value=0.5),), 0), "RL")
    codec = Gateway(Config()).corners["RL"].accel
    assert inj.values(0.5, 1.0, 2.0, codec) == (1.0, 2.0)
    assert inj.values(3.0, 1.0, 2.0, codec) == pytest.approx((2.0, 3.0))


def test_counter_15_with_a_valid_crc_is_rejected_on_both_kinds():
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    for codec in (loop.accel, loop.duty):
        data = bytearray(codec.encode({"SprungAccel": 5.0, "DutyCycle": 0.7}, 0))
        data[1] |= 0x0F
        data[0] = codec.crc(data)
        x = loop.observer.x.copy()
        assert (
            gw.handle(
                can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False), 0.0
            )
            is None
        )
        np.testing.assert_array_equal(loop.observer.x, x)
    assert loop.counters.bad_counter == 2 and loop.counters.bad_crc == 0
    assert loop.u == 0.0 and loop.counters.duty == 0 and loop.counters.accel == 0


def test_wrong_dlc_is_counted_as_wrong_length():
    _, gw, *_ = _run([Fault("wrong_length", rate=0.02)])
    c = gw.corners["RL"].counters
    assert c.wrong_length > 10 and c.bad_crc == 0


def test_stuck_values_are_flagged_within_50_ms_and_the_estimate_recovers():
    sim, gw, k, t, f, s = _run([Fault("stuck", start_s=A, duration_s=1.0)], duration_s=3.0)
    flagged = t[(t >= A) & (s == Status.SENSOR_FAULT)]
    assert flagged.size and flagged[0] - A <= 0.050
    assert _recovery(sim, k, t, f, s, A + 1.0) <= 0.5
    assert gw.corners["RL"].counters.sensor_faults == 1


def test_railed_values_are_flagged_at_once_and_the_force_stays_plausible():
    sim, gw, k, t, f, s = _run([Fault("railed", start_s=A, duration_s=0.2)])
    during = (t >= A) & (t < A + 0.2)
    assert np.all(s[during] == Status.SENSOR_FAULT)
    span = sim.force_n.max() - sim.force_n.min()
    assert np.max(np.abs(f)) < 1.5 * span and np.max(np.abs(f)) <= gw.corners["RL"].force_limit_n
    assert _recovery(sim, k, t, f, s, A + 0.2) <= 0.5


def test_duty_frames_stopped_is_degraded_after_the_timeout():
    _, _, _, t, _, s = _run([Fault("duty_stop", start_s=A, duration_s=0.5)])
    degraded = t[(t >= A) & (s == Status.DEGRADED)]
    assert degraded.size and 0.090 <= degraded[0] - A <= 0.112
    assert np.all(s[t > A + 0.52] == Status.OK)


def test_duplicates_and_a_babbling_node_do_not_touch_the_estimate():
    sim, gw, k, t, f, _ = _run(
        [
            Fault("duplicate", rate=0.05),
            Fault("babble", start_s=A, duration_s=0.5, rate_hz=3000, frame_id=0x001),
        ]
    )
    c = gw.corners["RL"].counters
    assert c.repeated > 50 and c.rejected == c.repeated and c.lost == 0
    assert _err(sim, k, t, f) <= 1.01 * _base()


def test_a_babbler_on_the_sensor_id_is_rejected_and_does_little_harm():
    """Random payloads on the accelerometer's own ID: 1 in 256 passes the CRC."""
    sim, gw, k, t, f, _ = _run([Fault("babble", start_s=A, duration_s=0.5, rate_hz=3000)])
    c = gw.corners["RL"].counters
    assert c.bad_crc > 1000 and c.errors == 0 and c.accel == len(sim.time_s)
    assert _err(sim, k, t, f) <= 3.0 * _base()


def test_a_dbc_lacking_a_signal_is_refused_at_start(tmp_path):
    with open("dbc/damper_bench.dbc") as f:
        text = f.read()
    bad = tmp_path / "bad.dbc"
    bad.write_text(
        text.replace(
            ' SG_ UnsprungAccel : 32|16@1- (0.005,0) [-163.84|163.835] "m/s^2" GATEWAY\n', "", 4
        )
    )
    with pytest.raises(ConfigError, match=r"message ACCEL_RL has no signal 'UnsprungAccel'"):
        Gateway(Config(dbc=bad))


def test_an_exception_in_one_frame_is_contained_and_the_corner_reset(monkeypatch):
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    accel = loop.accel
    calls = {"n": 0}
    real = loop.observer.after_step  # what every step, compiled path or not, goes through

    def flaky(*a, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("boom")
        return real(*a, **kw)

    monkeypatch.setattr(loop.observer, "after_step", flaky)
    outs = [
        gw.handle(
            can.Message(
                arbitration_id=accel.frame_id,
                is_extended_id=False,
                data=accel.encode({"SprungAccel": 0.1}, i),
            ),
            i * 1e-3,
        )
        for i in range(6)
    ]
    assert outs[2] is None and all(o is not None for o in outs[3:])
    assert loop.counters.errors == 1 and loop.counters.resets == 1
    assert loop.force.decode(outs[3].data)["Status"] == Status.RESET


def test_a_diverging_observer_is_reset_and_nan_never_reaches_the_encoder():
    gw = Gateway(Config())
    loop = gw.corners["RL"]
    accel = loop.accel

    def msg(i: int) -> can.Message:
        return can.Message(
            arbitration_id=accel.frame_id,
            is_extended_id=False,
            data=accel.encode({"SprungAccel": 0.1}, i),
        )

    gw.handle(msg(0), 0.0)
    loop.observer.x_prior[:] = np.nan
    out = gw.handle(msg(1), 1e-3)
    v = loop.force.decode(out.data)
    assert v["Status"] == Status.RESET and math.isfinite(v["DamperForce"])
    assert loop.counters.resets == 1 and np.all(np.isfinite(loop.observer.x))


def test_faults_table_and_flags_parse_and_refuse_clearly():
    plan = faults_from_mapping(
        {
            "seed": 4,
            "fault": [{"kind": "drop", "rate": 0.1, "burst": 3, "corner": "RL", "start_s": 1}],
        }
    )
    assert plan.seed == 4 and plan.faults[0] == Fault(
        "drop", start_s=1.0, rate=0.1, burst=3, corner="RL"
    )
    assert parse_fault_flag("stuck:start_s=2,duration_s=0.5,channel=sprung") == Fault(
        "stuck", start_s=2.0, duration_s=0.5, channel="sprung"
    )
    with pytest.raises(ConfigError, match=r"faults.fault\[0\]: kind = 'explode'"):
        faults_from_mapping({"fault": [{"kind": "explode"}]})
    with pytest.raises(ConfigError, match=r"rate = 2.0: expected 0 … 1"):
        faults_from_mapping({"fault": [{"kind": "drop", "rate": 2.0}]})


@pytest.mark.slow
def test_a_fault_run_is_reproducible():
    a = _run([Fault("drop", rate=0.1), Fault("reorder", rate=0.02)], seed=5)
    b = _run([Fault("drop", rate=0.1), Fault("reorder", rate=0.02)], seed=5)
    np.testing.assert_array_equal(a[4], b[4])
    assert a[1].counters() == b[1].counters()


def test_scenario_faults_table(tmp_path):
    from gateway.sim import load_scenario as load

    p = tmp_path / "s.toml"
    p.write_text(
        'name = "x"\nduration_s = 1.0\n[faults]\nseed = 2\n'
        '[[faults.fault]]\nkind = "drop"\nrate = 0.2\n'
    )
    sc = load(p)
    assert sc.faults == FaultPlan((Fault("drop", rate=0.2),), 2)
    p.write_text('name = "x"\n[faults]\n[[faults.fault]]\nkind = "drop"\nspeed = 1\n')
    with pytest.raises(ConfigError, match="unknown key 'speed'"):
        load(p)


def test_network_codec_require_names_message_and_signal():
    with pytest.raises(ConfigError, match=r"message DUTY_RL has no signal 'Nope'"):
        NetworkCodec().require("DUTY_RL", ("Nope",))


def test_jitter_below_a_period_costs_nothing():
    sim, gw, k, t, f, _ = _run([Fault("delay", jitter_s=0.9e-3)])
    c = gw.corners["RL"].counters
    assert c.lost == c.late == c.unexpected == 0
    assert _err(sim, k, t, f) <= 1.05 * _base()


@pytest.mark.slow
def test_a_faulted_run_replays_bit_for_bit(tmp_path, default_observer):
    """Everything the loop adds is derived from the frames and their timestamps."""
    import glob

    from gateway.recording.reader import read_recordings
    from gateway.recording.replay import rerun
    from gateway.sim.loopback import run_lockstep

    sc = replace(
        load_scenario("iso-c"),
        duration_s=0.8,
        faults=FaultPlan(
            (
                Fault("drop", rate=0.1),
                Fault("reorder", rate=0.03),
                Fault("bad_counter", rate=0.02),
                Fault("restart_counter", start_s=0.3515),
                Fault("stuck", start_s=0.5, duration_s=0.05),
                Fault("duplicate", rate=0.05),
            ),
            seed=6,
        ),
    )
    run = run_lockstep(
        sc, Config(stale_after_s=1.0, record_dir=tmp_path), observer=default_observer
    )
    c = run.gateway.corners["RL"].counters
    assert c.lost and c.late and c.bad_counter and c.restarts and c.sensor_faults and c.repeated
    rec = read_recordings(sorted(glob.glob(str(tmp_path / "**" / "*.mcap"), recursive=True)))
    r = rerun(rec, default_observer, NetworkCodec(), ("RL",))
    assert r.compared > 600 and r.all_identical, r


@pytest.mark.slow
def test_a_faulted_real_time_run_replays_bit_for_bit(tmp_path, default_observer):
    """Paced at 1 kHz the arrival times count (gaps, restarts): the replay decides alike."""
    import glob
    import threading

    from gateway.config import BusConfig
    from gateway.recording.reader import read_recordings
    from gateway.recording.replay import rerun
    from gateway.sim.emulator import Emulator

    config = Config(
        bus=BusConfig("virtual", "faults-realtime"), stale_after_s=1.0, record_dir=tmp_path
    )
    gw = Gateway(
        config,
        observer=default_observer,
        recorder=open_recorder(config, observer_file=default_observer),
    )
    gw.open()
    thread = threading.Thread(target=gw.run, daemon=True)
    thread.start()
    bus = config.bus.open()
    sc = replace(
        load_scenario("iso-c"),
        duration_s=1.0,
        faults=FaultPlan(
            (
                Fault("drop", start_s=0.3, duration_s=0.0205),
                Fault("drop", rate=0.05),
                Fault("reorder", rate=0.02),
                Fault("restart_counter", start_s=0.6015),
            ),
            seed=2,
        ),
    )
    try:
        Emulator(sc, config, bus, pacing="realtime").run()
        c = gw.corners["RL"].counters
        seen, deadline = -1, time.monotonic() + 20.0
        while time.monotonic() < deadline:  # every frame sent handled (a loaded machine lags)
            time.sleep(0.3)
            if c.accel + c.rejected == seen:
                break
            seen = c.accel + c.rejected
    finally:
        gw.stop()
        thread.join(10)
        bus.shutdown()
    c = gw.corners["RL"].counters
    assert c.lost > 40 and c.late > 0
    rec = read_recordings(sorted(glob.glob(str(tmp_path / "**" / "*.mcap"), recursive=True)))
    r = rerun(rec, default_observer, NetworkCodec(), ("RL",))
    assert r.compared > 800 and r.all_identical, r


def test_a_noise_burst_is_flagged_and_the_estimate_caught_up_with_after_it():
    """Every frame a few σ off: flagged on the sustained innovation; refused frames widen
    the gate by the covariance they leave, so the drifted prediction is not locked out."""
    sim, _, k, t, f, s = _run([Fault("noise_burst", start_s=A, duration_s=0.3, value=5.0)])
    during = (t >= A + 0.01) & (t < A + 0.3)
    assert np.mean(s[during] == Status.SENSOR_FAULT) > 0.5
    assert _recovery(sim, k, t, f, s, A + 0.3) <= 0.5
    assert np.all(s[t > A + 0.8] == Status.OK)
    # the default's slowest error modes (0.1/s) leave a little of the burst after 0.5 s
    assert _err(sim, k, t, f, lo=A + 0.8) <= 1.25 * _err(*_base_run(), lo=A + 0.8)


def _base_run():
    sim, _, k, t, f, _ = _run()
    return sim, k, t, f


@pytest.mark.slow
def test_the_bank_bridges_alike_with_one_covariance_per_member(monkeypatch):
    import gateway.observer.bridging as bridging
    import gateway.runtime.corner as corner

    shared = _run([Fault("drop", rate=0.3)])
    monkeypatch.setattr(corner, "loss_gain", lambda obs: bridging.loss_gain(obs, per_member=True))
    sim, gw, k, t, f, _ = _run([Fault("drop", rate=0.3)])
    loop = gw.corners["RL"]
    assert loop.loss_gain is not None
    rows = loop.loss_gain.rows  # a bank with sensor hypotheses: every member but the probe
    assert (
        loop.loss_gain.P_bar.shape[0]
        == (len(loop.observer.members) if rows is None else len(rows))
        > 1
    )
    assert loop.counters.gain_switched > 100
    ours = _err(sim, k, t, f)
    assert ours <= 3.0 * _base() and ours == pytest.approx(_err(*shared[:1], *shared[2:5]), rel=0.1)


def _before(monkeypatch, obj, name, first) -> None:
    """``obj.name`` calls ``first(*args, **kwargs)`` first."""
    call = getattr(obj, name)

    def wrapped(*args, **kwargs):
        first(*args, **kwargs)
        return call(*args, **kwargs)

    monkeypatch.setattr(obj, name, wrapped)


@pytest.mark.slow
def test_the_state_a_stuck_run_goes_back_to_is_the_one_it_was_taken_at(monkeypatch):
    """The state after a step on moving values is copied only when the observer next moves
    otherwise (``Corner._keep_snapshot``): the same answers, bit for bit, as with it copied
    before every change of the observer, here across stuck runs that start while a fault
    episode is still clearing (a step, then the model's), or after a lost frame, among
    lost and late frames."""
    faults = [Fault("drop", rate=0.02), Fault("reorder", rate=0.01)]
    for start in (0.6, 1.2, 1.8):  # two railed frames, one moving, then stuck
        faults += [
            Fault("railed", start_s=start - 5e-4, duration_s=0.002, channel="sprung"),
            Fault("stuck", start_s=start + 0.0025, duration_s=0.05),
        ]
    faults += [  # stuck, its first repeat lost: bridged before the run is seen
        Fault("stuck", start_s=2.2025, duration_s=0.05),
        Fault("drop", start_s=2.2035, duration_s=0.001),
    ]
    lazy, eager = Gateway(Config()), Gateway(Config())
    loop = eager.corners["RL"]
    loop.set_fast(False)  # every step through Observer.step, copied before it
    for name in ("step", "skip", "restore", "reset"):  # copied before any change: eagerly
        _before(monkeypatch, loop.observer, name, lambda *_, **__: loop._keep_snapshot())
    undone, copies = [], []
    _before(monkeypatch, lazy.corners["RL"], "_undo_stuck", lambda: undone.append(1))
    _before(  # the stuck run's snapshot (the loss gain's and a repair's take none into)
        monkeypatch,
        lazy.corners["RL"].observer,
        "snapshot",
        lambda into=None: copies.append(1) if into is not None else None,
    )
    inj = FaultInjector(FaultPlan(tuple(faults), 3), "RL")
    answered = 0
    for t, msg, _ in frame_stream(_sim(2.5), loop.accel, loop.duty, None, inj):
        a, b = lazy.handle(msg, t), eager.handle(msg, t)
        assert (a is None) == (b is None)
        if a is not None:
            assert a.data == b.data, t
            answered += 1
    assert lazy.counters() == eager.counters()
    assert len(undone) == 4 and lazy.corners["RL"].counters.sensor_faults >= 6
    assert len(copies) < answered / 4  # a copy on a few frames, not on every one
