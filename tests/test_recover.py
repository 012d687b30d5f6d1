"""``damper-gateway recover``: unfinished recordings made finished and indexed, nothing lost."""

import json
import os
import signal
import time
from dataclasses import replace

import pytest
from conftest import mcap_bytes, wait_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from gateway.cli import main
from gateway.config import Config
from gateway.recording.reader import read_recordings
from gateway.recording.recover import recover
from gateway.recording.writer import McapRecorder
from gateway.sim import load_scenario
from gateway.sim.loopback import run_lockstep


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("recover")
    run_lockstep(
        replace(load_scenario("iso-c"), duration_s=1.5), Config(stale_after_s=1.0, record_dir=out)
    )
    (path,) = out.glob("*.mcap")
    return _Finished(path, read_recordings([path]))


class _Finished(tuple):
    """(path, recording), with a short repr for hypothesis' reports."""

    def __new__(cls, path, rec):
        return super().__new__(cls, (path, rec))

    def __repr__(self):
        return f"finished({self[0].name})"


def _indexed(path):
    """Messages through the index (make_reader), and the summary's statistics."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics
        assert bool(summary.chunk_indexes) == bool(summary.statistics.message_count)
        n = sum(1 for _ in reader.iter_messages())
        names = {a.name for a in reader.iter_attachments()}
    assert n == summary.statistics.message_count
    return n, names


@pytest.mark.slow
def test_a_killed_writer_recovered(tmp_path):
    import can

    rec = McapRecorder(
        tmp_path,
        channel="kill",
        flush_interval_s=0.1,
        attachments={"note.txt": ("text/plain", b"hello")},
    )
    msg = can.Message(arbitration_id=0x102, data=bytes(6))
    wait_for(
        lambda: any(p.stat().st_size for p in tmp_path.glob("*.mcap")), "the writer has started"
    )
    t0 = time.time()
    for k in range(3000):
        msg.timestamp = t0 + k * 1e-3
        if k % 100 == 0:  # the frames over several chunks
            size = mcap_bytes(tmp_path)
        rec.frame(msg, "rx")
        rec.flush()
        if k % 100 == 0:
            wait_for(lambda: mcap_bytes(tmp_path) > size, "the writer flushed")  # noqa: B023
    path = next(tmp_path.glob("*.mcap"))
    wait_for(lambda: len(read_recordings([path]).frames) >= 2000, "most frames on disk")
    os.kill(rec.process.pid, signal.SIGKILL)
    rec.process.wait()
    (path,) = tmp_path.glob("*.mcap")
    with open(path, "rb") as fh:  # the library reads it to its last flush, without index
        reader = make_reader(fh)
        assert reader.get_summary() is None
        read = sum(1 for _ in reader.iter_messages())
    before = read_recordings([path])
    assert read == len(before.frames) >= 2000
    assert before.unfinished
    assert main(["recover", str(path), "-o", str(tmp_path / "ok.mcap")]) == 0
    n, names = _indexed(tmp_path / "ok.mcap")
    after = read_recordings([tmp_path / "ok.mcap"])
    assert not after.unfinished and names == {"note.txt"}
    assert [(f.t, f.data) for f in after.frames] == [(f.t, f.data) for f in before.frames]
    assert len(after.frames) >= 2000 and n == len(after.frames)


@pytest.mark.slow
@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(fraction=st.floats(0.05, 1.0))
def test_a_file_cut_anywhere_loses_nothing_on_disk(finished, tmp_path_factory, fraction):
    path, full = finished
    data = path.read_bytes()
    with open(path, "rb") as fh:  # cut past the attachments (an attachment cut is lost)
        summary = make_reader(fh).get_summary()
    assert summary is not None
    start = max(a.offset + a.length for a in summary.attachment_indexes)
    d = tmp_path_factory.mktemp("cut")
    cut = d / "cut.mcap"
    cut.write_bytes(data[: start + int((len(data) - start) * fraction)])
    plain = read_recordings([cut])  # what the tolerant reader gets
    r = recover(cut)
    assert (
        r.output == d / "cut-recovered.mcap" and cut.read_bytes() == data[: len(cut.read_bytes())]
    )
    _indexed(r.output)
    back = read_recordings([r.output])
    assert not back.unfinished and back.attachments == full.attachments
    assert back.metadata == full.metadata
    assert len(back.frames) >= len(plain.frames)  # at least that, often more
    # a prefix of the original, in the same order, with the same times
    assert [(f.t, f.id, f.data) for f in back.frames] == [
        (f.t, f.id, f.data) for f in full.frames[: len(back.frames)]
    ]


def test_a_cut_chunk_gives_up_what_is_on_disk(finished, tmp_path):
    path, _ = finished
    data = path.read_bytes()
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes[1:]
    # the largest chunk after the first (the writer's chunks follow its flushes in time: on
    # a loaded machine the second may be a few records only)
    chunk = max(chunks, key=lambda c: c.chunk_length)
    cut = tmp_path / "mid.mcap"  # inside it
    cut.write_bytes(data[: chunk.chunk_start_offset + int(chunk.chunk_length * 0.8)])
    r = recover(cut)
    assert r.from_partial_chunk > 0
    assert len(read_recordings([r.output]).frames) > len(read_recordings([cut]).frames)


def test_a_finished_file_is_copied_whole_and_errors_are_clean(finished, tmp_path, capsys):
    path, full = finished
    assert main(["recover", str(path), "-o", str(tmp_path / "copy.mcap"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["input_finished"] and r["bytes_lost"] == 0
    assert len(read_recordings([tmp_path / "copy.mcap"]).frames) == len(full.frames)
    assert main(["recover", str(path), "-o", str(path)]) == 2
    assert "is the input" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"random bytes, not a recording")
    assert main(["recover", str(junk)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "junk.mcap: not an MCAP file" in err
    assert not (tmp_path / "junk-recovered.mcap").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
