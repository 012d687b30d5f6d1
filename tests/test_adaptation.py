"""Online adaptation of ms and c0: a bank of certified gains over the Table 2 box."""

import dataclasses
import functools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.spec import DesignSpec
from design.synthesize import design
from gateway.errors import DesignError, ObserverFileError
from gateway.model import UNCERTAINTY, Parameters
from gateway.observer import Observer, ObserverFile, stability_margin
from gateway.observer.bank import PROBE_MIN_SAMPLES, PROBE_RESTART, _Bank
from gateway.sim import DutySchedule, FlatRoad, Iso8608Road, Scenario
from gateway.sim.plant import simulate
from gateway.util.metrics import nrmse

NOMINAL = Parameters()
TRUE = NOMINAL.replace(ms=NOMINAL.ms * 1.3, c0=NOMINAL.c0 * 0.8)


@pytest.fixture(scope="module")
def bank(tmp_path_factory) -> ObserverFile:
    result = design(DesignSpec(adapt_ms=(1.0, 1.3), adapt_c0=(0.8, 1.0)))
    path = result.observer.save(tmp_path_factory.mktemp("bank") / "bank.json")
    return ObserverFile.load(path)  # through the file: what the runtime sees


def _run(observer_file, scenario):
    sim = simulate(scenario)
    obs = Observer(observer_file)
    force = np.empty(len(sim.time_s))
    history = []
    for k in range(len(sim.time_s)):
        force[k] = obs.step(*sim.accel[k], sim.duty_cycle[k])
        history.append(obs.health())
    return sim, force, history


def _iso(params, duration_s=6.0, duty=None):
    return Scenario(
        name="adapt",
        duration_s=duration_s,
        seed=21,
        parameters=params,
        road=Iso8608Road("C", 20.0, 0.2, seed=21),
        duty=duty or DutySchedule("switching", seed=21),
    )


@pytest.mark.slow
def test_every_member_is_certified_and_stable(bank):
    assert bank.adaptation["mode"] == "bank" and len(bank.members) == 4
    assert bank.members[0][0] == NOMINAL
    for _, mats in bank.members:
        assert stability_margin(mats, 1.0)[0] < bank.certificate["pole_radius"]
    assert bank.certificate["adaptation"]["verified"] is True


@pytest.mark.slow
def test_finds_ms_and_c0_within_5_s_and_then_matches_the_true_plant_design(bank):
    sim, force, history = _run(bank, _iso(TRUE))
    at_5s = history[4999]
    assert at_5s.parameters["ms"] == pytest.approx(TRUE.ms, rel=0.10)
    assert at_5s.parameters["c0"] == pytest.approx(TRUE.c0, rel=0.10)
    assert at_5s.adaptation == "converged"
    true_design = design(DesignSpec(parameters=TRUE)).observer
    ref, _ = Observer(true_design).run(sim.accel, sim.duty_cycle)
    late = sim.time_s >= 5.0
    ours = nrmse(force[late], sim.force_n[late], skip_s=0.0)
    best = nrmse(ref[late], sim.force_n[late], skip_s=0.0)
    assert ours <= 1.5 * best
    fixed = dataclasses.replace(bank, members=[], adaptation={"mode": "off"})  # nominal gain only
    nominal_only, _ = Observer(fixed).run(sim.accel, sim.duty_cycle)
    assert ours < nrmse(nominal_only[late], sim.force_n[late], skip_s=0.0)


@pytest.mark.slow
def test_stays_nominal_on_the_nominal_plant(bank):
    _, _, history = _run(bank, _iso(NOMINAL, duration_s=4.0))
    assert history[-1].parameters == NOMINAL.as_dict()


def _in_box(params: dict) -> bool:
    return all(abs(params[k] / getattr(NOMINAL, k) - 1) <= UNCERTAINTY[k] + 1e-12 for k in params)


@pytest.mark.slow
@pytest.mark.parametrize(
    "road,duty",
    [
        (FlatRoad(), DutySchedule("switching", seed=3)),
        (Iso8608Road("C", 20.0, 0.2, seed=3), DutySchedule("constant", 0.3)),
    ],
)
def test_flat_road_or_constant_duty_keep_parameters_in_the_box(bank, road, duty):
    sc = Scenario(name="b", duration_s=3.0, seed=3, road=road, duty=duty, parameters=TRUE)
    _, force, history = _run(bank, sc)
    assert np.all(np.isfinite(force))
    assert all(_in_box(h.parameters) for h in history)
    if isinstance(road, FlatRoad):  # nothing excites the parameters: frozen
        assert history[-1].adaptation == "frozen"
        assert history[-1].parameters == NOMINAL.as_dict()


@pytest.mark.slow
@pytest.mark.parametrize("reading", [163.8, 0.0, float("nan")])
def test_stuck_or_saturated_sensor_keeps_everything_bounded(bank, reading):
    sim = simulate(_iso(TRUE, duration_s=2.0))
    obs = Observer(bank)
    obs.run(sim.accel[:1000], sim.duty_cycle[:1000])
    bad = sim.accel[1000:].copy()
    bad[:, 0] = reading
    force, states = obs.run(bad, sim.duty_cycle[1000:])
    h = obs.health()
    assert _in_box(h.parameters)
    if np.isfinite(reading):
        assert np.all(np.isfinite(force)) and np.all(np.isfinite(states))
        assert h.nis > 10.0


