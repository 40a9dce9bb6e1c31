"""`p3dx ros2` seen by REAL ROS 2 nodes: rclpy of Jazzy (Fast DDS 2.14) and Kilted (Fast DDS 3.2).

Each distribution runs in a Python 3.12 environment of its own, built from the registry's
``ros-<distro>-*`` wheels at pinned versions and cached (tests/real_ros2/envs.py). The bridge
runs as a process against an emulated robot served here; the real node
(tests/real_ros2/rclpy_node.py, that environment's interpreter, rmw_fastrtps_cpp, the RMW's
defaults) subscribes to the driver's topics as ROS tools do, lists the nodes, reads the type
hashes and QoS of every endpoint, and drives the robot with Twist and TwistStamped. It is
configured only by ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: the bridge is
kept on the loopback interface here (fixtures/ros2/loopback.xml), and Fast DDS, which drops a
remote participant's loopback locators when the machine has other interfaces, finds it there
only when told to stay on this host.

/tf: no tf2_msgs wheel exists, so no real node can subscribe to it here. It is checked by its
endpoints (type tf2_msgs/msg/TFMessage, the hash rosidl's own generator computes for it, QoS
compatible with tf2's listeners by rclpy's own check), by the layouts it shares with types a
real node does receive (TransformStamped's pieces travel in Odometry; a sequence of nested
structs in PointCloud2's fields), and by its values through the Cyclone DDS peer of
tests/test_ros2.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("cyclonedds", reason="the ros2 extra (cyclonedds)")

from p3dx.emulator import RobotSpec, Server, World  # noqa: E402
from p3dx.params import builtin_params  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent / "real_ros2"))
import envs  # noqa: E402

# The first run builds the environments with pip (a minute or two each on a quiet 2-core
# machine, several under load): more than the suite's 120 s per test.
pytestmark = pytest.mark.timeout(900)

HERE = Path(__file__).resolve().parent
LOOPBACK = HERE.parent / "fixtures" / "ros2" / "loopback.xml"
NODE = HERE / "real_ros2" / "rclpy_node.py"
PARAMS = builtin_params("p3dx-sh")
# Domains 2..49 (tests/test_ros2.py takes 50..229): one per distribution and test run.
DOMAINS = {d: 2 + 2 * (os.getpid() % 24) + i for i, d in enumerate(envs.DISTROS)}
BRIDGE_TOPICS = ("/r1/", "/tf", "/tf_static", "/rosout")


class RealRun:
    """The emulator here, ``p3dx ros2`` as a process, one real node as a process."""

    def __init__(self, distro: str) -> None:
        t0 = time.monotonic()
        self.distro = distro
        self.interpreter = envs.environment(distro)
        self.env_s = time.monotonic() - t0
        self.domain = DOMAINS[distro]
        self.world = World([RobotSpec(name="r1", battery_v=13.0)])
        self.server = Server(self.world, tcp_base=0)
        port = self.server.endpoints[0].tcp[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        self.fw = self.world.firmwares[0]
        self.setpoints: list[tuple[float, float]] = []
        self._sampling = True
        sampler = threading.Thread(target=self._sample, daemon=True)
        sampler.start()
        env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK.as_uri())
        env.pop("ROS_DOMAIN_ID", None)
        self.bridge = subprocess.Popen(
            [sys.executable, "-m", "p3dx", "ros2", f"socket://127.0.0.1:{port}", "--namespace",
             "r1", "--domain", str(self.domain), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        try:
            assert self.bridge.stdout is not None
            if not self.bridge.stdout.readline():
                raise RuntimeError(f"p3dx ros2 did not start: {self.bridge.stderr.read()}")
            node_env = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/root"),
                        "ROS_DOMAIN_ID": str(self.domain),
                        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
            t1 = time.monotonic()
            done = subprocess.run([str(self.interpreter), str(NODE), "r1"], env=node_env,
                                  capture_output=True, text=True, timeout=90)
            self.node_s = time.monotonic() - t1
            lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
            if done.returncode != 0 or not lines:
                raise RuntimeError(f"the real {distro} node failed ({done.returncode}): "
                                   f"{done.stderr[-3000:]}")
            self.report: dict[str, Any] = json.loads(lines[-1])
        finally:
            self._sampling = False
            self.bridge.terminate()
            out, err = self.bridge.communicate(timeout=10)
            self.server.stop()
            self.server.close()
        self.counters = json.loads(out.splitlines()[-1]) if out.strip() else {}
        self.bridge_stderr = err

    def _sample(self) -> None:
        """The velocity setpoints the firmware was given (what reached the robot)."""
        while self._sampling:
            self.setpoints.append((self.fw._vel_cmd, self.fw._rvel_cmd))
            time.sleep(0.01)

    def bridge_endpoints(self) -> list[dict[str, Any]]:
        return [e for e in self.report["endpoints"]
                if e["topic"].startswith(BRIDGE_TOPICS) and e["node"] != "/real_node"]


@pytest.fixture(scope="module", params=envs.DISTROS)
def run(request: pytest.FixtureRequest) -> RealRun:
    return RealRun(request.param)


def test_a_real_node_lists_the_driver_and_receives_every_topic(run: RealRun) -> None:
    report = run.report
    assert "/r1/p3dx" in report["nodes"], report["nodes"]
    received = report["received"]
    for topic in ("/r1/odom", "/r1/sonar", "/r1/battery_state", "/r1/motors_state",
                  "/r1/front_bumpers", "/r1/rear_bumpers", "/r1/stall"):
        assert received[topic] >= 5, (topic, received, run.bridge_stderr[-2000:])
    assert report["odom_frames"]["frame_id"] == "r1/odom"
    assert report["odom_frames"]["child"] == "r1/base_link"
    assert report["odom_frames"]["pose_cov_x"] >= 0.0
    events = [e["msg"] for e in report["rosout"] if e["name"] == "r1.p3dx"]
    assert any("serving the robot as node /r1/p3dx" in m for m in events), report["rosout"]
    assert any("motors enabled" in m for m in events), events


def test_every_endpoint_has_the_type_hash_rosidl_gives_its_type(run: RealRun) -> None:
    report = run.report
    expected = dict(report["own_hashes"])
    expected["tf2_msgs/msg/TFMessage"] = report["tf_message_hash"]
    endpoints = run.bridge_endpoints()
    topics = {(e["topic"], e["type"]) for e in endpoints}
    assert {("/r1/cmd_vel", "geometry_msgs/msg/Twist"),
            ("/r1/cmd_vel", "geometry_msgs/msg/TwistStamped"), ("/tf", "tf2_msgs/msg/TFMessage"),
            ("/tf_static", "tf2_msgs/msg/TFMessage"), ("/rosout", "rcl_interfaces/msg/Log"),
            ("/r1/odom", "nav_msgs/msg/Odometry")} <= topics, topics
    for e in endpoints:
        assert e["hash"] == expected[e["type"]], e


def test_tf_and_tf_static_are_offered_as_tf2_listens(run: RealRun) -> None:
    tf = [e for e in run.bridge_endpoints() if e["topic"] in ("/tf", "/tf_static")]
    assert {e["topic"] for e in tf} == {"/tf", "/tf_static"}
    for e in tf:
        assert e["tf_listener_compatible"] == "OK", e
    static = [e for e in tf if e["topic"] == "/tf_static"]
    assert all(e["durability"] == "TRANSIENT_LOCAL" for e in static), static


def test_the_node_owns_its_topics_in_the_graph(run: RealRun) -> None:
    """``ros2 node info /r1/p3dx``: the node's publishers and subscriptions by name."""
    by_node = run.report["by_node"]
    assert by_node["publishers"] == sorted(
        ["/r1/odom", "/r1/sonar", "/r1/battery_state", "/r1/motors_state", "/r1/front_bumpers",
         "/r1/rear_bumpers", "/r1/stall", "/tf", "/tf_static", "/rosout"]), by_node
    assert by_node["subscriptions"] == ["/r1/cmd_vel", "/r1/e_stop", "/r1/enable_motors"]


