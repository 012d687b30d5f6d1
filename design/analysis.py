"""Analysis of an observer: error frequency responses and a robustness study.

Both use the linear error system of the runtime form against a (possibly off-nominal)
ZOH plant linearised at ``θ = u·tanh'(0) = u``::

    plant     xₖ₊₁ = (Ad + θ Bd Γ) xₖ + Ed żrₖ,          yₖ = C xₖ + vₖ
    observer  x̂ₖ⁻₊₁ = F_θ (I − MC) x̂ₖ⁻ + (F_θ M + G) yₖ,  F_θ = F + θ B_Φ Γ
    error     eₖ = xₖ − x̂ₖ,  force error  H_true xₖ − H x̂ₖ

The frequency responses replace the paper's Fig. 4; the robustness study replaces its
µ-analysis with what a user can run here: every vertex of the Table 2 box (linear,
predicted rms force error for the design road and noise) and random parameter draws run
through the nonlinear plant (force NRMSE), each for this observer and a reference one.

The sensitivity study (:func:`sensitivity`) sweeps each effect a real vehicle adds, one at a
time, over a range, on one ISO 8608 class C road with u switching over [0, 1], through the
nonlinear plant and its sensors (:mod:`gateway.sim.plant`): the force NRMSE of each observer
against the effect's size. Effects: each accelerometer's offset, the sensor cut-off (first
order), the sensor and actuator delays, each Table 2 parameter over its range, the damper's
rebound/compression asymmetry (c0·(1 ± a)), and a Dahl hysteretic force (δ = 1 mm).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from gateway.model import STATE_NAMES, UNCERTAINTY, Parameters, QuarterCar
from gateway.observer import Observer, ObserverFile
from gateway.sim import (
    TABLE2_ORDER,
    DamperModel,
    DutySchedule,
    Iso8608Road,
    Scenario,
    simulate,
    table2_draw,
)
from gateway.util.arrays import FloatArray
from gateway.util.fsutil import atomic_write_text
from gateway.util.metrics import nrmse
from gateway.util.parallel import Engine, engine
from gateway.util.plotting import save_figure
from gateway.util.progress import progress as progress_bar


@dataclass
class ErrorSystem:
    """Augmented linear system [x; x̂⁻] from [żr, v_s, v_us] to [e (5), force error]."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    H_true: np.ndarray


def error_system(
    obs: ObserverFile, plant_params: Parameters | None = None, theta: float = 0.0
) -> ErrorSystem:
    """The linear error system of ``obs`` (n states) against the 5-state plant."""
    m = obs.matrices
    dt = obs.sample_time_s
    plant = QuarterCar(plant_params or obs.parameters)
    Ad, Bd, Ed = plant.discretize(dt)
    Ad_t = Ad + theta * Bd @ plant.Gamma
    F_t = m["F"] + theta * m["B_phi"] @ m["Gamma"]
    M, C, G, H = m["M"], m["C"], m["G"], m["H"]
    n = obs.nstates
    Pi = np.eye(5, n)  # the model's 5 states out of the observer's n
    IMC = np.eye(n) - M @ C
    K = F_t @ M + G
    A = np.block([[Ad_t, np.zeros((5, n))], [K @ plant.C, F_t @ IMC]])
    B = np.block([[Ed, np.zeros((5, 2))], [np.zeros((n, 1)), K]])
    # x̂ = (I − MC) x̂⁻ + M y,  e = x − Π x̂
    Ce = np.hstack([np.eye(5) - Pi @ M @ plant.C, -Pi @ IMC])
    De = np.hstack([np.zeros((5, 1)), -Pi @ M])
    Cf = np.hstack([plant.H - H @ M @ plant.C, -H @ IMC])
    Df = np.hstack([np.zeros((1, 1)), -H @ M])
    return ErrorSystem(A, B, np.vstack([Ce, Cf]), np.vstack([De, Df]), dt, plant.H)