@pytest.mark.slow
def test_an_unstable_member_is_refused_at_load(bank, tmp_path):
    from test_observer import _rehash

    data = bank.to_dict()
    data["adaptation"]["members"][2]["matrices"]["M"] = (
        -np.asarray(data["adaptation"]["members"][2]["matrices"]["M"])
    ).tolist()
    p = tmp_path / "bad-bank.json"
    p.write_text(json.dumps(_rehash(data)))
    with pytest.raises(ObserverFileError, match="unstable error dynamics of adaptation member 2"):
        ObserverFile.load(p)


def test_grid_outside_the_table2_box_is_refused():
    with pytest.raises(DesignError, match=r"adapt_ms .* Table 2 box"):
        DesignSpec(adapt_ms=(0.4, 1.0))


@pytest.mark.slow
def test_padding_keeps_a_member_and_the_probe_takes_the_leaky_difference(bank):
    from design.hypotheses import (
        PROBE_LEAK,
        PROBE_ORDER,
        PROBE_SCALE,
        measurement_probe,
        probe_states,
        reorder_pad,
        split_names,
    )

    head, tail = split_names(True)
    n = bank.nstates + probe_states()
    mats = reorder_pad(bank.state_names, bank.matrices, head, tail, n)
    names = (*head, *(f"aux_{j}" for j in range(probe_states())), *tail)
    padded = dataclasses.replace(
        bank,
        matrices=mats,
        state_names=names,
        x0=np.zeros(n),
        members=[],
        adaptation={"mode": "off"},
    )
    single = dataclasses.replace(bank, members=[], adaptation={"mode": "off"})
    sim = simulate(_iso(TRUE, duration_s=0.5))
    ref, _ = Observer(single).run(sim.accel, sim.duty_cycle)
    pad, _ = Observer(padded).run(sim.accel, sim.duty_cycle)
    np.testing.assert_allclose(pad, ref, rtol=0, atol=1e-9)  # padding changes nothing
    probe = measurement_probe(n, 0.05)
    assert stability_margin(probe, 1.0)[0] < 1.0 and not np.any(probe["H"])
    obs = Observer(dataclasses.replace(padded, matrices=probe))
    e = []
    for y, u in zip(sim.accel, sim.duty_cycle, strict=True):
        obs.step(*y, u)
        e.append(obs.innovation[0])
    y = sim.accel[:, 0]
    k = PROBE_ORDER
    expect = sum(
        (-1) ** j * math.comb(k, j) * PROBE_LEAK**j * y[k - j : len(y) - j] for j in range(k + 1)
    )
    np.testing.assert_allclose(np.array(e)[k:], expect, atol=1e-9)
    for _ in range(500):  # lost samples: it extrapolates y with roots λ, and decays
        obs.skip(0.5)
    assert np.abs(obs.x_prior).max() / PROBE_SCALE < np.abs(y).max()


@pytest.fixture(scope="module")
def shipped() -> ObserverFile:
    return ObserverFile.load()


def _sensor_of(observer_file, obs):
    b = obs._bank
    return observer_file.adaptation["sensors"][int(b.member_sensor[b.sel])]


@pytest.mark.slow
@pytest.mark.parametrize(
    "cutoff,order,expected",
    [(None, 1, None), (150.0, 1, 150.0), (200.0, 1, 200.0)],
)
def test_the_shipped_bank_tells_the_sensor_low_pass_from_its_noise_floor(
    shipped, cutoff, order, expected
):
    from gateway.sim import SensorEffects

    sc = dataclasses.replace(
        _iso(NOMINAL, duration_s=4.0),
        sensors=SensorEffects(cutoff_hz=(cutoff, cutoff), order=(order,) * 2),
    )
    sim = simulate(sc)
    obs = Observer(shipped)
    force, _ = obs.run(sim.accel, sim.duty_cycle)
    assert _sensor_of(shipped, obs)["cutoff_hz"] == expected
    late = sim.time_s >= 2.0
    assert nrmse(force[late], sim.force_n[late], skip_s=0.0) < 0.0234
    assert obs.health().parameters == NOMINAL.as_dict()  # the probe is never the estimate


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("member_sensor", [0], "member_sensor"),
        ("probe", 0, "member_sensor"),
        ("noise_floor", [1.0, -1.0, 1.0, 1.0, 1.0], "member_sensor"),
        ("noise_floor", [1.0] * 7, r"noise_floor\[6\]: no member has this sensor"),
        ("nis_time_s", 1e300, r"nis_time_s = 1e\+300: the NIS average would never move"),
    ],
)
def test_a_bad_sensor_hypothesis_table_is_refused_at_load(shipped, tmp_path, key, value, match):
    from test_observer import _rehash

    data = shipped.to_dict()
    data["adaptation"][key] = value
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(_rehash(data)))
    with pytest.raises(ObserverFileError, match=r"bad\.json: adaptation\." + match):
        ObserverFile.load(p)


