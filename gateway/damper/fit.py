"""Least-squares identification of a damper model from a record, with its checks.

The first ``1 − validation_fraction`` of the record is fitted, the rest kept back. Positive
coefficients are fitted as logarithms between bounds set from the record's own scales
(force, deflection and velocity rms); the offset linearly. Several starts: for each, the
coefficients the force is linear in come from linear least squares, the best starts are
then refined together by ``scipy.optimize.least_squares`` (trust region, bounds, Jacobian
scaling). Figure of merit: NRMSE = rms(F̂ − F)/(max F − min F) on each part.

Identifiability: the Jacobian's columns at the solution, normalised; a column near zero is
a coefficient the record does not show, a small singular value a combination it cannot
tell apart (a constant command makes c0 and cu, fa and fb, one; its lag, nothing).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gateway.damper.models import COMPLEXITY, MODELS, DamperModel, hysteresis, lag
from gateway.damper.record import Record
from gateway.errors import DataError

#: below this ratio to the largest, a normalised singular value is a direction the record
#: does not determine
SINGULAR_RATIO = 1e-4
#: a start refined by the full fit: the best few of the linear fits
REFINED_STARTS = 3
#: the refinement stops when the cost or the step changes by less than this (relative)
TOLERANCE = 1e-6
#: and after this many evaluations per coefficient (each with a Jacobian of as many more)
MAX_NFEV = 40
#: bounds that are the limit of a shape, a value of its own, not of a scale: not flagged
SHAPE_LIMITS = {("n", "lower"), ("sigma", "upper")}
#: records shorter than this (s) cannot show the command's lag and the loop reliably
SHORT_RECORD_S = 2.0


@dataclass
class Fit:
    """One model fitted to a record."""

    model: str
    theta: dict[str, float]
    train_nrmse: float
    validation_nrmse: float
    force: np.ndarray  #: the model's force over the whole record
    split: int  #: first sample of the validation part
    flags: list[str] = field(default_factory=list)
    singular_values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual_rms_n: float = 0.0
    residual_psd: float = 0.0  #: one-sided N²/Hz, mean over the band


def scales(rec: Record) -> tuple[float, float, float]:
    """Force, deflection and velocity rms of the record (each > 0)."""
    f = rec.f if rec.f is not None else np.zeros(1)
    fs = float(np.std(f))
    xs = max(float(np.std(rec.x)), 1e-9)
    vs = max(float(np.std(rec.v)), 1e-9)
    return max(fs, 1e-9), xs, vs


def bounds(model: DamperModel, rec: Record) -> dict[str, tuple[float, float]]:
    """Each coefficient's bounds from the record's scales (wide: 3 – 9 decades)."""
    F, X, V = scales(rec)
    damping, stiffness, force = (
        (1e-6 * F / V, 1e3 * F / V),
        (1e-6 * F / X, 1e3 * F / X),
        (
            1e-6 * F,
            1e2 * F,
        ),
    )
    tau = (1e-4, 1.0)
    if model.name == "spencer":
        return {
            "c0a": damping,
            "c0b": damping,
            "c1a": (damping[0], 1e2 * damping[1]),
            "c1b": (damping[0], 1e2 * damping[1]),
            "k0": stiffness,
            "k1": stiffness,
            "fa": force,
            "fb": force,
            "rho": (1e-2 / X, 1e4 / X),
            "sigma": (1e-3, 1.0),
            "n": (1.0, 4.0),
            "tau": tau,
            "f0": (-10 * F, 10 * F),
        }
    if model.name == "paper":
        return {
            "k0": stiffness,
            "c0": damping,
            "k1": (1e-3 / X, 1e3 / X),
            "c1": (1e-3 / V, 1e3 / V),
            "fc": force,
            "tau": tau,
            "f0": (-10 * F, 10 * F),
        }
    return {
        "c0": damping,
        "cu": damping,
        "k0": stiffness,
        "fa": force,
        "fb": force,
        "rho": (1e-2 / X, 1e4 / X),
        "sigma": (1e-3, 1.0),
        "n": (1.0, 4.0),
        "tau": tau,
        "f0": (-10 * F, 10 * F),
    }


def _starts(model: DamperModel, rec: Record) -> list[dict[str, float]]:
    """The nonlinear coefficients' starting points (the linear ones follow by lstsq)."""
    _, X, V = scales(rec)
    if model.name == "paper":
        return [
            {"k1": a / X, "c1": b / V, "tau": tau}
            for a in (0.1, 1.0)
            for b in (0.3, 3.0)
            for tau in (0.005, 0.03)
        ]
    return [
        {"rho": r / X, "sigma": s, "n": n, "tau": tau}
        for r in (1.0, 10.0, 100.0)
        for s in (0.5, 0.95)
        for n in (1.0, 2.0)
        for tau in (0.005, 0.03)
    ]


