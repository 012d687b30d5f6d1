"""The edge cases of ``estimate``: CSV shapes, paths, stops mid-run, --observer files."""

from __future__ import annotations

import json
import os
import signal
import subprocess

from bench.robustness.edges.common import (
    BASE,
    HEADER,
    OBSERVER,
    ROWS,
    Case,
    _csv,
    _del,
    _dir,
    _est,
    _fifo,
    _hardlink,
    _obs,
    _observer,
    _replace_row,
    _set,
    _symlink,
)


def csv_layout() -> list[Case]:
    """estimate: line ends, separators, the header and the number of rows."""
    return [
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
    ]


def csv_time() -> list[Case]:
    """estimate: the time column (going back, repeated, another rate, its start)."""
    return [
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
    ]


def csv_cells() -> list[Case]:
    """estimate: one cell's number, the duty cycle's range, a row's length."""
    return [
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
    ]


def csv_header_and_bytes() -> list[Case]:
    """estimate: the header's columns, encodings, bytes that are no CSV."""
    return [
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
    ]


def csv_time_jumps() -> list[Case]:
    """estimate: time in ms, jumps of the time column, a value out of range."""
    return [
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


def inputs() -> list[Case]:
    """estimate: the input (missing, a directory, standard input) and standard output."""
    return [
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
    ]


def output_places() -> list[Case]:
    """estimate: -o where nothing can be written."""
    return [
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
    ]


def output_names() -> list[Case]:
    """estimate: -o the input (through links) and odd names."""
    return [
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
    ]


def plot_and_other_outputs() -> list[Case]:
    """estimate: --plot, --observer and --json against the outputs; -o missing, a FIFO."""
    return [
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


def stops() -> list[Case]:
    """Ctrl-C (the process group) and SIGTERM mid-run."""
    c: list[Case] = []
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
    return c


def observer_shapes() -> list[Case]:
    """estimate --observer: the file's format, version, matrices, rate and hash."""
    return [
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
    ]


def observer_adaptation() -> list[Case]:
    """estimate --observer: the adaptation block, its bank members, the sensor."""
    return [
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
    ]


def observer_paths() -> list[Case]:
    """estimate --observer: a directory, a FIFO, a missing file."""
    return [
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