def _lossy_run(observer_file, sim, lost):
    """The observer bridged as the loop bridges it (prediction over a lost sample, then the
    gain switched on loss while it is active); every member's force on every sample, and
    the samples at which the designed gains took over again, the largest state, the
    observer."""
    from gateway.observer.bridging import loss_gain

    obs = Observer(observer_file)
    lg = loss_gain(obs)
    assert lg is not None
    H = np.stack([m["H"][0] for _, m in obs.members])
    force = np.empty((len(sim.time_s), len(H)))
    handed_back, was_active, worst = [], False, 0.0
    for k, (y, u) in enumerate(zip(sim.accel, sim.duty_cycle, strict=True)):
        if lost[k]:
            obs.skip(u)
            lg.gap(1)
        elif lg.active:
            lg.step(obs, *y, u)
        else:
            obs.step(*y, u)
        if was_active and lg.P is None:  # P ⪯ 1.5 P̄: the designed gains from here
            handed_back.append(k)
        was_active = lg.P is not None
        x = obs.snapshot().x
        worst = max(worst, float(np.abs(x).max()))
        force[k] = np.einsum("kn,kn->k", H, x)
    return force, lg, handed_back, worst, obs


def _member(observer_file, cutoff, order):
    sensors = observer_file.adaptation["sensors"]
    kind = next(
        i for i, s in enumerate(sensors) if s["cutoff_hz"] == cutoff and s["order"] == order
    )
    return observer_file.adaptation["member_sensor"].index(kind)


@pytest.mark.slow
@pytest.mark.parametrize("loss,bound", [("bernoulli", 3.0), ("bursts", 5.0)])
def test_every_sensor_hypothesis_member_is_bridged_by_its_own_kalman_gain(shipped, loss, bound):
    """30 % random loss (goal ×3), or bursts of 8 samples, 10 % (the bursty rows' goal
    ×5): the second-order 100 Hz member, whose designed gain between predictions diverged
    (×10⁴ its loss-free error), stays within the goal and every member bounded; after 3 s
    of 30 % loss the designed gains take over again once P ⪯ 1.5 P̄ (1.5 s later: the
    slow direction of equal velocity and offset errors)."""
    from gateway.sim import SensorEffects

    sc = dataclasses.replace(
        _iso(NOMINAL, duration_s=5.0),
        road=Iso8608Road("D", 20.0, 0.2, seed=21),
        sensors=SensorEffects(cutoff_hz=(100.0, 100.0), order=(2, 2)),
    )
    sim = simulate(sc)
    rng = np.random.default_rng(5)
    n = len(sim.time_s)
    if loss == "bernoulli":
        lost = rng.random(n) < 0.3
    else:  # Gilbert–Elliott: into a burst at 1/72 a sample, out of it at 1/8
        lost, bad = np.zeros(n, bool), False
        for k in range(n):
            bad = rng.random() < (1 / 72 if not bad else 7 / 8)
            lost[k] = bad
    lost[sim.time_s >= 3.0] = False
    i = _member(shipped, 100.0, 2)
    force, lg, handed_back, worst, _ = _lossy_run(shipped, sim, lost)
    clean, *_ = _lossy_run(shipped, sim, np.zeros(n, bool))
    assert lg.rows is not None and set(lg.rows.tolist()) == set(range(len(shipped.members))) - {
        shipped.adaptation["probe"]
    }
    # the model's 5, the body force, 2 × 2 filter states, 2 offsets
    assert lg.n_active[lg.rows.tolist().index(i)] == 12
    seen = ~lost & (sim.time_s >= 0.5)
    ours = nrmse(force[seen, i], sim.force_n[seen], skip_s=0.0)
    ref = nrmse(clean[seen, i], sim.force_n[seen], skip_s=0.0)
    assert ours <= bound * ref and worst < 1e3
    if loss == "bernoulli":
        assert handed_back and not lg.active  # P ⪯ 1.5 P̄ again: the designed gains


@pytest.mark.parametrize("cutoff,order", [(None, 1), (150.0, 1), (100.0, 2)])
def test_a_hypothesis_member_hands_back_once_within_1_5_steady_state(shipped, cutoff, order):
    """After a gap of 20 samples the Kalman recursion brings every member's covariance
    within 1.5 P̄ (its own designed filter's, from its own noise model) in every
    direction, and from there the member's designed gain keeps it there (Loewner:
    Φ_M(r P̄) = r P̄ − (r − 1) Q ⪯ r P̄)."""
    from gateway.observer.bridging import RETURN_FACTOR, loss_gain

    lg = loss_gain(Observer(shipped))
    assert lg is not None and lg.rows is not None
    j = lg.rows.tolist().index(_member(shipped, cutoff, order))
    active = {None: 8, 150.0: 10, 100.0: 12}[cutoff]  # its design model's states
    assert lg.n_active[j] == active and lg.P_bar.shape[1] == 12
    filler = np.arange(12) >= active  # decoupled padding: P = I, K = 0 there
    np.testing.assert_array_equal(lg.P_bar[j][np.ix_(filler, filler)], np.eye(12 - active))
    lg.gap(20)
    saved = lg.save()
    K = lg.kalman()
    assert K is not None and not np.any(K[j][filler]) and np.any(K[j][~filler])
    lg.restore(saved)
    assert lg.ratios(lg.P)[j] > 2 * RETURN_FACTOR
    steps = 0
    while lg.P is not None:
        P_before = lg.P
        assert lg.kalman() is not None
        steps += 1
        assert steps < 20000
    assert lg.ratios(P_before)[j] > 1.0  # it was not back before the last step
    F, C, M, W, V, Pb = lg.F[j], lg.C[j], lg.M[j], lg.W[j], lg.V, lg.P_bar[j]
    IMC = np.eye(len(F)) - M @ C
    P = RETURN_FACTOR * Pb
    for _ in range(200):
        P = IMC @ (F @ P @ F.T + W) @ IMC.T + M @ V @ M.T
        assert np.linalg.eigvalsh(RETURN_FACTOR * Pb - P).min() >= -1e-12 * np.abs(Pb).max()


