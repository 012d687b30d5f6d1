"""Each scenario effect does what its equation says, and bad tables are refused by name."""

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.cli import main
from gateway.errors import ConfigError
from gateway.model import Parameters, QuarterCar
from gateway.sim import (
    TABLE2_ORDER,
    DamperModel,
    DutySchedule,
    Iso8608Road,
    Scenario,
    SensorEffects,
    load_scenario,
    scenario_from_mapping,
    shipped_scenarios,
    table2_box,
    table2_draw,
    table2_vertex,
)
from gateway.sim.plant import Plant, PlantStepper, SensorAxis, simulate


def base(**changes) -> Scenario:
    sc = Scenario(
        name="t",
        duration_s=1.0,
        noise_rms_mps2=0.0,
        seed=5,
        road=Iso8608Road("C", 20.0, 0.2, 5),
        duty=DutySchedule("switching", seed=5),
    )
    return dataclasses.replace(sc, **changes)


# ----------------------------------------------------------------------------- sensors
def test_constant_offset_shifts_each_axis_by_exactly_that():
    ideal = simulate(base(noise_rms_mps2=0.05))
    off = simulate(base(noise_rms_mps2=0.05, sensors=SensorEffects(offset_mps2=(0.15, -0.10))))
    np.testing.assert_allclose(
        off.accel - ideal.accel, np.tile([0.15, -0.10], (len(off.accel), 1)), rtol=0, atol=1e-12
    )
    np.testing.assert_array_equal(off.force_n, ideal.force_n)  # the plant is untouched


def test_drift_adds_its_random_walk_to_the_measurements_and_nothing_else():
    from gateway.sim.plant import excitation

    sc = base(noise_rms_mps2=0.05, sensors=SensorEffects(drift_mps2_per_sqrt_s=(0.01, 0.02)))
    ideal = simulate(base(noise_rms_mps2=0.05))
    drifting = simulate(sc)
    np.testing.assert_allclose(
        drifting.accel - ideal.accel, excitation(sc).drift, rtol=0, atol=1e-12
    )


