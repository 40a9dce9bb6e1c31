"""The ROS 2 shell: robots on a ROS 2 network as driver nodes, without ROS (extra ``ros2``).

ROS 2 speaks DDS; Cyclone DDS's Python binding is a real DDS participant. `Ros2Context` owns the
participant (one per process, the domain from ``--domain`` or ``ROS_DOMAIN_ID``) and publishes the
``ros_discovery_info`` that ``ros2 node list`` reads; `Node` names its DDS readers and writers
as a ROS node's; `RobotNode` serves one `Robot` under a namespace. What each message holds is
decided by the pure maps of `p3dx.ros2.maps`; this module only moves samples.

Wire facts followed here (from the RMW sources, see ``README.md`` "ROS 2"): ROS topic ``/r1/odom``
is the DDS topic ``rt/r1/odom``; types are ``pkg::msg::dds_::Name_`` (`p3dx.ros2.messages`), XCDR1;
the participant's USER_DATA holds ``enclave=/;`` (both RMWs skip a participant without it when
they build their graph); ``ros_discovery_info`` is reliable, transient-local, keep-last 1, and its
GIDs are the DDS GUIDs, 24 bytes up to Humble and 16 from Iron on.

Safety: a network command reaches the robot only through `p3dx.ros2.maps.CommandGate` (clamped to
the limits, NaN → stop, at most one command per 20 ms); when ``cmd_vel`` goes quiet the driver's
command timeout (0.6 s) commands zero velocity. A node made with ``accept_commands=False`` (a
mission drives the robot) subscribes to no command topic at all.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from cyclonedds.core import (
    DDSException,
    GuardCondition,
    InstanceState,
    Policy,
    Qos,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from p3dx.driver import RobotState
from p3dx.errors import InputError
from p3dx.ros2 import maps as M
from p3dx.ros2 import messages as R
from p3dx.ros2 import typehash
from p3dx.ros2.maps import DEFAULT_DISTRO, DISTROS, MAX_DOMAIN_ID
from p3dx.ros2.rosout import Rosout

__all__ = ["DEFAULT_DISTRO", "DISTROS", "MAX_DOMAIN_ID", "Node", "Ros2ConfigError", "Ros2Context",
           "RobotNode", "distro_name", "domain_id", "qos"]

log = logging.getLogger("p3dx.ros2")

def domain_id(explicit: int | None, env: Mapping[str, str] = os.environ) -> int:
    """``--domain`` if given, else ``ROS_DOMAIN_ID``, else 0 (ROS 2's rule). ValueError names
    the variable or option that is wrong."""
    if explicit is not None:
        value, where = explicit, "--domain"
    else:
        text = env.get("ROS_DOMAIN_ID", "").strip()
        if not text:
            return 0
        try:
            value = int(text)
        except ValueError:
            raise InputError(f"ROS_DOMAIN_ID: expected an integer, got {text!r}") from None
        where = "ROS_DOMAIN_ID"
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise InputError(f"{where}: expected a domain id 0..{MAX_DOMAIN_ID}, got {value}")
    return value


def distro_name(value: str | None, env: Mapping[str, str] = os.environ) -> str:
    """``--ros-distro`` (or a config's ``ros_distro``) if given, else ``ROS_DISTRO`` if it is
    one we know, else `DEFAULT_DISTRO`. ValueError for an unknown name given explicitly."""
    if value is None:
        name = env.get("ROS_DISTRO", "").strip().lower()
        return name if name in DISTROS else DEFAULT_DISTRO
    name = value.strip().lower()
    if name not in DISTROS:
        raise ValueError(f"expected one of {', '.join(DISTROS)}, got {value!r}")
    return name


def qos(*, reliable: bool = True, depth: int = 10, transient_local: bool = False) -> Qos:
    """A ROS 2 QoS profile as DDS policies (keep-last ``depth``; XCDR1 data representation,
    the one rmw_cyclonedds_cpp accepts). ROS's default is reliable, volatile, keep-last 10."""
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)) if reliable
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


