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
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import ObserverFileError
from gateway.fsutil import atomic_write_text
from gateway.model import (NOUTPUTS, NSTATES, STATE_NAMES, EstimationModel, Parameters,
                           QuarterCar, zoh)

FORMAT = "damper-gateway-observer"
VERSION = 1



def _shapes(n: int) -> dict[str, tuple[int, int]]:
    """Matrix shapes of an observer with n states (the 5 of the model, maybe more)."""
    return {"F": (n, n), "G": (n, NOUTPUTS), "B_phi": (n, 1), "M": (n, NOUTPUTS),
            "C": (NOUTPUTS, n), "Gamma": (1, n), "H": (1, n)}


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

    def __post_init__(self) -> None:
        if self.x0 is None:
            self.x0 = np.zeros(len(self.state_names))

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
            "x0": [float(v) for v in self.x0],
            "certificate": self.certificate,
            "design": self.design,
        }
        body["sha256"] = hashlib.sha256(_canonical(body)).hexdigest()
        return body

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
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ObserverFileError(f"{source}: not a damper-gateway observer file "
                                    f"(expected \"format\": \"{FORMAT}\")")
        if data.get("version") != VERSION:
            raise ObserverFileError(f"{source}: format version {data.get('version')!r} is not "
                                    f"supported (this damper-gateway reads version {VERSION})")
        body = {k: v for k, v in data.items() if k != "sha256"}
        digest = hashlib.sha256(_canonical(body)).hexdigest()
        if data.get("sha256") != digest:
            raise ObserverFileError(f"{source}: content hash mismatch (sha256 {data.get('sha256')!r} "
                                    f"in the file, {digest} computed): edited after design?")
        try:
            rate = float(data["sample_rate_hz"])
            if not (math.isfinite(rate) and rate > 0):
                raise ObserverFileError(f"{source}: sample_rate_hz = {rate!r}: expected > 0")
            names = tuple(str(v) for v in data.get("state_names", STATE_NAMES))
            if len(names) < NSTATES or names[:NSTATES] != STATE_NAMES:
                raise ObserverFileError(f"{source}: state_names must start with "
                                        f"{', '.join(STATE_NAMES)}")
            matrices = {}
            for name, shape in _shapes(len(names)).items():
                m = np.asarray(data["matrices"][name], dtype=float)
                if m.shape != shape:
                    raise ObserverFileError(f"{source}: matrices.{name}: expected shape {shape} "
                                            f"but found {m.shape}")
                if not np.all(np.isfinite(m)):
                    raise ObserverFileError(f"{source}: matrices.{name} has non-finite entries")
                matrices[name] = m
            x0 = np.asarray(data.get("x0", [0.0] * len(names)), dtype=float)
            if x0.shape != (len(names),):
                raise ObserverFileError(f"{source}: x0: expected {len(names)} values, "
                                        f"found {x0.size}")
            return cls(method=str(data["method"]), sample_rate_hz=rate,
                       parameters=Parameters.from_mapping(data["parameters"], source=source),
                       matrices=matrices, certificate=dict(data.get("certificate") or {}),
                       design=dict(data.get("design") or {}),
                       description=str(data.get("description", "")), state_names=names,
                       x0=x0)
        except KeyError as err:
            raise ObserverFileError(f"{source}: missing key {err.args[0]!r}") from None
        except (TypeError, ValueError) as err:
            if isinstance(err, ObserverFileError):
                raise
            raise ObserverFileError(f"{source}: malformed: {err}") from None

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


class Observer:
    """Runs an :class:`ObserverFile`: sample by sample with :meth:`step`, or over arrays.

    >>> obs = Observer(ObserverFile.load())
    >>> force = obs.step(sprung_accel, unsprung_accel, duty_cycle)   # doctest: +SKIP
    """

    def __init__(self, spec: ObserverFile) -> None:
        self.spec = spec
        m = spec.matrices
        self.F, self.G, self.B_phi, self.M = m["F"], m["G"], m["B_phi"][:, 0], m["M"]
        self.C, self.Gamma, self.H = m["C"], m["Gamma"][0], m["H"][0]
        self.x_prior = spec.x0.copy()     #: x̂ₖ⁻, the prediction for the next sample
        self.x = spec.x0.copy()           #: x̂ₖ, the estimate after the last sample
        self.innovation = np.zeros(2)     #: yₖ − C x̂ₖ⁻ of the last step
        self.samples = 0

    @property
    def sample_time_s(self) -> float:
        return self.spec.sample_time_s

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Restart from ``x0`` (the file's initial state when None)."""
        x0 = self.spec.x0 if x0 is None else np.asarray(x0, dtype=float).reshape(self.spec.nstates)
        self.x_prior = x0.copy()
        self.x = x0.copy()
        self.samples = 0

    def step(self, sprung_accel: float, unsprung_accel: float, duty_cycle: float) -> float:
        """Take one sample (m/s², m/s², 0..1); return the force estimate F̂ₖ (N) at that sample."""
        y = np.array((sprung_accel, unsprung_accel))
        self.innovation = y - self.C @ self.x_prior
        x = self.x_prior + self.M @ self.innovation
        self.x = x
        self.x_prior = (self.F @ x + self.G @ y
                        + self.B_phi * (duty_cycle * math.tanh(float(self.Gamma @ x))))
        self.samples += 1
        return float(self.H @ x)

    def skip(self, duty_cycle: float) -> None:
        """Bridge one missing sample: propagate the model with no measurement update."""
        x = self.x_prior
        y_hat = self.C @ x
        self.x = x.copy()
        self.x_prior = (self.F @ x + self.G @ y_hat
                        + self.B_phi * (duty_cycle * math.tanh(float(self.Gamma @ x))))

    def run(self, accel: np.ndarray, duty_cycle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimate over arrays: ``accel`` (n, 2), ``duty_cycle`` (n,) → force (n,) and states
        (n, nstates).

        Row k uses samples 0..k only, exactly as :meth:`step` called n times.
        """
        accel = np.asarray(accel, dtype=float)
        duty_cycle = np.asarray(duty_cycle, dtype=float)
        n = len(accel)
        states = np.empty((n, self.spec.nstates))
        F, G, B_phi, M, C, Gamma = self.F, self.G, self.B_phi, self.M, self.C, self.Gamma
        xp = self.x_prior
        for k in range(n):
            y = accel[k]
            x = xp + M @ (y - C @ xp)
            states[k] = x
            xp = F @ x + G @ y + B_phi * (duty_cycle[k] * math.tanh(float(Gamma @ x)))
        if n:
            self.x, self.x_prior = states[-1].copy(), xp
            self.samples += n
        return states @ self.H, states


def continuous_to_runtime(model: QuarterCar, L: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """Exact ZOH of ``x̂̇ = (A − LC) x̂ + L y + B Φ`` into the runtime's predict–correct form."""
    F, G, B_phi = zoh(model.A - L @ model.C, np.hstack([L, model.B]), dt, split=(2, 1))
    return {"F": F, "G": G, "B_phi": B_phi, "M": np.zeros((NSTATES, 2)), "C": model.C,
            "Gamma": model.Gamma, "H": model.H}


def filter_to_runtime(est: EstimationModel, M: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """A discrete filter's gain M into the runtime form (F = Ad, B_Φ = Bd, G = 0)."""
    Ad, Bd, _ = est.discretize(dt)
    return {"F": Ad, "G": np.zeros((est.nstates, 2)), "B_phi": Bd, "M": M, "C": est.C,
            "Gamma": est.Gamma, "H": est.H}
