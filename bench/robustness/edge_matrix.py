"""A matrix of bad and unusual inputs run against the real command line, checked against the
project's standard for bad input.

    python bench/robustness/edge_matrix.py [--only SUBSTRING] [--jobs 2] [--show-all]

Each case writes its files into a fresh temporary directory, runs
``damper-gateway SUBCOMMAND …`` there in a subprocess and checks:

- ``error`` cases: exit status 2, standard error ends with one ``error: …`` line, no
  ``Traceback``; no output left behind (the named outputs absent, no ``.*.tmp`` file) and
  every input unchanged;
- ``ok`` cases (unusual but valid input): exit status 0, no traceback, the outputs there;
- ``either``: 0 or a clean error, as above;
- a case may also name a fragment the error line must contain (the file, key, line).

Prints a table (case, status, the last line of standard error, PASS/FAIL) and the counts;
exit status 1 when a case fails.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXE = [sys.executable, "-m", "gateway"]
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


@dataclass
class Result:
    case: Case
    status: int | None
    last: str
    ok: bool
    why: str
    seconds: float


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


def cases() -> list[Case]:
    c: list[Case] = []
    # ---- --help / --version of every subcommand
    for sub in (
        "estimate",
        "simulate",
        "design",
        "analyze",
        "busload",
        "compile",
        "demo",
        "run",
        "emulate",
        "review",
        "replay",
        "export",
        "recover",
        "fleet",
        "identify",
        "predict",
    ):
        c.append(Case(f"{sub} --help", [sub, "--help"], "ok"))
    c.append(Case("--version", ["--version"], "ok"))
    c.append(Case("no subcommand", [], "error"))
    c.append(Case("unknown subcommand", ["nope"], "error"))
    c.append(Case("estimate --version (a subcommand's)", ["estimate", "--version"], "error"))

    # ---- estimate: CSV shapes
    c += [
        _est("BOM", "\ufeff" + BASE, expect="ok"),
        _est("CRLF", _csv(end="\r\n"), expect="ok"),
        _est("CR only line ends", _csv(end="\r"), expect="either"),
        _est("trailing empty line", BASE + "\n", expect="ok"),
        _est("trailing spaces line", BASE + "   \n", expect="either"),
        _est("no final newline", BASE.rstrip("\n"), expect="ok"),
        _est(
            "blank lines in the middle",
            _csv(rows=[*ROWS[:100], "", "", *ROWS[100:]]),
            expect="either",
        ),
        _est(
            "quoted header and fields",
            "\n".join(",".join(f'"{x}"' for x in line.split(",")) for line in BASE.splitlines())
            + "\n",
            expect="either",
        ),
        _est("extra columns", _csv(HEADER + ",x,y", [r + ",1,z" for r in ROWS]), expect="ok"),
        _est(
            "duplicate column",
            _csv(HEADER + ",time_s", [r + ",9" for r in ROWS]),
            "time_s",
            expect="either",
        ),
        _est(
            "columns reordered",
            _csv(
                ",".join(reversed(HEADER.split(","))),
                [",".join(reversed(r.split(","))) for r in ROWS],
            ),
            expect="ok",
        ),
        _est("tab separated", BASE.replace(",", "\t"), expect="ok"),
        _est("semicolon separated", BASE.replace(",", ";"), expect="ok"),
        _est(
            "decimal commas",
            BASE.replace(",", ";").replace(".", ","),
            "decimal comma",
        ),
        _est("header only", HEADER + "\n", "in.csv"),
        _est("header without newline", HEADER, "in.csv"),
        _est("empty file", "", "in.csv"),
        _est("only newlines", "\n\n\n", "in.csv"),
        _est("one row", _csv(rows=ROWS[:1]), expect="ok"),
        _est("two rows", _csv(rows=ROWS[:2]), expect="ok"),
        _est("time_s going back", _csv(rows=[*ROWS[:50], ROWS[10], *ROWS[51:]]), "line"),
        _est("time_s repeated", _csv(rows=[*ROWS[:50], ROWS[49], *ROWS[50:]]), "line"),
        _est(
            "time_s non-uniform",
            _csv(rows=[r.replace("0.150,", "0.1503,", 1) for r in ROWS]),
            "line",
        ),
        _est(
            "time_s at 500 Hz",
            _csv(rows=[f"{k / 500:.3f}," + r.split(",", 1)[1] for k, r in enumerate(ROWS)]),
            "Hz",
        ),
        _est(
            "time_s starting at 1e9",
            _csv(rows=[f"{1e9 + k / 1000:.3f}," + r.split(",", 1)[1] for k, r in enumerate(ROWS)]),
            expect="either",
        ),
        _est(
            "time_s starting negative",
            _csv(rows=[f"{-1 + k / 1000:.3f}," + r.split(",", 1)[1] for k, r in enumerate(ROWS)]),
            expect="ok",
        ),
        _est("NaN cell", _replace_row(5, "0.005,nan,0.1,0.1,0"), "line 7"),
        _est("inf cell", _replace_row(5, "0.005,0.1,inf,0.1,0"), "line 7"),
        _est("-inf cell", _replace_row(5, "0.005,0.1,-inf,0.1,0"), "line 7"),
        _est("empty cell", _replace_row(5, "0.005,,0.1,0.1,0"), "line 7"),
        _est("NaN truth", _replace_row(5, "0.005,0.1,0.1,0.1,nan"), "line 7"),
        _est("NaN time", _replace_row(5, "nan,0.1,0.1,0.1,0"), "line 7"),
        _est("1e400 cell", _replace_row(5, "0.005,1e400,0.1,0.1,0"), "line 7"),
        _est("hex number", _replace_row(5, "0.005,0x1,0.1,0.1,0"), "line 7"),
        _est("underscore digits", _replace_row(5, "0.005,1_0,0.1,0.1,0"), "line 7"),
        _est("full-width digits", _replace_row(5, "0.005,\uff11,0.1,0.1,0"), "line 7"),
        _est("Infinity word", _replace_row(5, "0.005,Infinity,0.1,0.1,0"), "line 7"),
        _est("spaces around numbers", _replace_row(5, "0.005, 0.1 ,0.1,0.1,0"), expect="either"),
        _est("plus sign and exponent", _replace_row(5, "+5E-3,+1.0e-1,0.1,0.1,0"), expect="ok"),
        _est("duty above 1", _replace_row(5, "0.005,0.1,0.1,1.5,0"), "line 7"),
        _est("duty negative", _replace_row(5, "0.005,0.1,0.1,-0.1,0"), "line 7"),
        _est("duty -0", _replace_row(5, "0.005,0.1,0.1,-0,0"), expect="ok"),
        _est("short row", _replace_row(5, "0.005,0.1,0.1"), "line 7"),
        _est("long row", _replace_row(5, "0.005,0.1,0.1,0.1,0,7,8"), "line 7"),
        _est("header repeated mid-file", _csv(rows=[*ROWS[:50], HEADER, *ROWS[50:]]), "line 52"),
        _est(
            "missing column",
            _csv(
                "time_s,sprung_accel_mps2,duty_cycle",
                [",".join([*r.split(",")[:2], "0.1"]) for r in ROWS],
            ),
            "unsprung",
        ),
        _est("header in upper case", _csv(HEADER.upper()), "in.csv"),
        _est("header with spaces", _csv(HEADER.replace(",", ", ")), expect="either"),
        _est("latin-1 byte", BASE.encode() + b"0.300,\xe9,0,0,0\n", "in.csv"),
        _est(
            "latin-1 header",
            HEADER.replace("time_s", "tim\u00e9_s").encode("latin-1") + b"\n",
            "in.csv",
        ),
        _est("NUL byte", BASE.encode()[:500] + b"\0" + BASE.encode()[500:], "in.csv"),
        _est("UTF-16", BASE.encode("utf-16"), "in.csv"),
        _est("a very long line", "x" * (3 << 20) + "\n", "in.csv"),
        _est("random bytes", bytes(range(256)) * 100, "in.csv"),
        _est("gzip file", b"\x1f\x8b\x08\x00" + bytes(200), "in.csv"),
        _est("comment line", _csv(rows=["# comment", *ROWS]), expect="either"),
        _est(
            "1 kHz with time in ms",
            _csv(rows=[f"{k}," + r.split(",", 1)[1] for k, r in enumerate(ROWS)]),
            "Hz",
        ),
        _est(
            "time_s jumps by 1e6 s",
            _csv(rows=[*ROWS, *(f"{1e6 + k / 1000:.3f},0.1,0.2,0.1,0" for k in range(50))]),
            "line 302",
        ),
        _est(
            "time_s jumps by 10 s (bridged)",
            _csv(rows=[*ROWS, *(f"{10 + k / 1000:.3f},0.1,0.2,0.1,0" for k in range(50))]),
            expect="ok",
        ),
        _est(
            "time_s jumps by 1e300 s",
            _csv(rows=[*ROWS, "1e300,0.1,0.2,0.1,0"]),
            "line 302",
        ),
        _est(
            "accel out of the DBC's range (estimated, flagged)",
            _replace_row(5, "0.005,200,0.1,0.1,0"),
            expect="ok",
        ),
        _est("accel past 1 000 g", _replace_row(5, "0.005,2e4,0.1,0.1,0"), "line 7"),
    ]

    # ---- estimate: paths
    c += [
        Case(
            "estimate: missing input",
            ["estimate", "nope.csv", "-o", "out.csv"],
            fragment="nope.csv",
            outputs=("out.csv",),
        ),
        Case(
            "estimate: input is a directory",
            ["estimate", "d", "-o", "out.csv"],
            setup=_dir("d"),
            fragment="d",
            outputs=("out.csv",),
        ),
        Case(
            "estimate: stdin",
            ["estimate", "-", "-o", "out.csv"],
            "ok",
            stdin=BASE.encode(),
            outputs=("out.csv",),
        ),
        Case("estimate: stdout", ["estimate", "in.csv", "-o", "-"], "ok", files={"in.csv": BASE}),
        Case(
            "estimate: empty stdin",
            ["estimate", "-", "-o", "out.csv"],
            stdin=b"",
            outputs=("out.csv",),
        ),
        Case(
            "estimate: -o /dev/full",
            ["estimate", "in.csv", "-o", "/dev/full"],
            files={"in.csv": BASE},
            fragment="/dev/full",
        ),
        Case(
            "estimate: -o /dev/null",
            ["estimate", "in.csv", "-o", "/dev/null"],
            "ok",
            files={"in.csv": BASE},
        ),
        Case(
            "estimate: -o a directory",
            ["estimate", "in.csv", "-o", "d"],
            files={"in.csv": BASE},
            setup=_dir("d"),
            fragment="d",
        ),
        Case(
            "estimate: -o into a missing directory",
            ["estimate", "in.csv", "-o", "no/out.csv"],
            files={"in.csv": BASE},
            fragment="no",
        ),
        Case(
            "estimate: -o under a file",
            ["estimate", "in.csv", "-o", "in.csv/out.csv"],
            files={"in.csv": BASE},
            protect=("in.csv",),
            fragment="in.csv",
        ),
        Case(
            "estimate: -o into /proc",
            ["estimate", "in.csv", "-o", "/proc/edge-out.csv"],
            files={"in.csv": BASE},
            fragment="/proc",
        ),
        Case(
            "estimate: -o into read-only /sys",
            ["estimate", "in.csv", "-o", "/sys/edge-out.csv"],
            files={"in.csv": BASE},
            fragment="/sys",
        ),
        Case(
            "estimate: -o the input",
            ["estimate", "in.csv", "-o", "in.csv"],
            files={"in.csv": BASE},
            protect=("in.csv",),
            fragment="same file",
        ),
        Case(
            "estimate: -o a symlink to the input",
            ["estimate", "in.csv", "-o", "l.csv"],
            files={"in.csv": BASE},
            setup=_symlink("l.csv", "in.csv"),
            protect=("in.csv",),
            fragment="same file",
        ),
        Case(
            "estimate: -o a hard link to the input",
            ["estimate", "in.csv", "-o", "h.csv"],
            files={"in.csv": BASE},
            setup=_hardlink("h.csv", "in.csv"),
            protect=("in.csv",),
            fragment="same file",
        ),
        Case(
            "estimate: input through a symlink is the output",
            ["estimate", "l.csv", "-o", "in.csv"],
            files={"in.csv": BASE},
            setup=_symlink("l.csv", "in.csv"),
            protect=("in.csv",),
            fragment="same file",
        ),
        Case(
            "estimate: -o a name of 255 bytes",
            ["estimate", "in.csv", "-o", "a" * 251 + ".csv"],
            "ok",
            files={"in.csv": BASE},
            outputs=("a" * 251 + ".csv",),
        ),
        Case(
            "estimate: -o a name ending in /",
            ["estimate", "in.csv", "-o", "out.csv/"],
            files={"in.csv": BASE},
            outputs=("out.csv",),
            fragment="out.csv/",
        ),
        Case(
            "estimate: -o an empty name",
            ["estimate", "in.csv", "-o", ""],
            files={"in.csv": BASE},
            fragment="empty",
        ),
        Case(
            "estimate: -o a dangling symlink",
            ["estimate", "in.csv", "-o", "l.csv"],
            "ok",
            files={"in.csv": BASE},
            setup=_symlink("l.csv", "nowhere/x.csv"),
        ),
        Case(
            "estimate: --plot the input",
            ["estimate", "in.csv", "-o", "out.csv", "--plot", "in.csv"],
            files={"in.csv": BASE},
            protect=("in.csv",),
            outputs=("out.csv",),
        ),
        Case(
            "estimate: --plot the output",
            ["estimate", "in.csv", "-o", "out.csv", "--plot", "out.csv"],
            files={"in.csv": BASE},
            outputs=("out.csv",),
        ),
        Case(
            "estimate: --plot a directory",
            ["estimate", "in.csv", "-o", "out.csv", "--plot", "d"],
            files={"in.csv": BASE},
            setup=_dir("d"),
            outputs=("out.csv",),
        ),
        Case(
            "estimate: --plot /dev/full",
            ["estimate", "in.csv", "-o", "out.csv", "--plot", "/dev/full"],
            files={"in.csv": BASE},
            outputs=("out.csv",),
        ),
        Case(
            "estimate: --plot unknown suffix",
            ["estimate", "in.csv", "-o", "out.csv", "--plot", "p.xyz"],
            files={"in.csv": BASE},
            outputs=("out.csv", "p.xyz"),
        ),
        Case(
            "estimate: --plot no suffix",
            ["estimate", "in.csv", "-o", "out.csv", "--plot", "plot"],
            "either",
            files={"in.csv": BASE},
        ),
        Case(
            "estimate: --observer the output",
            ["estimate", "in.csv", "-o", "obs.json", "--observer", "obs.json"],
            files={"in.csv": BASE, "obs.json": OBSERVER.read_text()},
            protect=("obs.json",),
        ),
        Case(
            "estimate: --json with -o -",
            ["estimate", "in.csv", "-o", "-", "--json"],
            files={"in.csv": BASE},
        ),
        Case("estimate: -o missing", ["estimate", "in.csv"], files={"in.csv": BASE}),
        Case(
            "estimate: a FIFO as -o",
            ["estimate", "in.csv", "-o", "f"],
            "ok",
            files={"in.csv": BASE},
            setup=lambda d: (
                os.mkfifo(d / "f"),
                subprocess.Popen(f"cat {d / 'f'} > /dev/null", shell=True),
            ),
        ),
    ]

    # ---- stops: Ctrl-C (the process group) and SIGTERM mid-run
    for sig, status in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        name = signal.Signals(sig).name
        c += [
            Case(
                f"estimate: {name} reading stdin",
                ["estimate", "-", "-o", "out.csv"],
                outputs=("out.csv",),
                signal_after=4.0,
                signum=sig,
                expect_status=status,
            ),
            Case(
                f"estimate: {name} writing stdout",
                ["estimate", "-", "-o", "-"],
                signal_after=4.0,
                signum=sig,
                expect_status=status,
            ),
            Case(
                f"simulate: {name}",
                ["simulate", "sine", "--duration", "600", "-o", "out.csv"],
                outputs=("out.csv",),
                signal_after=5.0,
                signum=sig,
                expect_status=status,
            ),
            Case(
                f"design: {name} while solving",
                ["design", "--out", "o.json"],
                outputs=("o.json",),
                signal_after=3.0,
                signum=sig,
                expect_status=status,
            ),
            Case(
                f"analyze: {name}",
                ["analyze", "--draws", "2", "--out", "a"],
                signal_after=10.0,
                signum=sig,
                expect_status=status,
            ),
            Case(
                f"demo: {name}",
                ["demo", "iso-c", "--out", "o"],
                signal_after=8.0,
                signum=sig,
                expect_status=status,
            ),
        ]

    # ---- estimate --observer: wrong shapes
    c += [
        _obs("a JSON list", "[]"),
        _obs("a JSON string", '"x"'),
        _obs("a JSON number", "1"),
        _obs("null", "null"),
        _obs("empty object", "{}"),
        _obs("empty file", ""),
        _obs("not JSON", "{nope"),
        _obs("version 99", _observer(_set("version", 99)), "version"),
        _obs("version '2'", _observer(_set("version", "2"))),
        _obs("version 2.0", _observer(_set("version", 2.0))),
        _obs("version true", _observer(_set("version", True))),
        _obs("another format", _observer(_set("format", "something-else"))),
        _obs("no matrices", _observer(_del("matrices"))),
        _obs("matrices a list", _observer(_set("matrices", []))),
        _obs("F too small", _observer(_set("matrices.F", [[1.0]]))),
        _obs("F ragged", _observer(lambda d: d["matrices"]["F"][3].pop())),
        _obs("F of strings", _observer(lambda d: d["matrices"]["F"][0].__setitem__(0, "1"))),
        _obs("F with null", _observer(lambda d: d["matrices"]["F"][0].__setitem__(0, None))),
        _obs("F with true", _observer(lambda d: d["matrices"]["F"][0].__setitem__(0, True))),
        _obs(
            "F with 1e400",
            _observer(lambda d: d["matrices"]["F"][0].__setitem__(0, 1.5)).replace(
                "1.5", "1e400", 1
            ),
        ),
        _obs("F a scalar", _observer(_set("matrices.F", 1.0))),
        _obs("C wrong width", _observer(lambda d: d["matrices"]["C"][0].append(0.0))),
        _obs("x0 too short", _observer(lambda d: d["x0"].pop())),
        _obs("x0 a dict", _observer(_set("x0", {}))),
        _obs("state_names too short", _observer(lambda d: d["state_names"].pop())),
        _obs("state_names numbers", _observer(_set("state_names", list(range(16))))),
        _obs("sample_rate_hz 0", _observer(_set("sample_rate_hz", 0))),
        _obs("sample_rate_hz -1000", _observer(_set("sample_rate_hz", -1000))),
        _obs("sample_rate_hz '1000'", _observer(_set("sample_rate_hz", "1000"))),
        _obs(
            "sample_rate_hz 500 (CSV at 1 kHz)", _observer(_set("sample_rate_hz", 500.0)), "500 Hz"
        ),
        _obs("parameters ms negative", _observer(_set("parameters.ms", -2.27))),
        _obs("parameters ms a string", _observer(_set("parameters.ms", "x"))),
        _obs("parameters unknown key", _observer(_set("parameters.zz", 1.0))),
        _obs("parameters a list", _observer(_set("parameters", [1, 2]))),
        Case(
            "estimate --observer: method unknown (a label)",
            ["estimate", "in.csv", "-o", "out.csv", "--observer", "obs.json"],
            "either",
            files={"in.csv": BASE, "obs.json": _observer(_set("method", "magic"))},
        ),
        _obs(
            "sha256 wrong",
            json.dumps({**json.loads(OBSERVER.read_text()), "sha256": "0" * 64}),
            "hash",
        ),
        _obs(
            "sha256 a number", json.dumps({**json.loads(OBSERVER.read_text()), "sha256": 5}), "hash"
        ),
        _obs(
            "sha256 missing",
            json.dumps(
                {k: v for k, v in json.loads(OBSERVER.read_text()).items() if k != "sha256"}
            ),
            "hash",
        ),
        _obs("adaptation a string", _observer(_set("adaptation", "bank"))),
        _obs("adaptation unknown mode", _observer(_set("adaptation.mode", "nope"))),
        _obs("adaptation members empty", _observer(_set("adaptation.members", []))),
        _obs(
            "bank member F of another size",
            _observer(
                lambda d: (
                    d["adaptation"]["members"][1]["matrices"].__setitem__("F", [[1.0]])
                    if "members" in d["adaptation"]
                    else None
                )
            ),
        ),
        _obs(
            "bank member a number",
            _observer(
                lambda d: (
                    d["adaptation"]["members"].__setitem__(1, 5)
                    if "members" in d["adaptation"]
                    else None
                )
            ),
        ),
        _obs(
            "bank member without matrices",
            _observer(
                lambda d: (
                    d["adaptation"]["members"][2].pop("matrices", None)
                    if "members" in d["adaptation"]
                    else None
                )
            ),
        ),
        _obs(
            "bank member with NaN-free huge gain",
            _observer(
                lambda d: (
                    d["adaptation"]["members"][2]["matrices"]["M"][0].__setitem__(0, 1e300)
                    if "members" in d["adaptation"]
                    else None
                )
            ),
            None,
        ),
        _obs("sensor order 0", _observer(_set("sensor.order", 0))),
        _obs("sensor a list", _observer(_set("sensor", [1]))),
        _obs("nis_time_s negative", _observer(_set("adaptation.nis_time_s", -1.0))),
        _obs("decide_every 0", _observer(_set("adaptation.decide_every", 0))),
        _obs("decide_every 1.5", _observer(_set("adaptation.decide_every", 1.5))),
        _obs("switch_ratio nan-free 0", _observer(_set("adaptation.switch_ratio", 0))),
        _obs("non-UTF-8", b'{"format": "\xe9"}'),
        _obs("UTF-16", OBSERVER.read_text().encode("utf-16")),
        Case(
            "estimate --observer: a directory",
            ["estimate", "in.csv", "-o", "out.csv", "--observer", "d"],
            files={"in.csv": BASE},
            setup=_dir("d"),
            outputs=("out.csv",),
            fragment="d",
        ),
        Case(
            "estimate --observer: a FIFO",
            ["estimate", "in.csv", "-o", "out.csv", "--observer", "f"],
            files={"in.csv": BASE},
            setup=_fifo("f"),
            outputs=("out.csv",),
            fragment="f",
            timeout=30,
        ),
        Case(
            "estimate --observer: missing",
            ["estimate", "in.csv", "-o", "out.csv", "--observer", "nope.json"],
            files={"in.csv": BASE},
            outputs=("out.csv",),
            fragment="nope.json",
        ),
    ]

    # ---- simulate: scenario TOML
    c += [
        _sim("duration_s a string", _scen(duration_s='"10"'), "duration_s"),
        _sim("duration_s a list", _scen(duration_s="[1]"), "duration_s"),
        _sim("duration_s true", _scen(duration_s="true"), "duration_s"),
        _sim("duration_s 0", _scen(duration_s="0"), "duration_s"),
        _sim("duration_s -1", _scen(duration_s="-1.0"), "duration_s"),
        _sim("duration_s nan", _scen(duration_s="nan"), "duration_s"),
        _sim("duration_s inf", _scen(duration_s="inf"), "duration_s"),
        _sim("duration_s 1e400", _scen(duration_s="1e400"), "duration_s"),
        _sim("duration_s 1e12", _scen(duration_s="1e12"), "duration_s"),
        _sim("duration_s a date", _scen(duration_s="1979-05-27"), "duration_s"),
        _sim("duration_s 1e-9", _scen(duration_s="1e-9"), expect="either"),
        _sim("sample_rate_hz 0", _scen(sample_rate_hz="0"), "sample_rate_hz"),
        _sim("sample_rate_hz -1000", _scen(sample_rate_hz="-1000.0"), "sample_rate_hz"),
        _sim("sample_rate_hz 1e9", _scen(sample_rate_hz="1e9"), "sample_rate_hz"),
        _sim("sample_rate_hz 7", _scen(sample_rate_hz="7.0"), expect="either"),
        _sim(
            "sample_rate_hz 3000 (not a divisor of the plant rate)",
            _scen(sample_rate_hz="3000.0"),
            expect="either",
        ),
        _sim("sample_rate_hz 1.5", _scen(sample_rate_hz="1.5", duration_s="3.0"), expect="either"),
        _sim("plant_rate_hz 1e6", _scen(plant_rate_hz="1e6"), expect="either"),
        _sim("noise negative", _scen(noise_rms_mps2="-0.1"), "noise_rms_mps2"),
        _sim("noise huge", _scen(noise_rms_mps2="1e300"), expect="either"),
        _sim("seed negative", _scen(seed="-1"), "seed"),
        _sim("seed 2**70", _scen(seed=str(2**70)), expect="either"),
        _sim("seed 1.5", _scen(seed="1.5"), "seed", expect="either"),
        _sim("seed a string", _scen(seed='"x"'), "seed"),
        _sim("seed 1e300", _scen(seed="1e300"), "seed", expect="either"),
        _sim("name a number", _scen(name="5"), "name"),
        _sim("name with a slash", _scen(name='"../x"'), "name"),
        _sim("name an absolute path", _scen(name='"/tmp"'), "name"),
        _sim("name with a newline", _scen(name='"a\\nb"'), "name"),
        _sim("name with spaces and unicode", _scen(name='"é 1"'), expect="ok"),
        _sim(
            "road a string", _scen().replace('[road]\nkind = "sine"\n', 'road = "sine"\n'), "road"
        ),
        _sim("road kind unknown", _scen().replace('kind = "sine"', 'kind = "gravel"'), "road.kind"),
        _sim(
            "road class Z",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nclass = "Z"'),
            "road.class",
        ),
        _sim(
            "road class lower case",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nclass = "c"'),
            "road.class",
        ),
        _sim(
            "road speed negative",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nspeed_mps = -20.0'),
            "road.speed_mps",
        ),
        _sim(
            "road speed huge",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nspeed_mps = 1e12'),
            expect="either",
        ),
        _sim(
            "road scale huge",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nscale = 1e30'),
            expect="either",
        ),
        _sim(
            "road seed negative",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nseed = -5'),
            "seed",
        ),
        _sim(
            "sine frequency huge",
            _scen().replace('kind = "sine"', 'kind = "sine"\nfrequency_hz = 1e9'),
            expect="either",
        ),
        _sim(
            "sine amplitude huge",
            _scen().replace('kind = "sine"', 'kind = "sine"\namplitude_m = 1e9'),
            expect="either",
        ),
        _sim(
            "duty kind unknown",
            _scen().replace('kind = "constant"', 'kind = "random"'),
            "duty.kind",
        ),
        _sim("duty value 2", _scen().replace("value = 0.1", "value = 2.0"), "duty.value"),
        _sim("duty value a string", _scen().replace("value = 0.1", 'value = "0.1"'), "duty.value"),
        _sim(
            "duty low above high",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1', 'kind = "switching"\nlow = 0.9\nhigh = 0.1'
            ),
            "duty.low",
        ),
        _sim(
            "duty dwell 0",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1', 'kind = "switching"\nmean_dwell_s = 0.0'
            ),
            "mean_dwell_s",
        ),
        _sim(
            "duty dwell tiny",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1', 'kind = "switching"\nmean_dwell_s = 1e-300'
            ),
            expect="either",
            timeout=60,
        ),
        _sim(
            "duty seed negative",
            _scen().replace('kind = "constant"\nvalue = 0.1', 'kind = "switching"\nseed = -3'),
            "seed",
        ),
        _sim(
            "duty steps empty",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1', 'kind = "steps"\ntimes_s = []\nvalues = []'
            ),
            "duty",
        ),
        _sim(
            "duty steps a table",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1',
                'kind = "steps"\ntimes_s = {a = 1}\nvalues = [0.1]',
            ),
            "duty",
        ),
        _sim(
            "duty sweep period tiny",
            _scen().replace('kind = "constant"\nvalue = 0.1', 'kind = "sweep"\nperiod_s = 1e-300'),
            expect="either",
        ),
        _sim("sensors cutoff 0", _scen("[sensors]\ncutoff_hz = 0.0\n"), "cutoff_hz"),
        _sim("sensors cutoff -1", _scen("[sensors]\ncutoff_hz = -1.0\n"), "cutoff_hz"),
        _sim("sensors cutoff 1e9", _scen("[sensors]\ncutoff_hz = 1e9\n"), "cutoff_hz"),
        _sim("sensors cutoff tiny", _scen("[sensors]\ncutoff_hz = 1e-300\n"), expect="either"),
        _sim("sensors order 0", _scen("[sensors]\ncutoff_hz = 100.0\norder = 0\n"), "order"),
        _sim("sensors order 9", _scen("[sensors]\ncutoff_hz = 100.0\norder = 9\n"), "order"),
        _sim("sensors order 1.5", _scen("[sensors]\ncutoff_hz = 100.0\norder = 1.5\n"), "order"),
        _sim(
            "sensors order a list of 3",
            _scen("[sensors]\ncutoff_hz = 100.0\norder = [1, 2, 3]\n"),
            "order",
        ),
        _sim(
            "sensors order a list of strings",
            _scen('[sensors]\ncutoff_hz = 100.0\norder = ["1", "2"]\n'),
            "order",
        ),
        _sim("sensors delay negative", _scen("[sensors]\ndelay_ms = -1.0\n"), "delay_ms"),
        _sim("sensors delay huge", _scen("[sensors]\ndelay_ms = 1e9\n"), "delay_ms"),
        _sim("sensors offset huge", _scen("[sensors]\noffset_mps2 = 1e300\n"), expect="either"),
        _sim(
            "sensors drift huge",
            _scen("[sensors]\ndrift_mps2_per_sqrt_s = 1e300\n"),
            expect="either",
        ),
        _sim(
            "sensors a list", _scen("sensors = [1]\n").replace("[road]", "[road]"), expect="error"
        ),
        _sim("actuator delay negative", _scen("[actuator]\ndelay_ms = -2.0\n"), "delay_ms"),
        _sim("actuator a number", "actuator = 2\n" + _scen(), "actuator"),
        _sim("actuator unknown key", _scen("[actuator]\nlag_ms = 2.0\n"), "actuator.lag_ms"),
        _sim(
            "damper hysteresis unknown", _scen('[damper]\nhysteresis = "coulomb"\n'), "hysteresis"
        ),
        _sim("damper rebound negative", _scen("[damper]\nrebound = -1.0\n"), "rebound"),
        _sim("damper rebound 0", _scen("[damper]\nrebound = 0.0\n"), expect="either"),
        _sim("damper rebound huge", _scen("[damper]\nrebound = 1e300\n"), expect="either"),
        _sim(
            "damper bouc-wen exponent 100",
            _scen(
                '[damper]\nhysteresis = "bouc-wen"\nhysteresis_force_n = 1.0\n'
                "hysteresis_exponent = 100.0\n"
            ),
            "exponent",
        ),
        _sim(
            "damper deflection tiny",
            _scen(
                '[damper]\nhysteresis = "dahl"\nhysteresis_force_n = 1.0\n'
                "hysteresis_deflection_m = 1e-300\n"
            ),
            expect="either",
        ),
        _sim("plant draw -1", _scen("[plant]\ndraw = -1\n"), "plant.draw"),
        _sim("plant draw a string", _scen('[plant]\ndraw = "1"\n'), "plant.draw"),
        _sim("plant draw huge", _scen("[plant]\ndraw = 9223372036854775807\n"), expect="either"),
        _sim("plant vertex 1024", _scen("[plant]\nvertex = 1024\n"), "vertex"),
        _sim("plant vertex bad signs", _scen('[plant]\nvertex = "+++"\n'), "vertex"),
        _sim("plant vertex a float", _scen("[plant]\nvertex = 1.0\n"), "vertex"),
        _sim("plant relative -1", _scen("[plant]\nrelative = {ms = -1.0}\n"), "relative.ms"),
        _sim("plant relative unknown", _scen("[plant]\nrelative = {zz = 0.1}\n"), "relative.zz"),
        _sim("plant relative huge", _scen("[plant]\nrelative = {ms = 1e300}\n"), expect="either"),
        _sim("plant a string", 'plant = "x"\n' + _scen(), "plant"),
        _sim("plant two keys", _scen("[plant]\ndraw = 1\nvertex = 1\n"), "plant"),
        _sim("parameters ms negative", _scen("[parameters]\nms = -1.0\n"), "ms"),
        _sim("parameters ms 0", _scen("[parameters]\nms = 0.0\n"), "ms"),
        _sim("parameters ms a string", _scen('[parameters]\nms = "2"\n'), "ms"),
        _sim(
            "parameters ms huge (outside Table 2)",
            _scen("[parameters]\nms = 1e9\n"),
            expect="either",
        ),
        _sim("parameters tau 0", _scen("[parameters]\ntau = 0.0\n"), "tau"),
        _sim("parameters unknown", _scen("[parameters]\nmass = 2.0\n"), "mass"),
        _sim("parameters a list", "parameters = [1]\n" + _scen(), "parameters"),
        _sim("unknown top-level key", _scen(colour='"red"'), "colour"),
        _sim("unknown table", _scen("[effects]\nx = 1\n"), "effects"),
        _sim("faults a number", "faults = 1\n" + _scen(), "faults"),
        _sim("faults unknown kind", _scen("[faults]\nnope = 1\n"), "faults"),
        _sim("vehicle with sine road", _scen("[vehicle]\n"), "vehicle"),
        _sim(
            "vehicle corners unknown",
            _scen('[vehicle]\ncorners = ["XX"]\n').replace('kind = "sine"', 'kind = "iso8608"'),
            "corners",
        ),
        _sim(
            "vehicle no --corner",
            _scen("[vehicle]\n").replace('kind = "sine"', 'kind = "iso8608"'),
            "--corner",
        ),
        _sim(
            "vehicle speed profile bad",
            _scen(
                "[vehicle]\nspeed_profile = {times_s = [0.0, 0.0], speeds_mps = [1.0, 2.0]}\n"
            ).replace('kind = "sine"', 'kind = "iso8608"'),
            "speed_profile",
        ),
        _sim(
            "vehicle wheelbase huge",
            _scen("[vehicle]\nwheelbase_m = 1e12\n").replace('kind = "sine"', 'kind = "iso8608"'),
            expect="either",
            timeout=60,
        ),
        _sim("empty file", "", expect="either"),
        _sim("random bytes", bytes(range(256)).decode("latin-1"), "s.toml"),
        _sim(
            "non-UTF-8",
            b'name = "\xe9"\n'.decode("latin-1").encode("latin-1").decode("latin-1"),
            "s.toml",
            expect="either",
        ),
        Case(
            "simulate: non-UTF-8 bytes",
            ["simulate", "s.toml", "-o", "out.csv"],
            files={"s.toml": b'name = "\xe9"\n'},
            outputs=("out.csv",),
            fragment="s.toml",
        ),
        Case(
            "simulate: a directory",
            ["simulate", "d", "-o", "out.csv"],
            setup=_dir("d"),
            outputs=("out.csv",),
            fragment="d",
        ),
        Case(
            "simulate: a directory named .toml",
            ["simulate", "d.toml", "-o", "out.csv"],
            setup=_dir("d.toml"),
            outputs=("out.csv",),
            fragment="d.toml",
        ),
        Case(
            "simulate: a FIFO",
            ["simulate", "f.toml", "-o", "out.csv"],
            setup=_fifo("f.toml"),
            outputs=("out.csv",),
            fragment="f.toml",
            timeout=30,
        ),
        Case(
            "simulate: /dev/zero",
            ["simulate", "/dev/zero", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="/dev/zero",
            timeout=30,
        ),
        Case(
            "simulate: unknown shipped name",
            ["simulate", "nope", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="nope",
        ),
        Case(
            "simulate: --duration nan",
            ["simulate", "sine", "--duration", "nan", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --duration inf",
            ["simulate", "sine", "--duration", "inf", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --duration 1e400",
            ["simulate", "sine", "--duration", "1e400", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --duration -0",
            ["simulate", "sine", "--duration", "-0", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="duration",
        ),
        Case(
            "simulate: --duration -1",
            ["simulate", "sine", "--duration", "-1", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="duration",
        ),
        Case(
            "simulate: --duration 1e-12",
            ["simulate", "sine", "--duration", "1e-12", "-o", "out.csv"],
            "either",
        ),
        Case(
            "simulate: --duration 1e12",
            ["simulate", "sine", "--duration", "1e12", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="duration",
        ),
        Case(
            "simulate: --seed -1",
            ["simulate", "sine", "--seed", "-1", "-o", "out.csv", "--duration", "0.1"],
            outputs=("out.csv",),
            fragment="seed",
        ),
        Case(
            "simulate: --seed 2**80",
            ["simulate", "sine", "--seed", str(2**80), "-o", "out.csv", "--duration", "0.1"],
            "either",
        ),
        Case(
            "simulate: --seed x",
            ["simulate", "sine", "--seed", "x", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --noise -1",
            ["simulate", "sine", "--noise", "-1", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="noise",
        ),
        Case(
            "simulate: --noise nan",
            ["simulate", "sine", "--noise", "nan", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --corner on one corner",
            ["simulate", "sine", "--corner", "FL", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="corner",
        ),
        Case(
            "simulate: vehicle without --corner",
            ["simulate", "vehicle-iso-c", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="--corner",
        ),
        Case(
            "simulate: -o /dev/full",
            ["simulate", "sine", "--duration", "0.1", "-o", "/dev/full"],
            fragment="/dev/full",
        ),
        Case(
            "simulate: -o a directory",
            ["simulate", "sine", "--duration", "0.1", "-o", "d"],
            setup=_dir("d"),
            fragment="d",
        ),
        Case(
            "simulate: -o the scenario",
            ["simulate", "s.toml", "-o", "s.toml"],
            files={"s.toml": _scen()},
            protect=("s.toml",),
            fragment="same file",
        ),
        Case(
            "simulate: -o a symlink to the scenario",
            ["simulate", "s.toml", "-o", "l"],
            files={"s.toml": _scen()},
            setup=_symlink("l", "s.toml"),
            protect=("s.toml",),
            fragment="same file",
        ),
        Case("simulate: -o -", ["simulate", "sine", "--duration", "0.1", "-o", "-"], "ok"),
        Case("simulate: --json with -o -", ["simulate", "sine", "--json", "-o", "-"]),
        Case("simulate: no -o", ["simulate", "sine"]),
        Case("simulate: --list --json", ["simulate", "--list", "--json"], "ok"),
    ]

    # ---- design
    c += [
        _spec("rate_hz a string", 'rate_hz = "1000"\n', "rate_hz"),
        _spec("rate_hz 0", "rate_hz = 0\n", "rate"),
        _spec("rate_hz nan", "rate_hz = nan\n", "rate"),
        _spec("rate_hz 1e9", "rate_hz = 1e9\n", "rate"),
        _spec("rate_hz true", "rate_hz = true\n", "rate_hz"),
        _spec("method unknown", 'method = "magic"\n', "method"),
        _spec("method a number", "method = 1\n", "method"),
        _spec("u_max 2", "u_max = 2.0\n", "u_max"),
        _spec("u_max -1", "u_max = -1.0\n", "u_max"),
        _spec("decay_rate negative", "decay_rate = -1.0\n", "decay_rate"),
        _spec("decay_rate huge", "decay_rate = 1e300\n", None),
        _spec("noise a string", 'noise_rms_mps2 = "x"\n', "noise"),
        _spec("noise three values", "noise_rms_mps2 = [0.1, 0.1, 0.1]\n", "noise"),
        _spec("noise zero", "noise_rms_mps2 = 0.0\n", "noise"),
        _spec("noise negative", "noise_rms_mps2 = [-0.1, 0.1]\n", "noise"),
        _spec("road_class Z", 'road_class = "Z"\n', "road class"),
        _spec("speed negative", "speed_mps = -1.0\n", "speed"),
        _spec("sensor a number", "sensor = 1\n", "sensor"),
        _spec("sensor order 0", "[sensor]\ncutoff_hz = 100.0\norder = 0\n", "order"),
        _spec("sensor order 1.5", "[sensor]\ncutoff_hz = 100.0\norder = 1.5\n", "order"),
        _spec(
            "sensor cutoff above Nyquist", "[sensor]\ncutoff_hz = 600.0\n", None, expect="either"
        ),
        _spec("sensor cutoff negative", "[sensor]\ncutoff_hz = -1.0\n", "cutoff"),
        _spec("sensor delay negative", "[sensor]\ndelay_s = -0.001\n", "delay"),
        _spec("sensor delay huge", "[sensor]\ndelay_s = 1e9\n", "delay"),
        _spec("sensor unknown key", "[sensor]\nlag = 1\n", "lag"),
        _spec("adaptation a list", "adaptation = [1]\n", "adaptation"),
        _spec("adaptation ms empty (no ms grid)", "[adaptation]\nms = []\n", None, expect="either"),
        _spec("adaptation ms negative", "[adaptation]\nms = [-1.0, 1.0]\n", "ms"),
        _spec("adaptation ms strings", '[adaptation]\nms = ["a"]\n', "ms"),
        _spec("adaptation switch_ratio 2", "[adaptation]\nswitch_ratio = 2.0\n", "switch_ratio"),
        _spec("adaptation decide_every 0", "[adaptation]\ndecide_every = 0\n", "decide_every"),
        _spec("adaptation unknown key", "[adaptation]\nzz = 0\n", "zz"),
        _spec("parameters ms negative", "[parameters]\nms = -1.0\n", "ms"),
        _spec("parameters ms a string", '[parameters]\nms = "x"\n', "ms"),
        _spec("parameters unknown", "[parameters]\nmass = 1.0\n", "mass"),
        _spec("parameters a string", 'parameters = "x"\n', "parameters"),
        _spec("unknown key", "colour = 1\n", "colour"),
        _spec("empty file", "", None, expect="either", timeout=10),
        _spec("not TOML", "rate_hz = = 1\n"),
        Case(
            "design --spec: a directory",
            ["design", "--spec", "d", "--out", "o.json"],
            setup=_dir("d"),
            outputs=("o.json",),
            fragment="d",
        ),
        Case(
            "design --spec: a FIFO",
            ["design", "--spec", "f", "--out", "o.json"],
            setup=_fifo("f"),
            outputs=("o.json",),
            fragment="f",
            timeout=30,
        ),
        Case(
            "design --spec: missing",
            ["design", "--spec", "nope.toml", "--out", "o.json"],
            outputs=("o.json",),
            fragment="nope.toml",
        ),
        Case(
            "design --parameters: a FIFO",
            ["design", "--parameters", "f", "--out", "o.json"],
            setup=_fifo("f"),
            outputs=("o.json",),
            fragment="f",
            timeout=30,
        ),
        Case(
            "design --parameters: ms negative",
            ["design", "--parameters", "p.toml", "--out", "o.json"],
            files={"p.toml": "ms = -1.0\n"},
            outputs=("o.json",),
            fragment="ms",
        ),
        Case(
            "design --parameters: wrapped in [parameters]",
            ["design", "--parameters", "p.toml", "--out", "o.json"],
            "either",
            files={"p.toml": "[parameters]\nms = 2.0\n"},
            timeout=180,
        ),
        Case(
            "design --parameters: ms a list",
            ["design", "--parameters", "p.toml", "--out", "o.json"],
            files={"p.toml": "ms = [1.0]\n"},
            outputs=("o.json",),
            fragment="ms",
        ),
        Case(
            "design --parameters: non-UTF-8",
            ["design", "--parameters", "p.toml", "--out", "o.json"],
            files={"p.toml": b"ms = \xff\n"},
            outputs=("o.json",),
            fragment="p.toml",
        ),
        _design("rate nan", ["--rate", "nan"]),
        _design("rate inf", ["--rate", "inf"]),
        _design("rate -0", ["--rate", "-0"], "rate"),
        _design("rate 1e400", ["--rate", "1e400"]),
        _design("rate 100", ["--rate", "100"], "rate"),
        _design("u-max 2", ["--u-max", "2"], "u"),
        _design("u-max nan", ["--u-max", "nan"]),
        _design("sensor-order 0", ["--sensor-cutoff-hz", "100", "--sensor-order", "0"], "order"),
        _design("sensor-order -1", ["--sensor-cutoff-hz", "100", "--sensor-order", "-1"], "order"),
        _design("sensor-order x", ["--sensor-order", "x"]),
        _design("sensor-cutoff-hz 0", ["--sensor-cutoff-hz", "0"], "cutoff"),
        _design("sensor-cutoff-hz -5", ["--sensor-cutoff-hz", "-5"], "cutoff"),
        _design("sensor-cutoff-hz above Nyquist", ["--sensor-cutoff-hz", "5000"], expect="either"),
        _design("sensor-delay-ms -1", ["--sensor-delay-ms", "-1"], "delay"),
        _design("noise -1", ["--noise", "-1"], "noise"),
        _design("noise 3 values", ["--noise", "0.1", "0.1", "0.1"], "noise"),
        _design("decay-rate -1", ["--decay-rate", "-1"], "decay"),
        _design("road-class Z", ["--road-class", "Z"], "road"),
        _design("speed 0", ["--speed", "0"], "speed"),
        _design("switch-ratio 0", ["--adapt", "--switch-ratio", "0"], "switch"),
        _design("epsilon -1", ["--epsilon", "-1"], "epsilon"),
        _design("body-force-rms -1", ["--body-force-rms", "-1"], "body"),
        _design("offset-drift -1", ["--offset-drift", "-1"], "offset"),
        _design("er-psd 0", ["--er-psd", "0"], "er_force_psd"),
        _design(
            "er-psd 0 --method kalman", ["--er-psd", "0", "--method", "kalman"], "er_force_psd"
        ),
        _design("er-psd -1", ["--er-psd", "-1"], "psd"),
        _design("road-scale -1", ["--road-scale", "-1"], "scale"),
        Case(
            "design --out a directory",
            ["design", "--method", "published", "--out", "d"],
            setup=_dir("d"),
            fragment="d",
        ),
        Case(
            "design --out /dev/full",
            ["design", "--method", "published", "--out", "/dev/full"],
            fragment="/dev/full",
            timeout=180,
        ),
        Case(
            "design --out into a missing directory",
            ["design", "--method", "published", "--out", "no/o.json"],
            fragment="no",
        ),
        Case(
            "design --out the spec",
            ["design", "--spec", "s.toml", "--out", "s.toml"],
            files={"s.toml": 'method = "published"\n'},
            protect=("s.toml",),
            fragment="same file",
        ),
        Case(
            "design --out the parameters",
            ["design", "--parameters", "p.toml", "--method", "published", "--out", "p.toml"],
            files={"p.toml": "ms = 2.27\n"},
            protect=("p.toml",),
            fragment="same file",
        ),
        Case(
            "design --json --out -",
            ["design", "--method", "published", "--json", "--out", "-"],
            "either",
            timeout=180,
        ),
    ]

    # ---- analyze
    c += [
        Case(
            "analyze --draws -1",
            ["analyze", "--draws", "-1", "--out", "a"],
            outputs=("a",),
            fragment="draws",
        ),
        Case("analyze --draws x", ["analyze", "--draws", "x", "--out", "a"], outputs=("a",)),
        Case(
            "analyze --points 0",
            ["analyze", "--sensitivity", "--points", "0", "--out", "a"],
            outputs=("a",),
            fragment="points",
        ),
        Case(
            "analyze --points 1",
            ["analyze", "--sensitivity", "--points", "1", "--out", "a"],
            outputs=("a",),
            fragment="points",
            expect="either",
            timeout=120,
        ),
        Case(
            "analyze --duration -1",
            ["analyze", "--sensitivity", "--duration", "-1", "--out", "a"],
            outputs=("a",),
            fragment="duration",
        ),
        Case(
            "analyze --duration nan",
            ["analyze", "--sensitivity", "--duration", "nan", "--out", "a"],
            outputs=("a",),
        ),
        Case(
            "analyze --draw-duration 0",
            ["analyze", "--draw-duration", "0", "--out", "a"],
            outputs=("a",),
            fragment="duration",
        ),
        Case(
            "analyze --workers -1",
            ["analyze", "--workers", "-1", "--out", "a"],
            outputs=("a",),
            fragment="workers",
        ),
        Case(
            "analyze --connect-timeout -1",
            [
                "analyze",
                "--scheduler",
                "tcp://127.0.0.1:1",
                "--connect-timeout",
                "-1",
                "--out",
                "a",
            ],
            outputs=("a",),
            fragment="timeout",
        ),
        Case(
            "analyze --scheduler garbage",
            ["analyze", "--scheduler", "garbage", "--connect-timeout", "1", "--out", "a"],
            outputs=("a",),
            timeout=60,
        ),
        Case(
            "analyze --effects unknown",
            ["analyze", "--sensitivity", "--effects", "nope", "--out", "a"],
            outputs=("a",),
            fragment="nope",
        ),
        Case(
            "analyze --effects empty",
            ["analyze", "--sensitivity", "--effects", ",", "--out", "a"],
            outputs=("a",),
            fragment="effects",
        ),
        Case(
            "analyze --scenario unknown",
            ["analyze", "--scenario", "nope", "--out", "a"],
            outputs=("a",),
            fragment="nope",
        ),
        Case(
            "analyze --scenario a vehicle",
            ["analyze", "--scenario", "vehicle-iso-c", "--out", "a"],
            outputs=("a",),
            fragment="vehicle",
        ),
        Case(
            "analyze --scenario a FIFO",
            ["analyze", "--scenario", "f.toml", "--out", "a"],
            setup=_fifo("f.toml"),
            outputs=("a",),
            fragment="f.toml",
            timeout=30,
        ),
        Case(
            "analyze --out a file",
            ["analyze", "--out", "x"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "analyze --out under a file",
            ["analyze", "--out", "x/y"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "analyze --observer bad",
            ["analyze", "--observer", "o.json", "--out", "a"],
            files={"o.json": "[]"},
            outputs=("a",),
            fragment="o.json",
        ),
        Case(
            "analyze --reference a FIFO",
            ["analyze", "--reference", "f", "--out", "a"],
            setup=_fifo("f"),
            outputs=("a",),
            fragment="f",
            timeout=30,
        ),
    ]

    # ---- busload
    c += [
        Case("busload --budget nan", ["busload", "--budget", "nan"]),
        Case("busload --budget -1", ["busload", "--budget", "-1"]),
        Case("busload --budget 1e400", ["busload", "--budget", "1e400"]),
        Case("busload --budget 60%%", ["busload", "--budget", "60%%"]),
        Case("busload --budget abc", ["busload", "--budget", "abc"]),
        Case("busload --budget 0", ["busload", "--budget", "0"], fragment="budget"),
        Case("busload --budget 1e-9 (over it)", ["busload", "--budget", "1e-9"], expect_status=3),
        Case("busload -b 0", ["busload", "-b", "0"], fragment="bitrate"),
        Case("busload -b -500000", ["busload", "-b", "-500000"], fragment="bitrate"),
        Case("busload -b x", ["busload", "-b", "x"]),
        Case("busload -b 1e400", ["busload", "-b", "1e400"]),
        Case(
            "busload --fd --data-bitrate 0",
            ["busload", "--fd", "--data-bitrate", "0"],
            fragment="bitrate",
        ),
        Case("busload --timing garbage", ["busload", "--timing", "garbage"]),
        Case("busload --timing f_clock=x", ["busload", "--timing", "f_clock=x"]),
        Case("busload --bus-kwargs garbage", ["busload", "--bus-kwargs", "garbage"]),
        Case(
            "busload --config missing", ["busload", "--config", "nope.toml"], fragment="nope.toml"
        ),
        Case(
            "busload --config a FIFO",
            ["busload", "--config", "f"],
            setup=_fifo("f"),
            fragment="f",
            timeout=30,
        ),
        Case(
            "busload --config a directory",
            ["busload", "--config", "d"],
            setup=_dir("d"),
            fragment="d",
        ),
        Case(
            "busload --config empty", ["busload", "--config", "c.toml"], "ok", files={"c.toml": ""}
        ),
        Case(
            "busload --config bitrate a string",
            ["busload", "--config", "c.toml"],
            files={"c.toml": '[bus]\nbitrate = "fast"\n'},
            fragment="bitrate",
        ),
        Case(
            "busload --config corners empty",
            ["busload", "--config", "c.toml"],
            files={"c.toml": "[gateway]\ncorners = []\n"},
            fragment="corners",
        ),
        Case(
            "busload --config dbc a FIFO",
            ["busload", "--config", "c.toml"],
            files={"c.toml": '[gateway]\ndbc = "f"\n'},
            setup=_fifo("f"),
            fragment="f",
            timeout=30,
        ),
        Case(
            "busload --config dbc garbage",
            ["busload", "--config", "c.toml"],
            files={"c.toml": '[gateway]\ndbc = "x.dbc"\n', "x.dbc": "garbage garbage\n"},
            fragment="x.dbc",
        ),
        Case(
            "busload --config dbc empty",
            ["busload", "--config", "c.toml"],
            files={"c.toml": '[gateway]\ndbc = "x.dbc"\n', "x.dbc": ""},
            fragment="x.dbc",
        ),
        Case(
            "busload env CAN_BITRATE=x",
            ["busload"],
            env={"CAN_BITRATE": "x"},
            fragment="CAN_BITRATE",
        ),
        Case(
            "busload env CAN_INTERFACE=nope",
            ["busload"],
            env={"CAN_INTERFACE": "nope"},
            fragment="CAN_INTERFACE",
            expect="either",
        ),
        Case(
            "busload env CAN_CONFIG garbage",
            ["busload"],
            env={"CAN_CONFIG": "{garbage"},
            fragment="CAN_CONFIG",
        ),
        Case(
            "busload env CAN_CONFIG a list",
            ["busload"],
            env={"CAN_CONFIG": "[1, 2]"},
            fragment="CAN_CONFIG",
        ),
        Case(
            "busload env JOURNAL_STREAM garbage", ["busload"], "ok", env={"JOURNAL_STREAM": "x:y:z"}
        ),
        Case(
            "busload env HOME/.canrc garbage",
            ["busload"],
            "either",
            env={"HOME": "."},
            files={".canrc": "\x00\x01garbage"},
        ),
        Case("busload --json", ["busload", "--json"], "ok"),
    ]

    # ---- compile
    c += [
        Case(
            "compile --cache-dir a file",
            ["compile", "--cache-dir", "x"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "compile --cache-dir under a file",
            ["compile", "--cache-dir", "x/y"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "compile --aot --out a file",
            ["compile", "--aot", "--out", "x"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case("compile --out without --aot", ["compile", "--out", "d"], "either", timeout=300),
        Case(
            "compile env NUMBA_CACHE_DIR a file",
            ["compile"],
            files={"x": "keep"},
            env={"NUMBA_CACHE_DIR": "x"},
            protect=("x",),
            fragment="x",
            timeout=300,
        ),
        Case(
            "compile --aot env DAMPER_GATEWAY_AOT_DIR a file",
            ["compile", "--aot"],
            files={"x": "keep"},
            env={"DAMPER_GATEWAY_AOT_DIR": "x"},
            protect=("x",),
            fragment="x",
            timeout=300,
        ),
        Case(
            "compile --aot env CACHE_DIRECTORY /proc",
            ["compile", "--aot"],
            env={"CACHE_DIRECTORY": "/proc/nope"},
            fragment="/proc",
            timeout=300,
        ),
    ]

    # ---- demo
    c += [
        Case(
            "demo unknown scenario", ["demo", "nope", "--out", "o"], outputs=("o",), fragment="nope"
        ),
        Case(
            "demo scenario a FIFO",
            ["demo", "f.toml", "--out", "o"],
            setup=_fifo("f.toml"),
            outputs=("o",),
            fragment="f.toml",
            timeout=30,
        ),
        Case(
            "demo scenario bad",
            ["demo", "s.toml", "--out", "o"],
            files={"s.toml": _scen(duration_s='"x"')},
            outputs=("o",),
            fragment="duration_s",
        ),
        Case(
            "demo second scenario bad",
            ["demo", "sine", "s.toml", "--out", "o"],
            files={"s.toml": _scen(duration_s="-1.0")},
            outputs=("o",),
            fragment="duration_s",
        ),
        Case(
            "demo --out a file",
            ["demo", "sine", "--out", "x"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "demo --out under a file",
            ["demo", "sine", "--out", "x/y"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "demo --observer bad",
            ["demo", "sine", "--observer", "o.json", "--out", "o"],
            files={"o.json": "{}"},
            outputs=("o",),
            fragment="o.json",
        ),
        Case(
            "demo --observer at 500 Hz",
            ["demo", "sine", "--observer", "o.json", "--out", "o"],
            "either",
            files={"o.json": _observer(_set("sample_rate_hz", 500.0))},
            timeout=180,
        ),
        Case(
            "demo --live garbage",
            ["demo", "sine", "--live", "abc", "--out", "o"],
            outputs=("o",),
            fragment="live",
        ),
        Case(
            "demo --live port 99999",
            ["demo", "sine", "--live", "99999", "--out", "o"],
            outputs=("o",),
            fragment="99999",
        ),
        Case(
            "demo --live port -1",
            ["demo", "sine", "--live=-1", "--out", "o"],
            outputs=("o",),
            fragment="-1",
        ),
        Case(
            "demo --live host only",
            ["demo", "sine", "--live", "127.0.0.1:", "--out", "o"],
            outputs=("o",),
            fragment="live",
        ),
        Case(
            "demo scenario name a path (its .mcap files removed)",
            ["demo", "s.toml", "--out", "o"],
            files={"s.toml": _scen(name='"../../v"', duration_s="1.5"), "v/keep.mcap": "keep"},
            protect=("v/keep.mcap",),
            outputs=("o",),
            fragment="name",
            timeout=180,
        ),
        Case(
            "demo scenario too short",
            ["demo", "s.toml", "--out", "o"],
            files={"s.toml": _scen(duration_s="0.01")},
            outputs=("o",),
            fragment="s",
        ),
        Case(
            "demo scenario at 500 Hz",
            ["demo", "s.toml", "--out", "o"],
            files={"s.toml": _scen(sample_rate_hz="500.0", duration_s="2.0")},
            fragment="Hz",
            expect="either",
            timeout=180,
        ),
    ]
    c += _identify_cases()
    return c


def _dyno(rows: int = 200, **cells: str) -> str:
    """A small dyno record; ``cells`` puts a text into column ``name_row`` (``force_n_5``)."""
    lines = ["time_s,deflection_m,velocity_mps,duty_cycle,force_n"]
    for k in range(rows):
        row = [f"{k / 1000:.3f}", f"{0.002 * (k % 17) / 17:.6f}", "0.1", "0.5", f"{k % 13}"]
        for key, text in cells.items():
            name, _, at = key.rpartition("_")
            if int(at) == k:
                row[lines[0].split(",").index(name)] = text
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def _ident(name: str, text: str, fragment: str | None = "r.csv", args: tuple = ()) -> Case:
    return Case(
        f"identify: {name}",
        ["identify", "r.csv", "-o", "d.toml", *args],
        files={"r.csv": text},
        outputs=("d.toml",),
        protect=("r.csv",),
        fragment=fragment,
    )


def _identify_cases() -> list[Case]:
    return [
        _ident("empty", "", "empty"),
        _ident("header only", "time_s,deflection_m,duty_cycle,force_n\n", "rows"),
        _ident("no force column", _dyno().replace(",force_n", ",load", 1), "force_n"),
        _ident("a cell not a number", _dyno(deflection_m_7="x"), "line 9"),
        _ident("a cell nan", _dyno(force_n_3="nan"), "line 5"),
        _ident("a cell 1_0", _dyno(force_n_3="1_0"), "line 5"),
        _ident("time backwards", _dyno(time_s_9="0.001"), "line 11"),
        _ident("command 2 without a range", _dyno(duty_cycle_4="2"), "--command-range"),
        _ident("too few rows", _dyno(20), "50"),
        _ident("random bytes", bytes(range(256)).decode("latin-1") * 50, "r.csv"),
        _ident("unknown unit", _dyno(), "psi", ("--units", "force=psi")),
        _ident("unknown column", _dyno(), "load", ("--column", "load=x")),
        _ident("a bad command range", _dyno(), "range", ("--command-range", "5")),
        _ident("validation fraction 1", _dyno(), None, ("--validation-fraction", "1")),
        Case(
            "identify: output is the input",
            ["identify", "r.csv", "-o", "r.csv"],
            files={"r.csv": _dyno()},
            protect=("r.csv",),
            fragment="same file",
        ),
        Case(
            "identify: input a directory",
            ["identify", "d", "-o", "d.toml"],
            setup=_dir("d"),
            outputs=("d.toml",),
            fragment="directory",
        ),
        Case(
            "predict: no such parameter file",
            ["predict", "nope.toml", "r.csv", "-o", "o.csv"],
            files={"r.csv": _dyno()},
            outputs=("o.csv",),
            fragment="nope.toml",
        ),
        Case(
            "predict: a [damper] table of an unknown model",
            ["predict", "p.toml", "r.csv", "-o", "o.csv"],
            files={"r.csv": _dyno(), "p.toml": '[damper]\nmodel = "x"\n'},
            outputs=("o.csv",),
            fragment="p.toml",
        ),
        Case(
            "predict: a hand-written parameter file",
            ["predict", "p.toml", "r.csv", "-o", "o.csv"],
            files={"r.csv": _dyno(), "p.toml": "fc = 30.0\n"},
            outputs=("o.csv",),
            expect="ok",
        ),
    ]


# ------------------------------------------------------------------------------ running
def _snapshot(d: Path, names: tuple[str, ...]) -> dict[str, bytes | None]:
    out: dict[str, bytes | None] = {}
    for n in names:
        p = d / n
        out[n] = p.read_bytes() if p.is_file() else None
    return out


def _signalled(proc: subprocess.Popen, case: Case) -> bytes:
    """Feed a long input (``-`` as input), send ``case.signum`` to the process group after
    ``case.signal_after`` s, drain its output meanwhile; its standard error."""
    import threading

    assert case.signal_after is not None
    chunks: dict[str, list[bytes]] = {"out": [], "err": []}
    deadline = time.monotonic() + case.signal_after

    def drain(name: str, stream) -> None:
        for block in iter(lambda: stream.read(65536), b""):
            chunks[name].append(block)

    def feed() -> None:
        assert proc.stdin is not None
        k = 0
        try:
            proc.stdin.write(BASE.encode())
            k = len(ROWS)
            while time.monotonic() < deadline:
                rows = (f"{(k + i) / 1000:.3f},0.1,0.2,0.1,0\n" for i in range(2000))
                proc.stdin.write("".join(rows).encode())
                k += 2000
            proc.stdin.flush()
        except (BrokenPipeError, ValueError):
            pass

    threads = [
        threading.Thread(target=drain, args=("out", proc.stdout), daemon=True),
        threading.Thread(target=drain, args=("err", proc.stderr), daemon=True),
    ]
    if "-" in case.argv[1:2]:  # a stdin that keeps coming: a long estimate
        threads.append(threading.Thread(target=feed, daemon=True))
    for t in threads:
        t.start()
    time.sleep(max(0.0, deadline - time.monotonic()))
    os.killpg(proc.pid, case.signum)
    proc.wait(timeout=case.timeout)
    for t in threads[:2]:
        t.join(timeout=10)
    return b"".join(chunks["err"])


def run_case(case: Case) -> Result:
    d = Path(tempfile.mkdtemp(prefix="edge-"))
    try:
        for name, body in case.files.items():
            p = d / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(body.encode() if isinstance(body, str) else body)
        if case.setup:
            case.setup(d)
        before = _snapshot(d, case.protect)
        env = {**os.environ, "PYTHONPATH": str(ROOT), **case.env}
        env.pop("CI", None)
        t0 = time.monotonic()
        stdin: int | None = subprocess.DEVNULL
        if case.stdin is not None or case.signal_after is not None:
            stdin = subprocess.PIPE
        proc = subprocess.Popen(
            EXE + case.argv,
            cwd=d,
            env=env,
            stdin=stdin,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        try:
            if case.signal_after is not None:
                err = _signalled(proc, case)
            else:
                _out, err = proc.communicate(case.stdin, timeout=case.timeout)
            status: int | None = proc.returncode
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _out, err = proc.communicate()
            status = None
        except BrokenPipeError:
            _out, err = proc.communicate()
            status = proc.returncode
        seconds = time.monotonic() - t0
        text = err.decode("utf-8", "replace")
        lines = [line for line in text.splitlines() if line.strip()]
        last = lines[-1] if lines else ""
        why = _judge(case, d, status, text, lines, before)
        return Result(case, status, last, not why, why, seconds)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _judge(case: Case, d: Path, status, text: str, lines: list[str], before) -> str:
    if status is None:
        return f"hung (> {case.timeout:g} s)"
    if "Traceback" in text:
        return "traceback"
    after = _snapshot(d, case.protect)
    for n in case.protect:
        if after[n] != before[n]:
            return f"{n} changed"
    leftovers = [p.name for p in d.rglob(".*.tmp")]
    if leftovers:
        return f"temporary file left: {leftovers[0]}"
    wanted_error = case.expect_status if case.expect_status is not None else 2
    if case.expect == "ok" or (case.expect == "either" and status == 0):
        if status != 0:
            return f"exit {status}, expected 0"
        if case.expect == "ok":
            for n in case.outputs:
                if not (d / n).exists():
                    return f"{n} missing"
        return ""
    if status != wanted_error:
        return f"exit {status}, expected {wanted_error}"
    for n in case.outputs:
        p = d / n
        if p.exists() or p.is_symlink():
            return f"{n} left behind"
    if wanted_error == 2:
        errors = [line for line in lines if line.startswith(("error:", "<3>error:"))]
        usage = any(line.startswith("usage:") for line in lines)
        if not errors and not any(": error: " in line for line in lines):
            return "no error: line"
        if len(errors) > 1:
            return "more than one error: line"
        if case.fragment and not usage and case.fragment not in (errors or lines)[-1]:
            return f"error line lacks {case.fragment!r}"
    return ""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="run the cases whose name contains this")
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    ap.add_argument("--show-all", action="store_true", help="print passing cases too")
    ap.add_argument(
        "--root", type=Path, help="run the command line of this checkout instead (a baseline)"
    )
    args = ap.parse_args(argv)
    if args.root:
        global ROOT
        ROOT = args.root.resolve()
    todo = [c for c in cases() if not args.only or args.only in c.name]
    t0 = time.monotonic()
    results: list[Result] = []
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        for r in pool.map(run_case, todo):  # in order, each printed as it is known
            results.append(r)
            if r.ok and not args.show_all:
                continue
            mark = "PASS" if r.ok else "FAIL"
            print(
                f"{mark}  {r.case.name:58.58s} exit {r.status!s:>4}  {r.seconds:5.1f} s  "
                f"{r.last[:110]}" + ("" if r.ok else f"\n      -> {r.why}"),
                flush=True,
            )
    failed = [r for r in results if not r.ok]
    print(
        f"\n{len(results)} cases, {len(results) - len(failed)} passed, {len(failed)} failed "
        f"({time.monotonic() - t0:.0f} s)"
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