QOS_DEFAULT = qos()
QOS_TF = qos(depth=100)  # tf2's dynamic broadcaster and listener
QOS_TF_STATIC = qos(depth=1, transient_local=True)  # a late listener still gets it
QOS_SENSOR_WRITER = qos(depth=5)  # reliable writers match both reliable and best-effort readers
QOS_CMD_VEL = qos(reliable=False, depth=10)  # a best-effort reader matches every writer
QOS_DISCOVERY = qos(depth=1, transient_local=True)
QOS_ROSOUT = qos(depth=1000, transient_local=True)  # rcl's for /rosout: a late console sees it


def with_type_hash(profile: Qos, data_type: type) -> Qos:
    """``profile`` with the endpoint USER_DATA ``typehash=RIHS01_…;`` of ``data_type`` (as the
    RMWs announce it since Jazzy: ``ros2 topic info -v`` shows it, rosbag2 records it)."""
    return profile + Qos(Policy.Userdata(typehash.user_data(data_type.__idl_typename__)))


class Ros2ConfigError(InputError):
    """Cyclone DDS refused its configuration (``CYCLONEDDS_URI``): exit status 2."""


# Our types carry rosidl's XTypes identifiers (p3dx.ros2.xtypes), whose collection elements have
# no try-construct flag; Cyclone DDS 11 refuses such a type unless told to allow it. Cyclone
# takes its configuration from CYCLONEDDS_URI only when a domain is made without one, so the
# user's CYCLONEDDS_URI goes first and this fragment is added to it.
_ALLOW_ROSIDL_TYPES = ("<CycloneDDS><Domain Id=\"any\"><Compatibility>"
                       "<AllowInvalidTryConstruct>true</AllowInvalidTryConstruct>"
                       "</Compatibility></Domain></CycloneDDS>")
_domains: dict[int, Domain] = {}  # one per domain id and process, kept for the process's life
_domains_lock = threading.Lock()


def domain_config(env: Mapping[str, str] = os.environ) -> str:
    """The Cyclone DDS configuration of our domains: ``CYCLONEDDS_URI`` (if set), then the
    fragment that accepts rosidl's type identifiers."""
    uri = env.get("CYCLONEDDS_URI", "").strip()
    return f"{uri},{_ALLOW_ROSIDL_TYPES}" if uri else _ALLOW_ROSIDL_TYPES


def _domain(domain: int, env: Mapping[str, str]) -> None:
    with _domains_lock:
        if domain not in _domains:
            _domains[domain] = Domain(domain, domain_config(env))


def _participant(domain: int, env: Mapping[str, str] = os.environ) -> DomainParticipant:
    """The context's participant; its USER_DATA ``enclave=/;`` makes the RMWs list it."""
    try:
        _domain(domain, env)
        return DomainParticipant(domain, qos=Qos(Policy.Userdata(b"enclave=/;")))
    except DDSException as exc:
        uri = env.get("CYCLONEDDS_URI", "").strip()
        if uri:
            # Nearly always the file: unreadable, bad XML, an interface this computer lacks.
            raise Ros2ConfigError(
                f"CYCLONEDDS_URI={uri[:200]}: Cyclone DDS could not start on domain {domain} "
                f"with it (is the file there, valid XML, its interface on this computer?): "
                f"{exc}") from None
        raise OSError(f"DDS domain {domain}: Cyclone DDS could not start: {exc}") from None


