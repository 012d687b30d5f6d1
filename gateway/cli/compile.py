"""``damper-gateway compile``: the compiled kernel, the loop's compiled path and the bank's
decision, into the cache.

numba compiles the observer's kernel (``gateway.observer.loops``), the loop's compiled path
(``gateway.runtime.fastpath``) and the bank's decision (``gateway.observer.bank``) once per
machine, about 8 s of CPU, and caches the machine code in ``NUMBA_CACHE_DIR`` (the unit's
``CacheDirectory=``); every later start loads it (about 0.3 s). ``damper-gateway run``
does the same on its first start; this command does it beforehand (at install, in an
image), so that no start of the daemon compiles.

``--aot`` builds the same functions ahead of time instead (``gateway.observer.aot``: numba's
``pycc`` and a C compiler, about 15 s): one extension module that the daemon loads without
numba or LLVM, and so without writable-executable memory (``MemoryDenyWriteExecute=yes``),
into ``--out`` (default ``$DAMPER_GATEWAY_AOT_DIR``, else the unit's
``CACHE_DIRECTORY/aot``).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

from gateway.errors import ConfigError


@dataclass(frozen=True)
class Prepared:
    """The compiled functions the daemon runs, loaded or compiled in this process."""

    loaded: int  #: loaded from numba's cache
    compiled: int  #: compiled here (and written to the cache)
    seconds: float
    cache_dir: str | None  #: NUMBA_CACHE_DIR (None: numba's default, beside the sources)

    def summary(self) -> str:
        where = self.cache_dir or "numba's default cache (beside the sources)"
        if self.compiled:
            return (
                f"compiled {self.compiled} functions in {self.seconds:.1f} s into {where} "
                f"(loaded {self.loaded}); later starts load them"
            )
        return f"loaded {self.loaded} compiled functions from {where} in {self.seconds:.2f} s"


def prepare(kernel_name: str | None = None) -> Prepared | None:
    """Load, or compile on a machine's first start, the functions the daemon's compiled
    kernel runs: the kernel's (``gateway.observer.loops.compiled``), the loop's compiled path
    (``gateway.runtime.fastpath.compiled``) and the bank's decision
    (``gateway.observer.bank.compiled_decision``). None when the observer runs the numpy
    reference (``kernel_name``, else ``$DAMPER_GATEWAY_KERNEL``: ``"reference"``, or
    ``"auto"`` where numba cannot run); :class:`~gateway.observer.jit.KernelUnavailableError`
    for ``"numba"`` where it cannot. The same functions the observers then take, nothing
    else compiled."""
    from gateway.observer import KernelUnavailableError, bank, jit, kernel, loops
    from gateway.runtime import fastpath

    t0 = time.perf_counter()
    choice = kernel.select(kernel_name)
    if choice.kernel.name != "numba":
        return None
    found = list(loops.dispatchers())
    path = fastpath.select("numba")
    if path is None:  # the kernel compiled but not the loop's path: say so, not "done"
        raise KernelUnavailableError("the loop's compiled path cannot be built here")
    found += [v for v in vars(path).values() if hasattr(v, "stats")]
    found += [d for d in (bank.compiled_decision(),) if d is not None]  # the bank's
    loaded, compiled = jit.cache_counts(found)
    return Prepared(loaded, compiled, time.perf_counter() - t0, jit.cache_dir())


def add_subparser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parents: list[argparse.ArgumentParser]
) -> None:
    p = sub.add_parser(
        "compile",
        parents=parents,
        help="compile the observer kernel, the loop's compiled path and the bank's decision",
        description="Compile (numba, the 'fast' extra) the observer's kernel, the loop's "
        "compiled path and the bank's decision into numba's cache (--aot: into one "
        "extension module the daemon loads without numba), as the daemon's first start on a "
        "machine would (about 8 s of CPU); a later start of `damper-gateway run` loads "
        "them. The cache: --cache-dir, else NUMBA_CACHE_DIR, else the systemd unit's "
        "CACHE_DIRECTORY/numba, else numba's default beside the sources.",
    )
    p.add_argument(
        "--cache-dir",
        metavar="DIR",
        help="numba's cache directory (NUMBA_CACHE_DIR); the unit's: "
        "/var/cache/damper-gateway/numba",
    )
    p.add_argument(
        "--aot",
        action="store_true",
        help="build the ahead-of-time compiled module (loaded without numba) instead",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="with --aot: its directory (default: DAMPER_GATEWAY_AOT_DIR, else the unit's "
        "CACHE_DIRECTORY/aot: /var/cache/damper-gateway/aot)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.out and not args.aot:
        raise ConfigError("--out goes with --aot (the JIT's cache: --cache-dir)")
    if args.cache_dir and args.aot:
        raise ConfigError("--cache-dir is the JIT's cache (the module's directory: --out)")
    if args.aot:
        from gateway.observer.jit import numba_module
        from gateway.runtime import aot_build
        from gateway.util.deps import require

        numba_module()  # one error line where numba is not installed
        require("compile --aot", "fast", "setuptools")  # numba.pycc's build, Python ≥ 3.12
        built = aot_build.build(args.out)
        print(built.summary())
        for note in built.notes:
            print(f"note: numba says: {note}")
        return 0
    from gateway.observer import jit
    from gateway.util.fsutil import ensure_directory

    where = (
        "--cache-dir"
        if args.cache_dir
        else "NUMBA_CACHE_DIR"
        if os.environ.get("NUMBA_CACHE_DIR")
        else "CACHE_DIRECTORY/numba"
    )
    if args.cache_dir:  # read by numba when it is imported, which is below
        os.environ["NUMBA_CACHE_DIR"] = os.path.abspath(args.cache_dir)
    cache = jit.cache_dir()
    if cache is not None:  # numba would fall back to another cache and not say so
        ensure_directory(cache, ConfigError, f"numba's cache directory ({where})")
    prepared = prepare("numba")
    assert prepared is not None  # "numba" is the compiled kernel or an error
    print(prepared.summary())
    return 0
