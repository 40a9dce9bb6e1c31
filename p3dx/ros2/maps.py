"""Pure maps between the driver's world and ROS 2 messages: no DDS entity, no clock, no I/O.

``RobotState`` → ``nav_msgs/Odometry``, ``tf2_msgs/TFMessage``, ``sensor_msgs/PointCloud2``,
``sensor_msgs/BatteryState``; robot parameters → the static transforms of the sonar ring; a
``geometry_msgs/Twist`` → a velocity within the robot's limits (`twist_to_velocity`), and the
`CommandGate` that decides when a received Twist becomes a driver command. ROS naming rules
(`check_namespace`, `dds_topic`) live here too. The shell that owns the DDS participant is
`p3dx.ros2.node`.

Frames follow REP 105 per robot: ``<ns>/odom`` → ``<ns>/base_link`` (the axle centre, the driver's
pose), and ``<ns>/sonar_<i>`` fixed on base_link at each transducer's pose from the params.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from p3dx.driver import Limits, RobotState
from p3dx.driver.commands import scale_to_limits
from p3dx.params import RobotParams
from p3dx.ros2.messages import (
    POINTFIELD_FLOAT32,
    POWER_SUPPLY_HEALTH_UNKNOWN,
    POWER_SUPPLY_STATUS_UNKNOWN,
    POWER_SUPPLY_TECHNOLOGY_UNKNOWN,
    BatteryState,
    Header,
    Odometry,
    Point,
    PointCloud2,
    PointField,
    Pose,
    PoseWithCovariance,
    Quaternion,
    TFMessage,
    Time,
    Transform,
    TransformStamped,
    Twist,
    TwistWithCovariance,
    Vector3,
)

# -- names ----------------------------------------------------------------------------------

# A ROS name token: a letter or underscore first (ROS forbids a leading digit), then
# letters, digits, underscores; tokens joined by single slashes.
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def check_namespace(namespace: str) -> str:
    """``'r1'``, ``'/r1'``, ``'lab/r1'`` → ``'r1'``, ``'lab/r1'`` (no slashes at the ends);
    ``''`` or ``'/'`` → ``''`` (the root). Raises ValueError naming what is wrong."""
    ns = namespace.strip("/")
    if not ns:
        return ""
    for token in ns.split("/"):
        if not _TOKEN.match(token):
            raise ValueError(
                f"namespace {namespace!r}: {token!r} is not a ROS name (letters, digits and "
                f"underscores, not starting with a digit, separated by single '/')")
    return ns


def ros_name(namespace: str, name: str) -> str:
    """The ROS name of topic ``name`` under ``namespace``: ``'/r1/odom'``; a name starting with
    '/' is global (``'/tf'``)."""
    if name.startswith("/"):
        return name
    return f"/{namespace}/{name}" if namespace else f"/{name}"


def dds_topic(namespace: str, name: str) -> str:
    """The DDS topic of a ROS topic: ``/r1/odom`` is ``rt/r1/odom`` (the RMWs' ``rt`` prefix)."""
    return "rt" + ros_name(namespace, name)


@dataclass(frozen=True, slots=True)
class Frames:
    """The tf frame names of one robot (REP 105, prefixed by the namespace like RosAria's)."""

    odom: str
    base_link: str
    prefix: str

    @classmethod
    def for_namespace(cls, namespace: str) -> Frames:
        prefix = f"{namespace}/" if namespace else ""
        return cls(odom=f"{prefix}odom", base_link=f"{prefix}base_link", prefix=prefix)

    def sonar(self, number: int) -> str:
        return f"{self.prefix}sonar_{number}"


#: ROS 2 distribution → bytes of a GID in ``ros_discovery_info`` (rmw_dds_common's Gid.msg:
#: ``char[24]`` up to Humble, ``char[16]`` from Iron on).
DISTROS: dict[str, int] = {"foxy": 24, "galactic": 24, "humble": 24,
                           "iron": 16, "jazzy": 16, "kilted": 16, "rolling": 16}
DEFAULT_DISTRO = "jazzy"

# ROS's own range for domain ids with the default port mapping (ports 7400 + 250 * id fit in
# 16 bits up to 232).
MAX_DOMAIN_ID = 232


@dataclass(frozen=True, slots=True)
class Ros2Settings:
    """A config file's ``ros2:`` section (the daemon's): where the robot appears."""

    namespace: str
    domain: int | None = None  # None: ROS_DOMAIN_ID, else 0
    ros_distro: str | None = None  # None: ROS_DISTRO, else jazzy


_ROS2_KEYS = ("namespace", "domain", "ros_distro")


def parse_ros2_settings(value: object, default_namespace: str) -> Ros2Settings:
    """``ros2: {namespace: r1, domain: 7, ros_distro: humble}`` (each optional; ``ros2: {}``
    serves under the robot's name). ValueError names the field (``ros2.namespace: …``)."""
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise ValueError(f"ros2: expected a mapping such as {{namespace: r1}}, got {value!r}")
    unknown = sorted(str(k) for k in value if k not in _ROS2_KEYS)
    if unknown:
        raise ValueError(f"ros2.{unknown[0]}: unknown field (expected {', '.join(_ROS2_KEYS)})")
    ns = value.get("namespace", default_namespace)
    if not isinstance(ns, str):
        raise ValueError(f"ros2.namespace: expected a ROS namespace such as r1, got {ns!r}")
    try:
        ns = check_namespace(ns)
    except ValueError as exc:
        raise ValueError(f"ros2.namespace: {exc}") from None
    domain = value.get("domain")
    if domain is not None and (isinstance(domain, bool) or not isinstance(domain, int)
                               or not 0 <= domain <= MAX_DOMAIN_ID):
        raise ValueError(f"ros2.domain: expected a DDS domain id 0..{MAX_DOMAIN_ID}, "
                         f"got {domain!r}")
    distro = value.get("ros_distro")
    if distro is not None and (not isinstance(distro, str) or distro not in DISTROS):
        raise ValueError(f"ros2.ros_distro: expected one of {', '.join(DISTROS)}, got {distro!r}")
    return Ros2Settings(ns, domain, distro)


# -- time and rotation ----------------------------------------------------------------------

def stamp(t_s: float) -> Time:
    """Seconds since the epoch → ``builtin_interfaces/Time`` (floor seconds, nanoseconds in
    [0, 1e9)), so negative times keep ``nanosec`` positive as ROS requires."""
    ns = round(t_s * 1e9)
    sec, nanosec = divmod(ns, 1_000_000_000)
    return Time(sec=int(sec), nanosec=int(nanosec))


def time_s(t: Time) -> float:
    return t.sec + t.nanosec * 1e-9


def yaw_quaternion(yaw: float) -> Quaternion:
    """A rotation by ``yaw`` about z as a unit quaternion with w >= 0."""
    half = 0.5 * yaw
    q = Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))
    if q.w < 0.0:
        q = Quaternion(x=0.0, y=0.0, z=-q.z, w=-q.w)
    return q


