"""A real ROS 2 node (rclpy, its default RMW) that looks at ``p3dx ros2`` as ROS users do.

Run by a ROS 2 environment's own interpreter (tests/real_ros2/envs.py), not by the project's:
``python rclpy_node.py NAMESPACE``. It knows nothing of the bridge. It subscribes to the
driver's topics with the QoS ROS tools use (RViz's reliable keep-last 5 for odometry and
battery; the sensor-data profile for the sonar cloud; ``ros2 topic echo``'s best-available for
the small topics; ``/rosout`` as rqt_console: reliable, transient-local), waits for the node
``/<ns>/p3dx`` and its samples, then drives: ``enable_motors`` true, ``cmd_vel`` as
geometry_msgs/Twist for 2 s, nothing for 2 s (the driver's timeout), as TwistStamped (from a
second context: one participant cannot hold a topic with two types) for 2 s, and watches the
odometry of each phase. It prints one JSON report: samples per topic, the nodes, every endpoint
of the bridge with its type, type hash and QoS, the hashes this node announces for its own
endpoints of the same types, whether tf2's listener QoS is compatible with the bridge's /tf and
/tf_static, and the /rosout messages. No tf2_msgs wheel exists, so /tf is judged by its
endpoints: the type hash rosidl's own generator computes for tf2_msgs/TFMessage (from the .msg
line and rosidl's description of geometry_msgs/TransformStamped) and the QoS tf2 needs.
"""

import json
import math
import os
import sys
import time

import rclpy
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Log
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_check_compatible,
    qos_profile_best_available,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import BatteryState, PointCloud2
from std_msgs.msg import Bool, UInt8

NS = sys.argv[1]
NAME = f"/{NS}/p3dx"
RVIZ = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
ROSOUT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
# tf2_ros's DynamicListenerQoS and StaticListenerQoS, their system defaults spelled out (rclpy's
# compatibility check cannot judge a "system default")
TF_LISTENER = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE,
                         liveliness=LivelinessPolicy.AUTOMATIC)
TF_STATIC_LISTENER = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                liveliness=LivelinessPolicy.AUTOMATIC)


def tf_message_hash() -> str:
    """RIHS01 of tf2_msgs/msg/TFMessage by rosidl's generator: its one field
    ``geometry_msgs/TransformStamped[] transforms`` and rosidl's descriptions of the rest."""
    import rosidl_generator_type_description as T

    # the wheels install the packages' share/ in the environment itself
    path = os.path.join(sys.prefix, "share", "geometry_msgs", "msg", "TransformStamped.json")
    with open(path) as f:
        stamped = json.load(f)["type_description_msg"]
    nested = T.FIELD_TYPE_NAME_TO_ID["FIELD_TYPE_NESTED_TYPE_UNBOUNDED_SEQUENCE"]
    top = {"type_name": "tf2_msgs/msg/TFMessage", "fields": [{
        "name": "transforms",
        "type": {"type_id": nested, "capacity": 0, "string_capacity": 0,
                 "nested_type_name": "geometry_msgs/msg/TransformStamped"},
        "default_value": ""}]}
    referenced = {d["type_name"]: d for d in stamped["referenced_type_descriptions"]}
    referenced[stamped["type_description"]["type_name"]] = stamped["type_description"]
    return T.calculate_type_hash({
        "type_description": top,
        "referenced_type_descriptions": [referenced[n] for n in sorted(referenced)]})


