"""The design at any scale: parameter files merged, defaults derived, the vehicle grid."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from design import lmi
from design.defaults import VehicleFiles, derive_defaults, read_parameter_files
from design.spec import DesignSpec
from design.synthesize import design
from gateway.errors import DamperGatewayError
from gateway.model import Parameters

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
GRID = ("car-passenger", "car-stiff", "suv")


def _derived(files: VehicleFiles) -> DesignSpec:
    return DesignSpec(
        parameters=files.parameters, **{d.name: d.value for d in derive_defaults(files)}
    )


def test_later_parameter_files_override_earlier_keys_and_the_merge_is_validated_once(tmp_path):
    car = tmp_path / "car.toml"
    car.write_text("[parameters]\nms = 300.0\nmus = 40.0\nfc = -1.0\n")
    damper = tmp_path / "damper.toml"
    damper.write_text("model_error_psd = 2.5e5\n[parameters]\nfc = 1200.0\nc0 = 1400.0\n")
    files = read_parameter_files([car, damper])  # fc = -1 alone is invalid, overridden
    assert files.parameters == Parameters().replace(ms=300.0, mus=40.0, fc=1200.0, c0=1400.0)
    assert files.model_error_psd == (2.5e5, str(damper))
    with pytest.raises(DamperGatewayError, match="fc"):
        read_parameter_files([damper, car])
    bogus = tmp_path / "bogus.toml"
    bogus.write_text("[parameters]\nzeta = 0.3\n")
    with pytest.raises(DamperGatewayError, match=r"bogus\.toml: unknown parameter 'zeta'"):
        read_parameter_files([car, bogus])
    derived = {d.name: d for d in derive_defaults(files)}
    assert (
        derived["er_force_psd"].value == 2.5e5 and "damper.toml" in derived["er_force_psd"].origin
    )


def test_the_bench_parameters_derive_exactly_the_bench_defaults():
    spec, bench = _derived(VehicleFiles()), DesignSpec()
    assert spec == bench  # every derived field, to the last bit
    car = _derived(read_parameter_files([CONFIGS / "car-passenger.toml"]))
    assert car.road_scale == 1.0 and car.body_force_rms == pytest.approx(0.15 * 300 / 2.27)
    assert car.er_force_psd > 1e5  # an unidentified damper: the accelerometers weigh


def test_design_prints_each_derived_default_with_its_origin(tmp_path, capsys):
    from gateway.cli import main

    (tmp_path / "s.toml").write_text("[sensor]\nnoise_rms_mps2 = [0.03, 0.08]\n")
    out = tmp_path / "o.json"
    argv = ["design", "--parameters", str(CONFIGS / "car-stiff.toml"), "--parameters"]
    assert (
        main([*argv, str(tmp_path / "s.toml"), "--er-psd", "1e6", "--out", str(out), "--json"]) == 0
    )
    got = json.loads(capsys.readouterr().out)
    assert "er_force_psd" not in got["defaults"]  # given on the command line
    assert got["defaults"]["noise_rms_mps2"]["value"] == [0.03, 0.08]
    assert "s.toml" in got["defaults"]["noise_rms_mps2"]["from"]
    assert any("verified on the unscaled plant" in line for line in got["report"])
    from gateway.observer import ObserverFile

    ob = ObserverFile.load(out)
    assert ob.parameters.ks == 200000.0 and ob.design["er_force_psd"] == 1e6


def test_the_unscaled_check_refuses_what_the_scaled_one_would():
    spec = _derived(read_parameter_files([CONFIGS / "car-passenger.toml"]))
    spec = replace(spec, offset_drift=0.0, body_force_rms=0.0)
    plant = lmi.DiscretePlant.build(
        spec.estimation_model(), spec.dt, spec.input_psd(), spec.noise_rms_mps2
    )
    radius = float(np.exp(-spec.decay_rate * spec.dt))
    fd = lmi.synthesize_filter(plant, u_max=1.0, radius=radius)
    ok = lmi.verify_physical(plant, fd.M, fd.P, u_max=1.0, radius=radius, h2_Z=fd.Z)
    assert ok.passed and len(ok.checks) == 9
    bad = lmi.verify_physical(plant, fd.M, fd.P, u_max=1.0, radius=radius, h2_Z=0.5 * fd.Z)
    assert not bad.passed and all("cost" in c.name for c in bad.failures())


@pytest.mark.slow
@pytest.mark.parametrize("name", GRID)
def test_every_vehicle_of_the_grid_synthesizes_and_verifies_with_its_defaults(name):
    result = design(_derived(read_parameter_files([CONFIGS / f"{name}.toml"])))
    assert result.verification is not None and result.verification.passed
    assert result.observer.certificate["gamma"] is not None  # the H∞ certificate too
    assert any("verified on the unscaled plant" in line for line in result.report)
    assert result.seconds < 30  # 8 s on an idle machine; the goal (10 s) is in bench/


@pytest.mark.slow
def test_a_degenerate_damper_at_full_scale_keeps_its_verified_optimum():
    """k0 → 0 and k1 at a bound, as a fit of the paper's model to a real damper leaves
    them, with full-scale noise: the back-off's point fails its check, the optimum stands."""
    p = Parameters(300.0, 40.0, 20000.0, 200000.0, 1e-3, 1500.0, 0.1, 30.0, 1500.0, 0.02)
    result = design(DesignSpec(parameters=p, body_force_rms=300.0, er_force_psd=1e5))
    assert result.verification is not None and result.verification.passed
    assert any("verified on the unscaled plant" in line for line in result.report)


@pytest.mark.parametrize("name", GRID)
def test_theorem1_solves_at_full_scale_in_coordinates_of_the_vehicles_size(name):
    from gateway.model import QuarterCar

    model = QuarterCar(read_parameter_files([CONFIGS / f"{name}.toml"]).parameters)
    cd = lmi.paper_theorem1(model, epsilon=None, u_max=0.1)
    assert cd.verification.passed and np.all(cd.poles.real < 0)
    assert np.array_equal(lmi.paper_scale(QuarterCar()), lmi.PAPER_SCALE)  # the bench's own
