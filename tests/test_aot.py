"""The kernel and the loop's compiled path compiled ahead of time (``compile --aot``): the
JIT's bits, loaded without numba, refused when built from other sources, never a crash."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for
from test_fastpath import same_on_random_frames
from test_kernel import _bits, _child, _random_bank, iso_d

from gateway.config import Config
from gateway.observer import KernelUnavailableError, Observer, ObserverFile, aot, kernel, layout
from gateway.runtime import Gateway, fastpath
from gateway.sim import load_scenario
from gateway.sim.faults import Fault, FaultInjector, FaultPlan, frame_stream
from gateway.sim.plant import simulate
from gateway.util.deps import install_hint

pytest.importorskip("numba", reason="building the module needs numba (extra 'fast')")
if shutil.which(os.environ.get("CC", "gcc")) is None and shutil.which("cc") is None:
    pytest.skip("building the module needs a C compiler", allow_module_level=True)

# the module's build (the `built` fixture, a minute or more of numba's pycc) may take 600 s;
# the module is not what the edit loop builds
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def _cli(*args: str, **env: str) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if not k.startswith("DAMPER_")}
    full.pop("CACHE_DIRECTORY", None)
    return subprocess.run(
        [sys.executable, "-m", "gateway", *args],
        env={**full, **env},
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """The module built by the command, in a directory of its own."""
    out = tmp_path_factory.mktemp("aot")
    aot.module_path(out, "0" * 24).write_bytes(b"an old build")  # removed by it
    other = out / (aot.PREFIX + "0" * 24 + ".cpython-399-other.so")  # another Python's: kept
    other.write_bytes(b"another interpreter's build")
    r = _cli("compile", "--aot", "--out", str(out))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith(f"built the ahead-of-time compiled kernel {out}/")
    assert "(removed 1 of other sources)" in lines[0]
    assert any("pycc" in line and "deprecation" in line for line in lines[1:]), r.stdout
    assert sorted(p.name for p in out.iterdir()) == sorted([aot.module_path(out).name, other.name])
    other.unlink()
    return out


@pytest.fixture
def loaded(built, monkeypatch) -> Path:
    """The module where ``kernel.select`` looks (``DAMPER_GATEWAY_AOT_DIR``), none loaded yet."""
    monkeypatch.setenv(aot.AOT_DIR_ENV, str(built))
    monkeypatch.setattr(kernel, "_aot", None)
    return built


def test_the_ahead_of_time_kernel_is_the_jits_bit_for_bit_on_random_banks(loaded):
    """Steps (the designed gain, a switched one of every member or one for all), skips,
    refreshes after a restore, outputs: every column of S and every F̂ the JIT's bits."""
    A, J = kernel.aot(), kernel.compiled()
    for seed in range(120):
        rng = np.random.default_rng(seed)
        K, n = int(rng.integers(1, 6)), int(rng.integers(1, 27))
        P = _random_bank(rng, K, n)
        p = layout.pack(P)
        x0 = rng.normal(size=n)
        SA, SJ = layout.new_state(K, x0), layout.new_state(K, x0)
        A.refresh(p, SA)
        J.refresh(p, SJ)
        gains = P.M * rng.uniform(0.5, 1.5, (K, 1, 1))
        nogain = np.zeros((0, n, 2))
        for t in range(60):
            a, b, u = rng.normal(), rng.normal(), rng.uniform()
            sel = int(rng.integers(K))
            if t % 7 == 3:
                A.skip(p, SA, u)
                J.skip(p, SJ, u)
                fa, fj = A.output(p, SA, sel), J.output(p, SJ, sel)
            elif t % 11 == 5:
                SA[:, :n] = SJ[:, :n] = x0
                A.refresh(p, SA)
                J.refresh(p, SJ)
                fa, fj = A.output(p, SA, sel), J.output(p, SJ, sel)
            else:
                g = gains if t % 5 == 1 else (gains[:1] if t % 5 == 2 else nogain)
                fa, fj = A.step(p, SA, g, a, b, u, sel), J.step(p, SJ, g, a, b, u, sel)
            np.testing.assert_array_equal(_bits(SA), _bits(SJ))
            assert _bits(fa) == _bits(fj), (seed, t)
        assert np.all(np.isfinite(SA))


