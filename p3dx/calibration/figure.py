"""The figure of a calibration: measured against simulated u and ω, and the residuals, on the
fit and the held-out blocks (extra ``plot``: matplotlib)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["figure_fit", "plot_fit"]


def plot_fit(cal: Any, path: str) -> None:
    fig = figure_fit(cal)
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_fit(cal: Any) -> Any:
    """Measured vs simulated u and ω, and their residuals, fit and held-out blocks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(12, 8.5), sharex=True, constrained_layout=True)
    fit, val = cal.in_sample, cal.validation
    for n, block in enumerate((fit, val)):
        first = n == 0  # one legend entry per kind of line, not per block
        axes[0].plot(block.t, block.u, ".", color="0.3", ms=2.5,
                     label="measured" if first else None)
        axes[0].plot(block.t, block.u_sim, color="tab:blue", lw=1.0,
                     label="simulated" if first else None)
        axes[1].plot(block.t, np.degrees(block.w), ".", color="0.3", ms=2.5,
                     label="measured" if first else None)
        axes[1].plot(block.t, np.degrees(block.w_sim), color="tab:orange", lw=1.0,
                     label="simulated" if first else None)
        axes[2].plot(block.t, (block.u - block.u_sim) * 1000, color="tab:blue", lw=0.7,
                     label="u (mm/s)" if first else None)
        axes[2].plot(block.t, np.degrees(block.w - block.w_sim), color="tab:orange", lw=0.7,
                     label="ω (deg/s)" if first else None)
    for ax in axes:
        ax.legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.axvspan(val.t[0], val.t[-1], color="tab:green", alpha=0.08)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("u (m/s)")
    axes[0].set_title(
        f"{cal.robot}: measured (dots) vs simulated from the commands; held out (green): "
        f"R² u {val.r2_u:.4f}, ω {val.r2_w:.4f}")
    axes[1].set_ylabel("ω (deg/s)")
    axes[2].set_ylabel("residual (mm/s, deg/s)")
    axes[2].set_xlabel("t (s)")
    th = ", ".join(f"{v:.4g}" for v in cal.theta)
    fig.suptitle(f"θ = [{th}]", fontsize=9)
    return fig
