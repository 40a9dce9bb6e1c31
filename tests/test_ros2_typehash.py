"""RIHS01 type hashes (`p3dx.ros2.typehash`) and the XTypes identifiers (`p3dx.ros2.xtypes`).

The hashes themselves are checked against the hashes real ROS 2 nodes announce for their own
endpoints in tests/test_ros2_real.py; here: the ``.msg`` definitions they are computed from
agree, field by field, with the DDS types the bridge sends, and the hash follows its text.
"""

# No `from __future__ import annotations`: Cyclone resolves field types at run time.
import typing
from dataclasses import dataclass, field

import pytest

pytest.importorskip("cyclonedds", reason="the ros2 extra (cyclonedds)")

from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl import types as pt  # noqa: E402

from p3dx.ros2 import messages as R  # noqa: E402
from p3dx.ros2 import typehash as H  # noqa: E402

# An IDL type name → its type_description_interfaces/FieldType id (independent of typehash's
# table, which goes from .msg names).
_IDL_IDS = {"int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7,
            "int64": 8, "uint64": 9, "float32": 10, "float64": 11}


def _element(t: object) -> tuple[int, int, str]:
    """(type id, string capacity, nested type name) of one element type of a class field."""
    if t is bool:
        return 15, 0, ""
    if t is str:
        return 17, 0, ""
    if isinstance(t, pt.bounded_str):
        return 21, t.max_length, ""
    if typing.get_origin(t) is typing.Annotated:
        return _element(typing.get_args(t)[1])
    if isinstance(t, str):
        return _IDL_IDS[t], 0, ""
    if isinstance(t, pt.typedef) or hasattr(t, "__idl_typename__"):
        return 1, 0, H.ros_type_name(t.__idl_typename__)
    name = getattr(t, "__name__", None) or str(t)
    return _IDL_IDS[name], 0, ""


def _class_fields(cls: type) -> list[H.Field]:
    out = []
    for name, hint in typing.get_type_hints(cls, include_extras=True).items():
        meta = typing.get_args(hint)[1] if typing.get_origin(hint) is typing.Annotated else hint
        if isinstance(meta, pt.array):
            tid, scap, nested = _element(meta.subtype)
            out.append(H.Field(name, tid + 48, meta.length, scap, nested))
        elif isinstance(meta, pt.sequence):
            tid, scap, nested = _element(meta.subtype)
            bounded = meta.max_length is not None
            out.append(H.Field(name, tid + (96 if bounded else 144),
                               meta.max_length or 0, scap, nested))
        else:
            tid, scap, nested = _element(meta)
            out.append(H.Field(name, tid, 0, scap, nested))
    return out


@dataclass
class Plain(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    """PoseWithCovariance as the binding builds it by itself."""

    pose: R.Pose = field(default_factory=R.Pose)
    covariance: pt.array[pt.float64, 36] = field(default_factory=lambda: [0.0] * 36)


def _classes() -> dict[str, type]:
    out: dict[str, type] = {}
    for name in dir(R):
        cls = getattr(R, name)
        if isinstance(cls, type) and hasattr(cls, "__idl_typename__") and name != "IdlStruct":
            if name.endswith("24"):
                continue  # Humble's discovery layout: its Gid is char[24], hashes came later
            out[H.ros_type_name(cls.__idl_typename__)] = cls
    return out


def test_every_bridge_type_has_a_msg_definition_and_each_definition_a_bridge_type() -> None:
    assert set(_classes()) == set(H.MSG_DEFINITIONS)


@pytest.mark.parametrize("ros_type", sorted(H.MSG_DEFINITIONS))
def test_the_msg_definition_matches_the_dds_type_field_by_field(ros_type: str) -> None:
    assert H.parse_msg(ros_type, H.MSG_DEFINITIONS[ros_type]) == _class_fields(
        _classes()[ros_type])


def test_the_msg_reader_knows_arrays_sequences_bounds_relative_names_and_constants() -> None:
    fields = H.parse_msg("pkg/msg/T", "\n".join([
        "# a comment", "uint8 KIND=3  # a constant is no field", "string<=8 name",
        "float64[3] xyz 0.0", "Other[<=4] few", "other_pkg/Thing[] many", "Header header",
        "char c", "byte b"]))
    assert fields == [
        H.Field("name", 21, 0, 8), H.Field("xyz", 11 + 48, 3),
        H.Field("few", 1 + 96, 4, 0, "pkg/msg/Other"),
        H.Field("many", 1 + 144, 0, 0, "other_pkg/msg/Thing"),
        H.Field("header", 1, 0, 0, "std_msgs/msg/Header"), H.Field("c", 3), H.Field("b", 16)]
    with pytest.raises(ValueError, match="cannot read"):
        H.parse_msg("pkg/msg/T", "float64")


def test_the_hash_covers_the_referenced_types_and_not_default_values() -> None:
    defs = {"a/msg/Outer": "Inner inner", "a/msg/Inner": "float64 x"}
    changed_inner = {"a/msg/Outer": "Inner inner", "a/msg/Inner": "float32 x"}
    defaulted = {"a/msg/Outer": "Inner inner", "a/msg/Inner": "float64 x 1.5"}
    h = H.type_hash("a/msg/Outer", defs)
    assert h.startswith("RIHS01_") and len(h) == 7 + 64
    assert H.type_hash("a/msg/Outer", changed_inner) != h
    assert H.type_hash("a/msg/Outer", defaulted) == h


def test_user_data_is_what_the_rmws_write() -> None:
    data = H.user_data("nav_msgs::msg::dds_::Odometry_")
    assert data == f"typehash={H.type_hash('nav_msgs/msg/Odometry')};".encode()
    with pytest.raises(ValueError):
        H.ros_type_name("Odometry")


def test_collection_elements_carry_rosidls_flags_and_other_classes_keep_the_bindings() -> None:
    """The bridge's types announce element flags 0 (as rosidl does); a class not built by
    build_like_rosidl keeps the binding's TRY_CONSTRUCT1, so the identifiers differ."""
    ours = R.PoseWithCovariance.__idl__.get_type_mapping()
    flags = [m.common.member_type_id.array_sdefn.header.element_flags
             for pair in ours.identifier_object_pair_complete
             if pair.type_object.complete.struct_type.header.detail.type_name
             == "geometry_msgs::msg::dds_::PoseWithCovariance_"
             for m in pair.type_object.complete.struct_type.member_seq
             if m.detail.name == "covariance"]
    assert flags and not any(f.TRY_CONSTRUCT1 or f.TRY_CONSTRUCT2 for f in flags)
    assert Plain.__idl__.get_type_id() != R.PoseWithCovariance.__idl__.get_type_id()
