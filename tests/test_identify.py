"""identify and predict on synthetic dyno records of known dampers (fresh seeds each run)."""

from __future__ import annotations

import json
import re
import secrets

import numpy as np
import pytest
import scipy.signal

from gateway.cli import main
from gateway.damper.models import MODELS
from gateway.errors import ParameterError
from gateway.model import ParameterFile, Parameters

#: an MR damper of a few kN (Bouc–Wen, coefficients affine in the command)
BOUC_WEN = {
    "c0": 800.0,
    "cu": 2500.0,
    "k0": 2000.0,
    "fa": 150.0,
    "fb": 1200.0,
    "rho": 800.0,
    "sigma": 0.7,
    "n": 1.0,
    "tau": 0.015,
    "f0": 20.0,
}
#: the paper's Table 1 damper
PAPER = {"k0": 170.4, "c0": 68.83, "k1": 218.16, "c1": 21.0, "fc": 28.07, "tau": 0.043, "f0": 0.0}
HEADER = ("time_s", "deflection_m", "velocity_mps", "duty_cycle", "force_n")


@pytest.fixture
def rng():
    seed = secrets.randbits(32)
    print(f"seed {seed}")  # shown with a failure
    return np.random.default_rng(seed)


def dyno(rng, model="bouc-wen", *, rate=3000.0, duration=12.0, noise=0.01, command=None):
    """A characterization record: random deflection band-limited to 50 Hz (2 mm rms), a
    random piecewise-constant command (or a constant one), force with white noise of
    ``noise`` times its span. Returns the columns and the noise's NRMSE floor."""
    n = int(rate * duration)
    burn = int(rate)
    sos = scipy.signal.butter(4, 50.0, fs=rate, output="sos")
    x = scipy.signal.sosfilt(sos, rng.standard_normal(n + burn))[burn:]
    x *= 0.002 / np.std(x)
    t = np.arange(n) / rate
    v = np.gradient(x, t)
    if command is None:
        holds = rng.uniform(0.05, 0.4, int(duration / 0.05) + 1)
        edges = np.searchsorted(np.cumsum(holds), t)
        u = rng.uniform(0.0, 1.0, len(holds) + 1)[edges]
    else:
        u = np.full(n, command)
    theta = BOUC_WEN if model == "bouc-wen" else PAPER
    f = MODELS[model].force(theta, np.diff(t), x, v, u)
    sigma = noise * float(np.ptp(f))
    f = f + sigma * rng.standard_normal(n)
    split = round(0.6 * n)
    floor = sigma / float(np.ptp(f[split:]))
    return {"time_s": t, "deflection_m": x, "velocity_mps": v, "duty_cycle": u, "force_n": f}, floor