def frequency_response(sys_: ErrorSystem, freqs_hz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gains from road displacement (per m) and from sensor noise (max over the two
    sensors, per m/s²) to each error output; arrays of shape (len(freqs), 6)."""
    n = sys_.A.shape[0]
    road = np.empty((len(freqs_hz), sys_.C.shape[0]))
    noise = np.empty_like(road)
    for i, f in enumerate(freqs_hz):
        z = np.exp(2j * math.pi * f * sys_.dt)
        G = sys_.C @ np.linalg.solve(z * np.eye(n) - sys_.A, sys_.B) + sys_.D
        road[i] = np.abs(G[:, 0]) * 2 * math.pi * f  # żr = jω zr
        noise[i] = np.abs(G[:, 1:]).max(axis=1)
    return road, noise


def predicted_rms(
    sys_: ErrorSystem,
    road_psd: float,
    noise_rms: float,
    road_band_hz: tuple[float, float] = (0.22, 200.0),
    points: int = 600,
) -> tuple[float, float]:
    """Stationary rms force error and rms true force (N), integrated over frequency.

    The road velocity is white with one-sided PSD ``road_psd`` inside ``road_band_hz`` (the
    ISO 8608 band 0.011–10 cycles/m at 20 m/s); the sensor noise is white over the whole
    band to Nyquist. Integrating the spectrum, rather than solving a Lyapunov equation,
    also gives a figure for an observer with a marginal (non-decaying) mode.
    """
    nyq = 0.5 / sys_.dt
    f = np.logspace(
        math.log10(road_band_hz[0]), math.log10(min(road_band_hz[1], nyq * 0.999)), points
    )
    fn = np.logspace(-2, math.log10(nyq * 0.999), points)
    n = sys_.A.shape[0]
    out = sys_.C[-1:]

    def gains(freqs: np.ndarray, cols: slice) -> np.ndarray:
        z = np.exp(2j * math.pi * freqs * sys_.dt)[:, None, None]
        X = np.linalg.solve(
            z * np.eye(n) - sys_.A,
            np.broadcast_to(sys_.B[:, cols], (len(freqs), n, sys_.B[:, cols].shape[1])),
        )
        return cast(FloatArray, np.abs(out @ X + sys_.D[-1:, cols]) ** 2)  # (k, 1, m)

    # the discrete road input is a per-sample velocity: one-sided PSD G ↔ per-sample G / (2T)
    err_road = np.trapezoid(gains(f, slice(0, 1))[:, 0, 0], f) * road_psd
    err_noise = (
        np.trapezoid(gains(fn, slice(1, 3))[:, 0, :].sum(axis=1), fn) * 2 * noise_rms**2 * sys_.dt
    )
    plant_A = sys_.A[:5, :5]
    z = np.exp(2j * math.pi * f * sys_.dt)[:, None, None]
    Xf = np.linalg.solve(z * np.eye(5) - plant_A, np.broadcast_to(sys_.B[:5, :1], (len(f), 5, 1)))
    force = np.trapezoid(np.abs(sys_.H_true @ Xf)[:, 0, 0] ** 2, f) * road_psd
    return math.sqrt(err_road + err_noise), math.sqrt(force)


def plot_frequency_responses(obs: ObserverFile, ref: ObserverFile | None, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.logspace(-1, math.log10(0.5 * obs.sample_rate_hz * 0.999), 400)
    road, noise = frequency_response(error_system(obs), f)
    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharex=True)
    labels = [*STATE_NAMES, "damper force"]
    for j, lab in enumerate(labels):
        kw = {"lw": 2.2, "color": "k"} if j == 5 else {"lw": 1.0}
        axes[0, 0].semilogx(f, _db(road[:, j]), label=lab, **kw)
        axes[0, 1].semilogx(f, _db(noise[:, j]), label=lab, **kw)
    axes[0, 0].set_title(f"{obs.method}: road displacement → estimation errors")
    axes[0, 1].set_title(f"{obs.method}: sensor noise → estimation errors")
    axes[0, 0].set_ylabel("gain (dB, state units per m)")
    axes[0, 1].set_ylabel("gain (dB, state units per m/s²)")
    axes[0, 1].legend(fontsize=8, loc="lower left")
    for ob, style in ((obs, "-"), (ref, "--")):
        if ob is None:
            continue
        r, nz = frequency_response(error_system(ob), f)
        axes[1, 0].semilogx(f, _db(r[:, 5]), style, label=ob.method)
        axes[1, 1].semilogx(f, _db(nz[:, 5]), style, label=ob.method)
    axes[1, 0].set_title("road displacement → force error (N/m)")
    axes[1, 1].set_title("sensor noise → force error (N per m/s²)")
    for ax in axes[1]:
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("gain (dB)")
        ax.legend()
    for ax in axes.flat:
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(
        f"Estimation-error frequency responses at {obs.sample_rate_hz:g} Hz (linearised at u = 0)"
    )
    fig.tight_layout()
    save_figure(fig, path)


def _db(x: np.ndarray) -> np.ndarray:
    return cast(FloatArray, 20 * np.log10(np.maximum(x, 1e-12)))


def vertex_study(
    obs: ObserverFile, road_psd: float, noise_rms: float, theta: float = 0.1
) -> dict[str, np.ndarray]:
    """Every vertex of the Table 2 box: spectral radius and predicted rms force error."""
    nominal = obs.parameters
    names = list(UNCERTAINTY)
    rho, err, force = [], [], []
    for signs in itertools.product((-1.0, 1.0), repeat=len(names)):
        p = nominal.replace(
            **{
                n: getattr(nominal, n) * (1 + s * UNCERTAINTY[n])
                for n, s in zip(names, signs, strict=True)
            }
        )
        es = error_system(obs, p, theta)
        rho.append(float(np.max(np.abs(np.linalg.eigvals(es.A)))))
        e, f = predicted_rms(es, road_psd, noise_rms)
        err.append(e)
        force.append(f)
    return {
        "spectral_radius": np.array(rho),
        "rms_error_n": np.array(err),
        "rms_force_n": np.array(force),
    }


def random_parameters(nominal: Parameters, rng: np.random.Generator) -> Parameters:
    """A draw uniform in the Table 2 box around ``nominal``."""
    return table2_draw(nominal, rng)


#: the seed of the random plants (``analyze --draws``) unless told otherwise
DRAW_SEED = 2019


def draw_scenario(
    i: int,
    parameters: Parameters,
    seed: int = DRAW_SEED,
    duration_s: float | None = None,
    base: Scenario | None = None,
) -> Scenario:
    """Random plant ``i``: ``parameters`` under ``base``'s effects (sensors, actuator, damper,
    road, duty cycle), its road and switching duty cycle seeded ``seed + i``. Without ``base``:
    ISO 8608 C at 20 m/s (1/5 scale), u switching, ideal sensors, 5 s."""
    if base is None:
        return Scenario(
            name=f"draw-{i}",
            duration_s=5.0 if duration_s is None else duration_s,
            seed=seed + i,
            road=Iso8608Road("C", 20.0, 0.2, seed + i),
            duty=DutySchedule("switching", seed=seed + i),
            parameters=parameters,
        )
    sc = base.with_overrides(seed=seed + i, duration_s=duration_s)
    duty = dataclasses.replace(sc.duty, seed=seed + i) if sc.duty.kind == "switching" else sc.duty
    return dataclasses.replace(
        sc, name=f"{base.name}/draw-{i}", parameters=parameters, plant=f"draw {i}", duty=duty
    )


def draw_nrmse(
    draw: tuple[int, Parameters],
    observers: list[ObserverFile],
    seed: int = DRAW_SEED,
    duration_s: float | None = None,
    base: Scenario | None = None,
) -> list[float]:
    """One task of the study: the force NRMSE of each observer on random plant ``draw``
    (index, parameters) through the nonlinear plant and its sensors (:func:`draw_scenario`)."""
    sim = simulate(draw_scenario(*draw, seed, duration_s, base))
    return [
        nrmse(Observer(ob).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s)
        for ob in observers
    ]


@dataclass
class DrawStudy:
    """The random plants, each observer's force NRMSE on them, and where they ran."""

    names: list[str]
    parameters: list[Parameters]
    nrmse: np.ndarray  #: (draws, observers)
    seed: int
    scenario: str
    engine: str = "in-process"
    workers: int = 1
    elapsed_s: float = 0.0
    notes: list[str] = dataclasses.field(default_factory=list)

    def to_csv(self) -> str:
        """One row per plant: its index, seed, the ten Table 2 parameters, each NRMSE."""
        head = ["draw", "seed", *TABLE2_ORDER, *(f"nrmse_{n}" for n in self.names)]
        rows = [",".join(head)]
        for i, (p, e) in enumerate(zip(self.parameters, self.nrmse, strict=True)):
            cells = [i, self.seed + i, *(getattr(p, k) for k in TABLE2_ORDER), *e]
            rows.append(",".join(repr(float(c)) if isinstance(c, float) else str(c) for c in cells))
        return "\n".join(rows) + "\n"


