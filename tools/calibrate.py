"""``p3dx calibrate``: identify theta1..theta6 of the paper's eq. (1) on a robot, on the
emulator or from a log, and write a params YAML with them.

    p3dx calibrate URL [--space 2x2] [--out robot.yaml] [--plot fit.png] [--log run.mcap]
    p3dx calibrate --emulated [--theta-scale 1.1,0.9,...] [--noise 0.005] [...]
    p3dx calibrate --log run.mcap [--out robot.yaml] [--plot fit.png]

With a robot: put it at the centre of a free area of ``--space`` metres (width along its
heading x depth), facing along the width. It sets its acceleration limits to the top values,
enables the motors and drives the excitation of `p3dx.calibration` (steps, sweeps and turns,
returning to the start between segments), logging everything to MCAP (``--log``, default
``calibrate-<date>.mcap``). It stops and disables the motors at the end, on Ctrl-C, and if the
robot leaves the area. Then it fits theta from the log, exactly as ``--log`` does.

``--emulated`` runs the same excitation on an emulated robot in lock-step (no threads, no
sockets, through every byte of the protocol), hundreds of times faster than real time, with
theta off the paper's by ``--theta-scale`` and ``--noise`` m/s on the wheel velocities, and
reports the errors against the true theta.

The YAML is written only if the fit can stand behind every theta (each one's standard error
small, the held-out block predicted: `p3dx.calibration.validation.trust_problems`); otherwise it
says which theta the data do not excite and writes nothing (exit 2), or, with ``--force``,
writes the file with a "NOT VALIDATED" header naming what failed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from p3dx.tools.cli import ToolError, ToolFailure

DEFAULT_NOISE = 0.005


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("url", nargs="?",
                   help="robot: serial device, pty path or socket://HOST:PORT")
    p.add_argument("--space", default="2x2", metavar="WxH",
                   help="free area in metres, the robot at its centre facing along W "
                        "(default 2x2)")
    p.add_argument("--out", default="robot.yaml", metavar="FILE.yaml",
                   help="params YAML to write with theta and theta_std (default robot.yaml)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="plot measured and simulated velocities, fit and held-out")
    p.add_argument("--log", metavar="FILE.mcap",
                   help="with a robot or --emulated: record the run here; alone: fit this log")
    p.add_argument("--emulated", action="store_true",
                   help="calibrate an emulated robot in lock-step (fast, no robot needed)")
    p.add_argument("--theta-scale", metavar="S[,S…]",
                   help="--emulated: factor (or six) on the emulated robot's theta")
    p.add_argument("--noise", type=float, default=DEFAULT_NOISE, metavar="M/S",
                   help=f"--emulated: noise on the SIP wheel velocities (default {DEFAULT_NOISE})")
    p.add_argument("--seed", type=int, default=1,
                   help="--emulated: noise seed (default 1)")
    p.add_argument("--quick", action="store_true",
                   help="a short excitation (about a third): to try the tool, less accurate")
    p.add_argument("--params", metavar="FILE",
                   help="robot parameters the output is based on (default: the robot's, or "
                        "the built-in ones of the log's subtype)")
    p.add_argument("--name", help="robot name in the log (default: robot, or the log's only one)")
    p.add_argument("--latency-ms", type=float, metavar="MS",
                   help="command latency relative to the SIPs (default: estimated; 0 in "
                        "lock-step)")
    p.add_argument("--timeout", type=float, default=12.0,
                   help="seconds to wait for the robot's connection (default 12)")
    p.add_argument("--force", action="store_true",
                   help="write the YAML even if the data do not pin every theta down (the "
                        "file is then marked as not validated)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


# ---------------------------------------------------------------------------------------------
# Links: what the excitation loop needs from a robot


class LockstepLink:
    """One emulated robot and a driver core on a virtual clock (the pattern of
    `p3dx.fleet_run.LockstepFleet`, for one robot and with every byte recorded)."""

    def __init__(self, faults: Any, seed: int, builder: Any, log: Any = None,
                 name: str = "robot") -> None:
        from p3dx.driver import DriverCore
        from p3dx.emulator import RobotSpec, World
        from p3dx.params import builtin_params

        self.name = name
        base = builtin_params("p3dx-sh")
        self.world = World([RobotSpec(name=name, pose=(0.0, 0.0, 0.0), params=base,
                                      faults=faults)], seed=seed)
        self.driver = DriverCore(link="tcp")
        self.builder = builder
        self.log = log
        self.now = 0.0
        self._seen = 0

    @property
    def params(self) -> Any:
        return self.driver.params

    @property
    def limits(self) -> Any:
        return self.driver.limits

    def _record_states(self, events: list[Any]) -> None:
        from p3dx.driver import State

        for ev in events:
            if isinstance(ev, State):
                st = ev.state
                self.builder.state(st.t, st.seq, st.x, st.y, st.yaw, st.v, st.w,
                                   st.motors_enabled)
                if self.log is not None:
                    log_state(self.log, self.name, st.t, st)

    def _to_driver(self, data: bytes) -> None:
        if data:
            self.builder.rx(self.now, data)
            if self.log is not None:
                self.log.raw(self.name, "rx", self.now, data)
            self._record_states(self.driver.feed(data, self.now))

    def _flush(self) -> bool:
        out = self.driver.poll(self.now)
        if not out:
            return False
        self.builder.tx(self.now, out)
        if self.log is not None:
            self.log.raw(self.name, "tx", self.now, out)
        self._to_driver(self.world.feed(0, out, self.now))
        return True

    def _run_until(self, done: Callable[[], bool], limit_s: float) -> None:
        end = self.now + limit_s
        fw = self.world.firmwares[0]
        while not done():
            t = min(self.world.next_deadline(), self.driver.next_deadline(), fw.next_deadline())
            if t > end:
                raise ToolFailure(f"lock-step: nothing happened for {limit_s} s of virtual time")
            self.now = max(self.now, t)
            for data in self.world.advance(self.now):
                self._to_driver(data)
            for _ in range(5):
                if not self._flush():
                    break
            self.driver.take_events()

    def connect(self) -> None:
        self.driver.start(self.now)
        self._run_until(lambda: self.driver.connected or self.driver.failure is not None, 30.0)
        if not self.driver.connected:
            raise ToolFailure(f"emulated robot: could not connect ({self.driver.failure})")
        self._run_until(lambda: self.driver.state is not None, 2.0)

    def _command(self, method: str, *args: Any, **kwargs: Any) -> None:
        getattr(self.driver, method)(*args, now=self.now, **kwargs)
        self._flush()

    def set_limits(self, **limits: float) -> None:
        self._command("set_limits", **limits)

    def enable_motors(self) -> None:
        self._command("enable_motors")

    def set_velocity(self, v: float, w: float) -> None:
        self._command("set_velocity", v, w)

    def stop(self) -> None:
        self._command("stop")

    def disable_motors(self) -> None:
        self._command("disable_motors")

    def reset_odometry(self) -> None:
        self.driver.reset_odometry((0.0, 0.0, 0.0), now=self.now)

    def wait_state(self, timeout: float = 2.0) -> Any:
        seen = self._seen
        self._run_until(lambda: self.driver.state is not None and self.driver.state.seq > seen,
                        timeout)
        st = self.driver.state
        self._seen = st.seq
        return st

    def wall_time(self) -> float:
        return self.now

    def close(self) -> None:
        self.driver.close(self.now)
        try:
            self._run_until(lambda: self.driver.closed, 5.0)
        except ToolFailure:
            pass


class RobotLink:
    """A `p3dx.link.Robot` on the wall clock."""

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        self.name = robot.name
        st = robot.state
        self._seen = st.seq if st is not None else 0

    @property
    def params(self) -> Any:
        return self.robot.params

    @property
    def limits(self) -> Any:
        return self.robot.limits

    def set_limits(self, **limits: float) -> None:
        self.robot.set_limits(**limits)

    def enable_motors(self) -> None:
        self.robot.enable_motors()

    def set_velocity(self, v: float, w: float) -> None:
        self.robot.set_velocity(v, w)

    def stop(self) -> None:
        self.robot.stop()

    def disable_motors(self) -> None:
        self.robot.disable_motors()

    def reset_odometry(self) -> None:
        self.robot.reset_odometry((0.0, 0.0, 0.0))

    def wait_state(self, timeout: float = 1.0) -> Any:
        st = self.robot.wait_state(timeout, newer_than=self._seen)
        self._seen = st.seq
        return st

    def wall_time(self) -> float:
        return time.time()

    def close(self) -> None:
        self.robot.close()


def log_state(log: Any, name: str, t: float, st: Any) -> None:
    """A ``/<name>/state`` message with the fields `p3dx.link.Robot` writes (the ones a
    calibration reads), and the pose."""
    log.message(f"/{name}/state", t, {
        "seq": st.seq, "x": st.x, "y": st.y, "yaw": st.yaw, "v": st.v, "w": st.w,
        "left": st.left, "right": st.right, "battery_v": st.battery_v,
        "motors_enabled": st.motors_enabled, "estop": st.estop,
        "stall_left": st.stall_left, "stall_right": st.stall_right,
    }, "p3dx.RobotState")
    log.pose(name, t, st.x, st.y, st.yaw)


# ---------------------------------------------------------------------------------------------
# The excitation


def prepare(link: Any) -> None:
    """Open the firmware's ramps fully, switch the motors on, start odometry at (0, 0, 0)."""
    link.set_limits(**link.limits.ramps_at_top())
    link.enable_motors()
    for _ in range(20):
        st = link.wait_state()
        if st.motors_enabled:
            break
    else:
        raise ToolFailure("the motors did not come on (ENABLE 1 ignored; is the robot's motor "
                        "switch or e-stop on?)")
    link.reset_odometry()


