"""The edge cases of ``design`` (spec, parameters, flags, outputs) and ``analyze``."""

from __future__ import annotations

from bench.robustness.edges.common import (
    Case,
    _design,
    _dir,
    _fifo,
    _spec,
)


def spec_keys() -> list[Case]:
    """design --spec: the spec file's keys and values."""
    return [
        _spec("rate_hz a string", 'rate_hz = "1000"\n', "rate_hz"),
        _spec("rate_hz 0", "rate_hz = 0\n", "rate"),
        _spec("rate_hz nan", "rate_hz = nan\n", "rate"),
        _spec("rate_hz 1e9", "rate_hz = 1e9\n", "rate"),
        _spec("rate_hz true", "rate_hz = true\n", "rate_hz"),
        _spec("method unknown", 'method = "magic"\n', "method"),
        _spec("method a number", "method = 1\n", "method"),
        _spec("u_max 2", "u_max = 2.0\n", "u_max"),
        _spec("u_max -1", "u_max = -1.0\n", "u_max"),
        _spec("decay_rate negative", "decay_rate = -1.0\n", "decay_rate"),
        _spec("decay_rate huge", "decay_rate = 1e300\n", None),
        _spec("noise a string", 'noise_rms_mps2 = "x"\n', "noise"),
        _spec("noise three values", "noise_rms_mps2 = [0.1, 0.1, 0.1]\n", "noise"),
        _spec("noise zero", "noise_rms_mps2 = 0.0\n", "noise"),
        _spec("noise negative", "noise_rms_mps2 = [-0.1, 0.1]\n", "noise"),
        _spec("road_class Z", 'road_class = "Z"\n', "road class"),
        _spec("speed negative", "speed_mps = -1.0\n", "speed"),
        _spec("sensor a number", "sensor = 1\n", "sensor"),
        _spec("sensor order 0", "[sensor]\ncutoff_hz = 100.0\norder = 0\n", "order"),
        _spec("sensor order 1.5", "[sensor]\ncutoff_hz = 100.0\norder = 1.5\n", "order"),
        _spec(
            "sensor cutoff above Nyquist", "[sensor]\ncutoff_hz = 600.0\n", None, expect="either"
        ),
        _spec("sensor cutoff negative", "[sensor]\ncutoff_hz = -1.0\n", "cutoff"),
        _spec("sensor delay negative", "[sensor]\ndelay_s = -0.001\n", "delay"),
        _spec("sensor delay huge", "[sensor]\ndelay_s = 1e9\n", "delay"),
        _spec("sensor unknown key", "[sensor]\nlag = 1\n", "lag"),
        _spec("adaptation a list", "adaptation = [1]\n", "adaptation"),
        _spec("adaptation ms empty (no ms grid)", "[adaptation]\nms = []\n", None, expect="either"),
        _spec("adaptation ms negative", "[adaptation]\nms = [-1.0, 1.0]\n", "ms"),
        _spec("adaptation ms strings", '[adaptation]\nms = ["a"]\n', "ms"),
        _spec("adaptation switch_ratio 2", "[adaptation]\nswitch_ratio = 2.0\n", "switch_ratio"),
        _spec("adaptation decide_every 0", "[adaptation]\ndecide_every = 0\n", "decide_every"),
        _spec("adaptation unknown key", "[adaptation]\nzz = 0\n", "zz"),
        _spec("parameters ms negative", "[parameters]\nms = -1.0\n", "ms"),
        _spec("parameters ms a string", '[parameters]\nms = "x"\n', "ms"),
        _spec("parameters unknown", "[parameters]\nmass = 1.0\n", "mass"),
        _spec("parameters a string", 'parameters = "x"\n', "parameters"),
        _spec("unknown key", "colour = 1\n", "colour"),
        _spec("empty file", "", None, expect="either", timeout=10),
        _spec("not TOML", "rate_hz = = 1\n"),
    ]


