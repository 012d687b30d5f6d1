"""Discrete-time damper-force observer: the observer file and the runtime that runs it.

Every observer, whatever method designed it, runs in one predict–correct form at the
sample time T of its file (``docs/observer-file.md``)::

    correct   x̂ₖ    = x̂ₖ⁻ + M (yₖ − C x̂ₖ⁻)
    output    F̂ₖ    = H x̂ₖ
    predict   x̂ₖ₊₁⁻ = F x̂ₖ + G yₖ + B_Φ uₖ tanh(Γ x̂ₖ)

A filter designed in discrete time has ``F = Ad``, ``B_Φ = Bd`` (exact ZOH of the plant) and
``G = 0``; a continuous-time observer ``x̂̇ = A x̂ + L (y − C x̂) + B Φ`` is run through the
exact ZOH discretization of its own dynamics (``M = 0``, ``F = e^{(A−LC)T}``, ``G`` and
``B_Φ`` its input integrals), so both are compared on the same footing.

State (:meth:`Observer.snapshot`, :meth:`Observer.restore`): everything the observer carries
from one sample to the next, every member of an adaptation bank included, as one
:class:`ObserverState`; the loop undoes steps and re-steps late frames with it and never
touches the observer's arrays. A gain other than M for one sample (the gain switched on
loss, ``gateway.observer.bridging``): ``step(…, gain=K)``, ``K`` one per member.

Arithmetic (``gateway.observer.kernel``): every gain, one or a bank's, steps in one state array, a
row per member, through a compiled kernel (numba) or the numpy reference; ``kernel=`` (or
``$DAMPER_GATEWAY_KERNEL``) chooses, both are deterministic and agree to rounding.

Health (:meth:`Observer.health`): the normalized innovation squared
``NISₖ = νₖᵀ S⁻¹ νₖ`` (``νₖ = yₖ − C x̂ₖ⁻``, S the design's innovation covariance, so
E NIS = 2 when the data fit the design), exponentially averaged over ``NIS_TIME_S``; the
estimated accelerometer offsets; the model parameters in use and the adaptation's state.
"""

from __future__ import annotations

import hashlib
import json
import math
import weakref
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import ObserverFileError
from gateway.model import (
    NOUTPUTS,
    NSTATES,
    OFFSET_NAMES,
    STATE_NAMES,
    EstimationModel,
    Parameters,
    QuarterCar,
    SensorDynamics,
    zoh,
)
from gateway.observer import asymmetry as _asymmetry
from gateway.observer import kernel as _kernel
from gateway.util.fsutil import atomic_write_text

FORMAT = "damper-gateway-observer"
VERSION = 2
READABLE_VERSIONS = (1, 2)
#: Time constant of the exponential average of the normalized innovation squared.
NIS_TIME_S = 0.5
#: Duty-cycle grid on which the load-time stability check evaluates the error dynamics.
STABILITY_GRID = 21
#: Adaptation states reported by :meth:`Observer.health`.
ADAPTATION_STATES = ("off", "adapting", "converged", "frozen")


def _shapes(n: int) -> dict[str, tuple[int, int]]:
    """Matrix shapes of an observer with n states (the 5 of the model, maybe more)."""
    return {
        "F": (n, n),
        "G": (n, NOUTPUTS),
        "B_phi": (n, 1),
        "M": (n, NOUTPUTS),
        "C": (NOUTPUTS, n),
        "Gamma": (1, n),
        "H": (1, n),
    }


#: Optional matrices (version 2): the design's prior innovation covariance, for the NIS.
_OPTIONAL_SHAPES = {"S": (NOUTPUTS, NOUTPUTS)}


def _non_finite(obj: Any, path: str) -> Iterator[str]:
    """Key paths (``matrices.F[2][3]``) of every NaN or infinite number in a JSON value."""
    if isinstance(obj, float):
        if not math.isfinite(obj):
            yield path
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _non_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _non_finite(v, f"{path}[{i}]")


def error_dynamics(matrices: dict[str, np.ndarray], theta: float) -> np.ndarray:
    """The observer's homogeneous dynamics at one sector value θ = u·tanh′ ∈ [0, u_max]:
    ``x̂ₖ₊₁⁻ = (F + θ B_Φ Γ)(I − M C) x̂ₖ⁻ + …``, the error dynamics of every method."""
    n = matrices["F"].shape[0]
    return (matrices["F"] + theta * matrices["B_phi"] @ matrices["Gamma"]) @ (
        np.eye(n) - matrices["M"] @ matrices["C"]
    )


def stability_margin(matrices: dict[str, np.ndarray], u_max: float) -> tuple[float, float]:
    """Largest spectral radius of :func:`error_dynamics` over a grid of θ ∈ [0, u_max],
    and the θ where it occurs."""
    worst, where = 0.0, 0.0
    for theta in np.linspace(0.0, u_max, STABILITY_GRID if u_max > 0 else 1):
        rho = float(np.max(np.abs(np.linalg.eigvals(error_dynamics(matrices, float(theta))))))
        if rho > worst:
            worst, where = rho, float(theta)
    return worst, where


#: A bank with sensor hypotheses changes hypothesis only when the new one's noise floor is
#: nearer (in log) to the probe's than the current one's by this much.
SENSOR_HYSTERESIS = math.log(1.25)
#: … and not before this many samples after a reset (the probe's average is that young).
PROBE_MIN_SAMPLES = 250
#: … nor while the probe's average is above this many times the highest level (after lost
#: samples, which it bridges by extrapolating the measurement: a spike, not a noise floor).
PROBE_MAX_RATIO = 20.0
#: The probe restarts (zero state, NIS 2) when a state exceeds this many times its scale
#: (|y| in m/s²): an extrapolation over lost samples, not a measurement.
PROBE_RESTART = 1e3
#: Adaptation modes a file may hold, and the settings of mode "bank" with their defaults.
ADAPTATION_MODES = ("off", "bank")
BANK_DEFAULTS = {
    "nis_time_s": 1.0,
    "switch_ratio": 0.2,
    "decide_every": 50,
    "settle_s": 2.0,
    "excitation_min_mps2": 0.2,
}
#: Settings of mode "bank" read from the file's ``adaptation`` when present (files designed
#: before them take these): after ``switch_window_s`` of excited road a member takes over
#: from a nominal one only below ``switch_ratio_settled`` of the current one's NIS, and one
#: off the nominal parameters from another such below ``switch_ratio_off_nominal``.
BANK_SWITCH_DEFAULTS = {
    "switch_window_s": 1.2,
    "switch_ratio_settled": 0.1,
    "switch_ratio_off_nominal": 0.35,
}


