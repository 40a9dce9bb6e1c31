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
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from p3dx.control.mission import Mission, MissionError, load_mission, mission_metrics
from p3dx.driver.urls import UrlError, check_url
from p3dx.errors import Failure
from p3dx.paths import fixture, mission_file
from p3dx.tools.cli import ToolError, ToolFailure

DEFAULT_MISSION = "sim-circle.yaml"

# The robustness preset of the missions issue: theta off by 20 % (a different pattern per
# robot), one sample of loop latency (half each way) and 5 mm/s noise on the wheel velocities.
ROBUST_THETA = ((1.2, 0.8, 1.2, 0.8, 1.2, 0.8), (0.8, 1.2, 0.8, 1.2, 0.8, 1.2),
                (1.2, 1.2, 0.8, 0.8, 1.2, 1.2), (0.8, 0.8, 1.2, 1.2, 0.8, 0.8))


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


def robust_faults(mission: Mission) -> list[Any]:
    from p3dx.emulator import Faults

    return [Faults(theta_scale=ROBUST_THETA[i % len(ROBUST_THETA)], latency_s=mission.t0_s / 2,
                   velocity_noise_mps=0.005) for i in range(mission.n_robots)]


def mission_faults(mission: Mission) -> list[Any]:
    """The mission file's own ``emulator`` section as per-robot faults."""
    from p3dx.emulator import Faults

    e = mission.emulator
    return [Faults(theta_scale=e.theta_scale[i] if e.theta_scale else 1.0,
                   latency_s=e.latency_cycles * mission.t0_s / 2,
                   velocity_noise_mps=e.velocity_noise_mps, slip=e.slip)
            for i in range(mission.n_robots)]


def with_usb_latency(faults: list[Any], args: argparse.Namespace) -> list[Any]:
    ms = getattr(args, "usb_latency_ms", None)
    if ms is None:
        return faults
    if not 0.0 <= ms <= 255.0:
        raise ToolError(f"--usb-latency-ms: expected a timer period in [0, 255] ms, got {ms:g}")
    return [dataclasses.replace(f, usb_latency_ms=ms) for f in faults]


def serial_kind(args: argparse.Namespace) -> str:
    """How the serial lines run, for the report line."""
    baud = "9600 baud" if getattr(args, "no_hostbaud", False) else "38400 baud (HOSTBAUD)"
    ms = getattr(args, "usb_latency_ms", None)
    return baud + (f", USB adapter {ms:g} ms" if ms else "")


def parse_robot_urls(mission: Mission, given: list[str]) -> list[str]:
    urls: dict[str, str] = {}
    names = [r.name for r in mission.robots]
    for item in given:
        name, sep, url = item.partition("=")
        if not sep or not url:
            raise ToolError(f"--robot {item!r}: expected NAME=URL, e.g. r1=/dev/ttyUSB0")
        if name not in names:
            raise ToolError(f"--robot {item!r}: no robot {name!r} in the mission "
                            f"(robots: {', '.join(names)})")
        urls[name] = url
    for spec in mission.robots:
        if spec.name not in urls and spec.url:
            urls[spec.name] = spec.url
    missing = [n for n in names if n not in urls]
    if missing:
        raise ToolError(f"no URL for robot(s) {', '.join(missing)}: give --robot NAME=URL for "
                        "every robot of the mission (or none, for emulated robots)")
    for name in names:  # every URL, before the first robot is opened
        try:
            check_url(urls[name])
        except UrlError as exc:
            raise ToolError(f"--robot {name}: {exc}") from None
    return [urls[n] for n in names]


def confirm_real_robots(mission: Mission, urls: list[str], a_m: float, *, yes: bool,
                        stdin: Any = None, out: Any = None) -> None:
    """Before real robots move: show where each must stand, and wait for the operator's "y".

    Each robot's odometry starts at its mission start pose, so a robot standing elsewhere
    drives the formation into the wrong places (or into each other). With ``yes`` the table is
    shown and the run starts; without a terminal to ask on, the run is refused.
    """
    from p3dx.mission import runner as R

    stdin = sys.stdin if stdin is None else stdin
    out = sys.stderr if out is None else out
    print(f"mission {mission.name}: {len(urls)} real robot(s) will move. Place each one first "
          "(mission frame, metres and degrees):", file=out)
    for spec, url in zip(mission.robots, urls, strict=True):
        x, y, yaw = spec.start
        ax, ay, _ = R.axle_start(spec.start, a_m)
        print(f"  {spec.name:<6} {url:<28} axle centre ({ax:+.2f}, {ay:+.2f}), facing "
              f"{math.degrees(yaw):+.0f}°  (controlled point ({x:+.2f}, {y:+.2f}))", file=out)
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


