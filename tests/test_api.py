"""The Python API (docs/api.md): the top-level names, the results as DataFrames, and the
example script, run as a user runs it."""

import importlib
import importlib.util
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import gateway
from gateway.cli import main
from gateway.config import Config
from gateway.errors import DamperGatewayError, RecordingError
from gateway.sim.loopback import run_lockstep

ROOT = Path(__file__).resolve().parent.parent
HAS_PANDAS = importlib.util.find_spec("pandas") is not None
needs_pandas = pytest.mark.skipif(not HAS_PANDAS, reason="pandas is not installed")


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_every_top_level_name_is_the_object_of_its_module():
    for name in gateway.__all__:
        if name == "__version__":
            continue
        module = importlib.import_module(f"gateway.{gateway._WHERE[name]}")
        assert getattr(gateway, name) is getattr(module, name), name
    assert set(gateway.__all__) - {"__version__"} == set(gateway._WHERE)
    assert set(gateway.__all__) <= set(dir(gateway))
    with pytest.raises(AttributeError, match="no attribute 'Obsrever'"):
        gateway.Obsrever  # noqa: B018


def test_import_gateway_imports_neither_numpy_scipy_nor_python_can():
    code = (
        "import sys, gateway\n"
        "print(sorted(m for m in ('numpy', 'scipy', 'can') if m in sys.modules))\n"
        "gateway.Observer\n"
        "print('numpy' in sys.modules)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), check=True
    )
    assert r.stdout.splitlines() == ["[]", "True"]


def test_to_dataframe_without_pandas_names_the_install(monkeypatch):
    sim = gateway.simulate(gateway.load_scenario("iso-c").with_overrides(duration_s=0.2))
    monkeypatch.setitem(sys.modules, "pandas", None)  # as where pandas is not installed
    with pytest.raises(
        DamperGatewayError, match=r"^to_dataframe\(\) needs pandas: pip install pandas$"
    ):
        sim.to_dataframe()


@pytest.fixture(scope="module")
def short_csv(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("api") / "iso-c.csv"
    assert main(["simulate", "iso-c", "--duration", "1.5", "-o", str(out)]) == 0
    return out


def test_the_simulation_columns_are_what_simulate_writes(short_csv):
    sim = gateway.simulate(gateway.load_scenario("iso-c").with_overrides(duration_s=1.5))
    header = short_csv.read_text().splitlines()[0].split(",")
    assert list(sim.columns()) == header
    samples = gateway.read_samples(short_csv)
    # written with 9 significant digits (%.9g)
    assert np.allclose(samples.accel, sim.accel, rtol=1e-8, atol=0)
    assert np.allclose(samples.true_force_n, sim.force_n, rtol=1e-8, atol=0)


@needs_pandas
def test_estimate_and_simulation_as_dataframes(short_csv):
    observer_file = gateway.ObserverFile.load()
    samples = gateway.read_samples(short_csv)
    result = gateway.estimate(samples, observer_file)
    df = result.to_dataframe()
    assert list(df.columns) == result.names() and len(df) == len(samples) == 1501
    assert np.array_equal(df["damper_force_n"].to_numpy(), result.force_n)
    force, _ = gateway.Observer(observer_file).run(samples.accel, samples.duty_cycle)
    assert np.array_equal(force, df["damper_force_n"].to_numpy())
    sim = gateway.simulate(gateway.load_scenario("iso-c").with_overrides(duration_s=1.5))
    truth = sim.to_dataframe()
    assert list(truth.columns) == list(sim.columns())
    assert np.array_equal(truth["true_damper_force_n"].to_numpy(), sim.force_n)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    sc = replace(gateway.load_scenario("iso-c"), duration_s=0.6)
    run = run_lockstep(sc, Config(stale_after_s=1.0, record_dir=out))
    return run, gateway.read_recordings(sorted(out.glob("*.mcap")))


def test_a_recordings_estimates_as_columns(recording):
    run, rec = recording
    (corner,) = rec.estimates
    cols = rec.estimate_columns(corner)
    assert list(cols)[:8] == [
        "time_s", "force_n", "status", "status_code", "latency_us", "samples",
        "innovation_sprung_mps2", "innovation_unsprung_mps2",
    ]  # fmt: skip
    assert "deflection_m" in cols and len(cols["time_s"]) == len(run.force_n) == 601
    # the FORCE frames carry the estimate in the DBC's resolution
    assert np.allclose(cols["force_n"], run.force_n, atol=0.1)
    assert np.all(np.diff(cols["time_s"]) > 0)
    with pytest.raises(RecordingError, match=rf"corner 'FL' recorded \(corners: {corner}\)"):
        rec.estimate_columns("FL")


@needs_pandas
def test_a_recording_as_a_dataframe(recording):
    _, rec = recording
    (corner,) = rec.estimates
    one = rec.to_dataframe(corner)
    every = rec.to_dataframe()
    assert list(every.columns) == ["corner", *one.columns]
    assert (every["corner"] == corner).all()
    assert np.array_equal(every["force_n"].to_numpy(), one["force_n"].to_numpy())


def test_the_example_script_estimates_a_csv_from_simulate(short_csv):
    r = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "estimate_from_csv.py"), str(short_csv)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=240,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "iso-c.csv: 1501 samples; observer h2 at 1000 Hz"
    ours, paper = (float(line.rsplit(" ", 1)[1]) for line in lines[1:3])
    assert lines[1].startswith("force NRMSE, this observer: ") and 0 < ours < paper
    assert lines[3].split()[:2] == ["time_s", "damper_force_n"]


@needs_pandas
def test_every_corners_estimates_in_one_dataframe():
    def record(force: float, status: str) -> dict:
        states = {"deflection_m": force / 1e3, "sprung_velocity_mps": -force}
        return {"force_n": force, "status": status, "status_code": 0, "latency_us": 90.0,
                "samples": 1, "innovation_mps2": [0.1, -0.2], "states": states}  # fmt: skip

    rec = gateway.Recording(
        estimates={"FL": [record(1.0, "OK"), record(2.0, "OK")], "RR": [record(5.0, "STALE")]},
        estimate_times={"FL": [0.001, 0.002], "RR": [0.001]},
    )
    df = rec.to_dataframe()
    assert df["corner"].tolist() == ["FL", "FL", "RR"]
    assert df["force_n"].tolist() == [1.0, 2.0, 5.0]
    assert df["status"].tolist() == ["OK", "OK", "STALE"]
    assert df["sprung_velocity_mps"].tolist() == [-1.0, -2.0, -5.0]
    assert df["innovation_unsprung_mps2"].tolist() == [-0.2] * 3
    assert rec.to_dataframe("RR")["time_s"].tolist() == [0.001]
