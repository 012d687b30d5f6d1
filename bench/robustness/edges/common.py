"""What the edge cases are made of: :class:`Case`, the valid CSV input they change
(``BASE``, ``HEADER``, ``ROWS``), scenario, spec and observer files, and the cases' builders."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
OBSERVER = ROOT / "gateway" / "data" / "observer.json"

Setup = Callable[[Path], None]


@dataclass
class Case:
    name: str
    argv: list[str]
    expect: str = "error"  # "error" | "ok" | "either"
    files: dict[str, bytes | str] = field(default_factory=dict)
    setup: Setup | None = None
    outputs: tuple[str, ...] = ()  # must be absent after an error, present after ok
    protect: tuple[str, ...] = ()  # must be unchanged
    fragment: str | None = None  # the error line must contain this
    stdin: bytes | None = None
    env: dict[str, str] = field(default_factory=dict)
    timeout: float = 120.0
    signal_after: float | None = None  # send ``signum`` after this many seconds
    signum: int = signal.SIGINT
    expect_status: int | None = None  # instead of 2 for "error"


# ------------------------------------------------------------------------------ inputs
def _base_csv() -> str:
    """A valid 1 kHz input of 300 rows (a deterministic sine: no simulation needed)."""
    import math

    rows = ["time_s,sprung_accel_mps2,unsprung_accel_mps2,duty_cycle,true_damper_force_n"]
    for k in range(300):
        t = k / 1000
        rows.append(
            f"{t:.3f},{0.5 * math.sin(12 * t):.6f},{2 * math.sin(40 * t):.6f},0.1,"
            f"{math.sin(20 * t):.6f}"
        )
    return "\n".join(rows) + "\n"


BASE = _base_csv()
HEADER, *ROWS = BASE.splitlines()


def _csv(header: str = HEADER, rows: list[str] | None = None, end: str = "\n") -> str:
    return end.join([header, *(ROWS if rows is None else rows)]) + end


def _replace_row(k: int, row: str) -> str:
    rows = list(ROWS)
    rows[k] = row
    return _csv(rows=rows)


def _observer(edit: Callable[[dict], object]) -> str:
    """The shipped observer file edited, its content hash made right again (so that the
    edit, not the hash, is what is checked)."""
    import hashlib

    data = json.loads(OBSERVER.read_text())
    edit(data)
    if isinstance(data, dict):
        body = {k: v for k, v in data.items() if k != "sha256"}
        canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
        data["sha256"] = hashlib.sha256(canonical.encode()).hexdigest()
    return json.dumps(data)


def _set(path: str, value: object) -> Callable[[dict], None]:
    def edit(d: dict) -> None:
        keys = path.split(".")
        for k in keys[:-1]:
            d = d[int(k)] if isinstance(d, list) else d[k]
        if isinstance(d, list):
            d[int(keys[-1])] = value
        else:
            d[keys[-1]] = value

    return edit


def _del(path: str) -> Callable[[dict], None]:
    def edit(d: dict) -> None:
        keys = path.split(".")
        for k in keys[:-1]:
            d = d[k]
        del d[keys[-1]]

    return edit


def _fifo(name: str) -> Setup:
    return lambda d: os.mkfifo(d / name)


def _dir(name: str) -> Setup:
    return lambda d: (d / name).mkdir()


def _symlink(name: str, target: str) -> Setup:
    return lambda d: os.symlink(target, d / name)


def _hardlink(name: str, target: str) -> Setup:
    return lambda d: os.link(d / target, d / name)


SCEN = """name = "t"
duration_s = 0.2
sample_rate_hz = 1000.0
noise_rms_mps2 = 0.05
seed = 1
[road]
kind = "sine"
[duty]
kind = "constant"
value = 0.1
"""


def _scen(extra: str = "", **top: str) -> str:
    lines = SCEN.splitlines()
    out = []
    for line in lines:
        key = line.split(" = ")[0]
        if key in top:
            out.append(f"{key} = {top.pop(key)}")
        else:
            out.append(line)
    head = [f"{k} = {v}" for k, v in top.items()]
    return "\n".join(head + out) + "\n" + extra


def _sim(name: str, text: str, fragment: str | None = None, expect: str = "error", **kw) -> Case:
    return Case(
        f"simulate: {name}",
        ["simulate", "s.toml", "-o", "out.csv"],
        expect,
        files={"s.toml": text},
        outputs=("out.csv",),
        fragment=fragment,
        **kw,
    )


def _est(name: str, text: str | bytes, fragment: str | None = None, expect: str = "error") -> Case:
    return Case(
        f"estimate: {name}",
        ["estimate", "in.csv", "-o", "out.csv"],
        expect,
        files={"in.csv": text},
        outputs=("out.csv",),
        protect=("in.csv",),
        fragment=fragment,
    )


def _obs(name: str, text: str | bytes, fragment: str | None = "obs.json") -> Case:
    return Case(
        f"estimate --observer: {name}",
        ["estimate", "in.csv", "-o", "out.csv", "--observer", "obs.json"],
        files={"in.csv": BASE, "obs.json": text},
        outputs=("out.csv",),
        protect=("in.csv", "obs.json"),
        fragment=fragment,
    )


def _spec(name: str, text: str, fragment: str | None = "spec.toml", **kw) -> Case:
    return Case(
        f"design --spec: {name}",
        ["design", "--spec", "spec.toml", "--out", "o.json"],
        files={"spec.toml": text},
        outputs=("o.json",),
        fragment=fragment,
        **kw,
    )


def _design(name: str, flags: list[str], fragment: str | None = None, **kw) -> Case:
    return Case(
        f"design {' '.join(flags)}",
        ["design", *flags, "--out", "o.json"],
        outputs=("o.json",),
        fragment=fragment,
        **kw,
    )
