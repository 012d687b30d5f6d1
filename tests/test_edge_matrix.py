"""Bad and unusual inputs beyond tests/test_edges.py, each run through the command line's
``main`` as ``python -m gateway`` runs it (its exit status, standard output and error; a
pipe from a shell in a real process): one ``error: …`` line naming the file and the fault,
exit status 2, no traceback, no output left (``bench/robustness/edge_matrix.py`` runs the whole
matrix)."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

from gateway.cli import main
from gateway.observer import default_observer_path

ROOT = Path(__file__).resolve().parents[1]
HEADER = "time_s,sprung_accel_mps2,unsprung_accel_mps2,duty_cycle"
ROWS = [f"{k / 1000:.3f},0.1,0.2,0.1" for k in range(50)]
SCENARIO = 'duration_s = 0.1\nseed = 1\n[road]\nkind = "sine"\n'


class Completed(NamedTuple):
    """What ``python -m gateway ARGV`` ends with: ``sys.exit(main(ARGV))``."""

    returncode: int
    stdout: str
    stderr: str


def cli(cwd: Path, *argv: str) -> Completed:
    """``main(argv)`` in ``cwd``; the environment, the working directory, the root logger and
    SIGTERM's handler as they were afterwards (``main`` sets the log's handler, SIGTERM's and
    a subcommand's variables). An uncaught exception (a traceback) fails the test there."""
    out, err = io.StringIO(), io.StringIO()
    root = logging.getLogger()
    handlers, level, environ, here = list(root.handlers), root.level, dict(os.environ), os.getcwd()
    sigterm = signal.getsignal(signal.SIGTERM)
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                status = main(list(argv))
            except SystemExit as exit_:  # argparse's usage errors, --help
                code = exit_.code
                status = code if isinstance(code, int) else 0 if code is None else 1
    finally:
        signal.signal(signal.SIGTERM, sigterm)
        os.chdir(here)
        os.environ.clear()
        os.environ.update(environ)
        for h in list(root.handlers):
            root.removeHandler(h)
        for h in handlers:
            root.addHandler(h)
        root.setLevel(level)
    return Completed(int(status), out.getvalue(), err.getvalue())


def assert_clean_error(r: Completed, *fragments: str) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    errors = [x for x in lines if x.startswith("error: ") or ": error: " in x]  # or usage
    assert errors == lines[-1:], lines
    for f in fragments:
        assert f in lines[-1], (f, lines[-1])
    return lines[-1]


def csv_text(rows: list[str], header: str = HEADER, end: str = "\n") -> str:
    return end.join([header, *rows]) + end


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        # Python's float() reads these; no CSV writer means them as numbers
        (csv_text([*ROWS[:5], "0.005,1_0,0.2,0.1", *ROWS[6:]]), ("line 7", "'1_0'")),
        (csv_text([*ROWS[:5], "0.005,\uff11,0.2,0.1", *ROWS[6:]]), ("line 7", "not a number")),
        # more fields than the header (numpy's parser ignores the rest)
        (csv_text([*ROWS[:5], "0.005,0.1,0.2,0.1,7", *ROWS[6:]]), ("line 7", "5 fields")),
        # a required column twice: which one?
        (csv_text([r + ",9" for r in ROWS], HEADER + ",time_s"), ("'time_s'", "twice")),
        (csv_text(ROWS, end="\r"), ("line 1", "carriage return")),
    ],
    ids=["underscore", "full-width digit", "long row", "duplicate column", "CR line ends"],
)
def test_csv_cells_and_rows_python_would_read_are_refused(tmp_path, text, fragments):
    (tmp_path / "in.csv").write_text(text, encoding="utf-8")
    r = cli(tmp_path, "estimate", "in.csv", "-o", "out.csv")
    assert_clean_error(r, "in.csv", *fragments)
    assert not (tmp_path / "out.csv").exists()


def test_rows_ending_with_a_separator_are_read(tmp_path):
    """Loggers that print ``value,`` for every field end each data row with an empty field
    the header does not have: read as the row without it."""
    (tmp_path / "in.csv").write_text(csv_text([r + "," for r in ROWS]))
    (tmp_path / "plain.csv").write_text(csv_text(ROWS))
    for name in ("in", "plain"):
        r = cli(tmp_path, "estimate", f"{name}.csv", "-o", f"{name}.out.csv")
        assert r.returncode == 0, r.stderr
    assert (tmp_path / "in.out.csv").read_text() == (tmp_path / "plain.out.csv").read_text()


def test_a_duplicate_extra_column_is_still_ignored(tmp_path):
    (tmp_path / "in.csv").write_text(csv_text([r + ",1,2" for r in ROWS], HEADER + ",x,x"))
    r = cli(tmp_path, "estimate", "in.csv", "-o", "out.csv")
    assert r.returncode == 0, r.stderr
    assert len((tmp_path / "out.csv").read_text().splitlines()) == len(ROWS) + 1


