"""Driving the excitation on a robot: any object with `p3dx.driver.Robot`'s API.

The same code drives a real robot (`Robot`, wall clock) and an emulated one in lock-step
(`p3dx.driver.lockstep.LockstepRobot`, virtual clock): `emulated_robot` makes the second,
recording every byte and state into a `RecordingBuilder` as it passes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from p3dx.calibration.errors import SafetyError

__all__ = ["Source", "drive", "emulated_robot", "excite_emulated", "excite_robot", "finish",
           "from_log", "prepare", "run_excitation"]


def emulated_robot(faults: Any, seed: int, builder: Any, log: Any = None,
                   name: str = "robot") -> Any:
    """A connected `LockstepRobot` at the origin of a world of its own, its bytes and states
    recorded into ``builder`` (a `RecordingBuilder`) and, with ``log``, into that log."""
    from p3dx.driver.lockstep import LockstepWorld
    from p3dx.emulator import RobotSpec, World
    from p3dx.params import builtin_params

    world = LockstepWorld(World([RobotSpec(name=name, pose=(0.0, 0.0, 0.0),
                                           params=builtin_params("p3dx-sh"), faults=faults)],
                                seed=seed))

    def on_raw(_robot: str, direction: str, t: float, data: bytes) -> None:
        (builder.rx if direction == "rx" else builder.tx)(t, data)

    robot = world.robot(0, name=name, log=log, on_raw=on_raw, link="tcp")
    robot.on_state(lambda st: builder.state(st.t, st.seq, st.x, st.y, st.yaw, st.v, st.w,
                                            st.motors_enabled))
    world.connect([robot])
    return robot


def prepare(robot: Any) -> None:
    """Open the firmware's ramps fully, switch the motors on, start odometry at (0, 0, 0)."""
    robot.set_limits(**robot.limits.ramps_at_top())
    robot.enable_motors()
    for _ in range(20):
        st = robot.wait_state(2.0)
        if st.motors_enabled:
            break
    else:
        raise SafetyError("the motors did not come on (ENABLE 1 ignored; is the robot's motor "
                          "switch or e-stop on?)")
    robot.reset_odometry((0.0, 0.0, 0.0))


def finish(robot: Any) -> None:
    """Stop, switch the motors off and wait (a few SIPs) until the robot says they are off."""
    robot.stop()
    robot.disable_motors()
    for _ in range(5):
        try:
            if not robot.wait_state(2.0).motors_enabled:
                return
        except (TimeoutError, ConnectionError, RuntimeError):
            return


def drive(robot: Any, runner: Any) -> tuple[int, int]:
    """Play the runner until it finishes, one command per SIP; always stops the robot.
    Returns (first, last) SIP sequence numbers of the excitation."""
    st = robot.wait_state(2.0)
    first = st.seq
    try:
        while True:
            if not st.motors_enabled or st.estop:
                raise SafetyError("the motors went off during the excitation (e-stop or motor "
                                  "switch?)")
            cmd = runner.step(st.seq, st.x, st.y, st.yaw, st.v, st.w)
            if cmd is None:
                break
            robot.set_velocity(*cmd)
            st = robot.wait_state(2.0, newer_than=st.seq)
    finally:
        robot.stop()
    return first, st.seq


def _progress(report: Callable[[str], None] | None, dt: float, plan_s: float,
              on_marker: Callable[[Any], None]) -> Callable[[Any, int, int], None]:
    state: dict[str, int | None] = {"first": None}

    def show(marker: Any, index: int, count: int) -> None:
        on_marker(marker)
        if state["first"] is None:
            state["first"] = marker.seq
        if report is None:
            return
        elapsed = (marker.seq - (state["first"] or 0)) * dt
        what = "done" if marker.kind == "end" else marker.name
        report(f"  [{min(index + 1, count):2}/{count}] {elapsed:6.1f} s  {what}"
               + (f"  (about {plan_s:.0f} s in all)" if index == 0 else ""))

    return show