@pytest.mark.parametrize("name", ["bank", "single", "published"])
def test_observers_on_it_are_the_jits_over_a_long_run(name, loaded, published_observer):
    """The shipped bank, its nominal gain alone, the paper's observer (dense F, G ≠ 0):
    20 s of ISO D by steps and by the array API, the JIT's bits."""
    f = ObserverFile.load()
    files = {
        "bank": f,
        "single": dataclasses.replace(f, members=[], adaptation={"mode": "off"}),
        "published": published_observer,
    }
    sim = iso_d()
    a, j = Observer(files[name], kernel="aot"), Observer(files[name], kernel="numba")
    assert (a.kernel, j.kernel) == ("aot", "numba")
    fa = [a.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(len(sim.duty_cycle))]
    fj = [j.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(len(sim.duty_cycle))]
    assert _bits(fa).tobytes() == _bits(fj).tobytes() and np.ptp(fa) > 1.0
    assert a._S.tobytes() == j._S.tobytes()
    ra, sa = Observer(files[name], kernel="aot").run(sim.accel, sim.duty_cycle)
    rj, sj = Observer(files[name], kernel="numba").run(sim.accel, sim.duty_cycle)
    assert ra.tobytes() == rj.tobytes() and sa.tobytes() == sj.tobytes()
    np.testing.assert_array_equal(ra, fa)  # the array API is the steps, here too


@pytest.mark.parametrize(
    "faults",
    [(), (Fault("drop", rate=0.03), Fault("corrupt_crc", rate=0.02), Fault("reorder", rate=0.01))],
    ids=["plain", "faulted"],
)
def test_the_gateway_on_it_sends_the_jits_frames(faults, loaded, monkeypatch):
    """Two gateways, one on each compiled path, on the same frames: every frame out and
    every state after it the same; plain frames through the compiled path."""
    gws = {}
    for name in ("aot", "numba"):
        monkeypatch.setenv(kernel.KERNEL_ENV, name)
        gws[name] = Gateway(Config())
        assert gws[name].corners["RL"].observer.kernel == name
        assert gws[name].corners["RL"].fast_active
    loop = gws["aot"].corners["RL"]
    calls = {"python": 0}
    python = loop._on_accel

    def counted(*a):
        calls["python"] += 1
        return python(*a)

    loop._on_accel = counted
    inj = FaultInjector(FaultPlan(faults, 4), "RL")
    sim = simulate(dataclasses.replace(load_scenario("iso-c"), duration_s=1.5))
    scratch = [fastpath.WHY, fastpath.KERNEL_F]
    for t, msg, _ in frame_stream(sim, loop.accel, loop.duty, None, inj):
        a, j = gws["aot"].handle(msg, t), gws["numba"].handle(msg, t)
        assert (a is None) == (j is None), t
        if a is not None:
            assert a.data == j.data, t
        ca, cj = gws["aot"].corners["RL"], gws["numba"].corners["RL"]
        assert ca.observer._S.tobytes() == cj.observer._S.tobytes(), t
        assert np.delete(ca._C, scratch).tobytes() == np.delete(cj._C, scratch).tobytes(), t
    assert gws["aot"].counters() == gws["numba"].counters()
    compiled = loop.counters.accel + loop.counters.rejected - calls["python"]
    assert loop.counters.accel > 1000
    assert compiled > (0.9 * loop.counters.accel if not faults else 0)


