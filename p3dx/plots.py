"""Figures of a mission run, as the paper draws them: trajectories with the formation at
intervals, the errors over time (the whole run, and the steady state on a linear scale), linear
and angular velocities per robot. ``p3dx run --plot`` and ``p3dx plot`` draw them (extra
``plot``: matplotlib).

What a figure shows is what its labels say: the steady-state panel draws only the samples the
metrics call steady (``p3dx.control.metrics``, shaded in the whole-run panel), a run with none
says so, each stop of the reference is marked (the robots brake past the stop at their
deceleration, then come back: the transient at the end of sim-circle and sim-eight), and a
run that ended before its mission did says when.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from p3dx.control.metrics import SETTLE_START_S, STARTUP_S, steady_mask
from p3dx.control.mission import Mission, RunRecord

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["figure_run", "plot_run", "reference_moving", "steady_samples"]

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
STEADY_COLOR = "tab:green"
#: the leader's desired place (the reference point) slower than this is stopped (m/s): far
#: below any mission's speed, far above the float noise of a logged position
STOPPED_MPS = 1e-3


def reference_moving(mission: Mission | None, rec: RunRecord) -> np.ndarray:
    """Whether the reference moves at each sample: the mission's, else (a log without its
    mission) from the leader's desired place, which is the reference point."""
    t = np.asarray(rec.t, float)
    if mission is not None:
        return np.asarray(mission.reference.sample(t).moving, bool)
    if len(t) < 2 or not len(rec.xi_d):
        return np.ones(len(t), bool)
    ref = rec.xi_d[:, 0, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.hypot(*np.diff(ref, axis=0).T) / np.diff(t)
    moving = np.append(speed > STOPPED_MPS, speed[-1:] > STOPPED_MPS)
    return moving


def steady_samples(mission: Mission | None, rec: RunRecord,
                   moving: np.ndarray) -> np.ndarray:
    """The samples the metrics count as steady state. Without the mission (a log), its
    formation changes are unknown: the start-up and the settle time after each start of the
    reference are left out, as the metrics do."""
    t = np.asarray(rec.t, float)
    if mission is not None:
        return steady_mask(mission, t, moving)
    eps = 1e-9
    mask = moving & (t >= STARTUP_S - eps)
    starts = np.nonzero(moving[1:] & ~moving[:-1])[0] + 1
    for k in starts:
        mask &= ~((t >= t[k] - eps) & (t < t[k] + SETTLE_START_S - eps))
    return mask


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True."""
    out, k, n = [], 0, len(mask)
    while k < n:
        if mask[k]:
            j = k
            while j + 1 < n and mask[j + 1]:
                j += 1
            out.append((k, j))
            k = j + 1
        else:
            k += 1
    return out


def plot_run(mission: Mission | None, rec: RunRecord, names: Sequence[str],
             path: str | Path, *, snapshots: int = 8, title: str | None = None,
             duration_s: float | None = None) -> None:
    """Write a PNG of the run to ``path`` (see `figure_run`)."""
    fig = figure_run(mission, rec, names, snapshots=snapshots, title=title,
                     duration_s=duration_s)
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ended_early(rec: RunRecord, duration_s: float | None) -> float | None:
    """The mission time the run ended at, when it ended before its mission (else None)."""
    t = np.asarray(rec.t, float)
    finite = t[np.isfinite(t)]
    if duration_s is None or not len(finite):
        return None
    dt = float(np.median(np.diff(finite))) if len(finite) > 1 else 0.0
    end = float(finite[-1])
    return end if end + 1.5 * dt < duration_s else None


def figure_run(mission: Mission | None, rec: RunRecord, names: Sequence[str], *,
               snapshots: int = 8, title: str | None = None,
               duration_s: float | None = None) -> Figure:
    """The run's figure. The reference is the mission's (or, from a log, the leader's desired
    place, which is the reference point); the title is the mission's name (``title``, else
    ``mission.name``); ``duration_s``: the mission's, to say when a run ended before it (the
    mission's own by default)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 10), constrained_layout=True)
    grid = fig.add_gridspec(4, 2, width_ratios=(1.25, 1))
    ax_xy = fig.add_subplot(grid[:, 0])
    ax_err = fig.add_subplot(grid[0, 1])
    ax_ss = fig.add_subplot(grid[1, 1], sharex=ax_err)
    ax_u = fig.add_subplot(grid[2, 1], sharex=ax_err)
    ax_w = fig.add_subplot(grid[3, 1], sharex=ax_err)

    t = np.asarray(rec.t, float)
    if duration_s is None and mission is not None:
        duration_s = mission.duration_s
    ended = _ended_early(rec, duration_s)
    _trajectories(ax_xy, mission, rec, names, snapshots)
    if title is None:
        title = mission.name if mission is not None else "run"
    every = np.nanmax(t) / max(1, snapshots - 1) if len(t) else 0.0
    heading = f"{title}: trajectories, formation every {every:.0f} s"
    if ended is not None:
        heading += f"\nINTERRUPTED: ended at t = {ended:.1f} s of {duration_s:g} s"
    ax_xy.set_title(heading, color="tab:red" if ended is not None else "black")

    moving = reference_moving(mission, rec)
    steady = steady_samples(mission, rec, moving)
    err = np.hypot(*(rec.xy - rec.xi_d).transpose(2, 0, 1)) * 1000
    for i, name in enumerate(names):
        c = COLORS[i % len(COLORS)]
        ax_err.plot(t, err[:, i], color=c, lw=1.0, label=name)
        ax_ss.plot(t, np.where(steady, err[:, i], np.nan), color=c, lw=1.0)
        ax_u.plot(t, rec.u[:, i], color=c, lw=1.0)
        ax_w.plot(t, np.degrees(rec.w[:, i]), color=c, lw=1.0)
    _errors_panel(ax_err, t, err, steady, moving)
    _steady_panel(ax_ss, t, err, steady)
    ax_u.set_ylabel("u (m/s)")
    ax_w.set_ylabel("omega (deg/s)")
    ax_w.set_xlabel("t (s)")
    for ax in (ax_err, ax_ss, ax_u, ax_w):
        ax.grid(alpha=0.3)
        if ended is not None:
            ax.axvline(ended, color="tab:red", lw=1.0, ls="--")
    return fig