@pytest.mark.slow
def test_the_probe_leaves_out_the_samples_refilling_its_history_and_tells_the_sensor(shipped):
    """10 % random loss: a lost sample spoils the probe's next 7 differences (thousands of
    times the noise floor); left out of its average, the probe reads the same level as
    without loss and the bank finds the second-order 100 Hz sensor."""
    from gateway.sim import SensorEffects

    sc = dataclasses.replace(
        _iso(NOMINAL, duration_s=3.0),
        road=Iso8608Road("D", 20.0, 0.2, seed=21),
        sensors=SensorEffects(cutoff_hz=(100.0, 100.0), order=(2, 2)),
    )
    sim = simulate(sc)
    levels = []
    for rate in (0.0, 0.1):
        lost = np.random.default_rng(7).random(len(sim.time_s)) < rate
        _, lg, _, _, obs = _lossy_run(shipped, sim, lost)
        b = obs._bank
        assert _sensor_of(shipped, obs) == {"cutoff_hz": 100.0, "order": 2, "delay_s": 0.0}
        assert lg.probe == b.probe and lg.probe_refill == 7 and b.keep_probe_average
        age = b.samples - b._probe_start  # the samples it averaged
        beta = (1.0 - b.alpha) ** age
        levels.append((float(b.nis[b.probe]) - 2.0 * beta) / (1.0 - beta))
        if rate:
            assert age < int((~lost).sum()) - 7 * int(lost.sum()) // 2  # the refills left out
    assert levels[1] == pytest.approx(levels[0], rel=0.3)


def test_the_gate_widens_by_the_selected_sensor_model_s_members(shipped):
    """After a gap the plausibility gate of the selected member's innovation widens by the
    innovation variance of its own sensor model's members: a second-order member's grows
    more, and would let an implausible frame through on an ideal sensor."""
    from gateway.observer.bridging import loss_gain

    lg = loss_gain(Observer(shipped))
    assert lg is not None and lg.member_kind is not None
    lg.gap(10)
    S = lg._next_prior()[2]
    r = np.diagonal(S, axis1=1, axis2=2) / lg._s_bar
    ideal = lg.member_kind == 0  # the bank starts on the nominal ideal member
    assert lg.innovation_scale() == pytest.approx(tuple(r[ideal].max(axis=0)))
    assert r.max(axis=0)[0] > r[ideal].max(axis=0)[0]


def _decide_on_arrays(b) -> None:
    """The bank's choice read straight from its rule on numpy arrays (the yardstick)."""
    from gateway.observer.bank import PROBE_MAX_RATIO, PROBE_MIN_SAMPLES, SENSOR_HYSTERESIS

    b.frozen = b.excitation < b.exc_min or not np.all(np.isfinite(b.nis))
    if b.frozen:
        return
    b.excited += 1
    b.restarted = b.restart_probe(on_gap=False)
    start, nis = min(b._probe_start, b.samples), b.nis
    if b.probe >= 0 and b.samples - start >= PROBE_MIN_SAMPLES:
        beta = (1.0 - b.alpha) ** (b.samples - start)
        floor = (float(nis[b.probe]) - 2.0 * beta) / (1.0 - beta)
        dist = np.abs(np.log(max(floor, 1e-12)) - b.noise_floor)
        current, hyp = b.member_sensor[b.sel], int(np.argmin(dist))
        known = floor < PROBE_MAX_RATIO * float(np.exp(b.noise_floor.max()))
        if known and hyp != current and dist[hyp] < dist[current] - SENSOR_HYSTERESIS:
            same = np.flatnonzero(b.member_sensor == hyp)
            b.sel, b.last_switch = int(same[np.argmin(nis[same])]), b.samples
            return
    if b.probe >= 0:
        nis = np.where(b.member_sensor == b.member_sensor[b.sel], nis, np.inf)
    best = int(np.argmin(nis))
    after, nominal = b.excited > b.window, b.parameters[b.start]
    ratio = b.ratio
    if after and b.parameters[b.sel] == nominal:
        ratio = b.ratio_settled
    elif after and b.parameters[best] != nominal:
        ratio = b.ratio_off_nominal
    if best != b.sel and nis[best] < ratio * nis[b.sel]:
        b.sel, b.last_switch = best, b.samples


def test_the_banks_choice_on_floats_is_its_rule_on_arrays():
    rng = np.random.default_rng(5)
    obs = Observer(ObserverFile.load())
    b = obs._bank
    K = len(b.parameters)
    for trial in range(3000):
        nis = rng.lognormal(0.0, 1.5, K)
        if trial % 7 == 0:
            nis[rng.integers(K)] = nis[rng.integers(K)]  # a tie
        if trial % 97 == 0:
            nis[rng.integers(K)] = (np.nan, np.inf)[trial % 2]
        b.nis[:] = nis
        b.excitation = float(rng.choice([0.0, 1.0, 10.0]))
        b.samples = int(rng.integers(0, 2000))
        b._probe_start = int(rng.integers(0, 2000))
        b.sel = int(rng.integers(K))
        b.excited = int(rng.integers(0, 2 * b.window + 2))
        saved = obs._S.copy(), (b.sel, b.samples, b._probe_start, b.excited)
        _decide_on_arrays(b)
        expect = (b.sel, b.frozen, b.last_switch, b.restarted, b.excited)
        obs._S[...] = saved[0]
        b.sel, b.samples, b._probe_start, b.excited = saved[1]
        b._decide()
        assert (b.sel, b.frozen, b.last_switch, b.restarted, b.excited) == expect, trial


