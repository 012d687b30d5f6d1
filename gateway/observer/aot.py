"""The compiled kernel, the loop's compiled path and the bank's decision, compiled ahead of
time: a plain extension module, loaded without numba or LLVM.

numba's JIT needs memory it may write and execute (systemd's ``MemoryDenyWriteExecute=yes``
forbids it) and brings LLVM's library into the daemon (about 105 MB resident). Built ahead
of time (``damper-gateway compile --aot``, numba's ``numba.pycc``, a C compiler), the same
functions — the kernel's ``step``, ``skip``, ``output``, ``refresh``, ``run`` and the fast
path's ``check_step``, ``finish`` (the kernel's step compiled into it), the adaptation
bank's ``decide`` (``gateway.observer.bank.compiled_decision``) — are one shared library,
mapped read-only and executable as any other; importing it imports numpy only.

Each exported function calls the one numba compiles for the JIT
(``gateway.observer.jit.jit``: the same signature, ``error_model="numpy"``, LLVM's SLP
vectorizer), so its code is that function's, bits and all (``tests/test_aot.py`` holds
them to each other); it releases the interpreter's lock while it runs, as the JIT's
(``nogil=True``).

The module's name carries :func:`source_key`: the content of the sources whose code and
constants are compiled into it (the kernel's ``loops.py``, the ``layout.py`` they read and
the ``jit.py`` that says how they are compiled, ``fastpath.py``, the modules whose
constants ``fastpath`` takes: ``plausibility.py``, ``sequence.py``, ``codec.py``, the
decision's ``bank.py``, and this one and ``aot_build.py``, which say how the functions are
exported), numpy's version (its C API, which the module was built against), the
interpreter's ABI and the processor's features (the code is built for the machine it is
built on). A module built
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
import sys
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
    "observer/loops.py",
    "observer/layout.py",
    "observer/jit.py",
    "runtime/fastpath.py",
    "runtime/plausibility.py",
    "bus/sequence.py",
    "bus/codec.py",
    "observer/bank.py",
    "observer/aot.py",
    "runtime/aot_build.py",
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

    here = Path(__file__).resolve().parent.parent  # the gateway package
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
