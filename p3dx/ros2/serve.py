"""Serve one robot as a ROS 2 driver node until told to stop: what ``p3dx ros2 URL`` does.

`serve` makes the DDS participant first (a bad ``CYCLONEDDS_URI`` is reported before the robot is
touched), connects the robot, serves it as `p3dx.ros2.node.RobotNode`, reports that it is ready,
waits, then stops serving and closes the robot (the driver stops it, disables the motors and
closes the session). The caller decides when to stop (signals, a duration) and what to print.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from p3dx.ros2 import maps as M
from p3dx.ros2.node import RobotNode, Ros2Context

__all__ = ["ServeOptions", "counters", "serve"]


@dataclass(frozen=True)
class ServeOptions:
    url: str
    namespace: str = "r1"
    domain: int | None = None
    distro: str = M.DEFAULT_DISTRO
    params: str | None = None
    read_only: bool = False
    enable_motors: bool = False
    connect_timeout_s: float = 12.0
    odom_covariance: M.OdomCovarianceModel = field(default_factory=M.OdomCovarianceModel)


def counters(node: RobotNode) -> dict[str, int]:
    """The command gate's counters and the publishing errors of a node."""
    c = node.gate.counters
    return {"received": c.received, "sent": c.sent, "clamped": c.clamped,
            "rejected": c.rejected, "refused": c.refused, "coalesced": c.coalesced,
            "publish_errors": node.publish_errors}


def serve(options: ServeOptions, stop: threading.Event, duration_s: float | None = None,
          on_ready: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Serve until ``stop`` is set (or ``duration_s`` passed); the node's final `counters`,
    and ``robot_closed``: whether the link was up at the end (stop, ENABLE 0, CLOSE sent).
    ValueError for a bad namespace; `p3dx.params.ParamsError` for bad parameters."""
    from p3dx.driver import Robot

    namespace = M.check_namespace(options.namespace)
    with Ros2Context(options.domain, options.distro) as context:
        robot = Robot.connect(options.url, params=options.params,
                              timeout=options.connect_timeout_s,
                              name=namespace.replace("/", "_") or "robot")
        try:
            node = RobotNode(context, robot, namespace, accept_commands=not options.read_only,
                             odom_covariance=options.odom_covariance)
            try:
                if options.enable_motors:
                    robot.enable_motors()
                if on_ready is not None:
                    on_ready({"ready": True, "namespace": "/" + namespace,
                              "domain": context.domain, "ros_distro": context.distro,
                              "node": M.ros_name(namespace, "p3dx"),
                              "commands": not options.read_only})
                from p3dx import systemd

                # the service watchdog's pings while serving (none outside systemd)
                systemd.serve(stop, duration_s)
            finally:
                node.close()
            result: dict[str, Any] = dict(counters(node))
        finally:
            # A link already lost cannot carry the stop: the caller says what is true then.
            linked = robot.connected
            robot.close()
    result["robot_closed"] = linked
    return result