class Ros2Context:
    """One DDS participant: what ROS 2 calls a context, holding one or more nodes."""

    def __init__(self, domain: int | None = None, distro: str = DEFAULT_DISTRO) -> None:
        if distro not in DISTROS:
            raise ValueError(f"--ros-distro: expected one of {', '.join(DISTROS)}, got {distro!r}")
        self.domain = domain_id(domain)
        self.distro = distro
        self._gid_size = DISTROS[distro]
        self.participant = _participant(self.domain)
        self._topics: dict[tuple[str, type], Topic] = {}
        self._nodes: list[Node] = []
        self._lock = threading.Lock()
        info_type = (R.ParticipantEntitiesInfo24 if self._gid_size == 24
                     else R.ParticipantEntitiesInfo16)
        # Not under rt/: the RMWs' own topic (avoid_ros_namespace_conventions).
        # Its type hash exists from Iron on (Humble's 24-byte Gid is another type, and Humble
        # has no type hashes).
        self._info_writer = DataWriter(
            self.participant, Topic(self.participant, "ros_discovery_info", info_type),
            qos=QOS_DISCOVERY if self._gid_size == 24 else with_type_hash(QOS_DISCOVERY, info_type))
        self._closed = False

    def topic(self, name: str, data_type: type) -> Topic:
        """The participant's topic ``name`` of ``data_type`` (one name may carry two types:
        ``cmd_vel`` as Twist and as TwistStamped)."""
        with self._lock:
            topic = self._topics.get((name, data_type))
            if topic is None:
                topic = self._topics[(name, data_type)] = Topic(self.participant, name,
                                                                data_type)
            return topic

    def node(self, name: str, namespace: str = "") -> Node:
        node = Node(self, name, M.check_namespace(namespace))
        with self._lock:
            self._nodes.append(node)
        return node

    def _gid(self, entity: Any) -> list[int]:
        raw = entity.guid.bytes  # the 16-byte DDS GUID, as the RMWs copy it into a GID
        return list(raw) + [0] * (self._gid_size - len(raw))

    def announce(self) -> None:
        """Publish this participant's nodes and their readers and writers."""
        big = self._gid_size == 24
        gid_t = R.Gid24 if big else R.Gid16
        node_t = R.NodeEntitiesInfo24 if big else R.NodeEntitiesInfo16
        info_t = R.ParticipantEntitiesInfo24 if big else R.ParticipantEntitiesInfo16
        with self._lock:
            nodes = [node_t(node_namespace="/" + n.namespace, node_name=n.name,
                            reader_gid_seq=[gid_t(self._gid(r)) for r in n.readers],
                            writer_gid_seq=[gid_t(self._gid(w)) for w in n.writers])
                     for n in self._nodes if not n.closed]
            sample = info_t(gid=gid_t(self._gid(self.participant)),
                            node_entities_info_seq=nodes)
            if not self._closed:
                self._info_writer.write(sample)

    def close(self) -> None:
        """Delete the participant and everything in it (readers and writers go away, so ROS
        tools see the node leave)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for node in list(self._nodes):
            node.closed = True
        # Deleting the participant deletes its children.
        self.participant.__del__()

    def __enter__(self) -> Ros2Context:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Node:
    """A ROS node's DDS readers and writers, named as ROS names them."""

    def __init__(self, context: Ros2Context, name: str, namespace: str) -> None:
        if not M._TOKEN.match(name):
            raise ValueError(f"node name {name!r}: expected a ROS name token")
        self.context = context
        self.name = name
        self.namespace = namespace
        self.readers: list[DataReader] = []
        self.writers: list[DataWriter] = []
        self.closed = False

    def publisher(self, topic: str, data_type: type, profile: Qos = QOS_DEFAULT) -> DataWriter:
        ctx = self.context
        w = DataWriter(ctx.participant, ctx.topic(M.dds_topic(self.namespace, topic), data_type),
                       qos=with_type_hash(profile, data_type))
        self.writers.append(w)
        return w

    def subscription(self, topic: str, data_type: type,
                     profile: Qos = QOS_DEFAULT) -> DataReader:
        ctx = self.context
        r = DataReader(ctx.participant, ctx.topic(M.dds_topic(self.namespace, topic), data_type),
                       qos=with_type_hash(profile, data_type))
        self.readers.append(r)
        return r


def _take_all(reader: DataReader) -> list[Any]:
    """Every valid sample waiting in ``reader`` (dispose/unregister notices are not data)."""
    out: list[Any] = []
    while True:
        batch = reader.take(N=64)
        out.extend(s for s in batch if isinstance(s, reader.topic.data_type))
        if len(batch) < 64:
            return out


