"""The held-out benchmark: its draws, its TOML, and a short run through the real CLI."""

import importlib.util
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.observer import ObserverFile
from gateway.sim import scenario_from_mapping

BENCH = Path(__file__).resolve().parents[1] / "bench" / "accuracy" / "heldout.py"
spec = importlib.util.spec_from_file_location("heldout_bench", BENCH)
assert spec is not None and spec.loader is not None
heldout = importlib.util.module_from_spec(spec)
spec.loader.exec_module(heldout)


def test_every_kind_draws_its_effect_within_the_stated_ranges():
    for kind in heldout.KINDS:
        for i in range(6):
            data = heldout.draw_scenario(7, kind, i)
            assert data == heldout.draw_scenario(7, kind, i)  # from (seed, kind, index) alone
            sc = scenario_from_mapping(tomllib.loads(heldout.to_toml(data)))
            assert sc == scenario_from_mapping(data)  # the TOML is the scenario
            assert sc.road.road_class in "BCDE" and sc.duty.sample(np.array([0.0]))[0] <= 1
            effects = set(sc.effects())
            s, d = sc.sensors, sc.damper
            if kind == "none":
                assert not effects
            elif kind == "offset":
                assert effects == {"offset"}
                assert all(0.05 <= abs(b) <= 0.3 for b in s.offset_mps2)
            elif kind == "low-pass-2":
                assert s.order == (2, 2) and all(100 <= c <= 200 for c in s.cutoff_hz)
            elif kind == "asymmetry":
                assert 0.1 <= abs(d.rebound - 1) <= 0.5
                assert abs(d.rebound + d.compression - 2) < 1e-3
            elif kind in ("dahl", "bouc-wen"):
                assert d.hysteresis == kind
                assert d.hysteresis_force_n > 3.5 if i % 2 else d.hysteresis_force_n < 2.6
            elif kind == "sensor-delay":
                assert all(0 <= x <= 3e-3 for x in s.delay_s)
            elif kind.startswith("combo"):
                assert len(effects) >= 3
            else:
                assert len(effects) == 1
    assert heldout.draw_scenario(7, "offset", 0) != heldout.draw_scenario(8, "offset", 0)


@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_the_nine_digit_rounding_is_within_half_a_unit(x):
    written = float(f"{x:.9g}")
    # an exact tie in decimal is a hair above half a unit in binary
    assert abs(written - x) <= heldout.half_unit(np.array([x]))[0] * (1 + 1e-6)


def test_agreement_catches_a_difference_beyond_the_rounding():
    api = np.array([12.345678912345, -0.00123456789, 30.0])
    cli = np.array([float(f"{v:.9g}") for v in api])
    assert heldout.agreement(cli, api)[1] <= 0.0
    cli[1] += 1e-8  # 8 units of the ninth digit of 0.00123…
    assert heldout.agreement(cli, api)[1] > heldout.AGREEMENT_N


@pytest.mark.bench
def test_a_short_run_through_the_cli_agrees_with_the_observer_and_writes_json(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(heldout, "DURATION_S", 3.0)
    out = tmp_path / "heldout.json"
    failing = tmp_path / "failing"
    code = heldout.main(
        [
            "--kinds",
            "offset,combo-all",
            "-n",
            "1",
            "--json",
            str(out),
            "--save-failing",
            str(failing),
        ]
    )
    assert code == 0
    report = json.loads(out.read_text())
    rows = report["rows"]
    assert [r["kind"] for r in rows] == ["offset", "combo-all"]
    for r in rows:
        assert r["agrees"] and r["agreement_excess_n"] <= heldout.AGREEMENT_N
        assert r["cli_samples"] == 3001 and r["cli_bridged"] == 0
        # what the CLI wrote (9 digits) scores as the in-process observer does
        assert abs(r["nrmse"] - r["nrmse_api"]) < 1e-6
        assert 0 < r["nrmse"] < 1 and 0 < r["paper"] < 1
        assert 0 < r["nominal_gain"] < 1  # the shipped bank's nominal gain alone
        assert (r["true_ms_ratio"] == 1.0) == (r["kind"] == "offset")  # combo-all: a plant
    assert set(report["summary"]) == {"offset", "combo-all"}
    assert report["cli_failures"] == []
    for r in rows:  # a saved case is the scenario that ran
        saved = failing / f"{r['scenario']}.toml"
        missed = not (r["meets_target"] and r["beats_paper"])
        assert saved.exists() == missed
        if missed:
            assert tomllib.loads(saved.read_text()) == tomllib.loads(r["toml"])
    assert "offset" in capsys.readouterr().out


def test_a_case_beyond_the_accelerometer_range_is_refused_before_the_cli(tmp_path, monkeypatch):
    monkeypatch.setattr(heldout, "DURATION_S", 3.0)
    data = heldout.draw_scenario(7, "none", 0)
    data["road"] |= {"class": "E", "speed_mps": 30.0}  # the wheel reaches ±250 m/s²
    ob = ObserverFile.load(None)
    with pytest.raises(heldout.OutOfRangeError, match="m/s²"):
        heldout.evaluate(data, "none", ob, ob, tmp_path)
    assert list(tmp_path.iterdir()) == []