def _check_floors_held(source: str, member_sensor: list[int], floors: int) -> None:
    """Every sensor hypothesis (noise floor) held by a member, else ObserverFileError: the
    probe could choose a hypothesis with nothing to switch to."""
    lacking = [h for h in range(floors) if h not in member_sensor]
    if lacking:
        raise ObserverFileError(
            f"{source}: adaptation.noise_floor[{lacking[0]}]: no member has this sensor "
            "hypothesis (member_sensor)"
        )


def _frozen_nis(source: str, nis_time_s: Any) -> str:
    return (
        f"{source}: adaptation.nis_time_s = {nis_time_s!r}: the NIS average would never move "
        "(α = T / nis_time_s rounds 1 − α to 1)"
    )


def _read_members(
    adaptation: dict[str, Any],
    n: int,
    shapes: dict[str, tuple[int, int]],
    source: str,
    rate_hz: float,
) -> list[tuple[Parameters, dict[str, np.ndarray]]]:
    mode = adaptation.get("mode", "off")
    if mode not in ADAPTATION_MODES:
        raise ObserverFileError(
            f"{source}: adaptation.mode = {mode!r}: expected one of {', '.join(ADAPTATION_MODES)}"
        )
    if mode == "off":
        return []
    raw = adaptation.get("members")
    if not isinstance(raw, list) or not raw:
        raise ObserverFileError(f"{source}: adaptation.members: expected a non-empty list")
    for key, default in {**BANK_DEFAULTS, **BANK_SWITCH_DEFAULTS}.items():
        value = adaptation.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0:
            raise ObserverFileError(f"{source}: adaptation.{key} = {value!r}: expected > 0")
        if key.startswith("switch_ratio") and value > 1:  # a ratio above 1 would chatter
            raise ObserverFileError(
                f"{source}: adaptation.{key} = {value!r}: expected a ratio in (0, 1]"
            )
    sensors = adaptation.get("member_sensor")
    if sensors is not None:  # the noise probe's level divides by 1 − (1 − α)^age
        nis_time_s = adaptation.get("nis_time_s", BANK_DEFAULTS["nis_time_s"])
        if 1.0 - min(1.0, (1.0 / rate_hz) / float(nis_time_s)) == 1.0:
            raise ObserverFileError(_frozen_nis(source, nis_time_s))
        floors = adaptation.get("noise_floor")
        if (
            not isinstance(sensors, list)
            or len(sensors) != len(raw)
            or not isinstance(floors, list)
            or not all(isinstance(v, (int, float)) and v > 0 for v in floors)
            or not all(isinstance(v, int) and -1 <= v < len(floors) for v in sensors)
            or sensors.count(-1) != 1
            or sensors.index(-1) != adaptation.get("probe")
        ):
            raise ObserverFileError(
                f"{source}: adaptation.member_sensor, noise_floor, probe: expected one sensor "
                "index per member (−1 the probe, at index probe) and a noise floor > 0 each"
            )
        _check_floors_held(source, sensors, len(floors))
    members = []
    for i, m in enumerate(raw):
        where = f"{source}: adaptation.members[{i}]"
        params = Parameters.from_mapping(m["parameters"], source=where)
        mats = {}
        for name, shape in {**shapes, "S": (NOUTPUTS, NOUTPUTS)}.items():
            a = np.asarray(m["matrices"][name], dtype=float)
            if a.shape != shape:
                raise ObserverFileError(
                    f"{where}.matrices.{name}: expected shape {shape} but found {a.shape}"
                )
            mats[name] = a
        members.append((params, mats))
    return members


def default_observer_path() -> Path:
    """The observer file shipped with the package (designed at 1 kHz)."""
    return Path(str(resources.files("gateway.data").joinpath("observer.json")))


