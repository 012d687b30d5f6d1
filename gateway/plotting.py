"""Plots a person looks at: estimated against true force (the paper's Fig. 5/6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gateway.errors import DamperGatewayError
from gateway.fsutil import atomic_output, check_output_path


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise DamperGatewayError("plots need matplotlib: "
                                 "pip install 'damper-gateway[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_force(path: str | Path, time_s: np.ndarray, force_n: np.ndarray,
               duty_cycle: np.ndarray, true_force_n: np.ndarray | None = None,
               title: str = "Damper force estimation", nrmse: float | None = None,
               zoom_s: float = 1.0) -> Path:
    """Estimated (and true) force: the whole run, a ``zoom_s`` window where the force
    swings most, the error, and the duty cycle. Written atomically."""
    plt = _pyplot()
    path = Path(path)
    ref = true_force_n if true_force_n is not None else force_n
    rows = 4 if true_force_n is not None else 3
    fig, axes = plt.subplots(rows, 1, figsize=(11, 10),
                             gridspec_kw={"height_ratios": [2.2, 2.2, 1.2, 0.9][:rows]})
    # the window: centred on the largest |F| after the initial transient
    after = time_s >= time_s[0] + 0.5
    centre = time_s[after][int(np.argmax(np.abs(ref[after])))] if after.any() else time_s[0]
    lo = max(time_s[0], min(centre - zoom_s / 2, time_s[-1] - zoom_s))
    win = (time_s >= lo) & (time_s <= lo + zoom_s)
    for ax, sel in ((axes[0], slice(None)), (axes[1], win)):
        if true_force_n is not None:
            ax.plot(time_s[sel], true_force_n[sel], color="0.15", lw=1.3, label="true force")
        ax.plot(time_s[sel], force_n[sel], color="tab:red", lw=0.9, label="estimated force",
                alpha=0.9)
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


def check_plot_path(path: str | Path, *, inputs: tuple[str | Path | None, ...] = ()) -> Path:
    """Check, before any work, that a plot can be drawn and written to ``path``."""
    _pyplot()
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in ("png", "svg", "pdf"):
        raise DamperGatewayError(f"{path}: a plot is written as .png, .svg or .pdf")
    return check_output_path(path, DamperGatewayError, "plot", inputs=inputs)


def save_figure(fig, path: str | Path) -> Path:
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
