"""`p3dx ros2` seen by an independent ROS-2-like peer, over real RTPS on loopback.

The bridge runs as its own process (``python -m p3dx ros2 socket://…``) against an emulated
robot served by a `Server` in this process (so the tests can look at the firmware: its true
velocity, the commands it received). The peer is a Cyclone DDS participant of this process
that knows nothing of the product: its types are written below from the ``.msg`` files of
ros2/common_interfaces, ros2/geometry2, ros2/rcl_interfaces and ros2/rmw_dds_common (DDS type
``pkg::msg::dds_::Name_``, the fields in order), its topics are ROS names under ``rt/``, its
QoS are ROS 2's profiles (default: reliable, volatile, keep-last 10; sensor data: best effort,
keep-last 5; tf_static: transient-local keep-last 1). DDS refuses to match readers and
writers whose types differ, so every sample received proves the layout too.

Loopback only: ``fixtures/ros2/loopback.xml`` (interface lo, no multicast, peer 127.0.0.1).
DDS domains are the whole machine's: each test run takes its own block of five by its process
id (`DOMAIN`), so that two runs at once (two checkouts on one machine) do not see each other's
robots and peers.
"""

import json
import math
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pytest

cyclonedds = pytest.importorskip("cyclonedds", reason="the ros2 extra (cyclonedds)")

from cyclonedds.builtin import (  # noqa: E402
    BuiltinDataReader,
    BuiltinTopicDcpsPublication,
    BuiltinTopicDcpsSubscription,
)
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import (  # noqa: E402
    array,
    bounded_str,
    float32,
    float64,
    int32,
    sequence,
    uint8,
    uint32,
)
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

from p3dx.emulator import RobotSpec, Server, World  # noqa: E402
from p3dx.emulator.firmware import beam_range  # noqa: E402
from p3dx.params import builtin_params  # noqa: E402
from p3dx.ros2.xtypes import build_like_rosidl  # noqa: E402

# 50, 55, … 225 (+0..+4: the bridge, the mission, the daemon, the wall, read-only); ROS allows
# up to 232.
# (A fixed domain let a concurrent run's peer readers show up as the mission's.)
DOMAIN = 50 + 5 * (os.getpid() % 36)
LOOPBACK = Path(__file__).resolve().parent.parent / "fixtures" / "ros2" / "loopback.xml"
# The peer's types carry rosidl's XTypes type objects, as a real ROS 2 node's do (see below), whose
# collection elements have no try-construct flag: Cyclone DDS 11 refuses those unless told.
PEER_CONFIG = (LOOPBACK.as_uri() + ",<CycloneDDS><Domain Id=\"any\"><Compatibility>"
               "<AllowInvalidTryConstruct>true</AllowInvalidTryConstruct>"
               "</Compatibility></Domain></CycloneDDS>")
WALL_X_M = 4.0  # a wall across the robot's path, seen by the front sonars
PARAMS = builtin_params("p3dx-sh")

# ---------------------------------------------------------------------------------------------
# The peer's types, from the .msg files (no `from __future__ import annotations` here:
# Cyclone resolves these annotations at run time)


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    data: bool = False


@dataclass
class UInt8(IdlStruct, typename="std_msgs::msg::dds_::UInt8_"):
    data: uint8 = 0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped] = field(default_factory=list)


@dataclass
class PointField(IdlStruct, typename="sensor_msgs::msg::dds_::PointField_"):
    name: str = ""
    offset: uint32 = 0
    datatype: uint8 = 0
    count: uint32 = 0


@dataclass
class PointCloud2(IdlStruct, typename="sensor_msgs::msg::dds_::PointCloud2_"):
    header: Header = field(default_factory=Header)
    height: uint32 = 0
    width: uint32 = 0
    fields: sequence[PointField] = field(default_factory=list)
    is_bigendian: bool = False
    point_step: uint32 = 0
    row_step: uint32 = 0
    data: sequence[uint8] = field(default_factory=list)
    is_dense: bool = False


@dataclass
class BatteryState(IdlStruct, typename="sensor_msgs::msg::dds_::BatteryState_"):
    header: Header = field(default_factory=Header)
    voltage: float32 = 0.0
    temperature: float32 = 0.0
    current: float32 = 0.0
    charge: float32 = 0.0
    capacity: float32 = 0.0
    design_capacity: float32 = 0.0
    percentage: float32 = 0.0
    power_supply_status: uint8 = 0
    power_supply_health: uint8 = 0
    power_supply_technology: uint8 = 0
    present: bool = False
    cell_voltage: sequence[float32] = field(default_factory=list)
    cell_temperature: sequence[float32] = field(default_factory=list)
    location: str = ""
    serial_number: str = ""


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class PathMsg(IdlStruct, typename="nav_msgs::msg::dds_::Path_"):
    header: Header = field(default_factory=Header)
    poses: sequence[PoseStamped] = field(default_factory=list)


@dataclass
class PoseArray(IdlStruct, typename="geometry_msgs::msg::dds_::PoseArray_"):
    header: Header = field(default_factory=Header)
    poses: sequence[Pose] = field(default_factory=list)


@dataclass
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):  # Iron and later
    data: array[uint8, 16] = field(default_factory=lambda: [0] * 16)


