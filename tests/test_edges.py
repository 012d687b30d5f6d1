"""Every file and flag at the edge: a clean ``error:`` line and exit status 2, nothing
destroyed, nothing half-written, outputs with the umask's mode, usable exit codes."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import short_run, wait_for

from gateway.cli import JournalFormatter, main, under_journald
from gateway.errors import ConfigError, DamperGatewayError, ExitStatus
from gateway.offline import write_csv
from gateway.util.fsutil import atomic_output, read_json, read_toml

HEADER = "time_s,sprung_accel_mps2,unsprung_accel_mps2,duty_cycle"
RANDOM = bytes(np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8))
DEEP_TOML = "a = " + "[" * 100_000 + "]" * 100_000 + "\n"
DEEP_JSON = "[" * 100_000 + "]" * 100_000


def clean_error(capsys, *fragments: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for f in fragments:
        assert re.search(f, err), (f, err)
    return err


def sample_csv(path, rows: int = 2000):
    sim = short_run()
    write_csv(
        path,
        {
            "time_s": sim.time_s[:rows],
            "sprung_accel_mps2": sim.accel[:rows, 0],
            "unsprung_accel_mps2": sim.accel[:rows, 1],
            "duty_cycle": sim.duty_cycle[:rows],
            "true_damper_force_n": sim.force_n[:rows],
        },
    )
    return path


# -- configuration and scenario files -------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--config"],
        ["emulate", "--config"],
        ["busload", "--config"],
        ["emulate", "-i", "virtual", "-c", "edges", "--scenario"],
        ["simulate", "-o", "{out}"],
    ],
)
@pytest.mark.parametrize("body", [RANDOM, DEEP_TOML.encode(), b"\0" * 100])
def test_bad_config_or_scenario_files_are_one_error_line(tmp_path, capsys, argv, body):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(body)
    argv = [a.format(out=tmp_path / "o.csv") for a in argv]
    args = [*argv, str(bad)] if argv[0] != "simulate" else [argv[0], str(bad), *argv[1:]]
    assert main(args) == 2
    clean_error(capsys, re.escape(str(bad)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_read_toml_and_json_name_the_file_and_the_fault(tmp_path):
    cases = {
        "bytes.toml": (RANDOM, "not UTF-8|NUL"),
        "deep.toml": (DEEP_TOML, "nested too deeply"),
        "deep.json": (DEEP_JSON, "nested too deeply"),
        "nan.json": ('{"a": NaN}', "NaN"),
        "bad.json": ('{"a": ', "not valid JSON"),
    }
    for name, (body, fragment) in cases.items():
        p = tmp_path / name
        p.write_bytes(body if isinstance(body, bytes) else body.encode())
        read = read_json if name.endswith(".json") else read_toml
        with pytest.raises(ConfigError, match=re.escape(str(p)) + ".*(" + fragment + ")"):
            read(p, ConfigError, "configuration")
    with pytest.raises(ConfigError, match="larger than"):
        read_toml("/dev/zero", ConfigError, "configuration")
    with pytest.raises(ConfigError, match="cannot read"):
        read_toml(tmp_path, ConfigError, "configuration")


def test_deeply_nested_observer_json_is_a_clean_error(tmp_path, capsys):
    inp, obs = sample_csv(tmp_path / "in.csv", 100), tmp_path / "deep.json"
    obs.write_text(DEEP_JSON)
    assert main(["estimate", str(inp), "-o", str(tmp_path / "o.csv"), "--observer", str(obs)]) == 2
    clean_error(capsys, "nested too deeply|not JSON|deep.json")
    assert not (tmp_path / "o.csv").exists()


def test_huge_duration_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "o.csv"
    assert main(["simulate", "sine", "-o", str(out), "--duration", "1e12"]) == 2
    clean_error(capsys, "1e\\+12", "GiB")
    assert main(["emulate", "--duration", "1e12", "-i", "virtual", "-c", "edges"]) == 2
    clean_error(capsys, "1e\\+12")
    assert not out.exists()


@pytest.mark.parametrize("constant", ["NaN", "Infinity", "-Infinity"])
def test_observer_file_with_nan_is_a_clean_error(tmp_path, capsys, constant):
    from gateway.observer import default_observer_path

    text = default_observer_path().read_text()
    bad = tmp_path / "obs.json"
    bad.write_text(re.sub(r'("F": \[\s*\[\s*)[-0-9.e+]+', r"\g<1>" + constant, text, count=1))
    assert bad.read_text() != text
    inp = sample_csv(tmp_path / "in.csv", 100)
    for argv in (
        ["estimate", str(inp), "-o", str(tmp_path / "o.csv"), "--observer", str(bad)],
        ["run", "-i", "virtual", "-c", "edges-nan", "--observer", str(bad)],
    ):
        assert main(argv) == 2
        clean_error(capsys, re.escape(str(bad)))
    assert not (tmp_path / "o.csv").exists()


# -- recording directory --------------------------------------------------------------------


def test_record_into_a_regular_file_or_an_uncreatable_directory(tmp_path, capsys):
    regular = tmp_path / "file"
    regular.write_text("keep")
    for target, fragment in (
        (regular, "(?i)not a directory"),
        (regular / "sub", "(?i)not a directory|cannot create"),
    ):
        assert main(["run", "-i", "virtual", "-c", "edges-rec", "--record", str(target)]) == 2
        clean_error(capsys, re.escape(str(target)), fragment)
    assert regular.read_text() == "keep"


# -- estimate: inputs ------------------------------------------------------------------------


def test_dev_zero_as_input_fails_at_once(tmp_path, capsys):
    t0 = time.perf_counter()
    assert main(["estimate", "/dev/zero", "-o", str(tmp_path / "o.csv")]) == 2
    assert time.perf_counter() - t0 < 5
    clean_error(capsys, "/dev/zero line 1", "NUL|not a CSV")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("value", ["1e308", "-1e308", "inf", "nan", "10000.01", "1e400"])
@pytest.mark.parametrize("column", [1, 2])
def test_implausible_accelerations_name_the_row(tmp_path, capsys, value, column):
    rows = [[f"{k * 0.001:.3f}", "0.5", "-0.5", "0.1"] for k in range(20)]
    rows[13][column] = value
    inp = tmp_path / "in.csv"
    inp.write_text(HEADER + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    assert main(["estimate", str(inp), "-o", str(tmp_path / "o.csv")]) == 2
    name = ("sprung_accel_mps2", "unsprung_accel_mps2")[column - 1]
    clean_error(capsys, f"line 15, column '{name}'", "not finite|implausible")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv"]


@pytest.mark.parametrize("column", [1, 2])
def test_accelerations_outside_the_dbc_range_are_estimated_and_flagged(tmp_path, capsys, column):
    rows = [[f"{k * 0.001:.3f}", "0.5", "-0.5", "0.1"] for k in range(20)]
    for k, value in ((5, "163.9"), (13, "-200"), (14, "9999")):
        rows[k][column] = value
    inp, out = tmp_path / "in.csv", tmp_path / "o.csv"
    inp.write_text(HEADER + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    assert main(["estimate", str(inp), "-o", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["saturated"] == 3
    assert "3 samples with an acceleration outside the DBC's range" in captured.err
    table = np.genfromtxt(out, delimiter=",", names=True)
    assert table.dtype.names[-1] == "saturated"
    assert np.flatnonzero(table["saturated"]).tolist() == [5, 13, 14]
    assert np.isfinite(table["damper_force_n"]).all()


def test_the_dbc_range_is_accepted(tmp_path, capsys):
    inp = tmp_path / "in.csv"
    inp.write_text(HEADER + "\n0,163.835,-163.84,0\n0.001,-163.84,163.835,1\n")
    assert main(["estimate", str(inp), "-o", str(tmp_path / "o.csv")]) == 0


def test_a_bad_row_stops_the_reading_at_its_chunk(tmp_path):
    from gateway.errors import DataError
    from gateway.offline import SampleReader

    inp = tmp_path / "in.csv"
    body = [f"{k * 0.001:.3f},0.5,-0.5,0.1" for k in range(200_000)]
    body[10] = "0.010,abc,0,0.1"
    inp.write_text(HEADER + "\n" + "\n".join(body) + "\n")
    reader = SampleReader(inp, chunk_bytes=64 << 10)
    with pytest.raises(DataError, match="line 12, column 'sprung_accel_mps2': 'abc'"):
        list(reader)
    assert reader.bytes_read < inp.stat().st_size / 10


# -- estimate: outputs ----------------------------------------------------------------------


@pytest.mark.parametrize("spelling", ["same", "dotdot", "hardlink", "symlink"])
def test_output_that_is_the_input_is_refused(tmp_path, capsys, spelling):
    inp = sample_csv(tmp_path / "X.csv", 100)
    before = inp.read_bytes()
    (tmp_path / "x").mkdir()
    out = {
        "same": inp,
        "dotdot": tmp_path / "x" / ".." / "X.csv",
        "hardlink": tmp_path / "hard.csv",
        "symlink": tmp_path / "soft.csv",
    }[spelling]
    if spelling == "hardlink":
        os.link(inp, out)
    if spelling == "symlink":
        out.symlink_to(inp)
    assert main(["estimate", str(inp), "-o", str(out)]) == 2
    clean_error(capsys, "is the input")
    assert inp.read_bytes() == before


def test_plot_into_a_missing_directory_is_checked_before_writing(tmp_path, capsys):
    inp, out = sample_csv(tmp_path / "in.csv", 100), tmp_path / "o.csv"
    assert (
        main(["estimate", str(inp), "-o", str(out), "--plot", str(tmp_path / "missing" / "p.png")])
        == 2
    )
    clean_error(capsys, "missing", "does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv"]


def test_output_into_a_missing_directory(tmp_path, capsys):
    inp = sample_csv(tmp_path / "in.csv", 100)
    assert main(["estimate", str(inp), "-o", str(tmp_path / "nope" / "o.csv")]) == 2
    clean_error(capsys, "does not exist")


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_outputs_have_the_umask_mode(tmp_path, capsys, umask):
    inp, out = sample_csv(tmp_path / "in.csv", 100), tmp_path / "o.csv"
    old = os.umask(umask)
    try:
        assert main(["estimate", str(inp), "-o", str(out)]) == 0
        with atomic_output(tmp_path / "b.bin") as fh:
            fh.write(b"x")
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask
    assert (tmp_path / "b.bin").stat().st_mode & 0o777 == 0o666 & ~umask


def test_a_failed_or_interrupted_write_leaves_nothing_behind(tmp_path):
    target = tmp_path / "t.csv"
    target.write_text("old")
    for exc in (KeyboardInterrupt, OSError, DamperGatewayError):
        with pytest.raises(exc), atomic_output(target) as fh:
            fh.write(b"partial")
            raise exc()
        assert target.read_text() == "old"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]


def test_a_link_at_the_target_is_replaced_not_written_through(tmp_path):
    victim = tmp_path / "victim"
    victim.write_text("precious")
    link = tmp_path / "out.csv"
    link.symlink_to(victim)
    with atomic_output(link) as fh:
        fh.write(b"new")
    assert victim.read_text() == "precious"
    assert not link.is_symlink() and link.read_bytes() == b"new"


def test_a_bad_last_row_leaves_no_output(tmp_path, capsys):
    inp, out = tmp_path / "in.csv", tmp_path / "o.csv"
    sample_csv(inp, 3000)
    with open(inp, "a") as fh:
        fh.write("9.999,0,zz,0.1\n")
    assert main(["estimate", str(inp), "-o", str(out)]) == 2
    clean_error(capsys, "line 3002, column 'unsprung_accel_mps2': 'zz'")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "signum,status", [(signal.SIGINT, ExitStatus.INTERRUPTED), (signal.SIGTERM, 143)]
)
def test_ctrl_c_or_sigterm_during_estimate_leaves_no_output(tmp_path, signum, status):
    fifo, out = tmp_path / "in.fifo", tmp_path / "o.csv"
    os.mkfifo(fifo)
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway", "estimate", str(fifo), "-o", str(out)],
        stderr=subprocess.PIPE,
        text=True,
    )
    with open(fifo, "w") as fh:
        fh.write(HEADER + "\n" + "".join(f"{k * 0.001:.3f},0.1,0.2,0.1\n" for k in range(50_000)))
        fh.flush()
        wait_for(
            lambda: any(p.name.endswith(".tmp") for p in tmp_path.iterdir()), "output started", 20
        )
        proc.send_signal(signum)
        try:
            _, err = proc.communicate(timeout=20)
        except BrokenPipeError:
            _, err = proc.communicate(timeout=20)
    assert proc.returncode == status, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.fifo"]


# -- standard input and output, JSON --------------------------------------------------------


@pytest.mark.slow
def test_estimate_reads_stdin_and_writes_stdout_as_with_files(tmp_path):
    inp, out = sample_csv(tmp_path / "in.csv", 1500), tmp_path / "o.csv"
    assert main(["estimate", str(inp), "-o", str(out)]) == 0
    with open(inp, "rb") as stdin:
        r = subprocess.run(
            [sys.executable, "-m", "gateway", "estimate", "-", "-o", "-"],
            stdin=stdin,
            capture_output=True,
        )
    assert r.returncode == 0, r.stderr
    assert r.stdout == out.read_bytes()


def test_simulate_to_stdout_and_json(tmp_path, capsys):
    assert main(["simulate", "sine", "--duration", "0.2", "-o", "-"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("time_s,sprung_accel_mps2") and len(text.splitlines()) == 1 + 201
    out = tmp_path / "s.csv"
    assert main(["simulate", "sine", "--duration", "0.2", "-o", str(out), "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["samples"] == 201 == len(out.read_text().splitlines()) - 1


def test_estimate_json(tmp_path, capsys):
    inp = sample_csv(tmp_path / "in.csv", 2000)
    assert main(["estimate", str(inp), "-o", str(tmp_path / "o.csv"), "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["samples"] == 2000 and fig["bridged"] == 0 and 0 < fig["force_nrmse"] < 0.05


# -- exit codes and logging -----------------------------------------------------------------


def test_busload_over_budget_exits_3_and_json(capsys):
    assert main(["busload", "-b", "1000000"]) == 0
    capsys.readouterr()
    assert main(["busload", "-b", "125000"]) == ExitStatus.CHECK_FAILED
    assert "ABOVE" in capsys.readouterr().out
    assert main(["busload", "-b", "125000", "--json"]) == 3
    fig = json.loads(capsys.readouterr().out)
    assert fig["over_budget"] and fig["load"] > fig["budget"] and fig["messages"]
    assert main(["busload", "-b", "1000000", "--budget", "10%"]) == 3


def test_log_level_flags(tmp_path):
    from gateway.cli import build_parser, log_level

    p = build_parser()
    assert log_level(p.parse_args(["busload"])) == 20
    assert log_level(p.parse_args(["busload", "-v"])) == 10
    assert log_level(p.parse_args(["-q", "busload"])) == 30
    assert log_level(p.parse_args(["busload", "-qq"])) == 40
    assert log_level(p.parse_args(["busload", "--log-level", "error", "-v"])) == 40


def test_journald_priority_prefixes(tmp_path):
    err_file = tmp_path / "stderr"
    with open(err_file, "w") as fh:
        st = os.fstat(fh.fileno())
        env = dict(os.environ, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}")
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "gateway",
                "estimate",
                str(tmp_path / "no.csv"),
                "-o",
                str(tmp_path / "o.csv"),
            ],
            stderr=fh,
            env=env,
        )
    assert r.returncode == 2
    assert err_file.read_text().startswith("<3>error: ")
    with open(err_file, "w") as fh:  # another file: not the journal stream
        assert not under_journald(fh)
    import logging

    rec = logging.LogRecord("g", logging.WARNING, "", 0, "a\nb", (), None)
    assert JournalFormatter("%(message)s").format(rec) == "<4>a\n<4>b"


def test_devices_fifos_and_fd_links_are_written_in_place_never_replaced(tmp_path, capsys):
    import stat
    import threading

    from gateway.util.fsutil import written_in_place

    inp = sample_csv(tmp_path / "in.csv", 50)
    assert written_in_place("/dev/null") and written_in_place("/dev/stdout")
    assert not written_in_place(inp) and not written_in_place(tmp_path / "new.csv")
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    got: list[bytes] = []

    def read_fifo() -> None:
        with open(fifo, "rb") as fh:
            got.append(fh.read())

    reader = threading.Thread(target=read_fifo)
    reader.start()
    assert main(["estimate", str(inp), "-o", str(fifo)]) == 0
    reader.join(10)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and got[0].startswith(b"time_s,damper_force_n")
    with open(tmp_path / "sink.csv", "wb") as sink:
        link = tmp_path / "fd-link.csv"
        link.symlink_to(f"/proc/self/fd/{sink.fileno()}")
        assert main(["estimate", str(inp), "-o", str(link)]) == 0
    assert link.is_symlink() and (tmp_path / "sink.csv").read_bytes() == got[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "fd-link.csv",
        "in.csv",
        "out.fifo",
        "sink.csv",
    ]


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "sine", "-o", "x.csv", "--duration", "nan"],
        ["simulate", "sine", "-o", "x.csv", "--noise", "inf"],
        ["emulate", "--duration", "nan"],
        ["design", "--noise", "nan"],
    ],
)
def test_non_finite_numbers_on_the_command_line_are_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and "finite" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["estimate", "{inp}", "-o", "{out}", "--observer", "/dev/zero"],
        ["run", "-i", "virtual", "-c", "edges-z", "--observer", "/dev/zero"],
        ["run", "-i", "virtual", "-c", "edges-z", "--dbc", "/dev/zero"],
        ["emulate", "-i", "virtual", "-c", "edges-z", "--dbc", "/dev/zero"],
    ],
)
def test_dev_zero_as_a_file_a_library_reads_whole(tmp_path, capsys, argv):
    if "--dbc" in argv and argv[0] == "emulate":
        (tmp_path / "c.toml").write_text('[gateway]\ndbc = "/dev/zero"\n')
        argv = [*argv[:5], "--config", str(tmp_path / "c.toml")]
    inp = sample_csv(tmp_path / "in.csv", 20)
    argv = [a.format(inp=inp, out=tmp_path / "o.csv") for a in argv]
    assert main(argv) == 2
    clean_error(capsys, "/dev/zero", "not a regular file")
    assert not (tmp_path / "o.csv").exists()