def spec_files() -> list[Case]:
    """design --spec and --parameters: the files' kinds and contents."""
    return [
        Case(
            "design --spec: a directory",
            ["design", "--spec", "d", "--out", "o.json"],
            setup=_dir("d"),
            outputs=("o.json",),
            fragment="d",
        ),
        Case(
            "design --spec: a FIFO",
            ["design", "--spec", "f", "--out", "o.json"],
            setup=_fifo("f"),
            outputs=("o.json",),
            fragment="f",
            timeout=30,
        ),
        Case(
            "design --spec: missing",
            ["design", "--spec", "nope.toml", "--out", "o.json"],
            outputs=("o.json",),
            fragment="nope.toml",
        ),
        Case(
            "design --parameters: a FIFO",
            ["design", "--parameters", "f", "--out", "o.json"],
            setup=_fifo("f"),
            outputs=("o.json",),
            fragment="f",
            timeout=30,
        ),
        Case(
            "design --parameters: ms negative",
            ["design", "--parameters", "p.toml", "--out", "o.json"],
            files={"p.toml": "ms = -1.0\n"},
            outputs=("o.json",),
            fragment="ms",
        ),
        Case(
            "design --parameters: wrapped in [parameters]",
            ["design", "--parameters", "p.toml", "--out", "o.json"],
            "either",
            files={"p.toml": "[parameters]\nms = 2.0\n"},
            timeout=180,
        ),
        Case(
            "design --parameters: ms a list",
            ["design", "--parameters", "p.toml", "--out", "o.json"],
            files={"p.toml": "ms = [1.0]\n"},
            outputs=("o.json",),
            fragment="ms",
        ),
        Case(
            "design --parameters: non-UTF-8",
            ["design", "--parameters", "p.toml", "--out", "o.json"],
            files={"p.toml": b"ms = \xff\n"},
            outputs=("o.json",),
            fragment="p.toml",
        ),
    ]


def flags() -> list[Case]:
    """design: the command line's numbers and choices."""
    return [
        _design("rate nan", ["--rate", "nan"]),
        _design("rate inf", ["--rate", "inf"]),
        _design("rate -0", ["--rate", "-0"], "rate"),
        _design("rate 1e400", ["--rate", "1e400"]),
        _design("rate 100", ["--rate", "100"], "rate"),
        _design("u-max 2", ["--u-max", "2"], "u"),
        _design("u-max nan", ["--u-max", "nan"]),
        _design("sensor-order 0", ["--sensor-cutoff-hz", "100", "--sensor-order", "0"], "order"),
        _design("sensor-order -1", ["--sensor-cutoff-hz", "100", "--sensor-order", "-1"], "order"),
        _design("sensor-order x", ["--sensor-order", "x"]),
        _design("sensor-cutoff-hz 0", ["--sensor-cutoff-hz", "0"], "cutoff"),
        _design("sensor-cutoff-hz -5", ["--sensor-cutoff-hz", "-5"], "cutoff"),
        _design("sensor-cutoff-hz above Nyquist", ["--sensor-cutoff-hz", "5000"], expect="either"),
        _design("sensor-delay-ms -1", ["--sensor-delay-ms", "-1"], "delay"),
        _design("noise -1", ["--noise", "-1"], "noise"),
        _design("noise 3 values", ["--noise", "0.1", "0.1", "0.1"], "noise"),
        _design("decay-rate -1", ["--decay-rate", "-1"], "decay"),
        _design("road-class Z", ["--road-class", "Z"], "road"),
        _design("speed 0", ["--speed", "0"], "speed"),
        _design("switch-ratio 0", ["--adapt", "--switch-ratio", "0"], "switch"),
        _design("epsilon -1", ["--epsilon", "-1"], "epsilon"),
        _design("body-force-rms -1", ["--body-force-rms", "-1"], "body"),
        _design("offset-drift -1", ["--offset-drift", "-1"], "offset"),
        _design("er-psd 0", ["--er-psd", "0"], "er_force_psd"),
        _design(
            "er-psd 0 --method kalman", ["--er-psd", "0", "--method", "kalman"], "er_force_psd"
        ),
        _design("er-psd -1", ["--er-psd", "-1"], "psd"),
        _design("road-scale -1", ["--road-scale", "-1"], "scale"),
    ]


