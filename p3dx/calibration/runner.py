"""Running the excitation: SIPs in, commands out (`ExcitationRunner`, `Recentre`).

Before every segment the robot is brought back to the segment's start pose on odometry and
waits until at rest; the segment is then played open loop. `SafetyError` if the footprint
leaves the area or a return takes too long; `Marker`s say which data were held out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from p3dx.calibration.errors import SafetyError
from p3dx.calibration.plan import Plan, Segment, preliminary_theta, replan_circles
from p3dx.calibration.ramps import RampLimits
from p3dx.calibration.recording import Marker

FloatArray = NDArray[np.float64]

_DEG = math.pi / 180.0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Recentre:
    """Back to a pose (the start, or the next segment's start) on odometry: turn toward it
    (forward or backward, whichever needs less turning), drive with a proportional law, turn
    to its heading, then wait until the robot is at rest. Gains are low (the robot's lag is
    ~0.25 s plus a cycle)."""

    def __init__(self, *, pos_tol: float = 0.03, yaw_tol: float = 2.0 * _DEG,
                 u_max: float = 0.5, w_max: float = 2.0, k_pos: float = 1.8,
                 k_yaw: float = 2.0, rest_u: float = 0.02, rest_w: float = 0.08,
                 rest_cycles: int = 3) -> None:
        self.pos_tol, self.yaw_tol = pos_tol, yaw_tol
        self.u_max, self.w_max = u_max, w_max
        self.k_pos, self.k_yaw = k_pos, k_yaw
        self.rest_u, self.rest_w, self.rest_cycles = rest_u, rest_w, rest_cycles
        self.reset()

    def reset(self, goal: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.goal = goal
        self.phase = "go"
        self._rest = 0

    def _turn(self, err: float) -> float:
        w = max(-self.w_max, min(self.w_max, self.k_yaw * err))
        # at least 2 deg/s: RVEL counts whole degrees, and less would stall short of the goal
        return math.copysign(max(abs(w), 2.0 * _DEG), err)

    def step(self, x: float, y: float, yaw: float, v: float, w: float
             ) -> tuple[float, float, bool]:
        """Command for this cycle and whether the robot is back and at rest."""
        gx, gy, gyaw = self.goal
        dx, dy = gx - x, gy - y
        dist = math.hypot(dx, dy)
        if self.phase != "go" and dist > 2.5 * self.pos_tol:
            self.phase = "go"
        if self.phase == "go":
            if dist <= self.pos_tol:
                self.phase = "align"
            else:
                err = _wrap(math.atan2(dy, dx) - yaw)
                direction = 1.0
                if abs(err) > math.pi / 2:
                    err, direction = _wrap(err - math.pi), -1.0
                wc = self._turn(err)
                if abs(err) > 0.3:
                    return 0.0, wc, False
                uc = direction * min(self.k_pos * dist, self.u_max) * math.cos(err)
                return uc, wc, False
        err = _wrap(gyaw - yaw)
        if self.phase == "align":
            if abs(err) <= self.yaw_tol:
                self.phase = "settle"
                self._rest = 0
            else:
                return 0.0, self._turn(err), False
        if abs(err) > 2.0 * self.yaw_tol:
            self.phase = "align"
            return 0.0, self._turn(err), False
        self._rest = self._rest + 1 if abs(v) < self.rest_u and abs(w) < self.rest_w else 0
        return 0.0, 0.0, self._rest >= self.rest_cycles


@dataclass
class _Phase:
    kind: str
    segment: Segment | None
    name: str
    goal: tuple[float, float, float] = (0.0, 0.0, 0.0)


class ExcitationRunner:
    """The excitation as a state machine on SIPs: ``step(seq, x, y, yaw, v, w)`` gives the
    command for the cycle (or None when finished). Returns between segments; raises
    `SafetyError` if the axle centre leaves ``area.abort_half`` or a return takes longer than
    ``return_timeout_s``. ``on_marker(marker, index, count)`` is called at each phase start.

    Before the first circle segment it fits a preliminary theta to what it has seen and
    commanded so far (`preliminary_theta`) and plans the circles again for that robot
    (`replan_circles`): a robot 20 % more damped than nominal would otherwise circle at 0.7
    of the planned u*w, and a livelier one would drive its outer wheel past the speed limit.
    ``adapted_theta`` keeps the preliminary theta (None if there was none).
    """

    def __init__(self, plan: Plan, *, v_max: float, w_max: float,
                 recentre: Recentre | None = None, return_timeout_s: float = 30.0,
                 on_marker: Callable[[Marker, int, int], None] | None = None) -> None:
        self.plan = plan
        self.v_max, self.w_max = v_max, w_max
        self.recentre = recentre or Recentre()
        self.return_cycles = round(return_timeout_s / plan.dt)
        self.on_marker = on_marker
        self.phases: list[_Phase] = []
        for seg in plan.segments:
            self.phases.append(_Phase("recentre", None, f"return before {seg.name}", seg.start))
            self.phases.append(_Phase(seg.kind, seg, seg.name))
        self.phases.append(_Phase("recentre", None, "return to the start"))
        self.markers: list[Marker] = []
        self._index = -1
        self._start_seq = 0
        self.finished = False
        self.adapted_theta: FloatArray | None = None
        self._adapt_pending = any(s.circle is not None for s in plan.segments)
        self._history: dict[int, tuple[float, float, float, float]] = {}

    def _adapt(self) -> None:
        """Plan the circles again from a preliminary fit of the run so far."""
        self._adapt_pending = False
        if len(self._history) < 100:
            return
        seqs = np.array(sorted(self._history))
        rows = np.array([self._history[k] for k in seqs])
        full = np.arange(seqs[0], seqs[-1] + 1)
        v = np.interp(full, seqs, rows[:, 0])
        w = np.interp(full, seqs, rows[:, 1])
        # a command holds until the next one (a missed SIP got none)
        idx = np.searchsorted(seqs, full, side="right") - 1
        uc, wc = rows[idx, 2], rows[idx, 3]
        plan = self.plan
        limits = plan.limits or RampLimits(2.0, 2.0, 300 * _DEG, 300 * _DEG, 2.0, 300 * _DEG,
                                           plan.v_max, plan.w_max, plan.v_max, plan.w_max)
        theta = preliminary_theta(v, w, uc, wc, plan.dt, limits, plan.theta)
        if theta is None:
            return
        self.adapted_theta = theta
        for i, ph in enumerate(self.phases):
            if ph.segment is not None and ph.segment.circle is not None:
                new = replan_circles(plan, ph.segment, theta)
                if new is not None:
                    ph.segment = new
                    self.phases[i - 1].goal = new.start

    @property
    def phase(self) -> _Phase | None:
        return self.phases[self._index] if 0 <= self._index < len(self.phases) else None

    def _begin(self, index: int, seq: int) -> None:
        self._index = index
        self._start_seq = seq
        if index >= len(self.phases):
            marker = Marker(seq, "end", "end")
            self.finished = True
        else:
            ph = self.phases[index]
            marker = Marker(seq, ph.name, ph.kind)
            if ph.kind == "recentre":
                nxt = self.phases[index + 1].segment if index + 1 < len(self.phases) else None
                if self._adapt_pending and nxt is not None and nxt.circle is not None:
                    self._adapt()
                self.recentre.reset(ph.goal)
        self.markers.append(marker)
        if self.on_marker is not None:
            self.on_marker(marker, index, len(self.phases))

    def _check_area(self, x: float, y: float) -> None:
        ax, ay = self.plan.area.abort_half
        if abs(x) > ax or abs(y) > ay:
            ph = self.phase
            raise SafetyError(
                f"{ph.name if ph else 'start'}: the robot left the safe area: axle centre at "
                f"({x:+.2f}, {y:+.2f}) m, allowed "
                f"|x| <= {ax:.2f}, |y| <= {ay:.2f} m (space {self.plan.area.width_m:g}x"
                f"{self.plan.area.height_m:g} m, body radius {self.plan.area.body_radius_m:.2f} m)")

    def _clip(self, uc: float, wc: float) -> tuple[float, float]:
        return (max(-self.v_max, min(self.v_max, uc)), max(-self.w_max, min(self.w_max, wc)))

    def step(self, seq: int, x: float, y: float, yaw: float, v: float, w: float
             ) -> tuple[float, float] | None:
        if self.finished:
            return None
        self._check_area(x, y)
        if self._index < 0:
            self._begin(0, seq)
        cmd = self._command(seq, x, y, yaw, v, w)
        if cmd is not None:
            self._history[seq] = (v, w, cmd[0], cmd[1])
        return cmd

    def _command(self, seq: int, x: float, y: float, yaw: float, v: float, w: float
                 ) -> tuple[float, float] | None:
        while True:
            ph = self.phases[self._index]
            k = seq - self._start_seq
            if ph.segment is not None:
                if k < ph.segment.cycles:
                    return self._clip(float(ph.segment.uc[k]), float(ph.segment.wc[k]))
            else:
                uc, wc, done = self.recentre.step(x, y, yaw, v, w)
                if not done:
                    if k > self.return_cycles:
                        raise SafetyError(
                            f"{ph.name}: the robot did not get back to its start within "
                            f"{self.return_cycles * self.plan.dt:g} s (at ({x:+.2f}, {y:+.2f}) m, "
                            f"heading {math.degrees(yaw):+.0f} deg)")
                    return self._clip(uc, wc)
            self._begin(self._index + 1, seq)
            if self.finished:
                return None