def _trajectories(ax: Any, mission: Mission | None, rec: RunRecord, names: Sequence[str],
                  snapshots: int) -> None:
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
        ax.plot(*ref_xy, color="k", lw=1.0, ls=(0, (4, 3)), zorder=4, label="reference")
    for i, name in enumerate(names):
        c = COLORS[i % len(COLORS)]
        ax.plot(rec.xy[:, i, 0], rec.xy[:, i, 1], color=c, lw=1.2, label=name)
        first = np.flatnonzero(np.isfinite(rec.xy[:, i, 0]))[:1]  # where it starts
        ax.plot(rec.xy[first, i, 0], rec.xy[first, i, 1], "o", color=c, ms=4)
    # The formation at intervals: actual polygon (solid) and desired places (dotted grey).
    # (Among the steps where every robot has a position: a log may have gaps.)
    steps = np.flatnonzero(np.all(np.isfinite(rec.xy), axis=(1, 2)))
    picked = steps[np.linspace(0, len(steps) - 1, snapshots).astype(int)] if len(steps) else []
    for k in picked:
        pts = rec.xy[k]
        ax.plot(*np.vstack([pts, pts[:1]]).T, color="k", lw=0.6, alpha=0.6)
        des = rec.xi_d[k]
        ax.plot(*np.vstack([des, des[:1]]).T, color="0.5", lw=0.6, ls=":")
    # their legend entries (and the start markers'): empty lines that only carry a label
    ax.plot([], [], color="k", lw=0.6, alpha=0.6, label="formation (robots)")
    ax.plot([], [], color="0.5", lw=0.6, ls=":", label="formation (desired places)")
    ax.plot([], [], "o", color="0.3", ms=4, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)


def _errors_panel(ax: Any, t: np.ndarray, err: np.ndarray, steady: np.ndarray,
                  moving: np.ndarray) -> None:
    """The whole run on a symlog scale (start-up metres to steady millimetres), the steady
    windows shaded, each stop of the reference marked with what the robots do there."""
    ax.set_yscale("symlog", linthresh=10)
    ax.set_ylabel("position error (mm)")
    ax.set_title("error against the desired place (whole run, symlog)")
    for n, (a, b) in enumerate(_runs(steady)):
        ax.axvspan(t[a], t[b], color=STEADY_COLOR, alpha=0.12, lw=0,
                   label="steady state" if n == 0 else None)
    stops = np.nonzero(moving[:-1] & ~moving[1:])[0] + 1
    for n, k in enumerate(stops):
        ax.axvline(t[k], color="0.4", lw=0.8, ls=":",
                   label="reference stops" if n == 0 else None)
        # The transient after a stop: the robots brake at their deceleration and run past
        # the stop, then come back (the leader turn-drive-turn). Said where it peaks.
        after = (t >= t[k]) & (t <= t[k] + 10.0)
        if after.any() and np.isfinite(err[after]).any():
            j = int(np.nanargmax(np.where(after[:, None], err, -np.inf)) // err.shape[1])
            peak = float(np.nanmax(err[j]))
            if peak > 5.0:
                ax.annotate(f"stop at {t[k]:.1f} s: braking past it, {peak:.0f} mm",
                            xy=(t[j], peak), xytext=(-8, -4), textcoords="offset points",
                            ha="right", va="top", fontsize=7, color="0.25")
    ax.legend(fontsize=8, loc="upper right", ncols=2)


def _steady_panel(ax: Any, t: np.ndarray, err: np.ndarray, steady: np.ndarray) -> None:
    """The steady samples only, on a linear millimetre scale: the figure the report's "ss"
    columns are of (they take |ex|, |ey|; this draws the norm)."""
    ax.set_ylabel("error (mm, linear)")
    if not steady.any():
        ax.set_title("steady state: none in this run (too short: no figure to compare)")
        ax.text(0.5, 0.5, "no steady state in this run", transform=ax.transAxes,
                ha="center", va="center", color="0.4")
        return
    top = float(np.nanmax(err[steady])) if np.isfinite(err[steady]).any() else 0.0
    ax.set_ylim(0.0, max(top * 1.15, 0.1))
    for a, b in _runs(steady):
        ax.axvspan(t[a], t[b], color=STEADY_COLOR, alpha=0.12, lw=0)
    ax.set_title(f"in steady state only (shaded): largest error norm {top:.2f} mm")
