"""The figures of a run (README "Metrics"): steady state, holds, convergence.

:class:`RunRecord` is what a run produced at every control step; :func:`mission_metrics`
turns it into the figures of the paper, overall and per robot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import formation as F
from .mission_spec import Mission

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RunRecord:
    """What a run produced, sampled at every control step k."""

    t: FloatArray  # (K,)
    xy: FloatArray  # (K, N, 2) actual offset-point positions (truth if known)
    psi: FloatArray  # (K, N) actual headings
    xi_d: FloatArray  # (K, N, 2) desired positions
    z: FloatArray  # (K, N, 2) measured formation states
    zd: FloatArray  # (K, N, 2) desired formation states
    u: FloatArray  # (K, N) measured linear velocity
    w: FloatArray  # (K, N)
    uc: FloatArray  # (K, N) commands
    wc: FloatArray  # (K, N)
    moving: NDArray[np.bool_]  # (K,) reference moving at t
    ref_psi: FloatArray  # (K,)


#: The robots start far from their places: steady state starts no earlier than this (s), the
#: convergence target of a start 2.5 m off.
STARTUP_S = 15.0
#: After a formation change's blend, the samples of this long (s) are left out: the error the
#: blend left decays (measured: sim-line's blends are back under 1.5 mm within 3 s).
SETTLE_BLEND_S = 3.0
#: After the reference starts to move again, the samples of this long (s) are left out: the
#: followers stood facing round the leader (a turn at the stop swings them) and must turn to
#: the new direction of travel first (measured: exp-right-angle under 1.5 mm within 5 s).
SETTLE_START_S = 5.0
#: A robot has converged once its error stays below this (m).
CONVERGED_M = 0.05
#: A stop of the reference counts as a hold (its end measured) from this many samples.
HOLD_MIN_SAMPLES = 5


@dataclass(frozen=True)
class Window:
    """One interval of steady state: samples ``first`` to ``last`` (indices, inclusive) at
    times ``t_start_s`` to ``t_end_s``."""

    first: int
    last: int
    t_start_s: float
    t_end_s: float


def steady_mask(mission: Mission, t: FloatArray, moving: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Steady state: the reference moving, from STARTUP_S on, leaving out each transition and
    the settle time after it: a formation change from its t_s to SETTLE_BLEND_S after the end
    of its blend; the reference from its stop (it is not moving then) to SETTLE_START_S after
    it starts again."""
    t = np.asarray(t, float)
    eps = 1e-9
    mask = np.asarray(moving, bool) & (t >= STARTUP_S - eps)
    for change in mission.formation[1:]:
        end = change.t_s + change.blend_s + SETTLE_BLEND_S
        mask &= ~((t >= change.t_s - eps) & (t < end - eps))
    flips = np.nonzero(np.asarray(moving[1:]) & ~np.asarray(moving[:-1]))[0] + 1
    for k in flips:  # the reference starts to move again at t[k]
        mask &= ~((t >= t[k] - eps) & (t < t[k] + SETTLE_START_S - eps))
    return mask


def steady_windows(mission: Mission, t: FloatArray,
                   moving: NDArray[np.bool_]) -> tuple[list[Window], NDArray[np.bool_], bool]:
    """The intervals of steady state (the runs of :func:`steady_mask`), the mask, and whether
    it is the fallback: a run too short for any interval (a test, ``--duration``) is measured
    over the moving samples of its second half, as one or more intervals."""
    t = np.asarray(t, float)
    mask = steady_mask(mission, t, moving)
    fallback = not mask.any()
    if fallback:
        mask = np.asarray(moving, bool) & (t >= t[-1] / 2)
    windows = []
    k = 0
    while k < len(mask):
        if mask[k]:
            j = k
            while j + 1 < len(mask) and mask[j + 1]:
                j += 1
            windows.append(Window(k, j, float(t[k]), float(t[j])))
            k = j + 1
        else:
            k += 1
    return windows, mask, fallback


