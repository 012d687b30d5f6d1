"""The edge cases of ``simulate``: scenario TOML, the scenario file, the options."""

from __future__ import annotations

from bench.robustness.edges.common import (
    Case,
    _dir,
    _fifo,
    _scen,
    _sim,
    _symlink,
)


def scenario_top_level() -> list[Case]:
    """simulate: the scenario's top-level numbers (duration, rates, noise, seed, name)."""
    return [
        _sim("duration_s a string", _scen(duration_s='"10"'), "duration_s"),
        _sim("duration_s a list", _scen(duration_s="[1]"), "duration_s"),
        _sim("duration_s true", _scen(duration_s="true"), "duration_s"),
        _sim("duration_s 0", _scen(duration_s="0"), "duration_s"),
        _sim("duration_s -1", _scen(duration_s="-1.0"), "duration_s"),
        _sim("duration_s nan", _scen(duration_s="nan"), "duration_s"),
        _sim("duration_s inf", _scen(duration_s="inf"), "duration_s"),
        _sim("duration_s 1e400", _scen(duration_s="1e400"), "duration_s"),
        _sim("duration_s 1e12", _scen(duration_s="1e12"), "duration_s"),
        _sim("duration_s a date", _scen(duration_s="1979-05-27"), "duration_s"),
        _sim("duration_s 1e-9", _scen(duration_s="1e-9"), expect="either"),
        _sim("sample_rate_hz 0", _scen(sample_rate_hz="0"), "sample_rate_hz"),
        _sim("sample_rate_hz -1000", _scen(sample_rate_hz="-1000.0"), "sample_rate_hz"),
        _sim("sample_rate_hz 1e9", _scen(sample_rate_hz="1e9"), "sample_rate_hz"),
        _sim("sample_rate_hz 7", _scen(sample_rate_hz="7.0"), expect="either"),
        _sim(
            "sample_rate_hz 3000 (not a divisor of the plant rate)",
            _scen(sample_rate_hz="3000.0"),
            expect="either",
        ),
        _sim("sample_rate_hz 1.5", _scen(sample_rate_hz="1.5", duration_s="3.0"), expect="either"),
        _sim("plant_rate_hz 1e6", _scen(plant_rate_hz="1e6"), expect="either"),
        _sim("noise negative", _scen(noise_rms_mps2="-0.1"), "noise_rms_mps2"),
        _sim("noise huge", _scen(noise_rms_mps2="1e300"), expect="either"),
        _sim("seed negative", _scen(seed="-1"), "seed"),
        _sim("seed 2**70", _scen(seed=str(2**70)), expect="either"),
        _sim("seed 1.5", _scen(seed="1.5"), "seed", expect="either"),
        _sim("seed a string", _scen(seed='"x"'), "seed"),
        _sim("seed 1e300", _scen(seed="1e300"), "seed", expect="either"),
        _sim("name a number", _scen(name="5"), "name"),
        _sim("name with a slash", _scen(name='"../x"'), "name"),
        _sim("name an absolute path", _scen(name='"/tmp"'), "name"),
        _sim("name with a newline", _scen(name='"a\\nb"'), "name"),
        _sim("name with spaces and unicode", _scen(name='"é 1"'), expect="ok"),
    ]


def scenario_road() -> list[Case]:
    """simulate: the [road] table."""
    return [
        _sim(
            "road a string", _scen().replace('[road]\nkind = "sine"\n', 'road = "sine"\n'), "road"
        ),
        _sim("road kind unknown", _scen().replace('kind = "sine"', 'kind = "gravel"'), "road.kind"),
        _sim(
            "road class Z",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nclass = "Z"'),
            "road.class",
        ),
        _sim(
            "road class lower case",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nclass = "c"'),
            "road.class",
        ),
        _sim(
            "road speed negative",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nspeed_mps = -20.0'),
            "road.speed_mps",
        ),
        _sim(
            "road speed huge",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nspeed_mps = 1e12'),
            expect="either",
        ),
        _sim(
            "road scale huge",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nscale = 1e30'),
            expect="either",
        ),
        _sim(
            "road seed negative",
            _scen().replace('kind = "sine"', 'kind = "iso8608"\nseed = -5'),
            "seed",
        ),
        _sim(
            "sine frequency huge",
            _scen().replace('kind = "sine"', 'kind = "sine"\nfrequency_hz = 1e9'),
            expect="either",
        ),
        _sim(
            "sine amplitude huge",
            _scen().replace('kind = "sine"', 'kind = "sine"\namplitude_m = 1e9'),
            expect="either",
        ),
    ]