def test_its_check_step_and_finish_are_the_jits_on_random_frames(loaded):
    paths = (fastpath.ahead_of_time(), fastpath.compiled())
    stepped = same_on_random_frames(paths, 3000, seed=11)
    assert stepped > 100  # frames that were stepped, not only handed back


#: systemd's MemoryDenyWriteExecute=yes as it installs it where the kernel has no
#: PR_SET_MDWE: a seccomp filter refusing mmap(PROT_WRITE | PROT_EXEC) and
#: mprotect/pkey_mprotect(PROT_EXEC) with EPERM (libseccomp, through ctypes)
_SECCOMP_MDWE = """
    import ctypes, ctypes.util
    name = ctypes.util.find_library("seccomp")
    if name is None:
        raise SystemExit(77)
    lib = ctypes.CDLL(name, use_errno=True)
    class Cmp(ctypes.Structure):
        _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int),
                    ("a", ctypes.c_uint64), ("b", ctypes.c_uint64)]
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = [ctypes.c_uint32]
    lib.seccomp_rule_add_array.argtypes = [
        ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.c_uint, ctypes.POINTER(Cmp)]
    lib.seccomp_load.argtypes = [ctypes.c_void_p]
    lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
    ALLOW, EPERM, MASKED_EQ, W, X = 0x7FFF0000, 0x00050001, 7, 0x2, 0x4
    ctx = lib.seccomp_init(ALLOW)
    for call, mask in ((b"mmap", W | X), (b"mprotect", X), (b"pkey_mprotect", X)):
        rule = (Cmp * 1)(Cmp(2, MASKED_EQ, mask, mask))
        nr = lib.seccomp_syscall_resolve_name(call)
        assert lib.seccomp_rule_add_array(ctx, EPERM, nr, 1, rule) == 0, call
    assert lib.seccomp_load(ctx) == 0
    import mmap
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        raise SystemExit("the filter let a writable-executable mapping through")
    except OSError:
        pass
"""
_PRCTL_MDWE = """
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
        raise SystemExit(77)
"""


@pytest.mark.parametrize("deny", [_PRCTL_MDWE, _SECCOMP_MDWE], ids=["prctl", "seccomp"])
def test_it_runs_where_no_memory_may_be_writable_and_executable(deny, built):
    """As systemd's MemoryDenyWriteExecute=yes (the kernel's prctl, or systemd's seccomp
    filter): ``auto`` takes the module, the corner its compiled path; numba cannot run."""
    r = _child(
        textwrap.dedent(deny)
        + textwrap.dedent(
            """
            import sys
            from gateway.config import Config
            from gateway.runtime import Gateway
            loop = Gateway(Config()).corners["RL"]
            print(loop.observer.kernel, loop.fast_active, loop.observer.step(0.1, 0.2, 0.3))
            print(sorted(m for m in sys.modules if m.startswith(("numba", "llvmlite"))))
            try:
                import numba
            except OSError:
                print("numba cannot run")
            """
        ),
        {aot.AOT_DIR_ENV: str(built)},
    )
    if r.returncode == 77:
        pytest.skip("this machine cannot deny writable-executable memory this way")
    assert r.returncode == 0, r.stderr
    first, imported, numba_said = r.stdout.splitlines()
    name, fast, force = first.split()
    assert (name, fast) == ("aot", "True") and np.isfinite(float(force))
    assert imported == "[]" and numba_said == "numba cannot run"


def test_a_module_of_other_sources_is_refused_and_the_reference_runs(built, tmp_path):
    stale = tmp_path / "stale"
    stale.mkdir()
    shutil.copy(aot.module_path(built), aot.module_path(stale, "f" * 24))
    r = _child(
        """
        import sys
        sys.modules["numba"] = None  # where numba is not installed, or cannot run
        from gateway.observer import kernel
        from gateway.observer import Observer, ObserverFile
        obs = Observer(ObserverFile.load())
        print(obs.kernel, obs.step(0.1, 0.2, 0.3))
        try:
            kernel.select("aot")
        except kernel.KernelUnavailableError as err:
            print("refused:", err)
        """,
        {aot.AOT_DIR_ENV: str(stale)},
    )
    assert r.returncode == 0, r.stderr
    first, refused = r.stdout.splitlines()
    assert first.startswith("reference ")
    assert "built from other sources or on another machine" in refused
    assert "compile --aot" in refused


