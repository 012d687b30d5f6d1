import pytest

from gateway.cli import main
from gateway.config import load_config
from gateway.errors import ConfigError


def test_layering_file_environment_flags(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text('[bus]\ninterface = "virtual"\nchannel = "from-file"\nbitrate = 500000\n'
                 '[gateway]\ncorners = ["FL", "RL"]\n')
    c = load_config(f, environ={})
    assert c.bus.channel == "from-file" and c.corners == ("FL", "RL")
    c = load_config(f, environ={"CAN_CHANNEL": "from-env", "CAN_BITRATE": "250000"})
    assert c.bus.channel == "from-env" and c.bus.bitrate == 250000
    c = load_config(f, environ={"CAN_CHANNEL": "from-env"}, overrides={"bus.channel": "flag"})
    assert c.bus.channel == "flag"


@pytest.mark.parametrize("text,fragment", [
    ("[bus]\nspeed = 1\n", "unknown key bus.speed"),
    ("[bus]\nbitrate = \"fast\"\n", "bus.bitrate = 'fast': expected an integer"),
    ("[bus]\ninterface = \"nope\"\n", "bus.interface = 'nope': expected one of"),
    ("[gateway]\ncorners = [\"XX\"]\n", "gateway.corners = \\['XX'\\]"),
    ("[gateway]\nstale_after_s = -1\n", "gateway.stale_after_s = -1: expected a number > 0"),
    ("[messages]\naccel = \"ACCEL\"\n", "messages.accel = 'ACCEL': expected a name with \\{corner\\}"),
    ("[wheels]\n", "unknown table \\[wheels\\]"),
    ("[bus\n", "not valid TOML"),
])
def test_bad_configuration_names_key_value_and_expectation(tmp_path, text, fragment):
    f = tmp_path / "g.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=fragment):
        load_config(f, environ={})


def test_bad_environment_value():
    with pytest.raises(ConfigError, match="CAN_BITRATE='x'"):
        load_config(environ={"CAN_BITRATE": "x"})


def test_wrong_config_exits_2_with_one_line(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text("[gateway]\ncorners = [\"ZZ\"]\n")
    assert main(["run", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "gateway.corners" in err and "Traceback" not in err
    assert main(["run", "--observer", str(tmp_path / "missing.json"), "-i", "virtual"]) == 2
    assert "missing.json" in capsys.readouterr().err
