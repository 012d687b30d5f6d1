"""The daemon's start-up, process by process: OpenBLAS in one thread, the compiled kernel
compiled beforehand by ``damper-gateway compile`` and loaded by ``run``, systemd told."""

from __future__ import annotations

import importlib.util
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gateway.util.deps import install_hint

needs_numba = pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba is not installed (the 'fast' extra)"
)


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS",)}
    env.update(NUMBA_CACHE_DIR=str(tmp_path / "numba"), **extra)
    return env


def _start(tmp_path: Path, name: str, **extra: str) -> tuple[int, list[str], str]:
    """The daemon started to READY=1: (its threads then, the datagrams up to READY, its log)."""
    path = tmp_path / f"notify-{name}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(0.1)
    cmd = [sys.executable, "-m", "gateway", "run", "-v", "--corners", "FL,FR,RL,RR"]
    cmd += ["--interface", "virtual", "--channel", f"test-startup-{os.getpid()}-{name}"]
    env = {**_env(tmp_path, **extra), "NOTIFY_SOCKET": str(path)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    got: list[str] = []
    threads = 0
    try:
        deadline = time.monotonic() + 120
        while not got or not got[-1].startswith("READY=1"):
            assert proc.poll() is None and time.monotonic() < deadline, "no READY=1"
            try:
                got.append(sock.recv(4096).decode())
            except TimeoutError:
                continue
        threads = len(os.listdir(f"/proc/{proc.pid}/task"))
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        sock.close()
    assert proc.returncode == 0, err.decode()[-2000:]
    return threads, got, err.decode()


@pytest.mark.slow
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS starts no threads on one core")
def test_run_keeps_openblas_to_one_thread_unless_the_environment_says_otherwise(tmp_path):
    one, said, _ = _start(tmp_path, "default", DAMPER_GATEWAY_KERNEL="reference")
    two, _, _ = _start(tmp_path, "two", DAMPER_GATEWAY_KERNEL="reference", OPENBLAS_NUM_THREADS="2")
    assert one < two  # numpy's and scipy's OpenBLAS each start a thread for a second core
    assert said == [said[-1]] and said[-1].startswith("READY=1")  # the reference: nothing to load


def _compile(tmp_path: Path) -> str:
    r = subprocess.run(
        [sys.executable, "-m", "gateway", "compile", "--cache-dir", str(tmp_path / "numba")],
        env=_env(tmp_path),
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    return r.stdout


@pytest.mark.slow
@needs_numba
def test_compile_fills_the_cache_that_run_then_loads(tmp_path):
    first = _compile(tmp_path)
    m = re.match(r"compiled (\d+) functions in [\d.]+ s into (\S+) \(loaded 0\)", first)
    assert m and int(m.group(1)) > 0 and m.group(2) == str(tmp_path / "numba"), first
    assert any((tmp_path / "numba").rglob("*.nbi"))  # numba's index files
    again = _compile(tmp_path)
    assert again.startswith(f"loaded {m.group(1)} compiled functions from "), again
    _, said, log = _start(tmp_path, "numba", DAMPER_GATEWAY_KERNEL="numba")
    assert said[0].startswith("STATUS=loading the compiled observer kernel")
    assert re.search(r"^EXTEND_TIMEOUT_USEC=\d+$", said[0], re.M)
    assert said[-1].startswith("READY=1")
    assert f"DEBUG gateway.daemon: observer kernel: loaded {m.group(1)} compiled functions" in log
    assert ", kernel compiled by numba)" in log, log  # the start line at INFO says which


def test_compile_without_numba_is_one_error_line(tmp_path):
    absent = "import sys; sys.modules['numba'] = None"  # what an install without it imports
    run = f"{absent}; from gateway.cli import main; sys.exit(main(['compile']))"
    r = subprocess.run(
        [sys.executable, "-c", run], env=_env(tmp_path), capture_output=True, text=True
    )
    assert r.returncode == 2 and r.stdout == "", r.stderr
    assert r.stderr.strip().splitlines() == [
        f"error: numba is not installed ({install_hint('fast')})"
    ]
