"""MCAP recording: round trip, a killed writer, replay identity, a full disk, bad files."""

import base64
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import mcap_bytes, wait_for
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader

from gateway.bus.codec import NetworkCodec
from gateway.cli import main
from gateway.config import Config
from gateway.observer import ObserverFile
from gateway.recording.reader import RecordingError, read_recordings
from gateway.recording.replay import rerun
from gateway.recording.review import bus_force_nrmse, summarize
from gateway.recording.writer import McapRecorder
from gateway.runtime import Step
from gateway.sim import load_scenario
from gateway.sim.loopback import run_lockstep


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
    assert sorted(got) == sorted(sent)  # every frame, rx and tx
    with open(files[0], "rb") as fh:  # the standard reader, with summary
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {
            "/can/" + rec.channel + "/rx",
            "/can/" + rec.channel + "/tx",
            "/observer/RL",
            "/can/" + rec.channel + "/decoded/ACCEL_RL",
        } <= topics
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema"
        frame_schema = next(
            json.loads(s.data) for s in summary.schemas.values() if s.name == "can_msgs/Frame"
        )
        assert frame_schema["properties"]["data"]["contentEncoding"] == "base64"
        names = {a.name for a in reader.iter_attachments()}
        assert names == {"damper_bench.dbc", "observer.json", "config.json"}
        decoded = [
            json.loads(m.data)
            for _, c, m in reader.iter_messages(topics=[f"/can/{rec.channel}/decoded/FORCE_RL"])
        ]
    codec = NetworkCodec()
    first = next(m for m in run.frames if m.arbitration_id == codec["FORCE_RL"].frame_id)
    expected = codec["FORCE_RL"].decode(first.data)["DamperForce"]
    assert decoded[0]["DamperForce"] == pytest.approx(expected)
    est = rec.estimates["RL"]
    assert len(est) == 1501 and set(est[0]["states"]) >= {"deflection_m", "er_force_n"}


def test_review_nrmse_equals_the_runs(recorded, capsys):
    run, files = recorded
    s = summarize(read_recordings(files), NetworkCodec())
    assert s["corners"]["RL"]["force_nrmse"] == pytest.approx(
        bus_force_nrmse(run.force_n, run.true_force_n, 1000.0), rel=1e-12
    )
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
    wait_for(
        lambda: any(p.stat().st_size for p in tmp_path.glob("*.mcap")), "the writer has started"
    )
    t0 = time.time()
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < 2.0:  # 2 s of 1 kHz frames, paced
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


@pytest.mark.slow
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
from gateway.sim.loopback import run_lockstep
from gateway.config import Config
from gateway.sim import load_scenario
sc = dataclasses.replace(load_scenario("iso-c"), duration_s=3.0)
run = run_lockstep(sc, Config(stale_after_s=1.0, record_dir={str(tmp_path)!r}))
print(len(run.force_n), run.gateway.corners["RL"].counters.accel, repr(run.gateway.recorder.failed))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    n, accel, failed = r.stdout.split(maxsplit=2)
    assert int(n) == int(accel) == 3001  # every sample estimated
    assert failed.strip() != "None"  # and recording failed (no file fits the limit): said once
    said = [line for line in r.stderr.splitlines() if "recording" in line and "ERROR" in line]
    assert len(said) == 1 and "File too large (the file-size limit" in said[0], r.stderr
    assert "writer process is gone" not in r.stderr and "had failed" not in r.stderr