def outputs() -> list[Case]:
    """design --out: where nothing can be written, the inputs, standard output."""
    return [
        Case(
            "design --out a directory",
            ["design", "--method", "published", "--out", "d"],
            setup=_dir("d"),
            fragment="d",
        ),
        Case(
            "design --out /dev/full",
            ["design", "--method", "published", "--out", "/dev/full"],
            fragment="/dev/full",
            timeout=180,
        ),
        Case(
            "design --out into a missing directory",
            ["design", "--method", "published", "--out", "no/o.json"],
            fragment="no",
        ),
        Case(
            "design --out the spec",
            ["design", "--spec", "s.toml", "--out", "s.toml"],
            files={"s.toml": 'method = "published"\n'},
            protect=("s.toml",),
            fragment="same file",
        ),
        Case(
            "design --out the parameters",
            ["design", "--parameters", "p.toml", "--method", "published", "--out", "p.toml"],
            files={"p.toml": "ms = 2.27\n"},
            protect=("p.toml",),
            fragment="same file",
        ),
        Case(
            "design --json --out -",
            ["design", "--method", "published", "--json", "--out", "-"],
            "either",
            timeout=180,
        ),
    ]


def analyze_numbers() -> list[Case]:
    """analyze: draws, points, durations, workers, the timeout."""
    return [
        Case(
            "analyze --draws -1",
            ["analyze", "--draws", "-1", "--out", "a"],
            outputs=("a",),
            fragment="draws",
        ),
        Case("analyze --draws x", ["analyze", "--draws", "x", "--out", "a"], outputs=("a",)),
        Case(
            "analyze --points 0",
            ["analyze", "--sensitivity", "--points", "0", "--out", "a"],
            outputs=("a",),
            fragment="points",
        ),
        Case(
            "analyze --points 1",
            ["analyze", "--sensitivity", "--points", "1", "--out", "a"],
            outputs=("a",),
            fragment="points",
            expect="either",
            timeout=120,
        ),
        Case(
            "analyze --duration -1",
            ["analyze", "--sensitivity", "--duration", "-1", "--out", "a"],
            outputs=("a",),
            fragment="duration",
        ),
        Case(
            "analyze --duration nan",
            ["analyze", "--sensitivity", "--duration", "nan", "--out", "a"],
            outputs=("a",),
        ),
        Case(
            "analyze --draw-duration 0",
            ["analyze", "--draw-duration", "0", "--out", "a"],
            outputs=("a",),
            fragment="duration",
        ),
        Case(
            "analyze --workers -1",
            ["analyze", "--workers", "-1", "--out", "a"],
            outputs=("a",),
            fragment="workers",
        ),
        Case(
            "analyze --connect-timeout -1",
            [
                "analyze",
                "--scheduler",
                "tcp://127.0.0.1:1",
                "--connect-timeout",
                "-1",
                "--out",
                "a",
            ],
            outputs=("a",),
            fragment="timeout",
        ),
    ]


def analyze_choices_and_paths() -> list[Case]:
    """analyze: the scheduler, effects, scenario, the files and directories."""
    return [
        Case(
            "analyze --scheduler garbage",
            ["analyze", "--scheduler", "garbage", "--connect-timeout", "1", "--out", "a"],
            outputs=("a",),
            timeout=60,
        ),
        Case(
            "analyze --effects unknown",
            ["analyze", "--sensitivity", "--effects", "nope", "--out", "a"],
            outputs=("a",),
            fragment="nope",
        ),
        Case(
            "analyze --effects empty",
            ["analyze", "--sensitivity", "--effects", ",", "--out", "a"],
            outputs=("a",),
            fragment="effects",
        ),
        Case(
            "analyze --scenario unknown",
            ["analyze", "--scenario", "nope", "--out", "a"],
            outputs=("a",),
            fragment="nope",
        ),
        Case(
            "analyze --scenario a vehicle",
            ["analyze", "--scenario", "vehicle-iso-c", "--out", "a"],
            outputs=("a",),
            fragment="vehicle",
        ),
        Case(
            "analyze --scenario a FIFO",
            ["analyze", "--scenario", "f.toml", "--out", "a"],
            setup=_fifo("f.toml"),
            outputs=("a",),
            fragment="f.toml",
            timeout=30,
        ),
        Case(
            "analyze --out a file",
            ["analyze", "--out", "x"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "analyze --out under a file",
            ["analyze", "--out", "x/y"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "analyze --observer bad",
            ["analyze", "--observer", "o.json", "--out", "a"],
            files={"o.json": "[]"},
            outputs=("a",),
            fragment="o.json",
        ),
        Case(
            "analyze --reference a FIFO",
            ["analyze", "--reference", "f", "--out", "a"],
            setup=_fifo("f"),
            outputs=("a",),
            fragment="f",
            timeout=30,
        ),
    ]
