import math

import numpy as np
import pytest
import scipy.linalg

from gateway.errors import ParameterError
from gateway.model import Parameters, QuarterCar, estimation_model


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
    Ad, Bd, Ed = q.discretize(1e-3)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(q.A * 1e-3), rtol=1e-12)
    # Bd = A⁻¹ (Ad − I) B
    np.testing.assert_allclose(Bd, np.linalg.solve(q.A, (Ad - np.eye(5)) @ q.B), rtol=1e-8)


@pytest.mark.parametrize("name,value,fragment", [
    ("ms", -1.0, "'ms' = -1.0 kg"), ("tau", 0.0, "'tau' = 0.0 s"),
    ("kt", float("nan"), "'kt' = nan"), ("c0", "a lot", "expected a number")])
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