def draw_study(
    observers: list[ObserverFile],
    draws: int,
    seed: int = DRAW_SEED,
    duration_s: float | None = None,
    *,
    base: Scenario | None = None,
    engine: Engine | None = None,
) -> DrawStudy:
    """Force NRMSE of each observer over ``draws`` random plants, uniform in the Table 2 box
    around the first observer's parameters, under ``base``'s effects (:func:`draw_scenario`).

    The plants are drawn here, in order, from one generator seeded ``seed``; each plant is one
    task of ``engine`` (a :class:`gateway.util.parallel.Engine`: a dask cluster; None: this
    process), so the table is the same, bit for bit, wherever it runs.
    """
    eng = engine if engine is not None else Engine(None, "in-process")
    rng = np.random.default_rng(seed)
    nominal = observers[0].parameters
    plants = [random_parameters(nominal, rng) for _ in range(draws)]
    t0 = time.perf_counter()
    workers = eng.workers
    out = eng.map(
        draw_nrmse,
        list(enumerate(plants)),
        observers,
        seed,
        duration_s,
        base,
        desc="robustness",
        unit="plants",
    )
    return DrawStudy(
        [o.method for o in observers],
        plants,
        np.array(out, dtype=float).reshape(draws, len(observers)),
        seed,
        base.name if base is not None else "ISO C, u switching",
        eng.name,
        workers,
        time.perf_counter() - t0,
        list(eng.notes),
    )


