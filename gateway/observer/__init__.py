"""The estimator: the observer file, the runtime observer and its adaptation bank, the
compiled kernel, bridging over lost samples, the damper's asymmetry.

Modules, lowest first::

    form        the predict–correct form every observer runs in, its error dynamics
    asymmetry   the damper asymmetry identified online
    file        the observer file: read and checked once, written atomically
    layout      the kernel's state array and the members' parameters as each path takes them
    reference   the kernel's arithmetic in numpy (the readable one)
    jit         numba, where it can run (one signature, cached on disk)
    loops       the kernel's arithmetic as loops that numba compiles
    aot         the loader of the module compiled ahead of time
    kernel      which arithmetic runs: compiled ahead of time, numba's JIT, or the reference
    bank        the adaptation bank and its decision rule (compiled as the kernel is)
    estimator   the runtime observer, its state and its health
    bridging    the gain switched on lost samples
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gateway._lazy import lazy_exports

if TYPE_CHECKING:
    from gateway.observer.bridging import LossGain, loss_gain
    from gateway.observer.estimator import Health, Observer, ObserverState
    from gateway.observer.file import (
        BANK_DEFAULTS,
        BANK_SWITCH_DEFAULTS,
        ObserverFile,
        default_observer_path,
    )
    from gateway.observer.form import (
        continuous_to_runtime,
        error_dynamics,
        filter_to_runtime,
        stability_margin,
    )
    from gateway.observer.jit import KernelUnavailableError
    from gateway.observer.kernel import KERNEL_ENV

#: imported when first asked for: ``import gateway.observer`` imports none of its modules
#: (numpy, scipy, numba's loader), so that a process needing one module pays for that one
_WHERE = {
    "BANK_DEFAULTS": "file",
    "BANK_SWITCH_DEFAULTS": "file",
    "ObserverFile": "file",
    "default_observer_path": "file",
    "continuous_to_runtime": "form",
    "error_dynamics": "form",
    "filter_to_runtime": "form",
    "stability_margin": "form",
    "Health": "estimator",
    "Observer": "estimator",
    "ObserverState": "estimator",
    "KernelUnavailableError": "jit",
    "KERNEL_ENV": "kernel",
    "LossGain": "bridging",
    "loss_gain": "bridging",
}


__getattr__ = lazy_exports(__name__, _WHERE)


__all__ = [
    "BANK_DEFAULTS",
    "BANK_SWITCH_DEFAULTS",
    "KERNEL_ENV",
    "Health",
    "KernelUnavailableError",
    "LossGain",
    "Observer",
    "ObserverFile",
    "ObserverState",
    "continuous_to_runtime",
    "default_observer_path",
    "error_dynamics",
    "filter_to_runtime",
    "loss_gain",
    "stability_margin",
]