def test_bad_files_are_clear_errors(recorded, tmp_path, capsys):
    _, files = recorded
    data = files[0].read_bytes()
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match=r"junk.mcap: not an MCAP file \(at offset"):
        read_recordings([junk])
    with open(files[0], "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[0]
    cut = tmp_path / "cut.mcap"  # half-way through the frames (the observer file comes first)
    start = chunk.chunk_start_offset
    cut.write_bytes(data[: start + (len(data) - start) // 2])
    r = read_recordings([cut])
    assert r.frames and "unfinished" in r.unfinished[0] and "offset" in r.unfinished[0]
    bad = bytearray(data)
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    bad[mid : mid + 64] = bytes(64)  # zero a stretch inside a chunk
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
        size = mcap_bytes(tmp_path)
        _feed(rec, 200, t0 + i * 0.2)
        wait_for(lambda: mcap_bytes(tmp_path) > size, "the writer flushed")  # noqa: B023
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


# --- bad recordings, clean errors, exit codes ------------------------------------------------


def rewrite(src: Path, dst: Path, *, message=None, attachment=None) -> Path:
    """A copy of a recording through the mcap library, each message or attachment passed
    through the given function (returning new bytes) on the way."""
    from mcap.writer import Writer

    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = make_reader(fh)
        summary = reader.get_summary()
        w = Writer(out)
        w.start()
        schemas = {
            sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        chans = {
            cid: w.register_channel(c.topic, c.message_encoding, schemas[c.schema_id])
            for cid, c in summary.channels.items()
        }
        for a in reader.iter_attachments():
            data = attachment(a.name, a.data) if attachment else a.data
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, data)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        for _, ch, m in reader.iter_messages(log_time_order=False):
            data = message(ch.topic, m.data) if message else m.data
            w.add_message(chans[ch.id], m.log_time, data, m.publish_time, m.sequence)
        w.finish()
    return dst


def _short_force(topic, data):
    d = json.loads(data)
    if topic.endswith("/tx") and d["id"] == NetworkCodec()["FORCE_RL"].frame_id:
        d["data"] = base64.b64encode(base64.b64decode(d["data"])[:5]).decode()
    return json.dumps(d).encode()


@pytest.mark.slow
def test_wrong_length_force_frames(recorded, tmp_path, capsys):
    _, files = recorded
    bad = rewrite(files[0], tmp_path / "short.mcap", message=_short_force)
    assert main(["review", str(bad), "--json"]) == 0  # counted and left out
    s = json.loads(capsys.readouterr().out)
    assert s["malformed"] == {"tx FORCE_RL": 1501} and "force_nrmse" not in s["corners"]["RL"]
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "short.mcap: force frame 0" in err
    assert "FORCE_RL (0x122) has 5 bytes, the DBC says 8" in err and "Traceback" not in err


def test_replay_of_an_observer_attachment_with_nan(recorded, tmp_path, capsys):
    _, files = recorded

    def nan_observer(name, data):
        if name != "observer.json":
            return data
        d = json.loads(data)
        d["matrices"]["M"][0][0] = float("nan")
        return json.dumps(d).encode()

    bad = rewrite(files[0], tmp_path / "nan.mcap", attachment=nan_observer)
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "nan.mcap (attachment observer.json)" in err
    assert "Traceback" not in err


def default_observer_bytes() -> bytes:
    from gateway.observer import default_observer_path

    return default_observer_path().read_bytes()


def test_replay_of_a_cut_recording(recorded, tmp_path, capsys):
    _, files = recorded
    data = files[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    start = len(default_observer_bytes())  # the observer file, attached ahead of the frames
    cut.write_bytes(data[: start + int((len(data) - start) * 0.4)])
    assert main(["replay", str(cut), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["truncated"] and r["all_identical"] and r["differ"] == 0
    assert r["compared"] > 100 and r["worst_index"] == -1 and r["unfinished"]
    assert main(["replay", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "identical:" in out and "frame -1" not in out and "differ" not in out


@pytest.mark.slow
def test_replay_exit_status_when_frames_differ(recorded, tmp_path, default_observer, capsys):
    _, files = recorded
    other = ObserverFile.from_dict(default_observer.to_dict())
    other.matrices["M"] = other.matrices["M"] * 1.05  # certified; ×1.2 is refused: unstable
    path = other.save(tmp_path / "other.json")
    assert main(["replay", *map(str, files), "--observer", str(path)]) == 3
    assert "force frames differ; largest force difference" in capsys.readouterr().out
    assert main(["replay", *map(str, files), "--observer", str(path), "--json"]) == 3
    r = json.loads(capsys.readouterr().out)
    assert r["differ"] > 0 and not r["all_identical"] and r["first_diff_index"] >= 0


# --- export: the target ------------------------------------------------------------------------


def test_export_replaces_a_planted_link_never_writes_through_it(recorded, tmp_path):
    _, files = recorded
    victim = tmp_path / "victim"
    victim.write_text("keep me")
    (tmp_path / "x.log").symlink_to(victim)
    for name in (".x.log.tmp.log", ".x.log.tmp", "x.log.tmp"):  # the old fixed names too
        (tmp_path / name).symlink_to(victim)
    assert main(["export", *map(str, files), "-o", str(tmp_path / "x.log")]) == 0
    assert victim.read_text() == "keep me"
    assert not (tmp_path / "x.log").is_symlink() and (tmp_path / "x.log").stat().st_size > 0
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")) == [
        ".x.log.tmp",
        "x.log.tmp",
    ]  # nothing of ours left


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_export_mode_follows_the_umask(recorded, tmp_path, umask):
    _, files = recorded
    old = os.umask(umask)
    try:
        assert main(["export", *map(str, files), "-o", str(tmp_path / "x.asc")]) == 0
    finally:
        os.umask(old)
    assert (tmp_path / "x.asc").stat().st_mode & 0o777 == 0o666 & ~umask


def test_export_refuses_its_input_and_unknown_formats_first(recorded, tmp_path, capsys):
    _, files = recorded
    link = tmp_path / "same.mcap"
    link.symlink_to(files[0])
    before = files[0].read_bytes()
    assert main(["export", str(files[0]), "-o", str(link), "--format", "log"]) == 2
    assert "is the input" in capsys.readouterr().err and files[0].read_bytes() == before
    assert main(["export", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "x.xyz")]) == 2
    err = capsys.readouterr().err  # the format, before the input
    assert "unknown export format '.xyz'" in err and ".asc" in err and ".trc" in err
    assert not list(tmp_path.glob("x.*"))


# --- stops: the recording finished whatever is signalled ----------------------------------------


@pytest.mark.parametrize(
    "how", ["SIGTERM to the group", "SIGINT to the group", "SIGTERM to the daemon"]
)
def test_recording_finished_on_every_stop(tmp_path, how):
    exe = Path(sys.executable).parent / "damper-gateway"
    p = subprocess.Popen(
        [str(exe), "run", "-i", "virtual", "-c", "stop", "--record", str(tmp_path)],
        start_new_session=True,
        stderr=subprocess.PIPE,
        text=True,
    )
    path = wait_for(lambda: next(tmp_path.glob("*.mcap"), None), "the recording started")

    def counters_on_disk() -> bool:
        try:
            return len(read_recordings([path]).counters) >= 2
        except RecordingError:  # its header not written yet
            return False

    wait_for(counters_on_disk, "a counters record or two")
    sig = signal.SIGINT if "SIGINT" in how else signal.SIGTERM
    if "group" in how:  # as systemd's KillMode=control-group, or Ctrl-C
        os.killpg(p.pid, sig)
    else:
        os.kill(p.pid, sig)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    (path,) = tmp_path.glob("*.mcap")
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert summary.statistics.message_count >= 2
        assert sum(1 for _ in reader.iter_messages(topics=["/gateway/counters"])) >= 2
    assert not read_recordings([path]).unfinished


def test_the_unit_signals_the_daemon_only():
    text = Path("systemd/damper-gateway.service").read_text()
    assert "\nKillMode=mixed\n" in text


# --- time: lockstep runs on the sample clock ----------------------------------------------------


@pytest.mark.slow
def test_lockstep_recording_in_sample_time(tmp_path, capsys):
    sc = replace(load_scenario("iso-c"), duration_s=2.0)
    run = run_lockstep(sc, Config(stale_after_s=1.0, record_dir=tmp_path / "r"))
    files = run.gateway.recorder.files
    assert main(["review", *map(str, files), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    # 2001 samples over 2 s; a HEALTH frame after the last one is logged a period later
    assert s["time"] == "sample" and s["duration_s"] == pytest.approx(2.0, abs=1.01e-3)
    assert s["corners"]["RL"]["gaps"]["count"] == 0
    assert s["corners"]["RL"]["force_nrmse"] == pytest.approx(
        bus_force_nrmse(run.force_n, run.true_force_n, 1000.0), rel=1e-12
    )
    rec = read_recordings(files)
    assert all(f.wall_t is not None for f in rec.frames)  # the bus time kept as well
    assert main(["replay", *map(str, files)]) == 0
    capsys.readouterr()
    out = tmp_path / "x.log"
    assert main(["export", *map(str, files), "-o", str(out)]) == 0
    accel = NetworkCodec()["ACCEL_RL"].frame_id
    t = np.array([m.timestamp for m in can.LogReader(out) if m.arbitration_id == accel])
    assert len(t) == 2001 and np.allclose(np.diff(t), 1e-3, atol=2e-6)


@pytest.mark.slow
def test_review_and_replay_take_corners_and_names_from_the_recording(tmp_path, capsys):
    cfg = Config(stale_after_s=1.0, record_dir=tmp_path, corners=("FR",))
    run_lockstep(replace(load_scenario("sine"), duration_s=1.2), cfg)
    files = sorted(tmp_path.glob("*.mcap"))
    assert main(["review", *map(str, files), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert list(s["corners"]) == ["FR"] and s["corners"]["FR"]["samples"] == 1201
    assert main(["replay", *map(str, files), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["compared"] == 1201


# --- the recorder interface -------------------------------------------------------------------


def test_null_recorder_and_the_one_argument_step(tmp_path):
    from gateway.runtime import NullRecorder, Recorder, Step

    null = NullRecorder()
    assert isinstance(null, Recorder) and not null.active and null.files == []
    rx = can.Message(arbitration_id=0x102, data=bytes(range(6)), timestamp=1.0)
    tx = can.Message(arbitration_id=0x122, data=bytes(range(8)), timestamp=1.0001)
    step = Step(rx, tx, "RL", 12.5, 1, 7, 80.0, np.array([0.1, 0.2]), np.arange(5.0))
    null.step(step), null.frame(rx, "rx"), null.counters({}, 1.0), null.flush(), null.stop()
    rec = McapRecorder(tmp_path, channel="step", state_names=tuple(f"x{i}" for i in range(5)))
    assert isinstance(rec, Recorder) and rec.active
    rec.step(step)
    rec.step(rx, tx, "RL", 12.5, 1, 7, 80.0, np.array([0.1, 0.2]), np.arange(5.0))  # earlier form
    rec.flush()
    rec.stop()
    r = read_recordings(rec.files)
    assert [(f.direction, f.id, f.data) for f in r.frames] == [
        ("rx", 0x102, bytes(range(6))),
        ("tx", 0x122, bytes(range(8))),
    ] * 2
    a, b = r.estimates["RL"]
    assert a == b and a["force_n"] == 12.5 and a["states"]["x4"] == 4.0 and a["samples"] == 7


def test_record_into_a_file_or_an_impossible_directory(tmp_path, capsys):
    plain = tmp_path / "plain"
    plain.write_text("")
    for target, why in ((plain, "not a directory"), (plain / "sub", "Not a directory")):
        with pytest.raises(RecordingError, match=f"{target}: cannot record there: {why}"):
            McapRecorder(target)
        assert main(["run", "-i", "virtual", "-c", "norec", "--record", str(target)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and "cannot record there" in err and "Traceback" not in err


def test_review_plot_checked_before_any_work_and_drawn(recorded, tmp_path, capsys):
    _, files = recorded
    assert (
        main(["review", str(tmp_path / "missing.mcap"), "--plot", str(tmp_path / "no" / "x.png")])
        == 2
    )
    assert "no directory" in capsys.readouterr().err  # the plot, before the input
    png = tmp_path / "review.png"
    assert main(["review", *map(str, files), "--plot", str(png), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["plot"] == str(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_bad_flags_and_metadata_are_clean_errors(recorded, tmp_path, capsys):
    _, files = recorded
    for argv in (
        ["replay", str(files[0]), "--bus", "-i", "virtual", "--speed", "0"],
        ["review", str(files[0]), "--rate", "-1"],
        ["export", str(files[0]), "-o", "/dev/null"],
        ["replay", str(files[0]), "--corners", "XX"],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("error: ") and "Traceback" not in err, argv

    from mcap.writer import Writer

    out = tmp_path / "names.mcap"
    with open(files[0], "rb") as fh, open(out, "wb") as dst:  # metadata: a bad template
        reader = make_reader(fh)
        w = Writer(dst)
        w.start()
        for m in reader.iter_metadata():
            w.add_metadata(m.name, {**m.metadata, "messages": '{"accel": "ACCEL_{corner}_{x}"}'})
        w.finish()
    assert main(["replay", str(out)]) == 2
    err = capsys.readouterr().err
    assert "metadata damper-gateway.messages.accel = 'ACCEL_{corner}_{x}'" in err


def test_a_second_run_in_the_same_second_never_overwrites(tmp_path):
    first, second = McapRecorder(tmp_path, channel="a"), McapRecorder(tmp_path, channel="b")
    _feed(first, 10, time.time())
    _feed(second, 20, time.time())
    first.stop(), second.stop()
    assert len({*first.files, *second.files}) == 2
    counts = sorted(len(read_recordings([f]).frames) for f in (*first.files, *second.files))
    assert counts == [10, 20]


def test_replay_identical_across_a_stale_frame_of_the_run(tmp_path, default_observer):
    """A STALE frame sent by the run's timer took a counter value: replay follows it."""
    from gateway.runtime import Gateway

    codec = NetworkCodec()
    gw = Gateway(Config(stale_after_s=0.05), observer=default_observer, codec=codec)
    loop = gw.corners["RL"]
    rec = McapRecorder(
        tmp_path,
        channel="stale",
        state_names=default_observer.state_names,
        attachments={
            "config.json": ("application/json", json.dumps({"stale_after_s": 0.05}).encode())
        },
    )
    rng = np.random.default_rng(3)
    t = 100.0
    stale_sent = 0
    for k in range(400):
        t += 1e-3 if k != 200 else 0.2  # a pause: the timer fires
        stale = loop.tick(t)
        if stale is not None:
            msg = can.Message(
                arbitration_id=loop.force.frame_id, data=stale, is_extended_id=False, timestamp=t
            )
            rec.frame(msg, "tx")
            stale_sent += 1
        data = loop.accel.encode(
            {"SprungAccel": float(rng.normal(0, 2)), "UnsprungAccel": float(rng.normal(0, 9))}, k
        )
        rx = can.Message(
            arbitration_id=loop.accel.frame_id, data=data, is_extended_id=False, timestamp=t
        )
        tx = gw.handle(rx, t)
        tx.timestamp = t
        rec.step(
            loop.step_record(rx, tx, 1e-5)
            if hasattr(loop, "step_record")
            else Step(
                rx,
                tx,
                "RL",
                loop.force_n,
                int(loop.status),
                loop.samples,
                10.0,
                loop.observer.innovation,
                loop.observer.x,
            )
        )
        rec.flush()
    rec.stop()
    assert stale_sent == 1
    r = rerun(read_recordings(rec.files), default_observer, codec, ("RL",))
    assert r.all_identical and r.compared == 400 and r.stale_frames == 1, r


def test_review_latency_quantiles_in_memory_that_does_not_grow():
    from gateway.recording.review import LogHistogram, _Corner

    rng = np.random.default_rng(3)
    lat = rng.lognormal(np.log(80.0), 0.4, 200_000)
    corner = _Corner("FL", None, None, None, None, 1000.0)
    size = len(corner.latency.counts)
    for v in lat:
        corner.latency.add(v)
    assert len(corner.latency.counts) == size  # the same memory for 200 000 values as for 0
    got = corner.summary()["latency_us"]
    for key, exact in (("median", np.median(lat)), ("p99", np.percentile(lat, 99))):
        assert abs(got[key] / exact - 1) < 1e-3, (key, got[key], exact)
    assert got["max"] == lat.max()
    h = LogHistogram()
    for v in (5.0, 5.0, 5.0):
        h.add(v)
    assert h.quantile(0.5) == h.quantile(0.99) == 5.0  # clipped to the exact min and max


@given(
    ident=st.integers(0, 0x1FFFFFFF),
    flags=st.integers(0, 15),
    data=st.binary(max_size=64),
    values=st.lists(
        st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(2**40), 2**40),
        min_size=0,
        max_size=6,
    ),
    states=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=8, max_size=8),
)
def test_the_writers_templates_write_what_json_dumps_writes(ident, flags, data, values, states):
    """Each message as the writer makes it from its templates: the bytes of ``json.dumps``
    (with NaN or an infinity, json.dumps itself writes it)."""
    import base64 as b64
    import math

    from gateway.recording import records as pipe
    from gateway.recording import sink

    payload = {
        "id": ident,
        "is_extended": bool(flags & pipe.F_EXT),
        "is_remote": bool(flags & pipe.F_REMOTE),
        "is_error": bool(flags & pipe.F_ERROR),
        "is_fd": bool(flags & pipe.F_FD),
        "dlc": len(data),
        "data": b64.b64encode(data).decode(),
    }
    fast = sink.frame_prefix(ident, flags, len(data)) + b64.b64encode(data) + b'"}'
    assert fast == sink._json(payload)
    names = tuple(f'S%{i}"é' for i in range(len(values)))
    if all(math.isfinite(v) for v in values):
        assert (sink.numbers_template(names) % tuple(values)).encode() == sink._json(
            dict(zip(names, values, strict=True))
        )
    state_names = tuple(f"x{i}" for i in range(6))
    force, latency, status, samples = states[0], states[1], 1, 17
    if all(math.isfinite(v) for v in states):
        est = sink.estimate_template("RL", state_names) % (
            force,
            "OK",
            status,
            *states[2:],
            *states[:2],
            latency,
            samples,
        )
        assert est.encode() == sink._json(
            {
                "corner": "RL",
                "force_n": force,
                "status": "OK",
                "status_code": status,
                "states": dict(zip(state_names, states[2:], strict=True)),
                "innovation_mps2": states[:2],
                "latency_us": latency,
                "samples": samples,
            }
        )


def test_the_writer_writes_non_finite_estimates_as_json_dumps_does(tmp_path, capsys):
    import math
    import struct

    from gateway.recording import records as pipe
    from gateway.recording.sink import McapSink

    names = ["deflection_m", "velocity_mps"]
    sink = McapSink(
        {
            "directory": str(tmp_path),
            "channel": "can0",
            "prefix": "t",
            "rotate_bytes": None,
            "rotate_s": None,
            "corners": ["RL"],
            "state_names": names,
            "metadata": {},
            "attachments": {},
        }
    )
    sink.open()
    for t, force, x in ((1.0, 5.5, 0.25), (1.001, math.nan, math.inf), (1.002, -2.0, 0.5)):
        head = pipe.EST_HEAD.pack(t, 0, 1, 3, 12.5, force)
        sink.record(pipe.ESTIMATE, head + struct.pack("<4d", 0.1, -0.2, x, 1.0))
    sink.close()
    with open(sink.files[0], "rb") as fh:
        data = [m.data for _, _, m in make_reader(fh).iter_messages()]
    assert [json.loads(d)["force_n"] for d in data][::2] == [5.5, -2.0]
    assert (
        data[1]
        == json.dumps(
            {
                "corner": "RL",
                "force_n": math.nan,
                "status": "OK",
                "status_code": 1,
                "states": {"deflection_m": math.inf, "velocity_mps": 1.0},
                "innovation_mps2": [0.1, -0.2],
                "latency_us": 12.5,
                "samples": 3,
            },
            separators=(",", ":"),
        ).encode()
    )
    assert json.loads(data[2])["states"] == {"deflection_m": 0.5, "velocity_mps": 1.0}


def test_the_pipes_record_kinds_and_bytes_are_pinned():
    """The writer process reads what the loop packs: kinds 0 to 5, each payload's bytes."""
    import struct

    from gateway.recording import records as pipe

    assert [(k.name, int(k)) for k in pipe.Kind] == [
        ("HEADER", 0),
        ("RX", 1),
        ("TX", 2),
        ("ESTIMATE", 3),
        ("COUNTERS", 4),
        ("STEP", 5),
    ]
    rx, tx, floats = b"\x01\x02\x03", b"\x04\x05", struct.pack("<3d", 0.5, -1.0, 2.0)
    step = pipe.pack_step(1.5, 0x100, 8, rx, 1.75, 0x200, 24, tx, 2, 1, 7, 80.0, -3.5, floats, b"")
    head = (1.5, 0x100, 8, 3, 1.75, 0x200, 24, 2, 2, 1, 7, 80.0, -3.5)
    assert step == struct.pack("<dIBBdIBBBBIdd", *head) + rx + tx + floats
    assert pipe.unpack_step(step) == (head, rx, tx, floats)
    assert pipe.record(pipe.STEP, step) == struct.pack("<BI", 5, len(step)) + step
    estimate = pipe.pack_estimate(1.5, 3, 2, 9, 12.5, 4.0, floats)
    assert estimate == struct.pack("<dBBIdd", 1.5, 3, 2, 9, 12.5, 4.0) + floats
    assert pipe.unpack_estimate(estimate) == ((1.5, 3, 2, 9, 12.5, 4.0), floats)
    counters = pipe.pack_counters(2.5, {"rx": 3})
    assert counters == struct.pack("<d", 2.5) + b'{"rx": 3}'
    assert pipe.unpack_counters(counters) == (2.5, {"rx": 3})
    assert pipe.unpack_header(pipe.pack_header({"a": [1]})) == {"a": [1]}
    frame = pipe.pack_frame(1.5, 0x18FF0001, pipe.F_EXT, rx)
    assert frame == struct.pack("<dIBB", 1.5, 0x18FF0001, 1, 3) + rx
    assert pipe.unpack_frame(frame) == (1.5, 0x18FF0001, pipe.F_EXT, rx)
    records, used = pipe.split_records(bytearray(pipe.record(pipe.TX, frame) + b"\x05\x09"))
    assert (records, used) == ([(pipe.TX, frame)], pipe.RECORD.size + len(frame))


@pytest.mark.parametrize(
    ("module", "allowed"),
    [("gateway.recording.sink", set()), ("gateway.recording.writer", {"numpy"})],
)
def test_the_writer_process_and_the_loops_recorder_import_light(module, allowed):
    """The writer process (``gateway.recording.sink``) imports neither numpy nor the
    observer; the loop's recorder (``gateway.recording.writer``) not the reader's imports."""
    heavy = {"numpy", "scipy", "numba", "cvxpy", "matplotlib"} - allowed
    code = (
        f"import sys, {module}; print(' '.join(sorted(m for m in sys.modules if "
        f"m.split('.')[0] in {sorted(heavy | {'gateway'})!r})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    ).stdout.split()
    assert not [m for m in out if m.split(".")[0] in heavy]
    for package in (
        "gateway.observer",
        "gateway.runtime.gateway",
        "gateway.runtime.corner",
        "gateway.recording.reader",
    ):
        assert not [m for m in out if m == package or m.startswith(package + ".")]


def test_recording_error_from_every_old_place():
    import gateway.errors
    import gateway.recording

    assert gateway.recording.RecordingError is gateway.errors.RecordingError is RecordingError
