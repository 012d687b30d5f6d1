"""The compiled observer kernel against the numpy reference, and where it may run."""

import dataclasses
import functools
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import default_design, short_run
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.observer import Observer, ObserverFile, kernel, layout, loops
from gateway.sim import load_scenario
from gateway.sim.plant import simulate

numba = pytest.importorskip("numba", reason="the compiled kernel needs numba (extra 'fast')")


def _single_gain(observer_file: ObserverFile) -> ObserverFile:
    return dataclasses.replace(observer_file, members=[], adaptation={"mode": "off"})


@functools.cache
def iso_d(seconds: float = 20.0):
    return simulate(load_scenario("iso-d-switching").with_overrides(duration_s=seconds))


@functools.cache
def designed() -> ObserverFile:
    return default_design().observer


@pytest.fixture(params=["bank", "single", "published", "designed"])
def either(request, default_observer, published_observer) -> ObserverFile:
    """The shipped bank, its nominal gain alone, the paper's observer (dense F, G ≠ 0),
    and a gain from ``design``."""
    name = request.param
    if name == "designed":
        return designed()
    if name == "published":
        return published_observer
    return default_observer if name == "bank" else _single_gain(default_observer)


def _drive(obs: Observer, sim, gain_every: int = 97, skip_every: int = 61) -> np.ndarray:
    """Steps with a switched gain now and then and skipped samples: the daemon's calls."""
    rng = np.random.default_rng(5)
    K, n = len(obs.members), obs.file.nstates
    gains = np.stack([m["M"] for _, m in obs.members]) * rng.uniform(0.5, 1.5, (K, n, 2))
    out = []
    for k in range(len(sim.duty_cycle)):
        a, b, u = float(sim.accel[k, 0]), float(sim.accel[k, 1]), float(sim.duty_cycle[k])
        if k % skip_every == 7:
            obs.skip(u)
            out.append(obs.force_n)
            continue
        gain = gains if k % gain_every == 3 else (gains[:1] if k % gain_every == 5 else None)
        out.append(obs.step(a, b, u, gain=gain))
    return np.asarray(out)


@pytest.mark.slow
def test_compiled_and_reference_agree_over_a_long_run_with_skips_and_gains(either):
    sim = iso_d()
    fast, ref = Observer(either, kernel="numba"), Observer(either, kernel="reference")
    assert (fast.kernel, ref.kernel) == ("numba", "reference")
    f, r = _drive(fast, sim), _drive(ref, sim)
    assert np.max(np.abs(f - r)) < 1e-9 and np.max(np.abs(r)) > 1.0
    np.testing.assert_allclose(fast.x, ref.x, rtol=0, atol=1e-9)
    assert fast.health().adaptation == ref.health().adaptation
    assert fast.health().parameters == ref.health().parameters
    assert fast.nis == pytest.approx(ref.nis, rel=1e-9)
    assert fast.innovation_for(0.3, -1.0) == pytest.approx(ref.innovation_for(0.3, -1.0), 1e-9)


@pytest.mark.slow
def test_the_run_api_agrees_with_the_reference_and_with_step_bit_for_bit(either):
    sim = iso_d(10.0)
    run_f, states_f = Observer(either, kernel="numba").run(sim.accel, sim.duty_cycle)
    run_r, states_r = Observer(either, kernel="reference").run(sim.accel, sim.duty_cycle)
    assert np.max(np.abs(run_f - run_r)) < 1e-9
    np.testing.assert_allclose(states_f, states_r, rtol=0, atol=1e-9)
    obs = Observer(either, kernel="numba")
    stepped = [obs.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(len(sim.duty_cycle))]
    np.testing.assert_array_equal(run_f, stepped)
    np.testing.assert_array_equal(states_f[-1], obs.x)


@pytest.mark.slow
def test_the_bank_switches_member_on_both_paths_at_the_same_sample(default_observer):
    """A plant off the nominal parameters: the choice moves, the same way on both paths."""
    sim = simulate(load_scenario("iso-d-vertex-light").with_overrides(duration_s=20.0))
    chosen = {}
    for name in ("numba", "reference"):
        obs = Observer(default_observer, kernel=name)
        sel = [obs.health().parameters["ms"]]
        for k in range(0, len(sim.duty_cycle), 170):
            obs.run(sim.accel[k : k + 170], sim.duty_cycle[k : k + 170])
            sel.append(obs.health().parameters["ms"])
        chosen[name] = sel
    assert chosen["numba"] == chosen["reference"] and len(set(chosen["numba"])) > 1


def test_the_compiled_path_is_deterministic_and_restores_exactly(either):
    sim = short_run("iso", 3.0)
    a = _drive(Observer(either, kernel="numba"), sim)
    obs = Observer(either, kernel="numba")
    b = _drive(obs, sim)
    np.testing.assert_array_equal(a, b)
    state = obs.snapshot()
    after = [obs.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(200)]
    obs.restore(state)
    assert [obs.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(200)] == after


