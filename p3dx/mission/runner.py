"""Running a formation mission on robots: the control cycle over the driver, three ways.

* :class:`LockstepFleet`: emulated firmwares and driver cores wired by in-memory byte pipes on a
  virtual clock. No threads, no sockets, every byte of the protocol; hundreds of times faster
  than real time. This is what ``p3dx run`` does by default and what the regression tests use.
* :class:`ThreadedFleet`: `p3dx.driver.Robot` objects on any URL (pseudo-terminals of the
  emulator served in a thread, or real robots), on the wall clock.

Both give, per control step, the measured offset-point states of every robot (from odometry)
and, where known, the true ones; :func:`run_mission` runs the mission's controller on them and
collects a :class:`~p3dx.control.mission.RunRecord`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from p3dx.control.mission import (
    Mission,
    MissionController,
    MissionError,
    RunRecord,
    control_every,
)
from p3dx.control.model import axle_pose
from p3dx.driver import ConnectError, RobotState
from p3dx.driver.lockstep import LockstepStall, LockstepWorld, RawSink
from p3dx.errors import MissionFailure
from p3dx.params import RobotParams, builtin_params

if TYPE_CHECKING:
    # The emulator is imported where a lock-step fleet is built: the daemon on a robot takes
    # offset_state from here and needs none of it (3 MiB of its memory).
    from p3dx.emulator import Faults, World

FloatArray = np.ndarray


class FleetError(MissionFailure):
    """The fleet could not be brought up or lost a robot during the mission."""


@dataclass
class Cycle:
    """One control step's inputs: measured and (if known) true offset-point states."""

    t: float  # clock time of the step (virtual or monotonic)
    measured: FloatArray  # (N, 5) x, y, psi, u, w from odometry
    truth: FloatArray | None  # (N, 5) or None for real robots
    states: list[RobotState]


class Fleet(Protocol):
    names: list[str]
    params: list[RobotParams]
    limits: list[tuple[float, float]]  # (v_max m/s, w_max rad/s) per robot
    accels: list[tuple[float, float]]  # (trans, rot) acceleration limits per robot, or []

    def connect(self) -> None: ...
    def wait_cycle(self) -> Cycle: ...
    def command(self, uc: FloatArray, wc: FloatArray) -> None: ...
    def stop(self) -> None: ...
    def close(self) -> None: ...


def axle_start(start: tuple[float, float, float], a: float) -> tuple[float, float, float]:
    """The axle-centre pose whose offset point ``a`` ahead is at ``start``."""
    x, y, yaw = axle_pose(start, a).tolist()
    return (x, y, yaw)


def offset_state(state: RobotState, a: float) -> tuple[float, float, float, float, float]:
    """The controlled point's (x, y, psi, u, w) from a driver state of the axle centre."""
    return (state.x + a * math.cos(state.yaw), state.y + a * math.sin(state.yaw), state.yaw,
            state.v, state.w)


# ---------------------------------------------------------------------------------------------
# Lock-step


def per_robot_params(params: RobotParams | Sequence[RobotParams | None] | None,
                     n: int) -> list[RobotParams | None]:
    """One params for all ``n`` robots, or each robot's own (a sequence, leader first)."""
    given = list(params) if isinstance(params, (list, tuple)) else [params] * n
    if len(given) != n:
        raise ValueError(f"params: {len(given)} given for {n} robots")
    return given  # type: ignore[return-value]


