"""Running a formation mission on robots: the control cycle over the driver, three ways.

* :class:`LockstepFleet`: emulated firmwares and driver cores wired by in-memory byte pipes on a
  virtual clock. No threads, no sockets, every byte of the protocol; hundreds of times faster
  than real time. This is what ``p3dx run`` does by default and what the regression tests use.
* :class:`ThreadedFleet`: `p3dx.link.Robot` objects on any URL (pseudo-terminals of the
  emulator served in a thread, or real robots), on the wall clock.

Both give, per control step, the measured offset-point states of every robot (from odometry)
and, where known, the true ones; :func:`run_mission` runs the mission's controller on them and
collects a :class:`~p3dx.control.mission.RunRecord`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from p3dx.control.mission import (
    Mission,
    MissionController,
    MissionError,
    RunRecord,
    control_every,
)
from p3dx.control.model import axle_pose
from p3dx.driver import DriverCore, RobotState
from p3dx.emulator import Faults, RobotSpec, World
from p3dx.params import RobotParams, builtin_params

FloatArray = np.ndarray


class FleetError(RuntimeError):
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


RawSink = Callable[[str, str, float, bytes], None]


class LockstepFleet:
    """Emulated robots through the full protocol on a virtual clock (see the module doc).

    ``faults``: per robot `p3dx.emulator.Faults` (theta scale, latency, noise, slip …), or one
    for all. ``on_raw(robot, "rx"|"tx", t, bytes)`` sees every byte, for logs. ``link``:
    ``"serial"`` puts the robots on serial lines with their wire times (9600 baud, then the
    driver's HOSTBAUD switch unless ``switch_to_baud`` is 0), ``"tcp"`` on unpaced links.
    """

    def __init__(self, mission: Mission, params: RobotParams | None = None, *,
                 faults: Faults | Sequence[Faults] | None = None, seed: int = 1,
                 on_raw: RawSink | None = None, link: str = "tcp",
                 switch_to_baud: int | None = None) -> None:
        base = params or builtin_params("p3dx-sh")
        self.names = [r.name for r in mission.robots]
        n = len(self.names)
        if faults is None:
            faults = Faults()
        per_robot = [faults] * n if isinstance(faults, Faults) else list(faults)
        if len(per_robot) != n:
            raise ValueError(f"faults: {len(per_robot)} given for {n} robots")
        starts = [axle_start(r.start, base.a_m) for r in mission.robots]
        self.world = World([RobotSpec(name=name, pose=pose, params=base, faults=f, link=link)
                            for name, pose, f in zip(self.names, starts, per_robot, strict=True)],
                           seed=seed)
        # A given params file is the robots' description: the plant and the driver use it.
        self.drivers = [DriverCore(params, link=link,  # type: ignore[arg-type]
                                   switch_to_baud=switch_to_baud, initial_pose=pose)
                        for pose in starts]
        if link == "serial":
            for i, drv in enumerate(self.drivers):
                # The driver's port runs at the baud it asks for, from its next write on.
                self.world.set_client_baud(i, lambda d=drv: d.baud)
        self.params = [base] * n
        self.limits: list[tuple[float, float]] = []
        self.accels: list[tuple[float, float]] = []
        self.now = 0.0
        self.on_raw = on_raw
        self._seen = [0] * n

    def _to_driver(self, i: int, data: bytes) -> None:
        if data:
            if self.on_raw:
                self.on_raw(self.names[i], "rx", self.now, data)
            self.drivers[i].feed(data, self.now)

    def _flush(self, i: int) -> bool:
        """Write what driver i has to send; True if it sent anything."""
        out = self.drivers[i].poll(self.now)
        if not out:
            return False
        if self.on_raw:
            self.on_raw(self.names[i], "tx", self.now, out)
        self._to_driver(i, self.world.feed(i, out, self.now))
        return True

    def run_until(self, done: Callable[[], bool], limit_s: float) -> None:
        """Advance the virtual clock event by event until ``done()``."""
        end = self.now + limit_s
        n = len(self.drivers)
        while not done():
            # Every SIP's measurement time is a step, so that its truth is recorded.
            t = min([self.world.next_deadline()] + [d.next_deadline() for d in self.drivers]
                    + [fw.next_deadline() for fw in self.world.firmwares])
            if t > end:
                raise FleetError(f"lock-step: nothing happened for {limit_s} s of virtual time")
            self.now = max(self.now, t)
            for i, data in enumerate(self.world.advance(self.now)):
                self._to_driver(i, data)
            for i in range(n):
                for _ in range(5):  # a reply may make the driver answer at once
                    if not self._flush(i):
                        break

    def connect(self) -> None:
        for i, drv in enumerate(self.drivers):
            drv.start(self.now)
            self._flush(i)  # SYNC0 goes out now (next_deadline does not count queued bytes)
        self.run_until(lambda: all(d.connected or d.failure for d in self.drivers), 30.0)
        for name, drv in zip(self.names, self.drivers, strict=True):
            if not drv.connected:
                raise FleetError(f"{name}: could not connect ({drv.failure})")
        for drv in self.drivers:
            lim = drv.limits
            assert lim is not None
            drv.set_limits(**lim.ramps_at_top(), now=self.now)
            drv.enable_motors(self.now)
        self.params = [d.params for d in self.drivers]  # type: ignore[misc]
        self.limits = [(d.limits.trans_vel_max_mps, d.limits.rot_vel_max_radps)  # type: ignore[union-attr]
                       for d in self.drivers]
        self.accels = [(d.limits.trans_accel_top_mps2, d.limits.rot_accel_top_radps2)  # type: ignore[union-attr]
                       for d in self.drivers]
        self.run_until(lambda: all(d.state is not None and d.state.motors_enabled
                                   for d in self.drivers), 5.0)
        for d in self.drivers:
            d.take_events()
        self._seen = [d.state.seq for d in self.drivers]  # type: ignore[union-attr]

    def wait_cycle(self) -> Cycle:
        self.run_until(lambda: all(d.state is not None and d.state.seq > s
                                   for d, s in zip(self.drivers, self._seen, strict=True)), 2.0)
        states = [d.state for d in self.drivers]
        self._seen = [s.seq for s in states]  # type: ignore[union-attr]
        for d in self.drivers:
            d.take_events()
        a = [p.a_m for p in self.params]
        measured = np.array([offset_state(s, ai) for s, ai in zip(states, a, strict=True)])  # type: ignore[arg-type]
        # The truth when the SIPs just received were measured (they took their time on the
        # way): errors compare like with like.
        return Cycle(self.now, measured, self.world.measured_states(), states)  # type: ignore[arg-type]

    def command(self, uc: FloatArray, wc: FloatArray) -> None:
        for i, drv in enumerate(self.drivers):
            drv.set_velocity(float(uc[i]), float(wc[i]), self.now)
            self._flush(i)

    def stop(self) -> None:
        for i, drv in enumerate(self.drivers):
            drv.stop(self.now)
            self._flush(i)

    def close(self) -> None:
        for drv in self.drivers:
            drv.close(self.now)
        self.run_until(lambda: all(d.closed for d in self.drivers), 5.0)


# ---------------------------------------------------------------------------------------------
# Real time


class ThreadedFleet:
    """Robots on real links (`p3dx.link.Robot`), on the wall clock.

    ``urls``: one per mission robot, leader first. With ``world`` (the emulated robots behind
    those URLs, served in this process) the truth is read from it for the metrics. A control
    step runs when every robot has a fresh SIP, or at a deadline of 1.5 cycles after the first
    one: then the robots without one keep their last state and the miss is counted.
    """

    def __init__(self, mission: Mission, urls: Sequence[str], *, world: World | None = None,
                 log: Any = None, params: RobotParams | None = None,
                 **driver_options: Any) -> None:
        self.mission = mission
        self.urls = list(urls)
        self.names = [r.name for r in mission.robots]
        self.world = world
        self.log = log
        self.given_params = params
        self.driver_options = driver_options  # e.g. switch_to_baud=0: stay at 9600
        self.robots: list[Any] = []
        self.params: list[RobotParams] = []
        self.limits: list[tuple[float, float]] = []
        self.accels: list[tuple[float, float]] = []
        self.misses = 0
        self._seen: list[int] = []

    def connect(self) -> None:
        from p3dx.link import Robot

        a = (self.given_params or builtin_params("p3dx-sh")).a_m
        try:
            for name, url, spec in zip(self.names, self.urls, self.mission.robots, strict=True):
                self.robots.append(Robot.connect(url, params=self.given_params, log=self.log,
                                                 name=name, initial_pose=axle_start(spec.start, a),
                                                 **self.driver_options))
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
            deadline = time.monotonic() + 2.0
            while not (robot.state and robot.state.motors_enabled):
                if time.monotonic() > deadline:
                    raise FleetError(f"{robot.name}: motors did not come on (ENABLE 1 ignored; "
                                     "is the robot's motor switch or e-stop on?)")
                robot.wait_state(1.0)
        self._seen = [r.state.seq for r in self.robots]

    def wait_cycle(self) -> Cycle:
        cycle = self.mission.t0_s
        first = self.robots[0].wait_state(8 * cycle, newer_than=self._seen[0])
        deadline = first.t + 1.5 * cycle
        states = [first]
        for robot, seen in zip(self.robots[1:], self._seen[1:], strict=True):
            try:
                states.append(robot.wait_state(max(0.0, deadline - time.monotonic()),
                                               newer_than=seen))
            except TimeoutError:
                self.misses += 1
                if robot.state is None:
                    raise FleetError(f"{robot.name}: no SIP at all") from None
                states.append(robot.state)
        self._seen = [s.seq for s in states]
        a = [p.a_m for p in self.params]
        measured = np.array([offset_state(s, ai) for s, ai in zip(states, a, strict=True)])
        # The plant when the SIPs just read were measured (recorded by the server thread as it
        # sent them; no integration from this thread: that thread owns the world).
        # A SIP is matched by when the driver had it: this thread may run a cycle late.
        truth = (self.world.measured_states([s.t - self.world.clock_origin for s in states])
                 if self.world is not None else None)
        return Cycle(time.monotonic(), measured, truth, states)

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


__all__ = ["Cycle", "Fleet", "FleetError", "LockstepFleet", "MissionRun", "ThreadedFleet",
           "axle_start", "offset_state", "run_mission"]
