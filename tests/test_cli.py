import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import short_run

from gateway.cli import main
from gateway.offline import read_samples, write_csv

HEADER = "time_s,sprung_accel_mps2,unsprung_accel_mps2,duty_cycle"


def write_input(path, sim, rows=None, rate_step=1):
    sl = slice(0, rows, rate_step)
    write_csv(
        path,
        {
            "time_s": sim.time_s[sl],
            "sprung_accel_mps2": sim.accel[sl, 0],
            "unsprung_accel_mps2": sim.accel[sl, 1],
            "duty_cycle": sim.duty_cycle[sl],
            "true_damper_force_n": sim.force_n[sl],
        },
    )
    return path


@pytest.mark.slow
def test_csv_round_trip_through_simulate_and_estimate(tmp_path, capsys):
    inp, out = tmp_path / "in.csv", tmp_path / "out.csv"
    assert main(["simulate", "sine", "-o", str(inp), "--duration", "2"]) == 0
    assert main(["estimate", str(inp), "-o", str(out)]) == 0
    assert "force NRMSE" in capsys.readouterr().err
    samples = read_samples(inp)
    table = np.genfromtxt(out, delimiter=",", names=True)
    assert len(table) == len(samples) == 2001
    np.testing.assert_array_equal(table["time_s"], samples.time_s)
    err = table["damper_force_n"][500:] - samples.true_force_n[500:]
    assert np.sqrt(np.mean(err**2)) < 0.02 * np.ptp(samples.true_force_n)
    assert {"deflection_m", "deflection_velocity_mps", "body_force_n"} <= set(table.dtype.names)


def test_simulate_warns_of_accelerations_beyond_the_sensor(tmp_path, capsys):
    inp = tmp_path / "in.csv"
    assert main(["simulate", "iso-e-sweep", "-o", str(inp), "--duration", "2"]) == 0
    err = capsys.readouterr().err
    assert "warning: unsprung_accel_mps2:" in err and "outside the accelerometer's range" in err
    line = int(err.split("the first on line ")[1].split(",")[0])
    n = int(err.split("warning: unsprung_accel_mps2: ")[1].split(" ")[0])
    out = tmp_path / "out.csv"
    assert main(["estimate", str(inp), "-o", str(out)]) == 0  # estimated, flagged
    assert f"{n} samples with an acceleration outside" in capsys.readouterr().err
    flags = np.genfromtxt(out, delimiter=",", names=True)["saturated"]
    assert flags[line - 2] == 1 and flags.sum() >= n


def test_columns_in_any_order_and_extra_columns(tmp_path):
    p = tmp_path / "in.csv"
    p.write_text(
        "duty_cycle,extra,unsprung_accel_mps2,time_s,sprung_accel_mps2\n"
        "0.1,x,0.0,0.000,0.0\n0.1,y,0.1,0.001,0.2\n"
    )
    s = read_samples(p)
    np.testing.assert_array_equal(s.accel, [[0.0, 0.0], [0.2, 0.1]])