def finish(link: Any) -> None:
    """Stop, switch the motors off and wait (a few SIPs) until the robot says they are off."""
    link.stop()
    link.disable_motors()
    for _ in range(5):
        try:
            if not link.wait_state().motors_enabled:
                return
        except (TimeoutError, ToolFailure):
            return


def drive(link: Any, runner: Any) -> tuple[int, int]:
    """Play the runner until it finishes; always stops the robot. Returns (first, last) SIP
    sequence numbers of the excitation."""
    from p3dx.calibration import SafetyError

    st = link.wait_state()
    first = st.seq
    try:
        while True:
            if not st.motors_enabled or st.estop:
                raise SafetyError("the motors went off during the excitation (e-stop or motor "
                                  "switch?)")
            cmd = runner.step(st.seq, st.x, st.y, st.yaw, st.v, st.w)
            if cmd is None:
                break
            link.set_velocity(*cmd)
            st = link.wait_state()
    finally:
        link.stop()
    return first, st.seq


def _progress(enabled: bool, link: Any, dt: float, plan_s: float,
              on_marker: Callable[[Any], None]) -> Callable[[Any, int, int], None]:
    state = {"first": None}

    def show(marker: Any, index: int, count: int) -> None:
        on_marker(marker)
        if state["first"] is None:
            state["first"] = marker.seq
        if not enabled:
            return
        elapsed = (marker.seq - state["first"]) * dt
        what = "done" if marker.kind == "end" else marker.name
        print(f"  [{min(index + 1, count):2}/{count}] {elapsed:6.1f} s  {what}"
              + (f"  (about {plan_s:.0f} s in all)" if index == 0 else ""), file=sys.stderr)

    return show