def edited_observer(path: Path, key: str, value: object) -> Path:
    """The shipped observer file with ``key`` (dotted) set to ``value``, hash made right."""
    data = json.loads(default_observer_path().read_text())
    *head, last = key.split(".")
    d = data
    for k in head:
        d = d[int(k)] if isinstance(d, list) else d[k]
    if isinstance(d, list):
        d[int(last)] = value
    else:
        d[last] = value
    body = {k: v for k, v in data.items() if k != "sha256"}
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    data["sha256"] = hashlib.sha256(canonical.encode()).hexdigest()
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("key", "value", "fragment"),
    [
        ("version", 2.0, "version = 2.0"),
        ("version", True, "version = True"),
        ("sample_rate_hz", "1000", "sample_rate_hz = '1000'"),
        ("matrices.F.0.0", "1", "matrices.F[0][0] = '1'"),
        ("matrices.F.0.0", True, "matrices.F[0][0] = True"),
        ("matrices.C.0", [0.0], "matrices.C: row 1 has 16 values, row 0 has 1"),
        ("matrices", [], "matrices: expected an object"),
        ("adaptation.decide_every", 1.5, "adaptation.decide_every = 1.5"),
        ("adaptation.members.1", 5, "adaptation.members[1]: expected an object"),
        ("x0", {}, "x0: expected a list of numbers"),
    ],
)
def test_observer_json_of_the_wrong_type_names_the_key(tmp_path, key, value, fragment):
    (tmp_path / "in.csv").write_text(csv_text(ROWS))
    edited_observer(tmp_path / "obs.json", key, value)
    r = cli(tmp_path, "estimate", "in.csv", "-o", "out.csv", "--observer", "obs.json")
    assert_clean_error(r, "obs.json", fragment)
    assert not (tmp_path / "out.csv").exists()


def test_the_observer_file_message_reads_well(tmp_path):
    (tmp_path / "in.csv").write_text(csv_text(ROWS))
    (tmp_path / "obs.json").write_bytes(b'{"format": "\xe9"}')
    r = cli(tmp_path, "estimate", "in.csv", "-o", "out.csv", "--observer", "obs.json")
    line = assert_clean_error(r, "obs.json: cannot read observer file: not UTF-8 text")
    assert "file file" not in line


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        (SCENARIO.replace("seed = 1", "seed = -1"), "seed = -1"),
        (SCENARIO.replace("seed = 1", "seed = 1.5"), "seed = 1.5"),
        (SCENARIO.replace('kind = "sine"', 'kind = "iso8608"\nseed = -5'), "road.seed = -5"),
        (SCENARIO + '[duty]\nkind = "switching"\nseed = -3\n', "duty.seed = -3"),
    ],
)
def test_a_seed_must_be_a_whole_number_at_least_0(tmp_path, text, fragment):
    (tmp_path / "s.toml").write_text(text)
    r = cli(tmp_path, "simulate", "s.toml", "-o", "out.csv")
    assert_clean_error(r, "s.toml", fragment, "expected a seed")
    assert not (tmp_path / "out.csv").exists()


def test_seed_flag_below_0_is_refused(tmp_path):
    r = cli(tmp_path, "simulate", "iso-c", "--seed", "-1", "--duration", "0.1", "-o", "o.csv")
    assert_clean_error(r, "seed -1")


@pytest.mark.timeout(30)  # opening the FIFO would wait for a writer
@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "f.toml", "-o", "out.csv"],
        ["demo", "f.toml", "--out", "o"],
        ["analyze", "--scenario", "f.toml", "--out", "o"],
    ],
)
def test_a_fifo_as_scenario_is_refused_not_waited_on(tmp_path, argv):
    os.mkfifo(tmp_path / "f.toml")
    r = cli(tmp_path, *argv)
    assert_clean_error(r, "f.toml", "not a regular file")


@pytest.mark.timeout(30)  # opening the FIFO would wait for a writer
@pytest.mark.parametrize(
    "argv",
    [
        ["busload", "--config", "f"],
        ["design", "--spec", "f", "--out", "o.json"],
        ["design", "--parameters", "f", "--out", "o.json"],
    ],
)
def test_a_fifo_as_configuration_is_refused_not_waited_on(tmp_path, monkeypatch, argv):
    from gateway.util import fsutil

    monkeypatch.setattr(fsutil, "PIPE_WAIT_S", 0.2)  # how long a writer has: not 5 s here
    os.mkfifo(tmp_path / "f")
    r = cli(tmp_path, *argv)
    assert_clean_error(r, "f: cannot read", "a FIFO that nothing writes to")
    assert not (tmp_path / "o.json").exists()


def test_a_configuration_from_a_pipe_is_read(tmp_path):
    """``--config <(envsubst < gw.toml)``: a pipe with a writer is read once, as a file."""
    (tmp_path / "gw.toml").write_text('[gateway]\ncorners = ["FL", "FR"]\n')
    shell = f"{sys.executable} -m gateway busload --json --config <(cat gw.toml)"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        ["bash", "-c", shell], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode in (0, 3), r.stderr
    assert json.loads(r.stdout)["corners"] == ["FL", "FR"]