def _canonical(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


@dataclass
class ObserverFile:
    """The contents of an observer file: everything the runtime needs, nothing of cvxpy."""

    method: str
    sample_rate_hz: float
    parameters: Parameters
    matrices: dict[str, np.ndarray]
    certificate: dict[str, Any] = field(default_factory=dict)
    design: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    state_names: tuple[str, ...] = STATE_NAMES
    x0: np.ndarray | None = None
    sensor: SensorDynamics = field(default_factory=SensorDynamics)  #: the sensor designed for
    adaptation: dict[str, Any] = field(default_factory=lambda: {"mode": "off"})
    #: mode "bank": the certified gains over the parameter grid, (parameters, matrices) each
    members: list[tuple[Parameters, dict[str, np.ndarray]]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.x0 is None:
            self.x0 = np.zeros(len(self.state_names))

    @property
    def offset_states(self) -> tuple[int, ...]:
        """Indices of the accelerometer-offset states (empty when the file has none)."""
        return tuple(self.state_names.index(n) for n in OFFSET_NAMES if n in self.state_names)

    @property
    def u_max(self) -> float:
        """Upper end of the certified duty-cycle range (0 for an uncertified file)."""
        u_range = self.certificate.get("u_range")
        return float(u_range[1]) if u_range else 0.0

    @property
    def nstates(self) -> int:
        return len(self.state_names)

    @property
    def sample_time_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    def to_dict(self) -> dict[str, Any]:
        body: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "method": self.method,
            "description": self.description,
            "sample_rate_hz": float(self.sample_rate_hz),
            "parameters": self.parameters.as_dict(),
            "state_names": list(self.state_names),
            "matrices": {k: np.asarray(v, float).tolist() for k, v in self.matrices.items()},
            "x0": [float(v) for v in (np.zeros(self.nstates) if self.x0 is None else self.x0)],
            "certificate": self.certificate,
            "design": self.design,
            "sensor": self.sensor.as_dict(),
            "adaptation": self._adaptation_dict(),
        }
        body["sha256"] = hashlib.sha256(_canonical(body)).hexdigest()
        return body

    def _adaptation_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.adaptation.items() if k != "members"}
        if self.members:
            out["members"] = [
                {
                    "parameters": p.as_dict(),
                    "matrices": {k: np.asarray(v, float).tolist() for k, v in m.items()},
                }
                for p, m in self.members
            ]
        return out

    @property
    def sha256(self) -> str:
        return self.to_dict()["sha256"]

    def save(self, path: str | Path) -> Path:
        """Write atomically (temporary file + rename): never a half-written observer file."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n"
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            return atomic_write_text(path, text)
        except OSError as err:
            raise ObserverFileError(f"{path}: cannot write observer file: {err.strerror}") from None

    @classmethod
    def from_dict(cls, data: Any, *, source: str = "observer file") -> ObserverFile:
        """Check and read a parsed observer file: format and version, no NaN or infinity
        anywhere, the content hash, shapes, and the stability of the error dynamics over
        the certified duty-cycle range (an unstable file is refused even with a valid hash)."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ObserverFileError(
                f'{source}: not a damper-gateway observer file (expected "format": "{FORMAT}")'
            )
        if data.get("version") not in READABLE_VERSIONS:
            raise ObserverFileError(
                f"{source}: format version {data.get('version')!r} is not "
                f"supported (this damper-gateway reads versions "
                f"{', '.join(map(str, READABLE_VERSIONS))})"
            )
        bad = next(_non_finite(data, ""), None)
        if bad is not None:
            raise ObserverFileError(f"{source}: {bad} is not a finite number (NaN or infinity)")
        body = {k: v for k, v in data.items() if k != "sha256"}
        digest = hashlib.sha256(_canonical(body)).hexdigest()
        if data.get("sha256") != digest:
            raise ObserverFileError(
                f"{source}: content hash mismatch "
                f"(sha256 {data.get('sha256')!r} "
                f"in the file, {digest} computed): edited after design?"
            )
        try:
            rate = float(data["sample_rate_hz"])
            if not (math.isfinite(rate) and rate > 0):
                raise ObserverFileError(f"{source}: sample_rate_hz = {rate!r}: expected > 0")
            names = tuple(str(v) for v in data.get("state_names", STATE_NAMES))
            if len(names) < NSTATES or names[:NSTATES] != STATE_NAMES:
                raise ObserverFileError(
                    f"{source}: state_names must start with {', '.join(STATE_NAMES)}"
                )
            matrices = {}
            shapes = _shapes(len(names))
            optional = {k: v for k, v in _OPTIONAL_SHAPES.items() if k in data["matrices"]}
            for name, shape in {**shapes, **optional}.items():
                m = np.asarray(data["matrices"][name], dtype=float)
                if m.shape != shape:
                    raise ObserverFileError(
                        f"{source}: matrices.{name}: expected shape {shape} but found {m.shape}"
                    )
                matrices[name] = m
            if "S" in matrices and not np.all(
                np.linalg.eigvalsh((matrices["S"] + matrices["S"].T) / 2) > 0
            ):
                raise ObserverFileError(
                    f"{source}: matrices.S (innovation covariance) is not positive definite"
                )
            x0 = np.asarray(data.get("x0", [0.0] * len(names)), dtype=float)
            if x0.shape != (len(names),):
                raise ObserverFileError(
                    f"{source}: x0: expected {len(names)} values, found {x0.size}"
                )
            sensor = SensorDynamics.from_mapping(data.get("sensor"), source=f"{source}: sensor")
            adaptation = dict(data.get("adaptation") or {"mode": "off"})
            members = _read_members(adaptation, len(names), shapes, source, rate)
            _asymmetry.settings_of(adaptation, source)
            observer_file = cls(
                method=str(data["method"]),
                sample_rate_hz=rate,
                parameters=Parameters.from_mapping(data["parameters"], source=source),
                matrices=matrices,
                certificate=dict(data.get("certificate") or {}),
                design=dict(data.get("design") or {}),
                description=str(data.get("description", "")),
                state_names=names,
                x0=x0,
                sensor=sensor,
                adaptation={k: v for k, v in adaptation.items() if k != "members"},
                members=members,
            )
        except KeyError as err:
            raise ObserverFileError(f"{source}: missing key {err.args[0]!r}") from None
        except (TypeError, ValueError) as err:
            if isinstance(err, ObserverFileError):
                raise
            raise ObserverFileError(f"{source}: malformed: {err}") from None
        for i, mats in enumerate([observer_file.matrices] + [m for _, m in observer_file.members]):
            rho, theta = stability_margin(mats, observer_file.u_max)
            if not rho < 1.0:
                where = "" if i == 0 else f" of adaptation member {i - 1}"
                raise ObserverFileError(
                    f"{source}: unstable error dynamics{where}: spectral radius {rho:.6g} >= 1 "
                    f"at θ = {theta:g} (certified duty-cycle range [0, {observer_file.u_max:g}]); "
                    "refusing to run it"
                )
        return observer_file

    @classmethod
    def load(cls, path: str | Path | None = None) -> ObserverFile:
        """Read and check an observer file (the shipped default when ``path`` is None)."""
        path = default_observer_path() if path is None else Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as err:
            raise ObserverFileError(f"{path}: cannot read observer file: {err.strerror}") from None
        except json.JSONDecodeError as err:
            raise ObserverFileError(f"{path}: not JSON: {err.msg} at line {err.lineno}") from None
        return cls.from_dict(data, source=str(path))


@dataclass(frozen=True)
class Health:
    """How far to trust the estimate now (:meth:`Observer.health`).

    ``nis``: normalized innovation squared ``νᵀ S⁻¹ ν``, exponentially averaged over
    ``NIS_TIME_S``; ≈ 2 when the measurements fit the design (two accelerometers), larger
    when they do not (a sensor fault, a plant or sensor the design did not expect).
    ``offsets_mps2``: estimated (sprung, unsprung) accelerometer offsets (0, 0 without
    offset states). ``parameters``: the model parameters in use (nominal, or adapted).
    ``adaptation``: one of ``ADAPTATION_STATES``.
    """

    nis: float
    offsets_mps2: tuple[float, float]
    parameters: dict[str, float]
    adaptation: str


