"""The damper-asymmetry estimator (gateway.observer.asymmetry) and its hook in the observer."""

from __future__ import annotations

import functools
import hashlib
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.errors import ObserverFileError
from gateway.model import Parameters
from gateway.observer import Observer, ObserverFile
from gateway.observer.asymmetry import AsymmetryEstimator, AsymmetrySettings, NoAsymmetry
from gateway.observer.file import _canonical
from gateway.sim import DamperModel, DutySchedule, FlatRoad, Iso8608Road, Scenario
from gateway.sim.plant import simulate
from gateway.util.metrics import nrmse

P = Parameters()
T = 1e-3


def _with_asymmetry(observer_file: ObserverFile, value: object = None) -> ObserverFile:
    """The same file with ``adaptation.asymmetry`` = value ({} when None; ``...``: no key)."""
    data = observer_file.to_dict()
    data.pop("sha256")
    data["adaptation"].pop("asymmetry", None)
    if value is not ...:
        data["adaptation"]["asymmetry"] = {} if value is None else value
    data["sha256"] = hashlib.sha256(_canonical(data)).hexdigest()
    return ObserverFile.from_dict(data)


@pytest.fixture(scope="module")
def asym_file(default_observer) -> ObserverFile:
    return _with_asymmetry(default_observer)


@functools.cache
def _run(rebound: float, compression: float, duration_s: float = 4.0, road: str = "D"):
    sc = Scenario(
        name="asym",
        duration_s=duration_s,
        seed=7,
        road=Iso8608Road(road, 20.0, 0.2, seed=7),
        duty=DutySchedule("switching", seed=7),
        damper=DamperModel(rebound=rebound, compression=compression),
    )
    return simulate(sc)