def spencer_starts(bw: dict[str, float]) -> list[dict[str, float]]:
    """Spencer's model started from a Bouc–Wen fit: c1 = q·c0 (q = 30: nearly Bouc–Wen; 3: a
    roll-off), the forces scaled by (1 + q)/q to keep the force at large velocity."""
    out = []
    for q in (30.0, 3.0):
        g = (1.0 + q) / q
        out.append(
            {
                "c0a": g * bw["c0"],
                "c0b": g * bw["cu"],
                "c1a": q * g * bw["c0"],
                "c1b": q * g * bw["cu"],
                "k0": 0.1 * bw["k0"],
                "k1": bw["k0"],
                "fa": g * bw["fa"],
                "fb": g * bw["fb"],
                **{k: bw[k] for k in ("rho", "sigma", "n", "tau", "f0")},
            }
        )
    return out


def _linear(model: DamperModel, theta: dict[str, float], rec: Record) -> dict[str, float]:
    """The coefficients the force is linear in, by least squares, the others as given."""
    dt, x, v, u = rec.dt, rec.x, rec.v, rec.u
    assert rec.f is not None
    names: tuple[str, ...]
    if model.name == "paper":
        er = lag(u * np.tanh(theta["k1"] * x + theta["c1"] * v), dt, theta["tau"])
        names, cols = ("k0", "c0", "fc", "f0"), [x, v, er, np.ones_like(x)]
    else:
        ub = lag(u, dt, theta["tau"])
        w = hysteresis(dt, v, theta["rho"], theta["sigma"], theta["n"])
        names, cols = ("c0", "cu", "k0", "fa", "fb", "f0"), [v, ub * v, x, w, ub * w, x * 0 + 1]
    M = np.column_stack(cols)
    coef = np.linalg.lstsq(M, rec.f, rcond=None)[0]
    return {**theta, **dict(zip(names, (float(c) for c in coef), strict=True))}


class _Problem:
    """The fit in the coordinates least_squares sees: logs of the positive coefficients."""

    def __init__(self, model: DamperModel, rec: Record) -> None:
        assert rec.f is not None
        self.model, self.rec, self.f = model, rec, rec.f
        self.span = float(np.ptp(rec.f))
        self.box = bounds(model, rec)
        self.lo = self.p({c.name: self.box[c.name][0] for c in model.coefficients}, clip=False)
        self.hi = self.p({c.name: self.box[c.name][1] for c in model.coefficients}, clip=False)

    def p(self, theta: dict[str, float], *, clip: bool = True) -> np.ndarray:
        p = np.array(
            [
                math.log(max(theta[c.name], 1e-300)) if c.positive else theta[c.name] / self.span
                for c in self.model.coefficients
            ]
        )
        if not clip:
            return p
        room = 1e-6 * (self.hi - self.lo)
        return np.asarray(np.clip(p, self.lo + room, self.hi - room))

    def theta(self, p: np.ndarray) -> dict[str, float]:
        return {
            c.name: float(math.exp(q)) if c.positive else float(q) * self.span
            for c, q in zip(self.model.coefficients, p, strict=True)
        }

    def residual(self, p: np.ndarray) -> np.ndarray:
        r = self.rec
        return np.asarray(
            (self.model.force(self.theta(p), r.dt, r.x, r.v, r.u) - self.f) / self.span
        )


def _nrmse(est: np.ndarray, f: np.ndarray) -> float:
    span = float(np.ptp(f))
    return float(np.sqrt(np.mean((est - f) ** 2)) / span) if span > 0 else math.inf


def fit_model(
    model: DamperModel | str,
    rec: Record,
    split: int,
    *,
    tick: Callable[[], object] | None = None,
    initial: list[dict[str, float]] | None = None,
) -> Fit:
    """Fit ``model`` to ``rec[:split]``, score it on both parts, flag what is not identified.
    ``initial``: whole starting points (else the model's starts, linear coefficients by
    least squares)."""
    import scipy.optimize

    model = MODELS[model] if isinstance(model, str) else model
    train = rec.part(slice(0, split))
    prob = _Problem(model, train)
    starts = []
    points = initial or [_linear(model, s, train) for s in _starts(model, train)]
    for point in points:
        p0 = prob.p(point)
        starts.append((float(np.sum(prob.residual(p0) ** 2)), p0))
    starts.sort(key=lambda s: s[0])
    best = None
    for _, p0 in starts[:REFINED_STARTS]:
        res = scipy.optimize.least_squares(
            prob.residual, p0, bounds=(prob.lo, prob.hi), x_scale="jac", method="trf",
            ftol=TOLERANCE, xtol=TOLERANCE, max_nfev=MAX_NFEV * len(p0),
        )  # fmt: skip
        if best is None or res.cost < best.cost:
            best = res
        if tick is not None:
            tick()
    assert best is not None and rec.f is not None
    theta = prob.theta(best.x)
    force = model.force(theta, rec.dt, rec.x, rec.v, rec.u)
    resid = force[split:] - rec.f[split:]
    fit = Fit(
        model.name,
        theta,
        _nrmse(force[:split], rec.f[:split]),
        _nrmse(force[split:], rec.f[split:]),
        force,
        split,
        residual_rms_n=float(np.sqrt(np.mean(resid**2))),
        residual_psd=_psd(resid, rec.rate_hz),
    )
    fit.flags = _flags(prob, best.x, best.jac)
    fit.singular_values = np.linalg.svd(_normalised(best.jac)[0], compute_uv=False)
    return fit


