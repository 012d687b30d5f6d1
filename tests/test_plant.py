import dataclasses

import numpy as np
import scipy.signal

from gateway.model import QuarterCar
from gateway.sim import (
    ISO8608_GD0,
    DutySchedule,
    FlatRoad,
    Iso8608Road,
    Scenario,
    SineRoad,
)
from gateway.sim.plant import simulate


def test_rk4_converges_the_truth_is_not_the_error_source():
    sc = Scenario(
        duration_s=1.0,
        noise_rms_mps2=0.0,
        road=SineRoad(),
        duty=DutySchedule("sweep", period_s=1.0),
    )
    coarse = simulate(sc)
    fine = simulate(dataclasses.replace(sc, plant_rate_hz=40000.0))
    err = np.max(np.abs(coarse.force_n - fine.force_n))
    assert err < 1e-6 * np.ptp(fine.force_n)


def test_linear_plant_matches_exact_discretization():
    # u = 0 and a flat road: the plant is linear and ZOH is exact; start off equilibrium.
    q = QuarterCar()
    sc = Scenario(
        duration_s=0.2,
        noise_rms_mps2=0.0,
        road=FlatRoad(),
        duty=DutySchedule("constant", value=0.0),
    )
    from gateway.sim.plant import PlantStepper

    stepper = PlantStepper(q, x0=np.array([0.01, 0.0, 0.0, 0.0, 1.0]))
    Ad, _, _ = q.discretize(1e-3)
    x = np.array([0.01, 0.0, 0.0, 0.0, 1.0])
    for _ in range(int(sc.duration_s * 1000)):
        stepper.advance(0.0, np.zeros(21), 1e-4)
        x = Ad @ x
    np.testing.assert_allclose(stepper.x, x, rtol=1e-9, atol=1e-12)


def test_iso8608_road_has_its_class_psd():
    road = Iso8608Road("D", speed_mps=20.0, scale=1.0, seed=3)
    fs = 500.0
    t = np.arange(int(200 * fs)) / fs
    z, _ = road.sample(t)
    f, pxx = scipy.signal.welch(z, fs=fs, nperseg=8192)
    band = (f > 1.0) & (f < 50.0)
    n = f[band] / road.speed_mps  # spatial frequency
    gd = pxx[band] * road.speed_mps  # temporal → spatial PSD
    ratio = gd / (ISO8608_GD0["D"] * (n / 0.1) ** -2)
    # the class limits are ×/÷ 2 around the geometric mean
    assert 0.5 < np.median(ratio) < 2.0


def test_measurements_are_accelerations_with_the_asked_noise():
    sim = simulate(Scenario(duration_s=1.0, noise_rms_mps2=0.07, road=SineRoad()))
    noise = sim.accel - sim.accel_true
    assert 0.06 < np.std(noise[:, 0]) < 0.08 and 0.06 < np.std(noise[:, 1]) < 0.08
    assert abs(np.mean(noise)) < 0.01  # white: no bias
    assert abs(np.corrcoef(noise[:, 0], noise[:, 1])[0, 1]) < 0.1  # independent axes
    # z̈s is the derivative of żs
    v = sim.states[:, 1]
    np.testing.assert_allclose(
        np.gradient(v, sim.time_s)[5:-5],
        sim.accel_true[5:-5, 0],
        atol=0.02 * np.ptp(sim.accel_true[:, 0]),
    )
