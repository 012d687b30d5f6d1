"""Recordings against kills and full disks: retention, a cut file the mcap library reads, the
recording resumed when space returns, one error line per failure."""

import contextlib
import fcntl
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from conftest import wait_for
from mcap.reader import make_reader

from gateway.recording.reader import RecordingError, read_recordings
from gateway.recording.retention import recordings
from gateway.recording.sink import RETRY_S
from gateway.recording.writer import McapRecorder


def _feed(recorder: McapRecorder, n: int, t0: float) -> float:
    """``n`` accelerometer frames at 1 kHz from ``t0``, handed over as the loop does."""
    msg = can.Message(arbitration_id=0x102, data=bytes(6), is_extended_id=False)
    noise = os.urandom(6 * n)  # as a sensor's: compressed about as much
    for k in range(n):
        msg.timestamp = t0 + k * 1e-3
        msg.data = bytearray(noise[6 * k : 6 * k + 6])
        recorder.frame(msg, "rx")
        if k % 10 == 9:
            recorder.flush()
    recorder.flush()
    return t0 + n * 1e-3


def _started(directory: Path) -> Path:
    """The writer's first file, once its header is on disk (the writer takes a moment)."""
    return wait_for(
        lambda: next((p for p in directory.glob("*.mcap") if p.stat().st_size > 100), None),
        "the writer has started",
    )


def _library_reads(path: Path) -> int:
    """The messages the mcap library's own reader gives, as a user would call it."""
    with open(path, "rb") as fh:
        return sum(1 for _ in make_reader(fh).iter_messages())


def _ours(directory: Path) -> int:
    return sum(size for _, size in recordings(directory, "damper-gateway"))


def _errors(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("ERROR")]


@contextlib.contextmanager
def _tmpfs(directory: Path, size: str):
    """A small file system of its own at ``directory`` (root only: else the test skips)."""
    directory.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(directory)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip() or r.returncode}")
    try:
        yield directory
    finally:
        subprocess.run(["umount", "-l", str(directory)], check=False)


def test_a_gateway_killed_with_its_writer_leaves_a_file_the_mcap_library_reads(tmp_path):
    exe = Path(sys.executable).parent / "damper-gateway"
    p = subprocess.Popen(
        [str(exe), "run", "-i", "virtual", "-c", "cut", "--record", str(tmp_path)],
        start_new_session=True,
        stderr=subprocess.DEVNULL,
    )
    try:
        path = wait_for(lambda: next(tmp_path.glob("*.mcap"), None), "the recording started")

        def counters_on_disk() -> bool:
            try:
                return len(read_recordings([path]).counters) >= 2
            except RecordingError:  # its header not written yet
                return False

        wait_for(counters_on_disk, "a counters record or two", timeout_s=60)
    finally:
        os.killpg(p.pid, signal.SIGKILL)  # the daemon and its writer together
        p.wait()
    (path,) = tmp_path.glob("*.mcap")
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is None  # no index: cut, not finished
        topics = {c.topic for _, c, _ in reader.iter_messages()}
    assert "/gateway/counters" in topics
    assert _library_reads(path) >= 2
    assert read_recordings([path]).unfinished  # and this project's reader says it was cut