@dataclass
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: bounded_str[256] = ""
    node_name: bounded_str[256] = ""
    reader_gid_seq: sequence[Gid] = field(default_factory=list)
    writer_gid_seq: sequence[Gid] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo(IdlStruct,
                              typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: sequence[NodeEntitiesInfo] = field(default_factory=list)


@dataclass
class GidHumble(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):  # Humble and older
    data: array[uint8, 24] = field(default_factory=lambda: [0] * 24)


@dataclass
class NodeEntitiesInfoHumble(IdlStruct,
                             typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: bounded_str[256] = ""
    node_name: bounded_str[256] = ""
    reader_gid_seq: sequence[GidHumble] = field(default_factory=list)
    writer_gid_seq: sequence[GidHumble] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfoHumble(
        IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: GidHumble = field(default_factory=GidHumble)
    node_entities_info_seq: sequence[NodeEntitiesInfoHumble] = field(default_factory=list)


# ROS 2's QoS profiles (rmw_qos_profile_default, _sensor_data; tf2's static profile)
def ros_qos(reliable: bool = True, depth: int = 10, transient_local: bool = False) -> Qos:
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)) if reliable
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


DEFAULT = ros_qos()
SENSOR = ros_qos(reliable=False, depth=5)
TF_STATIC = ros_qos(depth=1, transient_local=True)

# The XTypes flags of a real ROS 2 node's types: rosidl's type support writes the element flags
# of arrays and sequences as 0 where Cyclone's binding writes TRY_CONSTRUCT1, so the identifiers
# of Odometry, PointCloud2, … differ; Cyclone 11 then fails to find Odometry assignable (measured)
# and never matches. Built as rosidl builds them, the peer's independent layouts give the same
# identifiers as a real node's when, and only when, they are the same layouts.
build_like_rosidl([Bool, UInt8, Odometry, TFMessage, PointCloud2, BatteryState, Twist,
                   PathMsg, PoseArray, PoseStamped, ParticipantEntitiesInfo,
                   ParticipantEntitiesInfoHumble])

# ---------------------------------------------------------------------------------------------
# The set-up: emulator in a thread, bridge in a child process, the peer here


class Bench:
    def __init__(self, domain: int = DOMAIN, wall_x_m: float = WALL_X_M,
                 options: tuple[str, ...] = ()) -> None:
        self.domain = domain
        self.world = World([RobotSpec(name="r1", battery_v=13.0)],
                           walls=[(wall_x_m, -3.0, wall_x_m, 3.0)])
        self.server = Server(self.world, tcp_base=0)
        self.port = self.server.endpoints[0].tcp[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.fw = self.world.firmwares[0]
        env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK.as_uri())
        env.pop("ROS_DOMAIN_ID", None)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "p3dx", "ros2", f"socket://127.0.0.1:{self.port}",
             "--namespace", "r1", "--domain", str(domain), "--json", *options],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"p3dx ros2 did not start: {self.proc.stderr.read()}")
        self.ready = json.loads(line)
        self.dp = DomainParticipant(domain)
        self._topics: dict[str, Topic] = {}

    def topic(self, name: str, data_type: type) -> Topic:
        if name not in self._topics:
            self._topics[name] = Topic(self.dp, name, data_type)
        return self._topics[name]

    def reader(self, name: str, data_type: type, qos: Qos = DEFAULT) -> DataReader:
        return DataReader(self.dp, self.topic(name, data_type), qos=qos)

    def writer(self, name: str, data_type: type, qos: Qos = DEFAULT) -> DataWriter:
        return DataWriter(self.dp, self.topic(name, data_type), qos=qos)

    def true_speed(self) -> tuple[float, float]:
        _, _, _, u, w = self.fw.true_state()
        return u, w

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self.server.stop()
        self.thread.join(5)
        self.server.close()


MISSION_DOMAIN = DOMAIN + 1  # the mission's own domain: the bridge of the other tests is apart
MISSION_S = 60.0  # longer than the tests take: the last test interrupts it


@pytest.fixture(scope="module")
def loopback() -> None:
    os.environ["CYCLONEDDS_URI"] = PEER_CONFIG  # before this process's first participant