def run_excitation(link: Any, area_text: str, *, quick: bool, progress: bool,
                   on_marker: Callable[[Any], None]) -> tuple[float, Any]:
    """Plan for the link's robot and area, drive it, return (duration s, plan)."""
    from p3dx.calibration import (
        CalibrationError,
        ExcitationRunner,
        RampLimits,
        SafetyError,
        parse_space,
        plan_excitation,
    )

    params = link.params
    lim = link.limits
    try:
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
    except CalibrationError as exc:
        raise ToolError(str(exc)) from None
    # the runner's returns take a few seconds each
    plan_s = plan.open_loop_s + 2.5 * (len(plan.segments) + 1)
    if progress:
        print(f"calibrate: {len(plan.segments)} segments, {plan.open_loop_s:.0f} s of excitation"
              f" in {area.width_m:g}x{area.height_m:g} m (planned reach |x| {plan.extent[0]:.2f},"
              f" |y| {plan.extent[1]:.2f} m of {area.abort_half[0]:.2f}, "
              f"{area.abort_half[1]:.2f})", file=sys.stderr)
    runner = ExcitationRunner(plan, v_max=0.95 * lim.trans_vel_max_mps,
                              w_max=0.95 * lim.rot_vel_max_radps,
                              on_marker=_progress(progress, link, dt, plan_s, on_marker))
    prepare(link)
    try:
        first, last = drive(link, runner)
    except SafetyError as exc:
        raise ToolFailure(f"stopped: {exc}") from None
    return (last - first) * dt, plan


