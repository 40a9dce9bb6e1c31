"""Figures of a mission run, as the paper draws them: trajectories with the formation at
intervals, formation errors over time, linear and angular velocities per robot."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from p3dx.control.mission import Mission, RunRecord

if TYPE_CHECKING:
    from matplotlib.figure import Figure

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def plot_run(mission: Mission | None, rec: RunRecord, names: Sequence[str],
             path: str | Path, *, snapshots: int = 8, title: str | None = None) -> None:
    """Write a PNG of the run to ``path`` (see `figure_run`)."""
    fig = figure_run(mission, rec, names, snapshots=snapshots, title=title)
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_run(mission: Mission | None, rec: RunRecord, names: Sequence[str], *,
               snapshots: int = 8, title: str | None = None) -> Figure:
    """The run's figure. The reference is the mission's (or, from a log, the leader's desired
    place, which is the reference point); the title is the mission's name (``title``, else
    ``mission.name``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 8.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=(1.25, 1))
    ax_xy = fig.add_subplot(grid[:, 0])
    ax_err = fig.add_subplot(grid[0, 1])
    ax_u = fig.add_subplot(grid[1, 1], sharex=ax_err)
    ax_w = fig.add_subplot(grid[2, 1], sharex=ax_err)

    t = rec.t
    ref_xy = None
    if mission is not None:
        ref = mission.reference.sample(t)
        ref_xy = (ref.x, ref.y)
    elif len(rec.xi_d):
        ref_xy = (rec.xi_d[:, 0, 0], rec.xi_d[:, 0, 1])
    if ref_xy is not None:
        # Drawn over the robots (zorder): the leader tracks it within millimetres, so under
        # its trace the dashed line would be hidden though it is in the legend.
        ax_xy.plot(*ref_xy, color="k", lw=1.0, ls=(0, (4, 3)), zorder=4, label="reference")
    for i, name in enumerate(names):
        c = COLORS[i % len(COLORS)]
        ax_xy.plot(rec.xy[:, i, 0], rec.xy[:, i, 1], color=c, lw=1.2, label=name)
        first = np.flatnonzero(np.isfinite(rec.xy[:, i, 0]))[:1]  # where it starts
        ax_xy.plot(rec.xy[first, i, 0], rec.xy[first, i, 1], "o", color=c, ms=4)
    # The formation at intervals: actual polygon (solid) and desired places (dashed grey).
    # (Among the steps where every robot has a position: a log may have gaps.)
    steps = np.flatnonzero(np.all(np.isfinite(rec.xy), axis=(1, 2)))
    for k in steps[np.linspace(0, len(steps) - 1, snapshots).astype(int)] if len(steps) else []:
        pts = rec.xy[k]
        ax_xy.plot(*np.vstack([pts, pts[:1]]).T, color="k", lw=0.6, alpha=0.6)
        des = rec.xi_d[k]
        ax_xy.plot(*np.vstack([des, des[:1]]).T, color="0.5", lw=0.6, ls=":")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    if title is None:
        title = mission.name if mission is not None else "run"
    every = np.nanmax(t) / max(1, snapshots - 1)
    ax_xy.set_title(f"{title}: trajectories, formation every {every:.0f} s")
    ax_xy.legend(loc="best", fontsize=8)
    ax_xy.grid(alpha=0.3)

    err = np.hypot(*(rec.xy - rec.xi_d).transpose(2, 0, 1)) * 1000
    for i, name in enumerate(names):
        c = COLORS[i % len(COLORS)]
        ax_err.plot(t, err[:, i], color=c, lw=1.0, label=name)
        ax_u.plot(t, rec.u[:, i], color=c, lw=1.0)
        ax_w.plot(t, np.degrees(rec.w[:, i]), color=c, lw=1.0)
    ax_err.set_yscale("symlog", linthresh=10)
    ax_err.set_ylabel("position error (mm)")
    ax_err.set_title("error against the desired place")
    ax_err.legend(fontsize=8)
    ax_u.set_ylabel("u (m/s)")
    ax_w.set_ylabel("omega (deg/s)")
    ax_w.set_xlabel("t (s)")
    for ax in (ax_err, ax_u, ax_w):
        ax.grid(alpha=0.3)
    return fig