def plot_robustness(
    names: list[str],
    vertex: list[dict[str, Any]],
    draws: np.ndarray,
    path: Path,
    scenario: str = "ISO C, u switching",
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    bins = np.linspace(0, max(float(np.nanmax(draws)), 1e-3) * 1.05, 30)
    for j, name in enumerate(names):
        a.hist(
            draws[:, j],
            bins=bins,
            alpha=0.55,
            label=f"{name} (median {np.median(draws[:, j]):.4f})",
        )
    a.set_xlabel("force NRMSE")
    a.set_ylabel("plants")
    a.set_title(f"{len(draws)} random plants in the Table 2 box (nonlinear, {scenario})")
    a.legend()
    for j, name in enumerate(names):
        rel = vertex[j]["rms_error_n"] / vertex[j]["rms_force_n"]
        b.plot(np.sort(rel), np.linspace(0, 1, len(rel)), label=name)
    b.set_xlabel("predicted rms force error / rms force")
    b.set_ylabel("fraction of the 1024 vertices")
    b.set_title("Table 2 vertices (linearised at u = 0.1, ISO band)")
    b.legend()
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


# ----------------------------------------------------------------------------- sensitivity
@dataclass(frozen=True)
class Effect:
    """One swept effect: its values and how it changes the base scenario."""

    label: str
    unit: str
    values: Callable[[int], np.ndarray]  #: points → the swept values
    apply: Callable[[Scenario, float], Scenario]
    log_x: bool = False


def _sensors(sc: Scenario, **changes: Any) -> Scenario:
    return dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, **changes))


