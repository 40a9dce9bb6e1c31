"""``p3dx run``: a formation mission on emulated robots (default) or real ones.

With no mission, the paper's circle (fixtures/missions/sim-circle.yaml) with three emulated
robots in lock-step. ``--realtime`` serves the emulated robots on pseudo-terminals and drives
them through the threaded driver on the wall clock (the path a real robot takes);
``--robot NAME=URL`` drives real robots.

Serial timing: the pseudo-terminals of ``--realtime`` carry the bytes at the baud in force
(9600, then 38400 after the driver's HOSTBAUD; ``--no-hostbaud`` stays at 9600);
``--serial`` models the same wire times in lock-step; ``--usb-latency-ms`` puts a USB serial
adapter (an FTDI latency timer) between the driver and each emulated robot.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from typing import Any

import numpy as np

from p3dx.control.mission import Mission, MissionError, load_mission, mission_metrics
from p3dx.errors import Failure
from p3dx.mission.report import report_lines
from p3dx.paths import fixture, mission_file
from p3dx.tools.cli import ToolError

DEFAULT_MISSION = "sim-circle.yaml"

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", nargs="?",
                   help=f"mission YAML (default: the paper's circle, {DEFAULT_MISSION})")
    p.add_argument("--list", action="store_true",
                   help="list the bundled missions (run one by its name) and exit")
    p.add_argument("--robot", action="append", default=[], metavar="NAME=URL",
                   help="drive a real robot for mission robot NAME (repeat; all or none)")
    p.add_argument("--realtime", action="store_true",
                   help="emulated robots in real time on pseudo-terminals via the threaded driver")
    p.add_argument("--log", metavar="FILE.mcap", help="record everything to an MCAP file")
    p.add_argument("--plot", metavar="FILE.png", help="draw trajectories, errors and velocities")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--law", choices=["feedforward", "paper"],
                   help="formation/dynamic law; 'paper' also sets the paper's gains "
                        "(kx = ky = 0.35, ku = kw = 0.8)")
    p.add_argument("--robust", action="store_true",
                   help="emulated robots with theta off by 20%%, one sample of latency and "
                        "5 mm/s velocity noise")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--serial", action="store_true",
                   help="lock-step over emulated serial lines with their wire times "
                        "(implied by --no-hostbaud and --usb-latency-ms)")
    p.add_argument("--no-hostbaud", action="store_true",
                   help="serial links stay at 9600 baud (no HOSTBAUD switch to 38400)")
    p.add_argument("--usb-latency-ms", type=float, metavar="MS",
                   help="emulated robots behind a USB serial adapter with this latency timer "
                        "(FTDI: 16 by default, 1 with low_latency), both directions")
    p.add_argument("--yes", action="store_true",
                   help="real robots: start without asking (for scripts; the robots must "
                        "already stand at their start poses)")
    p.add_argument("--ros2", action="store_true",
                   help="also serve the robots, the reference and the desired places on ROS 2 "
                        "(with --realtime or real robots; extra ros2; see README 'ROS 2')")
    p.add_argument("--params", metavar="FILE",
                   help="robot parameters (YAML or ARIA .p), e.g. theta from p3dx calibrate; "
                        "emulated robots are built from them too")
    p.add_argument("--force", action="store_true",
                   help="run a mission that p3dx check finds infeasible for its robots")


def resolve_mission(args: argparse.Namespace) -> Mission:
    path = mission_file(args.mission) if args.mission else fixture("missions", DEFAULT_MISSION)
    try:
        mission = load_mission(path)
    except MissionError as exc:
        raise ToolError(str(exc)) from None
    if args.law == "paper":
        mission = dataclasses.replace(mission, controller=dataclasses.replace(
            mission.controller, law="paper", kx=0.35, ky=0.35, ku=0.8, kw=0.8))
    elif args.law == "feedforward":
        mission = dataclasses.replace(mission, controller=dataclasses.replace(
            mission.controller, law="feedforward"))
    if args.duration is not None:
        if not args.duration > 0:
            raise ToolError(f"--duration: expected seconds > 0, got {args.duration}")
        mission = dataclasses.replace(mission, duration_s=min(args.duration, mission.duration_s))
    return mission


def list_missions(out: Any) -> None:
    """The bundled missions, one per line: name and description."""
    from p3dx.paths import bundled_missions

    for name in bundled_missions():
        try:
            description = load_mission(fixture("missions", f"{name}.yaml")).description
        except MissionError as exc:  # a broken bundled file must not hide the others
            description = f"(cannot read: {exc})"
        print(f"{name:<18}{description}", file=out)


def confirm_real_robots(mission: Mission, urls: list[str], lines: list[str], *, yes: bool,
                        stdin: Any = None, out: Any = None) -> None:
    """Before real robots move: show where each must stand, and wait for the operator's "y".

    Each robot's odometry starts at its mission start pose, so a robot standing elsewhere
    drives the formation into the wrong places (or into each other). With ``yes`` the table is
    shown and the run starts; without a terminal to ask on, the run is refused.
    """
    stdin = sys.stdin if stdin is None else stdin
    out = sys.stderr if out is None else out
    print(f"mission {mission.name}: {len(urls)} real robot(s) will move. Place each first\n"
          "(mission frame, metres and degrees: the axle centre, where odometry starts, and\n"
          "the controlled point the formation steers, ahead of it):", file=out)
    for line in lines:
        print(line, file=out)
    if yes:
        return
    if not (hasattr(stdin, "isatty") and stdin.isatty()):
        raise ToolError("real robots: cannot ask for confirmation (stdin is not a terminal); "
                        "place the robots as shown and pass --yes to start without asking")
    print("Are the robots at these poses, with room to drive? Start? [y/N] ", end="", file=out,
          flush=True)
    answer = stdin.readline().strip().lower()
    if answer not in ("y", "yes"):
        raise Declined("not started (no 'y'); the robots did not move")


class Declined(Failure):
    """The operator did not confirm the start: nothing moved (exit 1, not a usage error)."""


def load_robot_params(args: argparse.Namespace) -> Any:
    path = getattr(args, "params", None)
    if not path:
        return None
    from p3dx.params import load_params

    return load_params(path)


def execute(mission: Mission, args: argparse.Namespace, progress: bool) -> tuple[Any, str]:
    """Run the mission as the options say (`p3dx.mission.session`); progress lines on stderr
    once a second in real time."""
    from p3dx.mission.session import RunSetup, run_session

    reached = [0.0]
    last_print = [time.monotonic()]

    def on_step(k: int, cycle: Any, res: Any) -> None:
        t = k * mission.t0_s
        reached[0] = t
        now = time.monotonic()
        if progress and now - last_print[0] >= 1.0:
            last_print[0] = now
            actual = cycle.truth if cycle.truth is not None else cycle.measured
            err = np.hypot(*(actual[:, :2] - res.xi_d).T) * 1000
            print(f"  t = {t:6.1f} s of {mission.duration_s:g}   errors (mm): "
                  + "  ".join(f"{r.name} {e:7.1f}" for r, e in zip(mission.robots, err,
                                                                  strict=True)),
                  file=sys.stderr)

    def confirm(mission: Mission, urls: list[str], lines: list[str]) -> None:
        confirm_real_robots(mission, urls, lines, yes=getattr(args, "yes", False))

    wrap = None
    if getattr(args, "ros2", False):
        from p3dx.tools.ros2 import mission_fleet as wrap
    setup = RunSetup(robots=tuple(args.robot), realtime=bool(args.realtime),
                     robust=bool(args.robust), serial=bool(getattr(args, "serial", False)),
                     no_hostbaud=bool(getattr(args, "no_hostbaud", False)),
                     usb_latency_ms=getattr(args, "usb_latency_ms", None),
                     params=load_robot_params(args), log=args.log, confirm=confirm,
                     wrap_fleet=wrap, on_step=on_step)
    try:
        return run_session(mission, setup)
    except KeyboardInterrupt:
        # the session's cleanup has stopped and closed every robot (stop, ENABLE 0, CLOSE)
        print(f"p3dx run: interrupted at t = {reached[0]:.1f} s of {mission.duration_s:g}; "
              "robots stopped" + (f"; log so far: {args.log}" if args.log else ""),
              file=sys.stderr)
        raise


def run(args: argparse.Namespace) -> int:
    if getattr(args, "list", False):
        list_missions(sys.stdout)
        return 0
    mission = resolve_mission(args)
    if not getattr(args, "force", False):
        from p3dx.mission.check import feasibility

        verdict = feasibility(mission, load_robot_params(args))
        if not verdict.ok:
            print(f"p3dx run: {verdict.message(mission.source)}\n"
                  "  (p3dx check shows what each robot needs; --force runs it anyway)",
                  file=sys.stderr)
            return 1
    if args.plot:
        from p3dx.tools.extras import require

        require("matplotlib", "plot")
    realtime = bool(args.realtime or args.robot)
    try:
        mission_run, kind = execute(mission, args, progress=realtime and not args.json)
    except Declined as exc:
        print(f"p3dx run: {exc}", file=sys.stderr)
        return 1
    metrics = mission_metrics(mission, mission_run.record, mission_run.names)
    metrics["backend"] = kind
    metrics["law"] = mission.controller.law
    metrics["loop_latency_s"] = mission_run.info.get("loop_latency_s")
    if args.json:
        print(json.dumps(metrics, default=float))
    else:
        print("\n".join(report_lines(mission, metrics, kind, mission_run.info)))
    if args.plot:
        from p3dx.plots import plot_run

        plot_run(mission, mission_run.record, mission_run.names, args.plot)
        if not args.json:
            print(f"  plot: {args.plot}")
    if args.log and not args.json:
        print(f"  log: {args.log}")
    # A run whose errors are not finite diverged: say so in the exit status too.
    ss = metrics["ss_max_mm"]
    return 1 if ss is not None and not math.isfinite(ss) else 0