class MissionLog:
    """What ``--log`` records beside the robots' own records: the mission and its steps.

    Every robot, threaded or lock-step, logs its bytes, commands, states and poses itself
    (`p3dx.log.records`), so the mission adds only ``/mission/info`` and ``/mission/formation``
    (with the controller's ``uc``, ``wc``). One clock per log, the one the robots' records
    use: in lock-step the virtual clock (0 when the run starts, the handshake before the
    mission's first step), in real time the wall clock. The mission time (k * t0, from 0) is
    the field ``t_s`` of every mission record.
    """

    def __init__(self, path: str, *, wall_clock: bool = False) -> None:
        from p3dx.log import LogWriter

        self.writer = LogWriter(path)
        # Cycle times are monotonic in real time: the link's own wall offset, taken the same way
        self.offset = time.time() - time.monotonic() if wall_clock else 0.0

    def step(self, mission: Mission, names: list[str], k: int, cycle: Any, res: Any) -> None:
        from p3dx.log import records

        t = cycle.t + self.offset
        if k == 0:  # what the log is of (`p3dx plot` titles its figure with the name)
            records.write_mission_info(self.writer, t, mission, names)
        actual = cycle.truth if cycle.truth is not None else cycle.measured
        records.write_formation(self.writer, t, k=k, t_s=k * mission.t0_s, names=names,
                                actual=actual, measured=cycle.measured, res=res)

    def close(self) -> None:
        self.writer.close()


def load_robot_params(args: argparse.Namespace) -> Any:
    path = getattr(args, "params", None)
    if not path:
        return None
    from p3dx.params import load_params

    return load_params(path)


def execute(mission: Mission, args: argparse.Namespace, progress: bool) -> tuple[Any, str]:
    from p3dx.mission import runner as R

    params = load_robot_params(args)
    real_time = bool(args.robot or args.realtime or any(r.url for r in mission.robots))
    log = MissionLog(args.log, wall_clock=real_time) if args.log else None
    writer = log.writer if log else None
    server = None
    thread = None
    tmp = None
    bridge = None
    no_hostbaud = bool(getattr(args, "no_hostbaud", False))
    driver_options = {"switch_to_baud": 0} if no_hostbaud else {}
    try:
        if args.robot or any(r.url for r in mission.robots):
            if args.robust:
                raise ToolError("--robust applies to emulated robots only")
            if getattr(args, "usb_latency_ms", None) is not None:
                raise ToolError("--usb-latency-ms applies to emulated robots only")
            from p3dx.params import builtin_params

            urls = parse_robot_urls(mission, args.robot)
            confirm_real_robots(mission, urls, (params or builtin_params("p3dx-sh")).a_m,
                                yes=getattr(args, "yes", False))
            fleet: Any = R.ThreadedFleet(mission, urls, log=writer,
                                         params=params, **driver_options)
            kind = "real robots"
        else:
            faults = robust_faults(mission) if args.robust else mission_faults(mission)
            faults = with_usb_latency(faults, args)
            if args.realtime:
                from p3dx.emulator import RobotSpec, Server, World
                from p3dx.params import builtin_params

                base = params or builtin_params("p3dx-sh")
                world = World([RobotSpec(name=r.name, pose=R.axle_start(r.start, base.a_m),
                                         params=base, faults=f)
                               for r, f in zip(mission.robots, faults, strict=True)])
                tmp = tempfile.TemporaryDirectory(prefix="p3dx-run-")
                server = Server(world, tcp_base=None, pty_prefix=str(Path(tmp.name) / "robot"))
                thread = threading.Thread(target=server.serve_forever, daemon=True)
                thread.start()
                urls = [ep.pty_link for ep in server.endpoints]
                fleet = R.ThreadedFleet(mission, urls, world=world,
                                        log=writer, params=params,
                                        **driver_options)
                kind = f"emulated, real time over pseudo-terminals at {serial_kind(args)}"
            elif (getattr(args, "serial", False) or no_hostbaud
                  or getattr(args, "usb_latency_ms", None) is not None):
                fleet = R.LockstepFleet(mission, params, faults=faults, log=writer,
                                        link="serial", **driver_options)
                kind = f"emulated, lock-step over serial lines at {serial_kind(args)}"
            else:
                fleet = R.LockstepFleet(mission, params, faults=faults, log=writer)
                kind = "emulated, lock-step"
        if getattr(args, "ros2", False):
            from p3dx.tools.ros2 import mission_fleet

            fleet, bridge = mission_fleet(fleet, mission)
        total = int(round(mission.duration_s / mission.t0_s))
        start = time.monotonic()
        last_print = [start]

        def on_step(k: int, cycle: Any, res: Any) -> None:
            t = k * mission.t0_s
            reached[0] = t
            if log:
                log.step(mission, fleet.names, k, cycle, res)
            if bridge is not None:
                bridge.step(k, res.xi_d)
            now = time.monotonic()
            if progress and now - last_print[0] >= 1.0:
                last_print[0] = now
                actual = cycle.truth if cycle.truth is not None else cycle.measured
                err = np.hypot(*(actual[:, :2] - res.xi_d).T) * 1000
                print(f"  t = {t:6.1f} s of {mission.duration_s:g}   errors (mm): "
                      + "  ".join(f"{n} {e:7.1f}" for n, e in zip(fleet.names, err, strict=True)),
                      file=sys.stderr)

        reached = [0.0]
        try:
            run = R.run_mission(mission, fleet, on_step=on_step, steps=total)
        except KeyboardInterrupt:
            # run_mission's cleanup has stopped and closed every robot (stop, ENABLE 0, CLOSE)
            print(f"p3dx run: interrupted at t = {reached[0]:.1f} s of {mission.duration_s:g}; "
                  "robots stopped" + (f"; log so far: {args.log}" if args.log else ""),
                  file=sys.stderr)
            raise
        run.info["wall_s"] = time.monotonic() - start
        run.info["misses"] = getattr(fleet, "misses", 0)
        return run, kind
    except R.FleetError as exc:  # a robot lost or not connected: a failure while running
        raise ToolFailure(str(exc)) from None
    finally:
        if bridge is not None:
            bridge.close()
        if server is not None:
            server.stop()
            if thread is not None:
                thread.join(2.0)
            server.close()
        if tmp is not None:
            tmp.cleanup()
        if log:
            log.close()


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}"


