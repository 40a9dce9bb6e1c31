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
from typing import Any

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
    from p3dx.params import load_params

    return load_params(path)


def _say(line: str) -> None:
    print(line, file=sys.stderr)


def _source(args: argparse.Namespace) -> Any:
    """The recording to fit: from an excitation on the emulator or a robot, or a log."""
    from p3dx.calibration import SafetyError

    try:
        return _excite_or_read(args)
    except SafetyError as exc:  # the robot stopped itself, or was stopped: say so
        raise ToolFailure(f"stopped: {exc}") from None


def _excite_or_read(args: argparse.Namespace) -> Any:
    from p3dx.calibration import session
    from p3dx.emulator import Faults

    report = None if args.quiet else _say
    if args.emulated:
        scale = _parse_scale(args.theta_scale)
        if not (math.isfinite(args.noise) and args.noise >= 0):
            raise ToolError(f"--noise: expected m/s >= 0, got {args.noise}")
        return session.excite_emulated(
            Faults(theta_scale=scale, velocity_noise_mps=args.noise), args.seed,
            name=args.name or "robot", log_path=args.log, space=args.space,
            quick=args.quick, report=report)
    if args.url:
        log_path = args.log or time.strftime("calibrate-%Y%m%d-%H%M%S.mcap")
        try:
            return session.excite_robot(args.url, params=_load_params(args.params),
                                        name=args.name or "robot", log_path=log_path,
                                        timeout=args.timeout, space=args.space,
                                        quick=args.quick, report=report)
        except KeyboardInterrupt:
            print(f"calibrate: interrupted; robot stopped, motors off; log so far: {log_path}",
                  file=sys.stderr)
            raise
    return session.from_log(args.log, name=args.name, params=_load_params(args.params))


# ---------------------------------------------------------------------------------------------
# Output


def run(args: argparse.Namespace) -> int:
    from p3dx.calibration import (
        calibrate,
        calibrated_params,
        format_report,
        report,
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
    src = _source(args)
    res = {"recording": src.recording, "params": src.params, "excitation_s": src.excitation_s,
           "truth": src.truth, "log": src.log, "kind": src.kind,
           "latency": _latency(args, 0.0 if args.emulated else None)}
    base = _load_params(args.params) or res["params"]
    cal = calibrate(res["recording"], base, latency_s=res["latency"])
    if args.plot:  # also when refused: the plot shows what the data lack
        from p3dx.calibration.figure import plot_fit

        plot_fit(cal, args.plot)
    problems = cal.trust_problems(base.theta)
    if problems and not args.force:
        print(format_report(cal, nominal=base.theta, truth=res["truth"],
                            excitation_s=res["excitation_s"]), file=sys.stderr)
        # A run was recorded: forcing it needs no second run, only its log fitted again.
        recorded = res["log"] and (args.url or args.emulated)
        anyway = (f"p3dx calibrate --log {res['log']} --out {args.out} --force" if recorded
                  else "--force")
        raise ToolError(f"{res['kind']}: not writing {args.out}: the data do not support this "
                        "theta:\n  " + "\n  ".join(problems) + "\n(calibrate with a fuller "
                        f"excitation, or write it anyway with {anyway})")
    when = time.strftime("%Y-%m-%d %H:%M")
    comment = yaml_comment(cal, when=when, excitation_s=res["excitation_s"])
    if problems:
        # A forced file says so first: whoever later passes it to `run --params` sees why.
        comment = "\n".join([f"NOT VALIDATED: written with --force although {len(problems)} "
                              "check(s) failed:"] + [f"  {p}" for p in problems]
                             + [comment])
    params_to_yaml(calibrated_params(base, cal), args.out, extra_comment=comment)
    if args.json:
        print(json.dumps(report.result_json(cal, res, args.out) | {"problems": problems,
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