def _relative(name: str) -> Effect:
    r = UNCERTAINTY[name]
    return Effect(
        f"{name} (Table 2: ±{100 * r:g} %)",
        "relative change",
        lambda n: np.linspace(-r, r, max(n, 2) | 1),
        lambda sc, v: dataclasses.replace(
            sc, parameters=sc.parameters.replace(**{name: getattr(sc.parameters, name) * (1 + v)})
        ),
    )


#: The effects :func:`sensitivity` sweeps, by name.
EFFECTS: dict[str, Effect] = {
    "sprung_offset": Effect(
        "sprung accelerometer offset",
        "m/s²",
        lambda n: np.linspace(-0.3, 0.3, max(n, 2) | 1),
        lambda sc, v: _sensors(sc, offset_mps2=(v, 0.0)),
    ),
    "unsprung_offset": Effect(
        "unsprung accelerometer offset",
        "m/s²",
        lambda n: np.linspace(-0.3, 0.3, max(n, 2) | 1),
        lambda sc, v: _sensors(sc, offset_mps2=(0.0, v)),
    ),
    "cutoff": Effect(
        "sensor cut-off (first-order low-pass, both axes)",
        "Hz",
        lambda n: np.geomspace(50.0, 1000.0, max(n, 2)),
        lambda sc, v: _sensors(sc, cutoff_hz=(v, v), order=(1, 1)),
        log_x=True,
    ),
    "sensor_delay": Effect(
        "sensor delay (both axes)",
        "ms",
        lambda n: np.linspace(0.0, 5.0, max(n, 2)),
        lambda sc, v: _sensors(sc, delay_s=(v * 1e-3, v * 1e-3)),
    ),
    "actuator_delay": Effect(
        "actuator delay",
        "ms",
        lambda n: np.linspace(0.0, 20.0, max(n, 2)),
        lambda sc, v: dataclasses.replace(sc, actuator_delay_s=v * 1e-3),
    ),
    "asymmetry": Effect(
        "damper asymmetry a: c0·(1 + a) rebound, c0·(1 − a) compression",
        "a",
        lambda n: np.linspace(0.0, 0.5, max(n, 2)),
        lambda sc, v: dataclasses.replace(
            sc, damper=dataclasses.replace(sc.damper, rebound=1 + v, compression=1 - v)
        ),
    ),
    "hysteresis": Effect(
        "Dahl hysteretic force fh (δ = 1 mm)",
        "N",
        lambda n: np.linspace(0.0, 8.0, max(n, 2)),
        lambda sc, v: dataclasses.replace(
            sc, damper=dataclasses.replace(sc.damper, hysteresis="dahl", hysteresis_force_n=v)
        ),
    ),
    **{name: _relative(name) for name in TABLE2_ORDER},
}


def sensitivity_base(nominal: Parameters, duration_s: float = 6.0, seed: int = 2026) -> Scenario:
    """The scenario every sweep starts from: ISO C, u switching over [0, 1], ideal sensors."""
    return Scenario(
        name="sensitivity",
        duration_s=duration_s,
        seed=seed,
        noise_rms_mps2=0.05,
        road=Iso8608Road("C", 20.0, 0.2, seed),
        duty=DutySchedule("switching", low=0.0, high=1.0, mean_dwell_s=0.5, seed=seed),
        parameters=nominal,
        damper=DamperModel(),
    )