def test_observers_of_one_file_step_on_one_copy_of_its_parameters(default_observer):
    """The corners of one file share the packed parameters (the kernels only read them);
    another gain packs its own, and each observer keeps its own state."""
    a, b = Observer(default_observer, kernel="numba"), Observer(default_observer, kernel="numba")
    single = Observer(_single_gain(default_observer), kernel="numba")
    assert a._P is b._P and single._P is not a._P and a._S is not b._S
    sim = short_run("iso", 1.0)
    fa = [a.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(300)]
    assert b.samples == 0 and a.force_n != b.force_n
    assert [b.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(300)] == fa


def test_the_public_views_follow_the_selected_member_without_copies(default_observer):
    obs = Observer(default_observer, kernel="numba")
    x = obs.x
    obs.step(0.5, -0.3, 0.2)
    assert np.shares_memory(x, obs.snapshot().buffer) is False
    assert x is obs.x and np.array_equal(x, obs.x)  # a view, bound once per selection
    assert obs.force_n == pytest.approx(float(obs.H @ obs.x), abs=1e-9)


def test_a_wrong_argument_type_is_an_error_never_a_compile(default_observer):
    obs = Observer(default_observer, kernel="numba")
    with pytest.raises(ValueError, match="gain"):
        obs.step(0.1, 0.1, 0.1, gain=np.zeros((3, 2, 2)))
    k = kernel.compiled()
    with pytest.raises(TypeError):
        k.step(obs._P.astype(np.float32), obs._S, obs._nogain, 0.0, 0.0, 0.0, 0)
    assert len(k.step.signatures) == 1


def test_an_unknown_kernel_name_is_refused():
    with pytest.raises(kernel.KernelUnavailableError, match="expected one of"):
        kernel.select("fortran")