def test_no_module_falls_back_and_asking_for_it_says_where_it_looked(tmp_path, monkeypatch):
    monkeypatch.setenv(aot.AOT_DIR_ENV, str(tmp_path))
    monkeypatch.setattr(kernel, "_aot", None)
    with pytest.raises(
        KernelUnavailableError, match=f"no ahead-of-time compiled module in {tmp_path}"
    ):
        kernel.select("aot")
    assert kernel.select("auto").kernel.name in ("numba", "reference")
    assert fastpath.select("aot") is None  # the loop's Python path, never an error
    monkeypatch.delenv(aot.AOT_DIR_ENV)
    monkeypatch.delenv("CACHE_DIRECTORY", raising=False)
    with pytest.raises(KernelUnavailableError, match="DAMPER_GATEWAY_AOT_DIR"):
        kernel.select("aot")


def test_a_module_that_does_not_load_is_refused(tmp_path, monkeypatch):
    aot.module_path(tmp_path).write_bytes(b"\x7fELF not a library")
    monkeypatch.setenv(aot.AOT_DIR_ENV, str(tmp_path))
    monkeypatch.setattr(kernel, "_aot", None)
    with pytest.raises(KernelUnavailableError, match="does not load"):
        kernel.select("aot")


def _keys(tree: Path) -> tuple[str, str]:
    """The module's key and the JIT fast path's cache stamp of a copy of the package."""
    code = (
        "from gateway.observer import aot; from gateway.runtime import fastpath; "
        "print(aot.source_key(), *fastpath._kernel_digest())"
    )
    r = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "PYTHONPATH": str(tree)},
        cwd=tree,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    key, *digest = r.stdout.split()
    return key, " ".join(digest)


@pytest.mark.parametrize(
    "changed",
    [
        "observer/loops.py",
        "observer/layout.py",
        "observer/jit.py",
        "observer/bank.py",
        "runtime/plausibility.py",
        "bus/codec.py",
        "observer/aot.py",
        "runtime/aot_build.py",
        "runtime/corner.py",
    ],
)
def test_the_key_follows_the_sources_compiled_into_it(changed, tmp_path):
    """A change of a source whose code or constants are compiled in gives another module
    name (the old module is not loaded) and another JIT cache stamp; of any other, not."""
    package = Path(aot.__file__).resolve().parent.parent  # the gateway package
    trees = []
    for name in ("before", "after"):
        shutil.copytree(
            package, tmp_path / name / "gateway", ignore=shutil.ignore_patterns("__pycache__")
        )
        trees.append(tmp_path / name)
    with open(trees[1] / "gateway" / changed, "a") as f:
        f.write("\n# changed\n")
    (k0, d0), (k1, d1) = _keys(trees[0]), _keys(trees[1])
    assert k0 == aot.source_key() and len(k0) == 24
    compiled_in = changed in aot.SOURCES
    assert (k0 != k1) == compiled_in
    stamped = (
        "observer/loops.py",
        "observer/layout.py",
        "observer/jit.py",
        "runtime/plausibility.py",
        "bus/sequence.py",
        "bus/codec.py",
    )
    assert (d0 != d1) == (changed in stamped)


def test_compile_out_without_aot_and_aot_without_a_directory_are_one_error_line(tmp_path):
    r = _cli("compile", "--out", str(tmp_path))
    assert (r.returncode, r.stdout) == (2, "")
    assert r.stderr.strip().splitlines() == [
        "error: --out goes with --aot (the JIT's cache: --cache-dir)"
    ]
    r = _cli("compile", "--aot")
    assert r.returncode == 2 and r.stderr.startswith("error: no directory for the ahead-of-time")
    assert not list(tmp_path.iterdir())


