"""Is a mission feasible for its robots? What each robot needs along the whole mission.

Tracked perfectly, every robot's controlled point follows its desired place Φ⁻¹(zd(t)) (the
controller's own plan, :meth:`MissionController.plan`). From that path alone follow what the
robot must do: the point's speed and acceleration; the body's forward speed u and turn rate ω
(the offset point's kinematics, eq. 1: [u, a·ω] is the point's velocity in the body frame, and
the heading follows ψ̇ = ω from the direction of the place's first motion, as it does under
the controller once converged, and again from it where the reference starts after a stop);
the wheel speeds u ∓ ω·b/2; the rates of change of u and ω; and the distance between robots
(axle centres, against two robot radii). Each is compared with the robot's limits (its params
or its live CONFIG packet, and the mission's own command limits) with a margin left for the
controller to correct errors.

The leader while the reference is stopped is left out: it is then on its turn-drive-turn
manoeuvre (control/posture.py), which keeps within its own limits by construction. What the
stop must give it is time: each stop that counts as a hold (README "Metrics") must last as
long as the leader needs to reach the stop's pose from the heading it arrives with (the
manoeuvre's time at its limits, measured: :func:`posture_time`). Rates are
over one control period (forward differences: a step is the step over T0 it is);
accelerations count only while the reference moves (a stop or a start is a step the firmware
ramps at its ceiling, an event excluded from steady state).

Pure: no I/O. ``p3dx check`` (tools/check.py) and ``p3dx run`` print its verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .metrics import HOLD_MIN_SAMPLES, _hold_blocks
from .mission_control import MissionController
from .mission_spec import Mission, turn_rate_bound_dps
from .posture import POSTURE_T0_MAX_S, POSTURE_TOLERANCE_RAD, STOP_ONLY_S, posture_time  # noqa: F401

FloatArray = NDArray[np.float64]

#: The share of each speed and rate limit a reference may need: the rest is the
#: controller's, to correct errors (a command saturated by the reference alone cannot also
#: correct). Accelerations may use the whole of the firmware's ceilings: the firmware ramps
#: at them and the controller limits each command's change to them.
MARGIN = 0.9
#: The share of the forward speed limit (TransVelMax, or the mission's v_max_mps) a reference
#: may need: less than MARGIN, because a robot whose damping theta4 is 20 % above the
#: controller's model (the robust case, and a heavier robot than the calibrated one) tops out
#: at 1/1.2 = 83 % of its command limit, and must still close an error (x799's outer robot,
#: at 0.98 m/s of 1.2, stayed 50 mm behind its place for 17 s under --robust).
SPEED_MARGIN = 0.8
#: Distances between axle centres are compared to two RobotRadius (ARIA's round figure for
#: the body, 0.25 m on a P3-DX) less this (metres), so that shapes that place robots two
#: radii apart pass whatever the rounding of their blends.
DISTANCE_TOLERANCE_M = 0.01


@dataclass(frozen=True)
class RobotLimits:
    """One robot's limits, SI: command maxima (the smaller of the robot's and the mission's),
    the firmware's acceleration ceilings, the wheels' top speed, its geometry."""

    v_max: float  # m/s, forward speed u
    w_max: float  # rad/s, turn rate
    accel: float  # m/s^2, du/dt
    rot_accel: float  # rad/s^2, dw/dt
    wheel_max: float  # m/s, each wheel
    half_axle: float  # m, half the distance between the wheels
    a: float  # m, controlled point ahead of the axle
    radius: float  # m, the robot's body
    source: str = "params"

    @classmethod
    def of(cls, mission: Mission, params: Any, limits: Any = None) -> RobotLimits:
        """From a robot's params (`p3dx.params.RobotParams`) and, if given, the limits in
        force on a live robot (`p3dx.driver.Limits`, from its CONFIG packet)."""
        c = mission.controller
        if limits is not None:
            v, w = limits.trans_vel_max_mps, limits.rot_vel_max_radps
            acc, racc = limits.trans_accel_top_mps2, limits.rot_accel_top_radps2
            wheel = limits.trans_vel_top_mps
            source = limits.source
        else:
            v = min(params.trans_vel_max_mps, params.trans_vel_top_mps)
            w = min(params.rot_vel_max_radps, params.rot_vel_top_radps)
            acc, racc = params.trans_accel_top_mps2, params.rot_accel_top_radps2
            wheel = params.trans_vel_top_mps
            source = "params"
        if c.v_max_mps is not None:
            v = min(v, c.v_max_mps)
        w = min(w, math.radians(turn_rate_bound_dps(c)))
        return cls(v_max=v, w_max=w,
                   accel=acc, rot_accel=racc, wheel_max=wheel, half_axle=params.half_axle_m,
                   a=params.a_m, radius=params.radius_m, source=source)


@dataclass(frozen=True)
class Violation:
    t_s: float
    robot: str
    quantity: str
    needed: float
    limit: float
    unit: str
    #: what the limit is, where the quantity alone does not say
    why: str = ""

    def message(self) -> str:
        if self.why:
            return f"{self.robot} at t = {self.t_s:.1f} s: {self.why}"
        if self.quantity.startswith("stop"):
            return (f"{self.robot} at t = {self.t_s:.1f} s: the reference stops for "
                    f"{self.limit:.3g} s; the leader needs {self.needed:.3g} s to reach the "
                    "stop's pose (its position and heading, control/posture.py): make the "
                    "stop longer (a hold, a pause) or end the mission later")
        word = "at least" if self.quantity.startswith("distance") else "at most"
        return (f"{self.robot} at t = {self.t_s:.1f} s: needs a {self.quantity} of "
                f"{self.needed:.3g} {self.unit}, the limit is {word} {self.limit:.3g} "
                f"{self.unit}")


# (key, what a message calls it, unit)
QUANTITIES: tuple[tuple[str, str, str], ...] = (
    ("point_speed", "controlled point's speed", "m/s"),
    ("point_accel", "controlled point's acceleration", "m/s^2"),
    ("speed", "forward speed", "m/s"),
    ("turn_rate", "turn rate", "rad/s"),
    ("wheel", "wheel speed", "m/s"),
    ("accel", "forward acceleration", "m/s^2"),
    ("rot_accel", "turn acceleration", "rad/s^2"),
    ("distance", "distance to the nearest robot", "m"),
    ("stop", "stop to reach its pose in", "s"),
    ("start_gap", "gap from its start to its place at t = 0", "m"),
    ("period", "controlled point's speed for the control period", "m/s"),
)

#: A robot's place at t = 0 may be this far from where it starts (m): the robots converge
#: from their starts (the generalisation test places them up to 2.5 m off); a reference that
#: starts farther away is a mistake (or a reference that is not what was meant), refused.
MAX_START_GAP_M = 5.0

#: The heading's loop gain per sample, v T0 / a, that a reference may need: the velocity map
#: turns a robot toward its point's direction of motion by that share of the angle between
#: them each sample. Measured on the bundled missions and generated ones at periods of
#: 0.2-0.5 s (README "Missions"): past it the headings ring under --robust (sim-eight at
#: 0.5 s, 0.75 per sample: 59 mm; at 0.4 s, 0.6: 33 mm; sim-circle at 0.5 s, 0.66: 17 mm).
#: At 0.1 s it allows 1 m/s, more than the forward-speed margin of a P3-DX.
HEADING_GAIN_PER_SAMPLE = 0.5


@dataclass
class Feasibility:
    """Per robot the peak of each quantity (the smallest for ``distance``) with its time and
    limit; ``violations``: the first time each (robot, quantity) passes its limit."""

    mission: str
    names: list[str]
    peaks: dict[str, dict[str, tuple[float, float, float]]]  # robot -> q -> (value, t, limit)
    violations: list[Violation] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.violations

    def message(self, source: str) -> str:
        """One line per violation, the first line naming the file."""
        head = f"{source}: infeasible for its robots ({len(self.violations)} limit(s) exceeded)"
        lines = [f"  {v.message()}" for v in self.violations[:12]]
        if len(self.violations) > 12:
            lines.append(f"  ... and {len(self.violations) - 12} more")
        return "\n".join([head, *lines])

    def as_dict(self) -> dict[str, Any]:
        return {
            "mission": self.mission,
            "feasible": self.ok,
            "robots": {name: {q: {"value": v, "t_s": t, "limit": lim}
                              for q, (v, t, lim) in self.peaks[name].items()}
                       for name in self.names},
            "violations": [vars(v) for v in self.violations],
        }


def _limit_of(q: str, lim: RobotLimits) -> float:
    return {
        # The point moves at sqrt(u^2 + (a w)^2): its top speed is the forward one.
        "point_speed": SPEED_MARGIN * lim.v_max,
        "point_accel": lim.accel,
        "speed": SPEED_MARGIN * lim.v_max,
        "turn_rate": MARGIN * lim.w_max,
        "wheel": MARGIN * lim.wheel_max,
        "accel": lim.accel,
        "rot_accel": lim.rot_accel,
        "distance": 2.0 * lim.radius - DISTANCE_TOLERANCE_M,
    }[q]


def period_speed_limit(lim: RobotLimits, t0: float) -> float:
    """The controlled point's speed the control period ``t0`` can steer (m/s):
    HEADING_GAIN_PER_SAMPLE a / t0."""
    return HEADING_GAIN_PER_SAMPLE * lim.a / t0


def _rate(x: FloatArray, t0: float) -> FloatArray:
    """The change of ``x`` over each sample, forward (the last one repeated): what the robot
    must do within one control period, so a step shows as the step over T0 it is."""
    if len(x) < 2:
        return np.zeros_like(x)
    d = np.diff(x, axis=0) / t0
    return np.concatenate([d, d[-1:]], axis=0)


def body_path(xy: FloatArray, t0: float, psi0: FloatArray, a: FloatArray,
              substeps: int = 8) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Heading ψ, forward speed u and turn rate ω ``(K, N)`` of robots whose points follow
    ``xy`` ``(K, N, 2)`` exactly, from headings ``psi0`` ``(N,)``: the offset point's
    kinematics [u, a ω] = R(-ψ) ξ̇, integrated with the point's velocity held over each
    sample (``substeps`` Euler steps; a/u is far above T0/substeps for any P3-DX speed)."""
    vel = _rate(xy, t0)
    k, n = xy.shape[:2]
    psi = np.empty((k, n))
    u = np.empty((k, n))
    w = np.empty((k, n))
    h = np.array(psi0, float)
    dt = t0 / substeps
    for i in range(k):
        vx, vy = vel[i, :, 0], vel[i, :, 1]
        c, s = np.cos(h), np.sin(h)
        psi[i] = h
        u[i] = vx * c + vy * s
        w[i] = (-vx * s + vy * c) / a
        for _ in range(substeps):
            h = h + dt * (-vx * np.sin(h) + vy * np.cos(h)) / a
    return psi, u, w