def quaternion_yaw(q: Quaternion) -> float:
    """The yaw of a rotation about z (inverse of `yaw_quaternion`, in (-pi, pi])."""
    return 2.0 * math.atan2(q.z, q.w) if q.w >= 0 else 2.0 * math.atan2(-q.z, -q.w)


# -- robot state → messages -----------------------------------------------------------------

# Variance of what a planar robot's odometry does not observe (z, roll, pitch): large, so that a
# fuser (robot_localization) gives it no weight, as ROS's diff-drive drivers publish it.
UNOBSERVED_VARIANCE = 1e6


@dataclass(frozen=True, slots=True)
class OdomCovarianceModel:
    """How uncertain dead reckoning is, for the covariances of ``nav_msgs/Odometry``.

    The pose is a random walk: its variance grows with the path. x and y each by ``xy_per_m``
    (m^2 per metre travelled, no cross term), yaw by ``yaw_per_m`` (rad^2 per metre) plus
    ``yaw_per_rad`` (rad^2 per radian turned). The twist's variances are constant: ``v``
    ((m/s)^2) and ``w`` ((rad/s)^2). z, roll and pitch are not observed (`UNOBSERVED_VARIANCE`).
    The defaults are a Pioneer's on a floor: 2 cm per metre (1 sigma), about 1 degree per
    metre and 1 degree per radian turned, 1 cm/s and 1 deg/s on the velocities. Measure your
    own robot's (drive a known square, compare) and give them with ``--odom-covariance``.
    """

    xy_per_m: float = 4e-4
    yaw_per_m: float = 3e-4
    yaw_per_rad: float = 3e-4
    v: float = 1e-4
    w: float = 3e-4

    @classmethod
    def parse(cls, text: str) -> OdomCovarianceModel:
        """``'xy_per_m=1e-3,w=1e-4'`` (the rest default). ValueError names the key."""
        values: dict[str, float] = {}
        names = [f for f in cls.__slots__]  # type: ignore[attr-defined]
        for item in filter(None, (t.strip() for t in text.split(","))):
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or key not in names:
                raise ValueError(f"{item!r}: expected KEY=VARIANCE with KEY one of "
                                 f"{', '.join(names)}")
            try:
                number = float(value)
            except ValueError:
                raise ValueError(f"{key}: expected a number, got {value.strip()!r}") from None
            if not (math.isfinite(number) and number >= 0.0):
                raise ValueError(f"{key}: expected a variance >= 0, got {value.strip()}")
            values[key] = number
        return cls(**values)


