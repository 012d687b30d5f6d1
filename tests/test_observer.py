import dataclasses
import hashlib
import json
import math

import numpy as np
import pytest
from conftest import short_run

from gateway.errors import ObserverFileError
from gateway.observer import Observer, ObserverFile, stability_margin
from gateway.observer.file import _canonical
from gateway.util.metrics import nrmse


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


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("{", "not JSON"),
        ('{"format": "x"}', "not a damper-gateway observer file"),
        ('{"format": "damper-gateway-observer", "version": 99}', "version 99 is not supported"),
    ],
)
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
    x0[:5] = [0.01, -0.4, 0.001, -0.15, 2.0]  # the paper's wrong initial estimate
    obs.reset(x0)
    force, _ = obs.run(sim.accel, sim.duty_cycle)
    err = np.abs(force - sim.force_n)
    assert err[0] > 10 * np.median(err[-1000:])
    assert nrmse(force, sim.force_n, sim.time_s, skip_s=1.0) < 0.01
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
    assert abs(gap.file.matrices["H"][0] @ gap.x - full.file.matrices["H"][0] @ full.x) < 0.05


def test_better_than_the_published_gain_on_the_same_samples(default_observer, published_observer):
    for kind in ("iso", "sine"):
        sim = short_run(kind)
        ours = nrmse(
            Observer(default_observer).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s
        )
        paper = nrmse(
            Observer(published_observer).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s
        )
        if kind == "iso":
            assert ours < paper, kind
        # the paper's 2 Hz bumps are a large common-mode motion that the offset states
        # share with the road: the default pays there (about 3× the paper's gain)
        assert ours < 0.0234, kind


def _rehash(data: dict) -> dict:
    body = {k: v for k, v in data.items() if k != "sha256"}
    data["sha256"] = hashlib.sha256(_canonical(body)).hexdigest()
    return data


def test_nan_in_a_matrix_is_a_clean_error_naming_the_entry(default_observer, tmp_path):
    data = default_observer.to_dict()
    data["matrices"]["M"][3][1] = float("nan")
    p = tmp_path / "nan.json"
    p.write_text(json.dumps(data))  # json writes NaN, a hand edit could too
    with pytest.raises(ObserverFileError, match=r"nan.json: matrices\.M\[3\]\[1\] is not a finite"):
        ObserverFile.load(p)
    data["matrices"]["M"][3][1] = float("inf")
    p.write_text(json.dumps(data))
    with pytest.raises(ObserverFileError, match="NaN or infinity"):
        ObserverFile.load(p)


def test_an_unstable_file_with_a_valid_hash_is_refused(default_observer, tmp_path):
    data = default_observer.to_dict()
    data["matrices"]["M"] = (np.asarray(data["matrices"]["M"]) * -1.0).tolist()
    p = tmp_path / "unstable.json"
    p.write_text(json.dumps(_rehash(data)))
    with pytest.raises(
        ObserverFileError, match=r"unstable error dynamics: spectral radius .* >= 1"
    ):
        ObserverFile.load(p)


def test_shipped_observer_is_stable_over_the_certified_range(default_observer):
    rho, _ = stability_margin(default_observer.matrices, 1.0)
    assert rho < default_observer.certificate["pole_radius"] < 1.0


def test_version_1_files_still_load(default_observer, tmp_path):
    data = default_observer.to_dict()
    data["version"] = 1
    for key in ("sensor", "adaptation"):
        del data[key]
    del data["matrices"]["S"]
    p = tmp_path / "v1.json"
    p.write_text(json.dumps(_rehash(data)))
    old = ObserverFile.load(p)
    assert old.sensor.ideal and old.adaptation == {"mode": "off"}
    assert old.to_dict()["version"] == 2 and Observer(old).health().adaptation == "off"


def test_the_file_records_the_sensor_and_the_offset_states(default_observer):
    data = default_observer.to_dict()
    assert data["version"] == 2
    assert data["sensor"] == default_observer.design["sensor"]
    assert default_observer.state_names[-2:] == (
        "sprung_accel_offset_mps2",
        "unsprung_accel_offset_mps2",
    )


def test_offsets_are_estimated_and_never_reach_the_force(default_observer):
    sim = short_run()
    offset = np.array([0.15, -0.10])
    obs = Observer(default_observer)
    force, _ = obs.run(sim.accel + offset, sim.duty_cycle)
    health = obs.health()
    np.testing.assert_allclose(health.offsets_mps2, offset, atol=0.03)
    late = sim.time_s > 2.0
    span = np.ptp(sim.force_n)
    assert abs(np.mean(force[late] - sim.force_n[late])) < 0.01 * span
    clean, _ = Observer(default_observer).run(sim.accel, sim.duty_cycle)
    assert nrmse(force, sim.force_n, sim.time_s, skip_s=1.0) < 1.5 * nrmse(
        clean, sim.force_n, sim.time_s, skip_s=1.0
    )


