"""Fleet review: the same table in one process, on a local cluster and on a separate
scheduler and worker; unreadable recordings are rows with their error; the command."""

import csv
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from gateway.bus.codec import NetworkCodec
from gateway.cli import main
from gateway.config import Config
from gateway.offline.fleet import (
    COLUMNS,
    find_recordings,
    review_fleet,
    review_on,
    review_path,
    to_csv,
)
from gateway.recording.reader import read_recordings
from gateway.recording.review import summarize
from gateway.sim import load_scenario
from gateway.sim.loopback import run_lockstep
from gateway.util.deps import install_hint
from gateway.util.parallel import BATCH_BYTES, engine, size_batches

distributed = pytest.importorskip("distributed", reason="needs the fleet extra (dask.distributed)")


@pytest.fixture(scope="session")
def fleet_dir(tmp_path_factory) -> Path:
    """Three recorded lockstep runs (two scenarios, two seeds), a file of random bytes, a file
    cut inside its first chunk and one cut half-way."""
    root = tmp_path_factory.mktemp("fleet")
    for i, (name, seed) in enumerate((("iso-c", 1), ("iso-c", 2), ("sine", 1))):
        sc = replace(load_scenario(name), duration_s=1.5).with_overrides(seed=seed)
        run_lockstep(sc, Config(stale_after_s=1.0, record_dir=root / f"car{i}" / name))
    good = sorted(root.rglob("*.mcap"))
    assert len(good) == 3
    bad = root / "bad"
    bad.mkdir()
    (bad / "random.mcap").write_bytes(os.urandom(4096))
    data = good[0].read_bytes()
    (bad / "cut-early.mcap").write_bytes(data[:2000])
    with open(good[0], "rb") as fh:  # half-way through the frames, after the attachments
        start = make_reader(fh).get_summary().chunk_indexes[0].chunk_start_offset
    (bad / "cut-half.mcap").write_bytes(data[: start + (len(data) - start) // 2])
    (root / "notes.txt").write_text("not a recording")  # not taken from a directory
    return root


@pytest.fixture(scope="session")
def serial(fleet_dir):
    return review_fleet([fleet_dir], workers=0)


def _by_name(result):
    return {
        (
            Path(r["path"]).name if "bad" in r["path"] else Path(r["path"]).parent.parent.name,
            r["corner"],
        ): r
        for r in result.rows
    }


@pytest.mark.slow
def test_one_row_per_recording_and_corner(fleet_dir, serial):
    assert serial.recordings == 6 and len(serial.rows) == 6 and serial.engine == "in-process"
    rows = _by_name(serial)
    for car in ("car0", "car1", "car2"):
        r = rows[car, "RL"]
        assert r["error"] is None and r["samples"] == 1501
        rec = read_recordings([r["path"]])
        s = summarize(rec, NetworkCodec())["corners"]["RL"]
        assert r["force_nrmse"] == s["force_nrmse"] and 0 < r["force_nrmse"] < 0.05
        assert r["latency_p99_us"] == s["latency_us"]["p99"]
        assert sum(r[f"share_{k}"] for k in ("INIT", "OK", "STALE", "DEGRADED")) == pytest.approx(
            1.0
        )
        assert r["share_INIT"] == s["status_share"]["INIT"] > 0
        counters = rec.counters[-1]["RL"]
        assert r["rejected_frames"] == counters["bad_crc"] + counters["repeated"] == 0
        assert r["lost_frames"] == counters["lost"] == 0
        last = rec.estimates["RL"][-1]["states"]
        assert {k: r[f"final_{k}"] for k in last} == last  # the estimate at the end
    assert rows["car0", "RL"]["force_nrmse"] != rows["car1", "RL"]["force_nrmse"]
    assert list(serial.columns[: len(COLUMNS)]) == list(COLUMNS)
    assert serial.columns[-1].startswith("final_")


@pytest.mark.slow
def test_unreadable_recordings_are_rows_with_their_error(fleet_dir, serial):
    rows = _by_name(serial)
    assert "not an MCAP file" in rows["random.mcap", ""]["error"]
    assert "random.mcap" in rows["random.mcap", ""]["error"]
    assert rows["cut-early.mcap", ""]["error"]  # nothing readable in it
    half = rows["cut-half.mcap", "RL"]  # read up to where it ends
    assert half["error"] is None and "unfinished" in half["unfinished"]
    assert 0 < half["samples"] < 1501
    assert {r["path"] for r in serial.errors} == {
        str(p) for p in find_recordings([fleet_dir / "bad"])
    } - {half["path"]}


def test_review_path_never_raises(tmp_path):
    (tmp_path / "empty.mcap").write_bytes(b"")
    (r,) = review_path(str(tmp_path / "empty.mcap"))
    assert "empty.mcap" in r["error"]
    (r,) = review_path(str(tmp_path / "gone.mcap"))
    assert "gone.mcap: cannot read" in r["error"]


@pytest.mark.slow
def test_local_cluster_of_two_workers_gives_the_same_table(fleet_dir, serial):
    res = review_fleet([fleet_dir], workers=2)
    assert res.engine == "LocalCluster(2)" and res.workers == 2
    assert to_csv(res) == to_csv(serial)
    assert res.bytes_read == serial.bytes_read > 0
    assert res.bytes_sent + res.bytes_returned < res.bytes_read / 20  # paths out, rows back
    with engine(workers=2) as eng:
        for batch in (4, [1, 3, 2]):  # several recordings a task: the same table
            assert to_csv(review_on(eng, find_recordings([fleet_dir]), batch=batch)) == to_csv(
                serial
            )
        assert eng.map(divmod, [7, 9, 11], 4, batch=2) == [(1, 3), (2, 1), (2, 3)]
        with pytest.raises(ZeroDivisionError):
            eng.map(divmod, [1, 2], 0)
        assert (
            eng.map(divmod, [1, 2], 0, failed=lambda x, err: type(err).__name__)
            == ["ZeroDivisionError"] * 2
        )


@given(
    sizes=st.lists(st.integers(0, 3_000_000), max_size=60),
    workers=st.integers(1, 8),
)
def test_size_batches_cover_every_recording_once_in_order(sizes, workers):
    batches = size_batches(sizes, workers)
    assert sum(batches) == len(sizes) and all(b >= 1 for b in batches)
    most = max(1, len(sizes) // (4 * workers))
    assert all(b <= most for b in batches)
    a = 0
    for b in batches[:-1]:  # every task but the last reads the target, or is full
        assert sum(sizes[a : a + b]) >= BATCH_BYTES or b == most
        assert b == 1 or sum(sizes[a : a + b - 1]) < BATCH_BYTES  # and no more than it needs
        a += b


def _wait_for(path: Path, procs, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        for p in procs:
            assert p.poll() is None, p.stderr.read().decode()[-2000:]
        assert time.monotonic() < deadline, f"{path} not written in {timeout_s} s"
        time.sleep(0.1)


@pytest.mark.slow
def test_separate_scheduler_and_worker_give_the_same_table(fleet_dir, serial, tmp_path, capsys):
    dask_cmd = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    worker_cmd = [sys.executable, "-m", "distributed.cli.dask_worker"]
    sched_file = tmp_path / "scheduler.json"
    procs = [
        subprocess.Popen(
            [
                *dask_cmd,
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
    ]
    try:
        _wait_for(sched_file, procs, 60)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        assert (
            main(
                [
                    "fleet",
                    str(fleet_dir / "car0"),
                    "--out",
                    str(tmp_path / "none"),
                    "--scheduler",
                    address,
                    "--connect-timeout",
                    "1",
                ]
            )
            == 2
        )
        assert "has no worker (waited 1 s)" in capsys.readouterr().err
        procs.append(
            subprocess.Popen(
                [
                    *worker_cmd,
                    address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
        )
        from distributed import Client

        with Client(address, timeout=30) as client:
            client.wait_for_workers(1, timeout=60)
        out = tmp_path / "out"
        assert (
            main(["fleet", str(fleet_dir), "--out", str(out), "--scheduler", address, "--json"])
            == 3
        )
        s = json.loads(capsys.readouterr().out)
        assert s["engine"] == address and s["workers"] == 1 and s["recordings"] == 6
        assert (out / "fleet.csv").read_text() == to_csv(serial)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.slow
def test_command_writes_the_table_plot_and_worst(fleet_dir, serial, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["fleet", str(fleet_dir), "--out", str(out), "--workers", "0", "--worst", "4"]) == 3
    text = capsys.readouterr().out
    assert text.startswith("6 recordings, 6 rows, 2 unreadable; in-process")
    assert "worst:" in text and f"wrote {out / 'fleet.csv'}" in text
    assert (out / "fleet.csv").read_text() == to_csv(serial)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary left
    worst = list(csv.DictReader((out / "worst.csv").open()))
    assert len(worst) == 4
    assert [bool(w["error"]) for w in worst] == [True, True, False, False]
    ranked = sorted(
        (r for r in serial.rows if r.get("force_nrmse")), key=lambda r: -r["force_nrmse"]
    )
    assert float(worst[2]["force_nrmse"]) == ranked[0]["force_nrmse"]
    assert (out / "fleet.png").stat().st_size > 10_000
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(out / "fleet.parquet").to_pylist()
    assert [r["force_nrmse"] for r in table] == [r.get("force_nrmse") for r in serial.rows]
    # only good recordings: exit 0
    assert (
        main(
            [
                "fleet",
                str(fleet_dir / "car0"),
                str(fleet_dir / "car2"),
                "--out",
                str(out),
                "--workers",
                "0",
                "--json",
            ]
        )
        == 0
    )
    s = json.loads(capsys.readouterr().out)
    assert (
        s["recordings"] == 2
        and s["unreadable"] == 0
        and s["outputs"]["csv"] == str(out / "fleet.csv")
    )


def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys):
    assert main(["fleet", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {tmp_path / 'nowhere'}: no such file or directory\n"
    (tmp_path / "empty").mkdir()
    assert main(["fleet", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "no recordings (.mcap, .asc, .blf" in capsys.readouterr().err
    assert main(["fleet", str(tmp_path), "--out", str(tmp_path / "o"), "--worst", "-1"]) == 2
    assert "--worst -1: expected >= 0" in capsys.readouterr().err
    assert main(["fleet", str(tmp_path), "--out", str(tmp_path / "o"), "--workers", "-2"]) == 2
    assert "workers = -2: expected ≥ 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_an_unreachable_scheduler_is_an_error(fleet_dir, tmp_path, capsys):
    assert (
        main(
            [
                "fleet",
                str(fleet_dir / "car0"),
                "--out",
                str(tmp_path / "o"),
                "--scheduler",
                "tcp://127.0.0.1:1",
                "--connect-timeout",
                "1",
            ]
        )
        == 2
    )
    assert capsys.readouterr().err.startswith(
        "error: cannot reach the dask scheduler at tcp://127.0.0.1:1"
    )
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_without_dask_it_runs_in_one_process_and_says_how_to_scale_out(fleet_dir, tmp_path):
    code = (
        "import sys; sys.modules['distributed'] = None\n"
        "from gateway.cli import main\n"
        f"sys.exit(main(['fleet', {str(fleet_dir / 'car0')!r}, '--out', {str(tmp_path)!r}]))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert install_hint("fleet") in r.stderr
    assert "in-process" in r.stdout and (tmp_path / "fleet.csv").exists()
    code = code.replace("'--out'", "'--scheduler', 'tcp://127.0.0.1:1', '--out'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--scheduler needs dask.distributed" in r.stderr


@pytest.mark.slow
@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_a_damaged_recording_is_rows_never_an_exception(fleet_dir, tmp_path, data):
    """Cut anywhere, bytes overwritten anywhere: rows with a corner and figures, or one row
    with an error naming the file, never an exception."""
    good = sorted((fleet_dir / "car0").rglob("*.mcap"))[0].read_bytes()
    cut = data.draw(st.integers(0, len(good)), label="cut")
    b = bytearray(good[:cut])
    if b and data.draw(st.booleans(), label="overwrite"):
        at = data.draw(st.integers(0, len(b) - 1), label="at")
        junk = data.draw(st.binary(min_size=1, max_size=64), label="junk")
        b[at : at + len(junk)] = junk
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(b))
    rows = review_path(str(path))
    assert rows and all(r["path"] == str(path) for r in rows)
    for r in rows:
        if r["error"]:
            assert len(rows) == 1 and r["corner"] == "" and "damaged.mcap" in r["error"]
        else:
            assert r["corner"] == "RL" and 0 < r["samples"] <= 1501
