"""One robot's part in a fleet mission, pure: time alignment of the leader's state, the
staleness rule, and :class:`FormationRole` (SIP state in, command out)."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from p3dx.control import formation as F
from p3dx.control.mission import (
    FormationChange,
    Mission,
    MissionController,
    StepResult,
    pair_mission,
)
from p3dx.fleet.outage import (
    LEADER_GONE_S,
    RESUME_DONE_M,
    RESUME_RADIUS_M,
    RESUME_SPEED_MPS,
)

# ---------------------------------------------------------------------------------------------
# Time alignment and staleness


def extrapolate(state: Sequence[float], dt: float, a: float) -> tuple[float, float, float,
                                                                        float, float]:
    """The offset-point state ``(x, y, psi, u, w)`` ``dt`` seconds later (or earlier, dt < 0)
    with u and w held: the axle centre moves on the exact arc of a unicycle and the offset
    point stays ``a`` ahead of it. Exact for constant velocities, so extrapolating by ``dt``
    and then by ``-dt`` gives the state back."""
    x, y, psi, u, w = (float(v) for v in state)
    xa, ya = x - a * math.cos(psi), y - a * math.sin(psi)
    dpsi = w * dt
    if abs(dpsi) < 1e-9:
        # sin(d)/d -> 1 and (1 - cos d)/d -> 0: the arc is a straight segment
        dx = u * dt * math.cos(psi + 0.5 * dpsi)
        dy = u * dt * math.sin(psi + 0.5 * dpsi)
    else:
        r = u / w
        dx = r * (math.sin(psi + dpsi) - math.sin(psi))
        dy = -r * (math.cos(psi + dpsi) - math.cos(psi))
    p = psi + dpsi
    psi_new = math.remainder(p, 2 * math.pi)
    return (xa + dx + a * math.cos(p), ya + dy + a * math.sin(p), psi_new, u, w)


@dataclass(frozen=True)
class LeaderSample:
    """A leader state as a follower received it (wall-clock times)."""

    t_sip: float  # the leader's SIP time (its clock)
    state: tuple[float, float, float, float, float]
    a_m: float
    t_pub: float  # when the leader published it (its clock)
    t_rx: float  # when it arrived (the follower's clock)


@dataclass(frozen=True)
class Aligned:
    state: tuple[float, float, float, float, float]  # the leader at the follower's SIP time
    age_s: float  # follower SIP time - leader SIP time
    sample: LeaderSample


class LeaderTracker:
    """The freshest leader state and whether it may be used.

    A leader state older than ``max_age_s`` (3 cycles by default) at the follower's SIP time,
    or a leader whose liveliness token went away, is stale: the follower stops until fresh
    state returns. States older than the one held are ignored (out of order).
    """

    def __init__(self, max_age_s: float) -> None:
        self.max_age_s = float(max_age_s)
        self._lock = threading.Lock()
        self.latest: LeaderSample | None = None
        self.alive = True
        self.usable = True
        self.received = 0

    def update(self, sample: LeaderSample) -> bool:
        with self._lock:
            if self.latest is not None and sample.t_sip <= self.latest.t_sip:
                return False
            self.latest = sample
            self.usable = True
            self.received += 1
            # A state arriving is the leader being there, whatever the token said.
            self.alive = True
            return True

    def invalidate(self) -> bool:
        """The leader said it cannot lead: its latest state is not to be used (a state
        newer than it, from a leader running again, is). True if it held one."""
        with self._lock:
            had = self.latest is not None and self.usable
            self.usable = False
            return had

    def set_alive(self, alive: bool) -> None:
        with self._lock:
            self.alive = alive

    def aligned(self, t: float) -> Aligned | None:
        """The leader's state extrapolated to wall time ``t``, or None when stale."""
        with self._lock:
            sample, alive = self.latest, self.alive and self.usable
        if sample is None or not alive:
            return None
        age = t - sample.t_sip
        if age > self.max_age_s:
            return None
        # Never extrapolate backwards by more than the clock skew allows (a follower SIP
        # slightly older than the leader's state): hold the state instead.
        dt = max(age, 0.0)
        return Aligned(extrapolate(sample.state, dt, sample.a_m), age, sample)


# ---------------------------------------------------------------------------------------------
# The formation role