def test_retention_keeps_the_directory_under_its_cap(tmp_path, capfd):
    cap = 150_000
    (tmp_path / "notes.txt").write_bytes(bytes(50_000))  # not a recording
    (tmp_path / "other-20000101-000000-000.mcap").write_bytes(bytes(50_000))  # another prefix
    oldest = tmp_path / "damper-gateway-20000101-000000-000.mcap"
    oldest.write_bytes(bytes(30_000))  # ours by its name, the oldest: deleted first
    held = tmp_path / "damper-gateway-20000101-000000-001.mcap"
    held.write_bytes(bytes(30_000))  # another writer's open file: never deleted
    outside = tmp_path / "elsewhere.bin"
    outside.write_bytes(bytes(50_000))
    (tmp_path / "damper-gateway-20000101-000000-002.mcap").symlink_to(outside)  # a link: kept
    before = set(tmp_path.glob("*.mcap"))
    fd = os.open(held, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        rec = McapRecorder(
            tmp_path, channel="keep", flush_interval_s=0.05, rotate_bytes=20_000, keep_bytes=cap
        )
        first = wait_for(lambda: set(tmp_path.glob("*.mcap")) - before, "the writer's file")
        wait_for(lambda: next(iter(first)).stat().st_size > 100, "its header")
        t, peak = time.time(), 0

        def ninth() -> bool:
            nonlocal t, peak
            t = _feed(rec, 150, t)
            peak = max(peak, _ours(tmp_path))
            time.sleep(0.02)
            return any(p.name.endswith("-008.mcap") for p in tmp_path.glob("*.mcap"))

        wait_for(ninth, "a ninth file", timeout_s=60)
        rec.stop()
    finally:
        os.close(fd)
    err = capfd.readouterr().err
    deleted = [line for line in err.splitlines() if "recording retention: deleted" in line]
    assert not oldest.exists() and "record.keep_mb" in deleted[0] and str(oldest) in deleted[0]
    assert held.exists() and outside.exists() and (tmp_path / "notes.txt").exists()
    assert (tmp_path / "other-20000101-000000-000.mcap").exists()
    assert len(rec.files) >= 9 and len(deleted) >= 4
    assert peak <= cap and _ours(tmp_path) <= cap  # the held file counted, not deleted
    assert rec.files[-1].exists()  # the file being written is never deleted
    kept = [f for f in rec.files if f.exists()]
    back = read_recordings(kept)
    assert not back.unfinished and back.frames[-1].t == pytest.approx(t - 1e-3)


def test_keep_files_counts_the_new_file(tmp_path, capfd):
    rec = McapRecorder(
        tmp_path, channel="n", flush_interval_s=0.05, rotate_bytes=20_000, keep_files=3
    )
    _started(tmp_path)
    t = time.time()

    def fifth() -> bool:
        nonlocal t
        t = _feed(rec, 100, t)
        return any(p.name.endswith("-004.mcap") for p in tmp_path.glob("*.mcap"))

    wait_for(fifth, "a fifth file")
    rec.stop()
    assert len(rec.files) >= 5
    assert len(list(tmp_path.glob("*.mcap"))) == 3 and rec.files[-1].exists()
    assert "record.keep_files = 3" in capfd.readouterr().err


def test_min_free_deletes_old_recordings_on_a_small_file_system(tmp_path, capfd):
    with _tmpfs(tmp_path / "fs", "8m") as fs:
        for n in range(3):  # older recordings of ours, 1.5 MiB each
            (fs / f"damper-gateway-20000101-00000{n}-000.mcap").write_bytes(bytes(3 << 19))
        (fs / "ballast").write_bytes(bytes(2 << 20))  # 1.5 MiB left free
        rec = McapRecorder(fs, channel="free", flush_interval_s=0.05, min_free_bytes=4 << 20)
        _feed(rec, 500, time.time())
        rec.stop()
        err = capfd.readouterr().err
        assert "record.min_free_mb = 4" in err and not _errors(err)
        left = sorted(p.name for p in fs.glob("damper-gateway-2000*"))
        assert left == ["damper-gateway-20000101-000002-000.mcap"]  # the newest old one kept
        assert _library_reads(rec.files[-1]) > 0


def test_recording_resumes_when_space_returns(tmp_path, capfd):
    with _tmpfs(tmp_path / "fs", "4m") as fs:
        rec = McapRecorder(fs, channel="full", flush_interval_s=0.05)
        first = _started(fs)
        t = _feed(rec, 200, time.time())
        wait_for(lambda: _library_reads(first) > 0, "frames on disk")
        fd = os.open(fs / "ballast", os.O_WRONLY | os.O_CREAT)
        with contextlib.suppress(OSError):
            while os.write(fd, bytes(1 << 12)):  # the disk full
                pass
        os.close(fd)
        err = ""

        def said(what: str) -> bool:
            nonlocal err, t
            t = _feed(rec, 50, t)
            err += capfd.readouterr().err
            return what in err

        wait_for(lambda: said("recording stopped"), "the writer says the disk is full")
        (fs / "ballast").unlink()  # space returns
        wait_for(lambda: said("recording resumed"), "the recording resumes", RETRY_S + 30)
        end = _feed(rec, 300, t)
        rec.stop()
        err += capfd.readouterr().err
        assert len(_errors(err)) == 1 and "No space left on device" in _errors(err)[0]
        files = sorted(fs.glob("*.mcap"))
        assert len(files) == 2 and rec.files == files
        assert all(_library_reads(f) > 0 for f in files)  # the cut one too
        after = read_recordings([files[-1]])
        assert not after.unfinished and after.frames[-1].t == pytest.approx(end - 1e-3)
        assert rec.failed is None


def test_a_file_size_limit_ends_a_file_not_the_recording(tmp_path, capfd):
    rec = McapRecorder(tmp_path, channel="fsize", flush_interval_s=0.05)
    first = _started(tmp_path)
    t = time.time()

    def grown() -> bool:
        nonlocal t
        t = _feed(rec, 50, t)
        return first.stat().st_size > 20_000

    wait_for(grown, "the first file past 20 kB")
    hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]  # the limit lowered below its size
    resource.prlimit(rec.process.pid, resource.RLIMIT_FSIZE, (first.stat().st_size, hard))
    for _ in range(40):
        t = _feed(rec, 50, t)
        time.sleep(0.02)
    rec.stop()
    err = capfd.readouterr().err
    assert len(_errors(err)) == 1 and "the file-size limit" in _errors(err)[0], err
    assert "recording resumed" in err and len(rec.files) >= 3 and rec.failed is None
    # each file read by the library, the cut one too (the last may have begun at the end)
    assert all(_library_reads(f) > 0 for f in rec.files[:-1]) and _library_reads(rec.files[-1]) >= 0
    assert read_recordings(rec.files[1:]).frames[-1].t == pytest.approx(t - 1e-3)


