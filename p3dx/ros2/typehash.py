"""RIHS01 type hashes of ROS 2 interfaces (REP 2011), computed from their ``.msg`` definitions.

Since Jazzy every RMW puts ``typehash=RIHS01_<64 hex>;`` in each endpoint's USER_DATA; ROS tools
show it (``ros2 topic info -v``; INVALID without it), rosbag2 records it, rmw_cyclonedds warns
about an endpoint without a parsable one. The hash is the SHA-256 of a JSON text of the type
description: the type's name and fields, and those of every type it refers to (transitively),
sorted by name; each field as its name and its type (a type id, the capacity of an array or a
bounded sequence, the capacity of a bounded string, the name of a nested type), default values
left out. The JSON is written with ``", "`` and ``": "`` as separators, keys in that order, ASCII.
Type ids are those of ``type_description_interfaces/FieldType``: the element's id, plus 48 for a
fixed array, 96 for a bounded sequence, 144 for an unbounded one.

The definitions below are the field lines of the ``.msg`` files (ros2/common_interfaces,
ros2/geometry2, ros2/rcl_interfaces, ros2/rmw_dds_common), comments and constants left out, as
they are in ROS 2 Jazzy and Kilted. `tests/test_ros2_typehash.py` checks that they agree with
the DDS types of `p3dx.ros2.messages` field by field; the real-node tests check the hashes
against those real nodes announce.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass

__all__ = ["MSG_DEFINITIONS", "Field", "parse_msg", "ros_type_name", "type_hash",
           "user_data"]

MSG_DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/msg/Bool": "bool data",
    "std_msgs/msg/UInt8": "uint8 data",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\nPose pose",
    "geometry_msgs/msg/PoseArray": "std_msgs/Header header\nPose[] poses",
    "geometry_msgs/msg/PoseWithCovariance": "Pose pose\nfloat64[36] covariance",
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular",
    "geometry_msgs/msg/TwistStamped": "std_msgs/Header header\nTwist twist",
    "geometry_msgs/msg/TwistWithCovariance": "Twist twist\nfloat64[36] covariance",
    "geometry_msgs/msg/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/msg/TransformStamped":
        "std_msgs/Header header\nstring child_frame_id\nTransform transform",
    "nav_msgs/msg/Odometry":
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist",
    "nav_msgs/msg/Path": "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses",
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "sensor_msgs/msg/PointField": "string name\nuint32 offset\nuint8 datatype\nuint32 count",
    "sensor_msgs/msg/PointCloud2":
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n"
        "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense",
    "sensor_msgs/msg/BatteryState":
        "std_msgs/Header header\nfloat32 voltage\nfloat32 temperature\nfloat32 current\n"
        "float32 charge\nfloat32 capacity\nfloat32 design_capacity\nfloat32 percentage\n"
        "uint8 power_supply_status\nuint8 power_supply_health\nuint8 power_supply_technology\n"
        "bool present\nfloat32[] cell_voltage\nfloat32[] cell_temperature\nstring location\n"
        "string serial_number",
    "rcl_interfaces/msg/Log":
        "builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\n"
        "string function\nuint32 line",
    # Iron and later (Humble's Gid is char[24]: a different type, hashes began with Iron)
    "rmw_dds_common/msg/Gid": "char[16] data",
    "rmw_dds_common/msg/NodeEntitiesInfo":
        "string<=256 node_namespace\nstring<=256 node_name\nGid[] reader_gid_seq\n"
        "Gid[] writer_gid_seq",
    "rmw_dds_common/msg/ParticipantEntitiesInfo":
        "Gid gid\nNodeEntitiesInfo[] node_entities_info_seq",
}

# type_description_interfaces/FieldType ids of the element types. A .msg `char` is an IDL
# uint8 and `byte` an octet (rosidl_adapter), so they hash as UINT8 and BYTE.
_ELEMENT_IDS = {
    "int8": 2, "uint8": 3, "char": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7,
    "int64": 8, "uint64": 9, "float32": 10, "float64": 11, "bool": 15, "byte": 16,
    "string": 17, "wstring": 18,
}
_NESTED = 1
_BOUNDED_STRING, _BOUNDED_WSTRING = 21, 22
_ARRAY, _BOUNDED_SEQUENCE, _UNBOUNDED_SEQUENCE = 48, 96, 144

_FIELD = re.compile(
    r"(?P<base>[A-Za-z][A-Za-z0-9_/]*)(?:<=(?P<strcap>\d+))?"
    r"(?:\[(?P<seq><=)?(?P<cap>\d*)\])?\s+(?P<name>[a-z][a-z0-9_]*)(?:\s+\S.*)?\Z")


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a type description (``type_description_interfaces/Field``, no default)."""

    name: str
    type_id: int
    capacity: int = 0
    string_capacity: int = 0
    nested_type_name: str = ""

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "type": {
            "type_id": self.type_id, "capacity": self.capacity,
            "string_capacity": self.string_capacity, "nested_type_name": self.nested_type_name}}


