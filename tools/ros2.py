"""``p3dx ros2 URL``: serve one robot on a ROS 2 network as a standard driver node (extra ``ros2``).

Connects with the driver, then serves ``/<ns>/odom``, ``/tf``, ``/tf_static``, ``/<ns>/sonar``,
``/<ns>/battery_state``, ``/<ns>/motors_state``, ``/<ns>/front_bumpers``, ``/<ns>/rear_bumpers``,
``/<ns>/stall`` and takes ``/<ns>/cmd_vel``, ``/<ns>/enable_motors`` and ``/<ns>/e_stop`` (none
with ``--read-only``) until Ctrl-C, SIGTERM or ``--duration``; then stops the robot, ENABLE 0,
CLOSE. The motors stay off until ``--enable-motors`` or an ``enable_motors`` message says
otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from typing import Any

from p3dx.signals import on_signals
from p3dx.tools.cli import ToolError
from p3dx.tools.extras import require


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("url", help="serial device, pty path, socket://HOST:PORT or hwgrep://…")
    p.add_argument("--namespace", default="r1",
                   help="ROS namespace of the robot's topics and frames (default r1)")
    p.add_argument("--domain", type=int, default=None,
                   help="DDS domain id (default: $ROS_DOMAIN_ID, else 0)")
    p.add_argument("--ros-distro", default=None, metavar="NAME",
                   help="layout of ros_discovery_info for `ros2 node list`: humble (and older) "
                        "or iron, jazzy, kilted, rolling (default: $ROS_DISTRO, else jazzy)")
    p.add_argument("--params", metavar="FILE",
                   help="robot parameters (YAML or ARIA .p); default: by the SYNC2 subtype")
    p.add_argument("--read-only", action="store_true",
                   help="publish the robot's topics but take no command from the network "
                        "(no cmd_vel, enable_motors or e_stop subscription)")
    p.add_argument("--enable-motors", action="store_true",
                   help="enable the motors at start (default: off until enable_motors true)")
    p.add_argument("--odom-covariance", default="", metavar="KEY=VAR,…",
                   help="odometry's covariance model (variances): xy_per_m, yaw_per_m, "
                        "yaw_per_rad (growth per metre travelled / radian turned), v, w "
                        "(velocities); e.g. xy_per_m=1e-3 (default: a Pioneer on a floor, "
                        "see docs/ros2.md)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="serve for S seconds, then stop (default: until Ctrl-C)")
    p.add_argument("--timeout", type=float, default=12.0,
                   help="seconds to wait for the robot's connection (default 12)")
    p.add_argument("--json", action="store_true",
                   help="print the ready line and the final counters as JSON")


def _distro(value: str | None) -> str:
    from p3dx.ros2.node import distro_name

    try:
        return distro_name(value)
    except ValueError as exc:
        raise ToolError(f"--ros-distro: {exc}") from None


def run(args: argparse.Namespace) -> int:
    require("cyclonedds", "ros2")
    from p3dx.params import ParamsError
    from p3dx.ros2 import maps
    from p3dx.ros2.node import domain_id
    from p3dx.ros2.serve import ServeOptions, serve

    try:
        options = ServeOptions(
            url=args.url, namespace=maps.check_namespace(args.namespace),
            domain=domain_id(args.domain), distro=_distro(args.ros_distro), params=args.params,
            read_only=args.read_only, enable_motors=args.enable_motors,
            connect_timeout_s=args.timeout,
            odom_covariance=maps.OdomCovarianceModel.parse(args.odom_covariance))
    except ValueError as exc:
        raise ToolError(str(exc)) from None
    if args.duration is not None and not args.duration > 0:
        raise ToolError(f"--duration: expected a positive number of seconds, got {args.duration}")
    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum: int) -> None:
        received.append(signum)
        stop.set()

    def on_ready(ready: dict[str, Any]) -> None:
        ns = options.namespace
        takes = ("no command (--read-only)" if options.read_only else
                 f"takes {maps.ros_name(ns, 'cmd_vel')} (Twist or TwistStamped), enable_motors, "
                 "e_stop from anyone on the domain")
        print(json.dumps(ready) if args.json else
              f"p3dx ros2: {args.url} served as node {ready['node']} on DDS domain "
              f"{ready['domain']} ({ready['ros_distro']}); topics {maps.ros_name(ns, 'odom')}, "
              f"/tf …; {takes}", flush=True)
        from p3dx import systemd

        # Type=notify units (docs/deployment.md): ready once served
        systemd.notify(f"READY=1\nSTATUS=node {ready['node']} on domain {ready['domain']}")

    # SIGINT, SIGTERM and SIGHUP (the terminal closed) end the serving loop; the robot is then
    # stopped and closed in order, and the counters printed.
    with on_signals(on_signal):
        try:
            counters = serve(options, stop, args.duration, on_ready)
        except ParamsError as exc:
            raise ToolError(str(exc)) from None
    if args.json:
        print(json.dumps(counters), flush=True)
    else:
        end = ("robot stopped, motors off" if counters["robot_closed"] else
               "the link to the robot was already lost: nothing could be sent (the robot's "
               "firmware stops it 2 s after its last packet)")
        print(f"p3dx ros2: {end}; cmd_vel received {{received}}, sent {{sent}}, clamped "
              "{clamped}, rejected {rejected}, refused {refused}".format(**counters),
              flush=True)
    return 128 + received[0] if received else 0


def mission_fleet(fleet: Any, mission: Any) -> tuple[Any, Any]:
    """``p3dx run --ros2``: wrap a threaded fleet so that its robots, once connected, are served
    on ROS 2 (domain from ``ROS_DOMAIN_ID``, layout from ``ROS_DISTRO``), with the mission's
    reference and desired places. A lock-step run has no wall clock to serve on: refused."""
    require("cyclonedds", "ros2")
    from p3dx.mission.runner import ThreadedFleet
    from p3dx.ros2.mission import MissionBridge, Ros2Fleet

    if not isinstance(fleet, ThreadedFleet):
        raise ToolError("--ros2 needs --realtime or real robots (--robot NAME=URL): a lock-step "
                        "run goes faster than the wall clock")
    try:
        bridge = MissionBridge(mission, fleet.names, distro=_distro(None))
    except ValueError as exc:
        raise ToolError(f"--ros2: {exc}") from None
    print(served_line(bridge), file=sys.stderr, flush=True)
    return Ros2Fleet(fleet, bridge), bridge


def served_line(bridge: Any) -> str:
    """What ``run --ros2`` serves, in one line: the robots' nodes and the mission's topics."""
    from p3dx.ros2 import maps

    nodes = ", ".join(f"/{ns}/p3dx" for ns in bridge.namespaces)
    odoms = ", ".join(maps.ros_name(ns, "odom") for ns in bridge.namespaces)
    return (f"p3dx run: on ROS 2, DDS domain {bridge.context.domain} "
            f"({bridge.context.distro}): nodes {nodes} (odometry {odoms}, tf, sonar, battery; "
            "no command topics) and /p3dx_mission (/mission/reference, /mission/desired)")