class OdomCovariance:
    """The growing pose variance of one robot's odometry (`OdomCovarianceModel`), fed each
    SIP's pose: the path length and the turning are summed from the pose steps."""

    def __init__(self, model: OdomCovarianceModel) -> None:
        self.model = model
        self.distance_m = 0.0
        self.turned_rad = 0.0
        self._last: tuple[float, float, float] | None = None

    def update(self, x: float, y: float, yaw: float) -> None:
        if self._last is not None:
            x0, y0, yaw0 = self._last
            self.distance_m += math.hypot(x - x0, y - y0)
            self.turned_rad += abs(math.remainder(yaw - yaw0, math.tau))
        self._last = (x, y, yaw)

    def pose(self) -> list[float]:
        """The row-major 6 x 6 covariance of (x, y, z, roll, pitch, yaw)."""
        m = self.model
        xy = m.xy_per_m * self.distance_m
        yaw = m.yaw_per_m * self.distance_m + m.yaw_per_rad * self.turned_rad
        return _diagonal((xy, xy, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE,
                          UNOBSERVED_VARIANCE, yaw))

    def twist(self) -> list[float]:
        """The 6 x 6 covariance of (vx, vy, vz, wx, wy, wz) in base_link; vy is 0 for a
        differential drive (no slip sideways), known as well as vx is."""
        m = self.model
        return _diagonal((m.v, m.v, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE,
                          UNOBSERVED_VARIANCE, m.w))


def _diagonal(values: tuple[float, ...]) -> list[float]:
    out = [0.0] * 36
    for i, value in enumerate(values):
        out[7 * i] = value
    return out


def odometry(state: RobotState, frames: Frames, t_s: float,
             covariance: OdomCovariance | None = None) -> Odometry:
    """``nav_msgs/Odometry`` of a SIP: pose (axle centre) in ``odom``, twist in ``base_link``,
    with the covariances of ``covariance`` (already updated with this state), or zeros."""
    pose_cov = covariance.pose() if covariance is not None else [0.0] * 36
    twist_cov = covariance.twist() if covariance is not None else [0.0] * 36
    return Odometry(
        header=Header(stamp=stamp(t_s), frame_id=frames.odom),
        child_frame_id=frames.base_link,
        pose=PoseWithCovariance(pose=Pose(position=Point(x=state.x, y=state.y, z=0.0),
                                          orientation=yaw_quaternion(state.yaw)),
                                covariance=pose_cov),
        twist=TwistWithCovariance(twist=Twist(linear=Vector3(x=state.v),
                                              angular=Vector3(z=state.w)),
                                  covariance=twist_cov),
    )


def odom_transform(state: RobotState, frames: Frames, t_s: float) -> TransformStamped:
    """odom → base_link at the SIP's time (the pose of `odometry` as a transform)."""
    return TransformStamped(
        header=Header(stamp=stamp(t_s), frame_id=frames.odom),
        child_frame_id=frames.base_link,
        transform=Transform(translation=Vector3(x=state.x, y=state.y, z=0.0),
                            rotation=yaw_quaternion(state.yaw)),
    )


def sonar_transforms(params: RobotParams, frames: Frames, t_s: float) -> list[TransformStamped]:
    """base_link → ``sonar_<i>`` for every transducer of the params (x, y, heading; z = 0:
    the params give no mounting height, so the ring is in the base_link plane)."""
    header = Header(stamp=stamp(t_s), frame_id=frames.base_link)
    return [
        TransformStamped(header=header, child_frame_id=frames.sonar(i),
                         transform=Transform(translation=Vector3(x=x, y=y, z=0.0),
                                             rotation=yaw_quaternion(th)))
        for i, (x, y, th) in enumerate(params.sonar_poses)
    ]


SONAR_FIELDS = [PointField(name=n, offset=4 * i, datatype=POINTFIELD_FLOAT32, count=1)
                for i, n in enumerate("xyz")]
_XYZ = struct.Struct("<fff")


def sonar_points(state: RobotState, max_range_m: float) -> list[tuple[float, float, float]]:
    """The echoes of this SIP as points in base_link: each transducer's position plus its range
    along its heading. A reading at or past ``max_range_m`` is no echo and gives no point."""
    out = []
    for r in state.sonar:
        if not (0.0 <= r.range_m < max_range_m):
            continue
        out.append((r.x_m + r.range_m * math.cos(r.th_rad),
                    r.y_m + r.range_m * math.sin(r.th_rad), 0.0))
    return out


def sonar_cloud(state: RobotState, frames: Frames, t_s: float,
                max_range_m: float) -> PointCloud2:
    """``sensor_msgs/PointCloud2`` of `sonar_points`: one row, x y z float32, little-endian."""
    points = sonar_points(state, max_range_m)
    data = b"".join(_XYZ.pack(*p) for p in points)
    return PointCloud2(
        header=Header(stamp=stamp(t_s), frame_id=frames.base_link),
        height=1, width=len(points), fields=list(SONAR_FIELDS), is_bigendian=False,
        point_step=_XYZ.size, row_step=_XYZ.size * len(points), data=list(data),
        is_dense=True,
    )


