"""The edge cases of ``identify`` and ``predict``: dyno records and parameter files."""

from __future__ import annotations

from bench.robustness.edges.common import Case, _dir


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


def identify_records() -> list[Case]:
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
    ]


def identify_and_predict_paths() -> list[Case]:
    return [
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
