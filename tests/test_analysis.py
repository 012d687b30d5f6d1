import json

import numpy as np
import pytest
from conftest import short_run

from design.analysis import analyze, error_system, frequency_response, predicted_rms
from gateway.observer import Observer
from gateway.util.deps import install_hint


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


@pytest.mark.slow
def test_analyze_writes_plots_and_summary(default_observer, published_observer, tmp_path):
    s = analyze(default_observer, published_observer, tmp_path, draws=2, workers=0)
    for name in ("frequency-response.png", "robustness.png", "summary.json", "summary.txt"):
        assert (tmp_path / name).stat().st_size > 0
    assert s["vertices"]["h2"]["count"] == 1024 and s["vertices"]["h2"]["all_stable"]
    assert json.loads((tmp_path / "summary.json").read_text())["random_draws"]["count"] == 2


@pytest.mark.slow
def test_sensitivity_sweeps_each_effect_from_the_base_run(
    default_observer, published_observer, tmp_path
):
    from design.analysis import plot_sensitivity, sensitivity

    obs = {"observer": default_observer, "reference": published_observer}
    s = sensitivity(obs, ["sprung_offset", "c0", "sensor_delay"], points=2, duration_s=1.5)
    off = s["effects"]["sprung_offset"]
    assert off["values"] == [-0.3, 0.0, 0.3]
    for k in obs:
        ys = off["nrmse"][k]
        assert ys[1] == s["base"]["nrmse"][k]  # no offset: the base run itself
        delay = s["effects"]["sensor_delay"]["nrmse"][k]
        assert delay[0] == s["base"]["nrmse"][k] < delay[1]
    ref, ours = off["nrmse"]["reference"], off["nrmse"]["observer"]
    assert ref[0] > 2 * ref[1] and ref[2] > 2 * ref[1]  # without offset states it reaches
    for i in (0, 2):  # the force; the offset states take
        assert ours[i] - ours[1] < 0.25 * (ref[i] - ref[1])  # most of it, even in 1.5 s
    c0 = s["effects"]["c0"]
    assert (
        c0["values"] == pytest.approx([-0.2, 0.0, 0.2])
        and c0["nrmse"]["observer"][1] == s["base"]["nrmse"]["observer"]
    )
    plot_sensitivity(s, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match="unknown effect 'bogus'"):
        sensitivity(obs, ["bogus"])


def test_analyze_refuses_an_unknown_effect(capsys, tmp_path):
    from gateway.cli import main

    assert main(["analyze", "--effects", "offset", "--out", str(tmp_path)]) == 2
    assert "unknown effect 'offset'" in capsys.readouterr().err


@pytest.mark.slow
def test_analyze_json_prints_the_summary_it_writes(tmp_path, capsys):
    import json

    from gateway.cli import main

    assert main(["analyze", "--draws", "0", "--json", "--out", str(tmp_path)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((tmp_path / "summary.json").read_text())


@pytest.mark.slow
def test_random_plants_give_the_same_table_on_a_local_cluster(
    default_observer, published_observer, tmp_path, capsys
):
    """The Monte Carlo on two worker processes and in this process: the same table, bit for
    bit; the plants are the seeded Table 2 draws, each under the default road and duty."""
    from design.analysis import DRAW_SEED, draw_scenario, draw_study, random_parameters
    from gateway.cli import main
    from gateway.model import UNCERTAINTY
    from gateway.util.parallel import engine

    observers = [default_observer, published_observer]
    serial = draw_study(observers, 4, duration_s=1.5)
    with engine(workers=2) as eng:
        cluster = draw_study(observers, 4, duration_s=1.5, engine=eng)
    assert (cluster.engine, cluster.workers, serial.engine) == ("LocalCluster(2)", 2, "in-process")
    assert cluster.to_csv() == serial.to_csv() and np.array_equal(cluster.nrmse, serial.nrmse)
    assert np.all((serial.nrmse > 0) & (serial.nrmse < 0.2))
    assert len(set(serial.nrmse[:, 0])) == 4  # four different plants
    rng = np.random.default_rng(DRAW_SEED)
    nominal = default_observer.parameters
    for p in serial.parameters:
        assert p == random_parameters(nominal, rng)
        for k, r in UNCERTAINTY.items():
            assert abs(getattr(p, k) / getattr(nominal, k) - 1) <= r + 1e-12
    assert draw_scenario(3, nominal).road.seed == DRAW_SEED + 3

    out = tmp_path / "cli"
    args = ["analyze", "--draws", "3", "--draw-duration", "1.5", "--out", str(out), "--json"]
    assert main([*args, "--workers", "2"]) == 0
    s = json.loads(capsys.readouterr().out)["random_draws"]
    assert s["engine"] == "LocalCluster(2)" and s["count"] == 3
    table = (out / "draws.csv").read_text()
    assert table.splitlines()[0].endswith("nrmse_h2,nrmse_published")
    assert table.splitlines()[1:] == serial.to_csv().splitlines()[1:4]
    assert (out / "robustness.png").stat().st_size > 10_000


@pytest.mark.slow
def test_random_plants_run_under_the_scenario_effects(default_observer):
    from design.analysis import draw_nrmse, draw_scenario
    from gateway.sim import load_scenario

    base = load_scenario("iso-c-offset-sprung")
    p = default_observer.parameters.replace(ms=default_observer.parameters.ms * 1.1)
    sc = draw_scenario(2, p, 7, 1.5, base)
    assert sc.parameters == p and sc.sensors == base.sensors and sc.duration_s == 1.5
    assert sc.seed == sc.road.seed == 9 and sc.name == "iso-c-offset-sprung/draw-2"
    plain = draw_nrmse((2, p), [default_observer], 7, 1.5)
    offset = draw_nrmse((2, p), [default_observer], 7, 1.5, base)
    assert offset != plain and offset == draw_nrmse((2, p), [default_observer], 7, 1.5, base)


def test_analyze_refuses_bad_draw_arguments(tmp_path, capsys):
    from gateway.cli import main

    out = ["--out", str(tmp_path / "o")]
    assert main(["analyze", "--scenario", "vehicle-iso-c", *out]) == 2
    assert "a vehicle scenario" in capsys.readouterr().err
    assert main(["analyze", "--workers", "-1", *out]) == 2
    assert "--workers -1: expected >= 0" in capsys.readouterr().err
    assert main(["analyze", "--scenario", str(tmp_path / "none.toml"), *out]) == 2
    assert "none.toml" in capsys.readouterr().err


@pytest.mark.slow
def test_without_dask_the_random_plants_run_in_one_process_and_say_how_to_scale_out(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['distributed'] = None\n"
        "from gateway.cli import main\n"
        "sys.exit(main(['analyze', '--draws', '1', '--draw-duration', '1.5', '--out', "
        f"{str(tmp_path)!r}]))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "dask is not installed" in r.stderr and install_hint("fleet") in r.stderr
    assert "in this process" in r.stdout and (tmp_path / "draws.csv").exists()
