"""One robot's part of the fleet, on the robot's own computer: :class:`Daemon`.

It connects the robot, joins the fleet's Zenoh network, publishes the robot's state on every
SIP (10 Hz) on ``p3dx/<fleet>/<robot>/state`` with a liveliness token
``p3dx/<fleet>/<robot>/alive``, and obeys ``p3dx/<fleet>/mission`` (start, stop, formation,
e-stop). In a mission it runs its role on its own SIPs: the leader follows the reference, a
follower the decentralised formation law on its own state and the leader's state aligned to
its SIP time. The network supplies only leader states and mission control: the commands are
this daemon's own, clamped to the robot's limits (and the config's). `Daemon.close` stops
the robot and closes the link (stop, ENABLE 0, CLOSE). Everything is logged to MCAP if a log
is given.

Its parts: the worker thread that builds and installs missions (`p3dx.fleet.worker`, a
component it has), the e-stop latch and start ledger (`p3dx.fleet.latch`), what a robot that
loses its fleet does (`p3dx.fleet.outage`), what a restart during a mission means
(`p3dx.fleet.restarts`). ``p3dx daemon CONFIG`` (tools/daemon.py) runs one.
"""

from __future__ import annotations

import logging
import math
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from p3dx.fleet.config import ConfigError
from p3dx.log.rotating import Rotation

log = logging.getLogger("p3dx.daemon")

_RUNNING_MODES = ("waiting", "track", "posture")
#: what the robot itself says, checked on every SIP of a running mission: each ends this
#: robot's part (stopped, never re-enabled by the daemon) and is the mode its state reports,
#: so that followers stop on a leader that cannot move
_ROBOT_FAULTS = ("lost", "motors-off", "stalled", "estop")
#: motors may read off in the SIPs just after ENABLE 1 (s)
_ENABLE_GRACE_S = 0.5
#: how many cancelled mission ids a daemon remembers (re-sent copies of their starts refused)
_MAX_CANCELLED = 256


@dataclass
class FollowedLeader:
    """The leader a follower follows in its mission: its states and liveliness."""

    name: str
    tracker: Any
    subs: list[Any]
    presence: Any  # p3dx.fleet.restarts.LeaderPresence: has it left the mission?


