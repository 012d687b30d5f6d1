"""Rebound/compression asymmetry of the damper, identified online, added to the force.

A damper stiffer in rebound than in compression, ``c0·(1 + a)`` for v > 0 and ``c0·(1 − a)``
for v < 0 (v = ż_s − ż_us the deflection velocity), adds to the model's force an even term::

    ΔF = a·c0·|v| = a·c0·m + a·c0·(|v| − m),        m = E|v|

Its mean ``a·c0·m`` is a constant force between the masses: it moves neither accelerometer
(it only shifts the static deflection), so no observer state can recover it. Its zero-mean
part ``a·c0·(|v| − m)`` does show in the accelerations, and the observer's ER-force state
(the force residual of its model) absorbs a share ``κ_r`` of it. Everything odd in the
motion (the linear model, ``u·tanh(Γx)``, a Dahl or Bouc–Wen loop, a wrong mass) is
uncorrelated with the even regressor ``φ = |v̂| − m`` under a road symmetric in sign, so the
least-squares slope of the ER-force residual on φ identifies ``a·c0`` alone::

    r   = x̂_Fer − F_m,     F_m,ₖ₊₁ = e^{−T/τ} F_m,ₖ + (1 − e^{−T/τ})·fc·uₖ·tanh(k1 x̂1 + c1 v̂)
    ĝ   = ⟨φ r̃⟩ / (⟨φ²⟩ + w·φ_min²)          r̃ = r − ⟨r⟩, ⟨·⟩ exponential averages,
                                              w their weight so far (→ 1)
    â   = clip(ĝ³ / (ĝ² + z²·σ²) / κ_r, ±a_max·c0)    σ² = ⟨r̃²⟩ / ((⟨φ²⟩ + w·φ_min²)·N),
                                              N = w·ident_time_s / correlation_time_s

(â estimates a·c0 in N·s/m; it shrinks towards 0 unless ĝ stands z = ``significance``
standard deviations out), and the force estimate gets what the observer misses of ΔF: the
share ``κ_e`` of the zero-mean part it leaves in its error and ``κ_m`` of the mean::

    F̂ ← F̂ + â·(κ_e·(|v̂| − m) + κ_m·m)

â is 0 for ``warmup_s`` after a reset (m and ⟨r⟩ settle, as the observer does) and until
w ≥ ``min_weight``; it and the averages are frozen while m < ``excitation_min_mps`` (a flat
road, a stuck sensor) or the motion falls away faster than m follows (its mean over
``FAST_TIME_S`` below half of m); a non-finite slope restarts the averages. The averages
and â are updated every ``decimation`` samples from that sample's values (moments of a
stationary signal sampled sparsely stay unbiased); F_m and the output every sample: a few
scalar operations in plain floats (the estimate read through a memoryview), deterministic.

Observer files switch it with ``adaptation.asymmetry``: absent or ``"off"``, off; a table
of :class:`AsymmetrySettings` (``{}``: the defaults), on. The κ are those of the default
design (``design/observer.toml``), measured on the shipped scenarios.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import tanh
from typing import Any

import numpy as np

from gateway.errors import ObserverFileError
from gateway.model import Parameters

#: Averaging time of the fast mean of |v̂| that tells a falling excitation (s).
FAST_TIME_S = 0.1


@dataclass(frozen=True)
class AsymmetrySettings:
    """How the asymmetry is identified and added (``adaptation.asymmetry`` of an observer file)."""

    kappa_r: float = 0.35  #: share of the zero-mean ΔF the ER-force state absorbs
    kappa_e: float = 0.5  #: share of the zero-mean ΔF left in the force error
    kappa_m: float = 0.6  #: share of the mean of ΔF left in the force error
    mean_time_s: float = 0.3  #: averaging time of m = E|v̂| and of ⟨r⟩
    ident_time_s: float = 2.0  #: averaging time of ⟨φ r̃⟩ and ⟨φ²⟩
    phi_min_mps: float = 0.01  #: regularization of ⟨φ²⟩ (m/s)
    a_max: float = 0.6  #: |a| at most this (c0·(1 ± a))
    decimation: int = 10  #: samples between updates of the averages
    correlation_time_s: float = 0.05  #: of φ r̃: ⟨·⟩ averages ident_time_s / this samples
    significance: float = 1.0  #: â shrinks to 0 unless ĝ is this many σ from 0
    warmup_s: float = 0.5  #: after a reset, m and ⟨r⟩ only (the observer converges too)
    min_weight: float = 0.3  #: â = 0 until the averages hold this share of their window
    excitation_min_mps: float = 0.005  #: m below this: not excited, â and the averages frozen

    @classmethod
    def from_mapping(cls, values: Any, *, source: str) -> AsymmetrySettings:
        if not isinstance(values, dict):
            raise ObserverFileError(
                f'{source}: expected "off" or a table of settings, got {values!r}'
            )
        known = cls.__dataclass_fields__
        out: dict[str, Any] = {}
        for key, value in values.items():
            if key not in known:
                raise ObserverFileError(
                    f"{source}.{key}: unknown setting (expected one of {', '.join(known)})"
                )
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
                or (key == "decimation" and value != int(value))
            ):
                raise ObserverFileError(
                    f"{source}.{key} = {value!r}: expected a "
                    f"{'whole ' if key == 'decimation' else ''}number > 0"
                )
            out[key] = int(value) if key == "decimation" else float(value)
        return cls(**out)

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class AsymmetryEstimator:
    """The online estimate of ``a·c0`` and the force it adds (module docstring)."""

    __slots__ = (
        "_A",
        "_B",
        "_alpha",
        "_b_er",
        "_beta_f",
        "_beta_id",
        "_beta_m",
        "_c1",
        "_every",
        "_fm",
        "_k1",
        "_lim",
        "_m_min",
        "_n",
        "_phi2_min",
        "_s",
        "_shrink",
        "_w_min",
        "_warmup",
        "_x",
        "a_hat",
        "settings",
    )

    def __init__(
        self, parameters: Parameters, sample_time_s: float, settings: AsymmetrySettings
    ) -> None:
        self.settings = st = settings
        p = parameters
        self._alpha = math.exp(-sample_time_s / p.tau)
        self._b_er = (1.0 - self._alpha) * p.fc
        self._k1, self._c1 = p.k1, p.c1
        self._every = int(st.decimation)
        dt = self._every * sample_time_s
        self._beta_m = min(1.0, dt / st.mean_time_s)
        self._beta_id = min(1.0, dt / st.ident_time_s)
        self._phi2_min = st.phi_min_mps**2
        self._shrink = st.significance**2 * st.correlation_time_s / st.ident_time_s
        self._warmup = round(st.warmup_s / dt)
        self._w_min = st.min_weight
        self._m_min = st.excitation_min_mps
        self._beta_f = min(1.0, dt / FAST_TIME_S)
        self._lim = st.a_max * p.c0
        self._x = np.zeros(5).data
        self.reset()

    def reset(self) -> None:
        self._n = self._every  #: samples to the next update
        self._fm = 0.0  #: F_m
        #: [m, ⟨r⟩, ⟨φ r̃⟩, ⟨φ²⟩, ⟨r̃²⟩, updates, weight of the averages, m over 0.1 s]
        self._s = [0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0]
        self.a_hat = 0.0
        self._A = self._B = 0.0

    def state(self) -> tuple[Any, ...]:
        return (self._n, self._fm, *self._s, self.a_hat, self._A, self._B)

    def set_state(self, state: tuple[Any, ...]) -> None:
        self._n, self._fm, *s, self.a_hat, self._A, self._B = state
        self._s = list(s)

    def bind(self, x: np.ndarray) -> None:
        """Read the estimate x̂ from ``x`` (a view the observer keeps up to date: the
        selected member's) at every :meth:`step`."""
        self._x = x.data

    def correction(self) -> float:
        """The force added at the bound estimate (without taking a sample)."""
        return self._A * abs(self._x[1] - self._x[3]) + self._B

    def step(self, force: float, u: float) -> float:
        """Take the bound estimate x̂ₖ (its first five states) and uₖ; return F̂ₖ corrected."""
        x = self._x
        v = x[1] - x[3]
        av = abs(v)
        fm = self._fm
        self._fm = self._alpha * fm + self._b_er * u * tanh(self._k1 * x[0] + self._c1 * v)
        self._n -= 1
        if not self._n:
            self._update(av, x[4] - fm)
        return force + self._A * av + self._B

    def run(self, force: np.ndarray, states: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`step` over arrays (force (n,), states (n, ≥ 5), u (n,)), in place, bit for
        bit the same: the element-wise products and sums in the same order (no fused
        operation), ``math.tanh`` on each sample, the recursions in plain floats."""
        n = len(force)
        if not n:
            return force
        v = states[:, 1] - states[:, 3]
        av = np.abs(v)
        arg = self._k1 * states[:, 0] + self._c1 * v
        drive = ((self._b_er * u) * np.fromiter(map(tanh, arg.tolist()), float, n)).tolist()
        alpha, fm = self._alpha, self._fm
        before = [0.0] * n  # F_m at each sample, before its own update
        for k, d in enumerate(drive):
            before[k] = fm
            fm = alpha * fm + d
        self._fm = fm
        A = np.empty(n)
        B = np.empty(n)
        x4, avl = states[:, 4].tolist(), av.tolist()
        start, k = 0, self._n - 1  # the first sample that updates
        while k < n:
            A[start:k], B[start:k] = self._A, self._B
            self._update(avl[k], x4[k] - before[k])
            start, k = k, k + self._every
        A[start:], B[start:] = self._A, self._B
        self._n = k - n + 1
        force += A * av
        force += B
        return force

    def skip(self, u: float) -> None:
        """A sample bridged by prediction: counted as a sample, its output unused."""
        self.step(0.0, u)

    def _update(self, av: float, r: float) -> None:
        self._n = self._every
        s = self._s
        bm, bi = self._beta_m, self._beta_id
        m = s[0] = s[0] + bm * (av - s[0])
        rm = s[1] = s[1] + bm * (r - s[1])
        mf = s[7] = s[7] + self._beta_f * (av - s[7])
        s[5] += 1
        # m and ⟨r⟩ settle first; then, while the motion is small (a flat road) or falls
        # away faster than m follows, the averages and â are frozen
        if s[5] <= self._warmup or m < self._m_min or mf < 0.5 * m:
            return
        phi, rt = av - m, r - rm
        s[2] += bi * (phi * rt - s[2])
        s[3] += bi * (phi * phi - s[3])
        s[4] += bi * (rt * rt - s[4])
        w = s[6] = s[6] + bi * (1.0 - s[6])  # weight of the averages so far (→ 1)
        if w < self._w_min:  # too few samples for a slope yet
            return
        st = self.settings
        pp = s[3] + self._phi2_min * w
        g = s[2] / pp
        # z²·var(g): the variance of r̃ (all of it: no fit can make it vanish) over Σφ²,
        # larger while the averages hold few samples (w < 1)
        var = s[4] / pp * self._shrink / w
        g = g * g * g / (g * g + var + 1e-300) / st.kappa_r
        if not math.isfinite(g):  # a non-finite estimate: start the averages again
            s[2:7] = [0.0, 0.0, 0.0, self._warmup, 0.0]
            g = 0.0
        lim = self._lim
        a = g if -lim <= g <= lim else (lim if g > 0 else -lim)
        self.a_hat = a
        self._A = a * st.kappa_e
        self._B = a * (st.kappa_m - st.kappa_e) * m


class NoAsymmetry:
    """The estimator of a file without ``adaptation.asymmetry``: adds nothing."""

    __slots__ = ()
    a_hat = 0.0

    def reset(self) -> None:
        pass

    def state(self) -> tuple[Any, ...]:
        return ()

    def set_state(self, state: tuple[Any, ...]) -> None:
        pass

    def bind(self, x: np.ndarray) -> None:
        pass

    def correction(self) -> float:
        return 0.0

    def step(self, force: float, u: float) -> float:
        return force

    def run(self, force: np.ndarray, states: np.ndarray, u: np.ndarray) -> np.ndarray:
        return force

    def skip(self, u: float) -> None:
        pass


def settings_of(adaptation: dict[str, Any], source: str) -> AsymmetrySettings | None:
    """The settings an observer file's ``adaptation`` table gives (None: off)."""
    value = adaptation.get("asymmetry", "off")
    if value == "off":
        return None
    return AsymmetrySettings.from_mapping(value, source=f"{source}: adaptation.asymmetry")


def for_file(
    parameters: Parameters, sample_time_s: float, adaptation: dict[str, Any], source: str
) -> AsymmetryEstimator | NoAsymmetry:
    """The estimator an observer file asks for."""
    st = settings_of(adaptation, source)
    return NoAsymmetry() if st is None else AsymmetryEstimator(parameters, sample_time_s, st)