def sensitivity(
    observers: dict[str, ObserverFile],
    effects: list[str] | None = None,
    *,
    points: int = 5,
    duration_s: float = 6.0,
    seed: int = 2026,
) -> dict[str, Any]:
    """Force NRMSE of each observer against each effect's size, one effect at a time.

    Returns ``{"base": {...}, "effects": {name: {"label", "unit", "values", "nrmse":
    {observer: [...]}}}}``; every run is the same road, duty cycle and noise.
    """
    names = list(EFFECTS) if effects is None else effects
    unknown = [n for n in names if n not in EFFECTS]
    if unknown:
        raise ValueError(f"unknown effect {unknown[0]!r} (expected one of {', '.join(EFFECTS)})")
    nominal = next(iter(observers.values())).parameters
    base = sensitivity_base(nominal, duration_s, seed)
    cache: dict[str, dict[str, float]] = {}

    def run(sc: Scenario) -> dict[str, float]:
        key = repr(sc)
        if key not in cache:
            sim = simulate(sc)
            cache[key] = {
                k: nrmse(Observer(ob).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s)
                for k, ob in observers.items()
            }
        return cache[key]

    sweeps = [(n, v) for n in names for v in EFFECTS[n].values(points)]
    out: dict[str, Any] = {
        "base": {
            "scenario": "ISO 8608 C, u switching over [0, 1], ideal sensors",
            "duration_s": duration_s,
            "seed": seed,
            "nrmse": run(base),
        },
        "effects": {},
    }
    for n in names:
        e = EFFECTS[n]
        out["effects"][n] = {
            "label": e.label,
            "unit": e.unit,
            "log_x": e.log_x,
            "values": [],
            "nrmse": {k: [] for k in observers},
        }
    with progress_bar(total=len(sweeps), desc="sensitivity", unit="runs") as bar:
        for n, v in sweeps:
            res = run(EFFECTS[n].apply(base, float(v)))
            entry = out["effects"][n]
            entry["values"].append(float(v))
            for k, val in res.items():
                entry["nrmse"][k].append(val)
            bar.update(1)
    return out


