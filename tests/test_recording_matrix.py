"""Recordings in the situations a user meets beyond the bench run: two runs of the daemon in
one directory, outputs that are not regular files, recordings of other programs, files cut
anywhere, a killed process group, and what Foxglove and the mcap library read."""

import json
import os
import stat
import time
from dataclasses import replace
from pathlib import Path

import jsonschema  # type: ignore[import-untyped]
import pytest
from conftest import mcap_bytes, wait_for
from mcap.reader import make_reader
from mcap.writer import Writer

from gateway.bus.codec import NetworkCodec
from gateway.cli import main
from gateway.config import Config
from gateway.observer import ObserverFile, default_observer_path
from gateway.recording.reader import RecordingSource, Restart, read_recordings
from gateway.recording.replay import rerun
from gateway.recording.review import bus_force_nrmse, summarize
from gateway.recording.writer import McapRecorder
from gateway.sim import load_scenario
from gateway.sim.loopback import run_lockstep


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two runs of the gateway recorded into one directory (a restart of the daemon)."""
    out = tmp_path_factory.mktemp("two")
    runs = []
    for seed, duration in ((1, 1.2), (2, 0.9)):
        sc = replace(load_scenario("iso-c"), duration_s=duration).with_overrides(seed=seed)
        runs.append(run_lockstep(sc, Config(stale_after_s=1.0, record_dir=out)))
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 2
    return runs, files


def _json(capsys):
    return json.loads(capsys.readouterr().out)


def test_two_runs_in_one_directory_replay_identical(two_runs, capsys):
    _, files = two_runs
    assert main(["replay", *map(str, files), "--json"]) == 0
    r = _json(capsys)
    assert r["all_identical"] and r["compared"] == 1201 + 901 and r["restarts"] == 1


def test_two_runs_reviewed_as_two_runs(two_runs, capsys):
    runs, files = two_runs
    assert main(["review", *map(str, files), "--json"]) == 0
    s = _json(capsys)
    assert s["sessions"] == 2
    assert s["duration_s"] == pytest.approx(1.2 + 0.9, abs=3e-3)  # not the pause between
    c = s["corners"]["RL"]
    assert c["samples"] == 2102 and c["gaps"]["count"] == 0
    assert s["counters"]["RL"]["accel"] == 1201 + 901  # each run's counters, added
    one = [summarize(read_recordings([f]), NetworkCodec()) for f in files]
    assert [o["counters"]["RL"]["accel"] for o in one] == [1201, 901]
    first = one[0]["corners"]["RL"]["force_nrmse"]
    assert first == pytest.approx(
        bus_force_nrmse(runs[0].force_n, runs[0].true_force_n, 1000.0), rel=1e-12
    )
    assert main(["review", *map(str, files)]) == 0
    assert "2 runs of the gateway" in capsys.readouterr().out


def test_two_runs_read_into_memory_replay_and_review_as_two_runs(two_runs):
    _, files = two_runs
    rec = read_recordings(files)
    assert len(rec.restarts) == 1 and rec.restarts[0].path == files[1]
    assert rec.source is not None
    r = rerun(rec, rec.source.observer(), rec.source.codec())
    assert r.all_identical and r.compared == 1201 + 901 and r.restarts == 1
    s = summarize(rec, NetworkCodec())
    assert s["sessions"] == 2 and s["counters"]["RL"]["accel"] == 1201 + 901


@pytest.fixture(scope="module")
def two_observers(tmp_path_factory):
    """Two runs into one directory, the second with another observer file (deployed at
    the restart)."""
    out = tmp_path_factory.mktemp("two-observers")
    old = ObserverFile.load(Path(__file__).parent.parent / "bench/data/observer-0.1.0.json")
    assert old.sha256 != ObserverFile.load().sha256
    for seed, obs in ((1, None), (2, old)):
        sc = replace(load_scenario("iso-c"), duration_s=0.6).with_overrides(seed=seed)
        run_lockstep(sc, Config(stale_after_s=1.0, record_dir=out), observer=obs)
    return sorted(out.glob("*.mcap"))


def test_each_run_replays_with_its_own_observer_file(two_observers, capsys):
    assert main(["replay", *map(str, two_observers), "--json"]) == 0
    r = _json(capsys)
    assert r["all_identical"] and r["compared"] == 2 * 601 and r["restarts"] == 1
    # an observer file named on the command line re-runs every run
    default = str(default_observer_path())
    assert main(["replay", *map(str, two_observers), "--json", "--observer", default]) == 3
    assert _json(capsys)["differ"] > 0


@pytest.mark.slow
def test_each_run_is_reviewed_with_its_own_dbc(tmp_path, capsys):
    """The second run on the CAN FD network (another DBC, its truth frame named TRUTH):
    review decodes each run's frames with the DBC that run attached."""
    for seed, dbc, truth in (
        (1, "dbc/damper_bench.dbc", "TRUTH_{corner}"),
        (2, "dbc/damper_bench_fd.dbc", "TRUTH"),
    ):
        sc = replace(load_scenario("iso-c"), duration_s=0.6).with_overrides(seed=seed)
        messages = {**Config().messages, "truth": truth}
        run_lockstep(
            sc, Config(stale_after_s=1.0, record_dir=tmp_path, dbc=Path(dbc), messages=messages)
        )
    files = sorted(tmp_path.glob("*.mcap"))
    assert main(["review", *map(str, files), "--json"]) == 0
    s = _json(capsys)
    assert s["sessions"] == 2 and not s["malformed"]
    assert s["frames"]["rx TRUTH_RL"] == s["frames"]["rx TRUTH"] == 601
    assert main(["replay", *map(str, files), "--json"]) == 0
    assert _json(capsys)["compared"] == 2 * 601