def scenario_duty() -> list[Case]:
    """simulate: the [duty] table."""
    return [
        _sim(
            "duty kind unknown",
            _scen().replace('kind = "constant"', 'kind = "random"'),
            "duty.kind",
        ),
        _sim("duty value 2", _scen().replace("value = 0.1", "value = 2.0"), "duty.value"),
        _sim("duty value a string", _scen().replace("value = 0.1", 'value = "0.1"'), "duty.value"),
        _sim(
            "duty low above high",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1', 'kind = "switching"\nlow = 0.9\nhigh = 0.1'
            ),
            "duty.low",
        ),
        _sim(
            "duty dwell 0",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1', 'kind = "switching"\nmean_dwell_s = 0.0'
            ),
            "mean_dwell_s",
        ),
        _sim(
            "duty dwell tiny",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1', 'kind = "switching"\nmean_dwell_s = 1e-300'
            ),
            expect="either",
            timeout=60,
        ),
        _sim(
            "duty seed negative",
            _scen().replace('kind = "constant"\nvalue = 0.1', 'kind = "switching"\nseed = -3'),
            "seed",
        ),
        _sim(
            "duty steps empty",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1', 'kind = "steps"\ntimes_s = []\nvalues = []'
            ),
            "duty",
        ),
        _sim(
            "duty steps a table",
            _scen().replace(
                'kind = "constant"\nvalue = 0.1',
                'kind = "steps"\ntimes_s = {a = 1}\nvalues = [0.1]',
            ),
            "duty",
        ),
        _sim(
            "duty sweep period tiny",
            _scen().replace('kind = "constant"\nvalue = 0.1', 'kind = "sweep"\nperiod_s = 1e-300'),
            expect="either",
        ),
    ]


def scenario_sensors_actuator_damper() -> list[Case]:
    """simulate: the [sensors], [actuator] and [damper] tables."""
    return [
        _sim("sensors cutoff 0", _scen("[sensors]\ncutoff_hz = 0.0\n"), "cutoff_hz"),
        _sim("sensors cutoff -1", _scen("[sensors]\ncutoff_hz = -1.0\n"), "cutoff_hz"),
        _sim("sensors cutoff 1e9", _scen("[sensors]\ncutoff_hz = 1e9\n"), "cutoff_hz"),
        _sim("sensors cutoff tiny", _scen("[sensors]\ncutoff_hz = 1e-300\n"), expect="either"),
        _sim("sensors order 0", _scen("[sensors]\ncutoff_hz = 100.0\norder = 0\n"), "order"),
        _sim("sensors order 9", _scen("[sensors]\ncutoff_hz = 100.0\norder = 9\n"), "order"),
        _sim("sensors order 1.5", _scen("[sensors]\ncutoff_hz = 100.0\norder = 1.5\n"), "order"),
        _sim(
            "sensors order a list of 3",
            _scen("[sensors]\ncutoff_hz = 100.0\norder = [1, 2, 3]\n"),
            "order",
        ),
        _sim(
            "sensors order a list of strings",
            _scen('[sensors]\ncutoff_hz = 100.0\norder = ["1", "2"]\n'),
            "order",
        ),
        _sim("sensors delay negative", _scen("[sensors]\ndelay_ms = -1.0\n"), "delay_ms"),
        _sim("sensors delay huge", _scen("[sensors]\ndelay_ms = 1e9\n"), "delay_ms"),
        _sim("sensors offset huge", _scen("[sensors]\noffset_mps2 = 1e300\n"), expect="either"),
        _sim(
            "sensors drift huge",
            _scen("[sensors]\ndrift_mps2_per_sqrt_s = 1e300\n"),
            expect="either",
        ),
        _sim(
            "sensors a list", _scen("sensors = [1]\n").replace("[road]", "[road]"), expect="error"
        ),
        _sim("actuator delay negative", _scen("[actuator]\ndelay_ms = -2.0\n"), "delay_ms"),
        _sim("actuator a number", "actuator = 2\n" + _scen(), "actuator"),
        _sim("actuator unknown key", _scen("[actuator]\nlag_ms = 2.0\n"), "actuator.lag_ms"),
        _sim(
            "damper hysteresis unknown", _scen('[damper]\nhysteresis = "coulomb"\n'), "hysteresis"
        ),
        _sim("damper rebound negative", _scen("[damper]\nrebound = -1.0\n"), "rebound"),
        _sim("damper rebound 0", _scen("[damper]\nrebound = 0.0\n"), expect="either"),
        _sim("damper rebound huge", _scen("[damper]\nrebound = 1e300\n"), expect="either"),
        _sim(
            "damper bouc-wen exponent 100",
            _scen(
                '[damper]\nhysteresis = "bouc-wen"\nhysteresis_force_n = 1.0\n'
                "hysteresis_exponent = 100.0\n"
            ),
            "exponent",
        ),
        _sim(
            "damper deflection tiny",
            _scen(
                '[damper]\nhysteresis = "dahl"\nhysteresis_force_n = 1.0\n'
                "hysteresis_deflection_m = 1e-300\n"
            ),
            expect="either",
        ),
    ]