@pytest.fixture(scope="module")
def mission_run(loopback: None) -> Iterator[subprocess.Popen[str]]:
    """``p3dx run sim-line --realtime --ros2``, started first: it connects its three robots
    while the other tests run, and the last test looks at it and interrupts it."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(MISSION_DOMAIN))
    proc = subprocess.Popen(
        [sys.executable, "-m", "p3dx", "run", "sim-line", "--realtime", "--ros2",
         "--duration", str(MISSION_S)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


@pytest.fixture(scope="module")
def bench(loopback: None, mission_run: subprocess.Popen[str]) -> Iterator[Bench]:
    b = Bench()
    try:
        yield b
    finally:
        b.close()


def wait_for(what: Callable[[], Any], timeout: float, step: float = 0.01) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = what()
        if got:
            return got
        time.sleep(step)
    return what()


def take_until(reader: DataReader, n: int, timeout: float) -> list[Any]:
    out: list[Any] = []
    end = time.monotonic() + timeout
    kind = reader.topic.data_type
    while len(out) < n and time.monotonic() < end:
        out += [s for s in reader.take(N=32) if isinstance(s, kind)]
        time.sleep(0.01)
    return out


def yaw_of(q: Quaternion) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class Publisher:
    """cmd_vel at a fixed rate from a thread, as teleop_twist_keyboard would (reliable)."""

    def __init__(self, bench: Bench, make: Callable[[int], Twist], rate_hz: float) -> None:
        self.writer = bench.writer("rt/r1/cmd_vel", Twist)
        self.make, self.period = make, 1.0 / rate_hz
        self.stop = threading.Event()
        self.count = 0
        self.last_write = 0.0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        nxt = time.monotonic()
        while not self.stop.is_set():
            self.writer.write(self.make(self.count))
            self.last_write = time.monotonic()
            self.count += 1
            nxt += self.period
            time.sleep(max(0.0, nxt - time.monotonic()))

    def __enter__(self) -> "Publisher":
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(2)


def enable_motors(bench: Bench) -> None:
    w = bench.writer("rt/r1/enable_motors", Bool)
    for _ in range(20):  # a new writer needs a moment to be matched: repeat until it works
        w.write(Bool(True))
        if wait_for(lambda: bench.fw.motors_enabled, 0.2):
            return
    raise AssertionError("enable_motors true did not enable the motors")


# ---------------------------------------------------------------------------------------------

PUBLISHED = {  # ROS topic -> (DDS type, durability), as a ROS 2 driver node offers them
    "rt/r1/odom": ("nav_msgs::msg::dds_::Odometry_", "Volatile"),
    "rt/tf": ("tf2_msgs::msg::dds_::TFMessage_", "Volatile"),
    "rt/tf_static": ("tf2_msgs::msg::dds_::TFMessage_", "TransientLocal"),
    "rt/r1/sonar": ("sensor_msgs::msg::dds_::PointCloud2_", "Volatile"),
    "rt/r1/battery_state": ("sensor_msgs::msg::dds_::BatteryState_", "Volatile"),
    "rt/r1/motors_state": ("std_msgs::msg::dds_::Bool_", "Volatile"),
    "rt/r1/front_bumpers": ("std_msgs::msg::dds_::UInt8_", "Volatile"),
    "rt/r1/rear_bumpers": ("std_msgs::msg::dds_::UInt8_", "Volatile"),
    "rt/r1/stall": ("std_msgs::msg::dds_::Bool_", "Volatile"),
    "ros_discovery_info": ("rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_",
                           "TransientLocal"),
    "rt/rosout": ("rcl_interfaces::msg::dds_::Log_", "TransientLocal"),
}
SUBSCRIBED = {  # (ROS topic, DDS type): cmd_vel as Twist and as TwistStamped
    ("rt/r1/cmd_vel", "geometry_msgs::msg::dds_::Twist_"),
    ("rt/r1/cmd_vel", "geometry_msgs::msg::dds_::TwistStamped_"),
    ("rt/r1/enable_motors", "std_msgs::msg::dds_::Bool_"),
    ("rt/r1/e_stop", "std_msgs::msg::dds_::Bool_"),
}
TYPE_HASH = re.compile(rb"typehash=RIHS01_[0-9a-f]{64};")  # the RMWs' endpoint USER_DATA


def endpoints(bench: Bench, builtin: Any, names: set[Any], by_type: bool = False
              ) -> dict[Any, Any]:
    """The bridge's endpoints by topic name (or by (name, type) with ``by_type``)."""
    reader = BuiltinDataReader(bench.dp, builtin)
    me = bench.dp.guid
    found: dict[Any, Any] = {}

    def more() -> bool:
        for s in reader.take(N=256):
            key = (s.topic_name, s.type_name) if by_type else s.topic_name
            if getattr(s, "participant_key", me) != me and key in names:
                found[key] = s
        return set(found) == names

    wait_for(more, 5.0, 0.05)
    return found


def test_every_topic_has_its_ros_name_type_and_a_qos_ros_readers_match(bench: Bench) -> None:
    pubs = endpoints(bench, BuiltinTopicDcpsPublication, set(PUBLISHED))
    assert set(pubs) == set(PUBLISHED)
    for name, (type_name, durability) in PUBLISHED.items():
        ep = pubs[name]
        assert ep.type_name == type_name, name
        # reliable writers: they match ROS's reliable default readers and best-effort ones
        assert isinstance(ep.qos[Policy.Reliability], Policy.Reliability.Reliable), name
        assert ep.qos[Policy.Durability] == getattr(Policy.Durability, durability), name
        rep = ep.qos[Policy.DataRepresentation]
        assert rep is None or (rep.use_cdrv0_representation
                               and not rep.use_xcdrv2_representation), name
        assert TYPE_HASH.fullmatch(ep.qos[Policy.Userdata].data), name
    subs = endpoints(bench, BuiltinTopicDcpsSubscription, SUBSCRIBED, by_type=True)
    assert set(subs) == SUBSCRIBED
    for key, ep in subs.items():
        assert TYPE_HASH.fullmatch(ep.qos[Policy.Userdata].data), key
        if key[0] == "rt/r1/cmd_vel":
            # best effort, so a best-effort joystick publisher matches as well as teleop's
            assert ep.qos[Policy.Reliability] == Policy.Reliability.BestEffort, key
    e_stop = subs[("rt/r1/e_stop", "std_msgs::msg::dds_::Bool_")]
    assert isinstance(e_stop.qos[Policy.Reliability], Policy.Reliability.Reliable)
    assert bench.ready == {"ready": True, "namespace": "/r1", "domain": DOMAIN,
                           "ros_distro": "jazzy", "node": "/r1/p3dx", "commands": True}