def test_can_config_that_is_json_but_not_an_object(tmp_path, monkeypatch):
    monkeypatch.setenv("CAN_CONFIG", "[1, 2]")
    assert_clean_error(cli(tmp_path, "busload"), "CAN_CONFIG", "expected a JSON object")


def test_a_budget_is_one_number_with_at_most_one_percent_sign(tmp_path):
    assert_clean_error(cli(tmp_path, "busload", "--budget", "60%%"), "60%%")
    assert cli(tmp_path, "busload", "--budget", "60%").returncode in (0, 3)


@pytest.mark.parametrize("method", ["h2", "kalman"])
def test_design_without_er_force_noise_is_refused_before_solving(tmp_path, method):
    r = cli(tmp_path, "design", "--method", method, "--er-psd", "0", "--out", "o.json")
    assert_clean_error(r, "er_force_psd = 0")
    assert not (tmp_path / "o.json").exists()


def test_design_sensor_order_must_be_whole(tmp_path):
    (tmp_path / "s.toml").write_text("[sensor]\ncutoff_hz = 150.0\norder = 1.5\n")
    r = cli(tmp_path, "design", "--spec", "s.toml", "--out", "o.json")
    assert_clean_error(r, "s.toml", "order = 1.5", "whole number")


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--connect-timeout", "-1", "--scheduler", "tcp://127.0.0.1:1"], "--connect-timeout"),
        (["--scheduler", "garbage"], "--scheduler 'garbage'"),
        (["--sensitivity", "--effects", ","], "no effect named"),
        (["--sensitivity", "--duration", "inf"], "--duration"),
    ],
)
def test_analyze_flags_are_checked_before_any_work(tmp_path, argv, fragment):
    r = cli(tmp_path, "analyze", *argv, "--out", "a")
    assert_clean_error(r, fragment)
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize(
    ("argv", "env", "fragment"),
    [
        (["--cache-dir", "x"], {}, "x: cannot use as numba's cache directory (--cache-dir)"),
        ([], {"NUMBA_CACHE_DIR": "x/y"}, "cannot create numba's cache directory (NUMBA_CACHE"),
    ],
)
def test_compile_into_a_cache_that_cannot_be_one(tmp_path, monkeypatch, argv, env, fragment):
    (tmp_path / "x").write_text("keep")
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    assert_clean_error(cli(tmp_path, "compile", *argv), fragment)
    assert (tmp_path / "x").read_text() == "keep"


@pytest.mark.parametrize("name", ["/tmp/elsewhere", "../../up", "a/b", ".", "..", "", "x\ny", 5])
def test_a_scenario_name_that_is_not_a_plain_file_name_is_refused(tmp_path, name):
    """demo names its recording directory and plot after the scenario (and clears the
    recordings there): a path as a name removed the .mcap files of another directory."""
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.mcap").write_text("keep")
    text = SCENARIO.replace("duration_s = 0.1", "duration_s = 1.5")
    (tmp_path / "s.toml").write_text(f"name = {json.dumps(name)}\n{text}")
    r = cli(tmp_path / "victim", "demo", "../s.toml", "--out", "../o")
    assert_clean_error(r, "s.toml", "name = ")
    assert (victim / "keep.mcap").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml", "victim"]  # no --out


def test_demo_checks_every_scenario_before_creating_its_directory(tmp_path):
    (tmp_path / "s.toml").write_text(SCENARIO.replace("duration_s = 0.1", "duration_s = -1.0"))
    assert_clean_error(cli(tmp_path, "demo", "sine", "s.toml", "--out", "o"), "duration_s")
    assert not (tmp_path / "o").exists()


def test_a_clock_jump_is_refused_not_bridged_for_hours(tmp_path):
    """A step of 10⁶ s was bridged one prediction per missing sample (10⁹ of them)."""
    late = [f"{1e6 + k / 1000:.3f},0.1,0.2,0.1" for k in range(50)]
    (tmp_path / "in.csv").write_text(csv_text([*ROWS, *late]))
    r = cli(tmp_path, "estimate", "in.csv", "-o", "out.csv")
    assert_clean_error(r, f"in.csv line {len(ROWS) + 2}", "gap of 1e+06 s", "split the file")
    assert not (tmp_path / "out.csv").exists()


def test_an_output_name_of_255_bytes_is_written(tmp_path):
    """The temporary file beside it has a longer name: it is cut to fit NAME_MAX."""
    (tmp_path / "in.csv").write_text(csv_text(ROWS))
    name = "a" * 251 + ".csv"
    r = cli(tmp_path, "estimate", "in.csv", "-o", name)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([name, "in.csv"])


@pytest.mark.parametrize(
    ("output", "fragment"), [("out.csv/", "ending in '/'"), ("", "the name is empty")]
)
def test_an_output_name_that_cannot_be_a_file(tmp_path, output, fragment):
    (tmp_path / "in.csv").write_text(csv_text(ROWS))
    assert_clean_error(cli(tmp_path, "estimate", "in.csv", "-o", output), fragment)
    assert [p.name for p in tmp_path.iterdir()] == ["in.csv"]
