"""The edge cases of --help/--version, ``busload``, ``compile`` and ``demo``."""

from __future__ import annotations

from bench.robustness.edges.common import (
    Case,
    _dir,
    _fifo,
    _observer,
    _scen,
    _set,
)


def help_and_version() -> list[Case]:
    """--help of every subcommand, --version, no or an unknown subcommand."""
    c: list[Case] = []
    for sub in (
        "estimate",
        "simulate",
        "design",
        "analyze",
        "busload",
        "compile",
        "demo",
        "run",
        "emulate",
        "review",
        "replay",
        "export",
        "recover",
        "fleet",
        "identify",
        "predict",
    ):
        c.append(Case(f"{sub} --help", [sub, "--help"], "ok"))
    c.append(Case("--version", ["--version"], "ok"))
    c.append(Case("no subcommand", [], "error"))
    c.append(Case("unknown subcommand", ["nope"], "error"))
    c.append(Case("estimate --version (a subcommand's)", ["estimate", "--version"], "error"))
    return c


def busload_flags() -> list[Case]:
    """busload: the budget, the bit rates, --timing, --bus-kwargs, a missing --config."""
    return [
        Case("busload --budget nan", ["busload", "--budget", "nan"]),
        Case("busload --budget -1", ["busload", "--budget", "-1"]),
        Case("busload --budget 1e400", ["busload", "--budget", "1e400"]),
        Case("busload --budget 60%%", ["busload", "--budget", "60%%"]),
        Case("busload --budget abc", ["busload", "--budget", "abc"]),
        Case("busload --budget 0", ["busload", "--budget", "0"], fragment="budget"),
        Case("busload --budget 1e-9 (over it)", ["busload", "--budget", "1e-9"], expect_status=3),
        Case("busload -b 0", ["busload", "-b", "0"], fragment="bitrate"),
        Case("busload -b -500000", ["busload", "-b", "-500000"], fragment="bitrate"),
        Case("busload -b x", ["busload", "-b", "x"]),
        Case("busload -b 1e400", ["busload", "-b", "1e400"]),
        Case(
            "busload --fd --data-bitrate 0",
            ["busload", "--fd", "--data-bitrate", "0"],
            fragment="bitrate",
        ),
        Case("busload --timing garbage", ["busload", "--timing", "garbage"]),
        Case("busload --timing f_clock=x", ["busload", "--timing", "f_clock=x"]),
        Case("busload --bus-kwargs garbage", ["busload", "--bus-kwargs", "garbage"]),
        Case(
            "busload --config missing", ["busload", "--config", "nope.toml"], fragment="nope.toml"
        ),
    ]


def busload_config() -> list[Case]:
    """busload --config: the file's kind and its keys."""
    return [
        Case(
            "busload --config a FIFO",
            ["busload", "--config", "f"],
            setup=_fifo("f"),
            fragment="f",
            timeout=30,
        ),
        Case(
            "busload --config a directory",
            ["busload", "--config", "d"],
            setup=_dir("d"),
            fragment="d",
        ),
        Case(
            "busload --config empty", ["busload", "--config", "c.toml"], "ok", files={"c.toml": ""}
        ),
        Case(
            "busload --config bitrate a string",
            ["busload", "--config", "c.toml"],
            files={"c.toml": '[bus]\nbitrate = "fast"\n'},
            fragment="bitrate",
        ),
        Case(
            "busload --config corners empty",
            ["busload", "--config", "c.toml"],
            files={"c.toml": "[gateway]\ncorners = []\n"},
            fragment="corners",
        ),
        Case(
            "busload --config dbc a FIFO",
            ["busload", "--config", "c.toml"],
            files={"c.toml": '[gateway]\ndbc = "f"\n'},
            setup=_fifo("f"),
            fragment="f",
            timeout=30,
        ),
        Case(
            "busload --config dbc garbage",
            ["busload", "--config", "c.toml"],
            files={"c.toml": '[gateway]\ndbc = "x.dbc"\n', "x.dbc": "garbage garbage\n"},
            fragment="x.dbc",
        ),
        Case(
            "busload --config dbc empty",
            ["busload", "--config", "c.toml"],
            files={"c.toml": '[gateway]\ndbc = "x.dbc"\n', "x.dbc": ""},
            fragment="x.dbc",
        ),
    ]


def busload_env() -> list[Case]:
    """busload: the environment's CAN settings, --json."""
    return [
        Case(
            "busload env CAN_BITRATE=x",
            ["busload"],
            env={"CAN_BITRATE": "x"},
            fragment="CAN_BITRATE",
        ),
        Case(
            "busload env CAN_INTERFACE=nope",
            ["busload"],
            env={"CAN_INTERFACE": "nope"},
            fragment="CAN_INTERFACE",
            expect="either",
        ),
        Case(
            "busload env CAN_CONFIG garbage",
            ["busload"],
            env={"CAN_CONFIG": "{garbage"},
            fragment="CAN_CONFIG",
        ),
        Case(
            "busload env CAN_CONFIG a list",
            ["busload"],
            env={"CAN_CONFIG": "[1, 2]"},
            fragment="CAN_CONFIG",
        ),
        Case(
            "busload env JOURNAL_STREAM garbage", ["busload"], "ok", env={"JOURNAL_STREAM": "x:y:z"}
        ),
        Case(
            "busload env HOME/.canrc garbage",
            ["busload"],
            "either",
            env={"HOME": "."},
            files={".canrc": "\x00\x01garbage"},
        ),
        Case("busload --json", ["busload", "--json"], "ok"),
    ]