# ---------------------------------------------------------------------------------------------
# Modes


def _parse_scale(text: str | None) -> float | tuple[float, ...]:
    if text is None:
        return 1.0
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ToolError(f"--theta-scale {text!r}: expected one number or six, "
                        "comma-separated") from None
    if len(values) not in (1, 6) or not all(math.isfinite(v) and v > 0 for v in values):
        raise ToolError(f"--theta-scale {text!r}: expected one positive number or six")
    return values[0] if len(values) == 1 else tuple(values)


def _latency(args: argparse.Namespace, default: float | None) -> float | None:
    if args.latency_ms is None:
        return default
    if not (math.isfinite(args.latency_ms) and args.latency_ms >= 0):
        raise ToolError(f"--latency-ms: expected milliseconds >= 0, got {args.latency_ms}")
    return args.latency_ms / 1000.0


def _load_params(path: str | None) -> Any:
    if path is None:
        return None
    from p3dx.params import ParamsError, load_params

    try:
        return load_params(path)
    except ParamsError as exc:
        raise ToolError(str(exc)) from None


def _marker_logger(log: Any, builder: Any, name: str, clock: Callable[[], float]
                   ) -> Callable[[Any], None]:
    from p3dx.calibration import MARKER_TOPIC

    def on_marker(m: Any) -> None:
        if builder is not None:
            builder.marker(m)
        if log is not None:
            log.message(MARKER_TOPIC, clock(), {"robot": name, "seq": m.seq, "name": m.name,
                                                "kind": m.kind}, "p3dx.CalibrationSegment")

    return on_marker


def run_emulated(args: argparse.Namespace) -> dict[str, Any]:
    from p3dx.calibration import RecordingBuilder
    from p3dx.emulator import Faults, WorldError
    from p3dx.log import LogWriter
    from p3dx.params import builtin_params

    scale = _parse_scale(args.theta_scale)
    if not (math.isfinite(args.noise) and args.noise >= 0):
        raise ToolError(f"--noise: expected m/s >= 0, got {args.noise}")
    try:
        faults = Faults(theta_scale=scale, velocity_noise_mps=args.noise)
    except WorldError as exc:
        raise ToolError(str(exc)) from None
    name = args.name or "robot"
    builder = RecordingBuilder(name, source="emulated, lock-step")
    log = LogWriter(args.log) if args.log else None
    link = LockstepLink(faults, args.seed, builder, log, name=name)
    try:
        link.connect()
        duration, plan = run_excitation(
            link, args.space, quick=args.quick, progress=not args.quiet,
            on_marker=_marker_logger(log, builder, name, link.wall_time))
        finish(link)
        link.close()
    finally:
        if log is not None:
            log.close()
    nominal = np.asarray(builtin_params("p3dx-sh").theta)
    truth = nominal * np.broadcast_to(np.asarray(scale, dtype=float), (6,))
    return {"recording": builder.build(), "params": link.params, "excitation_s": duration,
            "truth": truth, "latency": _latency(args, 0.0), "log": args.log,
            "kind": "emulated, lock-step"}