@pytest.mark.parametrize("run", ["jazzy"], indirect=True)
def test_topic_info_names_the_node_of_each_endpoint_on_jazzy(run: RealRun) -> None:
    """``ros2 topic info -v``. Jazzy only: Kilted (rmw_fastrtps_cpp 9.3) lists the node and its
    topics (above) but names these endpoints' node _CREATED_BY_BARE_DDS_APP_ (open: README)."""
    owners = {e["node"] for e in run.bridge_endpoints()}
    assert owners == {"/r1/p3dx"}, owners


def test_twist_and_twist_stamped_drive_and_silence_stops(run: RealRun) -> None:
    drive = run.report["drive"]
    assert run.report["matched"] == {"twist": 1, "stamped": 1}
    assert drive["twist_v"] == pytest.approx(0.3, abs=0.05), drive
    assert abs(drive["silent_v"]) < 0.02, drive
    assert drive["stamped_w"] == pytest.approx(0.5, abs=0.1), drive
    assert run.counters["received"] > 40 and run.counters["clamped"] >= 1, run.counters


def test_a_huge_twist_reaches_the_robot_on_its_arc_within_the_wheels_top_speed(
        run: RealRun) -> None:
    half = PARAMS.half_axle_m
    top = PARAMS.trans_vel_top_mps
    outer = [abs(v) + abs(w) * half for v, w in run.setpoints]
    assert max(outer) <= top + 0.01, max(outer)
    on_arc = [(v, w) for v, w in run.setpoints if v > 0.05 and abs(w / v - 10.0) < 0.3]
    assert on_arc, sorted(set(run.setpoints))[-10:]
