"""The observer's arithmetic: which kernel runs it, a compiled one or the numpy reference.

Every observer runs as a bank of K gains (a single gain is a bank of one), each member k
stepping the predict–correct form of ``gateway.observer.form``::

    νₖ = y − C x̂⁻        x̂ = x̂⁻ + M νₖ        F̂ = H x̂
    x̂⁻ ← F x̂ + G y + B_Φ u tanh(Γ x̂)         NIS ← NIS + α (νᵀ S⁻¹ ν − NIS)

on one state array ``S``, a row per member (``gateway.observer.layout``). Every function
that moves x̂⁻ (``step``, ``skip``, ``refresh``) leaves ŷ = C x̂⁻ and the bound max |x̂⁻|
with it, so the plausibility check before a step (ν it would take) and the divergence
check after it are reads, not calls; the next step takes ν = y − ŷ from there, bit for
bit the same.

Parameters: each path's ``pack`` takes the members' matrices stacked once
(``layout.stack``): :class:`~gateway.observer.layout.Stacked` views (K, …) for the numpy
reference (``gateway.observer.reference``: dense, the readable one); for the compiled path
(``gateway.observer.loops.compiled``, numba) ``layout.pack``, each member's nonzero columns
of F by blocks of the rows it drives and the nonzeros of the rest, in one flat float64
array (the pattern found from the matrices; the bank's members are padded to one state
vector and mostly zeros). Every path exposes the same functions on the same ``S``:
``step``, ``skip``, ``refresh``, ``output``, ``run``; every path is deterministic (the same
inputs give the same bits, run after run), and the paths agree to rounding. The compiled
loops over the dense matrices (``loops.compiled_dense``, ``select("numba-dense")``) stay as
the yardstick: for finite values the packed path gives their bits exactly.

numba is optional (the ``fast`` extra, ``gateway.observer.jit``); a process that may not map
executable memory (systemd's ``MemoryDenyWriteExecute=yes``) cannot JIT: the compiled
kernel then raises :class:`~gateway.observer.jit.KernelUnavailableError`. The same
functions compiled ahead of time (:func:`aot`, ``gateway.observer.aot``: ``damper-gateway
compile --aot``) are a plain extension module that needs neither numba nor executable
memory of its own. ``"auto"`` takes that module when it was built from these sources on
this machine, else numba's JIT where it can run, else the reference.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from types import SimpleNamespace

from gateway.observer.jit import KernelUnavailableError
from gateway.observer.layout import pack
from gateway.observer.loops import compiled, compiled_dense
from gateway.observer.reference import REFERENCE

log = logging.getLogger("gateway.kernel")  # the name it has always logged under

#: Kernel names :func:`select` takes (also from the environment variable ``KERNEL_ENV``).
KERNELS = ("auto", "aot", "numba", "reference")
KERNEL_ENV = "DAMPER_GATEWAY_KERNEL"
#: The compiled loops over the dense matrices, which :func:`select` also takes: the
#: benchmark's and the tests' yardstick for the packed path (not a choice to run on).
DENSE = "numba-dense"


_aot: SimpleNamespace | None = None


def aot() -> SimpleNamespace:
    """The compiled kernel built ahead of time (``gateway.observer.aot``: the same functions as
    ``loops.compiled``, the same bits, loaded without numba); :class:`KernelUnavailableError`
    saying why when there is none for these sources on this machine."""
    global _aot
    if _aot is not None:
        return _aot
    from gateway.observer import aot as _ahead

    try:
        module = _ahead.load()
    except _ahead.AotUnavailableError as err:
        raise KernelUnavailableError(str(err)) from None
    _aot = SimpleNamespace(
        name="aot",
        pack=pack,
        module=module,
        **{f: getattr(module, f) for f in _ahead.KERNEL_FUNCTIONS},
    )
    return _aot


@dataclass(frozen=True)
class Choice:
    kernel: SimpleNamespace
    why: str  #: why this one (for a log line)


def select(name: str | None = None) -> Choice:
    """The kernel to run: ``name`` (else ``$DAMPER_GATEWAY_KERNEL``, else ``"auto"``):
    ``"aot"`` (compiled ahead of time) or ``"numba"`` (its JIT), an error if it cannot run;
    ``"reference"``; or ``"auto"``: the first of them that can run here. The first choice
    in a process is logged (``observer kernel: …``)."""
    name = name or os.environ.get(KERNEL_ENV) or "auto"
    if name == DENSE:
        return Choice(compiled_dense(), "asked for")
    if name not in KERNELS:
        raise KernelUnavailableError(f"kernel {name!r}: expected one of {', '.join(KERNELS)}")
    if name == "reference":
        return Choice(REFERENCE, "asked for")
    if name == "aot":
        return _told_once(Choice(aot(), "asked for"))
    why_not = []
    if name == "auto":
        try:
            return _told_once(Choice(aot(), "compiled ahead of time"))
        except KernelUnavailableError as err:
            why_not.append(str(err))
    try:
        return Choice(compiled(), "compiled")
    except KernelUnavailableError as err:
        if name == "numba":
            raise
        why_not.append(str(err))
        return _told_once(Choice(REFERENCE, "; ".join(why_not)))


def _told_once(choice: Choice) -> Choice:
    """The log line that says which arithmetic runs (once a process; numba's JIT says it
    when it has loaded, ``damper-gateway run``)."""
    if not _told:
        if choice.kernel.name == "aot":
            log.debug("observer kernel: compiled ahead of time, %s", choice.kernel.module.__file__)
        elif choice.kernel.name == "reference" and choice.why != "asked for":
            log.info("observer kernel: the numpy reference (%s)", choice.why)
        _told.append(True)
    return choice


_told: list[bool] = []