class RobotsFleet(ABC):
    """The mission's robots, leader first, on one robot interface (`p3dx.driver.Robot` or
    `p3dx.driver.lockstep.LockstepRobot`), whatever clock they run on.

    A control step runs when every robot has a fresh SIP, or at a deadline of 1.5 cycles after
    the first one: then the robots without one keep their last state and the miss is counted.
    With ``world`` (the emulated robots behind them) the truth is read from it for the metrics.
    """

    def __init__(self, mission: Mission, *, world: World | None = None,
                 params: RobotParams | Sequence[RobotParams | None] | None = None) -> None:
        self.mission = mission
        self.names = [r.name for r in mission.robots]
        self.world = world
        #: per robot, leader first: the params it was given (None: what it reports)
        self.given_params = per_robot_params(params, len(self.names))
        self.robots: list[Any] = []
        self.params: list[RobotParams] = []
        self.limits: list[tuple[float, float]] = []
        self.accels: list[tuple[float, float]] = []
        self.misses = 0
        self._seen: list[int] = []

    def starts(self) -> list[tuple[float, float, float]]:
        """Each robot's axle start (its odometry's initial pose)."""
        return [axle_start(spec.start, (given or builtin_params("p3dx-sh")).a_m)
                for spec, given in zip(self.mission.robots, self.given_params, strict=True)]

    @abstractmethod
    def _open(self) -> list[Any]:
        """Open and connect the robots, leader first (each way of reaching robots its own)."""

    def connect(self) -> None:
        try:
            self.robots = self._open()
        except BaseException:
            self.close()
            raise
        for robot in self.robots:
            robot.set_limits(**robot.limits.ramps_at_top())
            robot.enable_motors()
        self.params = [r.params for r in self.robots]
        self.limits = [(r.limits.trans_vel_max_mps, r.limits.rot_vel_max_radps)
                       for r in self.robots]
        self.accels = [(r.limits.trans_accel_top_mps2, r.limits.rot_accel_top_radps2)
                       for r in self.robots]
        for robot in self.robots:
            deadline = robot.clock() + 2.0
            while not (robot.state and robot.state.motors_enabled):
                if robot.clock() > deadline:
                    raise FleetError(f"{robot.name}: motors did not come on (ENABLE 1 ignored; "
                                     "is the robot's motor switch or e-stop on?)")
                robot.wait_state(1.0)
        self._seen = [r.state.seq for r in self.robots]

    def wait_cycle(self) -> Cycle:
        cycle = self.mission.t0_s
        lead = self.robots[0]
        first = lead.wait_state(8 * cycle, newer_than=self._seen[0])
        deadline = first.t + 1.5 * cycle
        states = [first]
        for robot, seen in zip(self.robots[1:], self._seen[1:], strict=True):
            try:
                states.append(robot.wait_state(max(0.0, deadline - robot.clock()),
                                               newer_than=seen))
            except TimeoutError:
                self.misses += 1
                if robot.state is None:
                    raise FleetError(f"{robot.name}: no SIP at all") from None
                states.append(robot.state)
        self._seen = [s.seq for s in states]
        a = [p.a_m for p in self.params]
        measured = np.array([offset_state(s, ai) for s, ai in zip(states, a, strict=True)])
        # The plant when the SIPs just read were measured (they took their time on the way;
        # in real time the server thread recorded them as it sent them, and this thread may
        # run a cycle late): a SIP is matched by when the driver had it.
        truth = (self.world.measured_states([s.t - self.world.clock_origin for s in states])
                 if self.world is not None else None)
        return Cycle(lead.clock(), measured, truth, states)

    def command(self, uc: FloatArray, wc: FloatArray) -> None:
        for robot, u, w in zip(self.robots, uc, wc, strict=True):
            robot.set_velocity(float(u), float(w))

    def stop(self) -> None:
        for robot in self.robots:
            robot.stop()

    def close(self) -> None:
        for robot in self.robots:
            robot.close()
        self.robots = []


class LockstepFleet(RobotsFleet):
    """Emulated robots through the full protocol on a virtual clock (see the module doc):
    `LockstepRobot` objects on one `LockstepWorld`.

    ``faults``: per robot `p3dx.emulator.Faults` (theta scale, latency, noise, slip …), or one
    for all. ``log``: a `p3dx.log.LogWriter` the robots record into (bytes, commands, states),
    as `Robot` does. ``on_raw(robot, "rx"|"tx", t, bytes)`` sees every byte. ``link``:
    ``"serial"`` puts the robots on serial lines with their wire times (9600 baud, then the
    driver's HOSTBAUD switch unless ``switch_to_baud`` is 0), ``"tcp"`` on unpaced links.
    """

    def __init__(self, mission: Mission,
                 params: RobotParams | Sequence[RobotParams | None] | None = None, *,
                 faults: Faults | Sequence[Faults] | None = None, seed: int = 1,
                 log: Any = None, on_raw: RawSink | None = None, link: str = "tcp",
                 switch_to_baud: int | None = None) -> None:
        n = len(mission.robots)
        bases = [p or builtin_params("p3dx-sh") for p in per_robot_params(params, n)]
        from p3dx.emulator import Faults, RobotSpec, World

        if faults is None:
            faults = Faults()
        per_robot = [faults] * n if isinstance(faults, Faults) else list(faults)
        if len(per_robot) != n:
            raise ValueError(f"faults: {len(per_robot)} given for {n} robots")
        world = World([RobotSpec(name=r.name, pose=axle_start(r.start, b.a_m), params=b,
                                 faults=f, link=link)
                       for r, b, f in zip(mission.robots, bases, per_robot, strict=True)],
                      seed=seed)
        super().__init__(mission, world=world, params=params)
        self.lockstep = LockstepWorld(world)
        self._robot_options = {"log": log, "on_raw": on_raw, "link": link,
                               "switch_to_baud": switch_to_baud}

    @property
    def now(self) -> float:
        return self.lockstep.now

    def _open(self) -> list[Any]:
        # A given params file is the robots' description: the plant and the driver use it.
        robots = [self.lockstep.robot(i, params=given, name=name,
                                      initial_pose=pose, **self._robot_options)
                  for i, (name, pose, given) in enumerate(zip(self.names, self.starts(),
                                                              self.given_params, strict=True))]
        try:
            self.lockstep.connect(robots)
        except ConnectError as exc:
            raise FleetError(f"could not connect ({exc})") from None
        return robots

    def run_until(self, done: Callable[[], bool], limit_s: float) -> None:
        """Advance the virtual clock event by event until ``done()``."""
        try:
            self.lockstep.run_until(done, limit_s)
        except LockstepStall as exc:
            raise FleetError(str(exc)) from None