class Daemon:
    """The robot, the bus and the role, wired together (see the module doc).

    Threads: the robot's reader thread runs `on_sip` (the control step and the state
    publication); Zenoh's threads run the message handlers (stop and e-stop act at once); a
    worker thread parses missions and builds controllers, so neither of the others waits for
    that. One lock orders commands: nothing commands the robot after an e-stop.
    """

    def __init__(self, cfg: Any, *, log_file: str | None = None,
                 echo: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.name = cfg.robot
        self.echo = echo
        self.robot: Any = None
        self.bus: Any = None
        self.writer: Any = None
        self._log_file = log_file
        self.lock = threading.RLock()
        from p3dx.fleet.worker import MissionWorker

        #: builds and installs missions in its own thread (off the control path)
        self.worker = MissionWorker(self)
        self.role: Any = None
        self.mission_id: str | None = None
        self.mission_data: Any = None
        #: the robots of mission_id (leader first) when this robot is one of them
        self.mission_robots: tuple[str, ...] | None = None
        #: a mission this robot is in that runs without this daemon (it restarted during
        #: it): (mission id, what the state's error says, monotonic time last heard)
        self.outside: tuple[str, str, float] | None = None
        self.mode = "idle"
        self.estopped = False
        from p3dx.fleet.latch import EStopLatch, StartLedger

        #: the e-stops this daemon knows (latched until a start names them) and the starts
        #: it received (a superseded one never runs again); see `p3dx.fleet.latch`
        self.latch = EStopLatch()
        self.starts = StartLedger()
        #: this process among daemons of the same robot name (random) and its start
        self.instance = secrets.token_hex(6)
        self._born = time.monotonic()
        # Starts received and not yet installed (id -> ref), and the ids an e-stop or a stop
        # cancelled: an e-stop wins over every start received before it, even one whose
        # controllers are still being built, and over copies of it re-sent later.
        self.pending: dict[str, str] = {}
        self._cancelled: OrderedDict[str, str] = OrderedDict()
        self.leader: FollowedLeader | None = None
        #: the leader's watch over its followers (`p3dx.fleet.outage`), while it leads
        self.followers: Any = None
        #: another daemon publishing as this robot: (its instance, its uptime s, monotonic
        #: time last heard, whether this daemon started after it)
        self.duplicate: tuple[str, float, float, bool] | None = None
        self.last_cmd = (0.0, 0.0)
        #: why this robot's part of the mission ended on its own (link, motors, stall,
        #: e-stop button); reported in the state's error until the next start
        self.fault: str | None = None
        self._installed_mono = 0.0
        self.last_own: Any = None
        self.last_k: int | None = None
        self.last_err: float | None = None
        self._seq = 0
        self._event_seq = 0
        self.last_sip_wall: float | None = None
        self.a_m = 0.2
        self.v_max = self.w_max = 0.0
        self.accel: tuple[float, float] | None = None
        from p3dx.fleet import Counters

        self.counters = Counters()
        from p3dx.fleet.rejections import RejectionLog

        self.rejections = RejectionLog()
        self._rejections_lock = threading.Lock()
        self.ros2: Any = None  # p3dx.ros2.mission.DaemonBridge with a `ros2:` config section
        self._closed = False
        self._security_warned: dict[str, float] = {}
        from p3dx.fleet.clock import ClockBook

        #: each peer's clock, measured on the bus (`p3dx.fleet.clock`); under self.lock
        self.clocks = ClockBook(self.name)
        self._clock_stop = threading.Event()

    # -- life cycle -------------------------------------------------------------------------

    def start(self) -> None:
        from p3dx import fleet as FL
        from p3dx.driver import Robot

        cfg = self.cfg
        if self._log_file:
            from p3dx.log.rotating import RotatingLog

            # a new file by size or age, the oldest deleted: weeks of uptime in bounded memory
            self.writer = RotatingLog(self._log_file, self.name,
                                      getattr(cfg, "log_rotation", None) or Rotation())
        if getattr(cfg, "ros2", None) is not None:
            # DDS first: a CYCLONEDDS_URI Cyclone refuses is reported before the robot moves
            self.ros2 = _ros2_bridge(cfg.ros2)
        # p3dx.driver.ConnectError (the robot does not answer) goes to the caller
        robot = Robot.connect(cfg.url, params=cfg.params, log=self.writer,
                              name=self.name, initial_pose=cfg.pose or (0.0, 0.0, 0.0))
        self.robot = robot
        try:
            bus = FL.Bus(cfg.fleet, cfg.bus)
        except Exception as exc:  # zenoh.ZError: an endpoint in use, a bad locator …
            raise ConfigError(f"zenoh: {zenoh_error(exc)}") from None
        self.attach(robot, bus)

    def attach(self, robot: Any, bus: Any) -> None:
        """Wire a connected robot (a `p3dx.driver.Robot`) and a bus (a `p3dx.fleet.Bus`)."""
        from p3dx import fleet as FL

        cfg = self.cfg
        self.robot = robot
        lim = robot.limits
        robot.set_limits(**lim.ramps_at_top())
        self.a_m = robot.params.a_m
        self.v_max = min(lim.trans_vel_max_mps, cfg.v_max_mps or math.inf)
        self.w_max = min(lim.rot_vel_max_radps, cfg.w_max_radps or math.inf)
        self.accel = (lim.trans_accel_top_mps2, lim.rot_accel_top_radps2)
        self.bus = bus
        self.worker.start()
        self.bus.subscribe(FL.mission_key(cfg.fleet), self.on_control)
        # Every robot's state: a daemon that (re)starts while a mission it is in runs hears
        # so from its peers (it never joins it: see `_on_peer_state`).
        self.bus.subscribe(f"p3dx/{cfg.fleet}/*/state", self._on_peer_state)
        self.bus.declare_alive(self.name)
        self.bus.subscribe(f"p3dx/{cfg.fleet}/*/clock", self._on_clock)
        threading.Thread(target=self._clock_loop, name="p3dx-daemon-clock", daemon=True).start()
        if cfg.bus.security is not None:
            self.bus.watch_links(self._on_link)
        robot.on_event(self._on_robot_event)
        robot.on_state(self.on_sip)
        if getattr(cfg, "ros2", None) is not None:
            if self.ros2 is None:
                self.ros2 = _ros2_bridge(cfg.ros2)
            self.ros2.attach(robot)

    def close(self) -> None:
        """Stop the robot, close the link (stop, ENABLE 0, CLOSE), leave the bus."""
        if self._closed:
            return
        self._closed = True
        self._clock_stop.set()
        with self.lock:
            self._end_mission("closed", "daemon stopping")
            self.mode = "stopped"
        if self.robot is not None:
            self.robot.stop()
        if self.bus is not None:
            try:
                self.event("info", "daemon stopping")
            finally:
                self.bus.close()
        self.worker.stop()
        if self.ros2 is not None:
            self.ros2.close()
        if self.robot is not None:
            self.robot.close()
        self.worker.join(2.0)
        self._flush_rejections(final=True)
        if self.writer is not None:
            self.writer.close()

    # -- missions (the worker builds them, these install them) ---------------------------

    def drain(self) -> None:
        """Wait until the worker has handled everything queued (tests)."""
        self.worker.drain()

    def install(self, role: Any, mission_id: str, data: Any, mission: Any, index: int,
                 robot: Any) -> None:
        """Make ``role`` the running mission (lock held: nothing else commands meanwhile)."""
        from p3dx.mission.runner import axle_start

        if self.cfg.pose is None:
            # No fleet frame of its own: the robot stands at its start in this mission.
            robot.reset_odometry(axle_start(mission.robots[index].start, self.a_m))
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

    def cleared(self, msg: Any) -> None:
        """Start ``msg`` is this daemon's mission now (lock held): the e-stops it names are
        cleared, and every start received before it is superseded for good."""
        self.latch.clear(msg.id, msg.clears)
        self.starts.installed(msg.id)
        self.estopped = False

    def taken_back(self, mission_id: str) -> bool:
        """Whether an e-stop or stop received after this start cancelled it (lock held);
        the start is no longer in flight either way."""
        self.pending.pop(mission_id, None)
        return mission_id in self._cancelled

    def refuse_cancelled(self, mission_id: str, ref: str) -> None:
        what = self._cancelled.get(mission_id, "stop")
        self.refuse(f"mission {mission_id}: cancelled by the {what} received after its start; "
                     "not started", ref)

    def follow(self, leader: str | None, mission: Any) -> None:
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

    # -- output -----------------------------------------------------------------------------

    def event(self, level: str, text: str, ref: str | None = None) -> None:
        from p3dx import fleet as FL

        now = time.time()
        if self.echo is not None:
            self.echo(f"{self.name}: {level}: {text}")
        self._log("/fleet/event", now, {"robot": self.name, "level": level, "text": text,
                                        "ref": ref}, "p3dx.MissionEvent")
        if self.bus is None:
            return
        self._event_seq += 1
        msg = FL.EventMsg(self.name, now, self._event_seq, level, text[:FL.MAX_TEXT], ref)
        try:
            self.bus.publish(FL.event_key(self.cfg.fleet, self.name), FL.encode(msg))
        except Exception:  # noqa: BLE001 - the bus closing under us
            log.debug("event not published", exc_info=True)

    def _log(self, topic: str, t: float, obj: dict[str, Any], schema: str) -> None:
        if self.writer is None:
            return
        try:
            self.writer.message(topic, t, obj, schema)
        except Exception:  # noqa: BLE001 - a failing log must not stop the robot
            log.exception("log write failed")

    def _reject(self, err: Any, key: str, size: int, *, remember: bool = True) -> None:
        self.counters.reject(err, remember=remember)
        if err.reason in ("auth", "role"):
            # Security refusals also go to stderr (a daemon may run without an MCAP log),
            # at most one per reason every 10 s: a flood of them must not flood the log.
            now = time.monotonic()
            if now - self._security_warned.get(err.reason, -math.inf) >= 10.0:
                self._security_warned[err.reason] = now
                log.warning("%s: refused (%s): %s (more within 10 s are counted, not shown)",
                            self.name, err.reason, err.text)
        # In the log: the first of each reason per second in full, the others summed up
        # (`p3dx.fleet.rejections`): a flood must not fill the disk.
        now = time.time()
        with self._rejections_lock:
            full, summary = self.rejections.add(err.reason, now)
        if summary is not None:
            self._log_rejections(summary, now)
        if full:
            self._log("/fleet/rejected", now,
                      {"robot": self.name, "reason": err.reason, "text": err.text, "key": key,
                       "bytes": size}, "p3dx.Event")

    def _log_rejections(self, summary: dict[str, Any], now: float) -> None:
        self._log("/fleet/rejected/summary", now, {"robot": self.name, **summary},
                  "p3dx.Event")

    def _flush_rejections(self, *, final: bool = False) -> None:
        now = time.time()
        with self._rejections_lock:
            summary = self.rejections.flush(now, final=final)
        if summary is not None:
            self._log_rejections(summary, now)

    def refuse(self, text: str, ref: str) -> None:
        """A well-formed control message that cannot be obeyed (a bad mission, a start in
        the past …): counted as rejected ("mission"), logged, reported as an error event."""
        from p3dx.fleet import MessageError

        # Answered to its sender (the event): counted, but no error left in the state.
        self._reject(MessageError("mission", text), "mission", 0, remember=False)
        self.event("error", text, ref)

    # -- the control step (robot reader thread) ---------------------------------------------

    def on_sip(self, st: Any) -> None:
        try:
            self._flush_rejections()
            self._on_sip(st)
        except Exception:
            # A bug must not leave the robot driving on its last command.
            log.exception("control step failed; stopping the robot")
            with self.lock:
                self._end_mission("failed", "control step failed")
                self.mode = "stopped"
            self.robot.stop()
            self.event("error", "control step failed; robot stopped (see the daemon's log)")

    def _on_sip(self, st: Any) -> None:
        from p3dx.mission.runner import offset_state

        wall_offset = time.time() - time.monotonic()
        t_sip = st.t + wall_offset
        self.last_sip_wall = t_sip
        own = offset_state(st, self.a_m)
        self.last_own = own
        decision = None
        leader_name = None
        t_use = None
        fault = None
        with self.lock:
            role = self.role
            if role is not None and not self.estopped and self.mode not in ("waiting",):
                fault = self._robot_fault(st)
                if fault is not None:
                    self._abort(*fault)
                    role = None
            if role is not None and not self.estopped:
                aligned = None
                if not role.is_leader and self.leader is not None:
                    aligned = self.leader.tracker.aligned(t_sip)
                    leader_name = self.leader.name
                was = self.mode
                t_use = time.time()
                decision = role.step(t_sip, own, aligned)
                if role.is_leader and decision.end is None:
                    decision = self._leader_alone(role, decision)
                if decision.command is not None:
                    self.robot.set_velocity(*decision.command)
                    self.last_cmd = decision.command
                if decision.mode != "skip":
                    self.mode = decision.mode
                    self.last_k = decision.k
                    self.last_err = decision.err_m
                if decision.end is not None:
                    # It lost its fleet: its part ends, stopped; nothing resumes it.
                    fault = ("stopped", decision.end)
                    self._abort("stopped", decision.end)
                    self.fault += "; start a new mission"
                elif role.finished:
                    self._end_mission("done", "mission complete")
                    self.mode = "done"
                mode_changed = (was, self.mode)
            else:
                mode_changed = (self.mode, self.mode)
        if fault is not None:
            self.event("error" if fault[0] != "stopped" else "warning", self.fault or fault[1])
        t_cmd = self.robot.last_tx_time if decision and decision.command else None
        # The state goes out right after the command: the followers get it at once.
        msg = self._publish_state(t_sip, own, st.battery_v)
        self._after_step(msg, decision, st, t_cmd, t_use, mode_changed, leader_name, role)
        if self.ros2 is not None and decision is not None and role is not None:
            self.ros2.step(role.full, decision.k, decision.xi_d)

    def _publish_state(self, t_sip: float, own: Any, battery_v: float | None) -> Any:
        from p3dx import fleet as FL

        self._seq += 1
        role = self.role
        msg = FL.StateMsg(
            sender=self.name, t=time.time(), seq=self._seq, t_sip=t_sip, state=own,
            a_m=self.a_m, mode=self.mode, cmd=self.last_cmd,
            mission=self.mission_id, k=self.last_k,
            t_s=None if role is None else t_sip - role.start_t, err_m=self.last_err,
            rejected=self.counters.total_rejected,
            error=(self.fault or self._duplicate_text() or self.counters.last_error
                   or self._outside_text() or "")[:FL.MAX_TEXT] or None,
            battery_v=battery_v, robots=self.mission_robots, estop=self.latch.latest,
            instance=self.instance, up_s=round(time.monotonic() - self._born, 3))
        self.bus.publish(FL.state_key(self.cfg.fleet, self.name), FL.encode(msg))
        return msg

    def _end_mission(self, how: str, reason: str) -> None:
        """No role runs from here (lock held). A running mission's end is logged: with its
        ``/mission/info`` it delimits the mission in the log (`p3dx plot` draws each apart)."""
        role, self.role = self.role, None
        self.followers = None
        if role is None:
            return
        now = time.time()
        self._log("/mission/end", now, {
            "robot": self.name, "mission": self.mission_id, "how": how, "reason": reason,
            "t_s": now - role.start_t, "k": self.last_k}, "p3dx.MissionEvent")

    def _leader_alone(self, role: Any, decision: Any) -> Any:
        """The leader's step, unless none of its followers was heard running the mission
        for FOLLOWERS_GONE_S (lock held): then its part ends."""
        from p3dx.fleet.outage import FOLLOWERS_GONE_S

        watch = self.followers
        if watch is None or decision.mode in ("skip", "waiting", "done"):
            return decision
        now = time.monotonic()
        watch.own_step(now)
        if not watch.gone(now):
            return decision
        import dataclasses

        return dataclasses.replace(decision, mode="stopped", command=(0.0, 0.0), end=(
            f"no follower heard running the mission for {now - watch.last_heard:.1f} s (cut "
            f"off, stopped or restarted; a leader waits {FOLLOWERS_GONE_S:g} s at most)"))

    def _robot_fault(self, st: Any) -> tuple[str, str] | None:
        """The robot's own reason it cannot run the mission, from this SIP."""
        if getattr(st, "estop", False):
            return "estop", "the robot's e-stop is pressed"
        if getattr(st, "stall_left", False) or getattr(st, "stall_right", False):
            return "stalled", "the robot's motors stalled (blocked?)"
        if not getattr(st, "motors_enabled", True) \
                and time.monotonic() - self._installed_mono > _ENABLE_GRACE_S:
            return "motors-off", "the robot's motors are off (motor button, or the firmware)"
        return None

    def _abort(self, mode: str, why: str) -> None:
        """End this robot's part of the mission on a robot fault (lock held): stop, say why."""
        self._end_mission(mode, why)
        self.mode = mode
        self.last_cmd = (0.0, 0.0)
        self.fault = f"mission {self.mission_id}: {why}; this robot stopped"
        self.robot.stop()

    def _after_step(self, msg: Any, decision: Any, st: Any, t_cmd: float | None,
                    t_use: float | None, mode_changed: tuple[str, str],
                    leader_name: str | None, role: Any) -> None:
        was, now_mode = mode_changed
        if was != now_mode:
            if now_mode == "leader-lost":
                self.event("warning", f"leader {leader_name}: no fresh state for "
                                      f"{self.cfg.leader_timeout_cycles:g} cycles; stopped")
            elif was == "leader-lost" and now_mode in _RUNNING_MODES:
                self.event("info", f"leader {leader_name}: fresh state again; resuming")
            elif now_mode == "done":
                self.event("info", f"mission {self.mission_id}: done; robot stopped")
        if decision is None or decision.mode in ("skip", "waiting"):
            return
        if self.writer is None:
            return
        t = msg.t_sip
        res = decision.result
        lead = decision.leader
        # The role that stepped, not self.role: a stop may have ended it since.
        names = [self.name] if role.is_leader else [role.leader, self.name]
        cycle: dict[str, Any] = {
            "robot": self.name, "k": decision.k, "mode": decision.mode, "t_sip": t,
            "sip_to_cmd_s": (t_cmd - st.t) if t_cmd is not None else None,
            "step_s": decision.step_s,
            "t_use": t_use,  # wall time the leader state was read for the step
            "leader": None if lead is None else {
                "t_sip": lead.sample.t_sip, "t_pub": lead.sample.t_pub,
                "t_rx": lead.sample.t_rx, "age_s": lead.age_s, "state": lead.state},
        }
        self._log(f"/{self.name}/fleet/cycle", t, cycle, "p3dx.FleetCycle")
        if decision.command is not None:
            self._log(f"/{self.name}/command", t,
                      {"uc_mps": decision.command[0], "wc_radps": decision.command[1]},
                      "p3dx.Command")
        if res is not None:
            measured = [list(lead.state), list(msg.state)] if lead is not None \
                else [list(msg.state)]
            self._log("/mission/formation", t, {
                "k": decision.k, "t_s": t - role.start_t,
                "names": names, "robot": self.name, "mission": role.id,
                "xy": [m[:2] for m in measured], "psi": [m[2] for m in measured],
                "measured": measured, "xi_d": res.xi_d, "z": res.z, "zd": res.zd,
                "mode": res.mode,
            }, "p3dx.Formation")

    def _on_robot_event(self, ev: Any) -> None:
        from p3dx.driver import CommandTimeout, Lost, Reconnected

        if isinstance(ev, Lost):
            with self.lock:
                running = self.role is not None
                if running:
                    self._abort("lost", f"robot link lost ({ev.reason})")
                elif not self.estopped:  # an e-stop stays what the state says until cleared
                    self.mode = "lost"
            if running:
                self.event("error", self.fault or "robot link lost")
            else:
                self.event("warning", f"robot link lost: {ev.reason}")
            # No SIP comes while the link is down: say so now, from the last state known.
            if self.last_own is not None and self.last_sip_wall is not None:
                self._publish_state(self.last_sip_wall, self.last_own, None)
        elif isinstance(ev, Reconnected):
            with self.lock:
                if self.mode == "lost":
                    self.mode = "stopped"  # motors off after a reconnection: not running
            self.event("info", "robot link back (motors off; start a new mission)")
        elif isinstance(ev, CommandTimeout):
            pass  # the driver's own safety stop while idle: expected between missions

    # -- the network (Zenoh threads) --------------------------------------------------------

    def on_control(self, payload: bytes, key: str, t_rx: float) -> None:
        from p3dx import fleet as FL

        try:
            msg = FL.decode(payload, FL.MAX_CONTROL_BYTES)
            if isinstance(msg, FL.StateMsg | FL.EventMsg):
                raise FL.MessageError("schema", f"a {msg.type} message on the mission key")
            FL.authorize(self.cfg.bus.security, msg)  # an operator's, with security on
            FL.check_fresh(msg, t_rx, max_skew_s=self.cfg.max_clock_skew_s)
        except FL.MessageError as err:
            self._reject(err, key, len(payload))
            return
        ref = f"{msg.type}:{msg.sender}:{msg.seq}"
        record = {"robot": self.name, "type": msg.type, "sender": msg.sender, "t": msg.t,
                  "seq": msg.seq, "t_rx": t_rx}
        if isinstance(msg, FL.EStopMsg):
            record.update(id=msg.id)
            self.on_estop(msg.id, msg.reason or f"from {msg.sender}", ref)
        elif isinstance(msg, FL.StopMsg):
            with self.lock:
                ours = msg.id is None or msg.id == self.mission_id or msg.id in self.pending
            if ours:
                self.stop(msg.reason or f"from {msg.sender}", ref, mission=msg.id)
            else:
                self.event("info", f"stop for mission {msg.id}: not running it", ref)
        elif isinstance(msg, FL.StartMsg):
            with self.lock:
                cancelled = self._cancelled.get(msg.id)
                refusal = self.starts.refusal(msg.id, msg.sender, msg.t) \
                    or self.latched_refusal(msg) or self._duplicate_refusal(msg)
                if cancelled is None and refusal is None:
                    self.starts.received(msg.id, msg.sender, msg.t)
                    self.pending[msg.id] = ref
            if cancelled is not None:
                self.refuse(f"mission {msg.id}: cancelled by the {cancelled} received after "
                             "it; start a new mission", ref)
            elif refusal is not None:
                self.refuse(refusal, ref)
            else:
                self.worker.put(msg.type, (msg, ref))
        else:
            self.worker.put(msg.type, (msg, ref))
        if isinstance(msg, FL.StartMsg):
            record.update(id=msg.id, start_t=msg.start_t, source=msg.source,
                          mission_yaml=msg.mission_yaml)
        elif isinstance(msg, FL.FormationMsg):
            record.update(id=msg.id, t_s=msg.t_s, shape=msg.shape, blend_s=msg.blend_s)
        self._log("/fleet/control", t_rx, record, "p3dx.MissionEvent")

    def _cancel(self, what: str, mission: str | None = None) -> None:
        """Cancel ``mission`` (None: the running one and every start in flight); call with
        the lock held."""
        ids = [mission] if mission is not None else [*self.pending, self.mission_id]
        for mid in ids:
            if mid is not None:
                self._cancelled[mid] = what
                self._cancelled.move_to_end(mid)
        while len(self._cancelled) > _MAX_CANCELLED:
            self._cancelled.popitem(last=False)

    def _on_link(self, common_name: str | None, where: str, up: bool) -> None:
        """With security: a peer with a fleet certificate but no role is counted and
        reported (Zenoh's access control drops what it sends without telling us)."""
        from p3dx import fleet as FL

        err = FL.security.peer_refusal(self.cfg.bus.security, common_name, where) \
            if up else None
        if err is not None:
            self._reject(err, "link", 0)
            self.event("warning", err.text)

    def latched_refusal(self, msg: Any) -> str | None:
        """Why start ``msg`` may not clear the e-stop latched here (lock held)."""
        if self.latch.allows(msg.clears):
            return None
        return (f"mission {msg.id}: e-stop {self.latch.latched} is latched here; a start "
                "clears only the e-stops it names (p3dx fleet start names those the robots' "
                "states carry)")

    def on_estop(self, estop_id: str, reason: str, ref: str | None = None) -> None:
        """An e-stop from an operator: latched if new; a copy of a known one is answered and
        changes nothing (re-sent copies, replays: an e-stop is known by its id, not by when
        it was stamped)."""
        with self.lock:
            status = self.latch.status(estop_id)
            by = self.latch.cleared_by(estop_id)
        if status == "new":
            self.estop(reason, ref, estop_id)
        elif status == "latched":
            self.event("warning", f"E-STOP {estop_id} ({reason}): latched", ref)
        else:
            self.event("info", f"e-stop {estop_id}: cleared by start {by} since; not latched "
                               "again", ref)

    def estop(self, reason: str, ref: str | None = None, estop_id: str | None = None) -> None:
        from p3dx.fleet import new_id

        with self.lock:
            if not self.latch.latch(estop_id or new_id(f"{self.name}-estop")):
                return  # known already: latched or cleared since
            self._cancel("e-stop")
            self.estopped = True
            self._end_mission("estop", reason)
            self.mode = "estop"
            self.last_cmd = (0.0, 0.0)
            self.robot.e_stop()
            latched = self.latch.latched
        self.event("warning", f"E-STOP {latched} ({reason})", ref)

    def _learn_estop(self, msg: Any) -> None:
        """A peer's state carries an e-stop this daemon does not know: it was away when it
        was issued (cut off, restarted): latched now, before anything else of that state is
        used. Never clears one."""
        if msg.estop is None:
            return
        with self.lock:
            new = self.latch.status(msg.estop) == "new"
        if new:
            self.estop(f"e-stop {msg.estop} learned from {msg.sender}'s state: issued while "
                       "this daemon was away", None, msg.estop)

    def stop(self, reason: str, ref: str | None = None, *, mission: str | None = None,
             cancel: bool = True) -> None:
        with self.lock:
            if cancel:
                self._cancel("stop", mission)
            running = self.role is not None
            self._end_mission("stopped", reason)
            if self.mode != "estop":
                self.mode = "stopped"
            self.last_cmd = (0.0, 0.0)
            self.robot.stop()
        self.event("info", f"stopped ({reason})" if running else f"stop ({reason}): idle", ref)

    def _on_leader_state(self, payload: bytes, key: str, t_rx: float) -> None:
        from p3dx import fleet as FL

        leader = self.leader
        if leader is None:
            return
        try:
            msg = FL.decode(payload, FL.MAX_STATE_BYTES)
            if not isinstance(msg, FL.StateMsg):
                raise FL.MessageError("schema", f"a {msg.type} message on a state key")
            if msg.sender != FL.robot_of_key(key):
                raise FL.MessageError("sender", f"state from {msg.sender} on {key}")
            FL.authorize(self.cfg.bus.security, msg)  # a robot of the fleet's
            self._learn_estop(msg)  # before the state is used, whatever its clock says
            FL.check_fresh(msg, t_rx, max_skew_s=self.cfg.max_clock_skew_s)
            if msg.t_sip > t_rx + self.cfg.max_clock_skew_s:
                raise FL.MessageError("clock", "leader state measured in the future")
        except FL.MessageError as err:
            self._reject(err, key, len(payload))
            return
        # Only a leader running this mission gives usable state; anything else ages out and
        # the follower stops (a leader stopped, e-stopped or on another mission).
        if msg.mission != self.mission_id:
            self._leader_off_mission(leader, msg)
            return
        leader.presence.on_mission()
        if msg.mode not in _RUNNING_MODES:
            if msg.mode in _ROBOT_FAULTS + ("stopped", "done", "idle"):
                self._leader_cannot_lead(leader, msg.mode, msg.error)
            return
        # The leader's times on this daemon's clock (its offset measured on the bus).
        with self.lock:
            t_sip = self.clocks.to_local(leader.name, msg.t_sip, t_rx)
            t_pub = self.clocks.to_local(leader.name, msg.t, t_rx)
        leader.tracker.update(FL.LeaderSample(t_sip, msg.state, msg.a_m, t_pub, t_rx))

    def _leader_off_mission(self, leader: FollowedLeader, msg: Any) -> None:
        """The leader's state is not on this mission: once it has left it (restarted, see
        `p3dx.fleet.restarts`), this follower's part ends, stopped, saying why: nothing can
        resume it (a restarted daemon never rejoins)."""
        with self.lock:
            role = self.role
            if role is None or role.is_leader or self.estopped or self.leader is not leader:
                return
            if msg.mission is not None and msg.mission in self.pending:
                return  # a newer mission is being installed here too: it replaces this one
            if not leader.presence.off_mission(time.monotonic(), time.time() - role.start_t):
                return
            where = f"on mission {msg.mission}" if msg.mission else "on no mission"
            why = (f"leader {leader.name} left the mission (its daemon is {where}, "
                   f"{msg.mode}: restarted?)")
            self._end_mission("stopped", why)
            self.mode = "stopped"
            self.last_cmd = (0.0, 0.0)
            self.fault = (f"mission {self.mission_id}: {why}; this robot stopped; start a new "
                          "mission")
            self.robot.stop()
            text = self.fault
        self.event("warning", text)

    def _on_peer_state(self, payload: bytes, key: str, t_rx: float) -> None:
        """Any robot's state (advisory only: it never moves this robot). While this daemon
        runs no mission, a peer's state of a running mission that lists this robot means
        that the mission runs without it (this daemon restarted during it, or never got
        its start): said in this robot's state and once as an event, while it lasts. Bad
        states are dropped uncounted here (the follower that uses them counts them)."""
        from p3dx import fleet as FL
        from p3dx.fleet.restarts import outside_notice

        try:
            msg = FL.decode(payload, FL.MAX_STATE_BYTES)
            if not isinstance(msg, FL.StateMsg) or msg.sender != FL.robot_of_key(key):
                return
            FL.authorize(self.cfg.bus.security, msg)
        except FL.MessageError:
            return
        if msg.instance == self.instance:
            return  # this daemon's own state
        # Whatever its clock says: an e-stop learned late is still an e-stop.
        self._learn_estop(msg)
        if msg.sender == self.name:
            self._same_name(msg)
            return
        watch = self.followers
        if watch is not None and msg.mission is not None and msg.mission == self.mission_id:
            watch.heard(msg.sender, msg.mode, time.monotonic())
        if self.role is not None:
            return
        try:
            FL.check_fresh(msg, t_rx, max_skew_s=self.cfg.max_clock_skew_s, max_age_s=2.0)
        except FL.MessageError:
            return
        with self.lock:
            known = {self.mission_id, *self.pending, *self._cancelled}
            text = None if self.role is not None else outside_notice(msg, self.name, known)
            if text is None:
                return
            news = self.outside is None or self.outside[0] != msg.mission
            self.outside = (msg.mission, text, time.monotonic())
        if news:
            self.event("warning", text)

    def _same_name(self, msg: Any) -> None:
        """Another daemon publishes states as this robot (two computers configured with one
        robot name): both say so, both refuse missions while it lasts, and the one that
        started later (the shorter uptime, by each one's own clock) ends any part it runs."""
        now = time.monotonic()
        theirs = msg.up_s or 0.0
        later = (now - self._born, self.instance) < (theirs, msg.instance or "")
        with self.lock:
            news = self.duplicate is None or self.duplicate[0] != msg.instance
            self.duplicate = (msg.instance or "?", theirs, now, later)
            text = self._duplicate_text() or ""
            ended = later and self.role is not None
            if ended:
                self._abort("stopped", text)
        if news or ended:
            self.event("error", self.fault if ended and self.fault else text)

    def _duplicate_text(self) -> str | None:
        from p3dx.fleet.outage import DUPLICATE_FRESH_S

        dup = self.duplicate
        if dup is None or time.monotonic() - dup[2] > DUPLICATE_FRESH_S:
            return None
        when = "before" if dup[3] else "after"
        return (f"robot name {self.name} is used by another daemon too (instance {dup[0]}, "
                f"started {when} this one {self.instance}): each robot's daemon needs its own "
                "name; missions refused while both run")

    def _duplicate_refusal(self, msg: Any) -> str | None:
        text = self._duplicate_text()
        return None if text is None else f"mission {msg.id}: {text}"

    def _outside_text(self) -> str | None:
        from p3dx.fleet.restarts import OUTSIDE_FRESH_S

        out = self.outside
        if out is None or time.monotonic() - out[2] > OUTSIDE_FRESH_S:
            return None
        return out[1]

    def _leader_cannot_lead(self, leader: FollowedLeader, mode: str, error: str | None) -> None:
        """The leader says it is not running the mission (its link dropped, its motors are
        off, it stalled or is e-stopped …): stop now, as for a leader gone."""
        first = leader.tracker.invalidate()
        with self.lock:
            if self.role is not None and not self.role.is_leader and not self.estopped:
                self.robot.stop()
                self.last_cmd = (0.0, 0.0)
        if first:
            level = "info" if mode in ("done", "stopped", "idle") else "warning"
            self.event(level, f"leader {leader.name} reports {mode}"
                              + (f" ({error[:200]})" if error else "") + "; stopped")

    def healthy(self) -> bool:
        """What the service watchdog pings on: the robot's states still arrive (its reader
        thread runs), or its link is known lost (the driver reconnects by itself)."""
        last = self.last_sip_wall
        return self.mode == "lost" or (last is not None and time.time() - last < 5.0)

    def _on_clock(self, payload: bytes, key: str, t_rx: float) -> None:
        """A peer's clock message (`p3dx.fleet.clock`): one more round trip measured. Bad
        ones are dropped uncounted (they move nothing)."""
        from p3dx import fleet as FL
        from p3dx.fleet.clock import decode_clock

        try:
            msg = decode_clock(payload)
        except FL.MessageError:
            return
        sec = self.cfg.bus.security
        if msg.sender != FL.robot_of_key(key) or (sec is not None
                                                  and msg.sender not in sec.robots):
            return
        with self.lock:
            self.clocks.heard(msg, t_rx)

    def _clock_loop(self) -> None:
        """This daemon's clock message, every PERIOD_S, while it runs."""
        from p3dx.fleet.clock import PERIOD_S, clock_key, encode_clock

        while not self._clock_stop.is_set():
            with self.lock:
                msg = self.clocks.outgoing(time.time())
            bus = self.bus
            if bus is not None:
                try:
                    bus.publish(clock_key(self.cfg.fleet, self.name), encode_clock(msg))
                except Exception:  # noqa: BLE001 - the bus closing under us
                    log.debug("clock message not published", exc_info=True)
            self._clock_stop.wait(PERIOD_S)

    def _on_leader_alive(self, robot: str, alive: bool) -> None:
        leader = self.leader
        if leader is None or robot != leader.name:
            return
        leader.tracker.set_alive(alive)
        if alive:
            return
        # The leader's session is gone (its process died or its link broke): stop now
        # rather than at the next SIP.
        with self.lock:
            if self.role is not None and not self.role.is_leader and not self.estopped:
                self.robot.stop()
                self.last_cmd = (0.0, 0.0)
        self.event("warning", f"leader {robot}: liveliness token gone")

def zenoh_error(exc: BaseException) -> str:
    """Zenoh's message without the Rust source locations it appends."""
    return str(exc).split(" at /")[0].replace(": [", ": ").rstrip(".[ ") or type(exc).__name__


def _ros2_bridge(settings: Any) -> Any:
    """The config's ``ros2:`` section: a DDS participant serving this robot on ROS 2 once
    connected (`DaemonBridge.attach`; no command topics). Needs the ``ros2`` extra."""
    try:
        from p3dx.ros2.mission import DaemonBridge
    except ImportError as exc:
        raise ConfigError("the config's ros2: section needs the 'ros2' extra (cyclonedds is not "
                         "installed): pip install 'p3dx-bridge[ros2]'") from exc
    return DaemonBridge(settings)