def test_the_daemon_starts_on_it_and_says_so(built, tmp_path):
    from test_startup import _start

    _, said, log = _start(
        tmp_path, "aot", DAMPER_GATEWAY_KERNEL="auto", DAMPER_GATEWAY_AOT_DIR=str(built)
    )
    assert said[-1].startswith("READY=1")
    assert not any("STATUS=loading" in s for s in said)  # nothing to load or compile
    assert (
        f"DEBUG gateway.kernel: observer kernel: compiled ahead of time, {aot.module_path(built)}"
        in log
    )
    assert ", kernel compiled ahead of time)" in log, log


def test_its_calls_release_the_interpreters_lock_as_the_jits_do(loaded):
    """A long ``run`` on the module lets another thread run meanwhile (``nogil=True``)."""
    A = kernel.aot()
    obs = Observer(ObserverFile.load(), kernel="aot")
    n = obs.file.nstates
    m = 100_000
    accel = np.random.default_rng(1).normal(size=(m, 2))
    force, states = np.empty(m), np.empty((m, n))
    seen, stop = [], threading.Event()

    def spin():
        while not stop.is_set():
            seen.append(time.perf_counter())

    other = threading.Thread(target=spin)
    other.start()
    wait_for(lambda: seen, "the other thread runs")
    t0 = time.perf_counter()
    A.run(obs._P, obs._S, obs._nogain, accel, np.full(m, 0.3), 0, force, states)
    t1 = time.perf_counter()
    stop.set()
    other.join()
    assert np.all(np.isfinite(force))
    assert sum(t0 < t < t1 for t in seen) > 0, f"no other thread ran in {t1 - t0:.2f} s"


def test_compile_aot_without_numba_is_one_error_line(tmp_path):
    absent = "import sys; sys.modules['numba'] = None"  # what an install without it imports
    args = ["compile", "--aot", "--out", str(tmp_path)]
    run = f"{absent}; from gateway.cli import main; sys.exit(main({args!r}))"
    r = _child(run)
    assert (r.returncode, r.stdout) == (2, ""), r.stderr
    assert r.stderr.strip().splitlines() == [
        f"error: numba is not installed ({install_hint('fast')})"
    ]
    assert not list(tmp_path.iterdir())


def test_compile_aot_without_a_c_compiler_is_one_error_line(tmp_path):
    r = _cli("compile", "--aot", "--out", str(tmp_path / "aot"), CC="/nonexistent/cc")
    assert (r.returncode, r.stdout) == (2, ""), r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("error: building the ahead-of-time module failed: RuntimeError: ")
    assert line.endswith("(a C compiler: gcc, or $CC)")
    assert list((tmp_path / "aot").iterdir()) == []  # nothing half-written


def test_the_banks_decision_on_it_is_the_jits(loaded, default_observer):
    """The bank on the module decides through the module's compiled rule: 8 s off nominal
    with the duty cycle switching, the same choices, forces and state bits as on the JIT."""
    sim = simulate(load_scenario("iso-c-off-nominal").with_overrides(duration_s=8.0))
    on = {name: Observer(default_observer, kernel=name) for name in ("aot", "numba")}
    assert on["aot"]._bank._rule is kernel.aot().module.decide
    forces = {
        name: [obs.step(*sim.accel[k], sim.duty_cycle[k]) for k in range(len(sim.duty_cycle))]
        for name, obs in on.items()
    }
    assert _bits(np.asarray(forces["aot"])).tolist() == _bits(np.asarray(forces["numba"])).tolist()
    np.testing.assert_array_equal(_bits(on["aot"]._S), _bits(on["numba"]._S))
    assert on["aot"]._bank.sel == on["numba"]._bank.sel != on["aot"]._bank.start