def _psd(resid: np.ndarray, rate_hz: float) -> float:
    """The residual's one-sided power spectral density (Welch), mean over 0 … rate/2, N²/Hz."""
    import scipy.signal

    if len(resid) < 16:
        return float(2.0 * np.mean(resid**2) / rate_hz)
    _, pxx = scipy.signal.welch(resid, fs=rate_hz, nperseg=min(len(resid), 1024))
    return float(np.mean(pxx))


def _normalised(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norms = np.linalg.norm(J, axis=0)
    return J / np.where(norms > 0, norms, 1.0), norms


def _flags(prob: _Problem, p: np.ndarray, J: np.ndarray) -> list[str]:
    """Coefficients at a bound, without effect on the force, or not separable."""
    names = prob.model.names
    flags = []
    width = prob.hi - prob.lo
    for j, name in enumerate(names):
        lo, hi = prob.box[name]
        if p[j] - prob.lo[j] <= 1e-3 * width[j] and (name, "lower") not in SHAPE_LIMITS:
            flags.append(f"{name} at its lower bound {lo:.3g}")
        elif prob.hi[j] - p[j] <= 1e-3 * width[j] and (name, "upper") not in SHAPE_LIMITS:
            flags.append(f"{name} at its upper bound {hi:.3g}")
    Jn, norms = _normalised(np.asarray(J, float))
    top = float(norms.max()) if norms.size else 0.0
    dead = [names[j] for j in range(len(names)) if norms[j] <= 1e-6 * top]
    for name in dead:
        flags.append(f"{name} not identifiable: it has no effect on the force in this record")
    live = [j for j in range(len(names)) if names[j] not in dead]
    if len(live) > 1:
        _, s, vt = np.linalg.svd(Jn[:, live], full_matrices=False)
        for k in np.flatnonzero(s < SINGULAR_RATIO * s[0]):
            group = [names[live[i]] for i in np.flatnonzero(np.abs(vt[k]) > 0.3)]
            flags.append(
                f"{', '.join(group)} not identifiable separately (singular value "
                f"{s[k] / s[0]:.1e} of the largest)"
            )
    return flags


def record_flags(rec: Record, split: int) -> list[str]:
    """What the record itself lacks: command variation, motion, length. A record without a
    force swing or without any motion cannot be fitted at all (DataError)."""
    assert rec.f is not None
    if float(np.ptp(rec.f)) <= 0:
        raise DataError(f"{rec.source}: the force is constant: nothing to fit")
    if float(np.ptp(rec.x)) <= 0 and float(np.ptp(rec.v)) <= 0:
        raise DataError(f"{rec.source}: deflection and velocity are constant: no excitation")
    if split < 20 or len(rec) - split < 20:
        raise DataError(
            f"{rec.source}: {len(rec)} samples at the fit's rate: too few to fit and validate"
        )
    flags = []
    if float(np.std(rec.u)) < 0.01:
        flags.append(
            f"the command is constant ({float(np.mean(rec.u)):.3g}): how the force depends "
            "on it, and the command's lag, cannot be identified (record with a varying command)"
        )
    if float(np.std(rec.v)) < 1e-4:
        flags.append(f"velocity rms {float(np.std(rec.v)):.2g} m/s: hardly any excitation")
    duration = float(rec.time_s[-1] - rec.time_s[0])
    if duration < SHORT_RECORD_S:
        flags.append(f"a short record ({duration:.3g} s; {SHORT_RECORD_S:g} s or more recommended)")
    return flags


def choose(fits: list[Fit], tolerance: float = 0.02) -> Fit:
    """The simplest fit (:data:`COMPLEXITY`: the paper's model, the observer's own, first)
    within ``tolerance`` (relative) of the lowest validation NRMSE."""
    best = min(f.validation_nrmse for f in fits)
    for f in sorted(fits, key=lambda f: COMPLEXITY.index(f.model)):
        if f.validation_nrmse <= (1 + tolerance) * best:
            return f
    raise AssertionError("no fit")  # pragma: no cover - the best is within