def main() -> None:
    rclpy.init()
    node = Node("real_node")
    counts: dict[str, int] = {}
    odom: list[tuple[float, float, float]] = []  # (t, v, w)
    logs: list[dict[str, object]] = []
    frames: dict[str, str] = {}

    def count(topic: str):  # noqa: ANN202
        counts[topic] = 0

        def callback(msg: object) -> None:
            counts[topic] += 1
            if isinstance(msg, Odometry):
                odom.append((time.monotonic(), msg.twist.twist.linear.x,
                             msg.twist.twist.angular.z))
                frames.update(frame_id=msg.header.frame_id, child=msg.child_frame_id)
                frames["pose_cov_x"] = msg.pose.covariance[0]
            elif isinstance(msg, Log):
                logs.append({"name": msg.name, "level": msg.level, "msg": msg.msg})
        return callback

    subscriptions = [
        (Odometry, f"/{NS}/odom", RVIZ), (PointCloud2, f"/{NS}/sonar", qos_profile_sensor_data),
        (BatteryState, f"/{NS}/battery_state", RVIZ), (Log, "/rosout", ROSOUT)]
    # `ros2 topic echo` waits for a publisher, then subscribes with the best QoS it offers
    # (made before any publisher is known, Kilted's best-available asks for manual liveliness)
    echoed = [(Bool, f"/{NS}/motors_state"), (UInt8, f"/{NS}/front_bumpers"),
              (UInt8, f"/{NS}/rear_bumpers"), (Bool, f"/{NS}/stall")]
    for msg_type, topic, qos in subscriptions:
        node.create_subscription(msg_type, topic, count(topic), qos)
    # this node's own endpoints of the bridge's types: the hashes rosidl gives them
    _own_publishers = [node.create_publisher(t, f"/real_node/own_{t.__name__.lower()}", 1)
                       for t in (Odometry, PointCloud2, BatteryState, Bool, UInt8, Twist,
                                 TwistStamped, Log)]
    enable = node.create_publisher(Bool, f"/{NS}/enable_motors", 10)
    twist_pub = node.create_publisher(Twist, f"/{NS}/cmd_vel", 10)
    stamped_context = rclpy.Context()
    rclpy.init(context=stamped_context)
    stamped_node = Node("real_node_stamped", context=stamped_context)
    stamped_pub = stamped_node.create_publisher(TwistStamped, f"/{NS}/cmd_vel", 10)

    def spin(seconds: float, until=None) -> float:  # noqa: ANN001
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            rclpy.spin_once(node, timeout_sec=0.02)
            rclpy.spin_once(stamped_node, timeout_sec=0.0)
            if until is not None and until():
                break
        return time.monotonic() - t0

    def listed() -> bool:
        return (NS, "p3dx") in [(ns.strip("/"), n)
                                for n, ns in node.get_node_names_and_namespaces()]

    t_discovery = spin(20.0, lambda: listed() and counts[f"/{NS}/odom"] >= 5
                       and twist_pub.get_subscription_count() > 0
                       and stamped_pub.get_subscription_count() > 0
                       and enable.get_subscription_count() > 0)
    for msg_type, topic in echoed:
        node.create_subscription(msg_type, topic, count(topic), qos_profile_best_available)
    spin(1.5)  # the rest of the topics' first samples
    received = dict(counts)

    def drive(publish, seconds: float) -> list[tuple[float, float]]:  # noqa: ANN001
        t0 = time.monotonic()
        nxt = t0
        while time.monotonic() - t0 < seconds:
            if publish is not None and time.monotonic() >= nxt:
                publish()
                nxt += 0.1
            spin(0.02)
        return [(v, w) for t, v, w in odom if t > t0 + seconds / 2]  # the settled half

    enable.publish(Bool(data=True))
    spin(0.5)
    twist = Twist()
    twist.linear.x = 0.3
    by_twist = drive(lambda: twist_pub.publish(twist), 2.5)
    silent = drive(None, 3.0)[-5:]  # the driver's 0.6 s timeout, then the ramp down
    stamped = TwistStamped()
    stamped.header.frame_id = f"{NS}/base_link"
    stamped.twist.angular.z = 0.5

    def publish_stamped() -> None:
        stamped.header.stamp = stamped_node.get_clock().now().to_msg()
        stamped_pub.publish(stamped)
    by_stamped = drive(publish_stamped, 2.5)
    huge = Twist()
    huge.linear.x, huge.angular.z = 10.0, 100.0
    by_huge = drive(lambda: twist_pub.publish(huge), 3.0)
    stop = Twist()
    drive(lambda: twist_pub.publish(stop), 1.0)

    endpoints = []
    own_hashes = {}
    for topic, _types in node.get_topic_names_and_types():
        infos = [("publisher", i) for i in node.get_publishers_info_by_topic(topic)]
        infos += [("subscription", i) for i in node.get_subscriptions_info_by_topic(topic)]
        for kind, info in infos:
            if topic.startswith("/real_node/own_"):
                own_hashes[info.topic_type] = str(info.topic_type_hash)
            if info.node_name.startswith("real_node"):
                continue
            q = info.qos_profile
            tf_ok = None
            if topic == "/tf":
                tf_ok = qos_check_compatible(q, TF_LISTENER)[0].name
            elif topic == "/tf_static":
                tf_ok = qos_check_compatible(q, TF_STATIC_LISTENER)[0].name
            endpoints.append({
                "kind": kind, "topic": topic, "node": f"{info.node_namespace}/{info.node_name}"
                .replace("//", "/"), "type": info.topic_type, "hash": str(info.topic_type_hash),
                "reliability": q.reliability.name, "durability": q.durability.name,
                "tf_listener_compatible": tf_ok})

    def mean(values: list[float]) -> float:
        return sum(values) / len(values) if values else math.nan

    report = {
        "rclpy_discovery_s": round(t_discovery, 2), "received": received, "counts": counts,
        "nodes": sorted(f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()),
        "endpoints": endpoints, "own_hashes": own_hashes, "tf_message_hash": tf_message_hash(),
        "matched": {"twist": twist_pub.get_subscription_count(),
                    "stamped": stamped_pub.get_subscription_count()},
        "drive": {"twist_v": mean([v for v, _ in by_twist]),
                  "silent_v": mean([v for v, _ in silent]),
                  "stamped_w": mean([w for _, w in by_stamped]),
                  "huge": [mean([v for v, _ in by_huge]), mean([w for _, w in by_huge])]},
        "by_node": {  # `ros2 node info /<ns>/p3dx`
            "publishers": sorted(t for t, _ in node.get_publisher_names_and_types_by_node(
                "p3dx", f"/{NS}")),
            "subscriptions": sorted(t for t, _ in node.get_subscriber_names_and_types_by_node(
                "p3dx", f"/{NS}"))},
        "odom_frames": frames, "rosout": [entry for entry in logs if entry["name"] != "real_node"],
    }
    print(json.dumps(report), flush=True)
    stamped_node.destroy_node()
    node.destroy_node()
    rclpy.shutdown(context=stamped_context)
    rclpy.shutdown()


if __name__ == "__main__":
    main()
