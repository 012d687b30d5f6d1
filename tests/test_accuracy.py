"""The accuracy benchmark's verdicts: groups, targets and the offset-settling check."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gateway.sim import DutySchedule, Iso8608Road, Scenario
from gateway.sim.plant import simulate

BENCH = Path(__file__).resolve().parents[1] / "bench" / "accuracy" / "accuracy.py"
spec = importlib.util.spec_from_file_location("accuracy_bench", BENCH)
accuracy = importlib.util.module_from_spec(spec)
spec.loader.exec_module(accuracy)


def row(group, observer, paper, v0_1_0, offset=None):
    return {
        "group": group,
        "nrmse": {"observer": observer, "paper": paper, "v0.1.0": v0_1_0},
        "offset_error": {} if offset is None else {"observer": offset},
    }


def test_targets_per_group():
    assert accuracy.misses(row("single", 0.02, 0.03, 0.02)) == []
    assert accuracy.misses(row("single", 0.03, 0.04, 0.02)) == ["above 0.0234"]
    assert accuracy.misses(row("combined", 0.02, 0.01, 0.02)) == ["worse than the paper's L"]
    assert accuracy.misses(row("model", 0.0050, 0.0054, 0.0049)) == []  # within 10 %
    assert accuracy.misses(row("model", 0.0055, 0.0060, 0.0049)) == ["1.12× 0.1.0"]
    assert accuracy.misses(row("single", 0.01, 0.02, 0.01, offset=0.02))[0].startswith("mean error")
    assert accuracy.group(()) == "model" and accuracy.group(("offset",)) == "single"
    assert accuracy.group(("offset", "low-pass")) == "combined"


def test_offset_error_is_the_worst_window_mean_after_3_s():
    sim = simulate(
        Scenario(
            duration_s=6.0,
            road=Iso8608Road("C", 20.0, 0.2, 1),
            duty=DutySchedule("switching", seed=1),
        )
    )
    span = np.ptp(sim.force_n)
    bias = np.where(sim.time_s < 3.0, 0.2 * span, 0.0)  # settled exactly at 3 s
    bias[4500:5500] = 0.015 * span  # one window off by 1.5 %
    err = accuracy.offset_error(sim.force_n + bias, sim)
    assert 0.005 < err < 0.015  # the window [4, 5) s: 1.5 % × ½
    assert accuracy.offset_error(sim.force_n + np.where(sim.time_s < 3.0, span, 0.0), sim) == 0.0


@pytest.mark.bench
def test_the_bench_runs_a_case_and_writes_json(tmp_path):
    out = tmp_path / "a.json"
    res = subprocess.run(
        [sys.executable, str(BENCH), "iso-c-offset-sprung", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    (r,) = data["rows"]
    assert r["group"] == "single" and r["effects"] == ["offset"]
    assert set(r["nrmse"]) == {"observer", "paper", "v0.1.0"} and "observer" in r["offset_error"]
    assert "iso-c-offset-sprung" in res.stdout
