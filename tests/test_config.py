import logging
import os
import signal
import string
import subprocess
import sys

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.cli import build_parser, main
from gateway.config import _SCHEMA, SHARED_KINDS, Config, bus_overrides, load_config
from gateway.errors import ConfigError


@pytest.fixture(autouse=True)
def isolated_home(tmp_path, monkeypatch):
    """python-can's sources: a home of our own, none of the machine's CAN_* variables."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(
        can.util, "CONFIG_FILES", [f for f in can.util.CONFIG_FILES if not f.startswith("/etc")]
    )
    return home


def _flags(*argv):
    """The overrides that ``damper-gateway run ARGV`` hands to load_config."""
    args = build_parser().parse_args(["run", *argv])
    return bus_overrides(args)


def test_layering_file_environment_flags(tmp_path, monkeypatch):
    f = tmp_path / "g.toml"
    f.write_text(
        '[bus]\ninterface = "virtual"\nchannel = "from-file"\nbitrate = 500000\n'
        '[gateway]\ncorners = ["FL", "RL"]\n'
    )
    c = load_config(f)
    assert c.bus.channel == "from-file" and c.corners == ("FL", "RL") and c.bus.bitrate == 500000
    # the environment is python-can's: under the service's TOML file, over python-can's files
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    assert load_config(f).bus.channel == "from-file"
    c = load_config()
    assert c.bus.channel == "from-env" and c.bus.bitrate == 250000
    assert c.bus.where("channel") == "environment CAN_CHANNEL"
    c = load_config(f, overrides={"bus.channel": "flag"})
    assert c.bus.channel == "flag" and c.bus.where("channel") == "command line -c/--channel"


def test_canrc_channel_and_bus_kwargs_reach_the_opened_bus(isolated_home):
    (isolated_home / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = from-canrc\nreceive_own_messages = True\n"
    )
    config = load_config(
        overrides=_flags("--bus-kwargs", "rx_queue_size=77", "preserve_timestamps=True")
    )
    assert config.bus.where("channel") == f"{isolated_home / '.canrc'}: channel"
    bus = config.bus.open()
    try:
        assert bus.channel_id == "from-canrc"
        assert bus.receive_own_messages is True  # from ~/.canrc
        assert bus.queue.maxsize == 77 and bus.preserve_timestamps is True  # --bus-kwargs
        msg = can.Message(arbitration_id=0x123, data=b"\x01", timestamp=12.5, is_extended_id=False)
        bus.send(msg)
        back = bus.recv(timeout=1.0)
        assert back is not None and back.timestamp == 12.5  # preserve_timestamps acts
    finally:
        bus.shutdown()


def test_default_channel_is_the_virtual_bus_only(isolated_home):
    c = load_config()
    assert (c.bus.interface, c.bus.channel, c.bus.bitrate) == ("virtual", "damper-bench", None)
    (isolated_home / ".canrc").write_text("[default]\ninterface = socketcan\n")
    c = load_config()
    assert c.bus.interface == "socketcan" and c.bus.channel is None
    assert "bitrate" not in c.bus.bus_kwargs()  # no bitrate forced on an interface
    assert c.bus.nominal_bitrate == 1_000_000


def test_fd_data_bitrate_and_timing_flags_reach_the_bus_arguments():
    c = load_config(
        overrides=_flags(
            "-i", "virtual", "-c", "fd", "--fd", "--data-bitrate", "2000000", "-b", "500000"
        )
    )
    kw = c.bus.bus_kwargs()
    assert kw["fd"] is True and kw["data_bitrate"] == 2_000_000 and kw["bitrate"] == 500_000
    c = load_config(
        overrides=_flags(
            "--timing", "f_clock=8000000", "brp=1", "tseg1=5", "tseg2=2", "sjw=1", "nof_samples=1"
        )
    )
    assert isinstance(c.bus.timing, can.BitTiming) and c.bus.timing.bitrate == 1_000_000
    assert c.bus.bus_kwargs()["timing"] is c.bus.timing


def test_toml_timing_and_kwargs(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text(
        '[bus]\ninterface = "virtual"\nchannel = "t"\n'
        "timing = {f_clock = 8000000, brp = 2, tseg1 = 5, tseg2 = 2, sjw = 1}\n"
        "[bus.kwargs]\nrx_queue_size = 5\n"
    )
    c = load_config(f)
    assert c.bus.timing.bitrate == 500_000 and c.bus.nominal_bitrate == 500_000
    bus = c.bus.open()
    try:
        assert bus.queue.maxsize == 5
    finally:
        bus.shutdown()
    f.write_text("[bus]\ntiming = {f_clock = 8000000, brp = 2}\n")
    with pytest.raises(ConfigError, match=r"g\.toml: bus\.timing = "):
        load_config(f)


@pytest.mark.parametrize(
    "var,value,fragment",
    [
        ("CAN_INTERFACE", "nope", "environment CAN_INTERFACE = 'nope': expected one of"),
        ("CAN_BITRATE", "x", "environment CAN_BITRATE = 'x': expected an integer bitrate"),
        ("CAN_CONFIG", "{not json", "environment CAN_CONFIG = '{not json': expected a JSON object"),
        ("CAN_CONFIG", '{"bitrate": 12}', "environment CAN_CONFIG: bitrate = 12: expected"),
    ],
)
def test_bad_python_can_environment_names_the_variable(monkeypatch, var, value, fragment):
    monkeypatch.setenv(var, value)
    with pytest.raises(ConfigError, match=fragment.replace("{", "\\{")):
        load_config()


def test_bad_canrc_names_the_file(isolated_home):
    rc = isolated_home / ".canrc"
    rc.write_text("[default]\ninterface = nope\n")
    with pytest.raises(ConfigError, match=f"{rc}: interface = 'nope'"):
        load_config()
    rc.write_text("interface = virtual\n")  # no section header
    with pytest.raises(ConfigError, match=f"{rc}: not a valid python-can configuration"):
        load_config()


def test_open_failure_names_the_sources(isolated_home):
    (isolated_home / ".canrc").write_text(
        "[default]\ninterface = socketcan\nchannel = no-such-can9\n"
    )
    with pytest.raises(ConfigError, match=r"channel='no-such-can9' \(.*\.canrc: channel\)"):
        load_config().bus.open()


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("[bus]\nspeed = 1\n", "unknown key bus.speed"),
        ('[bus]\nbitrate = "fast"\n', "bus.bitrate = 'fast': expected an integer"),
        ("[bus]\nbitrate = 1\n", "bus.bitrate = 1: expected an integer bitrate 10000"),
        ('[bus]\ninterface = "nope"\n', "bus.interface = 'nope': expected one of"),
        ("[bus]\nkwargs = 3\n", "bus.kwargs = 3: expected a table"),
        ('[gateway]\ncorners = ["XX"]\n', "gateway.corners = \\['XX'\\]"),
        ('[gateway]\ncorners = [["RL"]]\n', "gateway.corners = \\[\\['RL'\\]\\]"),
        ("[gateway]\ncorners = []\n", "gateway.corners = \\[\\]: expected distinct"),
        ("[gateway]\nstale_after_s = -1\n", "gateway.stale_after_s = -1: expected a number > 0"),
        (
            "[gateway]\nduty_timeout_s = nan\n",
            "gateway.duty_timeout_s = nan: expected a number > 0",
        ),
        (
            "[gateway]\nrealtime_priority = true\n",
            "gateway.realtime_priority = True: expected an int",
        ),
        ("[gateway]\nduty_timeout_s = 1\npwm_timeout_s = 1\n", "pwm_timeout_s and gateway.duty"),
        (
            '[messages]\naccel = "ACCEL"\n',
            "messages.accel = 'ACCEL': expected a name with \\{corner\\}",
        ),
        ('[messages]\naccel = "ACCEL_{corner}_{x}"\n', "messages.accel = .*unknown field \\{x\\}"),
        ('[messages]\nforce = "{corner}{0}"\n', "messages.force = .*unknown field \\{0\\}"),
        ('[messages]\nduty = "D_{corner}_{}"\n', "messages.duty = .*unknown field \\{\\}"),
        ('[messages]\nduty = "D_{corner.x}"\n', "messages.duty = .*unknown field \\{corner.x\\}"),
        ('[messages]\ntruth = "T_{corner"\n', "messages.truth = .*not a valid name template"),
        ('[messages]\ntruth = "T_{corner!r}"\n', "messages.truth = .*no conversion or format"),
        ("[wheels]\n", "unknown table \\[wheels\\]"),
        ("[bus\n", "not valid TOML"),
    ],
)
def test_bad_configuration_names_key_value_and_expectation(tmp_path, text, fragment):
    f = tmp_path / "g.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=fragment):
        load_config(f)


@pytest.mark.parametrize(
    "data,fragment",
    [
        (bytes(range(256)) * 4, "not UTF-8 text"),
        (b"a = " + b"[" * 100_000 + b"]" * 100_000, "nested too deeply|not valid TOML"),
    ],
)
def test_a_config_file_that_is_not_toml_text(tmp_path, data, fragment):
    f = tmp_path / "g.toml"
    f.write_bytes(data)
    with pytest.raises(ConfigError, match=f"{f}: .*({fragment})"):
        load_config(f)


def test_literal_braces_in_a_template(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text('[messages]\naccel = "ACC{{x}}_{corner}"\n')
    assert load_config(f).message("accel", "RL") == "ACC{x}_RL"


def test_duty_timeout_and_its_deprecated_name(tmp_path, caplog):
    f = tmp_path / "g.toml"
    f.write_text("[gateway]\nduty_timeout_s = 0.3\n")
    assert load_config(f).duty_timeout_s == 0.3
    f.write_text("[gateway]\npwm_timeout_s = 0.4\n")
    with caplog.at_level(logging.WARNING, logger="gateway.config"):
        c = load_config(f)
    assert c.duty_timeout_s == 0.4
    assert "gateway.pwm_timeout_s is deprecated: rename it gateway.duty_timeout_s" in caplog.text


def test_wrong_config_exits_2_with_one_line(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text('[gateway]\ncorners = ["ZZ"]\n')
    assert main(["run", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "gateway.corners" in err and "Traceback" not in err
    assert main(["run", "--observer", str(tmp_path / "missing.json"), "-i", "virtual"]) == 2
    assert "missing.json" in capsys.readouterr().err


_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True),
    st.text(max_size=12),
    st.lists(st.text(alphabet=string.ascii_uppercase, max_size=3), max_size=5),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
)
_keys = st.sampled_from(
    [f"{t}.{k}" for t, keys in _SCHEMA.items() for k in keys] + ["bus.speed", "gateway.x"]
)


@pytest.mark.slow
@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.dictionaries(_keys, _values, max_size=4))
def test_any_values_give_a_config_or_a_clean_error(overrides):
    try:
        config = load_config(overrides={k: v for k, v in overrides.items() if v is not None})
    except ConfigError as err:
        assert str(err)
    else:
        assert isinstance(config, Config)
        for kind in ("accel", "duty", "force", "truth"):
            for corner in config.corners:
                name = config.message(kind, corner)
                assert name.strip()
                assert corner in name or (
                    "{corner}" not in config.messages[kind] and kind in SHARED_KINDS
                )


@pytest.mark.slow
def test_run_opens_the_canrc_channel(isolated_home, tmp_path):
    """``damper-gateway run`` with no bus flag opens what ~/.canrc says, as can.logger does."""
    (isolated_home / ".canrc").write_text("[default]\ninterface = virtual\nchannel = rc-bench\n")
    env = {**os.environ, "HOME": str(isolated_home)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway", "run", "--bus-kwargs", "rx_queue_size=64"],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = ""
        for line in proc.stderr:
            if " open, corners " in line or "error" in line:
                break
        assert "bus virtual:rc-bench open" in line
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=20)
    assert proc.returncode == 0