def _hold_blocks(moving: NDArray[np.bool_]) -> list[tuple[int, int]]:
    blocks = []
    k = 0
    n = len(moving)
    while k < n:
        if not moving[k]:
            j = k
            while j < n and not moving[j]:
                j += 1
            blocks.append((k, j))
            k = j
        else:
            k += 1
    return blocks


def mission_metrics(mission: Mission, rec: RunRecord, names: Sequence[str]) -> dict[str, Any]:
    """The figures of a run (mm, degrees, s), overall and per robot (README "Metrics")."""
    err = rec.xy - rec.xi_d  # (K, N, 2)
    norm = np.hypot(err[..., 0], err[..., 1])
    events = mission.events()
    windows, ss, fallback = steady_windows(mission, rec.t, rec.moving)
    ez = F.formation_error(rec.z, rec.zd)  # (K, N, 2), alpha rows wrapped
    # The largest |ex| or |ey| of each robot at each sample.
    axis_err = np.max(np.abs(err), axis=2)  # (K, N)

    first_event = events[0] if events else float(rec.t[-1]) + 1.0

    def converge(i: int) -> float | None:
        window = rec.t < first_event
        bad = np.nonzero(window & (norm[:, i] > CONVERGED_M))[0]
        if not window.any():
            return None
        if len(bad) == 0:
            return 0.0
        last = bad[-1]
        if last + 1 >= len(rec.t) or not window[last + 1]:
            return None
        return float(rec.t[last + 1])

    holds = [(a, b) for a, b in _hold_blocks(rec.moving) if b - a >= HOLD_MIN_SAMPLES and a > 0]
    per_robot: dict[str, Any] = {}
    for i, name in enumerate(names):
        r: dict[str, Any] = {}
        if ss.any():
            r["ss_max_mm"] = float(np.max(axis_err[ss, i]) * 1000)
            r["rms_mm"] = float(np.sqrt(np.mean(norm[ss, i] ** 2)) * 1000)
            if i > 0:
                r["ss_alpha_max_deg"] = float(np.degrees(np.max(np.abs(ez[ss, i, 0]))))
                r["ss_l_max_mm"] = float(np.max(np.abs(ez[ss, i, 1])) * 1000)
        if holds:
            # Error at the end of each stop, once the robots have settled.
            r["hold_max_mm"] = float(max(norm[b - 1, i] for _, b in holds) * 1000)
            if i == 0:
                # The leader's heading at the end of each stop against the reference's.
                r["hold_heading_max_deg"] = max(abs(math.degrees(math.remainder(
                    float(rec.psi[b - 1, 0] - rec.ref_psi[b - 1]), 2 * math.pi)))
                    for _, b in holds)
            last = holds[-1][1] - 1
            if i == 0 and last == len(rec.t) - 1:
                # The fixed point the mission ends at: the leader's heading there.
                r["final_heading_error_deg"] = abs(math.degrees(math.remainder(
                    float(rec.psi[last, 0] - rec.ref_psi[last]), 2 * math.pi)))
        r["t_converge_s"] = converge(i)
        per_robot[name] = r

    def worst(key: str) -> float | None:
        values = [r[key] for r in per_robot.values() if r.get(key) is not None]
        return max(values) if values else None

    intervals = []
    for w in windows:
        span = axis_err[w.first:w.last + 1]
        robot = int(np.argmax(np.max(span, axis=0)))
        intervals.append({"t_start_s": w.t_start_s, "t_end_s": w.t_end_s,
                          "ss_max_mm": float(np.max(span) * 1000), "robot": names[robot]})
    worst_interval = max(intervals, key=lambda x: x["ss_max_mm"]) if intervals else None
    return {
        "mission": mission.name,
        "ss_max_mm": worst("ss_max_mm"),
        "rms_mm": worst("rms_mm"),
        "hold_max_mm": worst("hold_max_mm"),
        "hold_heading_max_deg": worst("hold_heading_max_deg"),
        "final_heading_error_deg": worst("final_heading_error_deg"),
        "t_converge_s": worst("t_converge_s"),
        "steady_intervals": intervals,
        "worst_interval": worst_interval,
        "steady_fallback": fallback,
        "paper_error_mm": mission.paper_error_mm,
        "robots": per_robot,
    }
