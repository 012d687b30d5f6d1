import math
import re

import numpy as np
import pytest
from conftest import default_design

from design import lmi
from design.paper import PUBLISHED_L
from design.spec import DesignSpec
from design.synthesize import design
from gateway.errors import DesignError
from gateway.model import QuarterCar, SensorDynamics, estimation_model


@pytest.mark.slow
def test_default_design_is_verified():
    result = default_design()
    assert result.verification is not None
    assert result.verification.passed and len(result.verification.checks) >= 10
    cert = result.observer.certificate
    assert cert["spectral_radius"] < cert["pole_radius"] < 1.0
    assert cert["gamma"] > 0 and cert["h2_force_rms_bound_n"] > 0


def test_h2_lmi_recovers_the_kalman_filter_when_there_is_no_nonlinearity():
    spec = DesignSpec(body_force_rms=0.0, offset_drift=0.0, sensor=SensorDynamics())
    est = estimation_model(QuarterCar())
    plant = lmi.DiscretePlant.build(est, spec.dt, spec.input_psd(), spec.noise_rms_mps2)
    fd = lmi.synthesize_filter(plant, objective="h2", u_max=0.0, radius=0.9999999, backoff=1e-4)
    # the Kalman filter's posterior rms force error is plant.force_scale, the H2 optimum
    assert fd.h2_bound == pytest.approx(plant.force_scale, rel=0.02)
    M_k = lmi.kalman_filter(plant.Ad, plant.Ew, plant.C, np.eye(2))[0]
    np.testing.assert_allclose(plant.scale_gain(fd.M), M_k, atol=0.05 * np.abs(M_k).max())


def test_verification_refuses_a_wrong_solution():
    spec = DesignSpec(body_force_rms=0.0, offset_drift=0.0, sensor=SensorDynamics())
    plant = lmi.DiscretePlant.build(
        estimation_model(QuarterCar()), spec.dt, spec.input_psd(), spec.noise_rms_mps2
    )
    fd = lmi.synthesize_filter(plant, objective="hinf", u_max=1.0, radius=0.995)
    M_bad = plant.scale_gain(fd.M) * 3.0
    ver = lmi.verify_filter(plant, M_bad, np.eye(plant.n), u_max=1.0, radius=0.995, gamma=fd.gamma)
    assert not ver.passed
    with pytest.raises(DesignError, match="verification failed"):
        ver.raise_if_failed("test")


def test_theorem1_as_published_is_infeasible():
    with pytest.raises(DesignError, match=r"Theorem 1 \(ε = 2, u_max = 1\).*infeasible"):
        lmi.paper_theorem1(QuarterCar(), epsilon=2.0, u_max=1.0)


def test_theorem1_with_free_epsilon_at_small_duty_cycle_gives_sqrt2():
    cd = lmi.paper_theorem1(QuarterCar(), epsilon=None, u_max=0.1)
    assert cd.gamma == pytest.approx(math.sqrt(2), abs=2e-3)
    assert cd.verification.passed
    assert np.all(cd.poles.real < 0)


def test_published_gain_is_stiff_and_marginal():
    poles = np.linalg.eigvals(QuarterCar().A - PUBLISHED_L @ QuarterCar().C)
    assert poles.real.min() < -1e6  # ≈ −8.2e6 rad/s
    assert abs(poles.real).min() < 1e-3  # one pole at ≈ 0


def test_spec_rejects_bad_values():
    with pytest.raises(DesignError, match="200 … 2000 Hz"):
        DesignSpec(rate_hz=5000)
    with pytest.raises(DesignError, match="unknown method"):
        DesignSpec(method="magic")


@pytest.mark.slow
def test_told_the_sensor_the_design_records_it_and_gains(default_observer):
    from gateway.observer import Observer
    from gateway.sim import load_scenario
    from gateway.sim.plant import simulate
    from gateway.util.metrics import nrmse

    told = design(DesignSpec(sensor=SensorDynamics(cutoff_hz=150.0))).observer
    assert told.sensor == SensorDynamics(cutoff_hz=150.0)
    assert told.to_dict()["sensor"]["cutoff_hz"] == 150.0
    assert sum(n.startswith("sensor_") for n in told.state_names) == 2
    sim = simulate(load_scenario("iso-c-lowpass-150").with_overrides(duration_s=3.0))
    ours = nrmse(Observer(told).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s)
    ideal = default_design().observer  # one gain, for an ideal sensor
    untold = nrmse(Observer(ideal).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s)
    assert ours < 0.5 * untold
    # the default's bank tells the 150 Hz low-pass from the noise floor: as good as told
    bank = Observer(default_observer).run(sim.accel, sim.duty_cycle)[0]
    assert nrmse(bank, sim.force_n, sim.time_s) < 1.3 * ours


