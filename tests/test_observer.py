import json

import numpy as np
import pytest

from gateway.errors import ObserverFileError
from gateway.metrics import nrmse
from gateway.observer import Observer, ObserverFile

from conftest import short_run


def test_shipped_observer_is_certified_for_the_whole_duty_range(default_observer):
    cert = default_observer.certificate
    assert cert["verified"] is True and cert["u_range"] == [0.0, 1.0]
    assert all(c["passed"] for c in cert["checks"].values())
    assert default_observer.sample_rate_hz == 1000.0


def test_file_round_trip_and_tamper_detection(default_observer, tmp_path):
    path = default_observer.save(tmp_path / "obs.json")
    again = ObserverFile.load(path)
    assert again.sha256 == default_observer.sha256
    for k, m in default_observer.matrices.items():
        np.testing.assert_array_equal(again.matrices[k], m)
    data = json.loads(path.read_text())
    data["matrices"]["M"][0][0] *= 2
    path.write_text(json.dumps(data))
    with pytest.raises(ObserverFileError, match="content hash mismatch"):
        ObserverFile.load(path)


@pytest.mark.parametrize("text,fragment", [
    ("{", "not JSON"), ('{"format": "x"}', "not a damper-gateway observer file"),
    ('{"format": "damper-gateway-observer", "version": 99}', "version 99 is not supported")])
def test_bad_observer_files(tmp_path, text, fragment):
    p = tmp_path / "bad.json"
    p.write_text(text)
    with pytest.raises(ObserverFileError, match=fragment):
        ObserverFile.load(p)


def test_step_and_run_agree(default_observer):
    sim = short_run()
    a = Observer(default_observer)
    force_batch, states = a.run(sim.accel[:300], sim.duty_cycle[:300])
    b = Observer(default_observer)
    force_step = [b.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(300)]
    np.testing.assert_allclose(force_step, force_batch, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b.x, states[-1])


def test_converges_from_a_wrong_initial_state(default_observer):
    sim = short_run()
    obs = Observer(default_observer)
    x0 = np.zeros(default_observer.nstates)
    x0[:5] = [0.01, -0.4, 0.001, -0.15, 2.0]          # the paper's wrong initial estimate
    obs.reset(x0)
    force, _ = obs.run(sim.accel, sim.duty_cycle)
    err = np.abs(force - sim.force_n)
    assert err[0] > 10 * np.median(err[-1000:])
    assert nrmse(force, sim.force_n, sim.time_s, skip_s=0.5) < 0.01
    obs.reset()
    np.testing.assert_array_equal(obs.x_prior, default_observer.x0)


def test_skip_bridges_a_missing_sample(default_observer):
    sim = short_run()
    full = Observer(default_observer)
    full.run(sim.accel[:1000], sim.duty_cycle[:1000])
    gap = Observer(default_observer)
    gap.run(sim.accel[:500], sim.duty_cycle[:500])
    gap.skip(float(sim.duty_cycle[500]))
    gap.run(sim.accel[501:1000], sim.duty_cycle[501:1000])
    assert abs(gap.spec.matrices["H"][0] @ gap.x - full.spec.matrices["H"][0] @ full.x) < 0.05


def test_better_than_the_published_gain_on_the_same_samples(default_observer, published_observer):
    for kind in ("iso", "sine"):
        sim = short_run(kind)
        ours = nrmse(Observer(default_observer).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s)
        paper = nrmse(Observer(published_observer).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s)
        assert ours < paper, kind
        assert ours < 0.0234