@pytest.mark.parametrize(
    "body,fragment",
    [
        ("time_s,sprung_accel_mps2,duty_cycle\n0,0,0\n", "missing column 'unsprung_accel_mps2'"),
        (
            HEADER + "\n0,0,0,0.1\n0.001,abc,0,0.1\n",
            "line 3, column 'sprung_accel_mps2': 'abc' is not a number",
        ),
        (HEADER + "\n0,0,nan,0.1\n", "line 2, column 'unsprung_accel_mps2': 'nan' is not finite"),
        (
            HEADER + "\n0,0,0,0.1\n0.001,0,inf,0.1\n",
            "line 3, column 'unsprung_accel_mps2': 'inf' is not finite",
        ),
        (
            HEADER + "\n0,0,0,0.1\n0.001,0,0,0.1\n0.001,0,0,0.1\n",
            "line 4, column 'time_s'.*strictly increasing",
        ),
        (
            HEADER + "\n0,0,0,0.1\n0.001,0,0,1.2\n",
            "line 3, column 'duty_cycle': 1.2 is outside \\[0, 1\\]",
        ),
        (HEADER + "\n", "no data rows"),
        ("", "empty file"),
        (HEADER + "\n0,0,0\n", "line 2: column 'duty_cycle' is missing"),
    ],
)
def test_bad_input_is_a_clear_error_and_no_output(tmp_path, capsys, body, fragment):
    inp, out = tmp_path / "in.csv", tmp_path / "out.csv"
    inp.write_text(body)
    assert main(["estimate", str(inp), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    assert __import__("re").search(fragment, err), err
    assert not out.exists() and list(tmp_path.iterdir()) == [inp]


def test_wrong_sample_rate_names_both_rates(tmp_path, capsys):
    sim = short_run()
    inp = write_input(tmp_path / "in.csv", sim, rows=600, rate_step=3)  # 333 Hz
    assert main(["estimate", str(inp), "-o", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert "333.333 Hz" in err and "1000 Hz" in err and "--rate 333" in err


def test_lost_samples_are_bridged(tmp_path, capsys):
    sim = short_run()
    inp = tmp_path / "in.csv"
    keep = np.r_[0:1000, 1003:2000]  # three samples lost
    write_csv(
        inp,
        {
            "time_s": sim.time_s[keep],
            "sprung_accel_mps2": sim.accel[keep, 0],
            "unsprung_accel_mps2": sim.accel[keep, 1],
            "duty_cycle": sim.duty_cycle[keep],
            "true_damper_force_n": sim.force_n[keep],
        },
    )
    assert main(["estimate", str(inp), "-o", str(tmp_path / "o.csv")]) == 0
    assert "3 missing samples bridged" in capsys.readouterr().err


def test_irregular_step_names_line_and_rates(tmp_path, capsys):
    p = tmp_path / "in.csv"
    rows = [f"{k * 0.001:.4f},0,0,0.1" for k in range(50)] + ["0.0505,0,0,0.1"]
    p.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    assert main(["estimate", str(p), "-o", str(tmp_path / "o.csv")]) == 2
    assert "line 52, column 'time_s': step of 1.5 ms" in capsys.readouterr().err


@pytest.mark.slow
def test_debug_shows_the_traceback_and_module_entry_point(tmp_path):
    missing = str(tmp_path / "nope.csv")
    r = subprocess.run(
        [sys.executable, "-m", "gateway", "estimate", missing, "-o", "x.csv"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "nope.csv" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "gateway", "--debug", "estimate", missing, "-o", "x.csv"],
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and "Traceback" in r.stderr


def test_usage_error_exit_status(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["design", "--rate", "fast"])
    assert exc.value.code == 2


@pytest.mark.slow
def test_design_writes_a_verified_file(tmp_path, capsys):
    out = tmp_path / "o.json"
    assert main(["design", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "verification: passed" in text and "certified γ" in text and out.exists()
    assert main(["design", "--method", "paper", "--out", str(tmp_path / "p.json")]) == 2
    assert "infeasible" in capsys.readouterr().err and not (tmp_path / "p.json").exists()


@pytest.mark.slow
def test_demo_json_has_a_row_per_run_and_its_review(tmp_path, capsys):
    import json

    sc = tmp_path / "short.toml"
    sc.write_text('name = "short"\nduration_s = 1.0\n[road]\nkind = "sine"\n')
    assert main(["demo", str(sc), "--json", "--out", str(tmp_path / "o")]) == 0
    d = json.loads(capsys.readouterr().out)
    (run,) = d["runs"]
    (review,) = d["reviews"]
    assert run["scenario"] == review["scenario"] == "short" and run["frames"] > 2000
    assert 0 < run["bus_nrmse"] == pytest.approx(review["force_nrmse"], rel=1e-9)


def _subcommands():
    from gateway.cli import build_parser

    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


@pytest.mark.parametrize("command", _subcommands())
def test_every_subcommand_prints_its_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    assert command in capsys.readouterr().out


@pytest.mark.slow
def test_demo_runs_a_vehicle_on_the_can_fd_bench_network(tmp_path, capsys):
    import json

    from gateway.recording.reader import read_recordings

    shipped = Path("gateway/data/scenarios/vehicle-iso-c.toml").read_text()
    sc = tmp_path / "car.toml"
    sc.write_text(
        shipped.replace('name = "vehicle-iso-c"', 'name = "car"').replace(
            "duration_s = 10.0", "duration_s = 1.2"
        )
    )
    assert main(["demo", str(sc), "--json", "--out", str(tmp_path / "o")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert sorted(r["corner"] for r in d["runs"]) == ["FL", "FR", "RL", "RR"]
    for run, review in zip(d["runs"], d["reviews"], strict=True):  # truth read from TRUTH
        assert 0 < run["bus_nrmse"] == pytest.approx(review["force_nrmse"], rel=1e-9)
    rec = read_recordings(sorted((tmp_path / "o" / "recordings" / "car").glob("*.mcap")))
    frames = list(rec.frames)
    assert len(frames) > 4 * 1200 and all(f.is_fd for f in frames)


def test_demo_refuses_a_run_shorter_than_its_nrmse_skips(tmp_path, capsys):
    sc = tmp_path / "blip.toml"
    sc.write_text('name = "blip"\nduration_s = 0.3\n[road]\nkind = "sine"\n')
    assert main(["demo", str(sc), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "'blip'" in err and "duration_s = 0.3" in err and "Traceback" not in err


def test_estimate_into_a_full_disk_is_one_error_line_and_the_estimate_of_a_file_is_exact(
    tmp_path, capsys
):
    inp = write_input(tmp_path / "in.csv", short_run())
    assert main(["estimate", str(inp), "-o", "/dev/full"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: /dev/full: cannot write: ") and err.count("\n") == 1
    # what the three threads write is the observer's estimate, row for row, bit for bit
    out = tmp_path / "out.csv"
    assert main(["estimate", str(inp), "-o", str(out)]) == 0
    from gateway.observer import ObserverFile
    from gateway.offline import format_block
    from gateway.offline.estimate import estimate

    est = estimate(read_samples(inp), ObserverFile.load())
    lines = out.read_bytes().split(b"\n", 1)
    assert lines[0].decode().split(",") == est.names()
    assert lines[1] == format_block(est.table())