def _child(code: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``code`` run by a fresh interpreter, in this environment without numba's, the
    project's and the unit's variables, plus ``env``."""
    full = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "DAMPER_"))}
    full.pop("CACHE_DIRECTORY", None)
    full.update(env or {})
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=full,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_without_numba_the_reference_runs(tmp_path):
    r = _child(
        """
        import sys
        sys.modules["numba"] = None  # as on a machine without the 'fast' extra
        from gateway.observer import Observer, ObserverFile
        from gateway.observer import kernel
        obs = Observer(ObserverFile.load())
        print(obs.kernel, obs.step(0.1, 0.2, 0.3))
        try:
            Observer(ObserverFile.load(), kernel="numba")
        except kernel.KernelUnavailableError as err:
            print("refused:", err)
        """,
        {},
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("reference ") and "refused: numba is not installed" in r.stdout


def test_no_executable_memory_falls_back_to_the_reference():
    """systemd's MemoryDenyWriteExecute=yes, as the kernel's own prctl(PR_SET_MDWE)."""
    r = _child(
        """
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
            raise SystemExit(77)
        from gateway.observer import Observer, ObserverFile
        from gateway.observer import kernel
        obs = Observer(ObserverFile.load())
        print(obs.kernel, kernel.select().why)
        """,
        {},
    )
    if r.returncode == 77:
        pytest.skip("this kernel has no PR_SET_MDWE")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("reference ") and "executable memory" in r.stdout


@pytest.mark.slow
def test_the_cache_goes_to_the_units_cache_directory(tmp_path):
    code = """
        import time
        t = time.perf_counter()
        from gateway.observer import Observer, ObserverFile
        obs = Observer(ObserverFile.load())
        print(obs.kernel, obs.step(0.1, 0.2, 0.3), time.perf_counter() - t)
        """
    env = {"CACHE_DIRECTORY": str(tmp_path / "cache")}
    first = _child(code, env)
    assert first.returncode == 0, first.stderr
    assert first.stdout.startswith("numba ")
    cached = list((tmp_path / "cache" / "numba").rglob("*.nbi"))
    assert len(cached) >= 5, cached  # step, skip, refresh, output, run
    second = _child(code, env)
    assert second.returncode == 0, second.stderr
    assert second.stdout.split()[1] == first.stdout.split()[1]  # the same bits


def test_a_snapshot_into_an_old_one_reuses_its_buffer(either):
    sim = short_run("iso", 3.0)
    obs = Observer(either)
    old = obs.snapshot()
    for k in range(300):
        obs.step(*sim.accel[k], sim.duty_cycle[k])
    again = obs.snapshot(into=old)
    assert again is old and np.array_equal(again.buffer, obs.snapshot().buffer)
    after = [obs.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(300, 400)]
    obs.restore(again)
    assert [obs.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(300, 400)] == after


@pytest.mark.parametrize("path", ["numba", "reference"])
def test_the_kept_prediction_is_the_one_the_next_step_takes(either, path):
    """ŷ = C x̂⁻ and the bound are kept by every call that moves x̂⁻: innovation_for is the
    innovation the step then takes, after skips, a restore and a reset too."""
    sim = short_run("iso", 3.0)
    obs = Observer(either, kernel=path)
    state = obs.snapshot()
    for k in range(400):
        a, b, u = float(sim.accel[k, 0]), float(sim.accel[k, 1]), float(sim.duty_cycle[k])
        if k == 150:
            obs.restore(state)
        if k == 300:
            obs.reset()
        if k % 7 == 0:
            obs.skip(u)
            continue
        nu = obs.innovation_for(a, b)
        obs.step(a, b, u)
        assert nu == tuple(obs.innovation.tolist())
        if k == 100:
            state = obs.snapshot()
    assert obs.bounded(1e4) and not obs.bounded(1e-9)


# -- the packed (sparse) path against the dense loops, bit for bit ------------------------


def _bits(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.uint64)


def _random_bank(rng: np.random.Generator, K: int, n: int) -> layout.Stacked:
    """K members of n states, each with its own pattern of zeros (−0.0 among them), G ≠ 0
    in some rows (one of its two columns only, in some), F stable; some members padded, as
    a bank pads its members to one state vector (states nothing drives or reads)."""

    def sparse(shape, density):
        a = rng.normal(size=shape) * (rng.random(shape) < density)
        a[rng.random(shape) < 0.1] = -0.0
        return a

    F = sparse((K, n, n), rng.uniform(0.1, 0.6))
    for k in range(K):  # a contraction (a nilpotent F scaled by its radius would not be)
        F[k] *= 0.9 / max(np.linalg.norm(F[k], 2), 1e-300)
    G = sparse((K, n, 2), 0.3)
    M = sparse((K, n, 2), 0.5)
    C = sparse((K, 2, n), 0.5)
    for k in range(K):  # a stable error dynamics F (I − s M C) for s in [0.5, 1.5]
        while (
            max(
                abs(np.linalg.eigvals(F[k] @ (np.eye(n) - s * M[k] @ C[k]))).max()
                for s in (0.5, 0.75, 1.0, 1.25, 1.5)
            )
            > 0.95
        ):
            M[k] *= 0.5
    B, Gam, H = sparse((K, n), 0.4), sparse((K, n), 0.4), sparse((K, n), 0.5)
    for k in range(K):
        pad = rng.random(n) < rng.uniform(0.0, 0.6)
        F[k][pad, :] = F[k][:, pad] = 0.0
        G[k][pad], M[k][pad], B[k][pad], Gam[k][pad], H[k][pad] = 0.0, 0.0, 0.0, 0.0, 0.0
        C[k][:, pad] = 0.0
    w = np.abs(rng.normal(size=(K, 3)))
    return layout.Stacked(F, G, M, C, B, Gam, H, w, 0.01, 0.02)


def _drive_kernels(P: layout.Stacked, steps: int, seed: int):
    """The same calls on the packed, the dense compiled and the reference path: steps,
    skips, a switched gain ((K, n, 2) and (1, n, 2)), a refresh after a restore; yields
    the three state arrays and outputs after each call."""
    rng = np.random.default_rng(seed)
    K, n = P.F.shape[:2]
    paths = [kernel.compiled(), kernel.compiled_dense(), kernel.REFERENCE]
    packs = [k.pack(P) for k in paths]
    x0 = np.asarray(rng.normal(size=n))
    states = [layout.new_state(K, x0) for _ in paths]
    for k, p, S in zip(paths, packs, states, strict=True):
        k.refresh(p, S)
    gains = P.M * rng.uniform(0.5, 1.5, (K, 1, 1))  # each member's M scaled: still stable
    nogain = np.zeros((0, n, 2))
    for t in range(steps):
        a, b, u = rng.normal(), rng.normal(), rng.uniform()
        sel = int(rng.integers(K))
        out = []
        for k, p, S in zip(paths, packs, states, strict=True):
            if t % 7 == 3:
                k.skip(p, S, u)
                out.append(k.output(p, S, sel))
            elif t % 11 == 5:
                S[:, :n] = x0  # as a restore: ŷ and the bound refreshed
                k.refresh(p, S)
                out.append(k.output(p, S, sel))
            else:
                g = gains if t % 5 == 1 else (gains[:1] if t % 5 == 2 else nogain)
                out.append(k.step(p, S, g, a, b, u, sel))
        yield states, out


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(K=st.integers(1, 5), n=st.integers(1, 26), seed=st.integers(0, 2**32 - 1))
def test_the_packed_path_is_the_dense_loops_bit_for_bit(K, n, seed):
    """Members with different patterns of zeros: the packed path gives the dense loops'
    bits (every column of S, the output), and agrees with the reference."""
    P = _random_bank(np.random.default_rng(seed), K, n)
    for (Sp, Sd, Sr), (fp, fd, fr) in _drive_kernels(P, 60, seed):
        np.testing.assert_array_equal(_bits(Sp), _bits(Sd))
        assert _bits(fp) == _bits(fd)
        np.testing.assert_allclose(Sp, Sr, rtol=1e-9, atol=1e-9)
        assert fp == pytest.approx(fr, rel=1e-9, abs=1e-9)
    assert np.all(np.isfinite(Sp))  # the claim is for finite values: the run stayed so


@pytest.mark.parametrize("name", ["bank", "single", "published", "designed"])
def test_every_observer_packs_to_the_dense_loops_bits(name, default_observer, published_observer):
    """The shipped bank, a single gain, the paper's observer (G ≠ 0), a gain from design:
    the same bits as the dense loops over a run with skips and switched gains."""
    f = {
        "bank": default_observer,
        "single": _single_gain(default_observer),
        "published": published_observer,
        "designed": designed(),
    }[name]
    sim = iso_d(5.0)
    packed, dense = Observer(f, kernel="numba"), Observer(f, kernel=kernel.DENSE)
    assert dense.kernel == kernel.DENSE
    np.testing.assert_array_equal(_bits(_drive(packed, sim)), _bits(_drive(dense, sim)))
    np.testing.assert_array_equal(_bits(packed.snapshot().buffer), _bits(dense.snapshot().buffer))
    r_p, s_p = packed.run(sim.accel, sim.duty_cycle)
    r_d, s_d = dense.run(sim.accel, sim.duty_cycle)
    np.testing.assert_array_equal(_bits(r_p), _bits(r_d))
    np.testing.assert_array_equal(_bits(s_p), _bits(s_d))


def test_the_pack_keeps_the_nonzeros_of_every_matrix(default_observer):
    obs = Observer(default_observer, kernel="numba")
    st_ = obs._stacked
    n = default_observer.nstates
    kept = layout.nonzeros(obs._P, len(obs.members), n)
    assert {name: nz for name, (nz, _) in kept.items()} == {
        "F": np.count_nonzero(st_.F),
        "G": np.count_nonzero(st_.G),
        "B_phi": np.count_nonzero(st_.B),
        "Gamma": np.count_nonzero(st_.Gam),
        "C": np.count_nonzero(st_.C),
        "H": np.count_nonzero(st_.H),
        "M": np.count_nonzero(st_.M),
    }
    # the bank pads its members: F's columns that are not zero, in blocks of eight rows
    assert kept["F"][1] < st_.F.size / 2 and kept["G"][1] == 0
    assert len(obs._P) < 0.6 * len(layout.flatten(st_))


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
@pytest.mark.parametrize("path", ["numba", kernel.DENSE, "reference"])
def test_a_non_finite_state_anywhere_shows_in_the_bound(default_observer, path):
    """max |x̂⁻| over every state of every member, padded ones too: ∞ when one is not
    finite, after a restore (a refresh) and after a step on a NaN measurement."""
    obs = Observer(default_observer, kernel=path)
    n = default_observer.nstates
    padded = int(np.flatnonzero(~np.any(obs._stacked.F[0] != 0, axis=0))[0])
    state = obs.snapshot()
    state.buffer[0, padded] = math.inf
    obs.restore(state)
    assert not obs.bounded(1e300)
    obs.reset()
    assert obs.bounded(1.0)
    obs.step(math.nan, 0.0, 0.5)
    assert not obs.bounded(1e300)
    assert obs.snapshot().buffer[0, layout.bound_column(n)] == math.inf


@settings(max_examples=2000, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True))
def test_the_compiled_tanh_is_tanh_to_the_last_digits(z):
    loops.compiled()
    t, ref = loops._TANH(z), float(np.tanh(z))
    if math.isnan(ref):
        assert math.isnan(t)
        return
    assert math.copysign(1.0, t) == math.copysign(1.0, ref)
    assert abs(t - ref) <= 1e-15 * abs(ref)


def test_the_compiled_tanh_on_a_grid_across_its_branches():
    """Both sides of |z| = 0.5 and 20 (where the form changes), tiny and huge |z|."""
    loops.compiled()
    z = np.concatenate(
        [np.geomspace(1e-310, 60.0, 20000), np.nextafter(0.5, [0.0, 1.0]), [20.0, 19.99, 0.5]]
    )
    z = np.concatenate([z, -z])
    t = np.array([loops._TANH(float(v)) for v in z])
    ref = np.tanh(z)
    assert np.all(np.abs(t - ref) <= 1e-15 * np.abs(ref))
    assert np.all(np.signbit(t) == np.signbit(z))