def scenario_plant_and_keys() -> list[Case]:
    """simulate: [plant], [parameters], unknown keys and tables, [faults]."""
    return [
        _sim("plant draw -1", _scen("[plant]\ndraw = -1\n"), "plant.draw"),
        _sim("plant draw a string", _scen('[plant]\ndraw = "1"\n'), "plant.draw"),
        _sim("plant draw huge", _scen("[plant]\ndraw = 9223372036854775807\n"), expect="either"),
        _sim("plant vertex 1024", _scen("[plant]\nvertex = 1024\n"), "vertex"),
        _sim("plant vertex bad signs", _scen('[plant]\nvertex = "+++"\n'), "vertex"),
        _sim("plant vertex a float", _scen("[plant]\nvertex = 1.0\n"), "vertex"),
        _sim("plant relative -1", _scen("[plant]\nrelative = {ms = -1.0}\n"), "relative.ms"),
        _sim("plant relative unknown", _scen("[plant]\nrelative = {zz = 0.1}\n"), "relative.zz"),
        _sim("plant relative huge", _scen("[plant]\nrelative = {ms = 1e300}\n"), expect="either"),
        _sim("plant a string", 'plant = "x"\n' + _scen(), "plant"),
        _sim("plant two keys", _scen("[plant]\ndraw = 1\nvertex = 1\n"), "plant"),
        _sim("parameters ms negative", _scen("[parameters]\nms = -1.0\n"), "ms"),
        _sim("parameters ms 0", _scen("[parameters]\nms = 0.0\n"), "ms"),
        _sim("parameters ms a string", _scen('[parameters]\nms = "2"\n'), "ms"),
        _sim(
            "parameters ms huge (outside Table 2)",
            _scen("[parameters]\nms = 1e9\n"),
            expect="either",
        ),
        _sim("parameters tau 0", _scen("[parameters]\ntau = 0.0\n"), "tau"),
        _sim("parameters unknown", _scen("[parameters]\nmass = 2.0\n"), "mass"),
        _sim("parameters a list", "parameters = [1]\n" + _scen(), "parameters"),
        _sim("unknown top-level key", _scen(colour='"red"'), "colour"),
        _sim("unknown table", _scen("[effects]\nx = 1\n"), "effects"),
        _sim("faults a number", "faults = 1\n" + _scen(), "faults"),
        _sim("faults unknown kind", _scen("[faults]\nnope = 1\n"), "faults"),
    ]


def scenario_vehicle() -> list[Case]:
    """simulate: the [vehicle] table."""
    return [
        _sim("vehicle with sine road", _scen("[vehicle]\n"), "vehicle"),
        _sim(
            "vehicle corners unknown",
            _scen('[vehicle]\ncorners = ["XX"]\n').replace('kind = "sine"', 'kind = "iso8608"'),
            "corners",
        ),
        _sim(
            "vehicle no --corner",
            _scen("[vehicle]\n").replace('kind = "sine"', 'kind = "iso8608"'),
            "--corner",
        ),
        _sim(
            "vehicle speed profile bad",
            _scen(
                "[vehicle]\nspeed_profile = {times_s = [0.0, 0.0], speeds_mps = [1.0, 2.0]}\n"
            ).replace('kind = "sine"', 'kind = "iso8608"'),
            "speed_profile",
        ),
        _sim(
            "vehicle wheelbase huge",
            _scen("[vehicle]\nwheelbase_m = 1e12\n").replace('kind = "sine"', 'kind = "iso8608"'),
            expect="either",
            timeout=60,
        ),
    ]


