"""Quarter car with an electrorheological (ER) damper: the one model of the project.

States, inputs and measurements (Pham, Sename & Dugard 2019)::

    x = [zs - zus, żs, zus - zr, żus, Fer]      deflection, body velocity, tyre deflection,
                                                wheel velocity, ER force
    u ∈ [0, 1]                                  PWM duty cycle of the damper
    y = [z̈s, z̈us]                               the two accelerometers (m/s², up, no gravity)

    Fd       = k0·x1 + c0·(x2 - x4) + Fer                      damper force
    ms·z̈s    = -ks·x1 - Fd
    mus·z̈us  =  ks·x1 + Fd - kt·x3
    tau·Ḟer  = -Fer + fc·u·tanh(k1·x1 + c1·(x2 - x4))

In state-space form ``ẋ = A x + B Φ(x, u) + D1 ω``, ``y = C x + D2 ω``, with
``Φ = u·tanh(Γ x)`` and ``ω = [żr, n]``; the force is ``Fd = H x``.

The observer, the plant emulator, the design toolchain and the tests all take their
matrices from :class:`QuarterCar`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import scipy.linalg

from gateway.errors import ParameterError
from gateway.util.arrays import FloatArray
from gateway.util.fsutil import read_toml

STATE_NAMES = (
    "deflection_m",
    "sprung_velocity_mps",
    "tyre_deflection_m",
    "unsprung_velocity_mps",
    "er_force_n",
)
MEASUREMENT_NAMES = ("sprung_accel_mps2", "unsprung_accel_mps2")
NSTATES = 5
NOUTPUTS = 2


@dataclass(frozen=True)
class Parameters:
    """Physical parameters of one corner; defaults are Table 1 (INOVE 1/5-scale bench)."""

    ms: float = dataclasses.field(default=2.27, metadata={"unit": "kg", "doc": "sprung mass"})
    mus: float = dataclasses.field(default=0.25, metadata={"unit": "kg", "doc": "unsprung mass"})
    ks: float = dataclasses.field(
        default=1396.0, metadata={"unit": "N/m", "doc": "suspension spring stiffness"}
    )
    kt: float = dataclasses.field(
        default=12270.0, metadata={"unit": "N/m", "doc": "tyre stiffness"}
    )
    k0: float = dataclasses.field(
        default=170.4, metadata={"unit": "N/m", "doc": "damper passive stiffness"}
    )
    c0: float = dataclasses.field(
        default=68.83, metadata={"unit": "N*s/m", "doc": "damper passive damping"}
    )
    k1: float = dataclasses.field(
        default=218.16, metadata={"unit": "1/m", "doc": "ER hysteresis deflection gain"}
    )
    c1: float = dataclasses.field(
        default=21.0, metadata={"unit": "s/m", "doc": "ER hysteresis velocity gain"}
    )
    fc: float = dataclasses.field(
        default=28.07, metadata={"unit": "N", "doc": "ER force at full duty cycle"}
    )
    tau: float = dataclasses.field(
        default=0.043, metadata={"unit": "s", "doc": "ER force time constant"}
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(
                    f"parameter {f.name!r}: expected a number in {f.metadata['unit']}, "
                    f"got {value!r}"
                )
            if not math.isfinite(value) or value <= 0.0:
                raise ParameterError(
                    f"parameter {f.name!r} = {value!r} {f.metadata['unit']}: "
                    f"{f.metadata['doc']} must be finite and > 0"
                )
            object.__setattr__(self, f.name, float(value))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], *, source: str = "parameters") -> Parameters:
        """Build from a mapping of names to values; unknown names are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ParameterError(
                f"{source}: unknown parameter {unknown[0]!r} (expected one of "
                f"{', '.join(sorted(known))})"
            )
        try:
            return cls(**dict(values))
        except ParameterError as err:
            raise ParameterError(f"{source}: {err}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> Parameters:
        """Load ``[parameters]`` (or a flat table) from a TOML file; missing ones keep Table 1.

        A ``[damper]`` table (``damper-gateway identify``'s) is allowed beside them:
        :class:`ParameterFile` keeps it."""
        return ParameterFile.read(path).parameters

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    def replace(self, **changes: float) -> Parameters:
        return dataclasses.replace(self, **changes)

    @staticmethod
    def units() -> dict[str, str]:
        return {f.name: f.metadata["unit"] for f in dataclasses.fields(Parameters)}


#: the damper models a ``[damper]`` table may name (:mod:`gateway.damper.models`)
DAMPER_MODELS = ("paper", "bouc-wen", "spencer")


@dataclass(frozen=True)
class ParameterFile:
    """A parameter file: ``[parameters]`` (or a flat table) and, from ``identify``, the
    ``[damper]`` table: ``model`` (one of :data:`DAMPER_MODELS`), a sub-table of
    coefficients per fitted model, and the validation residual (``model_error_rms_n``,
    ``model_error_psd``: one-sided, N²/Hz)."""

    parameters: Parameters
    damper: dict[str, Any] | None = None
    source: str = "parameters"

    @classmethod
    def read(cls, path: str | Path) -> ParameterFile:
        data = read_toml(path, ParameterError, "parameters")
        damper = data.get("damper")
        table = data.get("parameters", {k: v for k, v in data.items() if k != "damper"})
        if not isinstance(table, dict):
            raise ParameterError(f"{path}: [parameters] must be a table")
        if damper is not None:
            damper = _check_damper(damper, str(path))
        return cls(Parameters.from_mapping(table, source=str(path)), damper, str(path))

    @property
    def model_error_psd(self) -> float | None:
        """The identified model's force-error PSD (N²/Hz), None without an identification."""
        return None if self.damper is None else self.damper.get("model_error_psd")


def _check_damper(damper: Any, source: str) -> dict[str, Any]:
    """The ``[damper]`` table's structure: a known model, numbers finite (and ≥ 0 where
    they are a residual's figures)."""
    if not isinstance(damper, dict):
        raise ParameterError(f"{source}: [damper] must be a table")
    model = damper.get("model", "paper")
    if model not in DAMPER_MODELS:
        raise ParameterError(
            f"{source}: [damper] model = {model!r}: expected one of {', '.join(DAMPER_MODELS)}"
        )
    for key in ("model_error_rms_n", "model_error_psd"):
        value = damper.get(key)
        if value is not None and (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or value < 0
        ):
            raise ParameterError(f"{source}: [damper] {key} = {value!r}: expected a number ≥ 0")
    if model != "paper" and not isinstance(damper.get(model), dict):
        raise ParameterError(f"{source}: [damper] model = {model!r} but no [damper.{model}] table")
    return {**damper, "model": model}


#: Table 2 of the paper: relative uncertainty of each parameter (ms ±50 %, others ±20 %).
UNCERTAINTY: dict[str, float] = {
    "ms": 0.5,
    "mus": 0.2,
    "ks": 0.2,
    "kt": 0.2,
    "k0": 0.2,
    "c0": 0.2,
    "k1": 0.2,
    "c1": 0.2,
    "fc": 0.2,
    "tau": 0.2,
}


class QuarterCar:
    """Continuous-time matrices and right-hand side of the quarter car for given parameters.

    ``ẋ = A x + B Φ(x, u) + D1 [żr, n]``, ``y = C x + D2 [żr, n]``, ``Φ = u·tanh(Γ x)``,
    ``Fd = H x``. ``E = D1[:, :1]`` is the road-velocity input alone.
    """

    def __init__(self, params: Parameters | None = None) -> None:
        self.params = p = params if params is not None else Parameters()
        ms, mus = p.ms, p.mus
        self.A = np.array(
            [
                [0.0, 1.0, 0.0, -1.0, 0.0],
                [-(p.ks + p.k0) / ms, -p.c0 / ms, 0.0, p.c0 / ms, -1.0 / ms],
                [0.0, 0.0, 0.0, 1.0, 0.0],
                [(p.ks + p.k0) / mus, p.c0 / mus, -p.kt / mus, -p.c0 / mus, 1.0 / mus],
                [0.0, 0.0, 0.0, 0.0, -1.0 / p.tau],
            ]
        )
        self.B = np.array([[0.0], [0.0], [0.0], [0.0], [p.fc / p.tau]])
        self.C = self.A[[1, 3], :].copy()
        self.D1 = np.array([[0.0, 0.0], [0.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
        self.D2 = np.array([[0.0, 0.01], [0.0, 0.01]])
        self.E = self.D1[:, :1].copy()
        self.Gamma = np.array([[p.k1, p.c1, 0.0, -p.c1, 0.0]])
        self.H = np.array([[p.k0, p.c0, 0.0, -p.c0, 1.0]])

    def phi(self, x: np.ndarray, u: float) -> float:
        """Φ(x, u) = u·tanh(Γ x)."""
        return u * math.tanh(float(self.Gamma[0] @ x))

    def force(self, x: np.ndarray) -> FloatArray:
        """Damper force Fd = H x (N), for one state or an (n, 5) array of states."""
        return cast(FloatArray, np.asarray(x) @ self.H[0])

    def rhs(self, x: np.ndarray, u: float, road_velocity: float) -> FloatArray:
        """Nonlinear plant ẋ = A x + B u tanh(Γ x) + E żr."""
        return cast(
            FloatArray, self.A @ x + self.B[:, 0] * self.phi(x, u) + self.E[:, 0] * road_velocity
        )

    def accelerations(self, x: np.ndarray) -> FloatArray:
        """Noise-free measurements y = C x = [z̈s, z̈us] for states of shape (5,) or (n, 5)."""
        return cast(FloatArray, np.asarray(x) @ self.C.T)

    def discretize(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact zero-order-hold discretization: ``x⁺ = Ad x + Bd Φ + Ed żr`` over ``dt``.

        Exact for Φ and żr held constant over the step (matrix exponential).
        """
        return cast(
            tuple[np.ndarray, np.ndarray, np.ndarray],
            zoh(self.A, np.hstack([self.B, self.E]), dt, split=(1, 1)),
        )


@dataclass(frozen=True)
class EstimationModel:
    """The linear part an observer is designed on, with its disturbance inputs.

    ``ẋ = A x + B Φ + E w``, ``y = C x + v``, ``Φ = u·tanh(Γ x)``, ``Fd = H x``; the columns
    of ``E`` are named by ``input_names``. With a body-force state the quarter car gains
    ``x6 = d``, an unknown force on the sprung mass (load transfer from the other corners,
    unmodelled springs and friction, and the error of the nominal ms), a first-order
    Markov process ``ḋ = −ω_d d + w_d``; it enters ``ẋ2`` and ``z̈s`` as ``d / ms``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    E: np.ndarray
    Gamma: np.ndarray
    H: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @property
    def nstates(self) -> int:
        return cast(int, self.A.shape[0])

    def discretize(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ZOH: ``x⁺ = Ad x + Bd Φ + Ed w`` for Φ and w held over ``dt``."""
        return cast(
            tuple[np.ndarray, np.ndarray, np.ndarray],
            zoh(self.A, np.hstack([self.B, self.E]), dt, split=(1, self.E.shape[1])),
        )


@dataclass(frozen=True)
class SensorDynamics:
    """What the accelerometers do to the true accelerations, the same on both axes.

    ``cutoff_hz`` (None: no low-pass) with ``order``: an analog Butterworth low-pass;
    ``delay_s``: a transport delay, modelled by its first-order Padé all-pass
    ``(1 − s·d/2)/(1 + s·d/2)``. The ideal sensor is ``SensorDynamics()``.
    """

    cutoff_hz: float | None = None
    order: int = 1
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        if self.cutoff_hz is not None and not (
            math.isfinite(self.cutoff_hz) and self.cutoff_hz > 0
        ):
            raise ParameterError(f"sensor cutoff_hz = {self.cutoff_hz!r}: expected > 0 (or none)")
        if (
            isinstance(self.order, bool)
            or not isinstance(self.order, int)
            or not 1 <= self.order <= 4
        ):
            raise ParameterError(f"sensor order = {self.order!r}: expected 1 … 4")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 0.02):
            raise ParameterError(f"sensor delay_s = {self.delay_s!r}: expected 0 … 0.02 s")

    @property
    def ideal(self) -> bool:
        return self.cutoff_hz is None and self.delay_s == 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"cutoff_hz": self.cutoff_hz, "order": self.order, "delay_s": self.delay_s}

    @classmethod
    def from_mapping(
        cls, values: Mapping[str, Any] | None, *, source: str = "sensor"
    ) -> SensorDynamics:
        values = dict(values or {})
        unknown = sorted(set(values) - {"cutoff_hz", "order", "delay_s"})
        if unknown:
            raise ParameterError(
                f"{source}: unknown sensor key {unknown[0]!r} (expected cutoff_hz, order, delay_s)"
            )
        try:
            cutoff = values.get("cutoff_hz")
            return cls(
                None if cutoff is None else float(cutoff),
                int(values.get("order", 1)),
                float(values.get("delay_s", 0.0)),
            )
        except (TypeError, ValueError) as err:
            raise ParameterError(f"{source}: sensor model: {err}") from None

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """SISO realization ``(Af, Bf, Cf, Df)`` of low-pass · delay (Af is 0×0 if ideal):
        the analog Butterworth poles ω_c·(−e^{iπ(2k−N−1)/(2N)}), gain ω_c^N, a first-order
        Padé delay, in controller canonical form (``scipy.signal``'s ``butter`` and
        ``zpk2ss``, without importing it: the runtime needs this to bridge gaps, and
        ``scipy.signal`` alone costs the daemon 0.4 s and 50 MB at start-up)."""
        z, p, k = np.zeros(0), np.zeros(0, complex), 1.0
        if self.cutoff_hz is not None:
            N, wc = self.order, 2 * math.pi * self.cutoff_hz
            p = wc * -np.exp(1j * np.pi * np.arange(-N + 1, N, 2) / (2 * N))
            k = wc**N
        if self.delay_s > 0:  # (1 − s·d/2)/(1 + s·d/2) = −(s − 2/d)/(s + 2/d)
            z, p, k = np.append(z, 2.0 / self.delay_s), np.append(p, -2.0 / self.delay_s), -k
        if len(p) == 0:
            return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[float(k)]])
        num = np.atleast_1d(k * np.poly(z)).real  # zeros are real here; poles in pairs
        den = np.poly(p).real
        num = np.concatenate([np.zeros(len(den) - len(num)), num]) / den[0]
        den = den / den[0]
        A = np.vstack([-den[1:][None, :], np.eye(len(den) - 2, len(den) - 1)])
        B = np.eye(len(den) - 1, 1)
        C = (num[1:] - num[0] * den[1:])[None, :]
        return A, B, C, np.array([[num[0]]])


#: State names of the estimated accelerometer offsets.
OFFSET_NAMES = ("sprung_accel_offset_mps2", "unsprung_accel_offset_mps2")


_Six = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _grow(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    E: np.ndarray,
    Gamma: np.ndarray,
    H: np.ndarray,
    k: int,
) -> _Six:
    """The model's matrices with ``k`` more states, zero in every new row and column."""
    n = A.shape[0]
    A2 = np.zeros((n + k, n + k))
    A2[:n, :n] = A

    def wider(m: np.ndarray) -> np.ndarray:
        return np.hstack([m, np.zeros((m.shape[0], k))])

    return (
        A2,
        np.vstack([B, np.zeros((k, B.shape[1]))]),
        wider(C),
        np.vstack([E, np.zeros((k, E.shape[1]))]),
        wider(Gamma),
        wider(H),
    )


def estimation_model(
    model: QuarterCar,
    body_force_bandwidth: float | None = None,
    *,
    offsets: bool = False,
    sensor: SensorDynamics | None = None,
) -> EstimationModel:
    """The quarter car with road velocity and ER-force error inputs, optionally extended by

    * the body-force state of bandwidth ``body_force_bandwidth`` (rad/s);
    * the sensor model ``sensor`` on both accelerometers: states ``s``, ``ṡ = Af s + Bf C x``,
      measured ``Cf s + Df C x``;
    * with ``offsets``, one offset per accelerometer, a random walk ``ḃ = w_b`` added to
      its measurement: ``y = Cf s + Df C x + b`` (``y = C x + b`` for an ideal sensor).

    The offsets are observable with the body force present: a bounded motion has zero mean
    acceleration (the matrix of the mechanical states is invertible), so the only
    constant measurement the model can explain is the offset itself.
    """
    e_er = np.zeros((NSTATES, 1))
    e_er[4, 0] = 1.0
    A, B, C = model.A, model.B, model.C
    E = np.hstack([model.E, e_er])
    Gamma, H = model.Gamma, model.H
    names: tuple[str, ...] = STATE_NAMES
    inputs: tuple[str, ...] = ("road_velocity", "er_force_rate_error")

    if body_force_bandwidth is not None:
        A, B, C, E, Gamma, H = _grow(A, B, C, E, Gamma, H, 1)
        A[1, 5] = 1.0 / model.params.ms
        A[5, 5] = -body_force_bandwidth
        C[0, 5] = 1.0 / model.params.ms
        E = np.hstack([E, np.zeros((E.shape[0], 1))])
        E[5, -1] = 1.0
        names, inputs = (*names, "body_force_n"), (*inputs, "body_force_rate")
    if sensor is not None and not sensor.ideal:
        Af, Bf, Cf, Df = sensor.state_space()
        k = Af.shape[0]
        n = A.shape[0]
        Cx = C.copy()  # the true accelerations
        A, B, C, E, Gamma, H = _grow(A, B, C, E, Gamma, H, 2 * k)
        C = np.zeros((NOUTPUTS, n + 2 * k))
        for i in range(NOUTPUTS):
            s = slice(n + i * k, n + (i + 1) * k)
            A[s, s] = Af
            A[s, :n] = Bf @ Cx[i : i + 1]
            C[i, s] = Cf[0]
            C[i, :n] = Df[0, 0] * Cx[i]
        names = (
            *names,
            *(f"sensor_{axis}_{j}" for axis in ("sprung", "unsprung") for j in range(k)),
        )
    if offsets:
        n = A.shape[0]
        A, B, C, E, Gamma, H = _grow(A, B, C, E, Gamma, H, NOUTPUTS)
        C[:, n:] = np.eye(NOUTPUTS)
        E = np.hstack([E, np.zeros((E.shape[0], NOUTPUTS))])
        E[n:, -NOUTPUTS:] = np.eye(NOUTPUTS)
        names, inputs = (
            (*names, *OFFSET_NAMES),
            (*inputs, "sprung_offset_rate", "unsprung_offset_rate"),
        )
    return EstimationModel(A, B, C, E, Gamma, H, names, inputs)


def zoh(
    A: np.ndarray, B: np.ndarray, dt: float, split: tuple[int, ...] | None = None
) -> tuple[np.ndarray, ...]:
    """Zero-order-hold discretization of ``ẋ = A x + B w``: returns ``Ad`` and ``Bd``.

    Uses the augmented matrix exponential ``expm([[A, B], [0, 0]]·dt)``; with ``split``
    the columns of ``Bd`` are returned as separate blocks of the given widths.
    """
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    Md = scipy.linalg.expm(M * dt)
    Ad, Bd = Md[:n, :n], Md[:n, n:]
    if split is None:
        return Ad, Bd
    blocks, start = [], 0
    for width in split:
        blocks.append(Bd[:, start : start + width])
        start += width
    return (Ad, *blocks)