class ObserverState:
    """Everything an :class:`Observer` carries between samples (:meth:`Observer.snapshot`).

    One copy of the kernel's state array (``gateway.observer.kernel``, a row per member) with views
    on it: with an adaptation bank of K members ``x_prior``, ``x`` (K, n), ``innovation``
    (K, 2), ``nis`` (K,) hold every member and ``bank`` the choice (selected member,
    excitation, samples, last switch, frozen, the sample the noise probe started at);
    without one K = 1 is dropped (``x`` (n,) …) and ``bank`` is None. It stays valid while
    the observer runs on (unless handed back to :meth:`Observer.snapshot` as ``into``);
    treat its arrays as read-only: :meth:`_replace` makes a changed copy (as a named
    tuple's).
    """

    __slots__ = ("asymmetry", "bank", "buffer", "samples")

    def __init__(
        self,
        buffer: np.ndarray,
        samples: int,
        bank: tuple[int, float, int, int, bool, int, int] | None = None,
        asymmetry: tuple[Any, ...] = (),
    ) -> None:
        self.buffer = buffer  #: the kernel's state array, copied
        self.samples = samples
        self.bank = bank
        self.asymmetry = asymmetry  #: the asymmetry estimator's (``gateway.observer.asymmetry``)

    def _cols(self, start: int, stop: int) -> np.ndarray:
        v = self.buffer[:, start:stop]
        return v if self.bank is not None else v[0]

    @property
    def _n(self) -> int:
        return _kernel.nstates(self.buffer)

    @property
    def x_prior(self) -> np.ndarray:
        return self._cols(0, self._n)

    @property
    def x(self) -> np.ndarray:
        return self._cols(self._n, 2 * self._n)

    @property
    def innovation(self) -> np.ndarray:
        return self._cols(2 * self._n, 2 * self._n + 2)

    @property
    def nis(self) -> Any:
        nis = self.buffer[:, 2 * self._n + 2]
        return nis if self.bank is not None else float(nis[0])

    def _replace(self, **changes: Any) -> ObserverState:
        """A copy with some fields changed (``x_prior``, ``x``, ``innovation``, ``nis``,
        ``samples``, ``bank``)."""
        buf, n = self.buffer.copy(), self._n
        K = buf.shape[0]
        for name, (a, b) in {
            "x_prior": (0, n),
            "x": (n, 2 * n),
            "innovation": (2 * n, 2 * n + 2),
            "nis": (2 * n + 2, 2 * n + 3),
        }.items():
            if name in changes:
                buf[:, a:b] = np.asarray(changes.pop(name), dtype=float).reshape(K, b - a)
        bank = changes.pop("bank", self.bank)
        if bank is not None:
            buf[0, _kernel.power_column(n)] = bank[1]  # the excitation lives in the array
        samples = changes.pop("samples", self.samples)
        if changes:
            raise TypeError(f"ObserverState has no field {next(iter(changes))!r}")
        return ObserverState(buf, samples, bank, self.asymmetry)


def _innovation_cov(observer_file: ObserverFile) -> np.ndarray:
    """The design's innovation covariance; for files without one, the sensor noise alone."""
    if "S" in observer_file.matrices:
        return observer_file.matrices["S"]
    noise = observer_file.design.get("noise_rms_mps2", (0.05, 0.05))
    return np.diag(np.asarray(noise, dtype=float) ** 2)