def plot_sensitivity(result: dict[str, Any], path: Path, target: float = 0.0234) -> None:
    """One panel per effect (the Table 2 parameters together, one panel per observer)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eff = result["effects"]
    params = [n for n in eff if n in TABLE2_ORDER]
    others = [n for n in eff if n not in TABLE2_ORDER]
    observers = list(result["base"]["nrmse"])
    panels = len(others) + (len(observers) if params else 0)
    cols = 3
    rows = max(1, math.ceil(panels / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.6 * rows), squeeze=False)
    styles = ["-o", "--s", ":^", "-.v"]
    methods = result.get("observers", {})

    def label(k: str) -> str:
        return f"{k} ({methods[k]})" if methods.get(k) else k

    for ax, n in zip(axes.flat, others, strict=False):
        e = eff[n]
        for (k, ys), st in zip(e["nrmse"].items(), styles, strict=False):
            (line,) = ax.plot(e["values"], ys, st, ms=4, label=label(k))
            ax.axhline(result["base"]["nrmse"][k], color=line.get_color(), lw=0.7, alpha=0.5)
        if e["log_x"]:
            ax.set_xscale("log")
        ax.set_title(e["label"], fontsize=9)
        ax.set_xlabel(e["unit"])
    for ax, k in zip(list(axes.flat)[len(others) :], observers if params else [], strict=False):
        for n in params:
            ax.plot(np.asarray(eff[n]["values"]) * 100, eff[n]["nrmse"][k], "-o", ms=3, label=n)
        ax.set_title(f"{label(k)}: each Table 2 parameter alone", fontsize=9)
        ax.set_xlabel("change from nominal (%)")
        ax.legend(fontsize=7, ncol=2)
    for i, ax in enumerate(axes.flat):
        if i >= panels:
            ax.set_visible(False)
            continue
        ax.axhline(target, color="r", ls=":", lw=1)
        ax.set_ylabel("force NRMSE")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    if others:
        axes.flat[0].legend(fontsize=8)
    fig.suptitle(
        f"Sensitivity of the force NRMSE to each effect alone "
        f"({result['base']['scenario']}, {result['base']['duration_s']:g} s; thin lines: "
        f"no effect; red: {target})",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, path)


def analyze(
    obs: ObserverFile,
    ref: ObserverFile | None,
    out_dir: Path,
    *,
    draws: int = 20,
    road_psd: float | None = None,
    noise_rms: float = 0.05,
    sensitivity_effects: list[str] | None = None,
    sensitivity_points: int = 0,
    sensitivity_duration_s: float = 6.0,
    draw_base: Scenario | None = None,
    draw_duration_s: float | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout_s: float = 10.0,
) -> dict[str, Any]:
    """Write the plots and summary into ``out_dir``; return the summary.

    The ``draws`` random plants (:func:`draw_study`, under ``draw_base``'s effects) run on
    :func:`gateway.util.parallel.engine` (``workers``, ``scheduler``: a local dask cluster by
    default, ``workers=0`` this process); their table goes to ``draws.csv``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    if road_psd is None:
        road_psd = float(obs.design.get("road_velocity_psd", 8.1e-5))
    observers = [obs] + ([ref] if ref is not None else [])
    names = [o.method for o in observers]
    plot_frequency_responses(obs, ref, out_dir / "frequency-response.png")
    vertex = [vertex_study(o, road_psd, noise_rms) for o in observers]
    nrmse_draws = np.zeros((0, len(observers)))
    draws_info: dict[str, Any] = {"count": draws}
    if draws > 0:
        with engine(
            workers=workers, scheduler=scheduler, connect_timeout_s=connect_timeout_s
        ) as eng:
            study = draw_study(
                observers, draws, duration_s=draw_duration_s, base=draw_base, engine=eng
            )
        nrmse_draws = study.nrmse
        atomic_write_text(out_dir / "draws.csv", study.to_csv())
        plot_robustness(names, vertex, nrmse_draws, out_dir / "robustness.png", study.scenario)
        draws_info |= {
            "seed": study.seed,
            "scenario": study.scenario,
            "engine": study.engine,
            "workers": study.workers,
            "elapsed_s": study.elapsed_s,
            "notes": study.notes,
        }
    if draws:
        draws_info |= _draws_summary(names, nrmse_draws, ref is not None)
    summary: dict[str, Any] = {
        "observer": {
            "method": obs.method,
            "sha256": obs.sha256,
            "sample_rate_hz": obs.sample_rate_hz,
        },
        "design_road_velocity_psd": road_psd,
        "noise_rms_mps2": noise_rms,
        "vertices": _vertices_summary(names, vertex),
        "random_draws": draws_info,
    }
    if sensitivity_points > 0:
        summary |= _sensitivity_study(
            obs, ref, out_dir, sensitivity_effects, sensitivity_points, sensitivity_duration_s
        )
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=1) + "\n")
    atomic_write_text(out_dir / "summary.txt", format_summary(summary) + "\n")
    return summary


def _vertices_summary(names: list[str], vertex: list[dict[str, Any]]) -> dict[str, Any]:
    """Each observer's figures over the Table 2 vertices."""
    out = {}
    for name, v in zip(names, vertex, strict=True):
        rel = v["rms_error_n"] / v["rms_force_n"]
        out[name] = {
            "count": len(rel),
            "all_stable": bool(np.all(v["spectral_radius"] < 1 - 1e-9)),
            "max_spectral_radius": float(v["spectral_radius"].max()),
            "relative_rms_error_median": float(np.median(rel)),
            "relative_rms_error_max": float(rel.max()),
        }
    return out


