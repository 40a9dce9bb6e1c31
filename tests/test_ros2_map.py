"""The pure ROS 2 maps (`p3dx.ros2.maps`, `p3dx.ros2.messages`) without any DDS participant.

Properties (hypothesis): stamps, yaw quaternions and Twist clamping over all floats, the
command gate's spacing and latest-wins rule, sonar points against their transducers, and the
XCDR1 codec of the message types round-tripping; plus the exact bytes of small messages as
ROS 2's CDR lays them out (encapsulation CDR_LE, fields in .msg order, 8-byte alignment of
float64 from the start of the payload).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from itertools import pairwise

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from p3dx.driver import Limits, RobotState, SonarReading
from p3dx.params import builtin_params
from p3dx.ros2 import maps as M
from p3dx.ros2 import messages as R

PARAMS = builtin_params("p3dx-sh")
LIMITS = Limits.from_params(PARAMS)
HALF_AXLE = PARAMS.half_axle_m
FRAMES = M.Frames.for_namespace("r1")

finite = st.floats(-1e6, 1e6, allow_nan=False)
anything = st.floats(allow_nan=True, allow_infinity=True)


def make_state(x: float = 0.0, y: float = 0.0, yaw: float = 0.0, v: float = 0.0,
               w: float = 0.0, sonar: tuple[SonarReading, ...] = (),
               battery_v: float = 12.5) -> RobotState:
    return RobotState(
        t=1.0, seq=1, x=x, y=y, yaw=yaw, v=v, w=w, left=v, right=v, battery_v=battery_v,
        stall_left=False, stall_right=True, front_bumpers=0b101, rear_bumpers=0,
        motors_enabled=True, estop=False, sonar_enabled=True, moving=v != 0.0, sonar=sonar,
        sonar_ranges=(), flags=0, stall_bumpers=0, sip=None)  # type: ignore[arg-type]


# -- names -----------------------------------------------------------------------------------

@pytest.mark.parametrize("given_ns, expected", [
    ("r1", "r1"), ("/r1", "r1"), ("/lab/r_2/", "lab/r_2"), ("", ""), ("/", "")])
def test_namespace_accepted(given_ns: str, expected: str) -> None:
    assert M.check_namespace(given_ns) == expected


@pytest.mark.parametrize("bad", ["1robot", "r 1", "r1//x", "r-1", "ns/2x"])
def test_namespace_refused_with_reason(bad: str) -> None:
    with pytest.raises(ValueError, match="not a ROS name"):
        M.check_namespace(bad)


def test_topic_names_follow_the_rmw_prefix() -> None:
    assert M.dds_topic("r1", "odom") == "rt/r1/odom"
    assert M.dds_topic("r1", "/tf") == "rt/tf"
    assert M.dds_topic("", "cmd_vel") == "rt/cmd_vel"
    assert FRAMES.odom == "r1/odom" and FRAMES.base_link == "r1/base_link"
    assert M.Frames.for_namespace("").base_link == "base_link"


# -- time and rotation -----------------------------------------------------------------------

@given(st.floats(-2e9, 2e9, allow_nan=False))
@example(-0.5)
@example(1.9999999999)
def test_stamp_is_a_valid_ros_time(t: float) -> None:
    s = M.stamp(t)
    assert 0 <= s.nanosec < 1_000_000_000
    assert abs(M.time_s(s) - t) <= 1e-9 * max(1.0, abs(t)) + 1e-9


@given(st.floats(-20.0, 20.0, allow_nan=False))
def test_yaw_quaternion_is_unit_and_inverts(yaw: float) -> None:
    q = M.yaw_quaternion(yaw)
    assert q.x == 0.0 and q.y == 0.0 and q.w >= 0.0
    assert math.isclose(q.z * q.z + q.w * q.w, 1.0, rel_tol=1e-12)
    back = M.quaternion_yaw(q)
    assert abs(math.remainder(back - yaw, 2 * math.pi)) < 1e-9


# -- state → messages ------------------------------------------------------------------------

@given(finite, finite, st.floats(-math.pi, math.pi), st.floats(-2, 2), st.floats(-5, 5),
       st.floats(1e9, 2e9))
def test_odometry_carries_the_state_in_rep105_frames(x: float, y: float, yaw: float, v: float,
                                                     w: float, t: float) -> None:
    msg = M.odometry(make_state(x, y, yaw, v, w), FRAMES, t)
    assert (msg.header.frame_id, msg.child_frame_id) == ("r1/odom", "r1/base_link")
    p = msg.pose.pose
    assert (p.position.x, p.position.y, p.position.z) == (x, y, 0.0)
    assert abs(math.remainder(M.quaternion_yaw(p.orientation) - yaw, 2 * math.pi)) < 1e-9
    tw = msg.twist.twist
    assert (tw.linear.x, tw.linear.y, tw.angular.z) == (v, 0.0, w)
    assert len(msg.pose.covariance) == 36 and len(msg.twist.covariance) == 36
    assert abs(M.time_s(msg.header.stamp) - t) < 1e-6
    # The transform says the same as the odometry.
    tf = M.odom_transform(make_state(x, y, yaw), FRAMES, t).transform
    assert (tf.translation.x, tf.translation.y) == (x, y)
    assert tf.rotation == p.orientation
    # What goes on the wire comes back unchanged.
    assert R.Odometry.deserialize(msg.serialize()) == msg


readings = st.lists(st.tuples(st.integers(0, len(PARAMS.sonar_poses) - 1),
                              st.floats(0.0, 6.0)), max_size=16)


@given(readings)
def test_sonar_points_lie_along_each_transducer(raw: list[tuple[int, float]]) -> None:
    sonar = tuple(SonarReading(n, r, *PARAMS.sonar_poses[n]) for n, r in raw)
    state = make_state(sonar=sonar)
    max_r = PARAMS.sonar_max_range_m
    cloud = M.sonar_cloud(state, FRAMES, 1.0, max_r)
    echoes = [r for r in sonar if r.range_m < max_r]
    assert cloud.width == len(echoes) and cloud.height == 1
    assert cloud.header.frame_id == "r1/base_link"
    assert [f.name for f in cloud.fields] == ["x", "y", "z"]
    assert cloud.point_step == 12 and cloud.row_step == 12 * cloud.width
    assert len(cloud.data) == cloud.row_step
    points = [struct.unpack_from("<fff", bytes(cloud.data), 12 * i) for i in range(cloud.width)]
    for r, (px, py, pz) in zip(echoes, points, strict=True):
        assert pz == 0.0
        # at the reading's range from the transducer, along its heading (float32 precision)
        assert math.hypot(px - r.x_m, py - r.y_m) == pytest.approx(r.range_m, abs=1e-5)
        if r.range_m > 1e-3:
            heading = math.atan2(py - r.y_m, px - r.x_m)
            assert abs(math.remainder(heading - r.th_rad, 2 * math.pi)) < 1e-3
    assert R.PointCloud2.deserialize(cloud.serialize()) == cloud


def test_sonar_ring_transforms_come_from_the_params() -> None:
    tfs = M.sonar_transforms(PARAMS, FRAMES, 5.0)
    assert len(tfs) == len(PARAMS.sonar_poses) == 16
    for i, (tf, (x, y, th)) in enumerate(zip(tfs, PARAMS.sonar_poses, strict=True)):
        assert tf.header.frame_id == "r1/base_link" and tf.child_frame_id == f"r1/sonar_{i}"
        assert (tf.transform.translation.x, tf.transform.translation.y) == (x, y)
        assert M.quaternion_yaw(tf.transform.rotation) == pytest.approx(th, abs=1e-12)


def test_battery_state_reports_what_a_pioneer_measures() -> None:
    msg = M.battery_state(make_state(battery_v=12.3), FRAMES, 1.0)
    assert msg.voltage == 12.3 and msg.present
    for unmeasured in (msg.current, msg.charge, msg.capacity, msg.percentage, msg.temperature):
        assert math.isnan(unmeasured)
    back = R.BatteryState.deserialize(msg.serialize())
    assert back.voltage == pytest.approx(12.3, abs=1e-6)  # float32 on the wire


# -- the wire layout of ROS 2 CDR ------------------------------------------------------------

def test_header_bytes_are_ros_cdr_little_endian() -> None:
    raw = R.Header(stamp=R.Time(sec=1, nanosec=2), frame_id="ab").serialize()
    # encapsulation CDR_LE (XCDR1), int32 sec, uint32 nanosec, string: length with NUL, bytes
    assert raw == bytes.fromhex("00010000") + struct.pack("<iiI", 1, 2, 3) + b"ab\x00"


def test_twist_bytes_are_six_float64_in_msg_order() -> None:
    raw = R.Twist(R.Vector3(1.0, 2.0, 3.0), R.Vector3(4.0, 5.0, 6.0)).serialize()
    assert raw == bytes.fromhex("00010000") + struct.pack("<6d", 1, 2, 3, 4, 5, 6)


def test_discovery_gid_layouts_differ_by_distribution() -> None:
    jazzy = R.ParticipantEntitiesInfo16(gid=R.Gid16(list(range(16)))).serialize()
    humble = R.ParticipantEntitiesInfo24(gid=R.Gid24(list(range(16)) + [0] * 8)).serialize()
    # the GID, then an empty sequence of nodes
    assert jazzy == bytes.fromhex("00010000") + bytes(range(16)) + struct.pack("<I", 0)
    assert humble == bytes.fromhex("00010000") + bytes(range(16)) + bytes(8) + bytes(4)


# -- Twist → velocity ------------------------------------------------------------------------

@given(anything, anything)
@example(math.nan, 0.0)
@example(0.0, math.inf)
@example(1e308, -1e308)
def test_twist_never_exceeds_the_limits(vx: float, wz: float) -> None:
    vel = M.twist_to_velocity(vx, wz, LIMITS, HALF_AXLE)
    wheel = abs(vel.v) + abs(vel.w) * HALF_AXLE
    assert abs(vel.v) <= LIMITS.trans_vel_max_mps and abs(vel.w) <= LIMITS.rot_vel_max_radps
    assert wheel <= LIMITS.trans_vel_top_mps * (1 + 1e-12)
    if not (math.isfinite(vx) and math.isfinite(wz)):
        assert (vel.v, vel.w, vel.rejected) == (0.0, 0.0, True)
    elif (abs(vx) <= LIMITS.trans_vel_max_mps and abs(wz) <= LIMITS.rot_vel_max_radps
          and abs(vx) + abs(wz) * HALF_AXLE <= LIMITS.trans_vel_top_mps):
        assert (vel.v, vel.w, vel.clamped) == (vx, wz, False)
    else:
        # one factor for both: the arc (the ratio of v to w) is the one asked for
        assert vel.clamped
        assert vel.v * vx >= 0.0 and vel.w * wz >= 0.0
        if all(1e-100 < abs(a) < 1e100 for a in (vx, wz)):  # no under- or overflow
            assert vel.v / vx == pytest.approx(vel.w / wz, rel=1e-9)


def test_a_huge_turning_twist_keeps_its_arc_and_the_outer_wheel_at_its_top() -> None:
    """Twist(10, 100): clamped apart it was 1.2 m/s and 300 deg/s, an outer wheel at 2.1 m/s."""
    vel = M.twist_to_velocity(10.0, 100.0, LIMITS, HALF_AXLE)
    assert vel.v / vel.w == pytest.approx(0.1)
    # the nearest limit is reached, none is passed
    lim = LIMITS
    use = (vel.v / lim.trans_vel_max_mps, vel.w / lim.rot_vel_max_radps,
           (vel.v + vel.w * HALF_AXLE) / lim.trans_vel_top_mps)
    assert max(use) == pytest.approx(1.0)
    slow = dataclasses.replace(lim, trans_vel_top_mps=1.2)  # a robot's CONFIG: 1.2 m/s wheels
    vel = M.twist_to_velocity(10.0, 100.0, slow, HALF_AXLE)
    assert vel.v / vel.w == pytest.approx(0.1)
    assert vel.v + vel.w * HALF_AXLE == pytest.approx(1.2)


arrivals = st.lists(st.tuples(st.floats(0.0, 0.05), finite, finite), min_size=1, max_size=60)


@given(arrivals)
def test_gate_spaces_commands_and_the_latest_twist_wins(seq: list) -> None:
    gate = M.CommandGate(min_interval_s=0.02)
    now, sent_at, sent = 0.0, [], []
    last = None
    for dt, vx, wz in seq:
        # anything due before this arrival goes out at its deadline
        deadline = gate.next_deadline()
        if deadline <= now + dt:
            vel = gate.due(deadline)
            if vel is not None:
                sent_at.append(deadline)
                sent.append(vel)
        now += dt
        last = M.twist_to_velocity(vx, wz, LIMITS, HALF_AXLE)
        vel = gate.twist(vx, wz, LIMITS, HALF_AXLE, now)
        if vel is not None:
            sent_at.append(now)
            sent.append(vel)
    deadline = gate.next_deadline()
    if deadline != math.inf:
        vel = gate.due(deadline)
        assert vel is not None
        sent_at.append(deadline)
        sent.append(vel)
    assert all(b - a >= 0.02 - 1e-12 for a, b in pairwise(sent_at))
    assert sent[-1] == last  # nothing received is left behind: the newest reaches the robot
    c = gate.counters
    assert c.received == len(seq) and c.sent == len(sent)
    assert c.sent + c.coalesced == c.received


def test_gate_refuses_while_estopped_and_when_not_accepting() -> None:
    gate = M.CommandGate()
    assert gate.twist(0.2, 0.0, LIMITS, HALF_AXLE, 0.0) == M.Velocity(0.2, 0.0)
    gate.twist(0.3, 0.0, LIMITS, HALF_AXLE, 0.001)  # waits for its slot
    gate.set_estop(True)
    assert gate.next_deadline() == math.inf  # the waiting command was dropped
    assert gate.twist(0.3, 0.0, LIMITS, HALF_AXLE, 1.0) is None
    gate.set_estop(False)
    assert gate.twist(0.3, 0.0, LIMITS, HALF_AXLE, 2.0) == M.Velocity(0.3, 0.0)
    mission = M.CommandGate(accept=False)
    assert mission.twist(0.3, 0.0, LIMITS, HALF_AXLE, 0.0) is None
    assert mission.counters.refused == 1


# -- the daemon config's `ros2:` section -------------------------------------------------------


def _daemon(**ros2: object) -> dict[str, object]:
    return {"fleet": "f", "robot": "r1", "url": "socket://127.0.0.1:8101", "ros2": ros2}


def test_a_daemon_configs_ros2_section_defaults_to_the_robots_name() -> None:
    from p3dx.fleet import parse_daemon_config

    assert parse_daemon_config({"fleet": "f", "robot": "r1", "url": "x"}).ros2 is None
    assert parse_daemon_config(_daemon()).ros2 == M.Ros2Settings("r1")
    got = parse_daemon_config(_daemon(namespace="/lab/r1/", domain=7, ros_distro="humble"))
    assert got.ros2 == M.Ros2Settings("lab/r1", 7, "humble")


@pytest.mark.parametrize(("ros2", "field"), [
    ({"namespace": "1r"}, "ros2.namespace"),
    ({"namespace": "a//b"}, "ros2.namespace"),
    ({"namespace": 3}, "ros2.namespace"),
    ({"domain": 233}, "ros2.domain"),
    ({"domain": -1}, "ros2.domain"),
    ({"domain": True}, "ros2.domain"),
    ({"domain": "7"}, "ros2.domain"),
    ({"ros_distro": "noetic"}, "ros2.ros_distro"),
    ({"ros_distro": ["jazzy"]}, "ros2.ros_distro"),
    ({"namspace": "r1"}, "ros2.namspace"),
])
def test_bad_ros2_sections_name_the_file_and_field(ros2: dict[str, object], field: str) -> None:
    from p3dx.fleet import ConfigError, parse_daemon_config

    with pytest.raises(ConfigError, match=f"^r1.yaml: {field}: "):
        parse_daemon_config(_daemon(**ros2), "r1.yaml")
    with pytest.raises(ConfigError, match="^r1.yaml: ros2: expected a mapping"):
        parse_daemon_config({**_daemon(), "ros2": "r1"}, "r1.yaml")


def test_the_daemon_refuses_a_bad_ros2_section_with_exit_2(tmp_path, capsys) -> None:
    import yaml

    from p3dx.tools.cli import main

    path = tmp_path / "r1.yaml"
    path.write_text(yaml.safe_dump(_daemon(namespace="r 1")))
    assert main(["daemon", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: ros2.namespace: " in err and err.count("\n") == 1, err


def test_a_bad_cyclonedds_config_is_named_before_the_robot_is_touched(tmp_path) -> None:
    import subprocess
    import sys

    import yaml

    missing = (tmp_path / "nowhere.xml").as_uri()
    env = {"PATH": "/usr/bin:/bin", "CYCLONEDDS_URI": missing, "ROS_DOMAIN_ID": "41"}
    config = tmp_path / "r1.yaml"
    config.write_text(yaml.safe_dump({**_daemon(), "url": "socket://127.0.0.1:9"}))
    # socket://…:9 would fail to connect (exit 1): the DDS error must come first
    for command in (["ros2", "socket://127.0.0.1:9"], ["daemon", str(config)]):
        got = subprocess.run([sys.executable, "-m", "p3dx", *command], capture_output=True,
                             text=True, env=env, timeout=60)
        assert got.returncode == 2, got.stderr
        # (Cyclone prints its own reason first: "can't open configuration file …")
        last = got.stderr.strip().splitlines()[-1]
        assert last.startswith(f"p3dx {command[0]}: CYCLONEDDS_URI={missing}: Cyclone DDS "
                               "could not start on domain 41"), got.stderr
        assert "Traceback" not in got.stderr


def test_bench_ros2_judges_both_latencies_against_2_ms() -> None:
    from p3dx.tools import bench_ros2

    got = bench_ros2.goals({"sip_to_odom_p99_ms": 1.5, "cmd_vel_to_wire_p99_ms": 2.4})
    assert [(g.what, g.target, g.met) for g in got] == [
        ("SIP -> odom written p99", 2.0, True), ("cmd_vel taken -> VEL sent p99", 2.0, False)]


@pytest.mark.parametrize("name", ["loopback", "lab-multicast", "unicast-peers"])
def test_the_bundled_cyclone_configs_are_ones_cyclone_accepts(name: str, tmp_path) -> None:
    """Each README network config starts a participant (its interface made ``lo``: this machine
    has no eth0); Cyclone refuses an unknown element, so a typo would fail here."""
    import subprocess
    import sys
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "fixtures" / "ros2" / f"{name}.xml"
            ).read_text()
    assert "<NetworkInterface name=" in text
    config = tmp_path / f"{name}.xml"
    config.write_text(text.replace('name="eth0"', 'name="lo"'))
    got = subprocess.run(
        [sys.executable, "-c", "from cyclonedds.domain import DomainParticipant\n"
                               "DomainParticipant(47)\nprint('started')"],
        capture_output=True, text=True, timeout=60,
        env={"PATH": "/usr/bin:/bin", "CYCLONEDDS_URI": config.as_uri()})
    assert got.returncode == 0 and got.stdout == "started\n", got.stderr[-2000:]


def test_the_domain_and_distro_follow_ros_2s_environment_unless_given() -> None:
    from p3dx.ros2.node import distro_name, domain_id

    assert domain_id(None, {}) == 0 and domain_id(None, {"ROS_DOMAIN_ID": " "}) == 0
    assert domain_id(None, {"ROS_DOMAIN_ID": "17"}) == 17
    assert domain_id(3, {"ROS_DOMAIN_ID": "17"}) == 3  # --domain wins
    with pytest.raises(ValueError, match="^ROS_DOMAIN_ID: expected an integer, got 'x'"):
        domain_id(None, {"ROS_DOMAIN_ID": "x"})
    with pytest.raises(ValueError, match="^ROS_DOMAIN_ID: expected a domain id 0..232, got 233"):
        domain_id(None, {"ROS_DOMAIN_ID": "233"})
    with pytest.raises(ValueError, match="^--domain: "):
        domain_id(-1, {})
    assert distro_name(None, {}) == "jazzy"
    assert distro_name(None, {"ROS_DISTRO": "humble"}) == "humble"
    assert distro_name(None, {"ROS_DISTRO": "noetic"}) == "jazzy"  # ROS 1's: not ours to judge
    assert distro_name("Iron", {"ROS_DISTRO": "humble"}) == "iron"
    with pytest.raises(ValueError, match="expected one of foxy, "):
        distro_name("noetic", {})


def test_a_daemon_with_a_bad_ros_domain_id_exits_2_before_connecting(tmp_path) -> None:
    import subprocess
    import sys

    import yaml

    path = tmp_path / "r1.yaml"
    path.write_text(yaml.safe_dump({**_daemon(), "url": "socket://127.0.0.1:9"}))
    for command in (["daemon", str(path)], ["ros2", "socket://127.0.0.1:9"]):
        got = subprocess.run([sys.executable, "-m", "p3dx", *command], capture_output=True,
                             text=True, timeout=60,
                             env={"PATH": "/usr/bin:/bin", "ROS_DOMAIN_ID": "lab"})
        where = f"{path}: " if command[0] == "daemon" else ""
        assert (got.returncode, got.stderr) == (
            2, f"p3dx {command[0]}: {where}ROS_DOMAIN_ID: expected an integer, got 'lab'\n")


# -- odometry covariance -----------------------------------------------------------------------

def test_pose_variance_grows_with_the_path_and_the_turning_and_the_twists_is_constant() -> None:
    model = M.OdomCovarianceModel(xy_per_m=1e-3, yaw_per_m=2e-3, yaw_per_rad=4e-3, v=1e-4,
                                  w=2e-4)
    cov = M.OdomCovariance(model)
    cov.update(0.0, 0.0, 0.0)
    assert cov.pose()[0] == 0.0 and cov.pose()[35] == 0.0
    for k in range(1, 11):  # 1 m straight, then a quarter turn on the spot
        cov.update(0.1 * k, 0.0, 0.0)
    for k in range(1, 11):
        cov.update(1.0, 0.0, math.pi / 20 * k)
    pose = cov.pose()
    assert pose[0] == pose[7] == pytest.approx(1e-3)  # x, y: 1 m
    assert pose[35] == pytest.approx(2e-3 + 4e-3 * math.pi / 2)  # yaw
    assert pose[14] == pose[21] == pose[28] == M.UNOBSERVED_VARIANCE
    assert sum(pose) - sum(pose[7 * i] for i in range(6)) == 0.0  # diagonal
    twist = cov.twist()
    assert twist[0] == 1e-4 and twist[35] == 2e-4
    odom = M.odometry(make_state(), M.Frames.for_namespace("r1"), 0.0, cov)
    assert list(odom.pose.covariance) == pose and list(odom.twist.covariance) == twist


def test_a_turn_across_pi_counts_its_real_angle() -> None:
    cov = M.OdomCovariance(M.OdomCovarianceModel(yaw_per_rad=1.0))
    cov.update(0.0, 0.0, math.pi - 0.05)
    cov.update(0.0, 0.0, -math.pi + 0.05)
    assert cov.turned_rad == pytest.approx(0.1)


@pytest.mark.parametrize(("text", "message"), [
    ("xy=1", "KEY=VARIANCE"), ("v", "KEY=VARIANCE"), ("w=abc", "w: expected a number"),
    ("v=-1", "v: expected a variance >= 0"), ("v=nan", "v: expected a variance >= 0")])
def test_bad_covariance_models_name_the_key(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        M.OdomCovarianceModel.parse(text)
    assert M.OdomCovarianceModel.parse("") == M.OdomCovarianceModel()