def test_odom_tf_battery_and_sonar_carry_the_emulated_robot(bench: Bench) -> None:
    odom_r = bench.reader("rt/r1/odom", Odometry)
    tf_r = bench.reader("rt/tf", TFMessage, ros_qos(depth=100))
    sonar_r = bench.reader("rt/r1/sonar", PointCloud2, SENSOR)  # as RViz subscribes
    battery_r = bench.reader("rt/r1/battery_state", BatteryState)
    motors_r = bench.reader("rt/r1/motors_state", Bool)
    odoms = take_until(odom_r, 5, 5.0)
    assert len(odoms) >= 5
    # one odom per SIP: 10 Hz
    stamps = [o.header.stamp.sec + o.header.stamp.nanosec * 1e-9 for o in odoms]
    gaps = [b - a for a, b in pairwise(stamps)]
    assert all(0.05 < g < 0.2 for g in gaps), gaps
    assert abs(stamps[-1] - time.time()) < 1.0  # wall-clock stamps
    o = odoms[-1]
    assert (o.header.frame_id, o.child_frame_id) == ("r1/odom", "r1/base_link")
    x, y, yaw = bench.fw.true_pose()
    p = o.pose.pose
    assert p.position.x == pytest.approx(x, abs=0.005)
    assert p.position.y == pytest.approx(y, abs=0.005)
    assert yaw_of(p.orientation) == pytest.approx(yaw, abs=0.01)
    tfs = take_until(tf_r, 2, 3.0)
    assert tfs
    t = tfs[-1].transforms[0]
    assert (t.header.frame_id, t.child_frame_id) == ("r1/odom", "r1/base_link")
    assert t.transform.translation.x == pytest.approx(x, abs=0.005)
    battery = take_until(battery_r, 1, 3.0)[-1]
    assert battery.voltage == pytest.approx(13.0, abs=0.2) and battery.present
    assert math.isnan(battery.percentage)  # a Pioneer does not measure it
    assert take_until(motors_r, 1, 3.0)[-1].data == bench.fw.motors_enabled
    # The sonars that see the wall 4 m ahead give points where the emulator's beam model (its
    # physics, the truth here) puts the echo: transducer + range along its heading.
    expected = []
    for sx, sy, th in PARAMS.sonar_poses:
        c, s = math.cos(yaw), math.sin(yaw)
        r = beam_range(x + c * sx - s * sy, y + s * sx + c * sy, yaw + th, bench.world.walls)
        if r < PARAMS.sonar_max_range_m:
            expected.append((sx + r * math.cos(th), sy + r * math.sin(th)))
    assert len(expected) >= 4  # the front of the ring
    clouds = take_until(sonar_r, 10, 4.0)
    points = []
    for c in clouds:
        assert c.header.frame_id == "r1/base_link" and c.point_step == 12
        assert [f.name for f in c.fields] == ["x", "y", "z"]
        points += [struct.unpack_from("<fff", bytes(c.data), 12 * i) for i in range(c.width)]
    assert len(points) >= len(expected)  # ten SIPs fire the whole ring at least once
    for px, py, pz in points:
        assert pz == 0.0
        assert min(math.hypot(px - ex, py - ey) for ex, ey in expected) < 0.005, (px, py)
    for ex, ey in expected:  # and every echoing transducer shows up
        assert min(math.hypot(px - ex, py - ey) for px, py, _ in points) < 0.005, (ex, ey)


def test_tf_static_reaches_a_late_listener_with_the_sonar_ring(bench: Bench) -> None:
    # created long after the bridge wrote it: transient-local keeps it for late joiners
    late = bench.reader("rt/tf_static", TFMessage, TF_STATIC)
    msg = take_until(late, 1, 3.0)
    assert msg, "no /tf_static for a late listener"
    transforms = msg[-1].transforms
    assert len(transforms) == len(PARAMS.sonar_poses)
    for i, (t, (sx, sy, th)) in enumerate(zip(transforms, PARAMS.sonar_poses, strict=True)):
        assert (t.header.frame_id, t.child_frame_id) == ("r1/base_link", f"r1/sonar_{i}")
        assert (t.transform.translation.x, t.transform.translation.y) == (sx, sy)
        assert yaw_of(t.transform.rotation) == pytest.approx(th, abs=1e-9)


def test_ros_discovery_info_names_the_node_and_its_endpoints(bench: Bench) -> None:
    reader = bench.reader("ros_discovery_info", ParticipantEntitiesInfo,
                          ros_qos(depth=1, transient_local=True))
    infos = take_until(reader, 1, 3.0)
    assert infos, "no ros_discovery_info"
    info = infos[-1]
    nodes = {(n.node_namespace, n.node_name): n for n in info.node_entities_info_seq}
    assert ("/r1", "p3dx") in nodes
    pubs = endpoints(bench, BuiltinTopicDcpsPublication, {"rt/r1/odom"})
    odom = pubs["rt/r1/odom"]
    assert bytes(info.gid.data) == odom.participant_key.bytes
    node = nodes[("/r1", "p3dx")]
    assert odom.key.bytes in {bytes(g.data) for g in node.writer_gid_seq}
    assert len(node.reader_gid_seq) == 4 and len(node.writer_gid_seq) == 10


def test_cmd_vel_drives_the_robot_and_silence_stops_it(bench: Bench) -> None:
    enable_motors(bench)
    odom_r = bench.reader("rt/r1/odom", Odometry)
    with Publisher(bench, lambda k: Twist(Vector3(0.3, 0.0, 0.0), Vector3(0.0, 0.0, 0.1)),
                   10.0) as pub:
        assert wait_for(lambda: bench.true_speed()[0] > 0.25, 3.0), bench.true_speed()
        time.sleep(0.5)
        u, w = bench.true_speed()
        assert u == pytest.approx(0.3, abs=0.03) and w == pytest.approx(0.1, abs=0.03)
        odoms = take_until(odom_r, 3, 1.0)
        assert odoms[-1].twist.twist.linear.x == pytest.approx(0.3, abs=0.03)
    last = pub.last_write
    # Still moving well after the last Twist: only the driver's 0.6 s timeout stops it ...
    time.sleep(max(0.0, last + 0.45 - time.monotonic()))
    assert bench.true_speed()[0] > 0.2
    # ... and it does: zero velocity commanded, the robot decelerates to rest.
    assert wait_for(lambda: abs(bench.true_speed()[0]) < 0.005, 3.0), bench.true_speed()
    stopped_after = time.monotonic() - last
    assert 0.6 < stopped_after < 2.5
    time.sleep(0.3)
    take_until(odom_r, 100, 0.05)  # drop the backlog
    odom = take_until(odom_r, 1, 1.0)[-1]
    x, y, yaw = bench.fw.true_pose()
    assert x > 0.3
    assert odom.pose.pose.position.x == pytest.approx(x, abs=0.01)
    assert odom.pose.pose.position.y == pytest.approx(y, abs=0.01)
    assert yaw_of(odom.pose.pose.orientation) == pytest.approx(yaw, abs=0.02)