def _synthetic(a_c0: float, n: int = 20000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """States whose ER-force residual holds κ_r·a·c0·(|v| − E|v|) plus odd noise, exactly as
    the estimator's equation reads them (F_m from the same recursion), and u."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    v = sum(
        rng.normal(0, 0.05) * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3))
        for f in rng.uniform(1, 15, 12)
    )
    x0 = np.cumsum(v) * T
    u = np.repeat(rng.uniform(0, 1, n // 250 + 1), 250)[:n]
    alpha = math.exp(-T / P.tau)
    fm = np.zeros(n)
    for k in range(1, n):
        fm[k] = alpha * fm[k - 1] + (1 - alpha) * P.fc * u[k - 1] * math.tanh(
            P.k1 * x0[k - 1] + P.c1 * v[k - 1]
        )
    kappa_r = AsymmetrySettings().kappa_r
    r = kappa_r * a_c0 * (np.abs(v) - np.abs(v).mean()) + 0.3 * v / v.std() * 0.5
    states = np.zeros((n, 5))
    states[:, 0], states[:, 1], states[:, 4] = x0, v, fm + r
    return states, u


@pytest.mark.parametrize("a_c0", [0.0, 10.0, -20.0, 34.0])
def test_identifies_a_known_coefficient_on_synthetic_data(a_c0):
    states, u = _synthetic(a_c0)
    est = AsymmetryEstimator(P, T, AsymmetrySettings())
    est.run(np.zeros(len(u)), states, u)
    assert est.a_hat == pytest.approx(a_c0, abs=0.1 * abs(a_c0) + 1.0)


def test_the_coefficient_stays_in_its_box():
    states, u = _synthetic(200.0)  # a = 2.9: outside any damper
    est = AsymmetryEstimator(P, T, AsymmetrySettings())
    est.run(np.zeros(len(u)), states, u)
    assert est.a_hat == pytest.approx(0.6 * P.c0)


def test_step_and_run_agree_bit_for_bit():
    states, u = _synthetic(15.0, n=3000)
    a, b = (AsymmetryEstimator(P, T, AsymmetrySettings()) for _ in range(2))
    force = np.linspace(-5, 5, len(u))
    stepped = []
    for f, x, uk in zip(force, states, u, strict=True):
        a.bind(x)
        stepped.append(a.step(f, uk))
    assert b.run(force.copy(), states, u).tolist() == stepped
    assert a.state() == b.state()


def test_run_in_chunks_is_one_run():
    states, u = _synthetic(15.0, n=2500)
    whole = AsymmetryEstimator(P, T, AsymmetrySettings())
    f_whole = whole.run(np.zeros(len(u)), states, u).tolist()
    chunked = AsymmetryEstimator(P, T, AsymmetrySettings())
    parts = [
        chunked.run(np.zeros(b - a), states[a:b], u[a:b]).tolist()
        for a, b in ((0, 7), (7, 7), (7, 1234), (1234, 1240), (1240, len(u)))
    ]
    assert [f for p in parts for f in p] == f_whole
    assert chunked.state() == whole.state()


def test_finite_and_bounded_on_any_input():
    @settings(max_examples=60, deadline=None)
    @given(
        st.lists(
            st.tuples(
                st.floats(-1e6, 1e6), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(0, 1)
            ),
            min_size=1,
            max_size=300,
        )
    )
    def check(rows):
        est = AsymmetryEstimator(P, T, AsymmetrySettings(decimation=1))
        x = np.zeros(5)
        est.bind(x)
        for x4, x1, x3, u in rows:
            x[:] = 0.01, x1, 0.0, x3, x4
            f = est.step(0.0, u)
            assert math.isfinite(f)
            assert abs(est.a_hat) <= 0.6 * P.c0 + 1e-9

    check()


def test_settings_are_checked_with_the_key_named(default_observer):
    for bad, fragment in (
        ({"kappa_r": -1}, "adaptation.asymmetry.kappa_r = -1"),
        ({"decimation": 2.5}, "whole number"),
        ({"gain": 1.0}, "adaptation.asymmetry.gain: unknown setting"),
        ("on", 'expected "off" or a table'),
    ):
        with pytest.raises(ObserverFileError, match=fragment):
            _with_asymmetry(default_observer, bad)


def test_a_file_without_the_setting_adds_nothing(default_observer, tmp_path):
    assert isinstance(Observer(default_observer).asymmetry, AsymmetryEstimator)  # shipped: on
    without = _with_asymmetry(default_observer, ...)
    assert "asymmetry" not in without.to_dict()["adaptation"]
    assert isinstance(Observer(without).asymmetry, NoAsymmetry)
    off = _with_asymmetry(default_observer, "off")
    assert isinstance(Observer(off).asymmetry, NoAsymmetry)
    path = _with_asymmetry(default_observer).save(tmp_path / "asym.json")
    assert json.loads(path.read_text())["adaptation"]["asymmetry"] == {}
    assert isinstance(Observer(ObserverFile.load(path)).asymmetry, AsymmetryEstimator)
    sim = _run(1.0, 1.0, 1.0)
    f_without, _ = Observer(without).run(sim.accel, sim.duty_cycle)
    f_off, _ = Observer(off).run(sim.accel, sim.duty_cycle)
    np.testing.assert_array_equal(f_without, f_off)


def test_the_observer_identifies_the_real_damper_and_the_estimate_improves(
    default_observer, asym_file
):
    sim = _run(1.5, 0.5)
    plain, _ = Observer(_with_asymmetry(default_observer, "off")).run(sim.accel, sim.duty_cycle)
    obs = Observer(asym_file)
    corrected, _ = obs.run(sim.accel, sim.duty_cycle)
    assert obs.asymmetry.a_hat == pytest.approx(0.5 * P.c0, rel=0.25)
    before, after = nrmse(plain, sim.force_n, sim.time_s), nrmse(corrected, sim.force_n, sim.time_s)
    assert after < 0.6 * before


def test_the_correction_is_zero_on_a_symmetric_damper(default_observer, asym_file):
    sim = _run(1.0, 1.0)
    plain, _ = Observer(_with_asymmetry(default_observer, "off")).run(sim.accel, sim.duty_cycle)
    obs = Observer(asym_file)
    corrected, _ = obs.run(sim.accel, sim.duty_cycle)
    span = np.ptp(sim.force_n)
    assert abs(obs.asymmetry.a_hat) < 0.03 * P.c0
    assert np.sqrt(np.mean((corrected - plain) ** 2)) < 1e-3 * span


def test_bounded_on_a_flat_road_and_at_constant_duty(asym_file):
    sc = Scenario(name="flat", duration_s=2.0, road=FlatRoad(), duty=DutySchedule("constant", 0.4))
    sim = simulate(sc)
    obs = Observer(asym_file)
    force, _ = obs.run(sim.accel, sim.duty_cycle)
    assert np.all(np.isfinite(force))
    assert abs(obs.asymmetry.a_hat) < 0.01 * P.c0
    assert np.max(np.abs(force - sim.force_n)) < 1.0


def test_frozen_when_the_road_goes_flat(asym_file):
    sim = _run(1.5, 0.5)
    obs = Observer(asym_file)
    obs.run(sim.accel, sim.duty_cycle)
    identified = obs.asymmetry.a_hat
    quiet = np.random.default_rng(1).normal(0.0, 0.05, (6000, 2))  # sensor noise alone
    held = []
    for k in range(6):
        obs.run(quiet[1000 * k : 1000 * (k + 1)], np.full(1000, 0.5))
        held.append(obs.asymmetry.a_hat)
    assert held[0] == pytest.approx(identified, rel=0.1)
    assert held == [held[0]] * 6  # not excited: frozen, not forgotten


def test_bounded_with_a_stuck_sensor(asym_file):
    sim = _run(1.5, 0.5)
    accel = sim.accel.copy()
    accel[1500:, 0] = accel[1500, 0]  # the sprung accelerometer stuck at one value
    obs = Observer(asym_file)
    force, _ = obs.run(accel, sim.duty_cycle)
    assert np.all(np.isfinite(force))
    assert abs(obs.asymmetry.a_hat) <= 0.6 * P.c0


def test_the_observer_hook_steps_restores_and_resets(asym_file):
    sim = _run(1.5, 0.5, 3.0)
    n = 2000
    ran = Observer(asym_file)
    f_run, _ = ran.run(sim.accel[:n], sim.duty_cycle[:n])
    obs = Observer(asym_file)
    acc, u = sim.accel.tolist(), sim.duty_cycle.tolist()

    def steps(ks: range) -> list[float]:
        return [obs.step(acc[k][0], acc[k][1], u[k]) for k in ks]

    f_step = steps(range(n))
    assert f_run.tolist() == f_step  # step and run, bit for bit
    assert obs.force_n == f_step[-1]
    assert obs.asymmetry.a_hat != 0.0
    state = obs.snapshot()
    later = steps(range(n, n + 300))
    obs.skip(0.5)
    obs.restore(state)
    assert steps(range(n, n + 300)) == later
    obs.reset()
    assert (
        obs.asymmetry.a_hat == 0.0
        and obs.asymmetry.state() == Observer(asym_file).asymmetry.state()
    )


def test_the_design_spec_switches_it(tmp_path):
    from design.spec import spec_from_toml
    from gateway.errors import DesignError

    good = tmp_path / "d.toml"
    good.write_text("[adaptation]\nasymmetry = true\n")
    assert spec_from_toml(good).asymmetry is True
    bad = tmp_path / "bad.toml"
    bad.write_text('[adaptation]\nasymmetry = "yes"\n')
    with pytest.raises(DesignError, match=r"\[adaptation\] asymmetry = 'yes': expected true/false"):
        spec_from_toml(bad)
