"""The XTypes type identifiers of our message types, made equal to those of rosidl's types.

Why: every DDS endpoint announces its type's XTypes TypeInformation (PID_TYPE_INFORMATION in
discovery). Fast DDS 3 (ROS 2 Kilted's RMW) matches a remote writer to a local reader only when
those identifiers are the ones of its own type, with no fallback to the type name: a writer
whose identifiers differ is never matched and its samples never arrive. (Fast DDS 2, Jazzy,
matches by name; Cyclone DDS, rmw_cyclonedds, checks assignability, which the layout passes.)

Cyclone DDS's Python binding cannot leave the TypeInformation out: it builds the serializer's
descriptor from it, so a topic without one is refused. So the identifiers have to be right. The
identifier of a struct is the MD5 of its serialized TypeObject; ours and rosidl's are equal for
structs of primitives, strings and nested structs, and differed only where a member is an array
or a sequence: the binding writes the collection's element flags as TRY_CONSTRUCT1 (0x0001),
while rosidl's type support (rosidl_typesupport_fastrtps, as the real Kilted nodes announce
them) writes 0. Measured against a real Kilted node (rclpy 9.1.2, rmw_fastrtps_cpp 9.3.3, Fast
DDS 3.2.3): with element flags 0 the complete identifiers of Odometry, PoseWithCovariance,
PoseArray, Path, PointCloud2 and BatteryState are equal to the node's, with the binding's
flags none is.

The binding has no annotation for element flags (its builder has a TODO there), so
`build_like_rosidl` builds the type data of the given classes once, with the element flags of
plain collections cleared, while nothing else builds types (at import of
`p3dx.ros2.messages`). The binding caches each class's identifiers by class, so a class built
here keeps them; other classes of the process are untouched. The wire bytes do not depend on
these flags. Tied to the binding's private builder: `check_builder` says what is wrong if a new
binding changes it, and the real-node tests (tests/test_ros2_real.py) check the result.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Any

from cyclonedds.idl import _xt_builder
from cyclonedds.idl._typesupport.DDS.XTypes import _ddsi_xt_type_object as xt

__all__ = ["build_like_rosidl", "check_builder"]

_lock = threading.Lock()
# (attribute of the TypeIdentifier union, its class, the name of its bound field)
_PLAIN_COLLECTIONS = (
    ("seq_sdefn", "PlainSequenceSElemDefn", "bound"),
    ("seq_ldefn", "PlainSequenceLElemDefn", "bound"),
    ("array_sdefn", "PlainArraySElemDefn", "array_bound_seq"),
    ("array_ldefn", "PlainArrayLElemDefn", "array_bound_seq"),
)


def check_builder() -> None:
    """RuntimeError naming what this module needs of the binding's builder, if it is missing."""
    builder = getattr(_xt_builder, "XTBuilder", None)
    missing = [n for n in ("_xt_type_identifier", "_type_hash_db")
               if not hasattr(builder, n)]
    missing += [n for _, n, _ in _PLAIN_COLLECTIONS if not hasattr(xt, n)]
    if missing:
        raise RuntimeError(
            "cyclonedds: its XTypes builder lacks " + ", ".join(missing) + "; p3dx.ros2 "
            "needs it to announce rosidl's type identifiers (see p3dx/ros2/xtypes.py)")


def _without_element_flags(ti: Any) -> Any:
    """``ti`` with the element flags of a plain collection cleared (any other kind as it is)."""
    for attr, cls_name, bound_field in _PLAIN_COLLECTIONS:
        try:
            defn = getattr(ti, attr)
        except (AttributeError, Exception):  # the union raises on a branch it does not hold
            continue
        if defn is None:
            continue
        header = xt.PlainCollectionHeader(equiv_kind=defn.header.equiv_kind,
                                          element_flags=xt.MemberFlag())
        cls = getattr(xt, cls_name)
        return xt.TypeIdentifier(**{attr: cls(**{
            "header": header, bound_field: getattr(defn, bound_field),
            "element_identifier": defn.element_identifier})})
    return ti


@contextmanager
def _rosidl_element_flags() -> Iterator[None]:
    builder = _xt_builder.XTBuilder
    original = builder.__dict__["_xt_type_identifier"]
    plain = original.__func__

    def identifier(cls: Any, name: str, entity: Any, minimal: bool) -> Any:
        return _without_element_flags(plain(cls, name, entity, minimal))

    builder._xt_type_identifier = classmethod(identifier)
    try:
        yield
    finally:
        builder._xt_type_identifier = original


def build_like_rosidl(classes: Iterable[type]) -> None:
    """Build (once) the XTypes type data of ``classes`` and of the types they nest, with the
    collections' element flags as rosidl writes them. Call before any Topic of them exists."""
    check_builder()
    with _lock, _rosidl_element_flags():
        for cls in classes:
            cls.__idl__.fill_type_data()  # type: ignore[attr-defined]
