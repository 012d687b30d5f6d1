"""Mean-square stability of the error under random measurement loss (design.intermittent)."""

import numpy as np
import pytest

from design.intermittent import certify, max_loss_rate, ms_radius
from gateway.observer import stability_margin


def _scalar(a: float, closed: float) -> dict[str, np.ndarray]:
    """e⁺ = a e on a loss, a (1 − m) e = closed · e on an update."""
    return {
        "F": np.array([[a]]),
        "B_phi": np.zeros((1, 1)),
        "Gamma": np.zeros((1, 1)),
        "C": np.array([[1.0]]),
        "M": np.array([[1.0 - closed / a]]),
    }


def test_scalar_loss_rate_limit_is_the_analytic_one():
    m = _scalar(1.02, 0.5)
    p_crit = (1 - 0.25) / (1.02**2 - 0.25)  # (1 − p) 0.25 + p a² = 1
    assert ms_radius(m, 0.3, 0.0) == pytest.approx(0.7 * 0.25 + 0.3 * 1.02**2)
    p, cert = max_loss_rate(m, 0.0, steps=10)
    assert cert is not None and cert.verified
    assert p_crit - 0.002 <= p <= p_crit
    assert not certify(m, min(0.99, p_crit + 0.01), 0.0).verified


def test_lossless_radius_is_the_squared_spectral_radius(default_observer):
    m, u_max = default_observer.matrices, default_observer.u_max
    rho, _ = stability_margin(m, u_max)
    assert ms_radius(m, 0.0, u_max) == pytest.approx(rho**2, rel=1e-9)


def test_shipped_gain_is_mean_square_stable_under_loss_for_every_duty_cycle(default_observer):
    m, u_max = default_observer.matrices, default_observer.u_max
    assert ms_radius(m, 0.3, u_max) < 1.0
    cert = certify(m, 0.1, u_max)  # any θ sequence in [0, u_max]
    assert cert.verified and cert.margin > 0
    assert np.all(np.linalg.eigvalsh(cert.P) > 0)


def _loss_gain(observer_file, **kw):
    from gateway.observer import Observer
    from gateway.observer.bridging import loss_gain

    gain = loss_gain(Observer(observer_file), **kw)
    assert gain is not None
    return gain


def test_the_designed_gain_returns_only_when_every_direction_is_back(default_observer):
    """After a gap the Kalman gain runs until P ⪯ r P̄ in every direction, not on a trace
    the force states' N² dominate: the velocity error a gap leaves is back too."""
    from gateway.observer.bridging import RETURN_FACTOR

    lg = _loss_gain(default_observer, per_member=False)
    lg.gap(20)
    assert lg.ratios(lg.P)[0] > 10 * RETURN_FACTOR
    steps = 0
    while lg.P is not None:
        Pp, PCt, S = lg._next_prior()
        K = lg.kalman()
        assert K is not None and np.allclose(K, PCt @ np.linalg.inv(S))  # the Kalman gain
        steps += 1
        assert steps < 5000
    IK = np.eye(K.shape[1]) - K @ lg.C
    P = IK @ Pp @ np.swapaxes(IK, -1, -2) + K @ lg.V @ np.swapaxes(K, -1, -2)
    assert lg.ratios(P)[0] <= RETURN_FACTOR
    velocity = default_observer.state_names.index("sprung_velocity_mps")
    if lg.states is not None:  # a padded bank: the covariance is of the design's states
        velocity = int(np.flatnonzero(lg.states[0] == velocity)[0])
    assert P[0, velocity, velocity] <= RETURN_FACTOR * lg.P_bar[0, velocity, velocity]
    assert lg.gain() is None  # the designed M from then on


def test_the_designed_gain_keeps_a_returned_covariance_below_r_times_its_steady_state(
    default_observer,
):
    """Φ_M(r P̄) = r P̄ − (r − 1) Q ⪯ r P̄: once back, M keeps the bound (and decays to P̄)."""
    lg = _loss_gain(default_observer, per_member=False)
    F, C, M, W, V, Pb = lg.F[0], lg.C[0], lg.M[0], lg.W[0], lg.V, lg.P_bar[0]
    IMC = np.eye(len(F)) - M @ C
    P = 1.5 * Pb
    for _ in range(200):
        P = IMC @ (F @ P @ F.T + W) @ IMC.T + M @ V @ M.T
        assert np.linalg.eigvalsh(1.5 * Pb - P).min() >= -1e-12 * np.abs(Pb).max()
    assert lg.ratios(P[None])[0] < 1.5


def test_each_member_of_a_bank_has_its_own_kalman_gain(default_observer):
    if not default_observer.members:
        pytest.skip("the default observer has no adaptation bank")
    lg = _loss_gain(default_observer)
    covered = len(default_observer.members) if lg.rows is None else len(lg.rows)
    assert lg.P_bar.shape[0] == covered > 1
    lg.gap(5)
    _, PCt, S = lg._next_prior()
    K = lg.kalman()
    assert K is not None and K.shape[0] == covered
    assert np.allclose(K, PCt @ np.linalg.inv(S))
    assert not np.allclose(K[0], K[-1])  # the members' C differ, so do their gains


def test_the_cholesky_test_agrees_with_the_eigenvalues(default_observer):
    lg = _loss_gain(default_observer)
    rng = np.random.default_rng(3)
    for _ in range(20):
        X = (
            rng.normal(size=lg.P_bar.shape)
            * np.sqrt(np.abs(np.diagonal(lg.P_bar, axis1=1, axis2=2)))[:, :, None]
        )
        P = lg.P_bar * rng.uniform(0.5, 1.6) + 0.05 * X @ np.swapaxes(X, -1, -2)
        lam = lg.ratios(P).max()
        if abs(lam - 1.5) > 1e-6:
            assert lg.within(P, 1.5) == (lam < 1.5)


def test_a_larger_sensor_noise_takes_a_smaller_kalman_gain(default_observer):
    lg = _loss_gain(default_observer, per_member=False)
    lg.gap(10)
    saved = lg.save()
    _, PCt, S = lg._next_prior()
    K1 = lg.kalman()
    lg.restore(saved)
    K4 = lg.kalman(noise_scale=4.0)
    assert K1 is not None and K4 is not None
    assert np.allclose(K4, PCt @ np.linalg.inv(S + 3.0 * lg.V))
    assert np.linalg.norm(K4) < np.linalg.norm(K1)
