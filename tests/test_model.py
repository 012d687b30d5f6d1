import math

import numpy as np
import pytest
import scipy.linalg

from gateway.errors import ParameterError
from gateway.model import OFFSET_NAMES, Parameters, QuarterCar, SensorDynamics, estimation_model


def test_matrices_match_hand_computed_values():
    q = QuarterCar()
    # row 2: ms z̈s = -(ks + k0) x1 - c0 x2 + c0 x4 - Fer
    assert q.A[1, 0] == pytest.approx(-(1396 + 170.4) / 2.27)
    assert q.A[1, 1] == pytest.approx(-68.83 / 2.27)
    assert q.A[1, 4] == pytest.approx(-1 / 2.27)
    # row 4: mus z̈us = (ks + k0) x1 + c0 (x2 - x4) - kt x3 + Fer
    assert q.A[3, 2] == pytest.approx(-12270 / 0.25)
    assert q.A[4, 4] == pytest.approx(-1 / 0.043)
    assert q.B[4, 0] == pytest.approx(28.07 / 0.043)
    np.testing.assert_array_equal(q.C, q.A[[1, 3]])
    np.testing.assert_array_equal(q.Gamma, [[218.16, 21.0, 0.0, -21.0, 0.0]])
    np.testing.assert_array_equal(q.H, [[170.4, 68.83, 0.0, -68.83, 1.0]])


def test_force_balance_and_rhs():
    q = QuarterCar()
    x = np.array([2e-3, 0.1, -1e-4, -0.2, 3.0])
    fd = 170.4 * 2e-3 + 68.83 * (0.1 + 0.2) + 3.0
    assert q.force(x) == pytest.approx(fd)
    zs, zus = q.accelerations(x)
    assert 2.27 * zs == pytest.approx(-1396 * 2e-3 - fd)
    assert 0.25 * zus == pytest.approx(1396 * 2e-3 + fd - 12270 * -1e-4)
    dx = q.rhs(x, 0.4, road_velocity=0.05)
    assert dx[2] == pytest.approx(-0.2 - 0.05)
    assert dx[4] == pytest.approx((28.07 * 0.4 * math.tanh(218.16 * 2e-3 + 21 * 0.3) - 3.0) / 0.043)


def test_zoh_is_the_matrix_exponential():
    q = QuarterCar()
    Ad, Bd, _ = q.discretize(1e-3)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(q.A * 1e-3), rtol=1e-12)
    # Bd = A⁻¹ (Ad − I) B
    np.testing.assert_allclose(Bd, np.linalg.solve(q.A, (Ad - np.eye(5)) @ q.B), rtol=1e-8)


@pytest.mark.parametrize(
    "name,value,fragment",
    [
        ("ms", -1.0, "'ms' = -1.0 kg"),
        ("tau", 0.0, "'tau' = 0.0 s"),
        ("kt", float("nan"), "'kt' = nan"),
        ("c0", "a lot", "expected a number"),
    ],
)
def test_parameter_validation_names_parameter_value_and_rule(name, value, fragment):
    with pytest.raises(ParameterError, match=fragment):
        Parameters(**{name: value})


