"""A formation mission on ROS 2: the robots' driver topics plus the reference and desired places.

`MissionBridge` owns one `p3dx.ros2.node.Ros2Context` for the robots of a mission (or of a daemon):
each robot is a `RobotNode` under its own namespace *without command topics* (a mission drives
the robots; nothing from the network does), and the node ``/p3dx_mission`` publishes, in the
shared frame ``world``:

- ``/mission/reference`` (nav_msgs/Path, transient-local): the leader's whole reference,
  sampled every ``path_step_s``, published once;
- ``/mission/desired`` (geometry_msgs/PoseArray): each robot's desired place at this step, in
  the mission's order (leader first), heading the reference's;
- ``/tf_static``: ``world`` → ``<robot>/odom``, the identity: each robot's odometry starts at its
  start pose in the mission frame, so RViz or Foxglove with the fixed frame ``world`` show the
  formation, the path and the places together.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from p3dx.ros2 import maps as M
from p3dx.ros2 import messages as R
from p3dx.ros2.node import QOS_DEFAULT, QOS_TF_STATIC, RobotNode, Ros2Context

__all__ = ["DaemonBridge", "MissionBridge", "Ros2Fleet", "WORLD_FRAME"]

log = logging.getLogger("p3dx.ros2")

WORLD_FRAME = "world"
MAX_PATH_POSES = 1000  # a long mission's path is sampled more sparsely, not without bound
# The whole reference on a transient-local topic: a late RViz still draws it.
_QOS_PATH = QOS_TF_STATIC


def _pose(x: float, y: float, yaw: float) -> R.Pose:
    return R.Pose(position=R.Point(x=float(x), y=float(y), z=0.0),
                  orientation=M.yaw_quaternion(float(yaw)))


def reference_path(reference: Any, duration_s: float, t_wall: float,
                   step_s: float = 0.5) -> R.Path:
    """The reference from 0 to ``duration_s`` as a ``nav_msgs/Path`` in ``world`` (pure),
    every ``step_s`` (or sparser: at most `MAX_PATH_POSES` poses)."""
    n = min(MAX_PATH_POSES, max(2, int(math.ceil(duration_s / step_s)) + 1))
    ts = np.linspace(0.0, duration_s, n)
    ref = reference.sample(ts)
    header = R.Header(stamp=M.stamp(t_wall), frame_id=WORLD_FRAME)
    return R.Path(header=header, poses=[
        R.PoseStamped(header=R.Header(stamp=M.stamp(t_wall + float(t)), frame_id=WORLD_FRAME),
                      pose=_pose(x, y, psi))
        for t, x, y, psi in zip(ts, ref.x, ref.y, ref.psi, strict=True)])


def desired_places(xi_d: Any, heading: float, t_wall: float) -> R.PoseArray:
    """Desired positions (N, 2) with one heading as a ``geometry_msgs/PoseArray`` (pure)."""
    return R.PoseArray(header=R.Header(stamp=M.stamp(t_wall), frame_id=WORLD_FRAME),
                       poses=[_pose(x, y, heading) for x, y in np.asarray(xi_d, dtype=float)])


class MissionBridge:
    """The robots of a mission and its reference and desired places on ROS 2."""

    def __init__(self, mission: Any, names: Sequence[str], *, domain: int | None = None,
                 distro: str | None = None, namespaces: Sequence[str] | None = None) -> None:
        self.mission = mission
        self.names = list(names)
        self.namespaces = [M.check_namespace(n) for n in (namespaces or self.names)]
        if distro is None:
            from p3dx.ros2.node import DEFAULT_DISTRO
            distro = DEFAULT_DISTRO
        self.context = Ros2Context(domain, distro)
        self.node = self.context.node("p3dx_mission")
        self.nodes: list[RobotNode] = []
        self._path = self.node.publisher("/mission/reference", R.Path, _QOS_PATH)
        self._desired = self.node.publisher("/mission/desired", R.PoseArray, QOS_DEFAULT)
        tf_static = self.node.publisher("/tf_static", R.TFMessage, QOS_TF_STATIC)
        now = time.time()
        header = R.Header(stamp=M.stamp(now), frame_id=WORLD_FRAME)
        tf_static.write(M.tf_message([
            R.TransformStamped(header=header,
                               child_frame_id=M.Frames.for_namespace(ns).odom,
                               transform=R.Transform())
            for ns in self.namespaces]))
        self._path.write(reference_path(mission.reference, mission.duration_s, now))
        self.t_start = now
        self.context.announce()

    def attach(self, robots: Sequence[Any]) -> None:
        """Serve each connected robot (in the order of ``names``); no command topics."""
        for robot, ns in zip(robots, self.namespaces, strict=True):
            self.nodes.append(RobotNode(self.context, robot, ns, accept_commands=False))

    def step(self, k: int, xi_d: Any) -> None:
        """Publish the desired places of step ``k`` (call once per control step)."""
        t = k * self.mission.t0_s
        try:
            heading = float(self.mission.reference.sample(t).psi)
            self._desired.write(desired_places(xi_d, heading, time.time()))
        except Exception:  # noqa: BLE001 - a DDS hiccup must not stop the mission
            log.exception("/mission/desired not published")

    def close(self) -> None:
        for node in self.nodes:
            node.close()
        self.context.close()


class Ros2Fleet:
    """A `p3dx.mission.runner.ThreadedFleet` whose robots, once connected, are on ROS 2 too."""

    def __init__(self, fleet: Any, bridge: MissionBridge) -> None:
        self._fleet = fleet
        self.bridge = bridge

    def connect(self) -> None:
        self._fleet.connect()
        self.bridge.attach(self._fleet.robots)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fleet, name)


class DaemonBridge:
    """One daemon's robot on ROS 2 (the config's ``ros2:`` section): its driver topics under
    the namespace, no command topics (the daemon never takes a command from the network), and
    while a mission runs ``/mission/reference`` (that mission's Path, as every daemon of the
    fleet publishes it) and ``<ns>/desired`` (geometry_msgs/PoseStamped: this robot's desired
    place each step), in the frame ``world`` (the fleet's frame) with ``world`` → ``<ns>/odom``
    the identity: the daemon's odometry runs in the fleet's frame (or from each mission's
    start in it)."""

    def __init__(self, settings: M.Ros2Settings) -> None:
        from p3dx.ros2.node import distro_name

        self.settings = settings
        # The participant first (before the robot is connected): a bad configuration is
        # reported before anything moves.
        self.context = Ros2Context(settings.domain, distro_name(settings.ros_distro))
        self.robot_node: RobotNode | None = None
        self._path: Any = None
        self._desired: Any = None

    def attach(self, robot: Any) -> None:
        """Serve the connected ``robot`` (once)."""
        ns = self.settings.namespace
        self.robot_node = RobotNode(self.context, robot, ns, accept_commands=False)
        node = self.robot_node.node
        self._path = node.publisher("/mission/reference", R.Path, _QOS_PATH)
        self._desired = node.publisher("desired", R.PoseStamped, QOS_DEFAULT)
        tf_static = node.publisher("/tf_static", R.TFMessage, QOS_TF_STATIC)
        header = R.Header(stamp=M.stamp(time.time()), frame_id=WORLD_FRAME)
        tf_static.write(M.tf_message([R.TransformStamped(
            header=header, child_frame_id=M.Frames.for_namespace(ns).odom,
            transform=R.Transform())]))
        self.context.announce()

    def mission_started(self, mission: Any, start_wall: float) -> None:
        """A mission was installed: its reference goes out (stamped from its start time)."""
        if self._path is None:
            return
        try:
            self._path.write(reference_path(mission.reference, mission.duration_s, start_wall))
        except Exception:  # noqa: BLE001 - the mission runs whether ROS 2 sees it or not
            log.exception("/mission/reference not published")

    def step(self, mission: Any, k: int | None, xi_d: tuple[float, float] | None) -> None:
        """This robot's desired place at step ``k`` of ``mission`` (the one the step ran: a
        new mission's first steps may come before `mission_started` is called)."""
        if k is None or xi_d is None or self._desired is None:
            return
        try:
            heading = float(mission.reference.sample(k * mission.t0_s).psi)
            self._desired.write(R.PoseStamped(
                header=R.Header(stamp=M.stamp(time.time()), frame_id=WORLD_FRAME),
                pose=_pose(xi_d[0], xi_d[1], heading)))
        except Exception:  # noqa: BLE001 - called from the control step: never stop it
            log.exception("desired place not published")

    def close(self) -> None:
        if self.robot_node is not None:
            self.robot_node.close()
        self.context.close()