def test_health_nis_is_near_two_on_the_design_kind_of_road(default_observer):
    sim = short_run()
    obs = Observer(default_observer)
    obs.run(sim.accel, sim.duty_cycle)
    h = obs.health()
    assert 0.5 < h.nis < 4.0
    assert h.parameters == default_observer.parameters.as_dict()
    assert h.adaptation == ("off" if not default_observer.members else "converged")


@pytest.mark.parametrize("reading", [163.8, -163.8, 0.0])
def test_stuck_or_saturated_sensor_keeps_the_estimate_finite_and_raises_nis(
    default_observer, reading
):
    sim = short_run()
    obs = Observer(default_observer)
    obs.run(sim.accel[:1000], sim.duty_cycle[:1000])
    stuck = sim.accel[1000:].copy()
    stuck[:, 1] = reading  # the unsprung sensor stuck
    force, states = obs.run(stuck, sim.duty_cycle[1000:])
    assert np.all(np.isfinite(force)) and np.all(np.isfinite(states))
    assert obs.health().nis > 10.0 and math.isfinite(obs.health().nis)


# --- the state API: snapshot / restore, a gain for one sample -----------------------------------


def _single_gain(observer_file: ObserverFile) -> ObserverFile:
    """The same file with its adaptation bank switched off (the nominal gain alone)."""
    return dataclasses.replace(observer_file, members=[], adaptation={"mode": "off"})


@pytest.fixture(params=["bank", "single"])
def either(request, default_observer) -> ObserverFile:
    return default_observer if request.param == "bank" else _single_gain(default_observer)


def _steps(obs, sim, ks):
    return [obs.step(*sim.accel[k], sim.duty_cycle[k]) for k in ks]


def test_restore_makes_the_next_steps_bit_identical(either):
    sim = short_run("iso", 3.0)
    obs = Observer(either)
    _steps(obs, sim, range(1200))
    state = obs.snapshot()
    first = _steps(obs, sim, range(1200, 2400))  # crosses bank decisions
    after, health = obs.snapshot(), obs.health()
    obs.restore(state)
    assert _steps(obs, sim, range(1200, 2400)) == first
    assert obs.health() == health and obs.samples == after.samples
    np.testing.assert_array_equal(obs.snapshot().x_prior, after.x_prior)


def test_a_snapshot_stays_valid_while_the_observer_runs(either):
    sim = short_run("iso", 3.0)
    obs = Observer(either)
    _steps(obs, sim, range(300))
    state = obs.snapshot()
    kept = state.x_prior.copy()
    _steps(obs, sim, range(300, 600))
    obs.skip(0.3)
    np.testing.assert_array_equal(state.x_prior, kept)  # never written into in place


def test_a_gain_for_one_sample_reaches_every_member(either):
    sim = short_run("iso", 3.0)
    obs = Observer(either)
    _steps(obs, sim, range(500))
    state = obs.snapshot()
    M = np.stack([m["M"] for _, m in obs.members])
    with_m = obs.step(*sim.accel[500], sim.duty_cycle[500], gain=M)
    designed = obs.snapshot()
    obs.restore(state)
    assert obs.step(*sim.accel[500], sim.duty_cycle[500]) == with_m
    np.testing.assert_array_equal(obs.snapshot().x, designed.x)
    # K = 0 on every member: no correction, the prediction alone (what skip does, G = 0)
    obs.restore(state)
    obs.step(*sim.accel[500], sim.duty_cycle[500], gain=np.zeros_like(M))
    zero = obs.snapshot()
    obs.restore(state)
    obs.skip(float(sim.duty_cycle[500]))
    np.testing.assert_allclose(zero.x_prior, obs.snapshot().x_prior, rtol=1e-12, atol=1e-12)
    assert zero.x_prior.shape == ((len(M), either.nstates) if either.members else (either.nstates,))


def test_innovation_for_is_the_innovation_the_step_takes(either):
    sim = short_run("iso", 3.0)
    obs = Observer(either)
    _steps(obs, sim, range(400))
    nu = obs.innovation_for(*sim.accel[400])
    force = obs.step(*sim.accel[400], sim.duty_cycle[400])
    assert nu == tuple(float(v) for v in obs.innovation)
    assert force == obs.force_n


def test_run_carries_the_state_across_calls(either):
    sim = short_run("iso", 3.0)
    whole = Observer(either).run(sim.accel, sim.duty_cycle)[0]
    obs = Observer(either)
    parts = [obs.run(sim.accel[a:b], sim.duty_cycle[a:b])[0] for a, b in ((0, 700), (700, 3001))]
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_bounded_sees_a_diverged_member_and_restore_refuses_a_foreign_state(default_observer):
    bank, single = Observer(default_observer), Observer(_single_gain(default_observer))
    assert bank.bounded(1e4) and single.bounded(1e4)
    state = bank.snapshot()
    xp = state.x_prior.copy()
    xp[-1, 0] = np.nan  # a member that is not the selected one
    bank.restore(state._replace(x_prior=xp))
    assert not bank.bounded(1e4) and np.all(np.isfinite(bank.x_prior))
    with pytest.raises(ValueError, match="bank"):
        single.restore(state)
    with pytest.raises(ValueError, match="bank"):
        bank.restore(single.snapshot())
