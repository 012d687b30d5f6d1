"""MCAP recording: round trip, a killed writer, replay identity, a full disk, bad files."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from gateway.cli import main
from gateway.codec import NetworkCodec
from gateway.config import Config
from gateway.loopback import run_lockstep
from gateway.observer import ObserverFile
from gateway.recording.reader import RecordingError, read_recordings
from gateway.recording.replay import rerun
from gateway.recording.review import bus_force_nrmse, summarize
from gateway.recording.writer import McapRecorder
from gateway.scenarios import load_scenario


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    sc = replace(load_scenario("iso-c"), duration_s=1.5)
    run = run_lockstep(sc, Config(stale_after_s=1.0, record_dir=out))
    return run, run.gateway.recorder.files


def test_round_trip_every_frame_and_signal(recorded):
    run, files = recorded
    assert len(files) == 1 and files[0].suffix == ".mcap"
    rec = read_recordings(files)
    assert not rec.unfinished
    sent = [(m.arbitration_id, bytes(m.data)) for m in run.frames]
    got = [(f.id, f.data) for f in rec.frames]
    assert sorted(got) == sorted(sent)                    # every frame, rx and tx
    with open(files[0], "rb") as fh:                       # the standard reader, with summary
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {"/can/" + rec.channel + "/rx", "/can/" + rec.channel + "/tx",
                "/observer/RL", "/can/" + rec.channel + "/decoded/ACCEL_RL"} <= topics
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema"
        frame_schema = next(json.loads(s.data) for s in summary.schemas.values()
                            if s.name == "can_msgs/Frame")
        assert frame_schema["properties"]["data"]["contentEncoding"] == "base64"
        names = {a.name for a in reader.iter_attachments()}
        assert names == {"damper_bench.dbc", "observer.json", "config.json"}
        decoded = [json.loads(m.data) for _, c, m in reader.iter_messages(
            topics=[f"/can/{rec.channel}/decoded/FORCE_RL"])]
    codec = NetworkCodec()
    first = next(m for m in run.frames if m.arbitration_id == codec["FORCE_RL"].frame_id)
    assert decoded[0]["DamperForce"] == pytest.approx(codec["FORCE_RL"].decode(first.data)["DamperForce"])
    est = rec.estimates["RL"]
    assert len(est) == 1501 and set(est[0]["states"]) >= {"deflection_m", "er_force_n"}


def test_review_nrmse_equals_the_runs(recorded, capsys):
    run, files = recorded
    s = summarize(read_recordings(files), NetworkCodec())
    assert s["corners"]["RL"]["force_nrmse"] == bus_force_nrmse(run.force_n, run.true_force_n, 1000.0)
    assert main(["review", *map(str, files), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["corners"]["RL"]["samples"] == 1501


def test_replay_is_identical_with_the_same_observer(recorded, default_observer):
    _, files = recorded
    rec = read_recordings(files)
    r = rerun(rec, default_observer, NetworkCodec(), ("RL",))
    assert r.all_identical and r.compared == 1501
    other = ObserverFile.from_dict(default_observer.to_dict())
    other.matrices["M"] = other.matrices["M"] * 1.2
    r = rerun(rec, other, NetworkCodec(), ("RL",))
    assert not r.all_identical and r.max_abs_diff_n > 0 and r.worst_index >= 0


def test_export_candump_and_blf(recorded, tmp_path):
    _, files = recorded
    log = tmp_path / "x.log"
    assert main(["export", *map(str, files), "-o", str(log)]) == 0
    first = log.read_text().splitlines()[0]
    assert first.startswith("(") and "#" in first
    blf = tmp_path / "x.blf"
    assert main(["export", *map(str, files), "-o", str(blf)]) == 0
    assert sum(1 for _ in can.BLFReader(str(blf))) == len(read_recordings(files).frames)


def _feed(recorder, n, t0):
    msg = can.Message(arbitration_id=0x102, data=bytes(6), is_extended_id=False)
    for k in range(n):
        msg.timestamp = t0 + k * 1e-3
        recorder.frame(msg, "rx")
        recorder.flush()


def test_killed_writer_loses_at_most_half_a_second(tmp_path):
    rec = McapRecorder(tmp_path, channel="kill", flush_interval_s=0.25)
    t0 = time.time()
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < 2.0:                  # 2 s of 1 kHz frames, paced
        _feed(rec, 10, t0 + k * 1e-3)
        k += 10
        time.sleep(0.01)
    os.kill(rec.process.pid, signal.SIGKILL)
    rec.process.wait()
    path = next(tmp_path.glob("*.mcap"))
    r = read_recordings([path])
    assert r.unfinished and "unfinished" in r.unfinished[0]
    got = len(r.frames)
    assert got > 0 and (k - got) / 1000.0 <= 0.5, (k, got)


def test_full_disk_stops_recording_not_estimation(tmp_path):
    # the writer process gets a 64 KiB file-size limit: writing past it fails (EFBIG)
    code = f"""