def battery_state(state: RobotState, frames: Frames, t_s: float) -> BatteryState:
    """``sensor_msgs/BatteryState``: the SIP's voltage; what a Pioneer does not measure
    (current, charge, capacity, temperature, percentage) is NaN as the .msg asks."""
    nan = math.nan
    return BatteryState(
        header=Header(stamp=stamp(t_s), frame_id=frames.base_link),
        voltage=state.battery_v, temperature=nan, current=nan, charge=nan, capacity=nan,
        design_capacity=nan, percentage=nan,
        power_supply_status=POWER_SUPPLY_STATUS_UNKNOWN,
        power_supply_health=POWER_SUPPLY_HEALTH_UNKNOWN,
        power_supply_technology=POWER_SUPPLY_TECHNOLOGY_UNKNOWN,
        present=True,
    )


def tf_message(transforms: Sequence[TransformStamped]) -> TFMessage:
    return TFMessage(transforms=list(transforms))


# -- Twist → velocity -----------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Velocity:
    """A velocity for `Robot.set_velocity`: ``v`` m/s, ``w`` rad/s, within the limits."""

    v: float
    w: float
    clamped: bool = False  # the Twist asked for more than the limits
    rejected: bool = False  # the Twist was not finite: this is a stop


def twist_to_velocity(linear_x: float, angular_z: float, limits: Limits,
                      half_axle_m: float) -> Velocity:
    """A differential drive takes linear.x and angular.z; both are scaled by one factor to the
    working maxima (``trans_vel_max_mps``, ``rot_vel_max_radps``) and so that neither wheel
    passes its top speed (``trans_vel_top_mps``, wheels ``half_axle_m`` from the centre), which
    keeps the commanded arc (as the driver's `set_velocity` does). A NaN or infinite component
    means a broken publisher: the answer is a stop, not the last good command."""
    if not (math.isfinite(linear_x) and math.isfinite(angular_z)):
        return Velocity(0.0, 0.0, rejected=True)
    v, w = scale_to_limits(linear_x, angular_z, v_max=limits.trans_vel_max_mps,
                           w_max=limits.rot_vel_max_radps, wheel_max=limits.trans_vel_top_mps,
                           half_axle=half_axle_m)
    return Velocity(v, w, clamped=(v != linear_x or w != angular_z))


@dataclass
class GateCounters:
    received: int = 0
    rejected: int = 0  # not finite: turned into a stop
    clamped: int = 0
    coalesced: int = 0  # replaced by a newer Twist before it was sent
    refused: int = 0  # while e-stopped or when commands are not accepted
    sent: int = 0


class CommandGate:
    """Decides when a received Twist becomes a driver command (pure: times are given).

    A flood must not flood the robot: commands go out at most every ``min_interval_s``; a
    Twist that arrives sooner waits, and a newer one replaces it (the latest wins). Silence is
    handled by the driver's command timeout (0.6 s: zero velocity), not here. While the
    e-stop is latched, or when the gate does not ``accept`` network commands (a mission drives
    the robot), every Twist is refused.
    """

    def __init__(self, min_interval_s: float = 0.02, accept: bool = True) -> None:
        self.min_interval_s = min_interval_s
        self.accept = accept
        self.estopped = False
        self.counters = GateCounters()
        self._pending: Velocity | None = None
        self._last_sent = -math.inf

    def twist(self, linear_x: float, angular_z: float, limits: Limits, half_axle_m: float,
              now: float) -> Velocity | None:
        """A Twist arrived at ``now``: the command to send now, or None (it waits, or is
        refused)."""
        c = self.counters
        c.received += 1
        if self.estopped or not self.accept:
            c.refused += 1
            return None
        vel = twist_to_velocity(linear_x, angular_z, limits, half_axle_m)
        c.rejected += vel.rejected
        c.clamped += vel.clamped
        if self._pending is not None:
            c.coalesced += 1
        self._pending = vel
        return self.due(now)

    def due(self, now: float) -> Velocity | None:
        """The waiting command if its time has come (call at `next_deadline`)."""
        if self._pending is None or now < self._last_sent + self.min_interval_s:
            return None
        vel, self._pending = self._pending, None
        self._last_sent = now
        self.counters.sent += 1
        return vel

    def next_deadline(self) -> float:
        """When a waiting command is due (inf when none waits)."""
        if self._pending is None:
            return math.inf
        return self._last_sent + self.min_interval_s

    def set_estop(self, on: bool) -> None:
        """Latch (True) or release (False) the e-stop; latching drops a waiting command."""
        self.estopped = on
        if on:
            self._pending = None
