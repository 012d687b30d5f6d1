"""Damper force models: the force from deflection x, its velocity v = ẋ and the command u.

Both models carry the command's first-order lag and a force-sensor offset ``f0``. Each
step from sample k to k + 1 holds the mean of the two samples' inputs (second order in the
sample time, so a model identified at one rate predicts at another).

* ``paper`` (Pham, Sename & Dugard 2019, the observer's model)::

      F = k0·x + c0·v + Fer + f0,    tau·Ḟer + Fer = fc·u·tanh(k1·x + c1·v)

* ``bouc-wen`` (hysteretic, coefficients affine in the lagged command ``ū``)::

      F = (c0 + cu·ū)·v + k0·x + (fa + fb·ū)·w + f0,    tau·ū̇ + ū = u
      ẇ = rho·(v − sigma·|v|·w·|w|^(n−1) − (1 − sigma)·v·|w|^n)          (|w| ≤ 1)

  the normalised Bouc–Wen state ``w`` (A = rho, β = rho·sigma, γ = rho·(1 − sigma):
  ``w`` saturates at ±1, ``1/rho`` is the yield deflection, ``n`` ≥ 1 the sharpness of the
  yield), stepped exactly for the rate ``b`` of ``ẇ = rho·v − b·w`` held over the step.

* ``spencer`` (Spencer, Dyke, Sain & Carlson 1997, phenomenological MR model): the same
  Bouc–Wen state driven by the motion across an internal displacement ``y``, which gives the
  force its roll-off at low velocity::

      F = c1·ẏ + k1·x + f0,    ẏ = (α·w + c0·v + k0·(x − y)) / (c0 + c1)
      ẇ = rho·(r − sigma·|r|·w·|w|^(n−1) − (1 − sigma)·r·|w|^n),   r = v − ẏ
      c0 = c0a + c0b·ū,  c1 = c1a + c1b·ū,  α = fa + fb·ū,  tau·ū̇ + ū = u

  (``w`` normalised: ``fa``, ``fb`` are forces, Spencer's α times the yield of z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.errors import ParameterError


@dataclass(frozen=True)
class Coefficient:
    """One coefficient of a model: its unit, meaning, and whether it is fitted on a log
    scale (positive: bounds are ratios of the record's scales) or linearly (the offset)."""

    name: str
    unit: str
    doc: str
    positive: bool = True


class DamperModel:
    """A force model: :attr:`coefficients` in order and :meth:`force` over a record."""

    name = ""
    title = ""
    coefficients: tuple[Coefficient, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.coefficients)

    def force(
        self, theta: dict[str, float], dt: np.ndarray, x: np.ndarray, v: np.ndarray, u: np.ndarray
    ) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def check(self, values: dict[str, Any], source: str) -> dict[str, float]:
        """The coefficients of a file's table, each present, finite and (where positive) > 0."""
        out = {}
        for c in self.coefficients:
            value = values.get(c.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(
                    f"{source}: {self.name} coefficient {c.name!r} ({c.doc}, {c.unit}): "
                    f"expected a number, got {value!r}"
                )
            if not math.isfinite(value) or (c.positive and value <= 0):
                raise ParameterError(
                    f"{source}: {self.name} coefficient {c.name!r} = {value!r}: must be "
                    f"finite{' and > 0' if c.positive else ''}"
                )
            out[c.name] = float(value)
        return out


def _mid(a: np.ndarray) -> np.ndarray:
    """The mean of consecutive samples: the input held over each step."""
    return np.asarray(0.5 * (a[1:] + a[:-1]))


def lag(target: np.ndarray, dt: np.ndarray, tau: float) -> np.ndarray:
    """First-order lag ``tau·ẏ + y = s`` from ``y[0] = s[0]``, ``s`` held at the mean of
    the two samples over each step: ``y[k+1] = a·y[k] + (1 − a)·s̄``, ``a = exp(−dt/tau)``."""
    a = np.exp(-dt / tau)
    s = _mid(target)
    y = np.empty_like(target)
    if len(target) == 0:
        return y
    y[0] = target[0]
    if len(dt) and np.ptp(dt) <= 1e-9 * float(dt[0]):
        import scipy.signal

        a0 = float(a[0])
        y[1:], _ = scipy.signal.lfilter([1.0 - a0], [1.0, -a0], s, zi=[a0 * target[0]])
        return y
    for k in range(len(s)):
        y[k + 1] = a[k] * y[k] + (1.0 - a[k]) * s[k]
    return y


class PaperDamper(DamperModel):
    name = "paper"
    title = "the paper's model (no hysteresis)"
    coefficients = (
        Coefficient("k0", "N/m", "passive stiffness"),
        Coefficient("c0", "N*s/m", "passive damping"),
        Coefficient("k1", "1/m", "tanh deflection gain"),
        Coefficient("c1", "s/m", "tanh velocity gain"),
        Coefficient("fc", "N", "controllable force at full command"),
        Coefficient("tau", "s", "force time constant"),
        Coefficient("f0", "N", "force offset", positive=False),
    )

    def force(
        self, theta: dict[str, float], dt: np.ndarray, x: np.ndarray, v: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        er = lag(theta["fc"] * u * np.tanh(theta["k1"] * x + theta["c1"] * v), dt, theta["tau"])
        return np.asarray(theta["k0"] * x + theta["c0"] * v + er + theta["f0"])


# numba compiles it for the signature _state_stepper gives: the argument types are there
def _bouc_wen_state(dt, vm, rho, sigma, n, w):  # type: ignore[no-untyped-def]
    """``w[k+1]`` from ``w[k]`` for the step's velocity ``vm[k]`` (exact for ``b`` held)."""
    for k in range(len(vm)):
        v, wk = vm[k], w[k]
        s = 1.0 if v * wk > 0 else (-1.0 if v * wk < 0 else 0.0)
        b = rho * abs(v) * (sigma + (1.0 - sigma) * s) * abs(wk) ** (n - 1.0)
        a = rho * v
        bh = b * dt[k]
        if abs(bh) < 1e-9:
            wn = wk + (a - b * wk) * dt[k]
        else:
            e = math.exp(-bh)
            wn = wk * e + (a / b) * (1.0 - e)
        w[k + 1] = min(1.0, max(-1.0, wn))


# numba compiles it for the signature its model gives: the argument types are there
def _spencer_force(dt, x, v, vm, ub, p, f):  # type: ignore[no-untyped-def]
    """Spencer's model over the record: ``f[k]`` from the state and velocity at k; the state
    stepped with the step's velocity ``vm[k]`` (``p``: c0a c0b c1a c1b k0 k1 fa fb rho sigma
    n f0)."""
    y, w = x[0], 0.0
    for k in range(len(x)):
        c0 = p[0] + p[1] * ub[k]
        c1 = p[2] + p[3] * ub[k]
        a = p[6] + p[7] * ub[k]
        f[k] = c1 * (a * w + c0 * v[k] + p[4] * (x[k] - y)) / (c0 + c1) + p[5] * x[k] + p[11]
        if k == len(vm):
            break
        yd = (a * w + c0 * vm[k] + p[4] * (x[k] - y)) / (c0 + c1)
        r = vm[k] - yd
        s = 1.0 if r * w > 0 else (-1.0 if r * w < 0 else 0.0)
        b = p[8] * abs(r) * (p[9] + (1.0 - p[9]) * s) * abs(w) ** (p[10] - 1.0)
        bh = b * dt[k]
        if abs(bh) < 1e-9:
            wn = w + (p[8] * r - b * w) * dt[k]
        else:
            e = math.exp(-bh)
            wn = w * e + (p[8] * r / b) * (1.0 - e)
        w = min(1.0, max(-1.0, wn))
        y += yd * dt[k]


_compiled: dict[str, Any] = {}


def _compile(name: str, fn: Any, signature: Any) -> Any:
    """``fn`` compiled (numba) for ``signature(numba)``, or ``fn`` where numba cannot run."""
    if name not in _compiled:
        from gateway.observer import jit

        try:
            _compiled[name] = jit.jit(signature(jit.numba_module()), fn)
        except jit.KernelUnavailableError:
            _compiled[name] = fn
    return _compiled[name]


def _state_stepper() -> Any:
    """The Bouc–Wen recursion compiled (numba), or the Python loop where numba cannot run."""

    def sig(numba: Any) -> Any:
        f8 = numba.float64
        return numba.void(f8[::1], f8[::1], f8, f8, f8, f8[::1])

    return _compile("bouc-wen", _bouc_wen_state, sig)


def hysteresis(
    dt: np.ndarray, v: np.ndarray, rho: float, sigma: float, n: float = 1.0
) -> np.ndarray:
    """The Bouc–Wen state ``w`` over the record, from ``w[0] = 0``."""
    w = np.zeros(len(v))
    if len(v) > 1:
        _state_stepper()(
            np.ascontiguousarray(dt, float), np.ascontiguousarray(_mid(v)), rho, sigma, n, w
        )
    return w


class BoucWenDamper(DamperModel):
    name = "bouc-wen"
    title = "Bouc–Wen (hysteretic, command-dependent)"
    coefficients = (
        Coefficient("c0", "N*s/m", "viscous damping at zero command"),
        Coefficient("cu", "N*s/m", "viscous damping per unit command"),
        Coefficient("k0", "N/m", "stiffness"),
        Coefficient("fa", "N", "hysteretic (yield) force at zero command"),
        Coefficient("fb", "N", "hysteretic force per unit command"),
        Coefficient("rho", "1/m", "inverse yield deflection of the Bouc–Wen state"),
        Coefficient("sigma", "1", "loop shape, beta/rho (gamma/rho = 1 - sigma)"),
        Coefficient("n", "1", "sharpness of the yield (Bouc-Wen exponent)"),
        Coefficient("tau", "s", "command time constant"),
        Coefficient("f0", "N", "force offset", positive=False),
    )

    def force(
        self, theta: dict[str, float], dt: np.ndarray, x: np.ndarray, v: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        ub = lag(u, dt, theta["tau"])
        w = hysteresis(dt, v, theta["rho"], theta["sigma"], theta["n"])
        return np.asarray(
            (theta["c0"] + theta["cu"] * ub) * v
            + theta["k0"] * x
            + (theta["fa"] + theta["fb"] * ub) * w
            + theta["f0"]
        )


class SpencerDamper(DamperModel):
    name = "spencer"
    title = "Spencer (Bouc–Wen across an internal displacement)"
    coefficients = (
        Coefficient("c0a", "N*s/m", "damping at large velocity, zero command"),
        Coefficient("c0b", "N*s/m", "damping at large velocity per unit command"),
        Coefficient("c1a", "N*s/m", "roll-off damping at zero command"),
        Coefficient("c1b", "N*s/m", "roll-off damping per unit command"),
        Coefficient("k0", "N/m", "stiffness at large velocity"),
        Coefficient("k1", "N/m", "accumulator stiffness"),
        Coefficient("fa", "N", "hysteretic (yield) force at zero command"),
        Coefficient("fb", "N", "hysteretic force per unit command"),
        Coefficient("rho", "1/m", "inverse yield deflection of the Bouc–Wen state"),
        Coefficient("sigma", "1", "loop shape, beta/rho (gamma/rho = 1 - sigma)"),
        Coefficient("n", "1", "sharpness of the yield (Bouc-Wen exponent)"),
        Coefficient("tau", "s", "command time constant"),
        Coefficient("f0", "N", "force offset", positive=False),
    )

    def force(
        self, theta: dict[str, float], dt: np.ndarray, x: np.ndarray, v: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        ub = lag(u, dt, theta["tau"])
        order = ("c0a", "c0b", "c1a", "c1b", "k0", "k1", "fa", "fb", "rho", "sigma", "n", "f0")
        p = np.array([theta[k] for k in order])
        f = np.empty(len(x))

        def sig(numba: Any) -> Any:
            a = numba.float64[::1]
            return numba.void(a, a, a, a, a, a, a)

        run = _compile("spencer", _spencer_force, sig)
        c = np.ascontiguousarray
        run(c(dt, float), c(x, float), c(v, float), c(_mid(v)), c(ub), p, f)
        return f


MODELS: dict[str, DamperModel] = {
    m.name: m for m in (PaperDamper(), BoucWenDamper(), SpencerDamper())
}
#: simplest first: the choice takes the first within the tolerance of the best
COMPLEXITY = ("paper", "bouc-wen", "spencer")
