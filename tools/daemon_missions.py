"""The missions part of `p3dx daemon` (its worker thread): a start parsed, its controllers
built and installed, the leader followed, a formation change applied; off the control path
and off Zenoh's threads, so that neither waits for a mission being built. Mixed into
`p3dx.tools.daemon.Daemon`, whose state (lock, robot, bus, role …) it uses."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

log = logging.getLogger("p3dx.daemon")


@dataclass
class FollowedLeader:
    """The leader a follower follows in its mission: its states and liveliness."""

    name: str
    tracker: Any
    subs: list[Any]
    presence: Any  # p3dx.fleet.restarts.LeaderPresence: has it left the mission?


class MissionWorker:
    """The worker thread's methods of `Daemon`; they use its attributes (see there)."""

    def drain(self) -> None:
        """Wait until the worker has handled everything queued (tests)."""
        self._work.join()

    def _run_worker(self) -> None:
        while True:
            item = self._work.get()
            if item is None:
                self._work.task_done()
                return
            kind, arg = item
            try:
                if kind == "start":
                    try:
                        self._start_mission(*arg)
                    finally:
                        with self._lock:
                            self._pending.pop(arg[0].id, None)
                elif kind == "formation":
                    self._change_formation(*arg)
            except Exception as exc:  # noqa: BLE001 - report, keep serving
                log.exception("%s failed", kind)
                self.event("error", f"{kind} failed: {exc}")
            finally:
                self._work.task_done()

    def _start_mission(self, msg: Any, ref: str) -> None:
        from p3dx import fleet as FL
        from p3dx.control.mission import MissionError

        now = time.time()
        if msg.id == self.mission_id and self.role is not None:
            self.event("info", f"mission {msg.id}: already running", ref)
            return
        if msg.start_t < now - 0.5:
            self._refuse(f"mission {msg.id}: start time passed {now - msg.start_t:.1f} s ago",
                         ref)
            return
        if msg.start_t > now + self.cfg.max_start_ahead_s:
            self._refuse(f"mission {msg.id}: start more than {self.cfg.max_start_ahead_s:g} s "
                         "ahead", ref)
            return
        source = f"mission {msg.id} from {msg.sender}"
        try:
            data = FL.mission_data(msg.mission_yaml, source)
            mission = FL.mission_from_text(msg.mission_yaml, source,
                                           max_duration_s=self.cfg.max_mission_s)
        except MissionError as exc:
            self._refuse(f"rejected: {exc}", ref)
            return
        names = [r.name for r in mission.robots]
        if self.name not in names:
            with self._lock:
                cancelled = self._taken_back(msg.id)
                if not cancelled:
                    self.mission_id = msg.id
                    self.mission_robots = None
                    self.mode = "idle"
                    self._cleared(msg)
            if cancelled:
                self._refuse_cancelled(msg.id, ref)
            else:
                self.event("info", f"mission {msg.id}: this robot is not in it; idle", ref)
            return
        index = names.index(self.name)
        gap_refusal = self._far_from_start(mission, index, msg.id)
        if gap_refusal is not None:
            self._refuse(gap_refusal, ref)
            return
        robot = self.robot
        last = self._last_sip_wall or now
        phase = (last - msg.start_t) % mission.t0_s
        # The controllers are built here, outside the lock: an e-stop or a stop arriving
        # meanwhile acts at once, and cancels this start (checked below, under the lock).
        role = FL.FormationRole(
            mission, index, start_t=msg.start_t, phase_s=phase, theta=robot.params.theta,
            a=self._a, v_max=self.v_max, w_max=self.w_max, accel=self.accel, mission_id=msg.id)
        self._follow(None if index == 0 else names[0], mission)
        with self._lock:
            cancelled = self._taken_back(msg.id)
            replaced = None if cancelled else self.mission_id if self.role is not None else None
        if cancelled:
            self._refuse_cancelled(msg.id, ref)
            return
        if replaced is not None:  # a new mission replaces whatever runs
            self.stop(f"new mission {msg.id}", cancel=False)
        with self._lock:
            latched = None
            if self._taken_back(msg.id):  # cancelled while the old mission was stopped
                cancelled = True
            else:
                latched = self._latched_refusal(msg)  # an e-stop learned meanwhile
                if latched is None:
                    self._install(role, msg.id, data, mission, index, robot)
                    self._cleared(msg)
        if cancelled:
            self._refuse_cancelled(msg.id, ref)
            return
        if latched is not None:
            self._refuse(latched, ref)
            return
        if self.ros2 is not None:  # off the lock: the control step does not wait for it
            self.ros2.mission_started(mission, msg.start_t)
        what = "leader" if index == 0 else f"follower {index} of {names[0]}"
        self.event("info", f"mission {msg.id} ({mission.name}, {mission.duration_s:g} s): "
                           f"{what}; starts in {msg.start_t - time.time():.2f} s", ref)

    def _far_from_start(self, mission: Any, index: int, mission_id: str) -> str | None:
        """Why the mission must be refused if its reference starts far from this robot: its
        place at t = 0 against where the robot stands (with a pose in the config, its
        odometry is in the fleet's frame), else against its start in the mission (where the
        odometry will say it stands)."""
        from p3dx.control.feasibility import MAX_START_GAP_M
        from p3dx.fleet.missions import start_gap

        own = self._last_own
        at = (float(own[0]), float(own[1])) if self.cfg.pose is not None and own is not None \
            else mission.robots[index].start[:2]
        gap = start_gap(mission, index, at)
        if gap <= MAX_START_GAP_M:
            return None
        return (f"mission {mission_id}: this robot's place at t = 0 is {gap:.3g} m from where "
                f"it stands (at most {MAX_START_GAP_M:g} m: the reference starts far from the "
                "robots)")

    def _install(self, role: Any, mission_id: str, data: Any, mission: Any, index: int,
                 robot: Any) -> None:
        """Make ``role`` the running mission (lock held: nothing else commands meanwhile)."""
        from p3dx.mission.runner import axle_start

        if self.cfg.pose is None:
            # No fleet frame of its own: the robot stands at its start in this mission.
            robot.reset_odometry(axle_start(mission.robots[index].start, self._a))
        robot.enable_motors()
        self._installed_mono = time.monotonic()
        self.fault = None
        self.outside = None
        self.counters.clear_error()  # a new mission starts with no error of the last one
        self.role = role
        self.mission_id = mission_id
        self.mission_robots = tuple(r.name for r in mission.robots)
        self.mission_data = data
        self.estopped = False
        self.mode = "waiting"
        from p3dx.fleet.outage import FollowersWatch

        # The leader's followers: silence counts from the mission's start (a follower still
        # building it is not gone).
        self.followers = None if index != 0 else FollowersWatch(
            self.mission_robots[1:],
            time.monotonic() + max(0.0, role.start_t - time.time()))
        self.last_k = None
        self.last_err = None
        # What the log holds from here on, until its /mission/end (one clock: the wall's;
        # start_t is the wall time of the mission's t_s = 0).
        self._log("/mission/info", time.time(), {
            "robot": self.name, "mission": mission_id, "name": mission.name,
            "description": mission.description, "source": str(mission.source),
            "duration_s": mission.duration_s, "t0_s": mission.t0_s,
            "robots": [r.name for r in mission.robots], "index": index,
            "start_t": role.start_t}, "p3dx.Mission")

    def _cleared(self, msg: Any) -> None:
        """Start ``msg`` is this daemon's mission now (lock held): the e-stops it names are
        cleared, and every start received before it is superseded for good."""
        self.latch.clear(msg.id, msg.clears)
        self.starts.installed(msg.id)
        self.estopped = False

    def _taken_back(self, mission_id: str) -> bool:
        """Whether an e-stop or stop received after this start cancelled it (lock held);
        the start is no longer in flight either way."""
        self._pending.pop(mission_id, None)
        return mission_id in self._cancelled

    def _refuse_cancelled(self, mission_id: str, ref: str) -> None:
        what = self._cancelled.get(mission_id, "stop")
        self._refuse(f"mission {mission_id}: cancelled by the {what} received after its start; "
                     "not started", ref)

    def _follow(self, leader: str | None, mission: Any) -> None:
        from p3dx import fleet as FL

        old, self.leader = self.leader, None
        if old is not None:
            for sub in old.subs:
                self.bus.unsubscribe(sub)
        if leader is None:
            return
        from p3dx.fleet.restarts import LeaderPresence

        tracker = FL.LeaderTracker(self.cfg.leader_timeout_cycles * mission.t0_s)
        self.leader = FollowedLeader(leader, tracker, [], LeaderPresence())
        self.leader.subs.append(self.bus.subscribe(FL.state_key(self.cfg.fleet, leader),
                                                   self._on_leader_state))
        self.leader.subs.append(self.bus.watch_alive(leader, self._on_leader_alive))

    def _change_formation(self, msg: Any, ref: str) -> None:
        from p3dx import fleet as FL
        from p3dx.control.mission import MissionError

        role = self.role
        if role is None or msg.id != self.mission_id:
            self.event("info", f"formation change for mission {msg.id}: not running it", ref)
            return
        now_s = time.time() - role.start_t
        if msg.t_s < now_s:
            self._refuse(f"formation change at t = {msg.t_s:g} s: mission time is already "
                         f"{now_s:.1f} s", ref)
            return
        try:
            data, mission = FL.apply_formation_change(self.mission_data, msg,
                                                      f"formation change from {msg.sender}")
        except MissionError as exc:
            self._refuse(str(exc), ref)
            return
        with self._lock:
            if self.role is role:
                role.change_formation(mission)
                self.mission_data = data
        self.event("info", f"formation change at t = {msg.t_s:g} s (blend {msg.blend_s:g} s)",
                   ref)
