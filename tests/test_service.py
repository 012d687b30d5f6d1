"""The gateway as a service: the watchdog means the loop is alive (whatever the bus carries),
silent sensors and another sender of the force frames are said (STATUS=, the log, HEALTH),
a hang-up stops it cleanly with a finished recording, the install target writes the units."""

import itertools
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import can
import pytest
from conftest import wait_for

from gateway.bus.codec import NetworkCodec, Status
from gateway.config import BusConfig, Config
from gateway.runtime import Gateway, Notifier
from gateway.runtime import health as health_mod
from gateway.runtime.health import NO_SENSOR_FRAMES, OTHER_SENDER
from gateway.sim import load_scenario
from gateway.sim.emulator import Emulator

WATCHDOG_USEC = 1_000_000  # a ping due every 500 ms (the unit's: 2 s)


class Listener:
    """A real AF_UNIX datagram socket standing in for systemd: each datagram with the
    monotonic time it arrived, read by a thread of its own."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.got: list[tuple[float, str]] = []
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._done.is_set():
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                return
            self.got.append((time.monotonic(), data.decode()))

    def environ(self) -> dict[str, str]:
        return {"NOTIFY_SOCKET": self.path, "WATCHDOG_USEC": str(WATCHDOG_USEC)}

    def pings(self, since: float = 0.0, until: float = float("inf")) -> list[float]:
        return [t for t, m in list(self.got) if m == "WATCHDOG=1" and since <= t <= until]

    def statuses(self) -> list[str]:
        out = []
        for _, m in list(self.got):
            out += [line[7:] for line in m.splitlines() if line.startswith("STATUS=")]
        return out

    def close(self) -> None:
        self._done.set()
        self._thread.join(5)
        self.sock.close()


def _start(gw: Gateway) -> threading.Thread:
    thread = threading.Thread(target=gw.run, daemon=True)
    thread.start()
    assert gw.ready.wait(10)
    return thread


def _gaps(times: list[float]) -> list[float]:
    return [b - a for a, b in itertools.pairwise(times)]


def test_watchdog_comes_from_the_loop_on_a_silent_bus(
    tmp_path, default_observer, monkeypatch, caplog
):
    monkeypatch.setattr(health_mod, "SILENT_WARNING_S", 0.3)  # STALE and warned within the run
    caplog.set_level(logging.WARNING, logger="gateway.daemon")
    listener = Listener(tmp_path / "notify")
    channel = "service-silent"
    config = Config(bus=BusConfig("virtual", channel))
    gw = Gateway(config, observer=default_observer, notifier=Notifier(listener.environ()))
    health = gw.codec["HEALTH_RL"]
    watcher = config.bus.open()  # hears the gateway's frames, sends nothing
    try:
        t0 = time.monotonic()
        thread = _start(gw)
        frames = []
        while time.monotonic() - t0 < 3.0:  # no traffic at all for 3 s
            m = watcher.recv(0.05)
            if m is not None and m.arbitration_id == health.frame_id:
                frames.append(m)
        t1 = time.monotonic()
    finally:
        gw.stop()
        thread.join(5)
        watcher.shutdown()
        listener.close()
    assert listener.got[0][1].startswith("READY=1")
    pings = listener.pings(since=t0, until=t1)
    assert len(pings) >= 4  # one every 500 ms over 3 s: 6 expected
    # every half WATCHDOG_USEC: systemd's limit, WATCHDOG_USEC, never reached
    assert max(_gaps([listener.got[0][0], *pings])) < WATCHDOG_USEC / 1e6
    status = listener.statuses()[-1]
    assert "no sensor frames" in status and status.startswith("RL STALE"), status
    assert frames, "no HEALTH_RL frame from the silent corner"
    assert all(health.decode(m.data)["FaultFlags"] == NO_SENSOR_FRAMES for m in frames)
    silent = [r for r in caplog.records if "no valid ACCEL_RL frame" in r.getMessage()]
    assert len(silent) == 1  # one warning per silence
    assert listener.got[-1][1] == "STOPPING=1"


def test_watchdog_keeps_coming_with_traffic_and_status_counts_samples(tmp_path, default_observer):
    listener = Listener(tmp_path / "notify")
    config = Config(bus=BusConfig("virtual", "service-traffic"))
    gw = Gateway(config, observer=default_observer, notifier=Notifier(listener.environ()))
    codec = NetworkCodec()
    bus = config.bus.open(can_filters=[{"can_id": codec["FORCE_RL"].frame_id, "can_mask": 0x7FF}])
    emu = Emulator(
        replace(load_scenario("iso-c"), duration_s=3.0), config, bus, codec=codec, pacing="realtime"
    )
    try:
        thread = _start(gw)
        t0 = time.monotonic()
        emu.run(2000)  # 2 s of frames at 1 kHz
        t1 = time.monotonic()
        wait_for(
            lambda: any(" samples" in s and "RL OK" in s for s in listener.statuses()),
            "a status line counting RL's samples",
        )
    finally:
        gw.stop()
        thread.join(5)
        bus.shutdown()
        listener.close()
    pings = listener.pings(since=t0, until=t1)
    assert len(pings) >= 2 and max(_gaps(pings)) < WATCHDOG_USEC / 1e6
    counted = [s for s in listener.statuses() if s.startswith("RL OK")]
    assert counted and int(counted[-1].split()[2]) > 500  # "RL OK 1000 samples, …"
    assert gw.corners["RL"].counters.accel > 500


def test_a_hung_loop_sends_no_watchdog(tmp_path, default_observer):
    """The loop's thread blocked in a frame's handler: no ping while it is stuck, pings again
    once it is let go (the loop's own tick is the watchdog, never another thread)."""
    listener = Listener(tmp_path / "notify")
    config = Config(bus=BusConfig("virtual", "service-hung"))
    gw = Gateway(config, observer=default_observer, notifier=Notifier(listener.environ()))
    loop = gw.corners["RL"]
    entered, release = threading.Event(), threading.Event()

    def stuck(_data, _now, _timestamp):
        entered.set()
        release.wait(10)

    gw._dispatch[loop.accel.frame_id] = (loop, stuck)
    sender = config.bus.open()
    try:
        thread = _start(gw)
        wait_for(lambda: len(listener.pings()) >= 2, "two watchdog pings")
        sender.send(
            can.Message(arbitration_id=loop.accel.frame_id, data=bytes(8), is_extended_id=False)
        )
        assert entered.wait(5)
        # the loop is inside the handler: a ping sent before it is already in the socket
        hung_at = time.monotonic()
        time.sleep(1.5)  # the window observed: three pings due in it
        hung_until = time.monotonic()
        hung = listener.pings(since=hung_at, until=hung_until)
        release.set()
        wait_for(lambda: listener.pings(since=hung_until), "a ping after the hang")
    finally:
        release.set()
        gw.stop()
        thread.join(5)
        sender.shutdown()
        listener.close()
    assert hung == []


def test_another_sender_of_our_force_frames_is_noticed(tmp_path, default_observer, caplog):
    """Two handles on one virtual channel: the gateway's, and another node that sends
    FORCE_RL frames as a second gateway would."""
    caplog.set_level(logging.WARNING, logger="gateway.daemon")
    listener = Listener(tmp_path / "notify")
    config = Config(bus=BusConfig("virtual", "service-two-senders"))
    gw = Gateway(config, observer=default_observer, notifier=Notifier(listener.environ()))
    force, health = gw.codec["FORCE_RL"], gw.codec["HEALTH_RL"]
    assert force.frame_id in {f["can_id"] for f in gw.can_filters}
    other = config.bus.open()
    flags = []
    try:
        thread = _start(gw)
        for k in range(50):
            data = force.encode({"Status": int(Status.OK), "DamperForce": 1.0}, k % 15)
            other.send(can.Message(arbitration_id=force.frame_id, data=data, is_extended_id=False))
            time.sleep(0.002)
        counters = gw.corners["RL"].counters
        wait_for(lambda: counters.other_sender == 50, "50 frames of the other sender counted")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and OTHER_SENDER not in flags:
            m = other.recv(0.05)
            if m is not None and m.arbitration_id == health.frame_id:
                flags.append(health.decode(m.data)["FaultFlags"])
        wait_for(
            lambda: any("another sender of FORCE_RL" in s for s in listener.statuses()),
            "a status line naming the other sender",
        )
    finally:
        gw.stop()
        thread.join(5)
        other.shutdown()
        listener.close()
    assert OTHER_SENDER in flags
    said = [r for r in caplog.records if "sent by another node" in r.getMessage()]
    assert len(said) == 1, [r.getMessage() for r in said]  # once per occurrence
    assert "other_sender=50" in caplog.text or counters.as_dict()["other_sender"] == 50


def test_receive_own_messages_turns_the_other_sender_check_off(default_observer):
    config = Config(bus=BusConfig("virtual", "service-own", kwargs={"receive_own_messages": True}))
    gw = Gateway(config, observer=default_observer)
    assert gw.corners["RL"].force.frame_id not in {f["can_id"] for f in gw.can_filters}


def test_udp_multicast_hears_its_own_frames_so_the_check_is_off(default_observer):
    """python-can's udp_multicast hands a process its own frames back (the group's loopback):
    on it the gateway's own FORCE frames would count as another sender's."""
    pytest.importorskip("msgpack")
    config = Config(bus=BusConfig("udp_multicast", "239.74.163.9"))
    gw = Gateway(config, observer=default_observer)
    force = gw.corners["RL"].force
    assert force.frame_id not in {f["can_id"] for f in gw.can_filters}
    bus = config.bus.open()
    try:
        data = force.encode({"Status": 1, "DamperForce": 1.0}, 0)
        bus.send(can.Message(arbitration_id=force.frame_id, data=data, is_extended_id=False))
        echo = bus.recv(2.0)  # the loopback this check exists for
    finally:
        bus.shutdown()
    assert echo is not None and echo.arbitration_id == force.frame_id


def test_sighup_stops_run_cleanly_with_a_finished_recording(tmp_path):
    from mcap.reader import make_reader

    listener = Listener(tmp_path / "notify")
    env = {**os.environ, "NOTIFY_SOCKET": listener.path}
    record = tmp_path / "rec"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gateway",
            "run",
            "-i",
            "virtual",
            "-c",
            "hup",
            "--record",
            str(record),
        ],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group: the hang-up reaches the writer too
    )
    try:
        wait_for(
            lambda: any(m.startswith("READY=1") for _, m in listener.got), "READY=1", timeout_s=120
        )
        os.killpg(proc.pid, signal.SIGHUP)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err  # as for SIGTERM
    assert "SIGHUP: stopping" in err and "corner RL: accel=0" in err, err
    files = sorted(record.glob("*.mcap"))
    assert files, err
    with files[0].open("rb") as f:
        reader = make_reader(f)
        list(reader.iter_messages())
        assert reader.get_summary() is not None  # finished: summary and index written
    assert listener.got[-1][1] == "STOPPING=1"


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed"
)
def test_install_units_writes_units_that_verify(tmp_path):
    """``make install-units`` into a temporary root, against this environment's venv: the
    units name the venv's command, verify clean (the template as an instance too)."""
    venv = Path(sys.executable).parent.parent
    if not (venv / "bin" / "damper-gateway").exists() or shutil.which("make") is None:
        pytest.skip("no damper-gateway command beside this Python, or no make")
    units, conf = tmp_path / "units", tmp_path / "etc"
    r = subprocess.run(
        [
            "make",
            "--no-print-directory",
            "install-units",
            f"PREFIX={tmp_path / 'usr'}",
            f"SERVICE_VENV={venv}",
            f"SYSTEMD_DIR={units}",
            f"CONF_DIR={conf}",
        ],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "usr" / "bin" / "damper-gateway").resolve() == (
        venv / "bin" / "damper-gateway"
    ).resolve()
    assert (conf / "gateway.toml").exists()
    for name in ("damper-gateway.service", "damper-gateway@vcan0.service"):
        text = (units / name.replace("@vcan0", "@")).read_text()
        assert f"ExecStart={venv}/bin/damper-gateway run --config {conf}/gateway.toml" in text
        v = subprocess.run(
            ["systemd-analyze", "verify", str(units / name)], capture_output=True, text=True
        )
        problems = [line for line in (v.stdout + v.stderr).splitlines() if "damper-gateway" in line]
        assert v.returncode == 0 and not problems, v.stdout + v.stderr