# ---------------------------------------------------------------------------------------------
# Real time


class ThreadedFleet(RobotsFleet):
    """Robots on real links (`p3dx.driver.Robot`), on the wall clock.

    ``urls``: one per mission robot, leader first. With ``world`` (the emulated robots behind
    those URLs, served in this process) the truth is read from it for the metrics.
    """

    def __init__(self, mission: Mission, urls: Sequence[str], *, world: World | None = None,
                 log: Any = None,
                 params: RobotParams | Sequence[RobotParams | None] | None = None,
                 **driver_options: Any) -> None:
        super().__init__(mission, world=world, params=params)
        self.urls = list(urls)
        self.log = log
        self.driver_options = driver_options  # e.g. switch_to_baud=0: stay at 9600

    def _open(self) -> list[Any]:
        from p3dx.driver import Robot

        robots: list[Any] = []
        try:
            for name, url, pose, given in zip(self.names, self.urls, self.starts(),
                                              self.given_params, strict=True):
                robots.append(Robot.connect(url, params=given, log=self.log,
                                            name=name, initial_pose=pose,
                                            **self.driver_options))
        except BaseException:
            for robot in robots:
                robot.close()
            raise
        return robots


# ---------------------------------------------------------------------------------------------
# The mission loop


@dataclass
class MissionRun:
    record: RunRecord
    names: list[str]
    misses: int = 0
    info: dict[str, Any] = field(default_factory=dict)


def run_mission(mission: Mission, fleet: Fleet, *,
                on_step: Callable[[int, Cycle, Any], None] | None = None,
                steps: int | None = None) -> MissionRun:
    """Connect, run the controller every cycle for the mission's duration, stop, close."""
    fleet.connect()
    try:
        n = len(fleet.names)
        theta = np.array([p.theta for p in fleet.params])
        a = np.array([p.a_m for p in fleet.params])
        v_max = np.array([lim[0] for lim in fleet.limits])
        w_max = np.array([lim[1] for lim in fleet.limits])
        accel = np.array(fleet.accels) if fleet.accels else None
        ctl = MissionController(mission, theta, a, v_max, w_max, accel)
        try:
            every = max(control_every(mission.t0_s, p.sip_cycle_s, mission.source)
                        for p in fleet.params)
        except MissionError as exc:
            raise FleetError(str(exc)) from None
        total = steps if steps is not None else int(round(mission.duration_s / mission.t0_s))
        cols: dict[str, list[Any]] = {k: [] for k in
                                      ("xy", "psi", "xi_d", "z", "zd", "u", "w", "uc", "wc")}
        res = None
        for k in range(total):
            # A period of several SIP cycles: the command is held (sent again on each SIP,
            # so the driver's command timeout never stops the robot) until the k-th SIP.
            for _ in range(every - 1 if res is not None else 0):
                fleet.wait_cycle()
                fleet.command(res.uc, res.wc)
            cycle = fleet.wait_cycle()
            res = ctl.step(k, cycle.measured)
            fleet.command(res.uc, res.wc)
            actual = cycle.truth if cycle.truth is not None else cycle.measured
            cols["xy"].append(actual[:, :2])
            cols["psi"].append(actual[:, 2])
            cols["xi_d"].append(res.xi_d)
            cols["z"].append(res.z)
            cols["zd"].append(res.zd)
            cols["u"].append(cycle.measured[:, 3])
            cols["w"].append(cycle.measured[:, 4])
            cols["uc"].append(res.uc)
            cols["wc"].append(res.wc)
            if on_step is not None:
                on_step(k, cycle, res)
        fleet.stop()
    finally:
        fleet.close()
    t = np.arange(total) * mission.t0_s
    ref = mission.reference.sample(t)
    record = RunRecord(t=t, moving=np.asarray(ref.moving), ref_psi=np.asarray(ref.psi),
                       **{k: np.array(v) for k, v in cols.items()})
    assert record.xy.shape == (total, n, 2)
    # What the controller's latency estimator made of the loop (SIP transport, computing,
    # command transport), seconds per robot: None when the law does not estimate it.
    est = ctl.latency
    delay = None if est is None else (est.delay * mission.t0_s).tolist()
    return MissionRun(record, list(fleet.names), info={"loop_latency_s": delay})


__all__ = ["Cycle", "Fleet", "FleetError", "LockstepFleet", "MissionRun", "RobotsFleet",
           "ThreadedFleet",
           "axle_start", "offset_state", "run_mission"]