def test_the_shipped_bank_holds_the_whole_ms_c0_grid_each_member_certified(shipped):
    from design.spec import ADAPT_C0, ADAPT_MS

    sensor = shipped.adaptation["member_sensor"]
    ideal = [p for (p, _), s in zip(shipped.members, sensor, strict=True) if s == 0]
    grid = {(round(p.ms / NOMINAL.ms, 6), round(p.c0 / NOMINAL.c0, 6)) for p in ideal}
    assert grid == {(a, b) for a in ADAPT_MS for b in ADAPT_C0} and len(ideal) == len(grid)
    assert all(_in_box(p.as_dict()) for p in ideal)
    cert = shipped.certificate["adaptation"]
    assert cert["members"] == len(shipped.members) and cert["certified"] == cert["members"] - 1
    assert cert["verified"] is True and cert["lmi_margin_min"] > 0 and not cert["left_out"]
    radius = shipped.certificate["pole_radius"]
    for (_, mats), s in zip(shipped.members, sensor, strict=True):
        if s == 0:
            assert stability_margin(mats, 1.0)[0] < radius


def _decide_on(bank_file, nis, excitation=1.0, excited=0, sel=None):
    """The bank's choice on given averaged NIS values (one a member), from its start or
    from member ``sel`` (``excited``: the excited decisions taken before)."""
    obs = Observer(bank_file)
    b = obs._bank
    assert b is not None
    if sel is not None:
        b.sel = sel
    b.nis[:] = nis
    b.excitation = excitation
    b.excited = excited
    b._decide()
    return b


@pytest.mark.slow
def test_after_the_switch_window_only_a_clear_advantage_moves_the_choice(bank):
    """Within ``switch_window_s`` of excited road a member below ``switch_ratio`` of the
    current one's NIS takes over; after it, only one below ``switch_ratio_settled``."""
    from gateway.observer import BANK_SWITCH_DEFAULTS

    a = {**BANK_SWITCH_DEFAULTS, **bank.adaptation}
    window = round(a["switch_window_s"] * bank.sample_rate_hz / a["decide_every"])
    start = [p for p, _ in bank.members].index(NOMINAL)
    other = (start + 1) % len(bank.members)
    nis = np.full(len(bank.members), 10.0)
    nis[other] = 10.0 * (a["switch_ratio"] + a["switch_ratio_settled"]) / 2  # in between
    assert _decide_on(bank, nis, excited=window - 1).sel == other
    assert _decide_on(bank, nis, excited=window).sel == start
    nis[other] = 10.0 * a["switch_ratio_settled"] * 0.99
    assert _decide_on(bank, nis, excited=10 * window).sel == other
    frozen = _decide_on(bank, nis, excitation=0.0, excited=window - 1)
    assert frozen.excited == window - 1  # a flat road does not use up the window


@pytest.mark.slow
def test_after_the_switch_window_an_off_nominal_choice_is_refined_sooner(bank):
    """After the window, from a member off the nominal parameters another such takes over
    below ``switch_ratio_off_nominal`` (milder than ``switch_ratio``); a move back to the
    nominal parameters and every move within the window keep ``switch_ratio``."""
    from gateway.observer import BANK_SWITCH_DEFAULTS

    a = {**BANK_SWITCH_DEFAULTS, **bank.adaptation}
    assert a["switch_ratio"] < a["switch_ratio_off_nominal"] < 1
    window = round(a["switch_window_s"] * bank.sample_rate_hz / a["decide_every"])
    params = [p for p, _ in bank.members]
    start = params.index(NOMINAL)
    off = [k for k, p in enumerate(params) if p != NOMINAL]
    sel, other = off[0], off[1]
    nis = np.full(len(params), 10.0)
    nis[other] = 10.0 * (a["switch_ratio"] + a["switch_ratio_off_nominal"]) / 2  # in between
    assert _decide_on(bank, nis, excited=window, sel=sel).sel == other
    assert _decide_on(bank, nis, excited=window - 1, sel=sel).sel == sel  # in the window
    nis[other] = 10.0 * a["switch_ratio_off_nominal"] * 1.01  # just above: stays
    assert _decide_on(bank, nis, excited=window, sel=sel).sel == sel
    nis[other], nis[start] = 10.0, 10.0 * (a["switch_ratio"] + a["switch_ratio_off_nominal"]) / 2
    assert _decide_on(bank, nis, excited=window, sel=sel).sel == sel  # back to nominal: 0.2


