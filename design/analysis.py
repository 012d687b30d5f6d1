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
"""

from __future__ import annotations

import itertools
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gateway.fsutil import atomic_write_text
from gateway.metrics import nrmse
from gateway.model import STATE_NAMES, UNCERTAINTY, Parameters, QuarterCar
from gateway.observer import Observer, ObserverFile
from gateway.plant import simulate
from gateway.plotting import save_figure
from gateway.scenarios import DutySchedule, Iso8608Road, Scenario



@dataclass
class ErrorSystem:
    """Augmented linear system [x; x̂⁻] from [żr, v_s, v_us] to [e (5), force error]."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    H_true: np.ndarray


def error_system(obs: ObserverFile, plant_params: Parameters | None = None,
                 theta: float = 0.0) -> ErrorSystem:
    """The linear error system of ``obs`` (n states) against the 5-state plant."""
    m = obs.matrices
    dt = obs.sample_time_s
    plant = QuarterCar(plant_params or obs.parameters)
    Ad, Bd, Ed = plant.discretize(dt)
    Ad_t = Ad + theta * Bd @ plant.Gamma
    F_t = m["F"] + theta * m["B_phi"] @ m["Gamma"]
    M, C, G, H = m["M"], m["C"], m["G"], m["H"]
    n = obs.nstates
    Pi = np.eye(5, n)                      # the model's 5 states out of the observer's n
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
        road[i] = np.abs(G[:, 0]) * 2 * math.pi * f        # żr = jω zr
        noise[i] = np.abs(G[:, 1:]).max(axis=1)
    return road, noise


def predicted_rms(sys_: ErrorSystem, road_psd: float, noise_rms: float,
                  road_band_hz: tuple[float, float] = (0.22, 200.0),
                  points: int = 600) -> tuple[float, float]:
    """Stationary rms force error and rms true force (N), integrated over frequency.

    The road velocity is white with one-sided PSD ``road_psd`` inside ``road_band_hz`` (the
    ISO 8608 band 0.011–10 cycles/m at 20 m/s); the sensor noise is white over the whole
    band to Nyquist. Integrating the spectrum, rather than solving a Lyapunov equation,
    also gives a figure for an observer with a marginal (non-decaying) mode.
    """
    nyq = 0.5 / sys_.dt
    f = np.logspace(math.log10(road_band_hz[0]), math.log10(min(road_band_hz[1], nyq * 0.999)),
                    points)
    fn = np.logspace(-2, math.log10(nyq * 0.999), points)
    n = sys_.A.shape[0]
    out = sys_.C[-1:]

    def gains(freqs: np.ndarray, cols: slice) -> np.ndarray:
        z = np.exp(2j * math.pi * freqs * sys_.dt)[:, None, None]
        X = np.linalg.solve(z * np.eye(n) - sys_.A, np.broadcast_to(sys_.B[:, cols],
                                                                     (len(freqs), n, sys_.B[:, cols].shape[1])))
        return np.abs(out @ X + sys_.D[-1:, cols]) ** 2            # (k, 1, m)

    # the discrete road input is a per-sample velocity: one-sided PSD G ↔ per-sample G / (2T)
    err_road = np.trapezoid(gains(f, slice(0, 1))[:, 0, 0], f) * road_psd
    err_noise = np.trapezoid(gains(fn, slice(1, 3))[:, 0, :].sum(axis=1), fn) * 2 * noise_rms ** 2 * sys_.dt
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
    fig.suptitle(f"Estimation-error frequency responses at {obs.sample_rate_hz:g} Hz "
                 f"(linearised at u = 0)")
    fig.tight_layout()
    save_figure(fig, path)


def _db(x: np.ndarray) -> np.ndarray:
    return 20 * np.log10(np.maximum(x, 1e-12))


def vertex_study(obs: ObserverFile, road_psd: float, noise_rms: float,
                 theta: float = 0.1) -> dict[str, np.ndarray]:
    """Every vertex of the Table 2 box: spectral radius and predicted rms force error."""
    nominal = obs.parameters
    names = list(UNCERTAINTY)
    rho, err, force = [], [], []
    for signs in itertools.product((-1.0, 1.0), repeat=len(names)):
        p = nominal.replace(**{n: getattr(nominal, n) * (1 + s * UNCERTAINTY[n])
                               for n, s in zip(names, signs)})
        es = error_system(obs, p, theta)
        rho.append(float(np.max(np.abs(np.linalg.eigvals(es.A)))))
        e, f = predicted_rms(es, road_psd, noise_rms)
        err.append(e)
        force.append(f)
    return {"spectral_radius": np.array(rho), "rms_error_n": np.array(err),
            "rms_force_n": np.array(force)}


def random_parameters(nominal: Parameters, rng: np.random.Generator) -> Parameters:
    """A draw uniform in the Table 2 box around ``nominal``."""
    return nominal.replace(**{n: getattr(nominal, n) * (1 + rng.uniform(-r, r))
                              for n, r in UNCERTAINTY.items()})


