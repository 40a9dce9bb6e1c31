"""``p3dx info URL``: connect, print identity, CONFIG packet, battery, pose and counters.

The first thing to run on a new robot. It never enables the motors; it disconnects cleanly
(ENABLE 0, CLOSE 1), so the next program connects at once.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from p3dx.tools.cli import ToolError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("url", help="serial device, pty path, socket://HOST:PORT or hwgrep://…")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--params", metavar="FILE",
                   help="robot parameters (YAML or ARIA .p); default: by the SYNC2 subtype")
    p.add_argument("--baud", type=int, default=None,
                   help="serial baud to start at (default 9600; others are tried if silent)")
    p.add_argument("--timeout", type=float, default=12.0,
                   help="seconds to wait for the connection (default 12)")
    p.add_argument("--sips", type=int, default=3,
                   help="SIPs to read before reporting (default 3)")


def _report(robot: Any, url: str) -> dict[str, Any]:
    from p3dx import protocol as P

    ident = robot.identity
    state = robot.state
    config = robot.config
    limits = robot.limits
    params = robot.params
    out: dict[str, Any] = {
        "url": url,
        "name": ident.name,
        "type": ident.robot_type,
        "subtype": ident.subtype,
        "baud": robot.baud if robot.core.serial else None,
        "low_latency": robot.low_latency,
        "params": params.model if params is not None else None,
        "config": None if config is None else {
            k: v for k, v in P.packet_fields(config).items() if k != "extra"},
        "limits": None if limits is None else {
            "trans_vel_max_mps": limits.trans_vel_max_mps,
            "rot_vel_max_radps": limits.rot_vel_max_radps,
            "trans_vel_top_mps": limits.trans_vel_top_mps,
            "rot_vel_top_radps": limits.rot_vel_top_radps,
            "source": limits.source,
        },
    }
    if state is not None:
        out.update({
            "battery_v": state.battery_v,
            "pose": {"x": state.x, "y": state.y, "yaw": state.yaw},
            "pose_frame": "relative to the robot's pose at this connection (odometry starts at "
                          "0, 0, 0 on the first SIP)",
            "velocity": {"v": state.v, "w": state.w, "left": state.left, "right": state.right},
            "flags": {
                "motors_enabled": state.motors_enabled, "estop": state.estop,
                "sonar_enabled": state.sonar_enabled, "moving": state.moving,
                "stall_left": state.stall_left, "stall_right": state.stall_right,
                "front_bumpers": state.front_bumpers, "rear_bumpers": state.rear_bumpers,
                "raw_flags": state.flags, "raw_stall_bumpers": state.stall_bumpers,
            },
            "sip": {"packet_id": state.sip.packet_id, "xpos": state.sip.xpos,
                    "ypos": state.sip.ypos, "thpos": state.sip.thpos},
        })
    else:
        out.update({"battery_v": None, "pose": None, "velocity": None, "flags": None,
                    "sip": None})
    out["counters"] = robot.counters()
    return out


def _print_text(r: dict[str, Any]) -> None:
    baud = f", {r['baud']} baud" if r["baud"] else ""
    print(f"robot     {r['name']} ({r['type']} {r['subtype']}) at {r['url']}{baud}")
    print(f"params    {r['params']}")
    print(f"latency   low-latency flag {r['low_latency']}")
    cfg = r["config"]
    if cfg is None:
        print("config    none (the robot did not answer CONFIG)")
    else:
        print(f"config    serial {cfg.get('serial')}, firmware {cfg.get('firmware_version')}, "
              f"SIP cycle {cfg.get('sip_cycle')} ms, watchdog {cfg.get('watchdog')} ms")
        items = [f"{k} {v}" for k, v in cfg.items()]
        line = "         "
        for item in items:
            if len(line) + len(item) + 2 > 99:
                print(line.rstrip(", "))
                line = "         "
            line += f" {item},"
        print(line.rstrip(", "))
    lim = r["limits"]
    if lim:
        print(f"limits    {lim['trans_vel_max_mps']:.3f} m/s, "
              f"{math.degrees(lim['rot_vel_max_radps']):.0f} deg/s "
              f"(top {lim['trans_vel_top_mps']:.3f} m/s, "
              f"{math.degrees(lim['rot_vel_top_radps']):.0f} deg/s; from {lim['source']})")
    if r["pose"] is None:
        print("state     no SIP received")
    else:
        p, f = r["pose"], r["flags"]
        print(f"battery   {r['battery_v']:.1f} V")
        # The driver's odometry starts at (0, 0, 0) on the first SIP of each connection (as
        # ARIA's does), so the pose says nothing about where the robot is: say so, beside the
        # robot's own counters, which keep counting from its power-on.
        print(f"pose      x {p['x']:.3f} m, y {p['y']:.3f} m, yaw {math.degrees(p['yaw']):.1f} deg"
              " relative to the robot's pose at this connection")
        print(f"          (robot's counters since power-on: XPOS {r['sip']['xpos']}, "
              f"YPOS {r['sip']['ypos']}, THPOS {r['sip']['thpos']})")
        print(f"motors    {'enabled' if f['motors_enabled'] else 'disabled'}, "
              f"sonar {'on' if f['sonar_enabled'] else 'off'}, "
              f"e-stop {'PRESSED' if f['estop'] else 'released'}, "
              f"stall {'yes' if f['stall_left'] or f['stall_right'] else 'no'}, "
              f"bumpers front {f['front_bumpers']:05b} rear {f['rear_bumpers']:05b}")
    counters = ", ".join(f"{k} {v}" for k, v in r["counters"].items() if v)
    print(f"counters  {counters}")


def run(args: argparse.Namespace) -> int:
    from p3dx.driver import Robot
    from p3dx.params import ParamsError

    if args.sips < 0:
        raise ToolError(f"--sips: expected a count >= 0, got {args.sips}")
    try:
        robot = Robot.connect(args.url, params=args.params, baud=args.baud,
                              timeout=args.timeout, command_timeout=None, reconnect=False)
    except ParamsError as exc:
        raise ToolError(str(exc)) from None
    except ValueError as exc:
        raise ToolError(str(exc)) from None
    with robot:
        seq = robot.state.seq if robot.state is not None else 0
        for _ in range(args.sips):
            try:
                seq = robot.wait_state(timeout=1.0, newer_than=seq).seq
            except TimeoutError:
                break
        report = _report(robot, args.url)
    if args.json:
        print(json.dumps(report, indent=None, sort_keys=False))
    else:
        _print_text(report)
    return 0
