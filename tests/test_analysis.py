import json

import numpy as np

from design.analysis import analyze, error_system, frequency_response, predicted_rms
from gateway.observer import Observer

from conftest import short_run


def test_error_system_predicts_the_simulated_error(default_observer):
    # linear error system at θ = 0 vs the nonlinear run at u = 0.1 on an ISO road
    es = error_system(default_observer, theta=0.0)
    assert np.max(np.abs(np.linalg.eigvals(es.A))) < 1
    road_psd = default_observer.design["road_velocity_psd"]
    rms_err, rms_force = predicted_rms(es, road_psd, 0.05)
    sim = short_run("iso")
    force, _ = Observer(default_observer).run(sim.accel, sim.duty_cycle)
    simulated = np.sqrt(np.mean((force - sim.force_n)[500:] ** 2))
    assert 0.3 < simulated / rms_err < 3.0
    assert 0.3 < np.std(sim.force_n) / rms_force < 3.0


def test_frequency_response_shapes(default_observer):
    road, noise = frequency_response(error_system(default_observer), np.array([0.5, 5.0, 50.0]))
    assert road.shape == noise.shape == (3, 6) and np.all(np.isfinite(road))


def test_analyze_writes_plots_and_summary(default_observer, published_observer, tmp_path):
    s = analyze(default_observer, published_observer, tmp_path, draws=2)
    for name in ("frequency-response.png", "robustness.png", "summary.json", "summary.txt"):
        assert (tmp_path / name).stat().st_size > 0
    assert s["vertices"]["h2"]["count"] == 1024 and s["vertices"]["h2"]["all_stable"]
    assert json.loads((tmp_path / "summary.json").read_text())["random_draws"]["count"] == 2
