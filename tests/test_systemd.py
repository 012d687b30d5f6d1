"""The systemd units (systemd-analyze) and the sd_notify protocol against a real socket."""

import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import missing_system_package, wait_for

from gateway.bus.codec import NetworkCodec
from gateway.config import BusConfig, Config
from gateway.runtime import Gateway, Notifier
from gateway.sim import load_scenario
from gateway.sim.emulator import Emulator

UNITS = sorted(Path("systemd").glob("*.service"))
analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason=missing_system_package("systemd-analyze is not installed (Debian package systemd)"),
)


@analyze
@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_unit_security_score(unit):
    out = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(unit)], capture_output=True, text=True
    ).stdout
    score = float(re.search(r"Overall exposure level for \S+: ([\d.]+)", out).group(1))
    assert score <= 1.5, out[-2000:]


@analyze
@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_unit_verifies_clean(unit, tmp_path):
    exe = Path(sys.executable).parent / "damper-gateway"
    text = unit.read_text().replace("/usr/local/bin/damper-gateway", str(exe))
    copy = tmp_path / unit.name
    copy.write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True)
    problems = [
        line
        for line in (r.stdout + r.stderr).splitlines()
        if unit.name in line or "Unknown" in line or "Failed" in line
    ]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr
    assert not re.search(r"^PrivateNetwork=", text, re.M) and "DynamicUser=yes" in text


def _listen(path):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(0.05)
    return s


def _drain(s):
    got = []
    while True:
        try:
            got.append(s.recv(4096).decode())
        except (TimeoutError, BlockingIOError):
            return got


def test_notifier_speaks_to_a_real_datagram_socket(tmp_path):
    path = str(tmp_path / "notify")
    s = _listen(path)
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"})
    assert n.watchdog_interval_s == pytest.approx(0.2)
    n.ready("RL INIT")
    n.watchdog()
    n.status("RL OK")
    n.stopping()
    assert _drain(s) == ["READY=1\nSTATUS=RL INIT", "WATCHDOG=1", "STATUS=RL OK", "STOPPING=1"]
    n.close()
    s.close()


def test_abstract_socket_and_silence_when_unset():
    name = f"damper-gateway-test-{time.monotonic_ns()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(0.5)
    Notifier({"NOTIFY_SOCKET": "@" + name}).ready()
    assert s.recv(100) == b"READY=1"
    s.close()
    quiet = Notifier({})
    assert not quiet.enabled and quiet.ready() is False and quiet.watchdog_interval_s is None


def test_daemon_ready_watchdog_flowing_and_silent_then_stopping(tmp_path, default_observer):
    path = str(tmp_path / "notify")
    s = _listen(path)
    config = Config(bus=BusConfig("virtual", "test-notify"), stale_after_s=0.05)
    notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000"})  # ping every 50 ms
    gw = Gateway(config, observer=default_observer, notifier=notifier)
    thread = threading.Thread(target=gw.run, daemon=True)
    thread.start()
    gw.ready.wait(5)
    first = wait_for(lambda: _drain(s), "READY=1 sent")
    assert first and first[0].startswith("READY=1")
    codec = NetworkCodec()
    bus = config.bus.open(can_filters=[{"can_id": codec["FORCE_RL"].frame_id, "can_mask": 0x7FF}])
    emu = Emulator(
        replace(load_scenario("iso-c"), duration_s=2.0), config, bus, codec=codec, pacing="realtime"
    )
    emu.run(500)  # 0.5 s of frames at 1 kHz
    flowing = _drain(s)
    # the bus goes silent: STALE, then 0.45 s more of it (a STALE frame every stale_after_s)
    rl = gw.corners["RL"]
    wait_for(lambda: rl.status.name == "STALE", "the corner is STALE")
    sent = rl.counters.sent
    wait_for(lambda: rl.counters.sent >= sent + 9, "nine more STALE frames")
    silent = _drain(s)

    def said_silent() -> bool:  # the status goes out with the next ping: a loaded machine lags
        silent.extend(_drain(s))
        return any("no sensor frames" in m for m in silent if m.startswith("STATUS="))

    wait_for(said_silent, "STATUS= saying no sensor frames")
    gw.stop()
    thread.join(5)
    bus.shutdown()
    last = _drain(s)
    assert flowing.count("WATCHDOG=1") >= 5
    assert silent.count("WATCHDOG=1") >= 5  # the loop is alive: the bus's silence is no hang
    assert any("no sensor frames" in m for m in silent if m.startswith("STATUS="))
    assert any(m.startswith("STATUS=RL") for m in flowing + silent)
    assert last[-1] == "STOPPING=1"
    s.close()


TEMPLATE = Path("systemd/damper-gateway@.service")


def _verify_problems(path, names):
    r = subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True)
    out = r.stdout + r.stderr
    problems = [line for line in out.splitlines() if any(n in line for n in names)]
    return r.returncode, problems, out


@analyze
def test_template_unit_instance_verifies_clean(tmp_path):
    """The template as systemd loads it: an instance (damper-gateway@vcan0.service) from the
    template file beside it, its ExecStart= on this environment's command."""
    exe = Path(sys.executable).parent / "damper-gateway"
    text = TEMPLATE.read_text().replace("/usr/local/bin/damper-gateway", str(exe))
    (tmp_path / TEMPLATE.name).write_text(text)
    code, problems, out = _verify_problems(
        tmp_path / "damper-gateway@vcan0.service", (TEMPLATE.name, "@vcan0", "Unknown", "Failed")
    )
    assert code == 0 and not problems, out
    assert "-i socketcan -c %i" in text and "sys-subsystem-net-devices-%i.device" in text


def _score(path):
    out = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(path)], capture_output=True, text=True
    ).stdout
    return float(re.search(r"Overall exposure level for \S+: ([\d.]+)", out).group(1))


@analyze
def test_template_instance_has_the_plain_units_exposure(tmp_path):
    (tmp_path / TEMPLATE.name).write_text(TEMPLATE.read_text())
    instance = _score(tmp_path / "damper-gateway@vcan0.service")
    assert instance == _score(Path("systemd/damper-gateway.service")) <= 1.1


def test_template_differs_from_the_plain_unit_only_in_its_interface():
    """Same [Service] hardening, watchdog and limits: the template's lines are the plain
    unit's but for its comments, the interface (%i) and the recordings' directory."""

    def settings(path):
        return [
            line
            for line in path.read_text().splitlines()
            if line and not line.startswith("#") and "%i" not in line
        ]

    plain = settings(Path("systemd/damper-gateway.service"))
    template = settings(TEMPLATE)
    differ = {line for line in plain if line not in template}
    assert differ == {
        "Description=damper-gateway: damper force estimation over CAN",
        "After=network.target sys-subsystem-net-devices-can0.device",
        "Wants=sys-subsystem-net-devices-can0.device",
        "ExecStart=/usr/local/bin/damper-gateway run --config /etc/damper-gateway/gateway.toml "
        "--record ${STATE_DIRECTORY}",
        "StateDirectory=damper-gateway",
    }
    assert [line for line in template if line not in plain] == []
    for line in (
        "WatchdogSignal=SIGTERM",
        "StartLimitIntervalSec=60s",
        "StartLimitBurst=5",
        "TimeoutStopSec=20s",
    ):
        assert line in plain
