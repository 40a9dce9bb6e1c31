"""``p3dx teleop URL``: drive a robot from the keyboard, with a live status block.

The keys are teleop_twist_keyboard's (the ROS tool Pioneer users know)::

    u  i  o     i / ,   forward / backward        q / z   both speeds +/- 10 %
    j  k  l     j / l   turn left / right         w / x   linear speed only
    m  ,  .     u o m . arcs (m and . reverse     e / c   angular speed only
                        like a car, as there)
    space or k: stop    t: motors on/off    b: E-STOP (latched; r releases)
    Esc or Ctrl-C: quit (stop, ENABLE 0, CLOSE)

Arrow keys drive as i , j l. Any other key stops the robot, as in teleop_twist_keyboard.

A terminal sends no key releases, only repeats of a held key. So every key press sends the
velocity again, which refreshes the driver's command timeout (``--timeout``, 0.6 s): the robot
moves while a key repeats and is commanded to stop at most that long after the last repeat.
(Desktop key repeat usually starts 250-660 ms after the press; with a delay longer than the
timeout a held key gives one short stop at the start.)

The keyboard, the status block and the terminal session are `p3dx.teleop`; this program
parses the options, connects and hands the robot to a `Session`, restoring the terminal on
every way out: quit keys, exceptions, SIGTERM and SIGHUP.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from p3dx.errors import EXIT_INTERRUPTED
from p3dx.signals import Unwind
from p3dx.teleop import Notices, Screen, Session, TeleopState, help_lines, notices_to, raw_terminal
from p3dx.tools.cli import ToolError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = "keys:\n" + "\n".join(help_lines(0.6)).replace("0.6 s", "--timeout s")
    p.add_argument("url", help="serial device, pty path, socket://HOST:PORT or hwgrep://…")
    p.add_argument("--speed", type=float, default=0.3,
                   help="linear speed of the direction keys, m/s (default 0.3)")
    p.add_argument("--turn", type=float, default=40.0,
                   help="angular speed of the direction keys, deg/s (default 40)")
    p.add_argument("--params", metavar="FILE",
                   help="robot parameters (YAML or ARIA .p); default: by the SYNC2 subtype")
    p.add_argument("--timeout", type=float, default=0.6,
                   help="seconds after the last key at which the robot is commanded to stop "
                        "(the driver's command timeout; default 0.6)")
    p.add_argument("--connect-timeout", type=float, default=12.0, help=argparse.SUPPRESS)


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ToolError(f"{name}: expected a number > 0, got {value:g}")
    return value


def run(args: argparse.Namespace) -> int:
    from p3dx.driver import Robot
    from p3dx.params import ParamsError

    speed = _positive("--speed", args.speed)
    turn = math.radians(_positive("--turn", args.turn))
    timeout_s = _positive("--timeout", args.timeout)
    connect_timeout = _positive("--connect-timeout", args.connect_timeout)
    stdin = sys.stdin
    if stdin is None or not stdin.isatty():
        raise ToolError("stdin is not a terminal: teleop reads keys from one "
                        "(run it in a terminal, not from a pipe or a service)")
    fd = stdin.fileno()
    screen = Screen(sys.stdout)
    session: Session | None = None
    with Unwind() as signals:
        screen.write(f"p3dx teleop: connecting to {args.url} ...\n")
        try:
            robot = Robot.connect(args.url, params=args.params, name="teleop",
                                  command_timeout=timeout_s, timeout=connect_timeout)
        except ParamsError as exc:
            raise ToolError(str(exc)) from None
        try:
            limits = robot.limits
            teleop = TeleopState(
                speed, turn,
                max_speed=limits.trans_vel_max_mps if limits else math.inf,
                max_turn=limits.rot_vel_max_radps if limits else math.inf)
            ident = robot.identity
            who = f"{ident.name} ({ident.robot_type} {ident.subtype})" if ident else "robot"
            screen.write(f"p3dx teleop: {who} at {args.url}\n"
                         + "\n".join(help_lines(timeout_s)) + "\n\n")
            if robot.enable_motors():
                teleop.motors_asked(True, time.monotonic())
            notices = Notices()
            session = Session(robot, teleop, timeout_s, fd, screen, notices)
            screen.write("\x1b[?25l")  # hide the cursor while the block is redrawn
            try:
                with raw_terminal(fd), notices_to(notices):
                    session.loop()
            finally:
                signals.armed = False
                robot.stop()
                screen.write("\x1b[?25h")
        finally:
            signals.armed = False
            robot.close()
        screen.write("p3dx teleop: robot stopped, motors off, session closed\n")
    if signals.received is not None:
        return 128 + signals.received
    # Ctrl-C (a key in a raw terminal) exits 130, as an interrupt does in every command
    return EXIT_INTERRUPTED if session is not None and session.interrupted else 0