def run_robot(args: argparse.Namespace) -> dict[str, Any]:
    from p3dx.calibration import RecordingBuilder, recording_from_log
    from p3dx.driver import ConnectError
    from p3dx.link import Robot
    from p3dx.log import LogWriter

    log_path = args.log or time.strftime("calibrate-%Y%m%d-%H%M%S.mcap")
    name = args.name or "robot"
    log = LogWriter(log_path)
    robot = None
    duration = 0.0
    try:
        try:
            robot = Robot.connect(args.url, params=_load_params(args.params), log=log, name=name,
                                  timeout=args.timeout)
        except ConnectError as exc:
            raise ToolFailure(str(exc)) from None
        link = RobotLink(robot)
        on_marker = _marker_logger(log, RecordingBuilder(name), name, link.wall_time)
        try:
            duration, _ = run_excitation(link, args.space, quick=args.quick,
                                         progress=not args.quiet, on_marker=on_marker)
        except KeyboardInterrupt:
            print(f"calibrate: interrupted; robot stopped, motors off; log so far: {log_path}",
                  file=sys.stderr)
            raise
        finish(link)
        params = robot.params
    finally:
        if robot is not None:
            robot.close()  # stop, ENABLE 0, CLOSE
        log.close()
    rec = recording_from_log(log_path, robot=name)
    return {"recording": rec, "params": params, "excitation_s": duration, "truth": None,
            "latency": _latency(args, None), "log": log_path, "kind": f"robot {args.url}"}


def run_log(args: argparse.Namespace) -> dict[str, Any]:
    from p3dx.calibration import recording_from_log
    from p3dx.params import UnknownRobotError, builtin_params

    params = _load_params(args.params)
    rec = recording_from_log(args.log, robot=args.name, params=params)
    if params is None:
        try:
            params = builtin_params(rec.subtype or "p3dx-sh")
        except UnknownRobotError:
            params = builtin_params("p3dx-sh")
    excitation = None
    ends = [m.seq for m in rec.markers if m.kind == "end"]
    if rec.markers and ends:
        excitation = (max(ends) - min(m.seq for m in rec.markers)) * params.sip_cycle_s
    return {"recording": rec, "params": params, "excitation_s": excitation, "truth": None,
            "latency": _latency(args, None), "log": args.log, "kind": f"log {args.log}"}


# ---------------------------------------------------------------------------------------------
# Output