def test_retention_keys_checked_and_shipped(tmp_path):
    from gateway.config import load_config
    from gateway.errors import ConfigError

    shipped = load_config("systemd/gateway.toml")
    assert (shipped.record_keep_mb, shipped.record_min_free_mb) == (2048, 512)
    conf = tmp_path / "g.toml"
    conf.write_text("[record]\nkeep_mb = 1.5\nkeep_files = 4\nmin_free_mb = 100\n")
    c = load_config(conf)
    assert (c.record_keep_mb, c.record_keep_files, c.record_min_free_mb) == (1.5, 4, 100)
    for bad, why in (
        ("keep_files = 0", "expected an integer >= 1"),
        ("keep_mb = -1", "expected a number > 0"),
        ('min_free_mb = "lots"', "expected"),
    ):
        conf.write_text(f"[record]\n{bad}\n")
        with pytest.raises(ConfigError, match=f"record.{bad.split()[0]} = .*{why}"):
            load_config(conf)


def test_a_dropped_queue_leaves_the_pipe_on_a_record_boundary(tmp_path):
    from gateway.recording import records as pipe

    rec = McapRecorder(tmp_path, channel="q")
    r, w = os.pipe()  # a pipe of one page, read by the test: the writer far behind
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)
    os.set_blocking(w, False)
    real, rec._fd = rec._fd, w
    msg = can.Message(arbitration_id=0x102, data=bytes(6), is_extended_id=False)
    got = bytearray()
    try:
        for k in range(60_000):  # ≥ one page queued at once: a write cut inside a record …
            msg.timestamp = float(k)
            rec.frame(msg, "rx")
            if k in (100, 300) or k == 59_999:  # … then the queue dropped
                rec.flush()
        assert rec.dropped
        got += os.read(r, 1 << 16)
        for k in range(60_000, 60_010):
            msg.timestamp = float(k)
            rec.frame(msg, "rx")
        rec.flush()
        got += os.read(r, 1 << 16)
    finally:
        rec._fd = real
        os.close(r)
        os.close(w)
        rec.stop()
    records, used = pipe.split_records(got)
    assert used == len(got) and {kind for kind, _ in records} == {pipe.RX}
    times = [pipe.unpack_frame(payload)[0] for _, payload in records]
    assert times == sorted(times) and times[-1] == 60_009.0


def test_below_min_free_with_nothing_to_delete_recording_pauses(tmp_path, capfd):
    with _tmpfs(tmp_path / "fs", "8m") as fs:
        rec = McapRecorder(fs, channel="pause", flush_interval_s=0.05, min_free_bytes=4 << 20)
        first = _started(fs)
        t = _feed(rec, 200, time.time())
        wait_for(lambda: _library_reads(first) > 0, "frames on disk")
        (fs / "ballast").write_bytes(bytes(5 << 20))  # below 4 MiB free: not ours to delete
        err = ""

        def said(what: str) -> bool:
            nonlocal err, t
            t = _feed(rec, 50, t)
            err += capfd.readouterr().err
            return what in err

        wait_for(lambda: said("recording stopped"), "the writer pauses")
        wait_for(lambda: said(f"deleted {first}"), "its finished file deleted", RETRY_S + 30)
        (fs / "ballast").unlink()
        wait_for(lambda: said("recording resumed"), "the recording resumes", RETRY_S + 30)
        end = _feed(rec, 300, t)
        rec.stop()
        err += capfd.readouterr().err
        (error,) = _errors(err)
        assert "below record.min_free_mb = 4" in error and "record.min_free_mb = 4" in err
        (last,) = fs.glob("*.mcap")
        assert read_recordings([last]).frames[-1].t == pytest.approx(end - 1e-3)