def _nested_name(base: str, package: str) -> str:
    if base == "Header":  # the .msg format's one abbreviation
        return "std_msgs/msg/Header"
    if "/" in base:
        pkg, name = base.split("/")[0], base.split("/")[-1]
        return f"{pkg}/msg/{name}"
    return f"{package}/msg/{base}"


def parse_msg(type_name: str, text: str) -> list[Field]:
    """The fields of a ``.msg`` text (of type ``type_name``, for relative names). Constants
    (``uint8 A=1``) and comments are not fields. ValueError names a line it cannot read."""
    package = type_name.split("/")[0]
    fields: list[Field] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if "=" in line.split(None, 2)[-1] and "<=" not in line.split()[0]:
            continue  # a constant
        m = _FIELD.match(line)
        if m is None:
            raise ValueError(f"{type_name}: cannot read field line {raw!r}")
        base, strcap = m["base"], int(m["strcap"] or 0)
        if base in _ELEMENT_IDS:
            element, nested = _ELEMENT_IDS[base], ""
            if strcap:
                element = _BOUNDED_STRING if base == "string" else _BOUNDED_WSTRING
        else:
            element, nested = _NESTED, _nested_name(base, package)
        capacity = 0
        if m["cap"] is None:
            type_id = element
        elif m["seq"]:
            type_id, capacity = element + _BOUNDED_SEQUENCE, int(m["cap"])
        elif m["cap"]:
            type_id, capacity = element + _ARRAY, int(m["cap"])
        else:
            type_id = element + _UNBOUNDED_SEQUENCE
        fields.append(Field(m["name"], type_id, capacity, strcap, nested))
    if not fields:  # rosidl gives an empty message one placeholder field
        fields.append(Field("structure_needs_at_least_one_member", _ELEMENT_IDS["uint8"]))
    return fields


def _description(type_name: str, definitions: dict[str, str]) -> dict[str, object]:
    def individual(name: str) -> dict[str, object]:
        if name not in definitions:
            raise KeyError(f"{name}: no .msg definition known")
        return {"type_name": name,
                "fields": [f.as_dict() for f in parse_msg(name, definitions[name])]}

    referenced: set[str] = set()
    todo = [f.nested_type_name for f in parse_msg(type_name, definitions[type_name])]
    while todo:
        name = todo.pop()
        if name and name not in referenced:
            referenced.add(name)
            todo.extend(f.nested_type_name for f in parse_msg(name, definitions[name]))
    return {"type_description": individual(type_name),
            "referenced_type_descriptions": [individual(n) for n in sorted(referenced)]}


def type_hash(type_name: str, definitions: dict[str, str] | None = None) -> str:
    """``RIHS01_<sha256 hex>`` of the ROS type ``type_name`` (``'nav_msgs/msg/Odometry'``)."""
    text = json.dumps(_description(type_name, definitions or MSG_DEFINITIONS),
                      ensure_ascii=True, allow_nan=False, separators=(", ", ": "))
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def ros_type_name(dds_type_name: str) -> str:
    """``'nav_msgs::msg::dds_::Odometry_'`` → ``'nav_msgs/msg/Odometry'``."""
    parts = dds_type_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise ValueError(f"{dds_type_name!r} is not a ROS 2 DDS type name (pkg::msg::dds_::Name_)")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


_cache: dict[str, bytes] = {}


def user_data(dds_type_name: str) -> bytes:
    """An endpoint's USER_DATA for its type, as the RMWs write it: ``typehash=RIHS01_…;``."""
    data = _cache.get(dds_type_name)
    if data is None:
        data = _cache[dds_type_name] = (
            f"typehash={type_hash(ros_type_name(dds_type_name))};".encode("ascii"))
    return data
