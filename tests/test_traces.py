"""Trace files: every python-can log format out of a recording (export) and back in
(review, replay), the format decided from the name before any work."""

import json
from dataclasses import replace

import can
import pytest

from gateway.cli import main
from gateway.config import Config
from gateway.recording.export import output_format, output_formats
from gateway.recording.reader import RecordingError, RecordingSource, read_recordings
from gateway.sim import load_scenario
from gateway.sim.loopback import run_lockstep

ROUND_TRIP = [
    ".log",
    ".asc",
    ".blf",
    ".csv",
    ".trc",
    ".db",
    ".log.gz",
    ".asc.gz",
    ".csv.gz",
    ".trc.gz",
]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("traces")
    run_lockstep(
        replace(load_scenario("iso-c"), duration_s=1.2), Config(stale_after_s=1.0, record_dir=out)
    )
    files = sorted(out.glob("*.mcap"))
    return files, read_recordings(files).frames


@pytest.mark.parametrize("ext", ROUND_TRIP)
def test_export_and_read_back_the_same_frames(recorded, tmp_path, ext):
    files, frames = recorded
    out = tmp_path / f"x{ext}"
    assert main(["export", *map(str, files), "-o", str(out)]) == 0
    back = list(can.LogReader(out))
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in back] == [
        (f.id, f.data, f.is_extended) for f in frames
    ]
    t0, f0 = back[0].timestamp, frames[0].t  # ASC and TRC read back relative times
    assert [m.timestamp - t0 for m in back] == pytest.approx([f.t - f0 for f in frames], abs=2e-5)


@pytest.mark.parametrize("ext", [".log", ".asc", ".blf", ".csv", ".trc", ".db", ".log.gz"])
def test_review_and_replay_read_trace_files(recorded, tmp_path, ext, capsys):
    files, frames = recorded
    out = tmp_path / f"x{ext}"
    assert main(["export", *map(str, files), "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(["review", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert sum(s["frames"].values()) == len(frames)
    assert s["corners"]["RL"]["samples"] == 1201 and "force_nrmse" in s["corners"]["RL"]
    assert main(["replay", str(out), "--json"]) == 0  # the shipped observer ran it
    r = json.loads(capsys.readouterr().out)
    assert r["all_identical"] and r["compared"] == 1201


def test_export_to_standard_output(recorded, capfd):
    files, frames = recorded
    assert main(["export", *map(str, files), "-o", "-"]) == 0
    out, err = capfd.readouterr()
    lines = out.splitlines()
    assert len(lines) == len(frames) and lines[0].startswith("(") and "#" in lines[0]
    assert f"{len(frames)} frames -> -" in err
    assert main(["export", *map(str, files), "-o", "-", "--format", "asc"]) == 0
    assert "Begin Triggerblock" in capfd.readouterr().out


def test_formats_are_decided_from_the_name_first(tmp_path, capsys):
    assert output_formats() == sorted(output_formats()) and ".blf" in output_formats()
    assert output_format("a.log.gz").gzip and output_format("-").suffix == ".log"
    for bad in ("x.mcap", "x", "x.blf.gz"):
        with pytest.raises(Exception) as e:
            output_format(bad)
        assert str(bad) in str(e.value)
    assert main(["export", str(tmp_path / "none.mcap"), "-o", "-", "--format", "blf"]) == 2
    assert "standard output" in capsys.readouterr().err
    with pytest.raises(
        RecordingError,
        match=r"x.pcap: unknown recording format '.pcap' "
        r"\(expected .mcap, .asc, .blf",
    ):
        RecordingSource([tmp_path / "x.pcap"])
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"\0" * 100)
    assert main(["review", str(junk)]) == 2
    assert capsys.readouterr().err.startswith(f"error: {junk}")