@pytest.mark.parametrize("order", [1, 2, 3, 4])
@pytest.mark.parametrize("cutoff_hz", [100.0, 150.0, 400.0])
def test_low_pass_is_minus_3_db_at_its_cutoff_and_steeper_with_order(order, cutoff_hz):
    h = 1e-4
    t = np.arange(int(0.4 / h)) * h

    def gain(f_hz: float) -> float:
        ax = SensorAxis(cutoff_hz, order, 0.0, h)
        out = []
        for v in np.sin(2 * math.pi * f_hz * t):
            ax.feed(v)
            out.append(ax.read())
        steady = np.asarray(out[len(out) // 2 :])
        return math.sqrt(2.0) * float(np.std(steady))

    assert 20 * math.log10(gain(cutoff_hz)) == pytest.approx(-3.0103, abs=0.01)
    # an octave above, the analog Butterworth's 1/√(1 + (f/fc)^2n) (bilinear: within 1 dB)
    analog = -10 * math.log10(1 + 2.0 ** (2 * order))
    assert 20 * math.log10(gain(2 * cutoff_hz)) == pytest.approx(analog, abs=1.0)


@pytest.mark.parametrize("delay_ms", [1.0, 3.0])
def test_sensor_delay_shifts_the_measurements_by_that_many_samples(delay_ms):
    ideal = simulate(base())
    late = simulate(base(sensors=SensorEffects(delay_s=(delay_ms * 1e-3, delay_ms * 1e-3))))
    d = int(delay_ms)  # at 1 kHz
    np.testing.assert_allclose(late.accel[d:], ideal.accel[:-d], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(late.accel[:d], np.zeros((d, 2)))  # the plant at rest before


def test_a_delay_between_samples_reads_the_signal_between_samples():
    # the same plant sampled at 2 kHz (the same 0.1 ms plant step): its odd samples are the
    # instants half-way between the 1 kHz ones
    const = DutySchedule("constant", value=0.4)
    fast = simulate(base(duty=const, sample_rate_hz=2000.0))
    late = simulate(base(duty=const, sensors=SensorEffects(delay_s=(0.5e-3, 0.0))))
    np.testing.assert_allclose(late.accel[1:, 0], fast.accel[1:-1:2, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(late.accel[:, 1], fast.accel[::2, 1], rtol=0, atol=1e-9)


def test_drift_is_a_random_walk_of_the_asked_intensity():
    sigma = 0.02
    sc = base(
        duration_s=20.0,
        road=Iso8608Road("A", 20.0, 0.2, 1),
        sensors=SensorEffects(drift_mps2_per_sqrt_s=(sigma, sigma)),
    )
    from gateway.sim.plant import excitation

    drift = excitation(sc).drift
    assert np.all(drift[0] == 0.0)
    steps = np.diff(drift, axis=0)
    assert np.std(steps) == pytest.approx(sigma * math.sqrt(1e-3), rel=0.02)
    assert abs(np.corrcoef(steps[:-1, 0], steps[1:, 0])[0, 1]) < 0.03  # independent steps


# ----------------------------------------------------------------------------- actuator
def test_actuator_delay_applies_each_command_that_much_later():
    duty = DutySchedule("steps", times_s=(0.0, 0.3, 0.6), values=(0.2, 1.0, 0.0))
    sim = simulate(base(duty=duty, actuator_delay_s=0.010))
    np.testing.assert_array_equal(sim.duty_applied[10:], sim.duty_cycle[:-10])
    assert np.all(sim.duty_applied[:10] == 0.2)
    prompt = simulate(base(duty=duty))
    np.testing.assert_array_equal(prompt.duty_applied, prompt.duty_cycle)
    # the ER force answers 10 ms later: the plant differs only after the first step
    diff = np.abs(sim.force_n - prompt.force_n)
    assert diff[:300].max() < 1e-12 < diff[300:].max()


# ----------------------------------------------------------------------------- damper
def dahl_loop_area(fh: float, delta: float, amplitude: float) -> float:
    """∮ fh·w dx of the Dahl model under x = X sin ωt (steady state): 2 fh [2X − (1 + w1) δ
    (1 − e^(−2X/δ))], with w1 = tanh(X/δ) the value at the turning points."""
    w1 = math.tanh(amplitude / delta)
    return 2 * fh * (2 * amplitude - (1 + w1) * delta * (1 - math.exp(-2 * amplitude / delta)))


def hysteresis_loop(damper: DamperModel, amplitude: float, cycles: int = 3):
    stepper = PlantStepper(QuarterCar(), damper=damper)
    w, omega, h = 0.0, 2 * math.pi * 2.0, 1e-5
    xs, ws = [], []
    for i in range(int(cycles / 2.0 / h)):  # RK4 on w alone, x(t) prescribed
        t = i * h
        v = lambda s: amplitude * omega * math.cos(omega * s)  # noqa: E731
        k1 = stepper.hysteresis_rate(v(t), w)
        k2 = stepper.hysteresis_rate(v(t + h / 2), w + h / 2 * k1)
        k3 = stepper.hysteresis_rate(v(t + h / 2), w + h / 2 * k2)
        k4 = stepper.hysteresis_rate(v(t + h), w + h * k3)
        w += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(amplitude * math.sin(omega * (t + h)))
        ws.append(w)
    last = int(1 / 2.0 / h)  # the last whole cycle
    return np.array(xs[-last:]), damper.hysteresis_force_n * np.array(ws[-last:])


@pytest.mark.parametrize("amplitude", [0.5e-3, 2e-3, 8e-3])
def test_dahl_loop_encloses_its_analytic_area(amplitude):
    damper = DamperModel(hysteresis="dahl", hysteresis_force_n=3.0, hysteresis_deflection_m=1e-3)
    x, fh = hysteresis_loop(damper, amplitude)
    area = float(np.sum(0.5 * (fh[1:] + fh[:-1]) * np.diff(x)))  # ∮ F dx: dissipated, > 0
    assert area == pytest.approx(dahl_loop_area(3.0, 1e-3, amplitude), rel=2e-3)
    assert np.max(np.abs(fh)) < 3.0  # saturates at fh


def test_bouc_wen_saturates_at_its_bound():
    damper = DamperModel(
        hysteresis="bouc-wen",
        hysteresis_force_n=5.0,
        hysteresis_deflection_m=1e-3,
        hysteresis_beta=0.3,
        hysteresis_gamma=0.2,
        hysteresis_exponent=2.0,
    )
    _, fh = hysteresis_loop(damper, 0.02)
    bound = 5.0 * (0.3 + 0.2) ** (-1 / 2.0)  # |w| → (β + γ)^(−1/n)
    assert np.max(np.abs(fh)) == pytest.approx(bound, rel=1e-3)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-0.05, 0.05), min_size=5, max_size=5),
    st.floats(0.3, 2.0),
    st.floats(0.3, 2.0),
)
def test_asymmetry_scales_c0_by_the_sign_of_the_deflection_velocity(x, rebound, compression):
    q = QuarterCar()
    real = PlantStepper(q, damper=DamperModel(rebound=rebound, compression=compression))
    v = x[1] - x[3]
    factor = rebound if v > 0 else compression
    assert real.force(x) == pytest.approx(
        float(q.force(np.array(x))) + (factor - 1) * q.params.c0 * v, abs=1e-9
    )


def test_truth_is_the_real_force_and_the_accelerations_follow_it(tmp_path):
    sc = base(
        damper=DamperModel(rebound=1.3, compression=0.7, hysteresis="dahl", hysteresis_force_n=3.0)
    )
    sim = simulate(sc)
    q = QuarterCar(sc.parameters)
    model_force = q.force(sim.states)
    extra = sim.force_n - model_force
    v = sim.states[:, 1] - sim.states[:, 3]
    c = np.where(v > 0, 0.3, -0.3) * q.params.c0 * v
    np.testing.assert_allclose(extra, c + 3.0 * sim.hysteresis_w, atol=1e-9)
    p = sc.parameters  # Newton on the sprung mass
    np.testing.assert_allclose(
        sim.accel_true[:, 0], (-p.ks * sim.states[:, 0] - sim.force_n) / p.ms, atol=1e-9
    )
    assert np.std(sim.hysteresis_w) > 0.1


def test_simulate_writes_the_real_force_as_the_truth(tmp_path):
    scen = tmp_path / "h.toml"
    scen.write_text(
        'duration_s = 0.5\n[road]\nkind = "iso8608"\n[duty]\nkind = "switching"\n'
        '[damper]\nhysteresis = "dahl"\nhysteresis_force_n = 4.0\n'
    )
    out = tmp_path / "h.csv"
    assert main(["simulate", str(scen), "-o", str(out)]) == 0
    table = np.genfromtxt(out, delimiter=",", names=True)
    sim = simulate(load_scenario(scen))
    np.testing.assert_allclose(table["true_damper_force_n"], sim.force_n, rtol=1e-7, atol=1e-9)
    assert np.max(np.abs(table["true_damper_force_n"] - QuarterCar().force(sim.states))) > 1.0


# ----------------------------------------------------------------------------- Table 2
def test_every_vertex_is_a_corner_of_the_box_in_product_order():
    nominal = Parameters()
    box = table2_box(nominal)
    for index, signs in enumerate(itertools.product((-1, 1), repeat=len(TABLE2_ORDER))):
        p = table2_vertex(nominal, index)
        for name, s in zip(TABLE2_ORDER, signs, strict=True):
            assert getattr(p, name) == pytest.approx(box[name][0 if s < 0 else 1], rel=1e-12)
        text = "".join("+" if s > 0 else "-" for s in signs)
        assert table2_vertex(nominal, text) == p
    assert table2_vertex(nominal, 0).ms == pytest.approx(0.5 * nominal.ms)
    assert table2_vertex(nominal, 1023).tau == pytest.approx(1.2 * nominal.tau)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_random_draws_stay_inside_the_box(seed):
    nominal = Parameters()
    p = table2_draw(nominal, seed)
    for name, (lo, hi) in table2_box(nominal).items():
        assert lo <= getattr(p, name) <= hi
    assert table2_draw(nominal, seed) == p  # seeded: reproducible


def test_plant_table_resolves_vertex_draw_and_relative():
    road = {"kind": "flat"}
    v = scenario_from_mapping(
        {"road": road, "plant": {"vertex": "+---------"}, "parameters": {"ms": 3.0}}
    )
    assert v.parameters.ms == pytest.approx(4.5) and v.parameters.tau == pytest.approx(0.8 * 0.043)
    assert v.effects() == ("plant",) and v.plant == "vertex +---------"
    assert scenario_from_mapping(
        {"road": road, "plant": {"vertex": 512}}
    ).parameters.ms == pytest.approx(1.5 * 2.27)
    d = scenario_from_mapping({"road": road, "plant": {"draw": 4}})
    assert d.parameters == table2_draw(Parameters(), 4)
    r = scenario_from_mapping({"road": road, "plant": {"relative": {"ms": 0.3, "c0": -0.2}}})
    assert r.parameters.ms == pytest.approx(1.3 * 2.27) and r.parameters.c0 == pytest.approx(
        0.8 * 68.83
    )
    assert r.parameters.ks == Parameters().ks


# ----------------------------------------------------------------------------- files
def test_shipped_effect_scenarios_are_iso_c_or_d_with_u_switching_at_1_khz():
    effects = set()
    for name in shipped_scenarios():
        sc = load_scenario(name)
        if not sc.effects():
            continue
        effects.update(sc.effects())
        assert isinstance(sc.road, Iso8608Road) and sc.road.road_class in "CD", name
        assert sc.duty.kind == "switching" and (sc.duty.low, sc.duty.high) == (0.0, 1.0), name
        assert sc.sample_rate_hz == 1000.0, name
    assert effects == {
        "offset",
        "drift",
        "low-pass",
        "sensor delay",
        "actuator delay",
        "asymmetry",
        "hysteresis",
        "plant",
    }
    real = load_scenario("realistic")
    assert real.sensors.offset_mps2 == (0.15, -0.10) and real.sensors.cutoff_hz == (150.0, 150.0)
    assert real.actuator_delay_s == pytest.approx(0.002) and real.plant.startswith("vertex")


def test_faults_table_is_parsed_into_a_plan(tmp_path):
    f = tmp_path / "f.toml"
    f.write_text(
        '[road]\nkind = "flat"\n[faults]\nseed = 3\n'
        '[[faults.fault]]\nkind = "stuck"\nstart_s = 2.0\nduration_s = 1.0\n'
    )
    plan = load_scenario(f).faults
    assert plan.seed == 3 and [(x.kind, x.start_s, x.duration_s) for x in plan.faults] == [
        ("stuck", 2.0, 1.0)
    ]


def test_the_plant_streams_what_simulate_returns():
    sc = base(
        duration_s=0.3,
        noise_rms_mps2=0.05,
        sensors=SensorEffects(
            offset_mps2=(0.1, 0.0),
            cutoff_hz=(150.0, 150.0),
            delay_s=(0.001, 0.0),
            drift_mps2_per_sqrt_s=(0.01, 0.01),
        ),
        actuator_delay_s=0.002,
        damper=DamperModel(hysteresis="dahl", hysteresis_force_n=2.0),
    )
    sim = simulate(sc)
    plant = Plant(sc)
    for k in range(plant.samples):
        s = plant.sample()
        assert s.accel == tuple(sim.accel[k]) and s.force_n == sim.force_n[k]
        plant.advance()
    assert plant.done


BAD = [
    ("[sensors]\noffset_mps2 = [0.1]\n", "sensors.offset_mps2"),
    ('[sensors]\noffset_mps2 = "big"\n', "sensors.offset_mps2"),
    ("[sensors]\ndrift_mps2_per_sqrt_s = -0.1\n", "sensors.drift_mps2_per_sqrt_s"),
    ("[sensors]\ncutoff_hz = 0\n", "sensors.cutoff_hz"),
    ("[sensors]\ncutoff_hz = 150.0\norder = 1.5\n", "sensors.order"),
    ("[sensors]\ncutoff_hz = 150.0\norder = 12\n", "sensors.order"),
    ("[sensors]\norder = 2\n", "sensors.order"),
    ("[sensors]\ndelay_ms = -1\n", "sensors.delay_ms"),
    ("[sensors]\ngain = 2\n", "sensors.gain"),
    ('[actuator]\ndelay_ms = "2 ms"\n', "actuator.delay_ms"),
    ("[actuator]\nlag_ms = 2\n", "actuator.lag_ms"),
    ("[damper]\nrebound = -1\n", "damper.rebound"),
    ('[damper]\nhysteresis = "lugre"\n', "damper.hysteresis"),
    ("[damper]\nhysteresis_force_n = 3.0\n", "damper.hysteresis_force_n"),
    ('[damper]\nhysteresis = "dahl"\nhysteresis_beta = 0.5\n', "damper.hysteresis_beta"),
    (
        '[damper]\nhysteresis = "bouc-wen"\nhysteresis_beta = 0.2\nhysteresis_gamma = 0.5\n',
        "damper.hysteresis_beta",
    ),
    (
        '[damper]\nhysteresis = "dahl"\nhysteresis_deflection_m = 0\n',
        "damper.hysteresis_deflection_m",
    ),
    ("[plant]\nvertex = 1024\n", "plant.vertex"),
    ('[plant]\nvertex = "++"\n', "plant.vertex"),
    ("[plant]\nvertex = true\n", "plant.vertex"),
    ("[plant]\ndraw = -3\n", "plant.draw"),
    ("[plant]\ndraw = 1\nvertex = 3\n", "[plant] takes one of"),
    ("[plant]\nrelative = {mass = 0.3}\n", "plant.relative.mass"),
    ("[plant]\nrelative = {ms = -1.5}\n", "plant.relative.ms"),
    ("[sensors]\ncutoff_hz = 4600.0\n", "sensors.cutoff_hz"),
    ("sensors = 3\n", "[sensors]"),
    ("faults = 3\n", "[faults]"),
]


@pytest.mark.parametrize("snippet,key", BAD)
def test_bad_values_name_the_file_and_the_key(tmp_path, snippet, key):
    f = tmp_path / "bad.toml"
    head, tables = (snippet, "") if not snippet.startswith("[") else ("", snippet)
    f.write_text(head + '[road]\nkind = "flat"\n' + tables)
    with pytest.raises(ConfigError) as err:
        load_scenario(f)
    assert str(f) in str(err.value) and key in str(err.value)


def test_a_low_pass_band_limits_the_sensor_noise_too():
    from gateway.sim.plant import excitation

    sc = base(
        duration_s=30.0,
        noise_rms_mps2=0.05,
        sensors=SensorEffects(cutoff_hz=(150.0, None), order=(1, 1)),
    )
    noise = excitation(sc).noise
    # white over 0 … 500 Hz through 1/(1 + (f/fc)²): rms² = σ²·fc·atan(500/fc)/500
    expected = 0.05 * math.sqrt(150.0 * math.atan(500.0 / 150.0) / 500.0)
    assert np.std(noise[:, 0]) == pytest.approx(expected, rel=0.03)
    assert np.std(noise[:, 1]) == pytest.approx(0.05, rel=0.03)  # the ideal axis


def test_the_emulator_puts_the_effects_on_the_bus():
    from gateway.bus.codec import NetworkCodec
    from gateway.config import Config
    from gateway.sim.loopback import run_lockstep

    sc = dataclasses.replace(load_scenario("iso-d-everything"), duration_s=0.5)
    config = Config(stale_after_s=1.0)
    run = run_lockstep(sc, config)
    codec = NetworkCodec(config.dbc)
    accel = codec[config.message("accel", config.corners[0])]
    sent = np.array(
        [
            [v["SprungAccel"], v["UnsprungAccel"]]
            for v in (
                accel.decode(m.data) for m in run.frames if m.arbitration_id == accel.frame_id
            )
        ]
    )
    sim = simulate(sc)
    np.testing.assert_allclose(sent, sim.accel, atol=0.0025 + 1e-9)  # the DBC's 0.005 steps
    np.testing.assert_allclose(run.true_force_n, sim.force_n, atol=0.005 + 1e-9)