def compile_paths() -> list[Case]:
    """compile: the cache and output directories."""
    return [
        Case(
            "compile --cache-dir a file",
            ["compile", "--cache-dir", "x"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "compile --cache-dir under a file",
            ["compile", "--cache-dir", "x/y"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "compile --aot --out a file",
            ["compile", "--aot", "--out", "x"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case("compile --out without --aot", ["compile", "--out", "d"], "either", timeout=300),
        Case(
            "compile env NUMBA_CACHE_DIR a file",
            ["compile"],
            files={"x": "keep"},
            env={"NUMBA_CACHE_DIR": "x"},
            protect=("x",),
            fragment="x",
            timeout=300,
        ),
        Case(
            "compile --aot env DAMPER_GATEWAY_AOT_DIR a file",
            ["compile", "--aot"],
            files={"x": "keep"},
            env={"DAMPER_GATEWAY_AOT_DIR": "x"},
            protect=("x",),
            fragment="x",
            timeout=300,
        ),
        Case(
            "compile --aot env CACHE_DIRECTORY /proc",
            ["compile", "--aot"],
            env={"CACHE_DIRECTORY": "/proc/nope"},
            fragment="/proc",
            timeout=300,
        ),
    ]


def demo_scenarios_and_paths() -> list[Case]:
    """demo: the scenarios, --out, --observer."""
    return [
        Case(
            "demo unknown scenario", ["demo", "nope", "--out", "o"], outputs=("o",), fragment="nope"
        ),
        Case(
            "demo scenario a FIFO",
            ["demo", "f.toml", "--out", "o"],
            setup=_fifo("f.toml"),
            outputs=("o",),
            fragment="f.toml",
            timeout=30,
        ),
        Case(
            "demo scenario bad",
            ["demo", "s.toml", "--out", "o"],
            files={"s.toml": _scen(duration_s='"x"')},
            outputs=("o",),
            fragment="duration_s",
        ),
        Case(
            "demo second scenario bad",
            ["demo", "sine", "s.toml", "--out", "o"],
            files={"s.toml": _scen(duration_s="-1.0")},
            outputs=("o",),
            fragment="duration_s",
        ),
        Case(
            "demo --out a file",
            ["demo", "sine", "--out", "x"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "demo --out under a file",
            ["demo", "sine", "--out", "x/y"],
            files={"x": "keep"},
            protect=("x",),
            fragment="x",
        ),
        Case(
            "demo --observer bad",
            ["demo", "sine", "--observer", "o.json", "--out", "o"],
            files={"o.json": "{}"},
            outputs=("o",),
            fragment="o.json",
        ),
        Case(
            "demo --observer at 500 Hz",
            ["demo", "sine", "--observer", "o.json", "--out", "o"],
            "either",
            files={"o.json": _observer(_set("sample_rate_hz", 500.0))},
            timeout=180,
        ),
    ]


def demo_live_and_scenarios() -> list[Case]:
    """demo: --live, scenario files it cannot run."""
    return [
        Case(
            "demo --live garbage",
            ["demo", "sine", "--live", "abc", "--out", "o"],
            outputs=("o",),
            fragment="live",
        ),
        Case(
            "demo --live port 99999",
            ["demo", "sine", "--live", "99999", "--out", "o"],
            outputs=("o",),
            fragment="99999",
        ),
        Case(
            "demo --live port -1",
            ["demo", "sine", "--live=-1", "--out", "o"],
            outputs=("o",),
            fragment="-1",
        ),
        Case(
            "demo --live host only",
            ["demo", "sine", "--live", "127.0.0.1:", "--out", "o"],
            outputs=("o",),
            fragment="live",
        ),
        Case(
            "demo scenario name a path (its .mcap files removed)",
            ["demo", "s.toml", "--out", "o"],
            files={"s.toml": _scen(name='"../../v"', duration_s="1.5"), "v/keep.mcap": "keep"},
            protect=("v/keep.mcap",),
            outputs=("o",),
            fragment="name",
            timeout=180,
        ),
        Case(
            "demo scenario too short",
            ["demo", "s.toml", "--out", "o"],
            files={"s.toml": _scen(duration_s="0.01")},
            outputs=("o",),
            fragment="s",
        ),
        Case(
            "demo scenario at 500 Hz",
            ["demo", "s.toml", "--out", "o"],
            files={"s.toml": _scen(sample_rate_hz="500.0", duration_s="2.0")},
            fragment="Hz",
            expect="either",
            timeout=180,
        ),
    ]
