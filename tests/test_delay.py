"""A common accelerometer delay read from the duty cycle
(``bench/accuracy/delay_statistic.py``): what it reads with and without a delay, that an
actuator delay reads the same, and what a known delay gives."""

import dataclasses
import importlib.util
import json
import math
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from gateway.observer import Observer, ObserverFile
from gateway.sim import DutySchedule, Iso8608Road, Scenario, SensorEffects
from gateway.sim.plant import Simulation, simulate
from gateway.util.metrics import nrmse

BENCH = Path(__file__).resolve().parents[1] / "bench" / "accuracy" / "delay_statistic.py"
spec = importlib.util.spec_from_file_location("delay_bench", BENCH)
assert spec is not None and spec.loader is not None
delay = importlib.util.module_from_spec(spec)
spec.loader.exec_module(delay)


def scenario(sensor_ms: float = 0.0, *, duty: str = "switching") -> Scenario:
    return Scenario(
        name=f"iso-d-{sensor_ms:g}ms",
        duration_s=8.0,
        seed=7,
        road=Iso8608Road("D", 20.0, 0.2, 7),
        duty=DutySchedule(duty, value=0.3, mean_dwell_s=0.25, seed=7),
        sensors=SensorEffects(delay_s=(sensor_ms * 1e-3, sensor_ms * 1e-3)),
    )


@cache
def observer() -> ObserverFile:
    return ObserverFile.load()


@cache
def run(sc: Scenario) -> tuple[Simulation, np.ndarray, np.ndarray]:
    sim = simulate(sc)
    force, states = Observer(observer()).run(sim.accel, sim.duty_cycle)
    return sim, force, states


def read(sc: Scenario) -> dict:
    sim, _, states = run(sc)
    return delay.statistic(observer(), states, sim.duty_cycle)


@pytest.mark.slow
def test_a_delay_reads_clear_of_none():
    none, two = read(scenario(0.0)), read(scenario(2.0))
    assert none["n"] > 500 and two["n"] > 500
    assert abs(none["lag_ms"]) < 3 * none["se_ms"] + 0.05
    assert two["lag_ms"] > 0.2  # a share of the 2 ms, not all of it
    assert two["lag_ms"] - none["lag_ms"] > 2 * math.hypot(two["se_ms"], none["se_ms"])
    assert two["corr"] < -0.2


@pytest.mark.slow
def test_an_actuator_delay_reads_as_the_sensor_delay_does():
    sensor = scenario(2.0)
    twin = delay.actuator_twin(sensor)
    assert twin.actuator_delay_s == pytest.approx(2e-3) and twin.sensors.ideal
    a, b = read(sensor), read(twin)
    assert abs(a["lag_ms"] - b["lag_ms"]) < 2 * math.hypot(a["se_ms"], b["se_ms"])
    # yet only the sensor's delay moves the force estimate away from the truth
    (s_sim, s_force, _), (t_sim, t_force, _) = run(sensor), run(twin)
    assert nrmse(s_force, s_sim.force_n, s_sim.time_s) > 5 * nrmse(
        t_force, t_sim.force_n, t_sim.time_s
    )


@pytest.mark.slow
def test_a_constant_duty_cycle_has_nothing_to_fit():
    out = read(scenario(1.0, duty="constant"))
    assert out["n"] == 0 and math.isnan(out["lag_ms"])


@pytest.mark.slow
def test_the_known_delay_predicted_forward():
    sc = scenario(1.0)
    sim, force, states = run(sc)
    before = nrmse(force, sim.force_n, sim.time_s)
    after = nrmse(
        delay.predicted(observer(), force, states, sim.duty_cycle, 1e-3), sim.force_n, sim.time_s
    )
    assert before > 0.02 and after < 0.3 * before
    # the ceiling from the true state of t − d: the model alone, then with the road
    model = nrmse(delay.propagated(observer(), sim, 1, "none"), sim.force_n, sim.time_s)
    road = nrmse(delay.propagated(observer(), sim, 1, "held"), sim.force_n, sim.time_s)
    assert road < model < before


@pytest.mark.bench
def test_the_bench_prints_and_writes_json(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(
        'name = "short"\nduration_s = 3.0\nseed = 3\n'
        '[road]\nkind = "iso8608"\nclass = "C"\n'
        '[duty]\nkind = "switching"\nmean_dwell_s = 0.25\n'
        "[sensors]\ndelay_ms = 1.0\n"
    )
    out = tmp_path / "delay.json"
    res = subprocess.run(
        [sys.executable, str(BENCH), str(path), "--json", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    rows = json.loads(out.read_text())
    assert [r["scenario"] for r in rows] == ["short", "short → actuator"]
    assert rows[0]["oracle"]["F̂+dḞ"] < rows[0]["nrmse"] and "oracle" not in rows[1]
    assert "short → actuator" in res.stdout


def test_twin_keeps_everything_but_the_delay():
    sc = dataclasses.replace(scenario(3.0), noise_rms_mps2=0.07)
    twin = delay.actuator_twin(sc)
    assert twin.seed == sc.seed and twin.road == sc.road and twin.duty == sc.duty
    assert twin.noise_rms_mps2 == 0.07 and twin.sensors.delay_s == (0.0, 0.0)
