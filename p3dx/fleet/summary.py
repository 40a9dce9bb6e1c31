"""A fleet mission's figures from the states its robots published: the per-robot figures of
``p3dx run`` (steady-state max, rms, hold, heading …), computed by the same function,
`p3dx.control.mission.mission_metrics`. Pure; memory bounded by the mission's samples."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from p3dx.control import formation as F
from p3dx.control.mission import Mission, MissionController, RunRecord, mission_metrics

# columns of a trace row: mission time of the SIP, offset-point state, command
_T, _X, _Y, _PSI, _U, _W, _UC, _WC = range(8)


class MissionTrace:
    """Each robot's published state at each sample k of one mission (NaN: not received).

    Preallocated: (samples, robots, 8) floats, 2.3 MB per robot for 3600 s at T0 = 0.1 s."""

    def __init__(self, mission: Mission, names: Sequence[str]) -> None:
        self.mission = mission
        self.names = list(names)
        self.samples = int(round(mission.duration_s / mission.t0_s))
        self.rows = np.full((self.samples, len(self.names), 8), np.nan)

    def add(self, robot: str, k: int | None, t_s: float | None, state: Sequence[float],
            cmd: Sequence[float]) -> bool:
        """One state of ``robot`` at sample ``k``; False if it does not belong here."""
        if robot not in self.names or k is None or t_s is None or not 0 <= k < self.samples:
            return False
        self.rows[k, self.names.index(robot)] = (t_s, *state[:5], *cmd[:2])
        return True

    def complete(self) -> np.ndarray:
        """The samples every robot reported, in order."""
        return np.nonzero(~np.isnan(self.rows[:, :, _T]).any(axis=1))[0]

    def record(self) -> RunRecord | None:
        """The mission as `p3dx run` records it, over the samples every robot reported."""
        ks = self.complete()
        if len(ks) < 2:
            return None
        m = self.mission
        n = len(self.names)
        rows = self.rows[ks]
        t = ks * m.t0_s
        ctl = MissionController(m, np.zeros((n, 6)), np.full(n, 0.2), np.ones(n), np.ones(n))
        xi_d = np.empty((len(ks), n, 2))
        zd = np.empty((len(ks), n, 2))
        for j in range(len(ks)):
            leader_psi = float(rows[j, 0, _PSI])
            zd[j] = ctl.desired(float(t[j]), leader_psi)
            # each robot against the reference at its own SIP's mission time (their SIPs are
            # not in phase)
            for i in range(n):
                xi_d[j, i] = F.phi_inv(ctl.desired(float(rows[j, i, _T]), leader_psi))[i]
        xy = rows[:, :, [_X, _Y]]
        ref = m.reference.sample(t)
        return RunRecord(
            t=t, xy=xy, psi=rows[:, :, _PSI], xi_d=xi_d,
            z=F.phi(xy), zd=zd,
            u=rows[:, :, _U], w=rows[:, :, _W], uc=rows[:, :, _UC], wc=rows[:, :, _WC],
            moving=np.asarray(ref.moving, bool), ref_psi=np.asarray(ref.psi, float))

    def metrics(self) -> dict[str, Any] | None:
        rec = self.record()
        return None if rec is None else mission_metrics(self.mission, rec, self.names)