def plot_fit(cal: Any, path: str) -> None:
    fig = figure_fit(cal)
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_fit(cal: Any) -> Any:
    """Measured vs simulated u and ω, and their residuals, fit and held-out blocks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(12, 8.5), sharex=True, constrained_layout=True)
    fit, val = cal.in_sample, cal.validation
    for n, block in enumerate((fit, val)):
        first = n == 0  # one legend entry per kind of line, not per block
        axes[0].plot(block.t, block.u, ".", color="0.3", ms=2.5,
                     label="measured" if first else None)
        axes[0].plot(block.t, block.u_sim, color="tab:blue", lw=1.0,
                     label="simulated" if first else None)
        axes[1].plot(block.t, np.degrees(block.w), ".", color="0.3", ms=2.5,
                     label="measured" if first else None)
        axes[1].plot(block.t, np.degrees(block.w_sim), color="tab:orange", lw=1.0,
                     label="simulated" if first else None)
        axes[2].plot(block.t, (block.u - block.u_sim) * 1000, color="tab:blue", lw=0.7,
                     label="u (mm/s)" if first else None)
        axes[2].plot(block.t, np.degrees(block.w - block.w_sim), color="tab:orange", lw=0.7,
                     label="ω (deg/s)" if first else None)
    for ax in axes:
        ax.legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.axvspan(val.t[0], val.t[-1], color="tab:green", alpha=0.08)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("u (m/s)")
    axes[0].set_title(
        f"{cal.robot}: measured (dots) vs simulated from the commands; held out (green): "
        f"R² u {val.r2_u:.4f}, ω {val.r2_w:.4f}")
    axes[1].set_ylabel("ω (deg/s)")
    axes[2].set_ylabel("residual (mm/s, deg/s)")
    axes[2].set_xlabel("t (s)")
    th = ", ".join(f"{v:.4g}" for v in cal.theta)
    fig.suptitle(f"θ = [{th}]", fontsize=9)
    return fig


def result_json(cal: Any, res: dict[str, Any], out_path: str) -> dict[str, Any]:
    from p3dx.calibration import theta_errors

    v = cal.validation
    d: dict[str, Any] = {
        "robot": cal.robot, "source": res["kind"], "theta": cal.theta.tolist(),
        "theta_std": cal.stderr.tolist(), "nominal": list(res["params"].theta),
        "latency_ms": cal.latency_s * 1000, "latency_estimated": cal.latency_estimated,
        "sip_cycle_s": cal.dt,
        "fit": {"samples": cal.fit.samples, "rms_u_mps": cal.fit.rms_u,
                "rms_w_radps": cal.fit.rms_w},
        "naive_fit": None if cal.naive is None else {
            "theta": cal.naive.theta.tolist(), "rms_u_mps": cal.naive.rms_u,
            "rms_w_radps": cal.naive.rms_w},
        "validation": {"holdout": cal.holdout, "samples": len(v.t), "r2_u": v.r2_u,
                       "r2_w": v.r2_w, "rms_u_mps": v.rms_u, "rms_w_radps": v.rms_w},
        "excitation_s": res["excitation_s"], "missing_sips": cal.missing,
        "out": out_path, "log": res["log"],
    }
    if res["truth"] is not None:
        d["true_theta"] = [float(x) for x in res["truth"]]
        d["errors"] = theta_errors(cal.theta, res["truth"])
    return d


def run(args: argparse.Namespace) -> int:
    from p3dx.calibration import (
        CalibrationError,
        calibrate,
        calibrated_params,
        format_report,
        yaml_comment,
    )
    from p3dx.params import params_to_yaml

    if args.plot:
        from p3dx.tools.extras import require

        require("matplotlib", "plot")
    if args.url and args.emulated:
        raise ToolError("give a robot URL or --emulated, not both")
    if not args.url and not args.emulated and not args.log:
        raise ToolError("give a robot URL, --emulated, or --log FILE.mcap to fit a log")
    try:
        if args.emulated:
            res = run_emulated(args)
        elif args.url:
            res = run_robot(args)
        else:
            res = run_log(args)
        base = _load_params(args.params) or res["params"]
        cal = calibrate(res["recording"], base, latency_s=res["latency"])
    except CalibrationError as exc:
        raise ToolError(str(exc)) from None
    if args.plot:  # also when refused: the plot shows what the data lack
        plot_fit(cal, args.plot)
    problems = cal.trust_problems(base.theta)
    if problems and not args.force:
        print(format_report(cal, nominal=base.theta, truth=res["truth"],
                            excitation_s=res["excitation_s"]), file=sys.stderr)
        raise ToolError(f"{res['kind']}: not writing {args.out}: the data do not support this "
                        "theta:\n  " + "\n  ".join(problems) + "\n(calibrate with a fuller "
                        "excitation, or write it anyway with --force)")
    when = time.strftime("%Y-%m-%d %H:%M")
    comment = yaml_comment(cal, when=when, excitation_s=res["excitation_s"])
    if problems:
        # A forced file says so first: whoever later passes it to `run --params` sees why.
        comment = "\n".join([f"NOT VALIDATED: written with --force although {len(problems)} "
                              "check(s) failed:"] + [f"  {p}" for p in problems]
                             + [comment])
    params_to_yaml(calibrated_params(base, cal), args.out, extra_comment=comment)
    if args.json:
        print(json.dumps(result_json(cal, res, args.out) | {"problems": problems,
                                                             "forced": bool(problems)}))
    else:
        print(format_report(cal, nominal=base.theta, truth=res["truth"],
                            excitation_s=res["excitation_s"]))
        print(f"  params: {args.out}" + (f"   log: {res['log']}" if res["log"] else "")
              + (f"   plot: {args.plot}" if args.plot else ""))
        for problem in problems:
            print(f"  NOT VALIDATED (--force): {problem}")
    return 0


__all__ = ["LockstepLink", "RobotLink", "add_arguments", "drive", "finish", "prepare", "run"]
