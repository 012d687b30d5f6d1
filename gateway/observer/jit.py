"""numba, where it can run: its import, where its cache goes, and :func:`jit` (one
signature, cached on disk) for every function the gateway compiles (the kernel's loops,
the loop's compiled path, the bank's decision, the CSV parser and formatter).

numba is optional (the ``fast`` extra). Its cache goes to ``NUMBA_CACHE_DIR``; when that is
unset and systemd gave the unit a ``CacheDirectory=`` (``CACHE_DIRECTORY``), there. A
process that may not map executable memory (systemd's ``MemoryDenyWriteExecute=yes``)
cannot JIT: :func:`numba_module` then raises :class:`KernelUnavailableError`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from gateway.errors import DamperGatewayError
from gateway.util.deps import install_hint


class KernelUnavailableError(DamperGatewayError, RuntimeError):
    """The compiled kernel cannot run here (numba missing, or no executable memory)."""


_unavailable: str | None = None


def _cache_dir() -> None:
    """numba's cache in the unit's ``CacheDirectory=`` when nothing else says where (numba
    reads ``NUMBA_CACHE_DIR`` when it is imported)."""
    if "NUMBA_CACHE_DIR" not in os.environ and os.environ.get("CACHE_DIRECTORY"):
        first = os.environ["CACHE_DIRECTORY"].split(":")[0]
        os.environ["NUMBA_CACHE_DIR"] = os.path.join(first, "numba")


def cache_dir() -> str | None:
    """Where numba's cache goes: ``NUMBA_CACHE_DIR`` (or the unit's ``CacheDirectory=``,
    :func:`numba_module`), None: numba's default (``__pycache__`` beside the sources, or the
    user's cache directory where those are read-only)."""
    _cache_dir()
    return os.environ.get("NUMBA_CACHE_DIR") or None


def cache_counts(dispatchers: Sequence[Any]) -> tuple[int, int]:
    """(loaded, compiled): how many of the compiled functions ``dispatchers`` numba loaded
    from its cache and how many it compiled in this process (its dispatchers' counts)."""
    loaded = compiled_here = 0
    for d in dispatchers:
        stats = getattr(d, "stats", None)
        if stats is not None:
            loaded += sum(stats.cache_hits.values())
            compiled_here += sum(stats.cache_misses.values())
    return loaded, compiled_here


def numba_module() -> Any:
    """numba, imported with its cache where the unit may write; :class:`KernelUnavailableError`
    when it is not installed or cannot run in this process."""
    global _unavailable
    if _unavailable is not None:
        raise KernelUnavailableError(_unavailable)
    _cache_dir()
    try:
        import numba
    except ImportError:
        _unavailable = f"numba is not installed ({install_hint('fast')})"
        raise KernelUnavailableError(_unavailable) from None
    except OSError as err:  # llvmlite checks at import that it may map executable memory
        _unavailable = f"numba cannot run in this process: {err}"
        raise KernelUnavailableError(_unavailable) from None
    return numba


def jit(sig: Any, fn: Callable[..., Any], *, slp: bool = False) -> Any:
    """``fn`` compiled for the one signature ``sig`` (cached on disk); a call with other
    argument types is a TypeError, never a compilation in the middle of a run. ``slp``:
    with LLVM's SLP vectorizer (which numba leaves off unless ``NUMBA_SLP_VECTORIZE=1``),
    for the kernel's blocks of eight rows; it packs the same operations into vectors, the
    same bits (the tests hold the packed path to the dense loops, compiled without it)."""
    numba = numba_module()
    from numba.core import config

    before = config.SLP_VECTORIZE  # type: ignore[attr-defined]
    config.SLP_VECTORIZE = 1 if slp else before  # type: ignore[attr-defined]
    try:
        d = numba.njit(sig, cache=True, nogil=True, error_model="numpy")(fn)
    finally:
        config.SLP_VECTORIZE = before  # type: ignore[attr-defined]
    d.disable_compile()
    return d