@pytest.mark.slow
def test_the_shipped_bank_refines_a_first_off_nominal_choice(shipped):
    """A random Table 2 plant (a held-out case: ms × 0.62, c0 × 1.13, every other
    parameter off too): the first seconds take the bank to ms × 0.5, c0 × 0.9; the NIS
    then points to ms × 0.6, c0 × 1.1 but never below 0.2 of the current one's. With
    ``switch_ratio_off_nominal`` the bank moves on, and the force error is less than half."""
    from pathlib import Path

    from gateway.sim import load_scenario

    bench = Path(__file__).resolve().parents[1] / "bench" / "data" / "heldout"
    sim = simulate(load_scenario(str(bench / "heldout-2041-draw-3.toml")))
    strict = dataclasses.replace(
        shipped, adaptation={**shipped.adaptation, "switch_ratio_off_nominal": 0.2}
    )
    figures = {}
    for name, f in (("refined", shipped), ("strict", strict)):
        obs = Observer(f)
        force, _ = obs.run(sim.accel, sim.duty_cycle)
        p = obs.health().parameters
        figures[name] = (
            round(p["ms"] / NOMINAL.ms, 2),
            round(p["c0"] / NOMINAL.c0, 2),
            nrmse(force, sim.force_n, sim.time_s),
        )
    assert figures["strict"][:2] == (0.5, 0.9)
    assert figures["refined"][:2] == (0.6, 1.1)
    assert figures["refined"][2] < 0.5 * figures["strict"][2]


@pytest.mark.slow
def test_the_shipped_bank_keeps_the_nominal_member_under_a_damper_hysteresis(shipped):
    """Nominal plant, a Dahl hysteresis of 5.3 N the model lacks (a held-out case): no
    member explains it, and the ms × 0.72, c0 × 0.8 one that absorbs it (its NIS 0.21 –
    0.25 of the nominal one's after 4 s) cost ×3.4 the nominal gain's force error; a
    wrong ms, c0 shows within the first second (ratio below 0.1 by 2.3 s on every shipped
    case)."""
    from pathlib import Path

    from gateway.sim import load_scenario

    bench = Path(__file__).resolve().parents[1] / "bench" / "data" / "heldout"
    sc = load_scenario(str(bench / "heldout-2026-dahl-1.toml"))
    assert sc.parameters == NOMINAL and sc.damper.hysteresis == "dahl"
    sim = simulate(sc)
    obs = Observer(shipped)
    force, _ = obs.run(sim.accel, sim.duty_cycle)
    assert obs.health().parameters == NOMINAL.as_dict()
    fixed = dataclasses.replace(shipped, members=[], adaptation={"mode": "off"})
    nominal_only, _ = Observer(fixed).run(sim.accel, sim.duty_cycle)
    assert nrmse(force, sim.force_n, sim.time_s) < 1.2 * nrmse(
        nominal_only, sim.force_n, sim.time_s
    )


@pytest.mark.slow
def test_the_choice_switches_only_below_switch_ratio_of_the_current_members_nis(bank):
    ratio = bank.adaptation["switch_ratio"]
    start = [p for p, _ in bank.members].index(NOMINAL)
    nis = np.full(len(bank.members), 10.0)
    other = (start + 1) % len(bank.members)
    nis[other] = 10.0 * ratio * 1.01  # just above the threshold: stays
    assert _decide_on(bank, nis).sel == start
    nis[other] = 10.0 * ratio * 0.99  # just below: takes over
    b = _decide_on(bank, nis)
    assert b.sel == other and b.state() == "adapting"
    low = bank.adaptation["excitation_min_mps2"] ** 2 / 2  # below the excitation: frozen
    b = _decide_on(bank, nis, excitation=low)
    assert b.sel == start and b.state() == "frozen"
    nis[start] = float("nan")  # a non-finite NIS never moves the choice
    assert _decide_on(bank, nis).sel == start


@pytest.fixture(scope="module")
def c0_bank(tmp_path_factory) -> ObserverFile:
    result = design(DesignSpec(adapt_ms=(1.0, 1.15), adapt_c0=(0.8, 0.9, 1.0)))
    path = result.observer.save(tmp_path_factory.mktemp("c0") / "bank.json")
    return ObserverFile.load(path)


@pytest.mark.slow
def test_a_c0_between_the_coarse_steps_is_found_on_the_finer_grid(c0_bank):
    """ms × 1.15, c0 × 0.9: on c0 ∈ {0.8, 1} the bank settles on a neighbour; with 0.9 it
    finds the plant, and its force is better."""
    truth = NOMINAL.replace(ms=NOMINAL.ms * 1.15, c0=NOMINAL.c0 * 0.9)
    sim = simulate(_iso(truth, duration_s=5.0))
    coarse = dataclasses.replace(
        c0_bank, members=[(p, m) for p, m in c0_bank.members if p.c0 != truth.c0]
    )
    late = sim.time_s >= 2.0
    figures = {}
    for name, f in (("fine", c0_bank), ("coarse", coarse)):
        obs = Observer(f)
        force, _ = obs.run(sim.accel, sim.duty_cycle)
        figures[name] = (obs.health().parameters, nrmse(force[late], sim.force_n[late], skip_s=0))
    assert figures["fine"][0] == truth.as_dict()
    assert figures["fine"][1] < figures["coarse"][1]


