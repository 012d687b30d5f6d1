"""A real bus, or a clear error: ``run``, ``emulate`` and ``replay --bus`` refuse python-can's
in-process virtual bus unless it is asked for, and a bus that does not open says what to do."""

from __future__ import annotations

import errno
import logging
import socket

import can
import can.util
import pytest

from gateway.cli import main
from gateway.config import BusConfig, load_config
from gateway.errors import BusError, ConfigError, DamperGatewayError
from gateway.util.busopen import bus_hint, can_devices, error_number

UDP = "239.74.163.2"  #: python-can's udp_multicast IPv4 group


@pytest.fixture
def no_bus_configured(tmp_path, monkeypatch):
    """python-can's sources empty: a home of our own, none of the machine's CAN_* variables."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(
        can.util, "CONFIG_FILES", [f for f in can.util.CONFIG_FILES if not f.startswith("/etc")]
    )
    monkeypatch.setattr(can, "rc", {})
    return home


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize(
    "argv",
    [["run"], ["emulate", "--duration", "0.1"], ["replay", "--bus", "{recording}"]],
)
def test_no_bus_chosen_is_refused_naming_the_ways_to_choose_one(
    no_bus_configured, tmp_path, capsys, argv
):
    argv = [a.format(recording=tmp_path / "none.mcap") for a in argv]
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert "no CAN bus chosen" in line and "virtual" in line
    for way in ("-i/-c", "-i socketcan -c vcan0", f"-i udp_multicast -c {UDP}", "[bus]"):
        assert way in line
    for way in ("~/can.conf", "CAN_INTERFACE", "CAN_CHANNEL"):
        assert way in line


def test_a_channel_without_an_interface_is_no_choice(no_bus_configured, monkeypatch, capsys):
    monkeypatch.setenv("CAN_CHANNEL", "vcan0")
    assert main(["run"]) == 2
    assert "channel 'vcan0' from environment CAN_CHANNEL, no interface" in _one_error_line(capsys)


def test_the_virtual_bus_asked_for_is_chosen(no_bus_configured, tmp_path, monkeypatch):
    assert not load_config().bus.chosen  # the default: demo, simulate, the loopback keep it
    assert load_config().bus.interface == "virtual"
    assert load_config(overrides={"bus.interface": "virtual"}).bus.chosen  # -i virtual
    toml = tmp_path / "g.toml"
    toml.write_text('[bus]\ninterface = "virtual"\nchannel = "x"\n')
    assert load_config(toml).bus.chosen
    (no_bus_configured / ".canrc").write_text("[default]\ninterface = virtual\n")
    assert load_config().bus.chosen
    (no_bus_configured / ".canrc").unlink()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    bus = load_config().bus
    assert bus.chosen and bus.where("interface") == "environment CAN_INTERFACE"
    bus.require_chosen("run")
    BusConfig("virtual", "built-in-code").require_chosen("run")  # built in code: chosen


def test_the_refusal_is_a_bus_error_of_the_project(no_bus_configured):
    with pytest.raises(BusError) as exc:
        load_config().bus.require_chosen("emulate")
    assert isinstance(exc.value, ConfigError) and isinstance(exc.value, DamperGatewayError)
    assert str(exc.value).startswith("emulate: no CAN bus chosen")


def _af_can() -> bool:
    try:
        socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


@pytest.mark.skipif(_af_can(), reason="this kernel has SocketCAN")
def test_a_kernel_without_socketcan_says_what_to_load(capsys):
    with pytest.raises(BusError) as exc:
        BusConfig("socketcan", "vcan0").open()
    assert isinstance(exc.value.__cause__, OSError)
    assert exc.value.__cause__.errno == errno.EAFNOSUPPORT
    assert main(["emulate", "--duration", "0.1", "-i", "socketcan", "-c", "vcan0"]) == 2
    line = _one_error_line(capsys)
    assert "Address family not supported" in line
    assert "this kernel has no SocketCAN (AF_CAN)" in line
    assert "`modprobe can can_raw vcan`" in line
    assert "ip link add dev vcan0 type vcan" in line
    assert f"-i udp_multicast -c {UDP}" in line


def test_error_numbers_through_python_cans_wrapping():
    assert error_number(OSError(errno.ENODEV, "No such device")) == errno.ENODEV
    wrapped = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
    assert error_number(wrapped) == errno.ENETDOWN
    try:
        try:
            raise OSError(errno.EACCES, "Permission denied")
        except OSError as inner:
            raise can.CanInitializationError("cannot open") from inner
    except can.CanError as outer:
        assert error_number(outer) == errno.EACCES
    assert error_number(ValueError("no number")) is None


def _sys_net(root, devices: dict[str, tuple[int, int]]):
    for name, (kind, flags) in devices.items():
        (root / name).mkdir(parents=True)
        (root / name / "type").write_text(f"{kind}\n")
        (root / name / "flags").write_text(f"{flags:#x}\n")
    return root


def test_can_devices_read_from_sys(tmp_path):
    root = _sys_net(tmp_path / "net", {"eth0": (1, 0x1003), "vcan0": (280, 0xC1), "can1": (280, 0)})
    (root / "broken").mkdir()  # no type: left out
    assert can_devices(root) == ["can1", "vcan0"]
    assert can_devices(tmp_path / "missing") == []


def test_no_such_device_gives_the_recipe_and_the_devices_there_are(tmp_path):
    root = _sys_net(tmp_path / "net", {"eth0": (1, 0x1003), "vcan1": (280, 0xC1)})
    hint = bus_hint(OSError(errno.ENODEV, "No such device"), "socketcan", "vcan0", root=root)
    assert hint is not None and "no CAN device 'vcan0'" in hint
    assert "ip link add dev vcan0 type vcan" in hint and "CAN devices: vcan1" in hint
    none = bus_hint(OSError(errno.ENODEV, "No such device"), "socketcan", "x", root=tmp_path)
    assert none is not None and "this machine has no CAN device" in none
    long_name = OSError("AF_CAN interface name too long")  # CPython's check, no errno
    assert "no CAN device" in (bus_hint(long_name, "socketcan", "a" * 20, root=root) or "")


def test_link_down_and_permissions_say_what_to_do():
    down = bus_hint(can.CanOperationError("Network is down", errno.ENETDOWN), "socketcan", "can0")
    assert down is not None and "`ip link set up can0`" in down and "type can bitrate" in down
    for number in (errno.EPERM, errno.EACCES):
        hint = bus_hint(OSError(number, "not permitted"), "socketcan", "can0")
        assert hint is not None and "CAP_NET_RAW" in hint
    assert bus_hint(OSError(errno.EIO, "I/O error"), "socketcan", "can0") is None
    assert bus_hint(ValueError("bad"), "socketcan", "can0") is None
    assert bus_hint(OSError(errno.EIO, "I/O error"), "pcan", "PCAN_USBBUS1") is None
    msgpack = can.CanInterfaceNotImplementedError("msgpack not installed")
    assert "`pip install msgpack`" in (bus_hint(msgpack, "udp_multicast", UDP) or "")


def test_an_open_error_keeps_its_cause_and_adds_the_hint(monkeypatch):
    def refuse(*_args, **_kwargs):
        raise OSError(errno.ENODEV, "No such device")

    monkeypatch.setattr(can, "Bus", refuse)
    with pytest.raises(BusError) as exc:
        BusConfig("socketcan", "vcan9", sources={"channel": "g.toml: bus.channel"}).open()
    text = str(exc.value)
    assert "channel='vcan9' (g.toml: bus.channel)" in text
    assert "No such device; no CAN device 'vcan9'" in text
    assert isinstance(exc.value.__cause__, OSError)


def test_a_link_down_on_send_says_how_to_bring_it_up(caplog):
    """SocketCAN binds to a link that is down and reports it on the next send: the
    emulator's first send failure says what to do."""
    from dataclasses import replace

    from gateway.config import Config
    from gateway.sim import load_scenario
    from gateway.sim.emulator import Emulator

    bus = can.Bus(interface="virtual", channel="bus-open-down")
    try:
        config = Config(bus=BusConfig("socketcan", "vcan0"))
        emu = Emulator(replace(load_scenario("sine"), duration_s=0.01), config, bus)
        down = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        with caplog.at_level(logging.WARNING, logger="gateway.emulator"):
            emu._send_failed(down)
            emu._send_failed(down)
    finally:
        bus.shutdown()
    assert emu.stats.send_errors == 2
    assert caplog.text.count("send failed") == 1 and "`ip link set up vcan0`" in caplog.text
