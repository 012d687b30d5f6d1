"""The ahead-of-time build of the compiled kernel, the loop's compiled path and the bank's
decision (``damper-gateway compile --aot``): numba's ``numba.pycc`` in a child process,
the module named by :func:`gateway.observer.aot.source_key` (how it is found and loaded:
:mod:`gateway.observer.aot`)."""

from __future__ import annotations

import importlib.machinery
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gateway.observer.aot import (
    PREFIX,
    AotBuildError,
    AotUnavailableError,
    _directory,
    module_name,
    module_path,
    source_key,
)


@dataclass(frozen=True)
class Built:
    """What :func:`build` made."""

    path: Path
    seconds: float
    notes: tuple[str, ...]  #: the warnings numba gave while building (pycc's deprecation)
    removed: tuple[str, ...]  #: modules of other sources removed from the directory

    def summary(self) -> str:
        s = f"built the ahead-of-time compiled kernel {self.path} in {self.seconds:.1f} s"
        if self.removed:
            s += f" (removed {len(self.removed)} of other sources)"
        return s


def build(out: Path | str | None = None) -> Built:
    """Build the module into ``out`` (default :func:`aot_dir`; an error where that is
    None), in a child process that imports this package from where this process did,
    with an empty numba cache of its own (every function compiled from its source, as
    the module needs their code, not a cached object); nothing half-written: the module
    appears whole under its name, or not at all. Modules of other sources in ``out`` are
    removed after."""
    try:
        d = _directory(out, "to build (--out DIR)")
    except AotUnavailableError as err:
        raise AotBuildError(str(err)) from None
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise AotBuildError(f"{d}: cannot create the directory: {err.strerror}") from None
    key = source_key()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=".build-", dir=d) as tmp:
        root = str(Path(__file__).resolve().parents[2])
        path = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
        env = {**os.environ, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba"), "PYTHONPATH": path}
        code = f"from gateway.runtime.aot_build import _build_here; _build_here({tmp!r}, {key!r})"
        done = subprocess.run(
            [sys.executable, "-c", code],
            env=env,
            cwd=tmp,
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode != 0:
            said = [ln[8:] for ln in done.stderr.splitlines() if ln.startswith("failed: ")]
            why = said[-1] if said else "\n".join(done.stderr.strip().splitlines()[-12:])
            raise AotBuildError(f"building the ahead-of-time module failed: {why}")
        built = module_path(tmp, key)
        if not built.is_file():
            raise AotBuildError(f"building the ahead-of-time module made no {built.name}")
        final = module_path(d, key)
        os.replace(built, final)
    notes = tuple(
        line.split(": ", 1)[1]
        for line in done.stderr.splitlines()
        if line.startswith("warning: ") and ": " in line
    )
    removed = []  # this interpreter's modules of other sources (another's are left)
    for p in d.glob(PREFIX + "*" + importlib.machinery.EXTENSION_SUFFIXES[0]):
        if p != final and p.is_file():
            p.unlink()
            removed.append(p.name)
    return Built(final, time.perf_counter() - t0, notes, tuple(removed))


def _build_here(out: str, key: str) -> None:
    """The child's part of :func:`build`: export the compiled functions with pycc (a
    failure as one line, ``failed: …``, on standard error after its traceback)."""
    try:
        _export(out, key)
    except Exception as err:
        import traceback

        traceback.print_exc()
        first = (str(err).strip().splitlines() or [""])[0].split(". ")[0]
        hint = " (a C compiler: gcc, or $CC)" if "compiler" in first else ""
        print(f"failed: {type(err).__name__}: {first}{hint}", file=sys.stderr)
        raise SystemExit(1) from None


def _export(out: str, key: str) -> None:
    import warnings

    if source_key() != key:  # another tree's sources: never under this one's name
        raise RuntimeError(
            f"the sources imported here ({Path(__file__).parent}) are not the parent's"
        )

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        from numba.pycc import CC
    for w in caught:
        print(f"warning: {w.category.__name__}: {str(w.message).splitlines()[0]}", file=sys.stderr)
    import numba
    from numba.core import config
    from numba.pycc import compiler

    class Flags(compiler.Flags):
        """pycc's flags for the exported functions, as ``jit.jit``'s: the interpreter's
        lock released during a call (``nogil=True``) and numpy's error model."""

        def __init__(self, *args: object, **kwargs: object) -> None:
            # numba's TargetConfig.__init__ is unannotated
            super().__init__(*args, **kwargs)  # type: ignore[no-untyped-call]
            # numba's options are descriptors: an instance takes plain values
            self.release_gil = True  # type: ignore[assignment]
            self.error_model = "numpy"  # type: ignore[assignment]

    # pycc makes its flags for each export from this name (numba.pycc.compiler)
    compiler.Flags = Flags  # type: ignore[misc]

    cc = CC(module_name(key))
    cc.output_dir = out
    cc.target_cpu = "host"  # for this machine, as numba's JIT compiles (the key says which)
    _add_exports(cc, numba)

    # as jit.jit(slp=True), for the module's own optimisation passes (numba sets its
    # config attributes at import: mypy cannot see them)
    config.SLP_VECTORIZE = 1  # type: ignore[attr-defined]
    cc.compile()


def _add_exports(cc: Any, numba: Any) -> None:
    """The module's functions: the compiled kernel's, the fast path's and the bank's
    decision, each called from a pycc export of its signature (numba compiles the exports
    for these signatures: their argument types are there, not in annotations)."""
    from gateway.observer import bank, loops
    from gateway.runtime import fastpath

    kern = loops.compiled()
    fast = fastpath.compiled()
    sig = loops.signatures(numba)
    STEP, SKIP, OUTPUT, REFRESH, RUN = kern.step, kern.skip, kern.output, kern.refresh, kern.run
    CHECK_STEP, FINISH = fast.check_step, fast.finish
    DECIDE = bank.compiled_decision()

    @cc.export("step", sig["step"])
    def step(P, S, gain, a, b, u, sel):  # type: ignore[no-untyped-def]
        return STEP(P, S, gain, a, b, u, sel)

    @cc.export("skip", sig["skip"])
    def skip(P, S, u):  # type: ignore[no-untyped-def]
        SKIP(P, S, u)

    @cc.export("output", sig["output"])
    def output(P, S, sel):  # type: ignore[no-untyped-def]
        return OUTPUT(P, S, sel)

    @cc.export("refresh", sig["refresh"])
    def refresh(P, S):  # type: ignore[no-untyped-def]
        REFRESH(P, S)

    @cc.export("run", sig["run"])
    def run(P, S, gain, accel, duty, sel, force, states):  # type: ignore[no-untyped-def]
        RUN(P, S, gain, accel, duty, sel, force, states)

    fsig = fastpath.signatures(numba)

    @cc.export("check_step", fsig["check_step"])
    def check_step(P, S, C, payload, t, u, sel, now):  # type: ignore[no-untyped-def]
        return CHECK_STEP(P, S, C, payload, t, u, sel, now)

    @cc.export("finish", fsig["finish"])
    def finish(S, C, force, sel):  # type: ignore[no-untyped-def]
        return FINISH(S, C, force, sel)

    @cc.export("decide", bank.decision_signature(numba))
    def decide(S, C, L, samples, probe_start, sel, excited, last_switch, restarted, keep):  # type: ignore[no-untyped-def]
        return DECIDE(S, C, L, samples, probe_start, sel, excited, last_switch, restarted, keep)