def check_mission(mission: Mission, limits: list[RobotLimits]) -> Feasibility:
    """The mission's needs against ``limits`` (one per robot, leader first)."""
    n = mission.n_robots
    if len(limits) != n:
        raise ValueError(f"check_mission: {len(limits)} limits for {n} robots")
    t0 = mission.t0_s
    ts = np.arange(int(round(mission.duration_s / t0)) + 1) * t0
    a = np.array([lim.a for lim in limits])
    ctl = MissionController(mission, np.zeros((n, 6)), a, np.full(n, np.inf),
                            np.full(n, np.inf))
    xy = ctl.plan(ts)
    moving = np.asarray(mission.reference.sample(ts).moving)
    vel = _rate(xy, t0)
    acc = _rate(vel, t0)
    # The robots start wherever they are and converge: the plan starts with each heading
    # along its place's first motion (the reference heading for a place still at t = 0).
    # Likewise where the reference starts again after a stop: the robots stood (the followers
    # swung round the leader by a turn at the stop) and turn to their places' new direction
    # first, a transient of the restart (left out of steady state, README "Metrics").
    heading = np.full(n, float(mission.reference.sample(0.0).psi))
    starts = [0] + [int(k) + 1 for k in np.nonzero(~moving[:-1] & moving[1:])[0]]
    parts = []
    for first, end in zip(starts, starts[1:] + [len(ts)], strict=True):
        v0 = vel[first]
        heading = np.where(np.hypot(v0[:, 0], v0[:, 1]) > 1e-6, np.arctan2(v0[:, 1], v0[:, 0]),
                           heading)
        part = body_path(xy[first:end], t0, heading, a)
        parts.append(part)
        heading = part[0][-1]
    psi, u, w = (np.concatenate([p[i] for p in parts]) for i in range(3))
    half = np.array([lim.half_axle for lim in limits])
    values = {
        "point_speed": np.hypot(vel[..., 0], vel[..., 1]),
        "point_accel": np.hypot(acc[..., 0], acc[..., 1]),
        "speed": np.abs(u),
        "turn_rate": np.abs(w),
        "wheel": np.abs(u) + np.abs(w) * half,
        "accel": np.abs(_rate(u, t0)),
        "rot_accel": np.abs(_rate(w, t0)),
    }
    # The leader on its posture manoeuvre while the reference is stopped: not its plan.
    for key in values:
        values[key][~moving, 0] = 0.0
    # Accelerations count while the reference moves on both sides of a sample: where it stops
    # or starts, the change of speed is the stop itself, which the firmware ramps at its
    # ceiling (an event: its transient is left out of steady state).
    # (a rate of a rate at k spans samples k to k + 2)
    both = moving & np.append(moving[1:], moving[-1:]) & np.append(moving[2:], moving[-2:])
    for key in ("point_accel", "accel", "rot_accel"):
        values[key][~both, :] = 0.0
    axle = xy - a[None, :, None] * np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    gap = np.full((len(ts), n), np.inf)
    for i in range(n):
        for j in range(i + 1, n):
            d = np.hypot(*(axle[:, i] - axle[:, j]).T)
            gap[:, i] = np.minimum(gap[:, i], d)
            gap[:, j] = np.minimum(gap[:, j], d)
    names = [r.name for r in mission.robots]
    result = Feasibility(mission.name, names, {name: {} for name in names})
    # Each stop that counts as a hold: the leader's time to its pose against the stop's length.
    said = {q: text for q, text, _ in QUANTITIES}
    ref_psi = np.asarray(mission.reference.sample(ts).psi, float)
    worst_stop = (0.0, 0.0, math.inf)  # (needed, t, lasts): the tightest stop
    steps = int(round(mission.duration_s / t0))
    for a_k, b_k in _hold_blocks(moving):
        if b_k - a_k < HOLD_MIN_SAMPLES or a_k == 0:
            continue
        delta = math.remainder(float(ref_psi[b_k - 1] - psi[a_k, 0]), 2 * math.pi)
        need = posture_time(delta, limits[0].w_max, t0)
        # as a run records it: its samples are k * t0 for k below duration / t0
        lasts = (min(b_k, steps) - a_k) * t0
        if need - lasts > worst_stop[0] - worst_stop[2]:
            worst_stop = (need, float(ts[a_k]), lasts)
        if not need <= lasts:  # NaN: a need not computed is never within the limit
            why = "" if math.isfinite(need) else (
                f"the reference stops with a heading change of {math.degrees(abs(delta)):.1f} "
                f"deg, which the leader reaches by a manoeuvre (control/posture.py) that does "
                f"not settle within the hold targets at a control period of {t0:g} s (at most "
                f"{POSTURE_T0_MAX_S:g} s; measured): shorten t0_s, or end the stop within "
                f"{math.degrees(POSTURE_TOLERANCE_RAD):.1f} deg of the heading the leader "
                "arrives with")
            result.violations.append(Violation(float(ts[a_k]), names[0], said["stop"], need,
                                               lasts, "s", why))
    units = {q: unit for q, _, unit in QUANTITIES}
    said = {q: text for q, text, _ in QUANTITIES}
    for i, name in enumerate(names):
        start = mission.robots[i].start
        gap0 = math.hypot(float(xy[0, i, 0]) - start[0], float(xy[0, i, 1]) - start[1])
        result.peaks[name]["start_gap"] = (gap0, 0.0, MAX_START_GAP_M)
        if not gap0 <= MAX_START_GAP_M:
            result.violations.append(Violation(0.0, name, said["start_gap"], gap0,
                                               MAX_START_GAP_M, "m"))
        for q in units:
            if q in ("stop", "start_gap"):  # the leader's, above; the start, just now
                continue
            if q == "period":
                limit = period_speed_limit(limits[i], t0)
                series = values["point_speed"][:, i]
                worst = int(np.argmax(series))
                result.peaks[name][q] = (float(series[worst]), float(ts[worst]), limit)
                bad = np.nonzero(~(series <= limit))[0]  # NaN counts as exceeding
                if bad.size:
                    v = float(series[bad[0]])
                    why = (f"needs a controlled point's speed of {v:.3g} m/s; at a control "
                           f"period of {t0:g} s the heading's loop would turn "
                           f"v t0 / a = {v * t0 / limits[i].a:.2f} of its error a sample, "
                           f"stable to {HEADING_GAIN_PER_SAMPLE:g} (the speed at most "
                           f"{limit:.3g} m/s): shorten t0_s or slow the mission")
                    result.violations.append(Violation(float(ts[bad[0]]), name, said[q], v,
                                                       limit, units[q], why))
                continue
            limit = _limit_of(q, limits[i])
            series = gap[:, i] if q == "distance" else values[q][:, i]
            # NaN (a need that could not be computed) is never within a limit: the
            # comparisons are written so that it counts as exceeding it (np.argmax and
            # np.argmin return a NaN's index).
            if q == "distance":
                worst = int(np.argmin(series))
                bad = np.nonzero(~(series >= limit))[0]
            else:
                worst = int(np.argmax(series))
                bad = np.nonzero(~(series <= limit))[0]
            result.peaks[name][q] = (float(series[worst]), float(ts[worst]), limit)
            if bad.size:
                result.violations.append(Violation(float(ts[bad[0]]), name, said[q],
                                                   float(series[bad[0]]), limit, units[q]))
    if math.isfinite(worst_stop[2]):
        result.peaks[names[0]]["stop"] = worst_stop
    result.violations.sort(key=lambda v: (v.t_s, v.robot))
    return result
