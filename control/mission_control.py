"""The control step of a whole formation at T0 (:class:`MissionController`).

Measured offset-point states in, velocity commands out: eq. (30) in closed form, the velocity
map that replaces eq. (31), eq. (23), saturation at the robots' limits, latency compensation,
and a turn-drive-turn manoeuvre for the leader while the reference is stopped (README "How
the controllers are built").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import formation as F
from .dynamic import dynamic_control, saturate
from .latency import LatencyEstimator
from .mission_spec import Mission, turn_rate_bound_dps
from .posture import PostureController, manoeuvre_time

FloatArray = NDArray[np.float64]

#: Samples per block of the controller's reference tables (see MissionController._block).
_BLOCK = 256
#: What the offset point may move faster than its place, to close an error (m/s): enough to
#: converge from 2.5 m within 15 s where the place itself moves fast (measured: a follower
#: 2.4 m off a place moving at 0.5 m/s took 19.7 s at 0.15 m/s, 10.2 s at 0.3; final-471's
#: follower, 2.3 m off a place at 0.59 m/s that it first lost ground to, 16.4 s at 0.3 and
#: 9.9 s at 0.5, the feedforward law's).
POINT_SPEED_HEADROOM_MPS = 0.5
#: The `paper` law's headroom: its figures were measured with it (at 0.5 its lagging transients
#: on exp-line settle at 115 mm instead of 65).
PAPER_LAW_HEADROOM_MPS = 0.3
#: Samples of the heading average, from t - heading_smoothing_s to t + heading_smoothing_s.
HEADING_WINDOW_SAMPLES = 21
#: The plan's acceleration is fed forward in full within this distance of a robot's place (m)
#: and not at all beyond FEEDFORWARD_FAR_M (see MissionController._over_the_sample).
FEEDFORWARD_NEAR_M = 0.02
FEEDFORWARD_FAR_M = 0.1
#: The largest share of its heading's departure from its velocity's direction a robot may turn
#: through in a sample (see MissionController._over_the_sample): 0.3 keeps the heading's loop
#: stable with a sample of latency and theta 25 % off (z^3 - z^2 + 0.3 * 1.25 has its roots
#: within 0.87); the plain map's |eta| T0 / a passes it above 0.6 m/s.
HEADING_LOOP_GAIN_MAX = 0.3
#: ... held as a rate (1/s): HEADING_LOOP_GAIN_MAX at T0 = 0.1 s, and at any period the
#: bound engages above the same 0.6 m/s. Held per sample it engaged at 0.12 m/s at
#: T0 = 0.5 s, and the map's point no longer went where eta asked: sim-eight at t0_s 0.3,
#: 16 mm; at 0.5 s, 131 mm (a limit cycle of the leader's heading; as a rate 2.7, 7.7 mm).
#: Faster missions at long periods are refused by `p3dx check` (control/feasibility.py,
#: HEADING_GAIN_PER_SAMPLE).
HEADING_RATE_MAX = HEADING_LOOP_GAIN_MAX / 0.1
#: The `paper` law's command bound when the mission sets none (m/s).
PAPER_LAW_V_MAX_MPS = 0.75


#: The inner loops' poles per sample, x = theta4 T0 / theta1 (forward) and theta6 T0 / theta2
#: (rotation): the robot keeps e^-x of its speed from one sample to the next. Below
#: POLE_MIN, eq. (23)'s ku (kw) is scaled down by x / POLE_MIN: with --robust's sample of
#: latency and theta 20 % off, 0.8 rang below it (measured: theta2 2x the paper's, x = 0.22,
#: exp-line and sim-eight 45-56 mm at kw 0.8, 4-5 mm at 0.6; theta2 1.5x, x = 0.30, 4 mm at
#: 0.8; theta1 2x, x = 0.21, exp-fixed-point's hold 224 mm at ku 0.8, 2 mm at 0.6). The
#: paper's theta at T0 = 0.1 s has x = 0.41 and 0.45: its gains are the mission's.
POLE_MIN = 0.3


def loop_gains(ku: float, kw: float, theta: FloatArray, t0: float
               ) -> tuple[FloatArray, FloatArray]:
    """eq. (23)'s ku, kw per robot for the robots' ``theta`` ``(N, 6)`` at the period ``t0``:
    each scaled by ``x / POLE_MIN`` where its loop's pole per sample x is below POLE_MIN."""
    th = np.atleast_2d(np.asarray(theta, float))

    def scale(gain: float, damping: FloatArray, inertia: FloatArray) -> FloatArray:
        with np.errstate(divide="ignore", invalid="ignore"):
            x = damping * t0 / inertia
        x = np.where(np.isfinite(x) & (x > 0), x, POLE_MIN)
        return gain * np.minimum(1.0, x / POLE_MIN)

    return scale(ku, th[:, 3], th[:, 0]), scale(kw, th[:, 5], th[:, 1])