class ShiftedReference:
    """A reference sampled ``shift_s`` later: ``sample(t) = base.sample(t + shift_s)``.

    A daemon steps its controller on its own robot's SIPs, which fall at a fixed phase within
    each cycle of the mission clock. The controller counts samples k (time k*T0); with the
    reference shifted by the SIP phase, step k evaluates the reference at the SIP's true
    mission time, so the leader and every follower agree on where the reference is although
    their SIPs are not simultaneous.
    """

    def __init__(self, base: Any, shift_s: float) -> None:
        self.base = base
        self.shift_s = float(shift_s)

    def sample(self, t: Any) -> Any:
        return self.base.sample(np.asarray(t, dtype=float) + self.shift_s
                                if np.ndim(t) else float(t) + self.shift_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.base, name)


def _shift_mission(mission: Mission, shift_s: float) -> Mission:
    changes = tuple(c if c.t_s == 0 else dataclasses.replace(c, t_s=max(0.0, c.t_s - shift_s))
                    for c in mission.formation)
    return dataclasses.replace(mission, reference=ShiftedReference(mission.reference, shift_s),
                               formation=changes)


def _solo_mission(mission: Mission) -> Mission:
    """The leader's view: itself alone (its row of eq. 30 needs nobody else)."""
    empty = np.zeros(0)
    changes = tuple(FormationChange(c.t_s, F.Shape(empty, empty), c.blend_s)
                    for c in mission.formation)
    scale = mission.emulator.theta_scale
    emulator = dataclasses.replace(mission.emulator, theta_scale=scale[:1] if scale else ())
    return dataclasses.replace(mission, robots=mission.robots[:1], formation=changes,
                               emulator=emulator)


def clamp_command(uc: float, wc: float, v_max: float, w_max: float) -> tuple[float, float]:
    """Clamp to +-v_max, +-w_max; anything not finite becomes zero."""
    if not (math.isfinite(uc) and math.isfinite(wc)):
        return 0.0, 0.0
    return max(-v_max, min(v_max, uc)), max(-w_max, min(w_max, wc))


@dataclass
class Decision:
    """What one SIP leads to. ``command`` None: send nothing (keep the last command)."""

    mode: str
    k: int | None
    command: tuple[float, float] | None
    xi_d: tuple[float, float] | None = None  # this robot's desired offset-point position
    err_m: float | None = None
    result: StepResult | None = None
    leader: Aligned | None = None
    step_s: float = 0.0  # controller time
    #: this robot's part of the mission ends here, for this reason (it lost its fleet)
    end: str | None = None


