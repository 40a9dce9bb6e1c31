"""The daemon's worker thread: a start parsed and checked, its controllers built, the mission
handed to the daemon (`Daemon.install`, under its lock); a formation change applied. Off the
control path and off Zenoh's threads, so that neither waits for a mission being built. A
component of `p3dx.fleet.daemon.Daemon` (it has the daemon, whose config, robot and state it
reads)."""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

log = logging.getLogger("p3dx.daemon")


class MissionWorker:
    """One thread, one queue of ("start" | "formation", (message, ref)) items."""

    def __init__(self, daemon: Any) -> None:
        self.d = daemon
        self._work: queue.Queue[tuple[str, Any] | None] = queue.Queue()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="p3dx-daemon-worker",
                                        daemon=True)
        self._thread.start()

    def put(self, kind: str, arg: Any) -> None:
        self._work.put((kind, arg))

    def stop(self) -> None:
        self._work.put(None)

    def join(self, timeout: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def drain(self) -> None:
        """Wait until everything queued is handled (tests)."""
        self._work.join()

    def _run(self) -> None:
        d = self.d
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
                        with d.lock:
                            d.pending.pop(arg[0].id, None)
                elif kind == "formation":
                    self._change_formation(*arg)
            except Exception as exc:  # noqa: BLE001 - report, keep serving
                log.exception("%s failed", kind)
                d.event("error", f"{kind} failed: {exc}")
            finally:
                self._work.task_done()

    def _start_mission(self, msg: Any, ref: str) -> None:
        d = self.d
        from p3dx import fleet as FL
        from p3dx.control.mission import MissionError

        now = time.time()
        if msg.id == d.mission_id and d.role is not None:
            d.event("info", f"mission {msg.id}: already running", ref)
            return
        if msg.start_t < now - 0.5:
            d.refuse(f"mission {msg.id}: start time passed {now - msg.start_t:.1f} s ago",
                         ref)
            return
        if msg.start_t > now + d.cfg.max_start_ahead_s:
            d.refuse(f"mission {msg.id}: start more than {d.cfg.max_start_ahead_s:g} s "
                         "ahead", ref)
            return
        source = f"mission {msg.id} from {msg.sender}"
        try:
            data = FL.mission_data(msg.mission_yaml, source)
            mission = FL.mission_from_text(msg.mission_yaml, source,
                                           max_duration_s=d.cfg.max_mission_s)
        except MissionError as exc:
            d.refuse(f"rejected: {exc}", ref)
            return
        names = [r.name for r in mission.robots]
        if d.name not in names:
            with d.lock:
                cancelled = d.taken_back(msg.id)
                if not cancelled:
                    d.mission_id = msg.id
                    d.mission_robots = None
                    d.mode = "idle"
                    d.cleared(msg)
            if cancelled:
                d.refuse_cancelled(msg.id, ref)
            else:
                d.event("info", f"mission {msg.id}: this robot is not in it; idle", ref)
            return
        index = names.index(d.name)
        gap_refusal = self._far_from_start(mission, index, msg.id)
        if gap_refusal is not None:
            d.refuse(gap_refusal, ref)
            return
        from p3dx.fleet.clock import refusal

        with d.lock:
            clocks = refusal(d.clocks, [n for n in names if n != d.name], now,
                             d.cfg.max_clock_offset_s)
            # A follower runs its mission on its leader's clock: the start is when the
            # leader's clock reads it (both steps then see one mission time).
            start_t = msg.start_t if index == 0 else d.clocks.to_local(names[0], msg.start_t,
                                                                       now)
        if clocks is not None:
            d.refuse(f"mission {msg.id}: rejected (clock): {clocks}", ref)
            return
        robot = d.robot
        last = d.last_sip_wall or now
        phase = (last - start_t) % mission.t0_s
        # The controllers are built here, outside the lock: an e-stop or a stop arriving
        # meanwhile acts at once, and cancels this start (checked below, under the lock).
        role = FL.FormationRole(
            mission, index, start_t=start_t, phase_s=phase, theta=robot.params.theta,
            a=d.a_m, v_max=d.v_max, w_max=d.w_max, accel=d.accel, mission_id=msg.id)
        d.follow(None if index == 0 else names[0], mission)
        with d.lock:
            cancelled = d.taken_back(msg.id)
            replaced = None if cancelled else d.mission_id if d.role is not None else None
        if cancelled:
            d.refuse_cancelled(msg.id, ref)
            return
        if replaced is not None:  # a new mission replaces whatever runs
            d.stop(f"new mission {msg.id}", cancel=False)
        with d.lock:
            latched = None
            if d.taken_back(msg.id):  # cancelled while the old mission was stopped
                cancelled = True
            else:
                latched = d.latched_refusal(msg)  # an e-stop learned meanwhile
                if latched is None:
                    d.install(role, msg.id, data, mission, index, robot)
                    d.cleared(msg)
        if cancelled:
            d.refuse_cancelled(msg.id, ref)
            return
        if latched is not None:
            d.refuse(latched, ref)
            return
        if d.ros2 is not None:  # off the lock: the control step does not wait for it
            d.ros2.mission_started(mission, start_t)
        what = "leader" if index == 0 else f"follower {index} of {names[0]}"
        d.event("info", f"mission {msg.id} ({mission.name}, {mission.duration_s:g} s): "
                           f"{what}; starts in {start_t - time.time():.2f} s", ref)

    def _change_formation(self, msg: Any, ref: str) -> None:
        d = self.d
        from p3dx import fleet as FL
        from p3dx.control.mission import MissionError

        role = d.role
        if role is None or msg.id != d.mission_id:
            d.event("info", f"formation change for mission {msg.id}: not running it", ref)
            return
        now_s = time.time() - role.start_t
        if msg.t_s < now_s:
            d.refuse(f"formation change at t = {msg.t_s:g} s: mission time is already "
                         f"{now_s:.1f} s", ref)
            return
        try:
            data, mission = FL.apply_formation_change(d.mission_data, msg,
                                                      f"formation change from {msg.sender}")
        except MissionError as exc:
            d.refuse(str(exc), ref)
            return
        with d.lock:
            if d.role is role:
                role.change_formation(mission)
                d.mission_data = data
        d.event("info", f"formation change at t = {msg.t_s:g} s (blend {msg.blend_s:g} s)",
                   ref)
    def _far_from_start(self, mission: Any, index: int, mission_id: str) -> str | None:
        """Why the mission must be refused if its reference starts far from this robot: its
        place at t = 0 against where the robot stands (with a pose in the config, its
        odometry is in the fleet's frame), else against its start in the mission (where the
        odometry will say it stands)."""
        d = self.d
        from p3dx.control.feasibility import MAX_START_GAP_M
        from p3dx.fleet.missions import start_gap

        own = d.last_own
        at = (float(own[0]), float(own[1])) if d.cfg.pose is not None and own is not None \
            else mission.robots[index].start[:2]
        gap = start_gap(mission, index, at)
        if gap <= MAX_START_GAP_M:
            return None
        return (f"mission {mission_id}: this robot's place at t = 0 is {gap:.3g} m from where "
                f"it stands (at most {MAX_START_GAP_M:g} m: the reference starts far from the "
                "robots)")