def draw_study(observers: list[ObserverFile], draws: int, seed: int = 2019,
               duration_s: float = 5.0, progress: bool = True) -> np.ndarray:
    """Force NRMSE of each observer over ``draws`` random plants (ISO C, switching u)."""
    rng = np.random.default_rng(seed)
    out = np.empty((draws, len(observers)))
    nominal = observers[0].parameters
    for i in range(draws):
        sc = Scenario(name=f"draw-{i}", duration_s=duration_s, seed=seed + i,
                      road=Iso8608Road("C", 20.0, 0.2, seed + i),
                      duty=DutySchedule("switching", seed=seed + i),
                      parameters=random_parameters(nominal, rng))
        sim = simulate(sc)
        for j, ob in enumerate(observers):
            force, _ = Observer(ob).run(sim.accel, sim.duty_cycle)
            out[i, j] = nrmse(force, sim.force_n, sim.time_s)
        if progress:
            print(f"\rrobustness: plant {i + 1}/{draws}", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    return out


def plot_robustness(names: list[str], vertex: list[dict], draws: np.ndarray, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    bins = np.linspace(0, max(float(np.nanmax(draws)), 1e-3) * 1.05, 30)
    for j, name in enumerate(names):
        a.hist(draws[:, j], bins=bins, alpha=0.55, label=f"{name} (median {np.median(draws[:, j]):.4f})")
    a.set_xlabel("force NRMSE")
    a.set_ylabel("plants")
    a.set_title(f"{len(draws)} random plants in the Table 2 box (nonlinear, ISO C, switching u)")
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


def analyze(obs: ObserverFile, ref: ObserverFile | None, out_dir: Path, *, draws: int = 20,
            road_psd: float | None = None, noise_rms: float = 0.05) -> dict:
    """Write the plots and summary into ``out_dir``; return the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if road_psd is None:
        road_psd = float(obs.design.get("road_velocity_psd", 8.1e-5))
    observers = [obs] + ([ref] if ref is not None else [])
    names = [o.method for o in observers]
    plot_frequency_responses(obs, ref, out_dir / "frequency-response.png")
    vertex = [vertex_study(o, road_psd, noise_rms) for o in observers]
    nrmse_draws = draw_study(observers, draws) if draws > 0 else np.zeros((0, len(observers)))
    if draws > 0:
        plot_robustness(names, vertex, nrmse_draws, out_dir / "robustness.png")
    summary: dict = {"observer": {"method": obs.method, "sha256": obs.sha256,
                                  "sample_rate_hz": obs.sample_rate_hz},
                     "design_road_velocity_psd": road_psd, "noise_rms_mps2": noise_rms,
                     "vertices": {}, "random_draws": {"count": draws}}
    for name, v in zip(names, vertex):
        rel = v["rms_error_n"] / v["rms_force_n"]
        summary["vertices"][name] = {
            "count": len(rel), "all_stable": bool(np.all(v["spectral_radius"] < 1 - 1e-9)),
            "max_spectral_radius": float(v["spectral_radius"].max()),
            "relative_rms_error_median": float(np.median(rel)),
            "relative_rms_error_max": float(rel.max())}
    for j, name in enumerate(names):
        if draws:
            col = nrmse_draws[:, j]
            summary["random_draws"][name] = {"nrmse_median": float(np.median(col)),
                                             "nrmse_p90": float(np.percentile(col, 90)),
                                             "nrmse_max": float(col.max())}
    if draws and ref is not None:
        summary["random_draws"]["fraction_better_than_reference"] = float(
            np.mean(nrmse_draws[:, 0] <= nrmse_draws[:, 1]))
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=1) + "\n")
    atomic_write_text(out_dir / "summary.txt", format_summary(summary) + "\n")
    return summary


def format_summary(s: dict) -> str:
    lines = [f"observer {s['observer']['method']} at {s['observer']['sample_rate_hz']:g} Hz "
             f"({s['observer']['sha256'][:12]})"]
    for name, v in s["vertices"].items():
        lines.append(f"  {name:10s} {v['count']} Table 2 vertices: "
                     f"{'all stable' if v['all_stable'] else 'a marginal or unstable mode'} "
                     f"(max spectral radius {v['max_spectral_radius']:.6f}); predicted rms force "
                     f"error / rms force: median {v['relative_rms_error_median']:.4f}, "
                     f"worst {v['relative_rms_error_max']:.4f}")
    d = s["random_draws"]
    for name, v in d.items():
        if isinstance(v, dict):
            lines.append(f"  {name:10s} {d['count']} random plants: NRMSE median "
                         f"{v['nrmse_median']:.4f}, p90 {v['nrmse_p90']:.4f}, max {v['nrmse_max']:.4f}")
    if "fraction_better_than_reference" in d:
        lines.append(f"  better than the reference on {100 * d['fraction_better_than_reference']:.0f} % "
                     "of the random plants")
    return "\n".join(lines)
