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

from p3dx.calibration.session import emulated_robot, finish, run_excitation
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


def _say(line: str) -> None:
    print(line, file=sys.stderr)


def _excite(robot: Any, args: argparse.Namespace, on_marker: Callable[[Any], None]
            ) -> tuple[float, Any]:
    from p3dx.calibration import CalibrationError, SafetyError

    try:
        return run_excitation(robot, args.space, quick=args.quick, on_marker=on_marker,
                              report=None if args.quiet else _say)
    except CalibrationError as exc:
        raise ToolError(str(exc)) from None
    except SafetyError as exc:
        raise ToolFailure(f"stopped: {exc}") from None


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
    try:
        robot = emulated_robot(faults, args.seed, builder, log, name=name)
        duration, plan = _excite(robot, args, _marker_logger(log, builder, name, robot.clock))
        finish(robot)
        robot.close()
    finally:
        if log is not None:
            log.close()
    nominal = np.asarray(builtin_params("p3dx-sh").theta)
    truth = nominal * np.broadcast_to(np.asarray(scale, dtype=float), (6,))
    return {"recording": builder.build(), "params": robot.params, "excitation_s": duration,
            "truth": truth, "latency": _latency(args, 0.0), "log": args.log,
            "kind": "emulated, lock-step"}


def run_robot(args: argparse.Namespace) -> dict[str, Any]:
    from p3dx.calibration import RecordingBuilder, recording_from_log
    from p3dx.driver import ConnectError, Robot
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
        on_marker = _marker_logger(log, RecordingBuilder(name), name, time.time)
        try:
            duration, _ = _excite(robot, args, on_marker)
        except KeyboardInterrupt:
            print(f"calibrate: interrupted; robot stopped, motors off; log so far: {log_path}",
                  file=sys.stderr)
            raise
        finish(robot)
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


__all__ = ["add_arguments", "run"]