@pytest.mark.slow
def test_a_run_that_renames_its_loop_messages_is_replayed_apart(tmp_path, capsys):
    """After a restart the second run's force frames have another name: replay of both
    says so in one error line instead of comparing them against the wrong loop."""
    for seed, force in ((1, "FORCE_{corner}"), (2, "FORCE_X_{corner}")):
        sc = replace(load_scenario("iso-c"), duration_s=0.3).with_overrides(seed=seed)
        messages = {**Config().messages, "force": force}
        if seed == 2:  # the same network, the force frame renamed in the DBC
            dbc = tmp_path / "renamed.dbc"
            text = Path("dbc/damper_bench.dbc").read_text()
            dbc.write_text(text.replace("FORCE_RL", "FORCE_X_RL"))
        else:
            dbc = Path("dbc/damper_bench.dbc")
        run_lockstep(sc, Config(stale_after_s=1.0, record_dir=tmp_path, dbc=dbc, messages=messages))
    files = sorted(tmp_path.glob("*.mcap"))
    assert main(["replay", *map(str, files)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: ") and "replay the runs apart" in err[-1]


def test_a_rotation_is_one_run_not_a_restart(tmp_path):
    import can

    rec = McapRecorder(tmp_path, channel="rot", flush_interval_s=0.05, rotate_bytes=20_000)
    msg = can.Message(arbitration_id=0x102, data=bytes(6), is_extended_id=False)
    t0 = time.time()
    for k in range(4000):
        msg.timestamp = t0 + k * 1e-3
        rec.frame(msg, "rx")
        if k % 200 == 0:
            size = mcap_bytes(tmp_path)
            rec.flush()
            wait_for(lambda: mcap_bytes(tmp_path) > size, "the writer flushed")  # noqa: B023
    rec.stop()
    assert len(rec.files) >= 2
    src = RecordingSource(rec.files)
    events = list(src.events())
    assert not [e for e in events if type(e) is Restart] and src.sessions == 1
    with open(rec.files[1], "rb") as fh:
        (meta,) = [m for m in make_reader(fh).iter_metadata() if m.name == "damper-gateway"]
    assert meta.metadata["part"] == "1" and meta.metadata["session"]


# --- recover: outputs ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cut(two_runs, tmp_path_factory):
    _, files = two_runs
    data = files[0].read_bytes()
    path = tmp_path_factory.mktemp("cut") / "cut.mcap"
    path.write_bytes(data[:-100])  # inside the summary
    return path


def test_recover_never_replaces_a_fifo_or_a_device(cut, tmp_path, capsys):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    targets = [fifo]
    if os.geteuid() == 0:  # a device node of its own, never the system's
        dev = tmp_path / "null"
        os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        targets.append(dev)
    for target in targets:
        mode = os.lstat(target).st_mode
        assert main(["recover", str(cut), "-o", str(target)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {target}: not a regular file") and err[-1] == "\n"
        assert os.lstat(target).st_mode == mode  # still the FIFO, still the device
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize(
    "output, expected",
    [
        ("-", "recover writes a file"),
        ("missing/out.mcap", "directory"),
        (".", "it is a directory"),
    ],
)
def test_recover_output_refused_before_any_work(
    cut, tmp_path, capsys, monkeypatch, output, expected
):
    monkeypatch.chdir(tmp_path)
    assert main(["recover", str(cut), "-o", output]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and expected in err and err.count("\n") == 1
    assert not (tmp_path / "-").exists() and list(tmp_path.iterdir()) == []


def test_recover_onto_a_link_to_its_input_is_refused(cut, tmp_path, capsys):
    link = tmp_path / "link.mcap"
    link.symlink_to(cut)
    before = cut.read_bytes()
    assert main(["recover", str(cut), "-o", str(link)]) == 2
    assert "is the input" in capsys.readouterr().err
    assert cut.read_bytes() == before and link.is_symlink()


# --- what the mcap library and Foxglove read -----------------------------------------------------


def test_every_message_is_valid_against_its_schema_and_in_time_order(two_runs):
    _, files = two_runs
    with open(files[0], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        validators = {}
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema"
            js = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(js)
            validators[schema.id] = jsonschema.Draft202012Validator(js)
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        last: dict[int, int] = {}
        n = 0
        for sch, channel, message in reader.iter_messages(log_time_order=False):
            assert sch is not None
            errors = list(validators[sch.id].iter_errors(json.loads(message.data)))
            assert not errors, (channel.topic, errors[0].message)
            assert message.log_time >= last.get(channel.id, 0), channel.topic
            assert message.publish_time > 0
            last[channel.id] = message.log_time
            n += 1
        assert n == summary.statistics.message_count
        st = summary.statistics
        assert st.message_start_time <= st.message_end_time
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["damper-gateway"]["part"] == "0"


def _foreign(path: Path, messages: int) -> Path:
    """A valid MCAP file of another program: channels and schemas the gateway does not know."""
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros1", "someone else")
        sid = w.register_schema("foo/Bar", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/imu", "json", sid)
        can_like = w.register_channel("/can/vehicle/status", "json", sid)
        for k in range(messages):
            w.add_message(cid, log_time=k * 10**6, publish_time=k * 10**6, data=b'{"a": 1}')
            w.add_message(can_like, log_time=k * 10**6, publish_time=k * 10**6, data=b"{}")
        w.finish()
    return path


@pytest.mark.parametrize("messages", [0, 50])
def test_a_recording_of_another_program(tmp_path, capsys, messages):
    path = _foreign(tmp_path / "other.mcap", messages)
    assert main(["review", str(path), "--json"]) == 0
    s = _json(capsys)
    assert s["corners"] == {} and s["frames"] == {}
    assert main(["export", str(path), "-o", str(tmp_path / "x.log")]) == 0
    assert (tmp_path / "x.log").read_text() == ""
    assert main(["replay", str(path)]) == 3  # nothing to compare is no identity
    assert "nothing to compare" in capsys.readouterr().out
    assert main(["recover", str(path), "-o", str(tmp_path / "r.mcap"), "--json"]) == 0
    assert _json(capsys)["messages"] == 2 * messages


# --- the live view ------------------------------------------------------------------------------


def test_a_live_port_in_use_leaves_the_gateway_recording(tmp_path, caplog, default_observer):
    import socket

    pytest.importorskip("foxglove", reason="needs the live extra (foxglove-sdk)")
    from gateway.recording.live import recorder_for
    from gateway.recording.writer import McapRecorder as Writer_

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        config = Config(record_dir=tmp_path)
        with caplog.at_level("ERROR", logger="gateway.live"):
            rec = recorder_for(config, NetworkCodec(), default_observer, ("127.0.0.1", port))
    try:
        assert isinstance(rec, Writer_)  # the recording alone, no live view
        (line,) = [r.getMessage() for r in caplog.records]
        assert f"live view off: --live 127.0.0.1:{port}: cannot serve" in line
        assert "runs without it" in line
    finally:
        rec.stop()
    assert len(rec.files) == 1 and read_recordings(rec.files).attachments


# --- export of CAN FD frames -------------------------------------------------------------------


@pytest.fixture(scope="module")
def fd_recording(tmp_path_factory):
    import dataclasses

    from gateway.config import load_config

    out = tmp_path_factory.mktemp("fd")
    sc = load_scenario("vehicle-iso-c").with_overrides(duration_s=0.3)
    config = dataclasses.replace(
        load_config(Path(__file__).parent.parent / "configs" / "vehicle-fd.toml"),
        stale_after_s=1.0,
        record_dir=out,
        corners=("FL",),
    )
    run_lockstep(sc, config)
    (path,) = out.glob("*.mcap")
    return path


@pytest.mark.parametrize("ext", [".trc", ".csv", ".db"])
def test_fd_frames_are_never_dropped_by_a_classic_format(fd_recording, tmp_path, capsys, ext):
    out = tmp_path / f"x{ext}"
    assert main(["export", str(fd_recording), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out}: frame 0 (0x") and "is CAN FD" in err and ".blf" in err
    assert list(tmp_path.iterdir()) == []  # nothing half-written


@pytest.mark.parametrize("ext", [".log", ".asc", ".blf"])
def test_fd_frames_round_trip_through_the_fd_formats(fd_recording, tmp_path, capsys, ext):
    import can

    out = tmp_path / f"x{ext}"
    assert main(["export", str(fd_recording), "-o", str(out)]) == 0
    want = [(f.id, f.data, f.is_fd, f.brs) for f in read_recordings([fd_recording]).frames]
    got = [(m.arbitration_id, bytes(m.data), m.is_fd, m.bitrate_switch) for m in can.LogReader(out)]
    assert got == want and any(len(d) > 8 for _, d, *_ in got)
    assert all(fd and brs for *_, fd, brs in got)  # the FD bench sends every frame with BRS


# --- fleet --------------------------------------------------------------------------------------


def test_fleet_takes_each_file_once_however_it_is_named(two_runs, tmp_path):
    from gateway.offline.fleet import find_recordings

    _, files = two_runs
    d = files[0].parent
    (tmp_path / "link.mcap").symlink_to(files[0])
    (tmp_path / "loop").symlink_to(tmp_path)  # a loop of links is not followed for ever
    spelled = [files[0], d / ".." / d.name / files[0].name, d, tmp_path]
    assert find_recordings(spelled) == sorted(f.resolve() for f in files)


def test_fleet_draws_one_bar_not_one_per_recording(two_runs, monkeypatch, capsys):
    import gateway.util.progress
    from gateway.offline.fleet import review_fleet

    _, files = two_runs
    monkeypatch.setattr(gateway.util.progress, "enabled", lambda: True)  # as on a terminal
    result = review_fleet([files[0].parent], workers=0)
    err = capsys.readouterr().err
    assert len(result.rows) == 2 and "fleet:" in err
    assert "\x1b[A" not in err  # no nested bar (one a recording) moving the cursor up


# --- files that end before their first record ---------------------------------------------------


@pytest.mark.parametrize(
    "size, why",
    [
        (0, "at offset 0: the file is empty"),
        (5, "at offset 5: the file ends there, inside its magic"),
        (8, "at offset 8: the file ends there, inside its header"),
        (30, "at offset 30: the file ends there, inside its header"),
    ],
)
@pytest.mark.parametrize("command", ["review", "replay", "export", "recover"])
def test_a_file_cut_before_its_first_record_says_so(two_runs, tmp_path, capsys, size, why, command):
    _, files = two_runs
    path = tmp_path / "short.mcap"
    path.write_bytes(files[0].read_bytes()[:size])
    extra = ["-o", str(tmp_path / "x.log")] if command == "export" else []
    assert main([command, str(path), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: not an MCAP file ({why}")
    assert err.count("\n") == 1 and sorted(p.name for p in tmp_path.iterdir()) == ["short.mcap"]


def test_fleet_rows_say_why_a_file_has_no_corner(two_runs, tmp_path):
    from gateway.offline.fleet import review_fleet

    _, files = two_runs
    data = files[0].read_bytes()
    with open(files[0], "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    att = max(summary.attachment_indexes, key=lambda a: a.length)
    (tmp_path / "cut.mcap").write_bytes(data[: att.offset + att.length // 2])
    _foreign(tmp_path / "other.mcap", 5)
    shutil_copy = tmp_path / "good.mcap"
    shutil_copy.write_bytes(data)
    result = review_fleet([tmp_path], workers=0)
    why = {Path(r["path"]).name: r["error"] for r in result.rows}
    assert "cut short before its first sample" in why["cut.mcap"]
    assert "no corner of the gateway in it" in why["other.mcap"]
    assert not why["good.mcap"] and len(result.rows) == 3


def test_the_mcap_library_decodes_every_message_through_a_json_decoder(two_runs):
    from mcap.decoder import DecoderFactory

    class Json(DecoderFactory):
        def decoder_for(self, message_encoding, schema):
            ok = message_encoding == "json" and schema is not None
            return json.loads if ok and schema.encoding == "jsonschema" else None

    _, files = two_runs
    with open(files[1], "rb") as fh:
        reader = make_reader(fh, decoder_factories=[Json()])
        topics: dict[str, int] = {}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            assert isinstance(decoded, dict) and message.log_time > 0
    (rx,) = [t for t in topics if t.startswith("/can/") and t.endswith("/rx")]
    assert topics["/observer/RL"] == 901 and topics[rx] > 901


@pytest.mark.slow
def test_a_rotated_run_replays_whole_and_a_later_part_alone_says_why_it_differs(tmp_path, capsys):
    sc = replace(load_scenario("iso-c"), duration_s=1.5)
    run_lockstep(sc, Config(stale_after_s=1.0, record_dir=tmp_path, record_rotate_mb=0.7))
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 2
    assert main(["replay", *map(str, files), "--json"]) == 0
    r = _json(capsys)
    assert r["all_identical"] and r["restarts"] == 0 and r["compared"] == 1501
    assert r["first_part"] == "0"
    main(["replay", str(files[1])])
    out = capsys.readouterr().out
    assert "part 1 of its run, without the run's first file" in out
