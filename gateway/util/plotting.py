"""Plots a person looks at: estimated against true force (the paper's Fig. 5/6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import DamperGatewayError
from gateway.util.deps import require
from gateway.util.fsutil import atomic_output, check_output_path


def _pyplot(what: str = "a plot") -> Any:
    """matplotlib's pyplot on the Agg backend; :class:`DependencyError` naming ``what``
    needs it, and how to install it, where matplotlib is not installed."""
    require(what, "plot", "matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_force(
    path: str | Path,
    time_s: np.ndarray,
    force_n: np.ndarray,
    duty_cycle: np.ndarray,
    true_force_n: np.ndarray | None = None,
    title: str = "Damper force estimation",
    nrmse: float | None = None,
    zoom_s: float = 1.0,
) -> Path:
    """Estimated (and true) force: the whole run, a ``zoom_s`` window where the force
    swings most, the error, and the duty cycle. Written atomically."""
    plt = _pyplot()
    path = Path(path)
    ref = true_force_n if true_force_n is not None else force_n
    rows = 4 if true_force_n is not None else 3
    fig, axes = plt.subplots(
        rows, 1, figsize=(11, 10), gridspec_kw={"height_ratios": [2.2, 2.2, 1.2, 0.9][:rows]}
    )
    # the window: centred on the largest |F| after the initial transient
    after = time_s >= time_s[0] + 0.5
    centre = time_s[after][int(np.argmax(np.abs(ref[after])))] if after.any() else time_s[0]
    lo = max(time_s[0], min(centre - zoom_s / 2, time_s[-1] - zoom_s))
    win = (time_s >= lo) & (time_s <= lo + zoom_s)
    for ax, sel in ((axes[0], slice(None)), (axes[1], win)):
        if true_force_n is not None:
            ax.plot(time_s[sel], true_force_n[sel], color="0.15", lw=1.3, label="true force")
        ax.plot(
            time_s[sel], force_n[sel], color="tab:red", lw=0.9, label="estimated force", alpha=0.9
        )
        ax.set_ylabel("force (N)")
        ax.grid(alpha=0.3)
    axes[0].axvspan(time_s[win][0], time_s[win][-1], color="tab:orange", alpha=0.15)
    axes[0].legend(loc="upper right")
    axes[0].set_title(title + (f"  —  force NRMSE {nrmse:.4f}" if nrmse is not None else ""))
    axes[1].set_title(f"zoom: {zoom_s:g} s around the largest force", fontsize=10)
    k = 2
    if true_force_n is not None:
        axes[k].plot(time_s, force_n - true_force_n, color="tab:purple", lw=0.6)
        axes[k].set_ylabel("error (N)")
        axes[k].grid(alpha=0.3)
        k += 1
    axes[k].plot(time_s, duty_cycle, color="tab:blue", lw=1.0)
    axes[k].set_ylabel("duty cycle u")
    axes[k].set_ylim(-0.05, 1.05)
    axes[k].set_xlabel("time (s)")
    axes[k].grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


def check_plot_path(
    path: str | Path, *, inputs: tuple[str | Path | None, ...] = (), what: str = "--plot"
) -> Path:
    """Check, before any work, that a plot can be drawn and written to ``path``."""
    _pyplot(what)
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in ("png", "svg", "pdf"):
        raise DamperGatewayError(f"{path}: a plot is written as .png, .svg or .pdf")
    return check_output_path(path, DamperGatewayError, "plot", inputs=inputs)


def save_figure(fig: Any, path: str | Path) -> Path:
    """Save through an exclusive temporary file and a rename, then close the figure."""
    import matplotlib.pyplot as plt

    path = Path(path)
    try:
        with atomic_output(path, "wb") as fh:
            fig.savefig(fh, dpi=100, format=path.suffix.lstrip(".").lower() or "png")
    except OSError as err:
        raise DamperGatewayError(f"{path}: cannot write plot: {err.strerror}") from None
    finally:
        plt.close(fig)
    return path


#: where each corner goes in the 2×2 figure: front on top, left on the left (seen from above)
CORNER_GRID = {"FL": (0, 0), "FR": (0, 1), "RL": (1, 0), "RR": (1, 1)}


def plot_corners(
    path: str | Path,
    time_s: np.ndarray,
    corners: dict[str, tuple[np.ndarray, np.ndarray, float]],
    title: str = "Damper force, four corners",
    window_s: float = 2.0,
    road_m: dict[str, np.ndarray] | None = None,
) -> Path:
    """A 2×2 figure, one panel per corner placed as on the vehicle: true and estimated force
    over the same ``window_s`` window in every panel (so the rear's lag on the front shows),
    each with its NRMSE; the title says which span of the run that is. ``corners``:
    corner → (estimated, true, NRMSE); ``road_m``: each corner's road displacement, drawn
    faintly on a right-hand axis. Written atomically."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(13, 8), sharex=True, squeeze=False)
    lo = time_s[0] + min(1.0, 0.25 * (time_s[-1] - time_s[0]))
    for corner, (row, col) in CORNER_GRID.items():
        ax = axes[row][col]
        if corner not in corners:
            ax.set_visible(False)
            continue
        est, true, err = corners[corner]
        n = min(len(time_s), len(est), len(true))
        t = time_s[:n]
        win = (t >= lo) & (t <= lo + window_s)
        ax.plot(t[win], true[:n][win], color="0.15", lw=1.3, label="true force")
        ax.plot(t[win], est[:n][win], color="tab:red", lw=0.9, alpha=0.9, label="estimated force")
        ax.set_title(f"{corner}  —  force NRMSE {err:.4f}", fontsize=11)
        if road_m is not None and corner in road_m:
            road = road_m[corner][:n]
            rax = ax.twinx()
            rax.plot(t[win], 1e3 * road[win], color="tab:green", lw=0.8, alpha=0.45)
            rax.set_ylabel("road (mm)", color="tab:green", fontsize=9)
            ax.set_zorder(rax.get_zorder() + 1)
            ax.patch.set_visible(False)
        ax.grid(alpha=0.3)
        if col == 0:
            ax.set_ylabel("force (N)")
        if row == 1:
            ax.set_xlabel("time (s)")
    axes[0][0].legend(loc="upper right", fontsize=9)
    fig.suptitle(f"{title}  —  {span_text(time_s, lo, window_s)}")
    fig.tight_layout()
    return save_figure(fig, path)


def span_text(time_s: np.ndarray, lo: float, window_s: float) -> str:
    """The span a window shows, of the run's: ``"1 – 3 s of 15 s"``."""
    hi = min(lo + window_s, float(time_s[-1]))
    return f"{lo:.3g} – {hi:.3g} s of {float(time_s[-1] - time_s[0]):.3g} s"


def plot_damper(
    path: str | Path,
    time_s: np.ndarray,
    velocity_mps: np.ndarray,
    force_n: np.ndarray,
    fitted: dict[str, tuple[np.ndarray, float]],
    split_s: float,
    title: str = "Damper identification",
    window_s: float = 1.0,
    loop_s: float = 0.3,
) -> Path:
    """Measured against fitted force: force against velocity over the first ``loop_s`` of
    a ``window_s`` of the validation part (the loops) and force against time there.
    ``fitted``: model → (force, validation NRMSE). Written atomically."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1, 1.6]})
    lo = max(split_s, min(time_s[-1] - window_s, split_s + 0.1 * (time_s[-1] - split_s)))
    win = (time_s >= lo) & (time_s <= lo + window_s)
    loop = (time_s >= lo) & (time_s <= lo + loop_s)
    colors = ("tab:red", "tab:blue", "tab:green", "tab:purple")
    axes[0].plot(velocity_mps[loop], force_n[loop], color="0.15", lw=1.0, label="measured")
    axes[1].plot(time_s[win], force_n[win], color="0.15", lw=1.3, label="measured")
    for (name, (force, err)), color in zip(fitted.items(), colors, strict=False):
        label = f"{name} (validation NRMSE {err:.4f})"
        axes[0].plot(velocity_mps[loop], force[loop], color=color, lw=0.8, alpha=0.85)
        axes[1].plot(time_s[win], force[win], color=color, lw=0.9, alpha=0.85, label=label)
    axes[0].set_xlabel("deflection velocity (m/s)")
    axes[0].set_ylabel("force (N)")
    axes[0].set_title(f"force against velocity: {loop_s:g} s", fontsize=10)
    axes[1].set_xlabel("time (s)")
    axes[1].set_title(f"force against time: {window_s:g} s of the validation part", fontsize=10)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[1].legend(loc="upper right", fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)