def write(path, columns: dict, names: dict | None = None):
    names = names or {}
    keys = list(columns)
    rows = np.column_stack([columns[k] for k in keys])
    lines = [",".join(names.get(k, k) for k in keys)]
    lines += [",".join(repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def identify(capsys, *args) -> dict:
    assert main(["identify", *map(str, args), "--json"]) == 0
    return json.loads(capsys.readouterr().out.splitlines()[-1])


@pytest.mark.slow
def test_identify_recovers_a_hysteretic_damper_and_chooses_it(tmp_path, capsys, rng):
    pytest.importorskip("matplotlib")
    cols, floor = dyno(rng)
    rec, out, png = write(tmp_path / "dyno.csv", cols), tmp_path / "d.toml", tmp_path / "d.png"
    res = identify(capsys, rec, "-o", out, "--plot", png)
    bw, paper = res["models"]["bouc-wen"], res["models"]["paper"]
    assert res["chosen"] == "bouc-wen" and res["fit_rate_hz"] <= 2000
    assert bw["validation_nrmse"] <= floor + 0.003, (bw, floor)
    assert paper["validation_nrmse"] > 1.5 * bw["validation_nrmse"]
    for key in ("cu", "fb", "c0", "tau"):
        assert bw["coefficients"][key] == pytest.approx(BOUC_WEN[key], rel=0.1), key
    assert png.stat().st_size > 10_000
    pf = ParameterFile.read(out)  # what design --parameters reads, the [damper] table kept
    assert Parameters.from_toml(out) == pf.parameters
    assert pf.parameters.fc == pytest.approx(paper["coefficients"]["fc"])
    assert pf.damper is not None and pf.damper["model"] == "bouc-wen"
    assert pf.model_error_psd == pytest.approx(bw["model_error_psd"]) and pf.model_error_psd > 0
    # the design's ER-force error: the paper's model's residual σ as 2·σ²/tau (N²/s)
    from design.defaults import derive_defaults, read_parameter_files

    files = read_parameter_files([out])
    sigma = paper["model_error_rms_n"]
    q = 2 * sigma**2 / paper["coefficients"]["tau"]
    assert files.model_error_psd is not None and files.model_error_psd[0] == pytest.approx(q)
    er = next(d for d in derive_defaults(files) if d.name == "er_force_psd")
    assert er.value == pytest.approx(q) and str(out) in er.origin


@pytest.mark.slow
def test_identify_chooses_the_papers_model_on_its_own_data(tmp_path, capsys, rng):
    cols, floor = dyno(rng, "paper")
    res = identify(capsys, write(tmp_path / "dyno.csv", cols), "-o", tmp_path / "d.toml")
    paper = res["models"]["paper"]
    assert res["chosen"] == "paper", res["models"]
    assert paper["validation_nrmse"] <= floor + 0.003, (paper, floor)
    for key in ("c0", "fc", "tau"):
        assert paper["coefficients"][key] == pytest.approx(PAPER[key], rel=0.1), key
    assert ParameterFile.read(tmp_path / "d.toml").damper["model"] == "paper"


@pytest.mark.slow
def test_a_constant_command_is_flagged(tmp_path, capsys, rng):
    cols, _ = dyno(rng, command=0.6, duration=6.0)
    res = identify(capsys, write(tmp_path / "dyno.csv", cols), "-o", tmp_path / "d.toml")
    assert any("command is constant" in f for f in res["record_flags"])
    # the paper's lag is the force's (of fc·u·tanh(…), which the motion varies): identified
    bw = " / ".join(res["models"]["bouc-wen"]["flags"])
    assert "tau" in bw and re.search(r"c0, cu|cu, c0|fa, fb|fb, fa", bw), bw
    assert "flags = [" in (tmp_path / "d.toml").read_text()


def test_predict_reproduces_the_validation_fit(tmp_path, capsys, rng):
    cols, _ = dyno(rng, rate=1500.0, duration=8.0)
    del cols["velocity_mps"]  # differentiated, the same way by both
    rec, toml, out = write(tmp_path / "dyno.csv", cols), tmp_path / "d.toml", tmp_path / "p.csv"
    res = identify(capsys, rec, "-o", toml)
    assert res["velocity_differentiated"] and res["fit_rate_hz"] == pytest.approx(1500.0)
    assert main(["predict", str(toml), str(rec), "-o", str(out)]) == 0
    text = out.read_text().splitlines()
    assert text[0] == ",".join([*cols, "damper_force_n"])
    assert [line.rsplit(",", 1)[0] for line in text[1:]] == rec.read_text().splitlines()[1:]
    table = np.genfromtxt(out, delimiter=",", names=True)
    split = round(0.6 * len(table))
    f, fhat = table["force_n"][split:], table["damper_force_n"][split:]
    nrmse = np.sqrt(np.mean((fhat - f) ** 2)) / np.ptp(f)
    chosen = res["models"][res["chosen"]]["validation_nrmse"]
    assert nrmse == pytest.approx(chosen, rel=1e-5)


def test_identify_reads_other_names_and_units(tmp_path, capsys, rng):
    cols, floor = dyno(rng, duration=8.0)
    theirs = {
        "time_s": cols["time_s"] * 1e3,
        "deflection_m": cols["deflection_m"] * 1e3,
        "velocity_mps": cols["velocity_mps"] * 1e2,
        "duty_cycle": 1.0 + 4.0 * cols["duty_cycle"],
        "force_n": cols["force_n"] / 4.4482216152605,
    }
    names = dict(zip(HEADER, ("t", "Disp", "Vel", "Current", "Force"), strict=True))
    rec = write(tmp_path / "dyno.csv", theirs, names)
    res = identify(
        capsys, rec, "-o", tmp_path / "d.toml",
        "--column", "time_s=t,deflection_m=Disp", "--column", "velocity_mps=Vel",
        "--column", "duty_cycle=Current", "--column", "force_n=Force",
        "--units", "time=ms,deflection=mm,velocity=cm/s", "--units", "force=lbf",
        "--command-range", "1,5",
    )  # fmt: skip
    assert res["chosen"] == "bouc-wen" and res["sample_rate_hz"] == pytest.approx(3000.0)
    bw = res["models"]["bouc-wen"]
    assert bw["validation_nrmse"] <= floor + 0.003
    assert bw["coefficients"]["fb"] == pytest.approx(BOUC_WEN["fb"], rel=0.1)


def _rows(n=120, **change):
    t = np.arange(n) / 1000.0
    cols = {
        "time_s": t,
        "deflection_m": 0.002 * np.sin(40 * t),
        "duty_cycle": 0.5 + 0.4 * np.sin(7 * t),
        "force_n": 100 * np.cos(40 * t),
    }
    cols.update(change)
    return cols


@pytest.mark.parametrize(
    ("edit", "args", "message"),
    [
        (lambda c: c.pop("force_n"), [], r"missing column 'force_n'"),
        (lambda c: c.update(time_s=np.r_[0.0, 0.002, 0.001, np.arange(3, 120) / 1e3]), [],
         r"line 4, column 'time_s': 0\.001 is not after"),
        (lambda c: c["duty_cycle"].__setitem__(7, 3.0), [],
         r"line 9, column 'duty_cycle'.*--command-range"),
        (lambda c: c["force_n"].__setitem__(slice(None), 5.0), [], r"the force is constant"),
        (lambda c: [c[k].__setitem__(slice(None), 0.0) for k in ("deflection_m",)], [],
         r"no excitation"),
        (None, ["--units", "force=psi"], r"--units force=psi: unknown unit"),
        (None, ["--column", "load=Force"], r"--column load=…: unknown column"),
        (None, ["--command-range", "5,0"], r"--command-range '5,0'"),
    ],
)  # fmt: skip
def test_unusable_records_are_one_error_and_nothing_written(tmp_path, capsys, edit, args, message):
    cols = _rows()
    if edit is not None:
        edit(cols)
    rec = write(tmp_path / "r.csv", cols)
    assert main(["identify", str(rec), "-o", str(tmp_path / "d.toml"), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert re.search(message, err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv"]


def test_a_bad_cell_and_a_short_record_name_file_and_row(tmp_path, capsys):
    rec = write(tmp_path / "r.csv", _rows())
    lines = rec.read_text().splitlines()
    lines[6] = lines[6].replace(lines[6].split(",")[1], "abc", 1)
    rec.write_text("\n".join(lines) + "\n")
    assert main(["identify", str(rec), "-o", str(tmp_path / "d.toml")]) == 2
    assert f"error: {rec} line 7, column 'deflection_m': 'abc' is not a number" in (
        capsys.readouterr().err
    )
    short = write(tmp_path / "s.csv", _rows(20))
    assert (
        main(["predict", str(tmp_path / "none.toml"), str(short), "-o", str(tmp_path / "o")]) == 2
    )
    assert "none.toml" in capsys.readouterr().err
    assert main(["identify", str(short), "-o", str(tmp_path / "d.toml")]) == 2
    assert "20 data rows: a record needs 50" in capsys.readouterr().err
    assert not (tmp_path / "d.toml").exists() and not (tmp_path / "o").exists()


def test_parameter_files_old_and_new_load(tmp_path):
    flat = tmp_path / "flat.toml"
    flat.write_text("ms = 300.0\nks = 20000.0\n")
    assert Parameters.from_toml(flat).ms == 300.0
    assert ParameterFile.read(flat).damper is None
    table = tmp_path / "t.toml"
    table.write_text('[parameters]\nfc = 40.0\n[damper]\nmodel = "paper"\nmodel_error_psd = 2.0\n')
    assert Parameters.from_toml(table).fc == 40.0
    assert ParameterFile.read(table).model_error_psd == 2.0
    flat.write_text('ms = 300.0\n[damper]\nmodel = "paper"\n')  # flat beside [damper]
    assert Parameters.from_toml(flat).ms == 300.0
    for bad, message in (
        ('[damper]\nmodel = "dahl"\n', "expected one of paper, bouc-wen, spencer"),
        ('[damper]\nmodel = "spencer"\n', r"no \[damper.spencer\] table"),
        ('[damper]\nmodel = "bouc-wen"\n', r"no \[damper.bouc-wen\] table"),
        ('[damper]\nmodel = "paper"\nmodel_error_psd = -1.0\n', "model_error_psd"),
        ("damper = 3\n", r"\[damper\] must be a table"),
    ):
        table.write_text(bad)
        with pytest.raises(ParameterError, match=message):
            Parameters.from_toml(table)


def test_predict_with_a_hand_written_file_uses_the_papers_model(tmp_path, capsys, rng):
    cols, _ = dyno(rng, "paper", rate=1000.0, duration=1.0, noise=0.0)
    del cols["force_n"]
    rec, toml, out = write(tmp_path / "in.csv", cols), tmp_path / "p.toml", tmp_path / "o.csv"
    toml.write_text("".join(f"{k} = {v!r}\n" for k, v in PAPER.items() if k != "f0"))
    assert main(["predict", str(toml), str(rec), "-o", str(out)]) == 0
    table = np.genfromtxt(out, delimiter=",", names=True)
    t, x, v, u = (cols[k] for k in ("time_s", "deflection_m", "velocity_mps", "duty_cycle"))
    expected = MODELS["paper"].force(PAPER, np.diff(t), x, v, u)
    np.testing.assert_allclose(table["damper_force_n"], expected, rtol=1e-8, atol=1e-9)
    bad = tmp_path / "bad.toml"
    bad.write_text('[damper]\nmodel = "bouc-wen"\n[damper.bouc-wen]\nc0 = 1.0\n')
    assert main(["predict", str(bad), str(rec), "-o", str(out)]) == 2
    assert "bouc-wen coefficient 'cu'" in capsys.readouterr().err


def test_bouc_wen_is_spencers_model_in_the_limit_of_a_stiff_roll_off(rng):
    cols, _ = dyno(rng, duration=2.0, noise=0.0)
    t, x, v, u = (cols[k] for k in ("time_s", "deflection_m", "velocity_mps", "duty_cycle"))
    q = 1e5  # c1 = q·c0: ẏ → 0, F → α·w + c0·ẋ + k0·(x − y) + k1·x, r → ẋ
    g = (1 + q) / q
    b = BOUC_WEN
    spencer = {
        "c0a": g * b["c0"], "c0b": g * b["cu"], "c1a": q * g * b["c0"], "c1b": q * g * b["cu"],
        "k0": 1e-9, "k1": b["k0"], "fa": g * b["fa"], "fb": g * b["fb"],
        **{k: b[k] for k in ("rho", "sigma", "n", "tau", "f0")},
    }  # fmt: skip
    dt = np.diff(t)
    bw = MODELS["bouc-wen"].force(b, dt, x, v, u)
    sp = MODELS["spencer"].force(spencer, dt, x, v, u)
    assert np.max(np.abs(sp - bw)) < 1e-3 * np.ptp(bw)
    # a soft roll-off is another force: the model is not Bouc–Wen's by construction
    roll_off = {"c1a": 2 * spencer["c0a"], "c1b": 2 * spencer["c0b"]}
    soft = MODELS["spencer"].force({**spencer, **roll_off}, dt, x, v, u)
    assert np.sqrt(np.mean((soft - bw) ** 2)) > 0.01 * np.ptp(bw)


def test_model_option_fits_and_chooses_as_asked(tmp_path, capsys, rng):
    cols, _ = dyno(rng, duration=4.0, rate=1000.0)
    rec = write(tmp_path / "dyno.csv", cols)
    res = identify(capsys, rec, "-o", tmp_path / "p.toml", "--model", "paper")
    assert list(res["models"]) == ["paper"] and res["chosen"] == "paper"
    assert "[damper.bouc-wen]" not in (tmp_path / "p.toml").read_text()
    res = identify(capsys, rec, "-o", tmp_path / "s.toml", "--model", "spencer")
    assert list(res["models"]) == ["paper", "bouc-wen", "spencer"] and res["chosen"] == "spencer"
    assert main(["predict", str(tmp_path / "s.toml"), str(rec), "-o", str(tmp_path / "o.csv")]) == 0
    assert "model spencer" in capsys.readouterr().err