import resource, signal, sys, time, dataclasses
sys.path.insert(0, {str(Path.cwd())!r})
import gateway.recording.writer as w
real = w.subprocess.Popen
def limited(*a, **k):
    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (65536, 65536))
    return real(*a, preexec_fn=pre, **k)
w.subprocess.Popen = limited
from gateway.loopback import run_lockstep
from gateway.config import Config
from gateway.scenarios import load_scenario
sc = dataclasses.replace(load_scenario("iso-c"), duration_s=3.0)
run = run_lockstep(sc, Config(stale_after_s=1.0, record_dir={str(tmp_path)!r}))
print(len(run.force_n), run.gateway.corners["RL"].counters.accel, repr(run.gateway.recorder.failed))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    n, accel, failed = r.stdout.split(maxsplit=2)
    assert int(n) == int(accel) == 3001                   # every sample estimated
    assert failed.strip() != "None"                        # and recording failed, said so
    assert "recording stopped" in r.stderr or "recording had failed" in r.stderr


def test_bad_files_are_clear_errors(recorded, tmp_path, capsys):
    _, files = recorded
    data = files[0].read_bytes()
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match=r"junk.mcap: not an MCAP file \(at offset"):
        read_recordings([junk])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    r = read_recordings([cut])
    assert r.frames and "unfinished" in r.unfinished[0] and "offset" in r.unfinished[0]
    with open(files[0], "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[0]
    bad = bytearray(data)
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    bad[mid:mid + 64] = bytes(64)                          # zero a stretch inside a chunk
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(bad))
    assert main(["review", str(broken)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "broken.mcap: corrupt at offset" in err
    assert "Traceback" not in err
    assert main(["review", str(junk)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "junk.mcap" in err and "offset" in err


def test_rotation_by_size(tmp_path):
    rec = McapRecorder(tmp_path, channel="rot", flush_interval_s=0.05, rotate_bytes=20_000)
    t0 = time.time()
    for i in range(20):
        _feed(rec, 200, t0 + i * 0.2)
        time.sleep(0.06)
    rec.stop()
    assert len(rec.files) >= 2
    r = read_recordings(rec.files)
    assert len(r.frames) == 4000 and not r.unfinished


def test_replay_onto_a_bus_keeps_the_timing(recorded):
    from gateway.config import BusConfig
    from gateway.recording.replay import to_bus
    _, files = recorded
    rec = read_recordings(files)
    cfg = BusConfig("virtual", "replay-test")
    capture, bus = cfg.open(), cfg.open()
    rx = [f for f in rec.frames if f.direction == "rx"]
    t0 = time.monotonic()
    n = to_bus(rec, bus, speed=4.0)
    elapsed = time.monotonic() - t0
    got = []
    while (m := capture.recv(timeout=0.0)) is not None:
        got.append((m.arbitration_id, bytes(m.data)))
    bus.shutdown()
    capture.shutdown()
    assert n == len(rx) and got == [(f.id, f.data) for f in rx]
    span = (rx[-1].t - rx[0].t) / 4.0
    assert span * 0.9 <= elapsed <= span + 1.0