class RobotNode:
    """One robot as a ROS 2 driver node ``/<namespace>/p3dx``.

    Publishes on every SIP (stamped with the SIP's arrival on the wall clock): ``odom``, ``/tf``
    (odom → base_link), ``sonar``, ``battery_state``, ``motors_state``, ``front_bumpers``,
    ``rear_bumpers`` and ``stall``; ``/tf_static`` (base_link → sonar_i) once, transient-local.
    With ``accept_commands``, subscribes ``cmd_vel`` (geometry_msgs/Twist and
    geometry_msgs/TwistStamped at once), ``enable_motors`` and ``e_stop`` (std_msgs/Bool;
    topics, not services: see the README for why). Its events go to ``/rosout``.

    ``robot`` is a connected `p3dx.Robot` (or anything with its ``on_state``, ``limits``,
    ``params``, ``set_velocity``, ``enable_motors``, ``disable_motors`` and ``e_stop``).
    """

    def __init__(self, context: Ros2Context, robot: Any, namespace: str, *,
                 accept_commands: bool = True, node_name: str = "p3dx",
                 min_command_interval_s: float = 0.02,
                 odom_covariance: M.OdomCovarianceModel | None = None) -> None:
        self.robot = robot
        self.node = node = context.node(node_name, namespace)
        self.covariance = M.OdomCovariance(odom_covariance or M.OdomCovarianceModel())
        # /rosout: this node's events, and the driver's warnings about this robot
        self.rosout = Rosout(node.publisher("/rosout", R.Log, QOS_ROSOUT),
                             ".".join(filter(None, [*node.namespace.split("/"), node_name])),
                             (f"{getattr(robot, 'name', namespace)}: ",))
        logging.getLogger("p3dx.driver").addHandler(self.rosout)
        self._was_clamped = self._was_rejected = self._told_refused = False
        self.frames = M.Frames.for_namespace(node.namespace)
        self.gate = M.CommandGate(min_command_interval_s, accept=accept_commands)
        # Robot times are monotonic; ROS stamps are wall-clock time.
        self.wall_offset = time.time() - time.monotonic()
        #: optional hooks for measurement: (state, t_written) after odom is written; and
        #: (twist, t_taken, t_sent) after a velocity went to the robot
        self.on_odom_published: Callable[[RobotState, float], None] | None = None
        self.on_command_sent: Callable[[Any, float, float], None] | None = None
        self.publish_errors = 0
        self._odom = node.publisher("odom", R.Odometry)
        self._tf = node.publisher("/tf", R.TFMessage, QOS_TF)
        self._tf_static = node.publisher("/tf_static", R.TFMessage, QOS_TF_STATIC)
        self._sonar = node.publisher("sonar", R.PointCloud2, QOS_SENSOR_WRITER)
        self._battery = node.publisher("battery_state", R.BatteryState)
        self._motors = node.publisher("motors_state", R.Bool)
        self._front = node.publisher("front_bumpers", R.UInt8)
        self._rear = node.publisher("rear_bumpers", R.UInt8)
        self._stall = node.publisher("stall", R.Bool)
        params = robot.params
        self.max_range_m = params.sonar_max_range_m
        self._tf_static.write(M.tf_message(M.sonar_transforms(params, self.frames, time.time())))

        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if accept_commands:
            # cmd_vel as Twist (teleop, Jazzy's navigation2) and as TwistStamped (Kilted's
            # navigation2, enable_stamped_cmd_vel: true) at once: two DDS types on one topic
            self._cmd_vel = node.subscription("cmd_vel", R.Twist, QOS_CMD_VEL)
            self._cmd_vel_stamped = node.subscription("cmd_vel", R.TwistStamped, QOS_CMD_VEL)
            self._enable = node.subscription("enable_motors", R.Bool)
            self._estop = node.subscription("e_stop", R.Bool)
            self._waitset = WaitSet(context.participant)
            self._wake = GuardCondition(context.participant)
            any_sample = SampleState.Any | ViewState.Any | InstanceState.Any
            for reader in (self._cmd_vel, self._cmd_vel_stamped, self._enable, self._estop):
                self._waitset.attach(ReadCondition(reader, any_sample))
            self._waitset.attach(self._wake)
            self._thread = threading.Thread(target=self._commands, daemon=True,
                                            name=f"p3dx-ros2-{node.namespace or 'root'}")
            self._thread.start()
        robot.on_state(self._on_state)
        context.announce()
        self.rosout.event(logging.INFO, "serving the robot as node " + M.ros_name(
            node.namespace, node_name) + ("" if accept_commands else " (no command topics)"))

    # -- SIP → topics (the driver's reader thread) -------------------------------------------

    def _on_state(self, state: RobotState) -> None:
        if self._stop.is_set():
            return
        t = state.t + self.wall_offset
        frames = self.frames
        try:
            # Odometry first: it is what a controller on the other side waits for.
            self.covariance.update(state.x, state.y, state.yaw)
            self._odom.write(M.odometry(state, frames, t, self.covariance))
            if self.on_odom_published is not None:
                self.on_odom_published(state, time.monotonic())
            self._tf.write(M.tf_message([M.odom_transform(state, frames, t)]))
            self._sonar.write(M.sonar_cloud(state, frames, t, self.max_range_m))
            self._battery.write(M.battery_state(state, frames, t))
            self._motors.write(R.Bool(state.motors_enabled))
            self._front.write(R.UInt8(state.front_bumpers))
            self._rear.write(R.UInt8(state.rear_bumpers))
            self._stall.write(R.Bool(state.stalled))
        except Exception:  # noqa: BLE001 - a DDS hiccup must not stop the driver thread
            self.publish_errors += 1
            log.exception("%s: publishing failed", self.node.namespace)

    # -- network → robot (this node's command thread) ----------------------------------------

    def _commands(self) -> None:
        gate, robot = self.gate, self.robot
        while not self._stop.is_set():
            deadline = gate.next_deadline()
            wait = 0.1 if deadline == math.inf else max(0.0, deadline - time.monotonic())
            self._waitset.wait(duration(seconds=min(wait, 0.1)))
            if self._stop.is_set():
                return
            try:
                self._serve_commands(gate, robot)
            except Exception:  # noqa: BLE001 - keep serving; the driver's timeout stops it
                log.exception("%s: command handling failed", self.node.namespace)

    def _serve_commands(self, gate: M.CommandGate, robot: Any) -> None:
        for msg in _take_all(self._estop):
            if bool(msg.data) != gate.estopped:
                self.rosout.event(logging.WARN if msg.data else logging.INFO,
                                  "e-stop from the network: latched until e_stop false"
                                  if msg.data else "e-stop released from the network")
            gate.set_estop(bool(msg.data))
            if msg.data:
                self._told_refused = False
                robot.e_stop()
                log.warning("%s: e-stop from the network (latched until e_stop false)",
                            self.node.namespace)
        for msg in _take_all(self._enable):
            if gate.estopped or not gate.accept:
                gate.counters.refused += 1
                self._refused("enable_motors")
            elif msg.data:
                robot.enable_motors()
                self.rosout.event(logging.INFO, "motors enabled from the network")
            else:
                robot.disable_motors()
                self.rosout.event(logging.INFO, "motors disabled from the network")
        limits, params = robot.limits, robot.params
        twists = _take_all(self._cmd_vel) + [m.twist for m in _take_all(self._cmd_vel_stamped)]
        for twist in twists:
            now = time.monotonic()
            if limits is None:
                gate.counters.refused += 1
                continue
            refused = gate.counters.refused
            vel = gate.twist(twist.linear.x, twist.angular.z, limits, params.half_axle_m, now)
            if gate.counters.refused != refused:
                self._refused("cmd_vel")
            if vel is not None:
                self._send(vel, twist, now)
        vel = gate.due(time.monotonic())
        if vel is not None:
            self._send(vel, None, time.monotonic())

    def _refused(self, what: str) -> None:
        if not self._told_refused:  # once per latch, not per message
            self._told_refused = True
            self.rosout.event(logging.WARN, f"{what} refused: the e-stop is latched "
                              "(publish e_stop false to release it)")

    def _send(self, vel: M.Velocity, twist: Any, t_taken: float) -> None:
        self.robot.set_velocity(vel.v, vel.w)
        # told when it starts, not for every message of a burst
        if vel.rejected and not self._was_rejected:
            self.rosout.event(logging.WARN, "cmd_vel not finite (NaN or infinity): stopped")
        if vel.clamped and not self._was_clamped:
            self.rosout.event(logging.INFO, f"cmd_vel beyond the limits: scaled to "
                              f"{vel.v:.3f} m/s, {vel.w:.3f} rad/s (the arc kept)")
        self._was_rejected, self._was_clamped = vel.rejected, vel.clamped
        if self.on_command_sent is not None:
            self.on_command_sent(twist, t_taken, time.monotonic())

    def close(self) -> None:
        """Stop serving (the robot itself is closed by its owner)."""
        self._stop.set()
        logging.getLogger("p3dx.driver").removeHandler(self.rosout)
        self.rosout.event(logging.INFO, "stopped serving the robot")
        remove = getattr(self.robot, "remove_listener", None)
        if remove is not None:
            remove(self._on_state)
        if self._thread is not None:
            self._wake.set(True)
            self._thread.join(timeout=2.0)