def test_parameters_from_toml(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[parameters]\nms = 3.0\n")
    assert Parameters.from_toml(f).ms == 3.0
    f.write_text("[parameters]\nmass = 3.0\n")
    with pytest.raises(ParameterError, match=r"p.toml: unknown parameter 'mass'"):
        Parameters.from_toml(f)


def test_body_force_state_enters_sprung_mass():
    q = QuarterCar()
    est = estimation_model(q, body_force_bandwidth=30.0)
    assert est.state_names[-1] == "body_force_n" and est.nstates == 6
    assert est.A[1, 5] == pytest.approx(1 / 2.27) and est.C[0, 5] == pytest.approx(1 / 2.27)
    assert est.A[5, 5] == -30.0 and est.H[0, 5] == 0.0
    np.testing.assert_array_equal(est.A[:5, :5], q.A)


def _observable(A: np.ndarray, C: np.ndarray) -> bool:
    """PBH test: rank [A − λI; C] = n at every eigenvalue λ of A."""
    n = A.shape[0]
    return all(
        np.linalg.matrix_rank(np.vstack([A - lam * np.eye(n), C]), tol=1e-9) == n
        for lam in np.linalg.eigvals(A)
    )


@pytest.mark.parametrize(
    "sensor",
    [
        None,
        SensorDynamics(cutoff_hz=150.0),
        SensorDynamics(cutoff_hz=100.0, order=2, delay_s=0.002),
    ],
)
def test_offsets_are_observable_with_the_body_force_present(sensor):
    est = estimation_model(QuarterCar(), 30.0, offsets=True, sensor=sensor)
    assert est.state_names[-2:] == OFFSET_NAMES and est.state_names[5] == "body_force_n"
    assert _observable(est.A, est.C)
    # the offsets enter the measurements only, never the force or the dynamics
    assert np.all(est.H[0, -2:] == 0) and np.all(est.A[:, -2:] == 0)
    np.testing.assert_array_equal(est.C[:, -2:], np.eye(2))
    # without the offsets' random walk there is nothing else to tell a constant offset from:
    # the mechanical part has no equilibrium with a non-zero acceleration
    assert abs(np.linalg.det(est.A[:6, :6])) > 0


def test_sensor_model_has_unit_dc_gain_and_its_cutoff():
    import scipy.signal

    for order in (1, 2, 3):
        Af, Bf, Cf, Df = SensorDynamics(cutoff_hz=100.0, order=order).state_space()
        _, h = scipy.signal.freqresp(
            scipy.signal.StateSpace(Af, Bf, Cf, Df), [1e-3, 2 * math.pi * 100]
        )
        assert abs(h[0]) == pytest.approx(1.0, abs=1e-9)
        assert abs(h[1]) == pytest.approx(2**-0.5, rel=1e-6)  # −3 dB at the cut-off
    assert SensorDynamics().ideal and SensorDynamics().state_space()[0].shape == (0, 0)


def test_sensor_states_filter_the_true_accelerations():
    q = QuarterCar()
    est = estimation_model(q, sensor=SensorDynamics(cutoff_hz=200.0))
    assert est.nstates == 7
    x = np.array([2e-3, 0.1, -1e-4, -0.2, 3.0, 0.0, 0.0])
    # at rest the sensor states equal the true accelerations: measured y = C x
    Af, Bf, _, _ = SensorDynamics(cutoff_hz=200.0).state_space()
    s = -np.linalg.solve(Af, Bf) * q.accelerations(x[:5])
    x[5:] = s[0]
    np.testing.assert_allclose(est.C @ x, q.accelerations(x[:5]), rtol=1e-12)


@pytest.mark.parametrize(
    "kwargs,fragment",
    [({"cutoff_hz": -1.0}, "cutoff_hz"), ({"order": 7}, "order"), ({"delay_s": 0.5}, "delay_s")],
)
def test_sensor_model_rejects_bad_values(kwargs, fragment):
    with pytest.raises(ParameterError, match=fragment):
        SensorDynamics(**kwargs)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
@pytest.mark.parametrize("cutoff_hz", [None, 80.0, 150.0, 300.0])
@pytest.mark.parametrize("delay_s", [0.0, 0.001, 0.003])
def test_the_sensor_realization_is_scipy_signals(order, cutoff_hz, delay_s):
    import scipy.signal

    z, p, k = np.zeros(0), np.zeros(0), 1.0
    if cutoff_hz is not None:
        z, p, k = scipy.signal.butter(order, 2 * np.pi * cutoff_hz, analog=True, output="zpk")
    if delay_s > 0:
        z, p, k = np.append(z, 2.0 / delay_s), np.append(p, -2.0 / delay_s), -k
    mine = SensorDynamics(cutoff_hz, order, delay_s).state_space()
    if len(p) == 0:
        assert mine[0].shape == (0, 0) and mine[3][0, 0] == k
        return
    for a, b in zip(mine, scipy.signal.zpk2ss(z, p, k), strict=True):
        np.testing.assert_array_equal(a, np.atleast_2d(np.real(b)))


@pytest.mark.slow
def test_the_daemon_bridges_sensor_hypotheses_without_scipy_signal():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from gateway.config import Config\n"
        "from gateway.runtime import Gateway\n"
        "Gateway(Config(corners=('FL', 'RR')))\n"
        "print(sorted(m for m in sys.modules if m.startswith(('scipy.signal', 'scipy.stats'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