def run_excitation(robot: Any, area_text: str, *, quick: bool,
                   on_marker: Callable[[Any], None],
                   report: Callable[[str], None] | None = None) -> tuple[float, Any]:
    """Plan for the robot and area, drive it, return (duration s, plan). Raises
    `CalibrationError` for an area or robot the plan cannot fit, `SafetyError` when the
    robot stopped itself (motors off, e-stop)."""
    from p3dx.calibration.plan import parse_space, plan_excitation
    from p3dx.calibration.ramps import RampLimits
    from p3dx.calibration.runner import ExcitationRunner

    params = robot.params
    lim = robot.limits
    area = parse_space(area_text, params)
    ramps = RampLimits(lim.trans_accel_top_mps2, lim.trans_accel_top_mps2,
                       lim.rot_accel_top_radps2, lim.rot_accel_top_radps2,
                       lim.trans_accel_top_mps2, lim.rot_accel_top_radps2,
                       lim.trans_vel_max_mps, lim.rot_vel_max_radps, lim.trans_vel_top_mps,
                       lim.rot_vel_top_radps, params.watchdog_s)
    dt = params.sip_cycle_s
    plan = plan_excitation(area, theta=params.theta, a=params.a_m, dt=dt,
                           v_max=lim.trans_vel_max_mps, w_max=lim.rot_vel_max_radps,
                           half_axle=params.half_axle_m, limits=ramps, quick=quick)
    # the runner's returns take a few seconds each
    plan_s = plan.open_loop_s + 2.5 * (len(plan.segments) + 1)
    if report is not None:
        report(f"calibrate: {len(plan.segments)} segments, {plan.open_loop_s:.0f} s of "
               f"excitation in {area.width_m:g}x{area.height_m:g} m (planned reach |x| "
               f"{plan.extent[0]:.2f}, |y| {plan.extent[1]:.2f} m of {area.abort_half[0]:.2f}, "
               f"{area.abort_half[1]:.2f})")
    runner = ExcitationRunner(plan, v_max=0.95 * lim.trans_vel_max_mps,
                              w_max=0.95 * lim.rot_vel_max_radps,
                              on_marker=_progress(report, dt, plan_s, on_marker))
    prepare(robot)
    first, last = drive(robot, runner)
    return (last - first) * dt, plan


# ---------------------------------------------------------------------------------------------
# Where a calibration's data come from


@dataclass(frozen=True)
class Source:
    """The data a fit takes: the recording, the params the robot ran with, how long the
    excitation was (s, None if unknown), the true θ (emulated robots), the log written or
    read, and what the data are (for the report)."""

    recording: Any
    params: Any
    excitation_s: float | None
    truth: Any
    log: str | None
    kind: str


def _marker_logger(log: Any, builder: Any, name: str, clock: Callable[[], float]
                   ) -> Callable[[Any], None]:
    from p3dx.calibration.recording import MARKER_TOPIC

    def on_marker(m: Any) -> None:
        if builder is not None:
            builder.marker(m)
        if log is not None:
            log.message(MARKER_TOPIC, clock(), {"robot": name, "seq": m.seq, "name": m.name,
                                                "kind": m.kind}, "p3dx.CalibrationSegment")

    return on_marker


def excite_emulated(faults: Any, seed: int, *, name: str, log_path: str | None, space: str,
                    quick: bool, report: Callable[[str], None] | None = None) -> Source:
    """The excitation on an emulated robot in lock-step (θ off by ``faults.theta_scale``)."""
    from p3dx.calibration.recording import RecordingBuilder
    from p3dx.log import LogWriter
    from p3dx.params import builtin_params

    builder = RecordingBuilder(name, source="emulated, lock-step")
    log = LogWriter(log_path) if log_path else None
    try:
        robot = emulated_robot(faults, seed, builder, log, name=name)
        duration, _ = run_excitation(robot, space, quick=quick, report=report,
                                     on_marker=_marker_logger(log, builder, name, robot.clock))
        finish(robot)
        robot.close()
    finally:
        if log is not None:
            log.close()
    nominal = np.asarray(builtin_params("p3dx-sh").theta)
    truth = nominal * np.broadcast_to(np.asarray(faults.theta_scale, dtype=float), (6,))
    return Source(builder.build(), robot.params, duration, truth, log_path,
                  "emulated, lock-step")


def excite_robot(url: str, *, params: Any, name: str, log_path: str, timeout: float,
                 space: str, quick: bool, report: Callable[[str], None] | None = None) -> Source:
    """The excitation on the robot at ``url``, logged to ``log_path`` and read back from it
    (exactly what a fit of that log would see). The robot is always stopped and closed."""
    from p3dx.calibration.recording import RecordingBuilder, recording_from_log
    from p3dx.driver import Robot
    from p3dx.log import LogWriter

    log = LogWriter(log_path)
    robot = None
    try:
        robot = Robot.connect(url, params=params, log=log, name=name, timeout=timeout)
        on_marker = _marker_logger(log, RecordingBuilder(name), name, time.time)
        duration, _ = run_excitation(robot, space, quick=quick, report=report,
                                     on_marker=on_marker)
        finish(robot)
        robot_params = robot.params
    finally:
        if robot is not None:
            robot.close()  # stop, ENABLE 0, CLOSE
        log.close()
    rec = recording_from_log(log_path, robot=name)
    return Source(rec, robot_params, duration, None, log_path, f"robot {url}")


def from_log(path: str, *, name: str | None, params: Any) -> Source:
    """A log's recording; params: the given ones, else the built-in ones of its subtype."""
    from p3dx.calibration.recording import recording_from_log
    from p3dx.params import UnknownRobotError, builtin_params

    rec = recording_from_log(path, robot=name, params=params)
    if params is None:
        try:
            params = builtin_params(rec.subtype or "p3dx-sh")
        except UnknownRobotError:
            params = builtin_params("p3dx-sh")
    excitation = None
    ends = [m.seq for m in rec.markers if m.kind == "end"]
    if rec.markers and ends:
        excitation = (max(ends) - min(m.seq for m in rec.markers)) * params.sip_cycle_s
    return Source(rec, params, excitation, None, path, f"log {path}")