def _versus_paper(paper: float, ss: float | None) -> str:
    """How our error compares with the paper's, in words that hold for every ratio."""
    if ss is None or not math.isfinite(ss):
        return ""
    if ss <= 0:
        return ", below what the log resolves"
    ratio = paper / ss
    if ratio >= 2:
        return f", {ratio:.0f} times smaller"
    if ratio > 1:
        return f", {100 * (1 - ss / paper):.0f} % smaller"
    if ratio == 1:
        return ", the same as the paper's"
    return f", {ss / paper:.1f} times the paper's: not better"


def print_table(mission: Mission, metrics: dict[str, Any], kind: str, info: dict[str, Any],
                out: Any) -> None:
    c = mission.controller
    print(f"mission {mission.name}: {mission.description}", file=out)
    print(f"  {mission.n_robots} robots, {kind}, law {c.law} (kx {c.kx}, ky {c.ky}, ku {c.ku}, "
          f"kw {c.kw}), {mission.duration_s:g} s in {info.get('wall_s', 0):.1f} s wall",
          file=out)
    head = (f"  {'robot':<8}{'ss max':>9}{'rms':>8}{'alpha max':>11}{'l max':>8}"
            f"{'hold':>8}{'heading':>9}{'converge':>10}")
    print(head, file=out)
    print(f"  {'':<8}{'mm':>9}{'mm':>8}{'deg':>11}{'mm':>8}{'mm':>8}{'deg':>9}{'s':>10}",
          file=out)
    for name, r in metrics["robots"].items():
        print(f"  {name:<8}{_fmt(r.get('ss_max_mm')):>9}{_fmt(r.get('rms_mm')):>8}"
              f"{_fmt(r.get('ss_alpha_max_deg'), 2):>11}{_fmt(r.get('ss_l_max_mm')):>8}"
              f"{_fmt(r.get('hold_max_mm')):>8}{_fmt(r.get('final_heading_error_deg'), 2):>9}"
              f"{_fmt(r.get('t_converge_s')):>10}", file=out)
    print(f"  {'all':<8}{_fmt(metrics['ss_max_mm']):>9}{_fmt(metrics['rms_mm']):>8}"
          f"{'':>11}{'':>8}{_fmt(metrics['hold_max_mm']):>8}"
          f"{_fmt(metrics['final_heading_error_deg'], 2):>9}"
          f"{_fmt(metrics['t_converge_s']):>10}", file=out)
    paper = mission.paper_error_mm
    if paper is not None:
        ss = metrics["ss_max_mm"]
        ratio = _versus_paper(paper, ss)
        print(f"  paper: largest |ex|, |ey| after convergence < {paper:g} mm; "
              f"here {_fmt(ss)} mm{ratio}", file=out)
    delay = info.get("loop_latency_s")
    if delay is not None:
        print("  loop latency as the controller estimates it (ms): "
              + "  ".join(f"{n} {1000 * d:.0f}" for n, d in zip(metrics["robots"], delay,
                                                                 strict=False)), file=out)
    if info.get("misses"):
        print(f"  {info['misses']} control steps ran without a fresh SIP from every robot",
              file=out)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "list", False):
        list_missions(sys.stdout)
        return 0
    mission = resolve_mission(args)
    if not getattr(args, "force", False):
        from p3dx.tools.check import feasibility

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
        print_table(mission, metrics, kind, mission_run.info, sys.stdout)
    if args.plot:
        from p3dx.tools.plotting import plot_run

        plot_run(mission, mission_run.record, mission_run.names, args.plot)
        if not args.json:
            print(f"  plot: {args.plot}")
    if args.log and not args.json:
        print(f"  log: {args.log}")
    # A run whose errors are not finite diverged: say so in the exit status too.
    ss = metrics["ss_max_mm"]
    return 1 if ss is not None and not math.isfinite(ss) else 0
