"""The compiled kernel, the loop's compiled path and the bank's decision, compiled ahead of
time: a plain extension module, loaded without numba or LLVM.

numba's JIT needs memory it may write and execute (systemd's ``MemoryDenyWriteExecute=yes``
forbids it) and brings LLVM's library into the daemon (about 105 MB resident). Built ahead
of time (``damper-gateway compile --aot``, numba's ``numba.pycc``, a C compiler), the same
functions — the kernel's ``step``, ``skip``, ``output``, ``refresh``, ``run`` and the fast
path's ``check_step``, ``finish`` (the kernel's step compiled into it), the adaptation
bank's ``decide`` (``gateway.observer.compiled_decision``) — are one shared library,
mapped read-only and executable as any other; importing it imports numpy only.

Each exported function calls the one numba compiles for the JIT (``gateway.kernel.jit``:
the same signature, ``error_model="numpy"``, LLVM's SLP vectorizer), so its code is that
function's, bits and all (``tests/test_aot.py`` holds them to each other); it releases the
interpreter's lock while it runs, as the JIT's (``nogil=True``).

The module's name carries :func:`source_key`: the content of the sources whose code and
constants are compiled into it (``kernel.py``, ``fastpath.py``, the modules whose
constants ``fastpath`` takes: ``plausibility.py``, ``sequence.py``, ``codec.py``, the
decision's ``observer.py``, and this one, which says how the functions are exported), numpy's
version (its C API, which the module was built against), the interpreter's ABI and the
processor's features (the code is built for the machine it is built on). A module built
from other sources, or on another machine, is never loaded: :func:`load` says why, and the
caller runs another kernel.

Where: ``$DAMPER_GATEWAY_AOT_DIR``, else ``aot/`` in the unit's ``CacheDirectory=``
(``$CACHE_DIRECTORY``: ``/var/cache/damper-gateway/aot``); elsewhere no module is looked
for (a process started by hand names its directory).
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from gateway.errors import DamperGatewayError

#: The environment variable naming the directory of the compiled module.
AOT_DIR_ENV = "DAMPER_GATEWAY_AOT_DIR"
#: The module's name before its key (``damper_gateway_aot_<key>``).
PREFIX = "damper_gateway_aot_"
#: The functions the module exports: the kernel's, the fast path's, the bank's decision.
KERNEL_FUNCTIONS = ("step", "skip", "output", "refresh", "run")
FASTPATH_FUNCTIONS = ("check_step", "finish")
DECISION_FUNCTIONS = ("decide",)
#: The sources compiled into the module (their code, constants the compiled code holds, the
#: way it is exported).
SOURCES = (
    "kernel.py",
    "fastpath.py",
    "plausibility.py",
    "sequence.py",
    "codec.py",
    "observer.py",
    "aot.py",
)
_KEY_CHARS = 24


class AotUnavailableError(DamperGatewayError, RuntimeError):
    """No ahead-of-time compiled module for these sources on this machine (or it would not
    load)."""


class AotBuildError(DamperGatewayError, RuntimeError):
    """``compile --aot`` could not build the module (numba, a C compiler)."""


#: Of x86's ``/proc/cpuinfo`` flags, those naming instructions the compiler may use (the
#: rest, such as ``md_clear`` or ``hypervisor``, change with a kernel, a microcode or a
#: host, not with what the code may run); aarch64's ``Features`` are all instruction sets.
_X86_ISA = re.compile(
    r"(sse|ssse3|avx|fma|f16c|bmi|popcnt|abm|lzcnt|movbe|aes|vaes|pclmul|vpclmul|sha|adx"
    r"|gfni|amx|cx16|cx8|cmov|xsave|mmx|fxsr|rdrand|rdseed|clflushopt|clwb|prefetchw)"
)


def _cpu_features() -> str:
    """The processor's architecture and its instruction-set features (``/proc/cpuinfo``:
    the flags the compiled code may depend on, :data:`_X86_ISA`), else the architecture."""
    machine = platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                flags = line.split(":", 1)[1].split()
                if line.startswith("flags"):
                    flags = [f for f in flags if _X86_ISA.match(f)]
                return " ".join([machine, *sorted(set(flags))])
    except OSError:
        pass
    return machine


def source_key() -> str:
    """The hex digest the module's name carries (module docstring): sources, numpy's
    version, the interpreter's ABI, the processor's features."""
    import numpy as np

    here = Path(__file__).parent
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode() + b"\0" + (here / name).read_bytes() + b"\0")
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    for part in (np.__version__, suffix, sys.implementation.cache_tag, _cpu_features()):
        h.update(str(part).encode() + b"\0")
    return h.hexdigest()[:_KEY_CHARS]


def module_name(key: str | None = None) -> str:
    """The module's name: :data:`PREFIX` and the key (:func:`source_key`)."""
    return PREFIX + (key or source_key())


def aot_dir() -> Path | None:
    """Where the module is looked for and built by default (module docstring); None:
    nowhere."""
    if os.environ.get(AOT_DIR_ENV):
        return Path(os.environ[AOT_DIR_ENV])
    if os.environ.get("CACHE_DIRECTORY"):
        return Path(os.environ["CACHE_DIRECTORY"].split(":")[0]) / "aot"
    return None