NASTY = [math.nan, math.inf, -math.inf, 1e300, -1e300, 50.0, -50.0, 0.2, -0.2]
FLOOD_N, FLOOD_HZ = 1500, 1000.0


def flood_twist(k: int) -> Twist:
    """The k-th Twist of the flood: huge and broken values, the sign alternating every 200 so
    that the robot stays near where it is."""
    return Twist(Vector3(NASTY[k % len(NASTY)] * (1 if (k // 200) % 2 else -1)),
                 Vector3(0.0, 0.0, NASTY[(k * 7) % len(NASTY)]))


# The flood comes from a process of its own: 1 kHz from a thread of this process, which also
# runs the emulator, is not what a loaded CI machine gives (it measured 260-400 Hz).
FLOOD_PEER = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic
from test_ros2 import DEFAULT, FLOOD_HZ, FLOOD_N, Twist, flood_twist

dp = DomainParticipant(int(sys.argv[2]))
writer = DataWriter(dp, Topic(dp, "rt/r1/cmd_vel", Twist), qos=DEFAULT)
end = time.monotonic() + 10.0
while not writer.get_matched_subscriptions() and time.monotonic() < end:
    time.sleep(0.01)
samples = [flood_twist(k) for k in range(FLOOD_N)]
t0 = time.monotonic()
for k, twist in enumerate(samples):
    writer.write(twist)
    ahead = t0 + (k + 1) / FLOOD_HZ - time.monotonic()
    if ahead > 0.0:  # behind: catch up at once (even sleep(0) gives the CPU away)
        time.sleep(ahead)
print(json.dumps({"sent": FLOOD_N, "seconds": time.monotonic() - t0}), flush=True)
"""


def test_nan_huge_values_and_a_1khz_flood_never_pass_the_limits(bench: Bench) -> None:
    enable_motors(bench)
    odom_r = bench.reader("rt/r1/odom", Odometry)
    take_until(odom_r, 100, 0.05)
    vmax, wmax = PARAMS.trans_vel_max_mps, PARAMS.rot_vel_max_radps
    vel0 = bench.fw.stats.commands["VEL"]
    worst_u = worst_w = 0.0
    odoms: list[Odometry] = []
    flood = subprocess.Popen(
        [sys.executable, "-c", FLOOD_PEER, str(Path(__file__).parent), str(DOMAIN)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, CYCLONEDDS_URI=PEER_CONFIG))
    while flood.poll() is None:
        u, w = bench.true_speed()
        worst_u, worst_w = max(worst_u, abs(u)), max(worst_w, abs(w))
        odoms += [o for o in odom_r.take(N=32) if isinstance(o, Odometry)]
        time.sleep(0.005)
    out, err = flood.communicate()
    assert flood.returncode == 0, err
    report = json.loads(out)
    sent, seconds = report["sent"], report["seconds"]
    rate = sent / seconds
    print(f"flood: {sent} Twists in {seconds:.2f} s ({rate:.0f} Hz)")
    assert rate > 500  # it was a flood (paced at 1 kHz; a loaded machine comes short)
    vels = bench.fw.stats.commands["VEL"] - vel0
    assert worst_u <= vmax + 0.01 and worst_w <= wmax + 0.02
    # the driver kept its SIP cycle (10 Hz: no gap in odom) and the link was not flooded: at
    # most one VEL per 20 ms reached the firmware
    stamps = [o.header.stamp.sec + o.header.stamp.nanosec * 1e-9 for o in odoms]
    assert len(odoms) >= 13 and max(b - a for a, b in pairwise(stamps)) < 0.2
    assert vels <= seconds / 0.02 + 10
    # the last Twist of the flood: whatever it was, the robot is not left beyond a stop/limit,
    # and the driver answers at once afterwards
    with Publisher(bench, lambda k: Twist(Vector3(math.nan)), 10.0):
        assert wait_for(lambda: abs(bench.true_speed()[0]) < 0.005, 3.0)
    with Publisher(bench, lambda k: Twist(Vector3(-0.2)), 10.0):
        assert wait_for(lambda: bench.true_speed()[0] < -0.15, 3.0), bench.true_speed()


def test_e_stop_latches_until_released(bench: Bench) -> None:
    enable_motors(bench)
    estop = bench.writer("rt/r1/e_stop", Bool)
    time.sleep(0.3)  # matched
    estop.write(Bool(True))
    time.sleep(0.3)
    with Publisher(bench, lambda k: Twist(Vector3(0.3)), 10.0):
        time.sleep(1.0)
        assert abs(bench.true_speed()[0]) < 0.005  # refused while latched
        estop.write(Bool(False))
        enable_motors(bench)
        assert wait_for(lambda: bench.true_speed()[0] > 0.2, 3.0), bench.true_speed()


def test_terminating_the_bridge_stops_the_robot(bench: Bench) -> None:
    enable_motors(bench)
    with Publisher(bench, lambda k: Twist(Vector3(-0.25)), 10.0):
        assert wait_for(lambda: bench.true_speed()[0] < -0.2, 3.0)
        bench.proc.send_signal(signal.SIGTERM)
        out, err = bench.proc.communicate(timeout=10)
    assert bench.proc.returncode == 128 + signal.SIGTERM, err  # stopped by a signal, cleanly
    # stop, ENABLE 0, CLOSE: the firmware is left with zero setpoints, motors off, no session
    # (its plant is no longer integrated once the SIPs stop, so its speed is not the measure)
    assert wait_for(lambda: bench.fw.state != "open", 3.0)
    assert bench.fw.targets == (0.0, 0.0) and not bench.fw.motors_enabled
    counters = json.loads(out.strip().splitlines()[-1])
    assert counters["received"] > 0 and counters["sent"] > 0 and counters["publish_errors"] == 0


def test_sighup_and_a_link_lost_first_end_the_bridge_truthfully(loopback: None) -> None:
    """Issue 22: SIGHUP (the terminal closed) ends the bridge as SIGTERM does, counters
    included; and with the emulator killed first (the docs' `kill %2 %1`) nothing can stop
    the robot over the link, so the bridge does not claim it did."""
    for signum, lose_link in ((signal.SIGHUP, False), (signal.SIGTERM, True)):
        bench = Bench(domain=DOMAIN + 4)
        try:
            if lose_link:
                bench.server.stop()
                bench.thread.join(5)
                bench.server.close()
                time.sleep(1.0)  # the driver sees the link go
            bench.proc.send_signal(signum)
            out, err = bench.proc.communicate(timeout=15)
            assert bench.proc.returncode == 128 + signum, err
            counters = json.loads(out.strip().splitlines()[-1])
            assert counters["robot_closed"] is not lose_link and "received" in counters
            if not lose_link:
                assert wait_for(lambda b=bench: b.fw.state != "open", 3.0)
        finally:
            bench.close()


def test_a_wall_shows_on_stall_and_the_front_bumpers(loopback: None) -> None:
    """Driven into a wall (the emulator's physics: blocked, stall bits, the bumper segment it
    touched), the robot says so on ``stall`` and ``front_bumpers``; not before."""
    bench = Bench(domain=DOMAIN + 3, wall_x_m=0.5)
    try:
        stall_r = bench.reader("rt/r1/stall", Bool)
        front_r = bench.reader("rt/r1/front_bumpers", UInt8)
        rear_r = bench.reader("rt/r1/rear_bumpers", UInt8)
        free = take_until(stall_r, 2, 5.0), take_until(front_r, 2, 1.0)
        assert free[0] and not any(s.data for s in free[0])
        assert free[1] and not any(b.data for b in free[1])
        enable_motors(bench)
        stalls: list[Bool] = []
        fronts: list[UInt8] = []
        with Publisher(bench, lambda k: Twist(Vector3(0.3)), 10.0):
            end = time.monotonic() + 6.0
            while time.monotonic() < end and not (any(s.data for s in stalls)
                                                  and any(b.data for b in fronts)):
                stalls += take_until(stall_r, 1, 0.1)
                fronts += take_until(front_r, 1, 0.1)
        assert bench.fw.stats.stall_steps > 0  # the emulator did block it
        assert any(s.data for s in stalls), "no stall on /r1/stall"
        assert any(b.data for b in fronts), "no bumper on /r1/front_bumpers"
        # straight ahead: the middle one of the five front segments (bit 2)
        assert {b.data for b in fronts} <= {0, 0b00100}, [b.data for b in fronts]
        assert not any(b.data for b in take_until(rear_r, 3, 1.0))
    finally:
        bench.close()


def test_read_only_serves_the_topics_and_takes_no_command(loopback: None) -> None:
    bench = Bench(domain=DOMAIN + 4, options=("--read-only", "--enable-motors"))
    try:
        assert bench.ready["commands"] is False
        odoms = take_until(bench.reader("rt/r1/odom", Odometry), 3, 5.0)
        assert len(odoms) >= 3
        assert bench.fw.motors_enabled  # --enable-motors: it could move, were it told to
        with Publisher(bench, lambda k: Twist(Vector3(0.3), Vector3(0.0, 0.0, 0.5)), 10.0):
            time.sleep(1.5)
            assert bench.true_speed() == (0.0, 0.0)
        assert bench.fw.stats.commands["VEL"] == 0 and bench.fw.stats.commands["RVEL"] == 0
        reader = BuiltinDataReader(bench.dp, BuiltinTopicDcpsSubscription)
        subs = {s.topic_name for s in reader.take(N=256) if s.participant_key != bench.dp.guid}
        assert not {n for n in subs if n.startswith("rt/")}, subs
    finally:
        bench.close()


# ---------------------------------------------------------------------------------------------
# p3dx run --realtime --ros2: the mission's robots, reference and desired places on ROS 2


def test_a_realtime_mission_on_ros2_shows_robots_reference_and_places(
        mission_run: subprocess.Popen[str]) -> None:
    from p3dx.control.mission import load_mission
    from p3dx.paths import fixture

    proc = mission_run
    dp = DomainParticipant(MISSION_DOMAIN)

    def reader(name: str, kind: type, qos: Qos = DEFAULT) -> DataReader:
        return DataReader(dp, Topic(dp, name, kind), qos=qos)

    pubs_r = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    subs_r = BuiltinDataReader(dp, BuiltinTopicDcpsSubscription)
    odoms = [reader(f"rt/{r}/odom", Odometry) for r in ("r1", "r2", "r3")]
    desired_r = reader("rt/mission/desired", PoseArray)
    got_odom = [take_until(r, 3, 15.0) for r in odoms]
    assert all(len(o) >= 3 for o in got_odom), ([len(o) for o in got_odom], proc.poll())
    desired = take_until(desired_r, 5, 5.0)
    paths = take_until(reader("rt/mission/reference", PathMsg,
                              ros_qos(depth=1, transient_local=True)), 1, 3.0)  # late joiner
    statics = take_until(reader("rt/tf_static", TFMessage,
                                ros_qos(depth=10, transient_local=True)), 4, 3.0)
    pubs = {s.topic_name for s in pubs_r.take(N=256) if s.participant_key != dp.guid}
    subs = {s.topic_name for s in subs_r.take(N=256) if s.participant_key != dp.guid}
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=15)
    assert proc.returncode == 130 and "robots stopped" in err, err  # Ctrl-C: stopped, closed
    mission = load_mission(fixture("missions", "sim-line.yaml"))
    # the reference: frame world, each pose where the mission's reference is at that time
    path = paths[-1]
    assert path.header.frame_id == "world" and len(path.poses) >= 8
    t0 = path.header.stamp.sec + path.header.stamp.nanosec * 1e-9
    for p in path.poses:
        t = p.header.stamp.sec + p.header.stamp.nanosec * 1e-9 - t0
        ref = mission.reference.sample(t)
        assert p.pose.position.x == pytest.approx(float(ref.x), abs=1e-6)
        assert p.pose.position.y == pytest.approx(float(ref.y), abs=1e-6)
        assert yaw_of(p.pose.orientation) == pytest.approx(float(ref.psi), abs=1e-6)
    assert t == pytest.approx(MISSION_S, abs=1e-6)  # --duration: the path the run follows
    # the desired places: one per robot, the leader's on the reference
    d = desired[-1]
    assert d.header.frame_id == "world" and len(d.poses) == 3
    ref_line = mission.reference.sample(np.linspace(0.0, MISSION_S, 60001))
    lead = d.poses[0].position
    assert min(np.hypot(ref_line.x - lead.x, ref_line.y - lead.y)) < 0.005
    # odometry frames hang off world; each robot's odom in its own frames
    frames = {(t.header.frame_id, t.child_frame_id) for m in statics for t in m.transforms}
    assert {("world", f"{r}/odom") for r in ("r1", "r2", "r3")} <= frames
    assert {(o[-1].header.frame_id, o[-1].child_frame_id) for o in got_odom} == {
        (f"{r}/odom", f"{r}/base_link") for r in ("r1", "r2", "r3")}
    # a mission takes no command from the network: its participant, whose writers we saw,
    # has no reader at all (no cmd_vel, enable_motors, e_stop)
    assert {"rt/r1/odom", "rt/mission/desired", "rt/mission/reference"} <= pubs
    assert not {n for n in subs if n.startswith("rt/")}, subs


# ---------------------------------------------------------------------------------------------
# The daemon's `ros2:` section: its robot and its mission on ROS 2, never a command from it

DAEMON_DOMAIN = DOMAIN + 2


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(120)
def test_a_daemon_with_a_ros2_section_serves_its_robot_and_mission(
        loopback: None, tmp_path: Path) -> None:
    import yaml

    from p3dx import fleet as FL
    from p3dx.control.mission import load_mission
    from p3dx.mission.runner import axle_start
    from p3dx.paths import fixture

    mission_file = Path(fixture("missions", "exp-line.yaml"))
    data = yaml.safe_load(mission_file.read_text())
    data["duration_s"] = 5.0
    data["reference"]["segments"][0]["line"]["duration_s"] = 5.0
    text = yaml.safe_dump(data, sort_keys=False)
    mission = load_mission(mission_file)
    pose = axle_start(mission.robots[0].start, PARAMS.a_m)
    world = World([RobotSpec(name="r1", pose=pose)])
    server = Server(world, tcp_base=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    fw = world.firmwares[0]
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    config = tmp_path / "r1.yaml"
    config.write_text(yaml.safe_dump({
        "fleet": "rosd", "robot": "r1", "url": f"socket://127.0.0.1:{server.endpoints[0].tcp[1]}",
        "pose": {"x_m": pose[0], "y_m": pose[1], "yaw_deg": math.degrees(pose[2])},
        "zenoh": {"listen": [endpoint]},
        "ros2": {"namespace": "lab/r1", "domain": DAEMON_DOMAIN, "ros_distro": "humble"}}))
    env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK.as_uri())
    for name in ("ROS_DOMAIN_ID", "ROS_DISTRO"):
        env.pop(name, None)
    err_path = tmp_path / "daemon.stderr"
    with open(err_path, "w") as err_file:
        proc = subprocess.Popen([sys.executable, "-m", "p3dx", "daemon", str(config)],
                                stdout=subprocess.PIPE, stderr=err_file, text=True, env=env)
    bus: Any = None
    cmd_stop = threading.Event()
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline(), proc.stdout.readline()]
        assert lines[-1].strip() == "ready", (lines, err_path.read_text())
        # The peer: a ROS 2 participant of its own, ROS names, types and QoS
        dp = DomainParticipant(DAEMON_DOMAIN)

        def reader(name: str, kind: type, qos: Qos = DEFAULT) -> DataReader:
            return DataReader(dp, Topic(dp, name, kind), qos=qos)

        pubs_r = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
        subs_r = BuiltinDataReader(dp, BuiltinTopicDcpsSubscription)
        odom_r = reader("rt/lab/r1/odom", Odometry)
        desired_r = reader("rt/lab/r1/desired", PoseStamped)
        # idle: the odometry in the fleet's frame (the config's pose) is the emulator's truth
        idle = take_until(odom_r, 3, 10.0)
        assert len(idle) >= 3, err_path.read_text()
        o = idle[-1]
        assert (o.header.frame_id, o.child_frame_id) == ("lab/r1/odom", "lab/r1/base_link")
        assert o.pose.pose.position.x == pytest.approx(pose[0], abs=0.005)
        assert o.pose.pose.position.y == pytest.approx(pose[1], abs=0.005)

        # Someone on the ROS 2 network insists on turning the robot, all along
        def turn() -> None:
            writer = DataWriter(dp, Topic(dp, "rt/lab/r1/cmd_vel", Twist), qos=DEFAULT)
            while not cmd_stop.wait(0.05):
                writer.write(Twist(Vector3(0.0), Vector3(0.0, 0.0, 1.0)))

        threading.Thread(target=turn, daemon=True).start()
        # The operator starts the mission over the fleet's Zenoh network
        bus = FL.Bus("rosd", FL.BusConfig((), (endpoint,)))
        states: list[Any] = []
        bus.subscribe(FL.state_key("rosd", "r1"), lambda p, k, t: states.append(FL.decode(p)))
        assert wait_for(lambda: states, 10.0), "no state from the daemon"
        start_t = time.time() + 1.0
        bus.publish(FL.mission_key("rosd"),
                    FL.encode(FL.StartMsg("cli", time.time(), 1, "m-1", start_t, text)))
        worst_w = top_u = 0.0
        places: list[PoseStamped] = []
        while time.time() < start_t + 5.5:
            u, w = fw.true_state()[3:]
            worst_w, top_u = max(worst_w, abs(w)), max(top_u, u)
            places += [p for p in desired_r.take(N=32) if isinstance(p, PoseStamped)]
            time.sleep(0.01)
        paths = take_until(reader("rt/mission/reference", PathMsg,
                                  ros_qos(depth=1, transient_local=True)), 1, 3.0)  # late joiner
        statics = take_until(reader("rt/tf_static", TFMessage,
                                    ros_qos(depth=10, transient_local=True)), 2, 3.0)
        # ros_distro humble: the discovery info as Humble's rmw_dds_common lays it out
        infos = take_until(reader("ros_discovery_info", ParticipantEntitiesInfoHumble,
                                  ros_qos(depth=1, transient_local=True)), 1, 3.0)
        take_until(odom_r, 1000, 0.05)
        last_odom = take_until(odom_r, 1, 1.0)[-1]
        x, y, _ = fw.true_pose()
        pubs = {s.topic_name for s in pubs_r.take(N=256) if s.participant_key != dp.guid}
        subs = {s.topic_name for s in subs_r.take(N=256) if s.participant_key != dp.guid}
        cmd_stop.set()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0, err_path.read_text()
    finally:
        cmd_stop.set()
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        server.stop()
        thread.join(5)
        server.close()
    errors = err_path.read_text()
    assert "Traceback" not in errors, errors
    # The mission drove the robot along its line; the network's turn never reached it
    assert top_u > 0.25 and worst_w < 0.2, (top_u, worst_w)
    assert wait_for(lambda: fw.state != "open", 3.0)
    assert fw.targets == (0.0, 0.0) and not fw.motors_enabled  # SIGTERM: stopped, closed
    # its odometry, in the fleet's frame, where the robot truly is
    assert last_odom.pose.pose.position.x == pytest.approx(x, abs=0.01)
    assert last_odom.pose.pose.position.y == pytest.approx(y, abs=0.01)
    # the reference, stamped from the mission's start, and the leader's places on it
    path = paths[-1]
    assert path.header.frame_id == "world"
    assert path.header.stamp.sec + path.header.stamp.nanosec * 1e-9 == pytest.approx(start_t,
                                                                                     abs=1e-6)
    ref = mission.reference.sample(0.0)
    assert (path.poses[0].pose.position.x, path.poses[0].pose.position.y) == pytest.approx(
        (float(ref.x), float(ref.y)), abs=1e-9)
    assert len(places) >= 40, len(places)  # 10 Hz for 5 s
    ref_line = mission.reference.sample(np.linspace(0.0, 5.0, 5001))
    for p in places:
        assert p.header.frame_id == "world"
        assert min(np.hypot(ref_line.x - p.pose.position.x,
                            ref_line.y - p.pose.position.y)) < 0.005
    frames = {(t.header.frame_id, t.child_frame_id) for m in statics for t in m.transforms}
    assert ("world", "lab/r1/odom") in frames and ("lab/r1/base_link", "lab/r1/sonar_0") in frames
    info = infos[-1]
    nodes = {(n.node_namespace, n.node_name): n for n in info.node_entities_info_seq}
    assert set(nodes) == {("/lab/r1", "p3dx")}
    # Humble's 24-byte GIDs: the 16-byte DDS GUID, then zeros
    assert all(len(g.data) == 24 and not any(g.data[16:]) for g in
               [info.gid, *nodes[("/lab/r1", "p3dx")].writer_gid_seq])
    assert not nodes[("/lab/r1", "p3dx")].reader_gid_seq
    # its topics, and no reader at all: the daemon takes no command from ROS 2
    assert {"rt/lab/r1/odom", "rt/lab/r1/desired", "rt/mission/reference", "rt/tf",
            "rt/tf_static", "rt/lab/r1/sonar", "rt/lab/r1/battery_state"} <= pubs, pubs
    assert not {n for n in subs if n.startswith("rt/")}, subs