def _draws_summary(
    names: list[str], nrmse_draws: np.ndarray, with_reference: bool
) -> dict[str, Any]:
    """Each observer's NRMSE quantiles over the random draws; with a reference, how often
    the observer does at least as well."""
    out: dict[str, Any] = {}
    for j, name in enumerate(names):
        col = nrmse_draws[:, j]
        out[name] = {
            "nrmse_median": float(np.median(col)),
            "nrmse_p90": float(np.percentile(col, 90)),
            "nrmse_max": float(col.max()),
        }
    if with_reference:
        out["fraction_better_than_reference"] = float(
            np.mean(nrmse_draws[:, 0] <= nrmse_draws[:, 1])
        )
    return out


def _sensitivity_study(
    obs: ObserverFile,
    ref: ObserverFile | None,
    out_dir: Path,
    effects: list[str] | None,
    points: int,
    duration_s: float,
) -> dict[str, Any]:
    """The one-at-a-time sensitivity study, written to ``sensitivity.json`` and plotted;
    its ranges for the summary."""
    sens = sensitivity(
        {"observer": obs, **({"reference": ref} if ref is not None else {})},
        effects,
        points=points,
        duration_s=duration_s,
    )
    sens["observers"] = {"observer": obs.method, "reference": ref.method if ref else None}
    atomic_write_text(out_dir / "sensitivity.json", json.dumps(sens, indent=1) + "\n")
    plot_sensitivity(sens, out_dir / "sensitivity.png")
    return {
        "sensitivity": {
            n: {k: {"min": min(v), "max": max(v)} for k, v in e["nrmse"].items()}
            | {"range": [min(e["values"]), max(e["values"])], "unit": e["unit"]}
            for n, e in sens["effects"].items()
        },
        "sensitivity_base": sens["base"]["nrmse"],
    }


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"observer {s['observer']['method']} at {s['observer']['sample_rate_hz']:g} Hz "
        f"({s['observer']['sha256'][:12]})"
    ]
    for name, v in s["vertices"].items():
        lines.append(
            f"  {name:10s} {v['count']} Table 2 vertices: "
            f"{'all stable' if v['all_stable'] else 'a marginal or unstable mode'} "
            f"(max spectral radius {v['max_spectral_radius']:.6f}); predicted rms force "
            f"error / rms force: median {v['relative_rms_error_median']:.4f}, "
            f"worst {v['relative_rms_error_max']:.4f}"
        )
    d = s["random_draws"]
    for name, v in d.items():
        if isinstance(v, dict):
            lines.append(
                f"  {name:10s} {d['count']} random plants: NRMSE median "
                f"{v['nrmse_median']:.4f}, p90 {v['nrmse_p90']:.4f}, max {v['nrmse_max']:.4f}"
            )
    if "fraction_better_than_reference" in d:
        lines.append(
            f"  better than the reference on {100 * d['fraction_better_than_reference']:.0f} % "
            "of the random plants"
        )
    if "engine" in d:
        lines.append(
            f"  random plants under {d['scenario']} (seed {d['seed']}): "
            + (
                "in this process"
                if d["engine"] == "in-process"
                else f"on {d['engine']}, {d['workers']} worker(s)"
            )
            + f", {d['elapsed_s']:.1f} s"
        )
    if "sensitivity" in s:
        base = s["sensitivity_base"]
        lines.append(
            "  sensitivity, force NRMSE over each sweep (no effect: "
            + ", ".join(f"{k} {v:.4f}" for k, v in base.items())
            + "):"
        )
        for n, e in s["sensitivity"].items():
            lo, hi = e["range"]
            figs = "; ".join(f"{k} {e[k]['min']:.4f} … {e[k]['max']:.4f}" for k in base)
            lines.append(f"    {n:16s} {lo:g} … {hi:g} {e['unit']}: {figs}")
    return "\n".join(lines)
