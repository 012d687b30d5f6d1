"""The observer file (``docs/observer-file.md``): everything the runtime needs of a design,
nothing of cvxpy; written atomically (:meth:`ObserverFile.save`).

Read and checked once: :meth:`ObserverFile.from_dict` checks a parsed file (format and
version, no NaN or infinity, the content hash, shapes, the bank's settings, the stability
of the error dynamics over the certified duty-cycle range); :meth:`ObserverFile.load`
parses a file for it (numpy's conversions: ``"1"`` reads as a number);
:meth:`ObserverFile.read`, for a file a user names (the command line, the configuration),
parses it strictly, bounded, and refuses a value of the wrong JSON type first
(:func:`json_fault`), every fault one :class:`~gateway.errors.ObserverFileError` naming
the file.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, cast

import numpy as np

from gateway.errors import DamperGatewayError, ObserverFileError
from gateway.model import (
    NOUTPUTS,
    NSTATES,
    OFFSET_NAMES,
    STATE_NAMES,
    Parameters,
    SensorDynamics,
)
from gateway.observer import asymmetry as _asymmetry
from gateway.observer.form import stability_margin
from gateway.util.fsutil import atomic_write_text, check_input_file, read_json

FORMAT = "damper-gateway-observer"
VERSION = 2
READABLE_VERSIONS = (1, 2)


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


def check_floors_held(source: str, member_sensor: list[int], floors: int) -> None:
    """Every sensor hypothesis (noise floor) held by a member, else ObserverFileError: the
    probe could choose a hypothesis with nothing to switch to."""
    lacking = [h for h in range(floors) if h not in member_sensor]
    if lacking:
        raise ObserverFileError(
            f"{source}: adaptation.noise_floor[{lacking[0]}]: no member has this sensor "
            "hypothesis (member_sensor)"
        )


def frozen_nis(source: str, nis_time_s: Any) -> str:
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
            raise ObserverFileError(frozen_nis(source, nis_time_s))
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
        check_floors_held(source, sensors, len(floors))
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


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _matrix_fault(key: str, m: object) -> str | None:
    """What is wrong with a JSON matrix (a list of rows of one length, of numbers)."""
    if not isinstance(m, list) or not all(isinstance(r, list) for r in m):
        return f"{key}: expected a list of rows (lists of numbers), found {type(m).__name__}"
    for i, row in enumerate(m):
        if len(row) != len(m[0]):
            return f"{key}: row {i} has {len(row)} values, row 0 has {len(m[0])}"
        for j, v in enumerate(row):
            if not _is_number(v):
                return f"{key}[{i}][{j}] = {v!r}: expected a number"
    return None


def _matrices_fault(key: str, mats: object) -> str | None:
    if not isinstance(mats, dict):
        return f"{key}: expected an object of named matrices, found {type(mats).__name__}"
    for name, m in mats.items():
        fault = _matrix_fault(f"{key}.{name}", m)
        if fault:
            return fault
    return None


#: top-level keys of an observer file and the JSON type each must have
_OBSERVER_TABLES = {"parameters": dict, "certificate": dict, "design": dict}


def json_fault(data: object) -> str | None:
    """The first JSON value of a parsed observer file of the wrong type, or None.

    The checks of :meth:`ObserverFile.from_dict` convert as numpy does (``"1"``, ``true``
    read as numbers, ``2.0`` as version 2); a file is refused here first when a number is
    a string or a boolean, a table is a list, or a matrix is ragged, naming the key.
    Files that are not observer files at all are left to those checks.
    """
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        return None
    version = data.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        return f"version = {version!r}: expected an integer"
    if "sample_rate_hz" in data and not _is_number(data["sample_rate_hz"]):
        return f"sample_rate_hz = {data['sample_rate_hz']!r}: expected a number"
    for key, kind in _OBSERVER_TABLES.items():
        if key in data and not isinstance(data[key], kind):
            return f"{key}: expected an object, found {type(data[key]).__name__}"
    for key in ("method", "description"):
        if key in data and not isinstance(data[key], str):
            return f"{key} = {data[key]!r}: expected a string"
    names = data.get("state_names", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        return "state_names: expected a list of strings"
    x0 = data.get("x0", [])
    if not isinstance(x0, list) or not all(_is_number(v) for v in x0):
        return "x0: expected a list of numbers"
    if "matrices" in data:
        fault = _matrices_fault("matrices", data["matrices"])
        if fault:
            return fault
    sensor = data.get("sensor")
    if sensor is not None and not isinstance(sensor, dict):
        return f"sensor: expected an object or null, found {type(sensor).__name__}"
    adaptation = data.get("adaptation")
    if adaptation is None:
        return None
    if not isinstance(adaptation, dict):
        return f"adaptation: expected an object or null, found {type(adaptation).__name__}"
    every = adaptation.get("decide_every")
    if every is not None and (not isinstance(every, int) or isinstance(every, bool)):
        return f"adaptation.decide_every = {every!r}: expected a whole number of samples"
    for key in ("nis_time_s", "switch_ratio", "settle_s", "excitation_min_mps2"):
        if key in adaptation and not _is_number(adaptation[key]):
            return f"adaptation.{key} = {adaptation[key]!r}: expected a number"
    members = adaptation.get("members", [])
    if not isinstance(members, list):
        return f"adaptation.members: expected a list, found {type(members).__name__}"
    for i, member in enumerate(members):
        where = f"adaptation.members[{i}]"
        if not isinstance(member, dict):
            return f"{where}: expected an object, found {type(member).__name__}"
        if not isinstance(member.get("parameters", {}), dict):
            return f"{where}.parameters: expected an object"
        if "matrices" not in member:
            return f"{where}: no matrices"
        fault = _matrices_fault(f"{where}.matrices", member["matrices"])
        if fault:
            return fault
    return None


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
        return cast(str, self.to_dict()["sha256"])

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
        _check_header(data, source)
        try:
            observer_file = cls._from_body(data, source)
        except KeyError as err:
            raise ObserverFileError(f"{source}: missing key {err.args[0]!r}") from None
        except (TypeError, ValueError) as err:
            if isinstance(err, ObserverFileError):
                raise
            raise ObserverFileError(f"{source}: malformed: {err}") from None
        _check_stable(observer_file, source)
        return observer_file

    @classmethod
    def _from_body(cls, data: dict[str, Any], source: str) -> ObserverFile:
        """The file's contents, shapes and types checked (:meth:`from_dict` has checked its
        format, version, numbers and hash)."""
        rate = float(data["sample_rate_hz"])
        if not (math.isfinite(rate) and rate > 0):
            raise ObserverFileError(f"{source}: sample_rate_hz = {rate!r}: expected > 0")
        names = tuple(str(v) for v in data.get("state_names", STATE_NAMES))
        if len(names) < NSTATES or names[:NSTATES] != STATE_NAMES:
            raise ObserverFileError(
                f"{source}: state_names must start with {', '.join(STATE_NAMES)}"
            )
        shapes = _shapes(len(names))
        matrices = _read_matrices(data["matrices"], shapes, source)
        x0 = np.asarray(data.get("x0", [0.0] * len(names)), dtype=float)
        if x0.shape != (len(names),):
            raise ObserverFileError(f"{source}: x0: expected {len(names)} values, found {x0.size}")
        sensor = SensorDynamics.from_mapping(data.get("sensor"), source=f"{source}: sensor")
        adaptation = dict(data.get("adaptation") or {"mode": "off"})
        members = _read_members(adaptation, len(names), shapes, source, rate)
        _asymmetry.settings_of(adaptation, source)
        return cls(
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

    @classmethod
    def read(cls, path: str | Path | None) -> ObserverFile:
        """An observer file named on the command line or in the configuration (the shipped
        one when ``path`` is None), read and parsed once: a regular file of sane size, strict
        JSON (no NaN, no Infinity, bounded nesting), every value of the JSON type it must
        have (:func:`json_fault`), then :meth:`from_dict`'s checks. Any value fault is an
        :class:`ObserverFileError` naming the file, never a traceback."""
        if path is not None:
            check_input_file(path, ObserverFileError, "observer file")
            data = read_json(path, ObserverFileError, "observer file")
            fault = json_fault(data)
            if fault:
                raise ObserverFileError(f"{path}: invalid observer file: {fault}")
        try:
            if path is None:
                return cls.load()
            return cls.from_dict(data, source=str(Path(path)))
        except DamperGatewayError:
            raise
        except (ValueError, TypeError, KeyError, IndexError, OverflowError) as err:
            name = path if path is not None else "the shipped observer file"
            raise ObserverFileError(f"{name}: invalid observer file: {err}") from None
        except RecursionError:
            raise ObserverFileError(f"{path}: invalid observer file: nested too deeply") from None


def _check_header(data: Any, source: str) -> None:
    """Format and version, no NaN or infinity anywhere, the content hash."""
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


def _read_matrices(
    raw: Any, shapes: dict[str, tuple[int, int]], source: str
) -> dict[str, np.ndarray]:
    """The runtime matrices of their shapes, and the innovation covariance S when there is
    one (positive definite)."""
    matrices = {}
    optional = {k: v for k, v in _OPTIONAL_SHAPES.items() if k in raw}
    for name, shape in {**shapes, **optional}.items():
        m = np.asarray(raw[name], dtype=float)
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
    return matrices


def _check_stable(observer_file: ObserverFile, source: str) -> None:
    """The error dynamics of every gain stable over the certified duty-cycle range."""
    for i, mats in enumerate([observer_file.matrices] + [m for _, m in observer_file.members]):
        rho, theta = stability_margin(mats, observer_file.u_max)
        if not rho < 1.0:
            where = "" if i == 0 else f" of adaptation member {i - 1}"
            raise ObserverFileError(
                f"{source}: unstable error dynamics{where}: spectral radius {rho:.6g} >= 1 "
                f"at θ = {theta:g} (certified duty-cycle range [0, {observer_file.u_max:g}]); "
                "refusing to run it"
            )
