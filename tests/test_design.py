import math

import numpy as np
import pytest

from design import lmi
from design.paper import PUBLISHED_L
from design.spec import DesignSpec
from design.synthesize import design
from gateway.errors import DesignError
from gateway.model import QuarterCar, SensorModel, estimation_model


def test_default_design_is_verified():
    result = design(DesignSpec())
    assert result.verification.passed and len(result.verification.checks) >= 10
    cert = result.observer.certificate
    assert cert["spectral_radius"] < cert["pole_radius"] < 1.0
    assert cert["gamma"] > 0 and cert["h2_force_rms_bound_n"] > 0


def test_h2_lmi_recovers_the_kalman_filter_when_there_is_no_nonlinearity():
    spec = DesignSpec(body_force_rms=0.0, offset_drift=0.0, sensor=SensorModel())
    est = estimation_model(QuarterCar())
    plant = lmi.DiscretePlant.build(est, spec.dt, spec.input_psd(), spec.noise_rms_mps2)
    fd = lmi.synthesize_filter(plant, objective="h2", u_max=0.0, radius=0.9999999, backoff=1e-4)
    # the Kalman filter's posterior rms force error is plant.force_scale, the H2 optimum
    assert fd.h2_bound == pytest.approx(plant.force_scale, rel=0.02)
    M_k, _, _ = lmi.kalman_filter(plant.Ad, plant.Ew, plant.C, np.eye(2))
    np.testing.assert_allclose(plant.scale_gain(fd.M), M_k, atol=0.05 * np.abs(M_k).max())


def test_verification_refuses_a_wrong_solution():
    spec = DesignSpec(body_force_rms=0.0, offset_drift=0.0, sensor=SensorModel())
    plant = lmi.DiscretePlant.build(estimation_model(QuarterCar()), spec.dt, spec.input_psd(),
                                    spec.noise_rms_mps2)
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
    assert poles.real.min() < -1e6                 # ≈ −8.2e6 rad/s
    assert abs(poles.real).min() < 1e-3            # one pole at ≈ 0


def test_spec_rejects_bad_values():
    with pytest.raises(DesignError, match="200 … 2000 Hz"):
        DesignSpec(rate_hz=5000)
    with pytest.raises(DesignError, match="unknown method"):
        DesignSpec(method="magic")


def test_told_the_sensor_the_design_records_it_and_gains(default_observer):
    from gateway.metrics import nrmse
    from gateway.observer import Observer
    from gateway.plant import simulate
    from gateway.scenarios import load_scenario
    told = design(DesignSpec(sensor=SensorModel(cutoff_hz=150.0))).observer
    assert told.sensor == SensorModel(cutoff_hz=150.0) and told.to_dict()["sensor"]["cutoff_hz"] == 150.0
    assert sum(n.startswith("sensor_") for n in told.state_names) == 2
    sim = simulate(load_scenario("iso-c-lowpass-150").with_overrides(duration_s=3.0))
    ours = nrmse(Observer(told).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s)
    untold = nrmse(Observer(default_observer).run(sim.accel, sim.duty_cycle)[0], sim.force_n,
                   sim.time_s)
    assert ours < 0.5 * untold


def test_cli_rejects_a_bad_sensor_model(capsys):
    from gateway.cli import main
    assert main(["design", "--sensor-order", "9", "--out", "/nonexistent/x.json"]) == 2
    assert "order" in capsys.readouterr().err