@pytest.mark.slow
def test_the_switch_window_settings_are_read_from_the_file_and_checked(bank, tmp_path):
    from test_observer import _rehash

    data = bank.to_dict()
    data["adaptation"].update(switch_window_s=3.0, switch_ratio_settled=0.05)
    p = tmp_path / "window.json"
    p.write_text(json.dumps(_rehash(data)))
    b = Observer(ObserverFile.load(p))._bank
    assert b is not None and b.window == 60 and b.ratio_settled == 0.05
    data["adaptation"]["switch_ratio_settled"] = 0.0
    p.write_text(json.dumps(_rehash(data)))
    with pytest.raises(ObserverFileError, match=r"adaptation\.switch_ratio_settled = 0\.0"):
        ObserverFile.load(p)
    data["adaptation"].update(switch_ratio_settled=0.1, switch_ratio_off_nominal=1.5)
    p.write_text(json.dumps(_rehash(data)))
    with pytest.raises(
        ObserverFileError, match=r"switch_ratio_off_nominal = 1\.5: expected a ratio"
    ):
        ObserverFile.load(p)
    data["adaptation"]["switch_ratio_off_nominal"] = 0.1  # never stricter than switch_ratio
    p.write_text(json.dumps(_rehash(data)))
    b = Observer(ObserverFile.load(p))._bank
    assert b is not None and b.ratio_off_nominal == b.ratio


@pytest.mark.slow
def test_the_bank_gives_exactly_the_output_of_its_selected_member_alone(bank):
    """The choice only selects an output: while member k is selected the bank's estimate is
    bit for bit member k run on its own (``bench/accuracy/bank_members.py`` scores a member
    held so); the plant ms × 1.3, c0 × 0.8 makes the bank move off the nominal member."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "accuracy" / "bank_members.py"
    spec = importlib.util.spec_from_file_location("bank_members_bench", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    sim = simulate(_iso(TRUE, duration_s=2.0))
    obs = Observer(bank)
    force, selected = np.empty(len(sim.time_s)), np.empty(len(sim.time_s), dtype=int)
    for k in range(len(sim.time_s)):
        force[k] = obs.step(*sim.accel[k], sim.duty_cycle[k])
        selected[k] = obs.snapshot().bank[0]
    alone = bench.member_forces(bank, sim)
    assert alone.shape == (len(bank.members), len(sim.time_s))
    assert len(set(selected.tolist())) > 1  # it did switch
    np.testing.assert_array_equal(force, alone[selected, np.arange(len(force))])


# -- the compiled decision: the same choices and state as the Python one ------------------


def _bank_of(obs: Observer) -> _Bank:
    assert obs._bank is not None
    return obs._bank


@functools.cache
def _twins(probe: bool) -> tuple[Observer, Observer]:
    """Two observers of the shipped bank (with its noise probe and sensor hypotheses, or
    without them: one NIS ranking over every member), on the compiled kernel."""
    pytest.importorskip("numba", reason="the compiled decision needs numba (extra 'fast')")
    f = ObserverFile.load()
    if not probe:
        drop = ("member_sensor", "noise_floor", "probe")
        kept = {k: v for k, v in f.adaptation.items() if k not in drop}
        f = dataclasses.replace(f, adaptation=kept)
    return Observer(f, kernel="numba"), Observer(f, kernel="numba")


_POOL = (0.0, 1e-300, 0.5, 2.0, 2.0, 10.0, 1e300)  # repeated values: ties


@st.composite
def _decision(draw: st.DrawFn, bank) -> dict:
    """One decision's input: every member's NIS (ties, a spoilt one: NaN, ±∞, any float),
    the probe's aimed near a noise floor, the excitation about its threshold, the probe's
    state below, at or above its restart bound."""
    K = len(bank.parameters)
    value = st.one_of(st.sampled_from(_POOL), st.floats(0.0, 50.0))
    nis = np.array(draw(st.lists(value, min_size=K, max_size=K)))
    if draw(st.booleans()):
        spoil = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, -0.0]), st.floats())
        nis[draw(st.integers(0, K - 1))] = draw(spoil)
    xp = np.zeros(bank.xp.shape[1])
    if bank.probe >= 0:
        floors = bank.noise_floor
        level = draw(st.one_of(st.sampled_from(floors.tolist()), st.floats(-30.0, 30.0)))
        beta = draw(st.floats(0.0, 0.99))  # as the probe's age gives, about
        nis[bank.probe] = math.exp(level + draw(st.floats(-1.0, 1.0))) * (1 - beta) + 2 * beta
        bound = PROBE_RESTART * bank._probe_scale
        at = draw(st.sampled_from([0.0, 0.5, 1.0, 2.0, math.nan, math.inf]))
        xp[draw(st.integers(0, len(xp) - 1))] = at * bound  # exactly the bound: restarts
    exc = bank.exc_min * draw(st.sampled_from([0.0, 0.999, 1.0, 1.001, 10.0, math.nan]))
    return {"nis": nis, "xp": xp, "exc": exc}


@st.composite
def _sequence(draw: st.DrawFn, probe: bool) -> tuple[dict, list[dict]]:
    bank = _bank_of(_twins(probe)[0])
    K = len(bank.parameters)
    state = {
        "samples": draw(st.integers(0, 4000)),
        "_probe_start": draw(st.integers(0, 4000)),
        "sel": draw(st.integers(0, K - 1)),
        "excited": draw(st.integers(0, 2 * bank.window + 2)),
        "last_switch": draw(st.integers(0, 4000)),
        "restarted": draw(st.booleans()),
        "keep_probe_average": draw(st.booleans()),
    }
    return state, draw(st.lists(_decision(bank), min_size=1, max_size=6))


_STATE = ("sel", "last_switch", "excited", "frozen", "restarted", "_probe_start")


@pytest.mark.slow
@pytest.mark.parametrize("probe", [True, False], ids=["probe", "no-probe"])
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_the_compiled_decision_gives_the_python_ones_choices_and_state(probe, data):
    """Sequences of decisions on random NIS and states: the compiled one (the compiled
    kernel's) and the Python one (the reference's) leave the same choice, the same state
    and the same bits of the kernel state (the probe's row restarted or not)."""
    state, steps = data.draw(_sequence(probe))
    obs_c, obs_py = _twins(probe)
    a, b = _bank_of(obs_c), _bank_of(obs_py)
    assert a._rule is not None
    b._rule = None  # the Python form
    for bank in (a, b):
        bank.reset()
        for k, v in state.items():
            setattr(bank, k, v)
    for step in steps:
        S = obs_py._S
        S[:, 2 * obs_py.file.nstates + 2] = step["nis"]
        if a.probe >= 0:
            b.xp[b.probe] = step["xp"]
        b.excitation = step["exc"]
        np.copyto(obs_c._S, S)
        a.decide()
        b.decide()
        assert [getattr(a, k) for k in _STATE] == [getattr(b, k) for k in _STATE]
        assert obs_c._S.tobytes() == S.tobytes()
        a.samples += a.every
        b.samples += b.every


@pytest.mark.slow
def test_the_compiled_decision_runs_the_bank_bit_for_bit_as_the_python_one(shipped):
    """A plant off the nominal parameters, 10 % of the samples lost (the probe restarts):
    the compiled kernel's observer with either decision, the same estimates bit for bit."""
    pytest.importorskip("numba", reason="the compiled decision needs numba (extra 'fast')")
    sim = simulate(_iso(TRUE, duration_s=4.0))
    lost = np.random.default_rng(3).random(len(sim.time_s)) < 0.1
    runs = []
    for compiled in (True, False):
        obs = Observer(shipped, kernel="numba")
        assert _bank_of(obs)._rule is not None
        if not compiled:
            _bank_of(obs)._rule = None  # the Python form
        out, chosen = [], []
        for k in range(len(sim.time_s)):
            if lost[k]:
                obs.skip(sim.duty_cycle[k])
            else:
                out.append(obs.step(*sim.accel[k], sim.duty_cycle[k]))
            chosen.append(obs._sel)
        runs.append((np.array(out), chosen, obs._S.copy()))
    assert len(set(runs[0][1])) > 1  # the choice moved
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1] and runs[0][2].tobytes() == runs[1][2].tobytes()


