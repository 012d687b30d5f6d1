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