def test_another_sender_stops_run_with_status_3_when_configured(tmp_path, capfd):
    """``gateway.other_sender = "exit"``: ``run`` (in this process, on a virtual channel
    another handle sends FORCE_RL on from a thread) stops with exit status 3 and says why."""
    from gateway.bus.codec import NetworkCodec
    from gateway.cli import main

    conf = tmp_path / "gw.toml"
    conf.write_text(
        '[bus]\ninterface = "virtual"\nchannel = "two-gateways"\n[gateway]\nother_sender = "exit"\n'
    )
    force = NetworkCodec()["FORCE_RL"]
    data = force.encode({"Status": int(Status.OK), "DamperForce": 1.0}, 0)
    msg = can.Message(arbitration_id=force.frame_id, data=data, is_extended_id=False)
    done = threading.Event()

    def other_gateway() -> None:
        with can.Bus(interface="virtual", channel="two-gateways") as other:
            while not done.wait(0.05):
                other.send(msg)

    sender = threading.Thread(target=other_gateway, daemon=True)
    sender.start()
    try:
        status = main(["run", "--config", str(conf)])
    finally:
        done.set()
        sender.join(5)
    assert status == 3
    assert "another sender of FORCE_RL on the bus" in capfd.readouterr().err


def test_other_sender_action_is_checked(tmp_path):
    from gateway.config import load_config
    from gateway.errors import ConfigError

    conf = tmp_path / "gw.toml"
    conf.write_text('[gateway]\nother_sender = "ignore"\n')
    with pytest.raises(ConfigError, match=r"gateway.other_sender = 'ignore': expected one of"):
        load_config(conf)
