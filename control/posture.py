"""Bringing a robot to a final pose (x, y, psi): turn, drive, turn on the axle centre.

The controllers of the paper steer the offset point ``a`` ahead of the axle, which cannot
turn on the spot: turning in place moves it by ``a*sin(dpsi)`` (0.14 m for 45 deg at a =
0.2 m). A fixed point with a final heading (experiment 1 at 17 s, the corners of the
right-angle experiment) therefore needs a manoeuvre. :class:`PostureController` works on
the axle centre, which a pure rotation leaves in place:

1. ``TURN``: turn on the spot towards the axle's target (or away from it, to drive
   backwards, if that is the shorter turn);
2. ``DRIVE``: drive to it, steering at the target's bearing on the way;
3. ``ALIGN``: turn on the spot to the final heading, the shorter way round;
4. ``BACK`` (via the goal only): drive straight, backwards, by ``a`` to the axle goal;
5. ``DONE``: hold the pose: the axle on its goal along the heading, and the heading (the
   wheels' noise and the firmware's ramps would let it drift while the reference stays).

The goal is given for the offset point (the leader's reference is the offset point); the
axle goal is ``goal_xy - a*(cos psi_f, sin psi_f)``, so that once the axle is there with
heading psi_f the offset point is on the goal.

Two plans, the quicker chosen at the first step (turns at ``w_max``, drives at ``v_max``):
*direct*, the axle's target is the axle goal; *via the goal*, the axle drives to the offset
goal itself, turns there and backs off by ``a``. At a corner (the robot on its goal, a new
heading) the direct plan turns 180 deg whatever the corner's angle (it first turns away from
the new heading, to the chord's bearing), the plan via the goal turns only the corner's angle.

It outputs desired body velocities ``(ud, wd)`` every sample, to be turned into commands
by :func:`p3dx.control.dynamic.dynamic_control` like the formation controller's. Pure: no
clock, no I/O; the only state is the phase of each robot. Vectorised over N robots.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .model import wrap_angle

FloatArray = NDArray[np.float64]


#: The leader's manoeuvre to a pose at a stop (control/posture.py, via the goal: drive on by a,
#: turn, back off by a, each ending on a proportional approach) takes about this long (s) plus
#: POSTURE_TURN_FACTOR times the turn at the rate bound at T0 = 0.1 s; measured from 2 to
#: 180 degrees with the plant of eq. (1), theta 20 % off and the feedforward law's 70 deg/s:
#: 4.3-7.7 s. The emulator's latency and wheel noise add to that (found by the generalisation
#: test: a 60 deg corner in a 5.9 s stop, 5.7 s by the earlier 4.5 s base, ended 67 mm off
#: with --robust). The manoeuvre's gains are per sample (control/mission_control.py), so at a
#: longer period it takes proportionally longer: measured with --robust at 0.2 s, 6.6-13.4 s
#: (2, 10, 90 deg; the rule 10.4-13.6), at 0.3 s 11.5-22.3 s (2-180 deg; the rule 15.2-25.8).
POSTURE_BASE_S = 5.0
POSTURE_TURN_FACTOR = 1.4
#: The period the manoeuvre's times were measured at (s), and the longest at which it settles
#: within the hold targets with --robust's sample of latency: at 0.4 s it took 24-36 s, at
#: 0.5 s it did not settle in 40 s (measured). Above it a stop that needs the manoeuvre is
#: refused.
POSTURE_T0_S = 0.1
POSTURE_T0_MAX_S = 0.3
#: A heading change this small (rad) needs no manoeuvre: the leader only stops
#: (control/mission_control.py, ARRIVAL_HEADING_TOL_RAD = 2 deg, the hold's target), here with
#: 0.1 deg to spare for the plan's heading against the robot's.
POSTURE_TOLERANCE_RAD = math.radians(1.9)
#: Without a heading change the robots only stop, the firmware ramping their speeds down: a
#: stop from 0.31 m/s left the followers 65 mm past their places after 0.3 s, 4.9 mm after
#: 1.1 s, under 2 mm after 1.3 s (measured; found by the generalisation test: a 0.9 s stop
#: at the end of a mission, 21 mm). The formation law's gains are per sample, so this scales
#: with the period as well (0.3 s: 2.2 s, 0.5 s: 4.5 s; measured from 0.3 m/s).
STOP_ONLY_S = 1.5


def manoeuvre_time(delta: float, w_max: float, t0: float = POSTURE_T0_S) -> float:
    """Seconds the manoeuvre takes to turn the leader's heading by ``delta`` (rad) at a stop,
    its point back on the goal, turning at ``w_max`` (rad/s), at the control period ``t0``
    (s): infinite above POSTURE_T0_MAX_S, where it does not settle."""
    if t0 > POSTURE_T0_MAX_S + 1e-9:
        return math.inf
    scale = max(1.0, t0 / POSTURE_T0_S)
    return (POSTURE_BASE_S + POSTURE_TURN_FACTOR * abs(delta) / w_max) * scale


def posture_time(delta: float, w_max: float, t0: float = POSTURE_T0_S) -> float:
    """Seconds the leader needs at a stop to end it on the stop's pose, arriving ``delta``
    (rad) off its heading: within POSTURE_TOLERANCE_RAD only the stop itself (the hold's
    heading target is met without turning), else :func:`manoeuvre_time`."""
    if abs(delta) <= POSTURE_TOLERANCE_RAD:
        return STOP_ONLY_S * max(1.0, t0 / POSTURE_T0_S)
    return manoeuvre_time(delta, w_max, t0)


class Phase(enum.IntEnum):
    TURN = 0
    DRIVE = 1
    ALIGN = 2
    BACK = 3
    DONE = 4


class PostureCommand(NamedTuple):
    """Desired velocities and the phase, arrays of shape ``(N,)`` (or scalars for one robot)."""

    ud: FloatArray
    wd: FloatArray
    phase: NDArray[np.int_]
    done: NDArray[np.bool_]


class PostureController:
    """Turn-drive-turn to a final pose of the offset point.

    ``goal``: ``(3,)`` or ``(N, 3)`` offset-point goal ``(x, y, psi_f)``; ``a``: float or
    ``(N,)``. Limits ``v_max`` (m/s), ``w_max`` (rad/s) apply to the desired velocities;
    ``k_pos`` (1/s) and ``k_psi`` (1/s) are the proportional gains on the axle distance and
    the heading error. The manoeuvre ends when the axle is within ``pos_tol`` of its goal
    along the heading and the heading within ``psi_tol``, with the robot nearly still.
    If the axle drifts more than ``3*pos_tol`` from its target while aligning, it starts over
    (the direct plan, from where it is). The gains are as high as one sample of command latency
    and a plant 20 % off allow without overshoot (the loop ψ(k+1) = ψ(k) + T0·k·e(k−1) is well
    damped up to k·T0 ≈ 0.25).
    """

    def __init__(
        self,
        goal: ArrayLike,
        a: ArrayLike,
        *,
        v_max: float = 0.3,
        w_max: float = 1.0,
        k_pos: float = 2.0,
        k_psi: float = 2.5,
        pos_tol: float = 0.004,
        psi_tol: float = np.deg2rad(0.5),
        allow_reverse: bool = True,
    ) -> None:
        g = np.asarray(goal, dtype=float)
        if g.shape[-1:] != (3,) or g.ndim > 2 or not np.all(np.isfinite(g)):
            raise ValueError(f"PostureController: goal must be (x, y, psi) or N of them, got {g!r}")
        for name, value in (("v_max", v_max), ("w_max", w_max), ("k_pos", k_pos),
                            ("k_psi", k_psi), ("pos_tol", pos_tol), ("psi_tol", psi_tol)):
            if not value > 0:
                raise ValueError(f"PostureController: {name} must be > 0, got {value}")
        self._single = g.ndim == 1
        self.goal = np.atleast_2d(g)
        self.a = np.asarray(a, dtype=float)
        self.v_max, self.w_max = float(v_max), float(w_max)
        self.k_pos, self.k_psi = float(k_pos), float(k_psi)
        self.pos_tol, self.psi_tol = float(pos_tol), float(psi_tol)
        self.allow_reverse = allow_reverse
        psi_f = self.goal[:, 2]
        self.axle_goal = np.stack(
            [self.goal[:, 0] - self.a * np.cos(psi_f), self.goal[:, 1] - self.a * np.sin(psi_f)],
            axis=-1,
        )
        self.phase = np.full(len(self.goal), int(Phase.TURN))
        #: per robot: the plan via the goal (None until the first step chooses)
        self.via: NDArray[np.bool_] | None = None

    def _plan_cost(self, ax: FloatArray, ay: FloatArray, psi: FloatArray,
                   tx: FloatArray, ty: FloatArray, extra: float) -> FloatArray:
        """Time (s) of turn to the target (or away, backwards), drive, turn to the final
        heading, then ``extra`` m more straight, at the limits."""
        dist = np.hypot(tx - ax, ty - ay)
        to = wrap_angle(np.arctan2(ty - ay, tx - ax) - psi)
        if self.allow_reverse:
            to = np.where(np.abs(to) > 0.5 * np.pi, wrap_angle(to + np.pi), to)
        to = np.where(dist <= self.pos_tol, 0.0, to)
        final = np.abs(wrap_angle(self.goal[:, 2] - (psi + to)))
        return (np.abs(to) + final) / self.w_max + (dist + extra) / self.v_max

    def step(self, state: ArrayLike) -> PostureCommand:
        """One sample: ``state`` ``(5,)`` or ``(N, 5)`` offset-point states -> velocities."""
        s = np.atleast_2d(np.asarray(state, dtype=float))
        psi, u, w = s[:, 2], s[:, 3], s[:, 4]
        ax = s[:, 0] - self.a * np.cos(psi)
        ay = s[:, 1] - self.a * np.sin(psi)
        if self.via is None:
            direct = self._plan_cost(ax, ay, psi, self.axle_goal[:, 0], self.axle_goal[:, 1],
                                     0.0)
            via = self._plan_cost(ax, ay, psi, self.goal[:, 0], self.goal[:, 1],
                                  float(np.max(self.a)))
            self.via = via < direct
        phase = self.phase.copy()
        # The axle's target: the offset goal (via it, until backing off) or the axle goal.
        on_goal = self.via & (phase != Phase.BACK) & (phase != Phase.DONE)
        target = np.where(on_goal[:, None], self.goal[:, :2], self.axle_goal)
        dx, dy = target[:, 0] - ax, target[:, 1] - ay
        dist = np.hypot(dx, dy)
        along = dx * np.cos(psi) + dy * np.sin(psi)
        bearing = np.arctan2(dy, dx)
        to_goal = wrap_angle(bearing - psi)
        backwards = self.allow_reverse & (np.abs(to_goal) > 0.5 * np.pi)
        steer = np.where(backwards, wrap_angle(to_goal + np.pi), to_goal)
        to_final = wrap_angle(self.goal[:, 2] - psi)
        still_v, still_w = 0.01, np.deg2rad(2.0)

        # Transitions; several may happen in one sample (e.g. already at the goal).
        turning = phase == Phase.TURN
        phase[turning & (dist <= self.pos_tol)] = Phase.ALIGN
        phase[turning & (dist > self.pos_tol) & (np.abs(steer) < np.deg2rad(3.0))
              & (np.abs(w) < 0.1)] = Phase.DRIVE
        driving = phase == Phase.DRIVE
        # Lost the line (overshoot or a push): turn again.
        phase[driving & (dist > 0.1) & (np.abs(steer) > np.deg2rad(30.0))] = Phase.TURN
        arrived = driving & (np.abs(along) <= self.pos_tol) & (np.abs(u) < still_v)
        phase[arrived] = Phase.ALIGN
        aligning = phase == Phase.ALIGN
        drifted = aligning & (dist > 3.0 * self.pos_tol)
        phase[drifted] = Phase.TURN
        self.via = self.via & ~drifted
        aligned = (aligning & (dist <= 3.0 * self.pos_tol) & (np.abs(to_final) <= self.psi_tol)
                   & (np.abs(w) < still_w) & (np.abs(u) < still_v))
        phase[aligned & self.via] = Phase.BACK
        phase[aligned & ~self.via] = Phase.DONE
        # Backing off by a along the final heading: the axle goal lies straight behind.
        bx, by = self.axle_goal[:, 0] - ax, self.axle_goal[:, 1] - ay
        back_along = bx * np.cos(psi) + by * np.sin(psi)
        back_dist = np.hypot(bx, by)
        backing = phase == Phase.BACK
        stray = backing & (np.abs(back_along) <= self.pos_tol) & (back_dist > 3.0 * self.pos_tol)
        phase[stray] = Phase.TURN  # pushed off the line: the direct plan from here
        self.via = self.via & ~stray
        phase[backing & ~stray & (np.abs(back_along) <= self.pos_tol) & (np.abs(u) < still_v)
              & (np.abs(to_final) <= self.psi_tol)] = Phase.DONE
        self.phase = phase

        ud = np.zeros(len(phase))
        wd = np.zeros(len(phase))
        turn = phase == Phase.TURN
        wd[turn] = self.k_psi * steer[turn]
        drive = phase == Phase.DRIVE
        ud[drive] = self.k_pos * along[drive]
        # Steer at the goal only while its bearing is well defined.
        far = drive & (dist > 0.05)
        wd[far] = self.k_psi * steer[far]
        align = phase == Phase.ALIGN
        wd[align] = self.k_psi * to_final[align]
        # Hold the axle on its target along the heading while turning (rotation leaves it).
        ud[align] = self.k_pos * along[align]
        back = phase == Phase.BACK
        ud[back] = self.k_pos * back_along[back]
        wd[back] = self.k_psi * to_final[back]
        hold = phase == Phase.DONE
        ud[hold] = self.k_pos * back_along[hold]
        wd[hold] = self.k_psi * to_final[hold]
        ud = np.clip(ud, -self.v_max, self.v_max)
        wd = np.clip(wd, -self.w_max, self.w_max)
        done = phase == Phase.DONE
        if self._single:
            return PostureCommand(float(ud[0]), float(wd[0]), int(phase[0]), bool(done[0]))  # type: ignore[arg-type]
        return PostureCommand(ud, wd, phase.copy(), done)