def test_cli_rejects_a_bad_sensor_model(capsys):
    from gateway.cli import main

    assert main(["design", "--sensor-order", "9", "--out", "/nonexistent/x.json"]) == 2
    assert "order" in capsys.readouterr().err


def _toml(tmp_path, text):
    f = tmp_path / "design.toml"
    f.write_text(text)
    return f


def test_design_toml_holds_the_sensor_and_the_adaptation(tmp_path):
    from design.spec import spec_from_toml

    f = _toml(
        tmp_path,
        "decay_rate = 0.5\nnoise_rms_mps2 = [0.04, 0.06]\n"
        "[sensor]\ncutoff_hz = 400\norder = 2\n"
        "[adaptation]\nms = [1.0, 1.3]\nc0 = [1.0]\nswitch_ratio = 0.1\n"
        "[parameters]\nms = 2.5\n",
    )
    spec = spec_from_toml(f)
    assert spec.sensor == SensorDynamics(cutoff_hz=400.0, order=2)
    assert spec.adapt_ms == (1.0, 1.3) and spec.adapt_c0 == (1.0,)
    assert spec.selection["switch_ratio"] == 0.1 and spec.selection["settle_s"] == 2.0
    assert spec.decay_rate == 0.5 and spec.noise_rms_mps2 == (0.04, 0.06)
    assert spec.parameters.ms == 2.5 and spec.parameters.c0 == 68.83
    assert spec_from_toml(f, decay_rate=2.0).decay_rate == 2.0  # an override wins
    assert spec.to_dict()["selection"]["switch_ratio"] == 0.1


@pytest.mark.slow
def test_design_cli_writes_what_the_toml_asks_for(tmp_path, capsys):
    from gateway.cli import main
    from gateway.observer import ObserverFile

    f = _toml(
        tmp_path, "[sensor]\ncutoff_hz = 300\n[adaptation]\nms = [1.0, 1.3]\nswitch_ratio = 0.15\n"
    )
    out = tmp_path / "o.json"
    assert main(["design", "--spec", str(f), "--decay-rate", "0.5", "--out", str(out)]) == 0
    ob = ObserverFile.load(out)
    assert ob.sensor == SensorDynamics(cutoff_hz=300.0)
    assert ob.adaptation["switch_ratio"] == 0.15 and len(ob.members) == 2
    assert [p.ms for p, _ in ob.members] == pytest.approx([2.27, 1.3 * 2.27])
    assert ob.design["decay_rate"] == 0.5 and ob.design["adapt_ms"] == [1.0, 1.3]


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("bogus = 1\n", "unknown key 'bogus'"),
        ("decay_rate = 'fast'\n", "decay_rate = 'fast': expected a number"),
        ("[adaptation]\nswitch_ratio = 1.5\n", "switch_ratio: expected < 1"),
        ("[adaptation]\nnis = 1.0\n", "[adaptation]: unknown key 'nis'"),
        ("[adaptation]\nms = [0.2]\n", "Table 2 box"),
        ("[sensor]\norder = 7\n", "order"),
        ("sensor = 3\n", "[sensor] must be a table"),
        ("decay_rate = \n", "not valid TOML"),
    ],
)
def test_design_toml_errors_name_the_file_and_the_key(tmp_path, capsys, text, fragment):
    from design.spec import spec_from_toml
    from gateway.cli import main

    f = _toml(tmp_path, text)
    with pytest.raises(DesignError, match=re.escape(fragment)) as err:
        spec_from_toml(f)
    assert str(f) in str(err.value)
    assert main(["design", "--spec", str(f), "--out", str(tmp_path / "x.json")]) == 2
    assert fragment in capsys.readouterr().err and not (tmp_path / "x.json").exists()


def test_the_shipped_design_toml_is_the_default_with_the_bank():
    from pathlib import Path

    from design.spec import ADAPT_C0, ADAPT_MS, spec_from_toml
    from gateway.observer import ObserverFile

    toml = Path(__file__).resolve().parents[1] / "design" / "observer.toml"
    spec = spec_from_toml(toml)
    assert spec == DesignSpec(
        adapt_ms=ADAPT_MS, adapt_c0=ADAPT_C0, sensor_hypotheses=True, asymmetry=True
    )
    assert ObserverFile.load().design == spec.to_dict()  # the shipped file is this design
