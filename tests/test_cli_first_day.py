"""A new user's first commands: a missing library said before any work with a command that
installs it from here, a file given to the wrong command pointed to the right one, a CSV
separated by semicolons or tabs, a closed pipe left quietly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import short_run

import gateway
from gateway.cli import main
from gateway.offline import csvparse, write_csv
from gateway.util.deps import Origin, install_hint, origin_of

ROOT = Path(gateway.__file__).resolve().parent.parent


def _without(module: str, *argv: str) -> subprocess.CompletedProcess:
    """``damper-gateway ARGV`` in a process where ``module`` cannot be imported."""
    code = (
        f"import sys; sys.modules[{module!r}] = None\n"
        f"from gateway.cli import main; sys.exit(main({list(argv)!r}))"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def _one_error(r: subprocess.CompletedProcess) -> str:
    assert (r.returncode, r.stdout) == (2, ""), r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("error: ") and "Traceback" not in r.stderr
    return line


def _samples(path: Path, rows: int = 2000, sep: str = ",") -> Path:
    sim = short_run()
    write_csv(
        path,
        {
            "time_s": sim.time_s[:rows],
            "sprung_accel_mps2": sim.accel[:rows, 0],
            "unsprung_accel_mps2": sim.accel[:rows, 1],
            "duty_cycle": sim.duty_cycle[:rows],
        },
    )
    if sep != ",":
        path.write_text(path.read_text().replace(",", sep))
    return path


# -- a missing library: before any work, with the command that installs it from here ------


def test_demo_without_matplotlib_fails_before_it_simulates(tmp_path):
    out = tmp_path / "demo"
    line = _one_error(_without("matplotlib", "demo", "--out", str(out)))
    assert (
        line
        == f"error: demo needs the matplotlib package (the 'plot' extra): {install_hint('plot')}"
    )
    assert not out.exists()  # refused before the output directory or a run


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "-i", "virtual", "-c", "first-day", "--live", "0"],
        ["emulate", "--scenario", "iso-c", "-i", "virtual", "-c", "first-day", "--live", "0"],
        ["demo", "sine", "--live", "0"],
    ],
)
def test_live_without_foxglove_is_exit_2(argv, tmp_path):
    line = _one_error(
        _without("foxglove", *argv, *(["--out", str(tmp_path)] if argv[0] == "demo" else []))
    )
    want = "error: --live needs the foxglove-sdk package (the 'live' extra): "
    assert line == want + install_hint("live")


def test_a_plot_without_matplotlib_is_refused_before_reading(tmp_path):
    inp = _samples(tmp_path / "in.csv", 500)
    out = tmp_path / "o.csv"
    line = _one_error(
        _without(
            "matplotlib", "estimate", str(inp), "-o", str(out), "--plot", str(tmp_path / "p.png")
        )
    )
    assert line.startswith("error: --plot needs the matplotlib package")
    assert not out.exists()


def test_compile_aot_without_setuptools_is_refused_before_building(tmp_path):
    pytest.importorskip("numba")
    out = tmp_path / "aot"
    line = _one_error(_without("setuptools", "compile", "--aot", "--out", str(out)))
    assert line == (
        "error: compile --aot needs the setuptools package (the 'fast' extra): "
        + install_hint("fast")
    )
    assert not out.exists()


def test_the_install_hint_works_from_where_it_was_installed(tmp_path):
    # this checkout: in it, '.[extra]' (a package index does not have it)
    assert install_hint("plot") == f"cd {ROOT} && pip install -e '.[plot]'"
    assert origin_of(ROOT / "gateway", {}).tree == ROOT
    site = tmp_path / "site-packages" / "gateway"
    site.mkdir(parents=True)
    tree = tmp_path / "checkout"
    tree.mkdir()
    url = {"url": tree.as_uri()}
    # installed from a checkout, editable or not
    editable = origin_of(site, {**url, "dir_info": {"editable": True}})
    assert install_hint("fast", editable) == f"cd {tree} && pip install -e '.[fast]'"
    plain = origin_of(site, {**url, "dir_info": {}})
    assert install_hint("fast", plain) == f"cd {tree} && pip install '.[fast]'"
    # from a wheel file that is still there; else (or from an index) the published name
    wheel = tmp_path / "damper_gateway-0.1.0-py3-none-any.whl"
    wheel.write_bytes(b"")
    archive = {"url": wheel.as_uri(), "archive_info": {}}
    assert install_hint("live", origin_of(site, archive)) == f"pip install '{wheel}[live]'"
    wheel.unlink()
    assert origin_of(site, archive) == Origin()
    assert install_hint("live", Origin()) == "pip install 'damper-gateway[live]'"


# -- a file given to the wrong command: which one reads it ----------------------------------


def test_estimate_of_a_trace_or_a_recording_points_to_the_commands_that_read_them(tmp_path):
    from mcap.writer import Writer

    candump = tmp_path / "r.log"
    candump.write_text("(1.000000) vcan0 102#0011223344556677\n")
    asc = tmp_path / "r.asc"
    asc.write_text("date Fri Dec 25 10:00:00.000 am 2026\nbase hex timestamps absolute\n")
    blf = tmp_path / "named.csv"
    blf.write_bytes(b"LOGG" + bytes(140))
    trc = tmp_path / "x.trc"
    trc.write_text("time,value\n1,2\n")  # by its name: a trace python-can reads
    mcap = tmp_path / "x.mcap"
    with open(mcap, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.finish()
    for path, kind in (
        (candump, "a CAN trace (candump log)"),
        (asc, "a CAN trace (ASC)"),
        (blf, "a CAN trace (BLF)"),
        (trc, "a CAN trace (.trc)"),
        (mcap, "an MCAP recording"),
    ):
        r = subprocess.run(
            [sys.executable, "-m", "gateway", "estimate", str(path), "-o", str(tmp_path / "o.csv")],
            capture_output=True,
            text=True,
        )
        line = _one_error(r)
        assert line.startswith(f"error: {path}: this is {kind}, not a CSV of samples: use "), line
        assert all(f"`{c}`" in line for c in ("damper-gateway review", "replay", "export"))


def test_review_of_a_samples_csv_points_to_estimate(tmp_path, capsys):
    inp = _samples(tmp_path / "samples.csv", 100)
    assert main(["review", str(inp)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"error: {inp}: this is a CSV of samples, not a recording: "
        "use `damper-gateway estimate FILE -o OUT.csv`\n"
    )
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    assert main(["review", str(other)]) == 2
    assert "not python-can's CSV trace (its header: timestamp,arbitration_id," in (
        capsys.readouterr().err
    )


# -- separators, the output's columns, a closed pipe ----------------------------------------


@pytest.mark.parametrize("sep", [";", "\t"])
def test_a_semicolon_or_tab_separated_csv_is_read_as_with_commas(tmp_path, capsys, sep):
    comma = _samples(tmp_path / "comma.csv")
    other = _samples(tmp_path / "other.csv", sep=sep)
    assert main(["estimate", str(comma), "-o", str(tmp_path / "a.csv")]) == 0
    assert main(["estimate", str(other), "-o", str(tmp_path / "b.csv"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["samples"] == 2000
    a = (tmp_path / "a.csv").read_bytes()
    assert a == (tmp_path / "b.csv").read_bytes()
    assert b"aux_" not in a.split(b"\n", 1)[0]  # the bank's padding states: no columns


def test_the_compiled_parser_takes_any_of_the_separators():
    rows = np.array([[0.001, -1.5, 2.25e-3, 0.5], [0.002, 3.0, -4.0, 1.0]])
    for sep in (",", ";", "\t"):
        block = "".join(sep.join(repr(float(v)) for v in r) + "\n" for r in rows).encode()
        got = csvparse.parse_fast(block, np.arange(4), 2, sep)
        if got is None and csvparse._parser() is None:
            pytest.skip("numba cannot run here")
        np.testing.assert_array_equal(got, rows)


def test_a_decimal_comma_is_named(tmp_path, capsys):
    inp = tmp_path / "de.csv"
    inp.write_text("time_s;sprung_accel_mps2;unsprung_accel_mps2;duty_cycle\n0,001;0;0;0,5\n")
    assert main(["estimate", str(inp), "-o", str(tmp_path / "o.csv")]) == 2
    assert capsys.readouterr().err == (
        f"error: {inp} line 2, column 'time_s': '0,001' is not a number "
        "(a decimal comma: write a decimal point)\n"
    )


def test_a_closed_pipe_ends_quietly(tmp_path):
    inp = _samples(tmp_path / "in.csv", 3000)
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway", "estimate", str(inp), "-o", "-"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stdout.read(100)  # `| head -c 100`
    proc.stdout.close()
    err = proc.communicate(timeout=120)[1]
    assert (proc.returncode, err) == (141, b""), err.decode()


def test_the_vehicle_figure_says_the_span_it_shows():
    from gateway.util.plotting import span_text

    t = np.arange(15001) / 1000.0
    assert span_text(t, 1.0, 2.0) == "1 – 3 s of 15 s"
    assert span_text(t[:1500], 0.375, 2.0) == "0.375 – 1.5 s of 1.5 s"


def test_fleet_says_before_the_work_which_outputs_a_missing_library_leaves_out(tmp_path):
    from mcap.writer import Writer

    (tmp_path / "car").mkdir()
    with open(tmp_path / "car" / "empty.mcap", "wb") as fh:
        w = Writer(fh)
        w.start()
        w.finish()
    out = tmp_path / "out"
    code = (
        "import sys; sys.modules['pyarrow'] = None; sys.modules['matplotlib'] = None\n"
        "from gateway.cli import main\n"
        f"sys.exit(main(['fleet', {str(tmp_path / 'car')!r}, '--workers', '0', "
        f"'--out', {str(out)!r}]))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode in (0, 3), r.stderr
    notes = r.stderr.splitlines()[:2]
    assert notes == [
        f"note: no fleet.png: it needs the matplotlib package ({install_hint('plot')})",
        f"note: no fleet.parquet: it needs the pyarrow package ({install_hint('parquet')})",
    ]
    assert sorted(p.name for p in out.iterdir()) == ["fleet.csv", "worst.csv"]
