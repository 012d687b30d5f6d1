"""The identified damper's TOML: what ``identify`` writes, ``predict`` and ``design`` read.

``[parameters]`` holds the paper's model (the observer's: k0, c0, k1, c1, fc, tau; the
vehicle's ms, mus, ks, kt keep their defaults unless given), ``[damper]`` the chosen model,
the validation residual and one sub-table of coefficients per fitted model::

    [parameters]
    k0 = 1.7e+02 …
    [damper]
    model = "bouc-wen"
    model_error_rms_n = 31.2
    model_error_psd = 1.3      # N²/Hz, one-sided, the validation residual's mean PSD
    [identification]
    paper_model_error_rms_n = 40.5
    model_error_psd = 1.6e+05   # N²/s: 2·σ²/tau of the paper model's residual, for design
    [damper.bouc-wen]
    c0 = 8.0e+02 …
"""

from __future__ import annotations

import math
from pathlib import Path

from gateway.damper.fit import Fit
from gateway.damper.models import MODELS, DamperModel
from gateway.errors import ParameterError
from gateway.model import ParameterFile

PAPER_KEYS = ("k0", "c0", "k1", "c1", "fc", "tau")


def _number(value: float) -> str:
    if not math.isfinite(value):
        raise ValueError(f"not a finite number: {value!r}")
    return repr(float(value))


def _string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def paper_error_psd(paper: Fit) -> float:
    """The design's ER-force error PSD from the paper's model's validation residual σ:
    q = 2·σ²/τ (N²/s on dFer/dt), the spectrum of a first-order error of σ and the
    command's lag τ, as ``design.defaults`` derives it from the force range."""
    return 2.0 * paper.residual_rms_n**2 / paper.theta["tau"]


def damper_toml(fits: list[Fit], chosen: Fit, *, source: str, rate_hz: float, header: str) -> str:
    """The file's text; ``fits`` must hold the paper's model (its [parameters])."""
    paper = next(f for f in fits if f.model == "paper")
    lines = [f"# {line}" for line in header.splitlines()]
    lines += ["", "[parameters]"]
    lines += [f"{k} = {_number(paper.theta[k])}" for k in PAPER_KEYS]
    lines += [
        "",
        "[damper]",
        f"model = {_string(chosen.model)}",
        f"source = {_string(source)}",
        f"sample_rate_hz = {_number(float(f'{rate_hz:.9g}'))}",
        f"validation_nrmse = {_number(chosen.validation_nrmse)}",
        f"model_error_rms_n = {_number(chosen.residual_rms_n)}",
        f"model_error_psd = {_number(chosen.residual_psd)}",
        "",
        "# what design reads: the observer runs the paper's model, so its error is that",
        "# model's validation residual sigma, as a first-order error of the command's lag:",
        "# q = 2 sigma^2 / tau on dFer/dt (N^2/s, design's --er-psd)",
        "[identification]",
        f"paper_model_error_rms_n = {_number(paper.residual_rms_n)}",
        f"model_error_psd = {_number(paper_error_psd(paper))}",
    ]
    for fit in fits:
        lines += ["", f"[damper.{fit.model}]"]
        lines += [  # the paper's own coefficients are [parameters]: here only its offset
            f"{k} = {_number(v)}"
            for k, v in fit.theta.items()
            if fit.model != "paper" or k not in PAPER_KEYS
        ]
        lines += [
            f"train_nrmse = {_number(fit.train_nrmse)}",
            f"validation_nrmse = {_number(fit.validation_nrmse)}",
        ]
        if fit.flags:
            lines.append("flags = [" + ", ".join(_string(f) for f in fit.flags) + "]")
    return "\n".join(lines) + "\n"


def load_damper(path: str | Path) -> tuple[DamperModel, dict[str, float]]:
    """The model a parameter file chooses and its coefficients. Without a ``[damper]`` table
    (a hand-written file) the paper's model of ``[parameters]``, no offset."""
    pf = ParameterFile.read(path)
    damper = pf.damper or {"model": "paper"}
    model = MODELS[damper["model"]]
    table = damper.get(model.name)
    if model.name == "paper":
        extra = table if isinstance(table, dict) else {}
        theta = {k: getattr(pf.parameters, k) for k in PAPER_KEYS}
        theta["f0"] = extra.get("f0", 0.0)
        return model, model.check(theta, f"{path}: [damper.paper]")
    if not isinstance(table, dict):  # pragma: no cover - ParameterFile checks it
        raise ParameterError(f"{path}: no [damper.{model.name}] table")
    return model, model.check(table, f"{path}: [damper.{model.name}]")