class Observer:
    """Runs an :class:`ObserverFile`: sample by sample with :meth:`step`, or over arrays.

    >>> obs = Observer(ObserverFile.load())
    >>> force = obs.step(sprung_accel, unsprung_accel, duty_cycle)   # doctest: +SKIP

    ``kernel``: the arithmetic (``gateway.observer.kernel``): ``"aot"`` compiled ahead of time,
    ``"numba"`` its JIT, ``"reference"`` numpy, ``"auto"`` (default, or
    ``$DAMPER_GATEWAY_KERNEL``) the first of these that can run.
    Every gain, a bank's members or the file's one, steps in one state array; a single gain
    is a bank of one.
    """

    #: the public, read-only results of the last sample (the selected member's with a bank),
    #: views on the kernel's state: ``x`` x̂ₖ, ``x_prior`` x̂ₖ₊₁⁻, ``innovation`` νₖ; they
    #: follow the observer (copy one to keep it); change them only through :meth:`step`,
    #: :meth:`skip`, :meth:`reset` and :meth:`restore`.
    x: np.ndarray
    x_prior: np.ndarray
    innovation: np.ndarray

    def __init__(self, observer_file: ObserverFile, *, kernel: str | None = None) -> None:
        self.file = observer_file
        m = observer_file.matrices
        self.F, self.G, self.B_phi, self.M = m["F"], m["G"], m["B_phi"][:, 0], m["M"]
        self.C, self.Gamma, self.H = m["C"], m["Gamma"][0], m["H"][0]
        self._x0 = np.zeros(observer_file.nstates) if observer_file.x0 is None else observer_file.x0
        self.samples = 0
        self._offsets = observer_file.offset_states
        self._bank: _Bank | None = _Bank(observer_file) if observer_file.members else None
        if self._bank is not None:
            mats = self._bank.matrices
            S_inv = [np.linalg.inv(mm["S"]) for mm in mats]
            alpha = alpha_exc = self._bank.alpha
        else:
            mats = [m]
            S_inv = [np.linalg.inv(_innovation_cov(observer_file))]
            alpha = min(1.0, observer_file.sample_time_s / NIS_TIME_S)
            alpha_exc = alpha
        choice = _kernel.select(kernel)
        self.kernel: str = choice.kernel.name  #: the arithmetic in use
        self._k = choice.kernel
        self._stacked = _kernel.stack(mats, S_inv, alpha, alpha_exc)
        self._P = _shared(self.kernel, choice.kernel.pack(self._stacked))
        self._K = len(mats)
        n = observer_file.nstates
        self._S = _kernel.new_state(self._K, np.asarray(self._x0, dtype=float))
        choice.kernel.refresh(self._P, self._S)
        self._bound = self._S[0, _kernel.bound_column(n) :][:1]  # max |x̂⁻|, kept by the kernel
        self._nogain = np.zeros((0, n, 2))
        self._step_k, self._skip_k = choice.kernel.step, choice.kernel.skip
        if self._bank is not None:
            compiled = self.kernel != _kernel.REFERENCE.name
            self._bank.attach(self._S, kernel=self.kernel if compiled else None)
        self._sel = self._bank.sel if self._bank is not None else 0
        #: the damper asymmetry identified online and added to F̂ (``gateway.observer.asymmetry``)
        self.asymmetry = _asymmetry.for_file(
            observer_file.parameters, observer_file.sample_time_s, observer_file.adaptation, "file"
        )
        self._select()

    @property
    def sample_time_s(self) -> float:
        return self.file.sample_time_s

    @property
    def members(self) -> list[tuple[Parameters, dict[str, np.ndarray]]]:
        """The (parameters, matrices) of every gain that runs, in the order of the gains
        :meth:`step` takes: the bank's members, or the file's own matrices alone."""
        if self._bank is not None:
            return list(zip(self._bank.parameters, self._bank.matrices, strict=True))
        return [(self.file.parameters, self.file.matrices)]

    @property
    def nis(self) -> float:
        """The selected member's exponentially averaged νᵀ S⁻¹ ν."""
        return float(self._S[self._sel, 2 * self.file.nstates + 2])

    @property
    def force_n(self) -> float:
        """The force estimate F̂ₖ = H x̂ₖ after the last sample (the selected member's H)."""
        return float(self._k.output(self._P, self._S, self._sel)) + self.asymmetry.correction()

    def innovation_for(self, sprung_accel: float, unsprung_accel: float) -> tuple[float, float]:
        """The innovation ``y − C x̂⁻`` this measurement would have (the selected member's),
        without taking it: a plausibility check before :meth:`step` (which takes exactly
        this ν; ``C x̂⁻`` is kept by the kernel, so this is a read)."""
        y0, y1 = self._yhat.tolist()
        return (sprung_accel - y0, unsprung_accel - y1)

    def bounded(self, limit: float) -> bool:
        """Every predicted state of every member finite and below ``limit`` in magnitude
        (NaN and infinity compare False): the divergence check. The prediction is computed
        from the estimate (x̂ₖ₊₁⁻ = F x̂ₖ + …), so a non-finite estimate shows in it too.
        (The kernel keeps max |x̂⁻|: a read.)"""
        return self._bound.item() < limit

    def snapshot(self, into: ObserverState | None = None) -> ObserverState:
        """The state after the last sample, for :meth:`restore`: one copy of the kernel's
        state array (into the buffer of ``into``, an earlier snapshot of this observer that
        is no longer needed, when given: no allocation)."""
        b = self._bank
        bank = (
            None
            if b is None
            else (
                b.sel,
                b.excitation,
                b.samples,
                b.last_switch,
                b.frozen,
                b._probe_start,
                b.excited,
            )
        )
        asym = self.asymmetry.state()
        if into is not None and into.buffer.shape == self._S.shape:
            np.copyto(into.buffer, self._S)
            into.samples, into.bank, into.asymmetry = self.samples, bank, asym
            return into
        return ObserverState(self._S.copy(), self.samples, bank, asym)

    def restore(self, state: ObserverState) -> None:
        """Go back to a :meth:`snapshot`: the next step continues from exactly there."""
        b = self._bank
        if (b is None) != (state.bank is None):
            raise ValueError(
                "restore: a bank observer's state given to a single-gain one"
                if b is None
                else "restore: the state is not of this observer's bank"
            )
        if state.buffer.shape != self._S.shape:
            raise ValueError("restore: the state is not of this observer's bank")
        np.copyto(self._S, state.buffer)
        self._k.refresh(self._P, self._S)  # ŷ and the bound, whatever _replace changed
        self.samples = state.samples
        self.asymmetry.set_state(state.asymmetry)
        if b is not None:
            (b.sel, _, b.samples, b.last_switch, b.frozen, b._probe_start, b.excited) = state.bank  # type: ignore[misc]
            if b.sel != self._sel:
                self._sel = b.sel
                self._select()

    def _select(self) -> None:
        """Bind the public views to the selected member's column."""
        n, k = self.file.nstates, self._sel
        S = self._S
        self.x_prior, self.x, self.innovation = S[k, :n], S[k, n : 2 * n], S[k, 2 * n : 2 * n + 2]
        self.asymmetry.bind(self.x)
        c = _kernel.yhat_column(n)
        self._yhat = S[k, c : c + 2]

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Restart from ``x0`` (the file's initial state when None)."""
        x0 = self._x0 if x0 is None else np.asarray(x0, dtype=float).reshape(self.file.nstates)
        _kernel.reset_state(self._S, np.asarray(x0, dtype=float))
        self._k.refresh(self._P, self._S)
        self.samples = 0
        self.asymmetry.reset()
        if self._bank is not None:
            self._bank.reset()
            self._sel = self._bank.sel
        self._select()

    def health(self) -> Health:
        """The trust indicators of the estimate after the last sample (see :class:`Health`)."""
        off = self._offsets
        offsets = (float(self.x[off[0]]), float(self.x[off[1]])) if len(off) == 2 else (0.0, 0.0)
        bank = self._bank
        if bank is None:
            return Health(
                nis=self.nis,
                offsets_mps2=offsets,
                parameters=self.file.parameters.as_dict(),
                adaptation="off",
            )
        return Health(
            nis=self.nis,
            offsets_mps2=offsets,
            parameters=bank.parameters[bank.sel].as_dict(),
            adaptation=bank.state(),
        )

    def _gain(self, gain: np.ndarray) -> np.ndarray:
        """A gain argument as the kernel takes it: (1 | K, n, 2), contiguous float64."""
        n = self.file.nstates
        g = np.ascontiguousarray(gain, dtype=float)
        if g.ndim == 2:
            g = g.reshape(1, n, 2)
        if g.ndim != 3 or g.shape[1:] != (n, 2) or g.shape[0] not in (1, self._K):
            raise ValueError(
                f"step: gain of shape {np.shape(gain)}: expected ({self._K}, {n}, 2) or ({n}, 2)"
            )
        return g

    def step(
        self,
        sprung_accel: float,
        unsprung_accel: float,
        duty_cycle: float,
        *,
        gain: np.ndarray | None = None,
    ) -> float:
        """Take one sample (m/s², m/s², 0..1); return the force estimate F̂ₖ (N) at that sample.

        ``gain``: correct this sample with ``K`` instead of the designed M (``x̂ₖ = x̂ₖ⁻ + K νₖ``),
        one (n, 2) gain per member of :attr:`members` stacked (K, n, 2), or one for all
        ((1, n, 2) or (n, 2)) — the gain switched on loss; the next sample is back on M.
        With a bank every member steps; the one whose innovations fit best (lowest
        averaged NIS) gives the estimate.
        """
        force: float = self._step_k(
            self._P,
            self._S,
            self._nogain if gain is None else self._gain(gain),
            sprung_accel,
            unsprung_accel,
            duty_cycle,
            self._sel,
        )
        return self.after_step(force, duty_cycle)

    def after_step(self, force: float, duty_cycle: float) -> float:
        """What follows the kernel's step in :meth:`step` (the loop's compiled path calls
        the kernel itself, then this): the sample counted, the bank's choice when due, the
        hooks on the new estimate (the asymmetry); returns F̂ₖ."""
        self.samples += 1
        b = self._bank
        if b is not None:
            b.samples += 1
            if b.samples % b.every == 0 and self._decide():
                force = self._k.output(self._P, self._S, self._sel)
        return self.asymmetry.step(force, duty_cycle)

    def _decide(self) -> bool:
        """The bank's choice, every ``decide_every`` samples; True if it changed."""
        b = self._bank
        assert b is not None
        b.decide()
        if b.restarted:
            b.restarted = False
            self._k.refresh(self._P, self._S)
        if b.sel == self._sel:
            return False
        self._sel = b.sel
        self._select()
        return True

    def skip(self, duty_cycle: float) -> None:
        """Bridge one missing sample: propagate the model with no measurement update."""
        self._skip_k(self._P, self._S, duty_cycle)
        b = self._bank
        if b is not None and b.probe >= 0 and b.restart_probe():
            self._k.refresh(self._P, self._S)
        self.asymmetry.skip(duty_cycle)

    def run(self, accel: np.ndarray, duty_cycle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimate over arrays: ``accel`` (n, 2), ``duty_cycle`` (n,) → force (n,) and states
        (n, nstates).

        Row k uses samples 0..k only, exactly as :meth:`step` called n times (bit for bit).
        """
        accel = np.ascontiguousarray(accel, dtype=float).reshape(-1, 2)
        duty_cycle = np.ascontiguousarray(duty_cycle, dtype=float).reshape(-1)
        if len(duty_cycle) != len(accel):
            raise ValueError(f"run: {len(accel)} accelerations but {len(duty_cycle)} duty cycles")
        N = len(accel)
        force = np.empty(N)
        states = np.empty((N, self.file.nstates))
        run, P, S, g = self._k.run, self._P, self._S, self._nogain
        b = self._bank
        if b is None:
            run(P, S, g, accel, duty_cycle, 0, force, states)
            self.samples += N
            return self.asymmetry.run(force, states, duty_cycle), states
        t = 0
        while t < N:  # up to the next decision, the selection fixed
            stop = min(N, t + b.every - b.samples % b.every)
            run(
                P, S, g, accel[t:stop], duty_cycle[t:stop], self._sel, force[t:stop], states[t:stop]
            )
            b.samples += stop - t
            self.samples += stop - t
            if b.samples % b.every == 0 and self._decide():
                force[stop - 1] = self._k.output(P, S, self._sel)
                states[stop - 1] = self.x
            t = stop
        return self.asymmetry.run(force, states, duty_cycle), states


class _Bank:
    """Certified gains over a parameter grid, all running; the estimate is the member whose
    averaged NIS is lowest (switching only when it is below ``switch_ratio`` of the current
    one's in the first ``switch_window_s`` of excited road, below ``switch_ratio_settled``
    after it to leave the nominal parameters: a wrong ms, c0 shows from the first
    excitation, a damper-model error the members absorb drifts there over seconds; below
    ``switch_ratio_off_nominal`` after it between two members off the nominal parameters: a
    first move off nominal, taken on the first seconds of road, is refined as the averages
    settle; decided
    every ``decide_every`` samples, and never while the measured acceleration power is below
    ``excitation_min_mps2``², "frozen"). Each member's error dynamics are
    certified on its own for every duty cycle; the choice only selects an output, so no
    sequence of choices can destabilise an estimate. The parameters stay on the grid, so
    inside the box it was designed over.

    The members' states live in the observer's kernel state (:meth:`attach`): ``nis`` (K,)
    and ``xp``, ``x``, ``nu`` (K, ·) are views on it, ``excitation`` a value in it. The
    choice (:meth:`decide`) is :meth:`_decide` in Python with the numpy reference kernel,
    the same rule compiled (:func:`_decide_rule`, one numba call) with a compiled one: the
    same choices and state, bit for bit."""

    def __init__(self, observer_file: ObserverFile) -> None:
        cfg = {**BANK_DEFAULTS, **BANK_SWITCH_DEFAULTS, **observer_file.adaptation}
        self.parameters = [p for p, _ in observer_file.members]
        # the nominal member runs the file's main matrices (the same gain, unless edited)
        #: sensor hypotheses (``design.hypotheses``): each member's sensor, −1 the probe
        self.member_sensor = np.asarray(
            cfg.get("member_sensor", [0] * len(self.parameters)), dtype=int
        )
        self.noise_floor = np.log(np.asarray(cfg.get("noise_floor", [1.0]), dtype=float))
        # the decision's plain-float forms: the log noise floors, and each sensor
        # hypothesis's members in rising order (the probe's −1 among them)
        self._floors: list[float] = self.noise_floor.tolist()
        #: above this probe average the probe reads lost samples, not a sensor's noise
        self._floor_max = PROBE_MAX_RATIO * math.exp(max(self._floors))
        self._group: dict[int, list[int]] = {}
        for k, h in enumerate(self.member_sensor.tolist()):
            self._group.setdefault(h, []).append(k)
        self._sensor: list[int] = self.member_sensor.tolist()
        self.probe = int(cfg.get("probe", -1))
        self._probe_start = 0  # the sample the probe last (re)started at
        #: a restart of the probe keeps its average and age (see :meth:`restart_probe`)
        self.keep_probe_average = False
        #: the probe's state scale: |C| of its states is 1 / scale
        self._probe_scale = (
            1.0 / float(np.abs(observer_file.members[self.probe][1]["C"]).max())
            if self.probe >= 0
            else 1.0
        )
        mats = [
            {**m, **observer_file.matrices}
            if p == observer_file.parameters and self.member_sensor[i] == 0
            else m
            for i, (p, m) in enumerate(observer_file.members)
        ]
        self.matrices = mats
        self.alpha = min(1.0, observer_file.sample_time_s / float(cfg["nis_time_s"]))
        self.ratio = float(cfg["switch_ratio"])
        self.every = int(cfg["decide_every"])
        #: after this many excited decisions the threshold is ``switch_ratio_settled``
        self.window = round(
            float(cfg["switch_window_s"]) * observer_file.sample_rate_hz / self.every
        )
        self.ratio_settled = min(self.ratio, float(cfg["switch_ratio_settled"]))
        #: after the window, between two members off the nominal parameters (never
        #: stricter than ``switch_ratio``)
        self.ratio_off_nominal = max(self.ratio, float(cfg["switch_ratio_off_nominal"]))
        self.settle = round(float(cfg["settle_s"]) * observer_file.sample_rate_hz)
        self.exc_min = float(cfg["excitation_min_mps2"]) ** 2
        nominal = [i for i, p in enumerate(self.parameters) if p == observer_file.parameters]
        self.start = nominal[0] if nominal else 0
        #: the members of the nominal parameters (each sensor's): only a move away from
        #: them needs ``switch_ratio_settled`` after the window
        self.at_nominal = [p == observer_file.parameters for p in self.parameters]
        # the compiled decision's constants (:func:`_decide_rule`)
        H, K, n = len(self._floors), len(self.parameters), observer_file.nstates
        counts = np.bincount(self.member_sensor + 1, minlength=H + 1)
        self._consts = np.array(
            [
                self.exc_min,
                PROBE_RESTART * self._probe_scale,
                self.alpha,
                self._floor_max,
                self.ratio,
                self.ratio_settled,
                self.ratio_off_nominal,
                *self._floors,
            ]
        )
        self._layout = np.concatenate(
            [
                [2 * n + 2, _kernel.power_column(n), self.probe, self.window, H, K],
                self.member_sensor,
                self.at_nominal,
                np.concatenate([[0], np.cumsum(counts)]),  # where each hypothesis's start
                np.argsort(self.member_sensor + 1, kind="stable"),  # its members, rising
            ]
        ).astype(np.int64)
        if self.probe >= 0:
            _check_floors_held("the observer", self._sensor, H)
            if 1.0 - self.alpha == 1.0:
                raise ObserverFileError(_frozen_nis("the observer", cfg["nis_time_s"]))
        #: the compiled form of :meth:`_decide` (:meth:`attach` with ``kernel``), or None
        self._rule: Any = None
        self.reset()

    def attach(self, S: np.ndarray, *, kernel: str | None = None) -> None:
        """Views on the kernel's state array (a row per member); ``kernel``: a compiled
        kernel's name, to decide through :func:`_decide_rule` compiled the same way (when it
        can run here), else through :meth:`_decide`."""
        n = _kernel.nstates(S)
        self._S = S
        self.xp, self.x, self.nu = S[:, :n], S[:, n : 2 * n], S[:, 2 * n : 2 * n + 2]
        self.nis = S[:, 2 * n + 2]
        self._power = (0, _kernel.power_column(n))
        self._rule = compiled_decision(kernel) if kernel is not None else None

    @property
    def excitation(self) -> float:
        """Measured acceleration power, exponentially averaged (the kernel updates it)."""
        return float(self._S[self._power])

    @excitation.setter
    def excitation(self, value: float) -> None:
        self._S[self._power] = value

    def reset(self) -> None:
        self._probe_start = 0
        self.restarted = False  # the probe restarted by _decide: the kernel refreshes it
        self.sel = self.start
        self.samples = 0
        self.last_switch = 0
        self.frozen = False
        self.excited = 0  # decisions taken on an excited road (not frozen)

    def restart_probe(self, on_gap: bool = True) -> bool:
        """Restart the noise probe (zero state, NIS 2) if lost samples made it grow (it
        extrapolates y over them): True if it did (the observer then refreshes the
        kernel's ŷ and bound). With ``keep_probe_average`` (set by the loss bridging,
        ``gateway.observer.bridging``, which leaves the samples refilling the probe's history out
        of its average) its state restarts on every lost sample (``on_gap``: a zero
        history, which cannot grow) and its average and age are kept."""
        pr = self.probe
        if pr < 0:
            return False
        if self.keep_probe_average:
            if not on_gap or not np.any(self.xp[pr]):
                return False
            self.xp[pr], self.x[pr] = 0.0, 0.0
            return True
        if np.abs(self.xp[pr]).max() < PROBE_RESTART * self._probe_scale:
            return False
        self.xp[pr], self.x[pr], self.nis[pr] = 0.0, 0.0, 2.0
        self._probe_start = self.samples
        return True

    def decide(self) -> None:
        """The choice (:meth:`_decide`), compiled when :meth:`attach` said so: the same
        choice and the same state (``sel``, ``last_switch``, ``excited``, ``frozen``,
        ``restarted``, the probe's start and row), in one call."""
        rule = self._rule
        if rule is None:
            self._decide()
            return
        (
            self.sel,
            self.last_switch,
            self.excited,
            self._probe_start,
            self.frozen,
            self.restarted,
        ) = rule(
            self._S,
            self._consts,
            self._layout,
            self.samples,
            self._probe_start,
            self.sel,
            self.excited,
            self.last_switch,
            self.restarted,
            self.keep_probe_average,
        )

    def _decide(self) -> None:
        """The choice, on plain floats (a list of K NIS values: a few µs, where numpy calls
        on (K,) arrays cost ten times that; the same comparisons, so the same choice)."""
        nis = self.nis.tolist()
        self.frozen = self.excitation < self.exc_min or not all(map(math.isfinite, nis))
        if self.frozen:
            return
        self.excited += 1
        pr = self.probe
        self.restarted = self.restart_probe(on_gap=False)
        if self.restarted:
            nis = self.nis.tolist()
        sensor, group = self._sensor, self._group
        start = min(self._probe_start, self.samples)
        if pr >= 0 and self.samples - start >= PROBE_MIN_SAMPLES:
            # the sensor hypothesis of nearest noise floor, then its best member; the probe's
            # average without its start value 2: (NIS − 2 β)/(1 − β), β = (1 − α)^samples
            beta = (1.0 - self.alpha) ** (self.samples - start)
            floor = (nis[pr] - 2.0 * beta) / (1.0 - beta)
            level, floors = math.log(max(floor, 1e-12)), self._floors
            dist = [abs(level - f) for f in floors]
            current = sensor[self.sel]
            hyp = min(range(len(dist)), key=dist.__getitem__)  # the first of the nearest
            # far above every level: the probe's prediction across lost samples, not noise
            known = floor < self._floor_max
            if known and hyp != current and dist[hyp] < dist[current] - SENSOR_HYSTERESIS:
                self.sel = min(group[hyp], key=nis.__getitem__)
                self.last_switch = self.samples
                return
        if pr >= 0:
            mine = sensor[self.sel]
            best = min(group[mine], key=nis.__getitem__)
        else:
            best = min(range(len(nis)), key=nis.__getitem__)
        ratio = self.ratio
        if self.excited > self.window:  # after the window: leave nominal only on a clear
            if self.at_nominal[self.sel]:  # advantage, refine an off-nominal choice sooner
                ratio = self.ratio_settled
            elif not self.at_nominal[best]:
                ratio = self.ratio_off_nominal
        if best != self.sel and nis[best] < ratio * nis[self.sel]:
            self.sel = best
            self.last_switch = self.samples

    def state(self) -> str:
        if self.frozen:
            return "frozen"
        return "adapting" if self.samples - self.last_switch < self.settle else "converged"


#: :func:`_decide_rule`'s constants (``_Bank._consts``): the floats, then the H log noise
#: floors; and the layout (``_Bank._layout``): these, then each member's sensor hypothesis
#: (K), whether it is at the nominal parameters (K), where the members of each hypothesis
#: h = −1 (the probe) … H − 1 start among the members rising by hypothesis (H + 2), those (K)
(
    _C_EXC_MIN,
    _C_RESTART,
    _C_ALPHA,
    _C_FLOOR_MAX,
    _C_RATIO,
    _C_RATIO_SETTLED,
    _C_RATIO_OFF_NOMINAL,
    _C_FLOORS,
) = range(8)
_L_NIS, _L_POWER, _L_PROBE, _L_WINDOW, _L_H, _L_K, _L_SENSOR = range(7)


def _first_smallest(S: Any, nis: int, L: Any, h: int) -> int:
    """``min(group[h], key=nis.__getitem__)``: the first member of hypothesis h (rising) of
    the smallest NIS (a later one only if smaller)."""
    starts = _L_SENSOR + 2 * L[_L_K]  # hypothesis h's members: L[starts + h + 1] onwards
    members = starts + L[_L_H] + 2
    first, stop = L[starts + h + 1], L[starts + h + 2]
    best = L[members + first]
    for i in range(first + 1, stop):
        k = L[members + i]
        if S[k, nis] < S[best, nis]:
            best = k
    return best


def _decide_rule(
    S: Any,
    C: Any,
    L: Any,
    samples: int,
    probe_start: int,
    sel: int,
    excited: int,
    last_switch: int,
    restarted: bool,
    keep: bool,
) -> tuple[int, int, int, int, bool, bool]:
    """:meth:`_Bank._decide` with its ``restart_probe(on_gap=False)``, comparison for
    comparison, for numba (:func:`compiled_decision`), on the kernel's state ``S`` (the
    probe's row restarted in place), the bank's constants ``C`` and layout ``L``, its state
    (``keep``: ``keep_probe_average``); returns ``(sel, last_switch, excited, probe_start,
    frozen, restarted)`` (``restarted`` as given when frozen, as there). Python's float
    ``** int`` is libm's pow (here ``** float``, not numba's multiplications); ``min(…,
    key=…)`` the first of the smallest (``<``); ``max(v, c)`` keeps v unless c > v."""
    K, H = L[_L_K], L[_L_H]
    nis, pr = L[_L_NIS], L[_L_PROBE]
    frozen = S[0, L[_L_POWER]] < C[_C_EXC_MIN]
    for k in range(K):
        if not math.isfinite(S[k, nis]):
            frozen = True
    if frozen:
        return sel, last_switch, excited, probe_start, True, restarted
    excited += 1
    restarted = False
    if pr >= 0 and not keep:
        n = (nis - 2) // 2
        for j in range(n):
            if not abs(S[pr, j]) < C[_C_RESTART]:  # max |x̂⁻| < bound fails (NaN too)
                restarted = True
        if restarted:
            for j in range(2 * n):
                S[pr, j] = 0.0
            S[pr, nis] = 2.0
            probe_start = samples
    start = probe_start if probe_start < samples else samples
    sensor = _L_SENSOR
    if pr >= 0 and samples - start >= PROBE_MIN_SAMPLES:
        beta = (1.0 - C[_C_ALPHA]) ** float(samples - start)
        floor = (S[pr, nis] - 2.0 * beta) / (1.0 - beta)
        v = floor
        if v < 1e-12:
            v = 1e-12
        level = math.log(v)
        hyp = 0
        d_hyp = abs(level - C[_C_FLOORS])
        for h in range(1, H):
            d = abs(level - C[_C_FLOORS + h])
            if d < d_hyp:
                hyp, d_hyp = h, d
        current = L[sensor + sel]
        d_current = abs(level - C[_C_FLOORS + (current if current >= 0 else current + H)])
        if floor < C[_C_FLOOR_MAX] and hyp != current and d_hyp < d_current - SENSOR_HYSTERESIS:
            return _FIRST_SMALLEST(S, nis, L, hyp), samples, excited, probe_start, False, restarted
    if pr >= 0:
        best = _FIRST_SMALLEST(S, nis, L, L[sensor + sel])
    else:
        best = 0
        for k in range(1, K):
            if S[k, nis] < S[best, nis]:
                best = k
    ratio = C[_C_RATIO]
    if excited > L[_L_WINDOW]:
        if L[sensor + K + sel] != 0:
            ratio = C[_C_RATIO_SETTLED]
        elif L[sensor + K + best] == 0:
            ratio = C[_C_RATIO_OFF_NOMINAL]
    if best != sel and S[best, nis] < ratio * S[sel, nis]:
        sel, last_switch = best, samples
    return sel, last_switch, excited, probe_start, False, restarted


_FIRST_SMALLEST: Any = _first_smallest  # numba's inlined form once compiled
_DECIDE: Any = None


def compiled_decision(kernel: str = "numba") -> Any:
    """:func:`_decide_rule` compiled: on the ``"aot"`` kernel the ahead-of-time module's
    (``gateway.observer.aot``, without numba; None if the module has none), else numba's JIT
    (``gateway.observer.kernel.jit``: one signature, cached on disk), once per process on first use
    (the first bank observer on a compiled kernel); None when numba cannot run here. One
    of the functions a compiled daemon runs."""
    global _DECIDE, _FIRST_SMALLEST
    if kernel == "aot":
        try:
            return getattr(_kernel.aot().module, "decide", None)
        except _kernel.KernelUnavailableError:
            return None
    if _DECIDE is None:
        try:
            numba = _kernel.numba_module()
        except _kernel.KernelUnavailableError:
            return None
        _FIRST_SMALLEST = numba.njit(inline="always", nogil=True, error_model="numpy")(
            _first_smallest
        )
        _DECIDE = _kernel.jit(decision_signature(numba), _decide_rule)
    return _DECIDE


def decision_signature(numba: Any) -> Any:
    """The numba signature of :func:`_decide_rule`."""
    f8, i8, b1 = numba.float64, numba.int64, numba.boolean
    return numba.types.Tuple((i8, i8, i8, i8, b1, b1))(
        f8[:, ::1], f8[::1], i8[::1], i8, i8, i8, i8, i8, b1, b1
    )


#: The packed parameters of the observers alive, by kernel and content: the corners of one
#: observer file step on one copy (the kernels only read it), so that four corners pull one
#: bank's parameters (about 100 kB for 60 members) through the caches each sample, not four.
_PACKED: weakref.WeakValueDictionary[tuple, np.ndarray] = weakref.WeakValueDictionary()


def _shared(kernel: str, P: Any) -> Any:
    """``P``, or the equal array (same bits) an observer alive already steps on."""
    if not isinstance(P, np.ndarray):
        return P  # the reference's stacked matrices
    raw = P.tobytes()
    key = (kernel, P.dtype.str, P.shape, hashlib.blake2b(raw, digest_size=16).digest())
    have = _PACKED.get(key)
    if have is not None and have.tobytes() == raw:
        return have
    _PACKED[key] = P
    return P


def continuous_to_runtime(model: QuarterCar, L: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """Exact ZOH of ``x̂̇ = (A − LC) x̂ + L y + B Φ`` into the runtime's predict–correct form."""
    F, G, B_phi = zoh(model.A - L @ model.C, np.hstack([L, model.B]), dt, split=(2, 1))
    return {
        "F": F,
        "G": G,
        "B_phi": B_phi,
        "M": np.zeros((NSTATES, 2)),
        "C": model.C,
        "Gamma": model.Gamma,
        "H": model.H,
    }


def filter_to_runtime(est: EstimationModel, M: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """A discrete filter's gain M into the runtime form (F = Ad, B_Φ = Bd, G = 0)."""
    Ad, Bd, _ = est.discretize(dt)
    return {
        "F": Ad,
        "G": np.zeros((est.nstates, 2)),
        "B_phi": Bd,
        "M": M,
        "C": est.C,
        "Gamma": est.Gamma,
        "H": est.H,
    }