class FormationRole:
    """One robot's part in a formation mission, pure: SIP states in, commands out.

    ``index`` is the robot's place in the mission (0 = leader). ``start_t`` the mission's
    wall-clock start; ``phase_s`` the offset in [0, T0) of this robot's SIPs after the start
    of each mission cycle (see `ShiftedReference`). ``theta``/``a`` the controller's model of
    this robot; ``v_max``/``w_max`` the limits no command may exceed (the smaller of the
    robot's and the daemon config's); ``accel`` the firmware's (trans, rot) ramps or None.
    A follower's controller rows are [leader, self]; its state vector is the leader's state
    aligned to the follower's SIP time.
    """

    def __init__(self, mission: Mission, index: int, *, start_t: float, phase_s: float,
                 theta: Sequence[float], a: float, v_max: float, w_max: float,
                 accel: tuple[float, float] | None = None, mission_id: str = "") -> None:
        if not 0 <= index < mission.n_robots:
            raise ValueError(f"index {index}: the mission has {mission.n_robots} robots")
        self.full = mission
        self.index = index
        self.id = mission_id
        self.name = mission.robots[index].name
        self.leader = mission.robots[0].name
        self.is_leader = index == 0
        self.start_t = float(start_t)
        self.phase_s = float(phase_s) % mission.t0_s
        self.t0 = mission.t0_s
        self.total = int(round(mission.duration_s / mission.t0_s))
        self.a = float(a)
        self.v_max, self.w_max = float(v_max), float(w_max)
        n = 1 if self.is_leader else 2
        self._theta = np.tile(np.asarray(theta, float), (n, 1))
        self._a = np.full(n, self.a)
        self._vmax = np.full(n, self.v_max)
        self._wmax = np.full(n, self.w_max)
        self._accel = None if accel is None else np.tile(np.asarray(accel, float), (n, 1))
        self.view = self._view(mission)
        # Built once, here (the daemon builds roles in its worker thread, off the control
        # path); a follower that lost its leader resets it instead of building another.
        self.controller: MissionController = self._build()
        self._reset_due = False
        #: the follower's first step without its leader (since it last had it), and whether
        #: it had it at all; after an outage it is resuming until back at its place
        self._lost_since: float | None = None
        self._had_leader = False
        self.resuming = False
        #: the follower's distance to its place at its last step with its leader (m)
        self._err_before = 0.0
        self.last_k: int | None = None
        self.finished = False
        self.skipped = 0  # SIPs that fell in a cycle already stepped
        self.missed = 0  # cycles with no SIP
        self.stale_cycles = 0

    # -- building ---------------------------------------------------------------------------

    def _view(self, mission: Mission) -> Mission:
        own = _solo_mission(mission) if self.is_leader else pair_mission(mission, self.index)
        return _shift_mission(own, self.phase_s)

    def _build(self) -> MissionController:
        return MissionController(self.view, self._theta, self._a, self._vmax, self._wmax,
                                 self._accel)

    def change_formation(self, mission: Mission) -> None:
        """The same mission with a new formation schedule (all robots change together)."""
        self.full = mission
        self.view = self._view(mission)
        self.controller.change_formation(self.view)

    # -- the step ---------------------------------------------------------------------------

    def cycle(self, t: float) -> int:
        """The mission sample a SIP at wall time ``t`` belongs to (negative: before start)."""
        return int(math.floor((t - self.start_t - self.phase_s) / self.t0 + 0.5))

    def mission_time(self, t: float) -> float:
        return t - self.start_t

    def step(self, t: float, own: Sequence[float], leader: Aligned | None = None) -> Decision:
        """One SIP of this robot at wall time ``t`` with its offset-point state ``own``."""
        k = self.cycle(t)
        if self.finished:
            return Decision("done", k, None)
        if k < 0:
            return Decision("waiting", k, None)
        if k >= self.total:
            self.finished = True
            return Decision("done", k, (0.0, 0.0))
        if self.last_k is not None and k <= self.last_k:
            self.skipped += 1
            return Decision("skip", k, None)
        if self.last_k is not None and k > self.last_k + 1:
            self.missed += k - self.last_k - 1
        self.last_k = k
        own_state = np.asarray(own, float)
        if self.is_leader:
            states = own_state[None, :]
        else:
            if leader is None:
                # No fresh leader: stop, and start the law afresh when the leader is back
                # (its memory of commands sent would be wrong after a stop). Gone too long
                # (never seen: counted from the start): this part ends, nothing resumes it.
                self.stale_cycles += 1
                self._reset_due = self._had_leader
                if self._lost_since is None:
                    self._lost_since = max(t, self.start_t + self.phase_s)
                gone = t - self._lost_since
                if gone >= LEADER_GONE_S:
                    self.finished = True
                    return Decision("stopped", k, (0.0, 0.0), end=(
                        f"leader {self.leader}: no usable state for {gone:.1f} s (a follower "
                        f"waits {LEADER_GONE_S:g} s at most)"))
                return Decision("leader-lost", k, (0.0, 0.0))
            states = np.stack([np.asarray(leader.state, float), own_state])
            self._lost_since = None
            self._had_leader = True
        back = self._reset_due  # the first step after an outage of the leader
        if self._reset_due:
            self.controller.reset()
            self._reset_due = False
        started = time.perf_counter()
        res = self.controller.step(k, states)
        step_s = time.perf_counter() - started
        row = 0 if self.is_leader else 1
        cmd = clamp_command(float(res.uc[row]), float(res.wc[row]), self.v_max, self.w_max)
        xi_d = (float(res.xi_d[row, 0]), float(res.xi_d[row, 1]))
        err = math.hypot(own_state[0] - xi_d[0], own_state[1] - xi_d[1])
        mode = res.mode if self.is_leader else "track"
        if back:
            self.resuming = True
        if self.resuming:
            # Back from an outage: only if its place did not get away from it by more than
            # RESUME_RADIUS_M meanwhile, and slowly until it is as close as it was (no dash
            # across the formation's area).
            if not err - self._err_before <= RESUME_RADIUS_M:
                self.finished = True
                return Decision("stopped", k, (0.0, 0.0), xi_d, err, res, leader, step_s, end=(
                    f"{err:.2f} m from its place when its leader came back, "
                    f"{err - self._err_before:.2f} m farther than before the outage (it "
                    f"resumes only within {RESUME_RADIUS_M:g} m of that)"))
            if err <= max(RESUME_DONE_M, self._err_before):
                self.resuming = False
            else:
                cmd = (max(-RESUME_SPEED_MPS, min(RESUME_SPEED_MPS, cmd[0])), cmd[1])
        if not self.is_leader and not self.resuming:
            self._err_before = err
        return Decision(mode, k, cmd, xi_d, err, res, leader, step_s)