@dataclass
class StepResult:
    uc: FloatArray  # (N,) commands, m/s
    wc: FloatArray  # (N,) rad/s
    xi_d: FloatArray  # (N, 2) desired offset-point positions at k
    zd: FloatArray  # (N, 2) desired formation state at k
    z: FloatArray  # (N, 2) measured formation state
    mode: str  # "track" or "posture"


class MissionController:
    """The whole formation's control step, vectorised over robots (decentralised in form:
    each follower's row uses only its own state, the leader's and its desired shape).

    ``theta`` ``(N, 6)`` and ``a`` ``(N,)`` are the controller's model of each robot;
    ``v_max``, ``w_max`` the command limits (from the robot's config); ``accel`` ``(N, 2)``
    the firmware's translational and rotational acceleration limits (m/s², rad/s²), None for
    none. The firmware ramps its setpoints at those limits, so a command it cannot reach in
    one sample only arrives later, while eq. (23) assumes it acts at once: the step limits
    each command's change per sample to what the ramp allows, which keeps the controller's
    picture of the robot true (without it the metre-scale initial errors drive a limit cycle).
    """

    def __init__(self, mission: Mission, theta: FloatArray, a: FloatArray,
                 v_max: FloatArray, w_max: FloatArray,
                 accel: FloatArray | None = None) -> None:
        self.m = mission
        self.theta = np.asarray(theta, float)
        self.a = np.asarray(a, float)
        c = mission.controller
        v_cap = c.v_max_mps
        if v_cap is None:
            # The paper law keeps the bound its figures were measured with: above it, its
            # lagging transients on exp-line settle at 98 mm instead of 65 (measured).
            v_cap = PAPER_LAW_V_MAX_MPS if c.law == "paper" else math.inf
        self.v_max = np.minimum(np.asarray(v_max, float), v_cap)
        self.w_max = np.minimum(np.asarray(w_max, float), math.radians(turn_rate_bound_dps(c)))
        self.kx, self.ky, self.ku, self.kw = c.kx, c.ky, c.ku, c.kw
        if c.law == "feedforward":
            self.ku, self.kw = loop_gains(c.ku, c.kw, self.theta, mission.t0_s)
        self.law = c.law
        self._posture: PostureController | None = None
        self._posture_goal: tuple[float, float, float] | None = None
        n = len(self.a)
        self.accel = None if accel is None else np.broadcast_to(np.asarray(accel, float), (n, 2))
        self._last = np.zeros((n, 2))
        # The paper law is the paper's, as printed: no latency compensation.
        self.latency = (LatencyEstimator(self.theta, self.a, mission.t0_s, ramp=self.accel)
                        if c.latency_compensation and c.law == "feedforward" else None)
        self.delay = 0
        self.eta_max = c.point_speed_max_mps
        self._window = np.linspace(-1.0, 1.0, HEADING_WINDOW_SAMPLES)
        self._tabulate()

    def reset(self) -> None:
        """Forget the commands sent and the posture goal (the robots were stopped by someone
        else: a fleet follower whose leader was lost): the next step starts from rest, as a
        controller built afresh would, without tabulating the mission again."""
        c = self.m.controller
        self._posture = None
        self._posture_goal = None
        self._last = np.zeros_like(self._last)
        self.latency = (LatencyEstimator(self.theta, self.a, self.m.t0_s, ramp=self.accel)
                        if c.latency_compensation and c.law == "feedforward" else None)
        self.delay = 0

    def change_formation(self, mission: Mission) -> None:
        """Take ``mission``'s formation schedule from now on (a fleet's formation change).
        A different reference object is tabulated again (lazily, a block at a time)."""
        if mission.n_robots != self.m.n_robots:
            raise ValueError(f"change_formation: {mission.n_robots} robots, the controller has "
                             f"{self.m.n_robots}")
        old = self.m
        self.m = mission
        if mission.reference is not old.reference:
            self._tabulate()

    def _heading_of(self, t: FloatArray) -> FloatArray:
        """The reference heading averaged over t +- h (the reference is known ahead, so the
        average has no lag: on a line or an arc it is the heading itself).

        h is heading_smoothing_s, except near the reference stopping or starting: the average
        never reaches across that. Within 2 h of it the window narrows smoothly,
        ``h sin(pi d / 4 h)`` at a distance d from it (at most 0.79 d), so the followers' places
        do not start to swing round the leader before the reference has stopped (a turn in a
        stop is a transition, left out of steady state), nor keep swinging once it moves
        again. Narrowing it at once by the distance (the window cut where it meets the stop)
        bends the averaged heading's rate there: a follower 3 m out on a lemniscate took a
        kink of 0.15 m/s^2 two seconds before the stop, 5.4 mm (final-511). While the
        reference is stopped there is no average: a turn there is already planned (a
        smoothstep at a rate `p3dx check` holds to the robots' limits)."""
        h = self.m.controller.heading_smoothing_s
        ref_t = self.m.reference.sample(t)
        if h <= 0:
            return np.asarray(ref_t.psi, float)
        bounds = self._phase_bounds
        j = np.clip(np.searchsorted(bounds, t), 1, len(bounds) - 1)
        d = np.minimum(np.abs(t - bounds[j - 1]), np.abs(bounds[j] - t))
        half = np.where(d >= 2 * h, h, h * np.sin(np.pi * np.minimum(d, 2 * h) / (4 * h)))
        ref = self.m.reference.sample(t[:, None] + self._window * half[:, None])
        psi = np.unwrap(np.asarray(ref.psi), axis=1)
        mean = psi.mean(axis=1)
        mean = np.where(np.asarray(ref_t.moving), mean, np.asarray(ref_t.psi, float))
        return np.remainder(mean + np.pi, 2 * np.pi) - np.pi

    def _tabulate(self) -> None:
        """Forget the reference tables (a new reference): they are built again on demand."""
        self._grid_step = self.m.t0_s / 2
        # The times the reference starts or stops moving, with -inf and +inf at the ends
        # (the heading average narrows near them).
        self._phase_bounds = np.concatenate([[-np.inf], self.m.reference.phase_changes,
                                             [np.inf]])
        self._blocks: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._stop: tuple[int, int, tuple[float, float, float] | None] | None = None

    def _block(self, b: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Block ``b`` of the reference and formation heading on the half-sample grid (the
        control step asks for them at (k + delay) T0 and one sample later). Built when first
        asked for and kept with the one before it only: the memory of the tables is two
        blocks, whatever the mission's duration."""
        block = self._blocks.get(b)
        if block is None:
            ts = (b * _BLOCK + np.arange(_BLOCK)) * self._grid_step
            ref = self.m.reference.sample(ts)
            block = (np.asarray(ref.x, float), np.asarray(ref.y, float), self._heading_of(ts))
            for old in [key for key in self._blocks if key not in (b - 1, b)]:
                del self._blocks[old]
            self._blocks[b] = block
        return block

    def plan(self, ts: FloatArray) -> FloatArray:
        """The desired places ``(K, N, 2)`` of every robot at times ``ts``, with the formation
        turned by the reference heading as the step turns it (control/feasibility.py checks
        this plan against the robots' limits)."""
        ts = np.asarray(ts, float)
        out = np.empty((len(ts), self.m.n_robots, 2))
        for start in range(0, len(ts), _BLOCK):
            t = ts[start:start + _BLOCK]
            ref = self.m.reference.sample(t)
            heading = self._heading_of(t)
            lead = np.stack([np.asarray(ref.x, float), np.asarray(ref.y, float)], axis=-1)
            for j, tj in enumerate(t):
                out[start + j] = F.desired_positions(lead[j], heading[j], self.m.shape_at(tj))
        return out

    def formation_heading(self, t: float) -> float:
        return float(self._reference_at(t)[2])

    def _reference_at(self, t: float) -> tuple[float, float, float]:
        i = int(round(t / self._grid_step))
        if i >= 0 and abs(i * self._grid_step - t) < 1e-9:
            x, y, heading = self._block(i // _BLOCK)
            j = i % _BLOCK
            return (float(x[j]), float(y[j]), float(heading[j]))
        ref = self.m.reference.sample(t)
        return (float(ref.x), float(ref.y), float(self._heading_of(np.array([t]))[0]))

    def desired(self, t: float, leader_psi: float | None = None) -> FloatArray:
        x, y, heading = self._reference_at(t)
        if self.m.controller.heading_source == "leader" and leader_psi is not None:
            heading = leader_psi
        return F.desired_formation((x, y), heading, self.m.shape_at(t))

    def _goal(self, k: int) -> tuple[float, float, float] | None:
        """The leader's goal pose at sample k while the reference is stopped (None while it
        moves): the pose the stop ends with, at its last sample (its position, with the
        heading reached by any turn in it). Found by looking ahead a block at a time, once
        per stop."""
        t0 = self.m.t0_s
        last = int(round(self.m.duration_s / t0)) + 1  # samples past the end hold the end
        k = min(k, last)
        if self._stop is not None and self._stop[0] <= k < self._stop[1]:
            return self._stop[2]
        if self.m.reference.moving_at(k * t0):
            return None
        end = k + 1
        while end <= last:
            ks = np.arange(end, min(end + _BLOCK, last + 1))
            moving = np.nonzero(np.asarray(self.m.reference.sample(ks * t0).moving))[0]
            if moving.size:
                end = int(ks[moving[0]])
                break
            end = int(ks[-1]) + 1
        ref = self.m.reference.sample((end - 1) * t0)
        goal = (float(ref.x), float(ref.y), float(ref.psi))
        self._stop = (k, end, goal)
        return goal

    def _over_the_sample(self, eta: FloatArray, s: FloatArray, ud: FloatArray, wd: FloatArray,
                         here: FloatArray, nxt: FloatArray, t: float
                         ) -> tuple[FloatArray, FloatArray]:
        """``(ud, wd)`` for ``eta`` as the sample really goes (the feedforward law); ``here``
        and ``nxt`` are the desired places at the sample's start and end.

        Heading: over a sample the offset point moves along the chord at the *mid-sample*
        heading ``psi + (w + wd) t0 / 4``; mapped with the heading at its start, a robot
        turning at w drifts sideways by ``v w t0^2 / 2`` a sample, a steady ``v w t0^2 / (2 k)``
        off its place (x516's outer robot, 5 m from its leader on an eight: 15.2 -> 9.9 mm).

        Acceleration: a speed commanded at k is reached only at k + 1, so a sample's
        displacement falls short of the plan by half the change of speed, and eq. (23) passes
        only ``ku`` of the change: along a plan accelerating at A the error settles at
        ``A t0^2 (1/ku - 1/2) / k`` (7.2 mm at 0.24 m/s^2, as measured on x516). The plan is
        known ahead, so its change of body velocity over the next sample, times
        ``1/ku - 1/2``, is fed forward (x516: 7.5 -> 1.1 mm). The change is of the *body*
        velocities, the world-frame turn of the velocity being the heading's business above.
        It is the robot's only on its place: it fades out between FEEDFORWARD_NEAR_M and
        FEEDFORWARD_FAR_M off it, where a robot still converging has a heading the plan does
        not (with it, final-77's far start wandered off and converged 1.2 s later).
        """
        t0 = self.m.t0_s
        psi_mid = s[:, 2] + (wd + s[:, 4]) * (t0 / 4)
        ud, wd = F.velocity_map(eta, psi_mid, self.a)
        after = F.phi_inv(self.desired(t + 2 * t0, s[0, 2]))
        u_now, w_now = F.velocity_map((nxt - here) / t0, psi_mid, self.a)
        u_after, w_after = F.velocity_map((after - nxt) / t0, psi_mid + w_now * t0, self.a)
        # The heading's own loop: the velocity map turns the robot toward eta's direction at
        # |eta| T0 / a of the angle a sample (0.5 at 1 m/s), which with a sample of latency and
        # a robot 20 % off its theta is past its margin (x225's outer robot at 0.8-1 m/s on an
        # arc: a limit cycle of 180-330 mm at the firmware's ramp). Beyond HEADING_RATE_MAX
        # (per second) the map's departure from the plan's turn rate (the rate of its
        # direction of motion) is scaled down to that rate; at the plan's steady state the two
        # agree and nothing changes.
        c0, c1 = nxt - here, after - nxt
        turn = np.arctan2(c0[:, 0] * c1[:, 1] - c0[:, 1] * c1[:, 0],
                          c0[:, 0] * c1[:, 0] + c0[:, 1] * c1[:, 1]) / t0
        speed = np.hypot(eta[:, 0], eta[:, 1])
        share = np.minimum(1.0, HEADING_RATE_MAX * self.a / np.maximum(speed, 1e-9))
        wd = turn + share * (wd - turn)
        bounds = self._phase_bounds
        if np.any((bounds > t) & (bounds <= t + 2 * t0)):
            # The reference stops or starts within the samples: its speed steps, which no
            # robot follows; fed forward, the step would brake (or start) a sample early.
            return ud, wd
        off = np.hypot(*(s[:, :2] - here).T)
        fade = np.clip((FEEDFORWARD_FAR_M - off) / (FEEDFORWARD_FAR_M - FEEDFORWARD_NEAR_M),
                       0.0, 1.0)
        ud = ud + fade * (u_after - u_now) * (1.0 / self.ku - 0.5)
        wd = wd + fade * (w_after - w_now) * (1.0 / self.kw - 0.5)
        return ud, wd

    def step(self, k: int, states: FloatArray) -> StepResult:
        """``states`` ``(N, 5)``: measured offset-point (x, y, psi, u, w) at sample k."""
        measured = np.asarray(states, float)
        t0 = self.m.t0_s
        zd_now = self.desired(k * t0, measured[0, 2])
        # Past a command latency, control the state the robots will be in when it arrives.
        half = 0
        if self.latency is not None:
            self.latency.observe(measured)
            half = int(self.latency.half_delay.max())
        s = self.latency.predict(measured, half) if half else measured
        delay = half / 2
        t = (k + delay) * t0
        zd = self.desired(t, s[0, 2]) if half else zd_now
        zd_next = self.desired(t + t0, s[0, 2])
        eta = F.formation_control(s[:, :2], zd, zd_next, t0, self.kx, self.ky, law=self.law)
        # Bound the offset point's speed (a metre of error over T0 asks for 10 m/s): the
        # point then heads for its place at a speed the robot has, and the velocity map gives
        # body velocities in proportion.
        speed = np.hypot(eta[:, 0], eta[:, 1])
        here, nxt = F.phi_inv(zd), F.phi_inv(zd_next)
        need = np.hypot(*(nxt - here).T) / t0
        headroom = PAPER_LAW_HEADROOM_MPS if self.law == "paper" else POINT_SPEED_HEADROOM_MPS
        cap = np.maximum(self.eta_max, need + headroom)
        eta *= np.minimum(1.0, cap / np.maximum(speed, 1e-12))[:, None]
        ud, wd = F.velocity_map(eta, s[:, 2], self.a)
        if self.law == "feedforward":
            ud, wd = self._over_the_sample(eta, s, ud, wd, here, nxt, t)
        mode = "track"
        goal = self._goal(k + 1 + math.ceil(delay))
        if goal is not None and self._posture_goal != goal:
            # A new stop: the leader turns to the stop's heading by the manoeuvre where the
            # stop leaves it the time (manoeuvre_time), and otherwise only stops, its point
            # held on the goal by the formation law: arriving after an arc within the hold's
            # 2 deg (atan(a / R) off the path's heading), that meets the target, where a
            # manoeuvre cut off by the stop's end leaves the leader far off the goal (issue
            # 20: 171-199 mm after tails of 1.5-2.6 s). The manoeuvre turns at the
            # controller's turn-rate bound, its gains per sample those of T0 = 0.1 s
            # (k T0 = 0.2, 0.25: its loops are well damped with a sample of latency at those).
            self._posture_goal = goal
            off = abs(math.remainder(goal[2] - float(s[0, 2]), 2 * math.pi))
            left = ((self._stop[1] - k) * t0) if self._stop is not None else math.inf
            plain = manoeuvre_time(off, float(self.w_max[0]), t0) > left
            self._posture = None if plain else PostureController(
                goal, self.a[0], v_max=0.3, w_max=float(self.w_max[0]),
                k_pos=min(2.0, 0.2 / t0), k_psi=min(2.5, 0.25 / t0))
        if goal is None:
            self._posture = None
            self._posture_goal = None
        elif self._posture is not None:
            cmd = self._posture.step(s[0])
            ud[0], wd[0] = float(np.ravel(cmd.ud)[0]), float(np.ravel(cmd.wd)[0])
            mode = "posture"
        du = dw = 0.0
        if self.latency is not None:
            du, dw = self.latency.disturbance[:, 0], self.latency.disturbance[:, 1]
        uc, wc = dynamic_control(s, ud, wd, self.theta, t0, self.ku, self.kw, du, dw,
                                 law=self.law)
        # Scale both together: the offset point keeps its direction of motion.
        uc, wc = saturate(uc, wc, self.v_max, self.w_max, mode="scale")
        if self.accel is not None:
            reach = self.accel * t0
            uc = np.clip(uc, self._last[:, 0] - reach[:, 0], self._last[:, 0] + reach[:, 0])
            wc = np.clip(wc, self._last[:, 1] - reach[:, 1], self._last[:, 1] + reach[:, 1])
        self._last = np.stack([uc, wc], axis=-1)
        if self.latency:
            self.latency.sent(uc, wc)
        self.delay = delay
        return StepResult(np.asarray(uc), np.asarray(wc), F.phi_inv(zd_now), zd_now,
                          F.phi(measured[:, :2]), mode)