def test_the_reference_kernel_decides_in_python(shipped):
    assert _bank_of(Observer(shipped, kernel="reference"))._rule is None


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda a: {**a, "noise_floor": [*a["noise_floor"], 1e-3]}, r"noise_floor\[6\]: no member"),
        (lambda a: {**a, "nis_time_s": 1e300}, r"nis_time_s = 1e\+300: the NIS average"),
    ],
    ids=["floor without members", "NIS average frozen"],
)
def test_a_bank_its_probe_could_not_decide_on_is_refused(shipped, change, match):
    """A sensor hypothesis without members (nothing to switch to), or an NIS average that
    never moves (the probe's level would divide by 1 − β = 0): refused when built."""
    with pytest.raises(ObserverFileError, match=match):
        Observer(dataclasses.replace(shipped, adaptation=change(shipped.adaptation)))


def test_the_compiled_decision_meets_the_python_one_at_the_sensor_switch_to_the_bit():
    """The probe's NIS at the last float where the Python rule still moves to the next
    sensor hypothesis and the first where it stays, at many ages of the probe (its
    (1 − α)^age, its log): the compiled rule draws the line at the same bit. A fresh pair:
    the cached one carries what earlier tests on this worker left in its banks."""
    obs_c, obs_py = _twins.__wrapped__(True)
    a, b = _bank_of(obs_c), _bank_of(obs_py)
    b._rule = None
    h0, h1 = (int(a.member_sensor[a.start]), int(a.member_sensor[a.start]) + 1)
    rng = np.random.default_rng(11)

    def moves(bank, obs, nis_probe, age):
        bank.reset()
        bank.samples, bank.excitation = age, 1.0
        obs._S[:, 2 * obs.file.nstates + 2] = 2.0
        bank.nis[bank.probe] = nis_probe
        bank.decide()
        return int(bank.member_sensor[bank.sel]) == h1

    def bits(x):
        return int(np.float64(x).view(np.int64))

    for age in rng.integers(PROBE_MIN_SAMPLES, 20000, 60).tolist():
        beta = (1.0 - b.alpha) ** age
        lo, hi = (bits(math.exp(b.noise_floor[h]) * (1 - beta) + 2 * beta) for h in (h1, h0))
        assert moves(b, obs_py, np.int64(lo).view(np.float64), age)
        assert not moves(b, obs_py, np.int64(hi).view(np.float64), age)
        while hi - lo > 1:  # the Python rule's line, bisected on the floats' bits
            mid = (lo + hi) // 2
            if moves(b, obs_py, np.int64(mid).view(np.float64), age):
                lo = mid
            else:
                hi = mid
        for x, expect in ((lo, True), (hi, False)):
            assert moves(a, obs_c, np.int64(x).view(np.float64), age) is expect, age
