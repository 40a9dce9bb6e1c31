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


def steady_mask(mission: Mission, t: FloatArray, moving: NDArray[np.bool_],
                events: Sequence[float] | None = None) -> NDArray[np.bool_]:
    """Steady state: reference moving, from min(15 s, first event - 7 s) on, leaving out the
    10 s after each formation change or reference stop/start (``events``: mission.events())."""
    if events is None:
        events = mission.events()
    first = min([15.0] + [e - 7.0 for e in events])
    mask = moving & (t >= first)
    for e in events:
        mask &= ~((t >= e) & (t < e + 10.0))
    return mask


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
    """The figures of a run (mm, degrees, s), overall and per robot."""
    err = rec.xy - rec.xi_d  # (K, N, 2)
    norm = np.hypot(err[..., 0], err[..., 1])
    events = mission.events()
    ss = steady_mask(mission, rec.t, rec.moving, events)
    if not ss.any():
        # A run too short for the steady window (a test, --duration): its second half.
        ss = rec.moving & (rec.t >= rec.t[-1] / 2)
    ez = F.formation_error(rec.z, rec.zd)  # (K, N, 2), alpha rows wrapped

    first_event = events[0] if events else float(rec.t[-1]) + 1.0

    def converge(i: int) -> float | None:
        window = rec.t < first_event
        bad = np.nonzero(window & (norm[:, i] > 0.05))[0]
        if not window.any():
            return None
        if len(bad) == 0:
            return 0.0
        last = bad[-1]
        if last + 1 >= len(rec.t) or not window[last + 1]:
            return None
        return float(rec.t[last + 1])

    holds = [(a, b) for a, b in _hold_blocks(rec.moving) if b - a >= 5 and a > 0]
    per_robot: dict[str, Any] = {}
    for i, name in enumerate(names):
        r: dict[str, Any] = {}
        if ss.any():
            r["ss_max_mm"] = float(np.max(np.abs(err[ss, i, :])) * 1000)
            r["rms_mm"] = float(np.sqrt(np.mean(norm[ss, i] ** 2)) * 1000)
            if i > 0:
                r["ss_alpha_max_deg"] = float(np.degrees(np.max(np.abs(ez[ss, i, 0]))))
                r["ss_l_max_mm"] = float(np.max(np.abs(ez[ss, i, 1])) * 1000)
        if holds:
            # Error at the end of each stop, once the robots have settled.
            r["hold_max_mm"] = float(max(norm[b - 1, i] for _, b in holds) * 1000)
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

    return {
        "mission": mission.name,
        "ss_max_mm": worst("ss_max_mm"),
        "rms_mm": worst("rms_mm"),
        "hold_max_mm": worst("hold_max_mm"),
        "final_heading_error_deg": worst("final_heading_error_deg"),
        "t_converge_s": worst("t_converge_s"),
        "paper_error_mm": mission.paper_error_mm,
        "robots": per_robot,
    }