def scenario_files() -> list[Case]:
    """simulate: the scenario file's bytes and kind, an unknown shipped name."""
    return [
        _sim("empty file", "", expect="either"),
        _sim("random bytes", bytes(range(256)).decode("latin-1"), "s.toml"),
        _sim(
            "non-UTF-8",
            b'name = "\xe9"\n'.decode("latin-1").encode("latin-1").decode("latin-1"),
            "s.toml",
            expect="either",
        ),
        Case(
            "simulate: non-UTF-8 bytes",
            ["simulate", "s.toml", "-o", "out.csv"],
            files={"s.toml": b'name = "\xe9"\n'},
            outputs=("out.csv",),
            fragment="s.toml",
        ),
        Case(
            "simulate: a directory",
            ["simulate", "d", "-o", "out.csv"],
            setup=_dir("d"),
            outputs=("out.csv",),
            fragment="d",
        ),
        Case(
            "simulate: a directory named .toml",
            ["simulate", "d.toml", "-o", "out.csv"],
            setup=_dir("d.toml"),
            outputs=("out.csv",),
            fragment="d.toml",
        ),
        Case(
            "simulate: a FIFO",
            ["simulate", "f.toml", "-o", "out.csv"],
            setup=_fifo("f.toml"),
            outputs=("out.csv",),
            fragment="f.toml",
            timeout=30,
        ),
        Case(
            "simulate: /dev/zero",
            ["simulate", "/dev/zero", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="/dev/zero",
            timeout=30,
        ),
        Case(
            "simulate: unknown shipped name",
            ["simulate", "nope", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="nope",
        ),
    ]


def duration_and_seed() -> list[Case]:
    """simulate: --duration and --seed."""
    return [
        Case(
            "simulate: --duration nan",
            ["simulate", "sine", "--duration", "nan", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --duration inf",
            ["simulate", "sine", "--duration", "inf", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --duration 1e400",
            ["simulate", "sine", "--duration", "1e400", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --duration -0",
            ["simulate", "sine", "--duration", "-0", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="duration",
        ),
        Case(
            "simulate: --duration -1",
            ["simulate", "sine", "--duration", "-1", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="duration",
        ),
        Case(
            "simulate: --duration 1e-12",
            ["simulate", "sine", "--duration", "1e-12", "-o", "out.csv"],
            "either",
        ),
        Case(
            "simulate: --duration 1e12",
            ["simulate", "sine", "--duration", "1e12", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="duration",
        ),
        Case(
            "simulate: --seed -1",
            ["simulate", "sine", "--seed", "-1", "-o", "out.csv", "--duration", "0.1"],
            outputs=("out.csv",),
            fragment="seed",
        ),
        Case(
            "simulate: --seed 2**80",
            ["simulate", "sine", "--seed", str(2**80), "-o", "out.csv", "--duration", "0.1"],
            "either",
        ),
        Case(
            "simulate: --seed x",
            ["simulate", "sine", "--seed", "x", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
    ]


def noise_corner_and_output() -> list[Case]:
    """simulate: --noise, --corner and -o."""
    return [
        Case(
            "simulate: --noise -1",
            ["simulate", "sine", "--noise", "-1", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="noise",
        ),
        Case(
            "simulate: --noise nan",
            ["simulate", "sine", "--noise", "nan", "-o", "out.csv"],
            outputs=("out.csv",),
        ),
        Case(
            "simulate: --corner on one corner",
            ["simulate", "sine", "--corner", "FL", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="corner",
        ),
        Case(
            "simulate: vehicle without --corner",
            ["simulate", "vehicle-iso-c", "-o", "out.csv"],
            outputs=("out.csv",),
            fragment="--corner",
        ),
        Case(
            "simulate: -o /dev/full",
            ["simulate", "sine", "--duration", "0.1", "-o", "/dev/full"],
            fragment="/dev/full",
        ),
        Case(
            "simulate: -o a directory",
            ["simulate", "sine", "--duration", "0.1", "-o", "d"],
            setup=_dir("d"),
            fragment="d",
        ),
        Case(
            "simulate: -o the scenario",
            ["simulate", "s.toml", "-o", "s.toml"],
            files={"s.toml": _scen()},
            protect=("s.toml",),
            fragment="same file",
        ),
        Case(
            "simulate: -o a symlink to the scenario",
            ["simulate", "s.toml", "-o", "l"],
            files={"s.toml": _scen()},
            setup=_symlink("l", "s.toml"),
            protect=("s.toml",),
            fragment="same file",
        ),
        Case("simulate: -o -", ["simulate", "sine", "--duration", "0.1", "-o", "-"], "ok"),
        Case("simulate: --json with -o -", ["simulate", "sine", "--json", "-o", "-"]),
        Case("simulate: no -o", ["simulate", "sine"]),
        Case("simulate: --list --json", ["simulate", "--list", "--json"], "ok"),
    ]