def module_path(directory: Path | str, key: str | None = None) -> Path:
    """The module's file in ``directory`` (this interpreter's extension suffix)."""
    return Path(directory) / (module_name(key) + importlib.machinery.EXTENSION_SUFFIXES[0])


def _directory(directory: Path | str | None, what: str) -> Path:
    d = Path(directory) if directory is not None else aot_dir()
    if d is None:
        raise AotUnavailableError(
            f"no directory for the ahead-of-time module {what}: "
            f"{AOT_DIR_ENV} and the unit's CACHE_DIRECTORY are unset"
        )
    return d.resolve()  # absolute: the build runs in a directory of its own


_loaded: dict[Path, ModuleType] = {}


def load(directory: Path | str | None = None) -> ModuleType:
    """The compiled module for these sources on this machine, imported (numpy only);
    :class:`AotUnavailableError` saying why not (none there, one of other sources, one
    that does not import)."""
    path = module_path(_directory(directory, "to load"))
    if path in _loaded:
        return _loaded[path]
    if not path.is_file():
        others = sorted(p.name for p in path.parent.glob(PREFIX + "*") if p.is_file())
        if others:
            raise AotUnavailableError(
                f"the ahead-of-time module in {path.parent} was built from other sources or "
                f"on another machine ({others[0]}, not {path.name}): "
                "run `damper-gateway compile --aot` again"
            )
        raise AotUnavailableError(
            f"no ahead-of-time compiled module in {path.parent} "
            "(`damper-gateway compile --aot` builds it)"
        )
    spec = importlib.util.spec_from_file_location(path.name.split(".")[0], path)
    if spec is None or spec.loader is None:
        raise AotUnavailableError(f"{path}: not an extension module")
    try:
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        missing = [
            f
            for f in (*KERNEL_FUNCTIONS, *FASTPATH_FUNCTIONS, *DECISION_FUNCTIONS)
            if not hasattr(module, f)
        ]
    except (ImportError, OSError) as err:
        raise AotUnavailableError(f"{path} does not load: {err}") from None
    if missing:
        raise AotUnavailableError(f"{path} lacks {', '.join(missing)}")
    _loaded[path] = module
    return module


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
        root = str(Path(__file__).resolve().parent.parent)
        path = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
        env = {**os.environ, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba"), "PYTHONPATH": path}
        code = f"from gateway.aot import _build_here; _build_here({tmp!r}, {key!r})"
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

    from gateway import fastpath, kernel, observer

    class Flags(compiler.Flags):
        """pycc's flags for the exported functions, as ``kernel.jit``'s: the interpreter's
        lock released during a call (``nogil=True``) and numpy's error model."""

        def __init__(self, *args: object, **kwargs: object) -> None:
            super().__init__(*args, **kwargs)
            # numba's options are descriptors: an instance takes plain values
            self.release_gil = True  # type: ignore[assignment]
            self.error_model = "numpy"  # type: ignore[assignment]

    # pycc makes its flags for each export from this name (numba.pycc.compiler)
    compiler.Flags = Flags  # type: ignore[misc]

    kern = kernel.compiled()
    fast = fastpath.compiled()
    sig = kernel._signatures(numba)
    cc = CC(module_name(key))
    cc.output_dir = out
    cc.target_cpu = "host"  # for this machine, as numba's JIT compiles (the key says which)
    STEP, SKIP, OUTPUT, REFRESH, RUN = kern.step, kern.skip, kern.output, kern.refresh, kern.run
    CHECK_STEP, FINISH = fast.check_step, fast.finish
    DECIDE = observer.compiled_decision()

    @cc.export("step", sig["step"])
    def step(P, S, gain, a, b, u, sel):
        return STEP(P, S, gain, a, b, u, sel)

    @cc.export("skip", sig["skip"])
    def skip(P, S, u):
        SKIP(P, S, u)

    @cc.export("output", sig["output"])
    def output(P, S, sel):
        return OUTPUT(P, S, sel)

    @cc.export("refresh", sig["refresh"])
    def refresh(P, S):
        REFRESH(P, S)

    @cc.export("run", sig["run"])
    def run(P, S, gain, accel, duty, sel, force, states):
        RUN(P, S, gain, accel, duty, sel, force, states)

    fsig = fastpath.signatures(numba)

    @cc.export("check_step", fsig["check_step"])
    def check_step(P, S, C, payload, t, u, sel, now):
        return CHECK_STEP(P, S, C, payload, t, u, sel, now)

    @cc.export("finish", fsig["finish"])
    def finish(S, C, force, sel):
        return FINISH(S, C, force, sel)

    @cc.export("decide", observer.decision_signature(numba))
    def decide(S, C, L, samples, probe_start, sel, excited, last_switch, restarted, keep):
        return DECIDE(S, C, L, samples, probe_start, sel, excited, last_switch, restarted, keep)

    # as kernel.jit(slp=True), for the module's own optimisation passes (numba sets its
    # config attributes at import: mypy cannot see them)
    config.SLP_VECTORIZE = 1  # type: ignore[attr-defined]
    cc.compile()
