"""MCAP recording and reading of robot sessions.

Every message is JSON (MCAP message encoding ``json``) under a JSON schema (schema encoding
``jsonschema``), so the Foxglove app and any MCAP tool can open a log. Topics:

    /<robot>/raw/rx, /<robot>/raw/tx   p3dx.RawBytes         bytes as the wire carried them
    /<robot>/pose                      foxglove.PoseInFrame  odometry in <robot>/odom
    /tf                                foxglove.FrameTransform  <robot>/odom -> <robot>/base_link
    anything else                      LogWriter.message(topic, t, obj, schema)

Durability. A process killed with SIGKILL keeps what it handed to the OS, and an MCAP reader
can only use complete chunks, so the writer closes the open chunk and flushes the file at most
``chunk_interval_s`` after the chunk received its first message: on the write that finds the
chunk that old, or else from a small timer thread. mcap's ``Writer.flush()`` (mcap >= 1.6) is
the public call that does exactly this (finish the open chunk, write it, flush the stream); the
size limit ``chunk_size`` only matters for bursts larger than it. ``read`` then reads such a
file (no footer, maybe half a chunk at the end) up to its last complete chunk.

Times: ``t`` arguments are seconds (float), stored as integer nanoseconds in both ``log_time``
and ``publish_time``. One clock per log: the wall clock in real time (`p3dx.driver.Robot` converts
its monotonic times with one offset taken at its start), the run's virtual clock from 0 in
lock-step; a record that needs another time (the mission time) carries it as a field (``t_s``).
"""

from __future__ import annotations

import base64
import json
import math
import os
import re
import struct
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from types import TracebackType
from typing import IO, Any, NamedTuple

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from p3dx.errors import InputError

__all__ = [
    "COMMAND",
    "EVENT",
    "FORMATION",
    "FRAME_TRANSFORM",
    "MISSION_EVENT",
    "POSE_IN_FRAME",
    "RAW_BYTES",
    "REFERENCE",
    "SIP",
    "LogFormatError",
    "LogRecord",
    "LogWriter",
    "RawRecord",
    "read",
    "read_raw",
]

# Schema names. Messages under the p3dx.* names are plain JSON objects whose fields the
# producing module defines; the writer registers a permissive schema for those.
RAW_BYTES = "p3dx.RawBytes"
SIP = "p3dx.Sip"
COMMAND = "p3dx.Command"
EVENT = "p3dx.Event"
FORMATION = "p3dx.Formation"
MISSION_EVENT = "p3dx.MissionEvent"
REFERENCE = "p3dx.Reference"
POSE_IN_FRAME = "foxglove.PoseInFrame"
FRAME_TRANSFORM = "foxglove.FrameTransform"

_MCAP_MAGIC = b"\x89MCAP0\r\n"
# how long `LogWriter.close` waits for its flusher thread, which has nothing left to write
_FLUSHER_JOIN_S = 1.0
_NS_PER_S = 1_000_000_000
_ROBOT_NAME = re.compile(r"[A-Za-z0-9_\-]+")
_RAW_TOPIC = re.compile(r"/([A-Za-z0-9_\-]+)/raw/(rx|tx)")
_DIRECTIONS = ("rx", "tx")

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}
_VECTOR3 = {
    "type": "object",
    "title": "foxglove.Vector3",
    "properties": {axis: {"type": "number"} for axis in ("x", "y", "z")},
    "required": ["x", "y", "z"],
}
_QUATERNION = {
    "type": "object",
    "title": "foxglove.Quaternion",
    "properties": {axis: {"type": "number"} for axis in ("x", "y", "z", "w")},
    "required": ["x", "y", "z", "w"],
}

# The Foxglove message definitions, written as JSON schemas (field names and types are those
# of foxglove.PoseInFrame / foxglove.FrameTransform; the app keys its 3D panel on them).
_SCHEMAS: dict[str, dict[str, Any]] = {
    POSE_IN_FRAME: {
        "title": POSE_IN_FRAME,
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": {**_TIME, "description": "Timestamp of pose"},
            "frame_id": {
                "type": "string",
                "description": "Frame of reference for pose position and orientation",
            },
            "pose": {
                "type": "object",
                "title": "foxglove.Pose",
                "description": "Pose in 3D space",
                "properties": {
                    "position": {**_VECTOR3, "description": "Point denoting position"},
                    "orientation": {
                        **_QUATERNION,
                        "description": "Quaternion denoting orientation",
                    },
                },
                "required": ["position", "orientation"],
            },
        },
        "required": ["timestamp", "frame_id", "pose"],
    },
    FRAME_TRANSFORM: {
        "title": FRAME_TRANSFORM,
        "description": "A transform between two reference frames in 3D space",
        "type": "object",
        "properties": {
            "timestamp": {**_TIME, "description": "Timestamp of transform"},
            "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
            "child_frame_id": {"type": "string", "description": "Name of the child frame"},
            "translation": {
                **_VECTOR3,
                "description": "Translation component of the transform",
            },
            "rotation": {**_QUATERNION, "description": "Rotation component of the transform"},
        },
        "required": [
            "timestamp",
            "parent_frame_id",
            "child_frame_id",
            "translation",
            "rotation",
        ],
    },
    RAW_BYTES: {
        "title": RAW_BYTES,
        "description": "Bytes as they crossed the serial link, rx = robot to host",
        "type": "object",
        "properties": {
            "data": {"type": "string", "contentEncoding": "base64"},
            "direction": {"type": "string", "enum": list(_DIRECTIONS)},
        },
        "required": ["data", "direction"],
    },
}


def _schema_definition(name: str) -> dict[str, Any]:
    return _SCHEMAS.get(name, {"title": name, "type": "object"})


class LogFormatError(InputError):
    """A file that is not a readable p3dx MCAP log; the message names the file and the fault."""


class LogRecord(NamedTuple):
    topic: str
    schema: str  # schema name, e.g. "foxglove.PoseInFrame"; "" for a schema-less channel
    t: float  # log time, seconds
    data: dict[str, Any]  # the decoded JSON message


class RawRecord(NamedTuple):
    robot: str
    direction: str  # "rx" (robot -> host) or "tx" (host -> robot)
    t: float
    data: bytes


def _to_ns(t: float) -> int:
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"log time must be a finite number of seconds >= 0, got {t!r}")
    # Split so that the sub-second part keeps full float precision: t * 1e9 for t ~ 1.7e9
    # (a Unix time) would round to 256 ns steps.
    whole = math.floor(t)
    return whole * _NS_PER_S + round((t - whole) * _NS_PER_S)


def _json_default(value: Any) -> Any:
    # numpy arrays and scalars (controller outputs) become lists and Python numbers.
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _stamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(ns, _NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def _check_robot(robot: str) -> None:
    if not isinstance(robot, str) or not _ROBOT_NAME.fullmatch(robot):
        raise ValueError(
            f"robot name must match [A-Za-z0-9_-]+ (it becomes a topic), got {robot!r}"
        )


class LogWriter:
    """Records a session to an MCAP file. Thread-safe; use as a context manager.

    ``chunk_interval_s`` bounds how long a written message may stay in memory: the chunk that
    holds it is closed and the file flushed to the OS no later than that after the chunk's
    first message. ``clock`` (seconds, monotonic) measures that age; the timer thread waits in
    real time, so with a clock that does not advance only writes close chunks (for tests).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_interval_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        chunk_size: int = 1 << 20,
    ) -> None:
        if not (math.isfinite(chunk_interval_s) and chunk_interval_s > 0):
            raise ValueError(f"chunk_interval_s must be > 0, got {chunk_interval_s!r}")
        if not hasattr(Writer, "flush"):
            raise RuntimeError("p3dx.log needs mcap >= 1.6 (for Writer.flush); upgrade mcap")
        self.path = os.fspath(path)
        self._interval = float(chunk_interval_s)
        self._clock = clock
        self._file: IO[bytes] = open(self.path, "wb")  # closed in close()
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="p3dx-bridge")
        self._file.flush()  # a file killed at once still starts with magic and header
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._sequence: dict[int, int] = {}
        self._cond = threading.Condition()
        self._pending_since: float | None = None  # clock time of the open chunk's 1st message
        self._closed = False
        self._error: BaseException | None = None
        self._flusher = threading.Thread(
            target=self._run_flusher, name=f"p3dx-log-flush:{self.path}", daemon=True
        )
        self._flusher.start()

    # -- public API --------------------------------------------------------------------------

    def raw(self, robot: str, direction: str, t: float, data: bytes) -> None:
        """Bytes that crossed the link: ``direction`` "rx" (robot -> host) or "tx"."""
        _check_robot(robot)
        if direction not in _DIRECTIONS:
            raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
        payload = {"data": base64.b64encode(bytes(data)).decode("ascii"), "direction": direction}
        self._write(f"/{robot}/raw/{direction}", RAW_BYTES, t, payload)

    def message(self, topic: str, t: float, obj: Mapping[str, Any], schema: str) -> None:
        """Any JSON object on ``topic`` under the schema named ``schema``.

        A topic keeps the schema of its first message. Non-finite floats are refused (JSON
        has none, and the Foxglove app would drop the message).
        """
        if not isinstance(obj, Mapping):
            raise TypeError(f"message on {topic} must be a mapping, got {type(obj).__name__}")
        if not topic.startswith("/"):
            raise ValueError(f"topic must start with '/', got {topic!r}")
        self._write(topic, schema, t, obj)

    def pose(
        self,
        robot: str,
        t: float,
        x: float,
        y: float,
        yaw: float,
        frame_id: str | None = None,
    ) -> None:
        """Odometry pose (m, m, rad): ``/<robot>/pose`` and the matching ``/tf`` transform."""
        _check_robot(robot)
        frame = frame_id if frame_id is not None else f"{robot}/odom"
        stamp = _stamp(_to_ns(t))
        position = {"x": float(x), "y": float(y), "z": 0.0}
        # Rotation about z by yaw (REP 103: counter-clockwise positive).
        half = 0.5 * float(yaw)
        orientation = {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}
        self._write(
            f"/{robot}/pose",
            POSE_IN_FRAME,
            t,
            {
                "timestamp": stamp,
                "frame_id": frame,
                "pose": {"position": position, "orientation": orientation},
            },
        )
        self._write(
            "/tf",
            FRAME_TRANSFORM,
            t,
            {
                "timestamp": stamp,
                "parent_frame_id": frame,
                "child_frame_id": f"{robot}/base_link",
                "translation": position,
                "rotation": orientation,
            },
        )

    def flush(self) -> None:
        """Close the open chunk now and hand the file's bytes to the OS."""
        with self._cond:
            self._check_open()
            self._flush_locked()

    def close(self) -> None:
        """Write the last chunk, the summary and the footer; close the file. Idempotent."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
            try:
                self._writer.finish()
            finally:
                self._file.close()
        # The file is complete: the flusher has nothing left to do. It is not waited for
        # without end, because a Ctrl-C that lands between a write's lock acquisition and its
        # ``with`` block leaves the (reentrant) lock held by this thread, and the flusher would
        # then wait for it forever (a run interrupted that way hung at exit).
        self._flusher.join(timeout=_FLUSHER_JOIN_S)
        if self._error is not None:
            raise OSError(f"{self.path}: background flush failed: {self._error}") from self._error

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def bytes_written(self) -> int:
        """The file's size so far (what a rotating log compares with its limit)."""
        with self._cond:
            return self._file.tell() if not self._file.closed else 0

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- internals ---------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"log {self.path} is closed")
        if self._error is not None:
            raise OSError(f"{self.path}: background flush failed: {self._error}") from self._error

    def _write(self, topic: str, schema: str, t: float, obj: Mapping[str, Any]) -> None:
        ns = _to_ns(t)
        try:
            data = json.dumps(
                obj, separators=(",", ":"), allow_nan=False, default=_json_default
            ).encode("utf-8")
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"message on {topic} is not JSON (finite numbers only): {err}"
            ) from err
        with self._cond:
            self._check_open()
            channel_id = self._channel_for(topic, schema)
            sequence = self._sequence[channel_id] = (self._sequence[channel_id] + 1) & 0xFFFFFFFF
            self._writer.add_message(
                channel_id, log_time=ns, data=data, publish_time=ns, sequence=sequence
            )
            now = self._clock()
            if self._pending_since is None:
                self._pending_since = now
                self._cond.notify_all()  # the flusher now has a deadline to wait for
            elif now - self._pending_since >= self._interval:
                self._flush_locked()

    def _channel_for(self, topic: str, schema: str) -> int:
        known = self._channels.get(topic)
        if known is not None:
            channel_id, known_schema = known
            if known_schema != schema:
                raise ValueError(
                    f"topic {topic} carries schema {known_schema}, cannot log {schema} on it"
                )
            return channel_id
        schema_id = self._schema_ids.get(schema)
        if schema_id is None:
            definition = json.dumps(_schema_definition(schema)).encode("utf-8")
            schema_id = self._writer.register_schema(schema, "jsonschema", definition)
            self._schema_ids[schema] = schema_id
        channel_id = self._writer.register_channel(topic, "json", schema_id)
        self._channels[topic] = (channel_id, schema)
        self._sequence[channel_id] = 0
        return channel_id

    def _flush_locked(self) -> None:
        self._writer.flush()  # finishes the open chunk, writes it, flushes the file object
        self._pending_since = None

    def _run_flusher(self) -> None:
        with self._cond:
            while not self._closed:
                if self._pending_since is None:
                    self._cond.wait()
                    continue
                remaining = self._pending_since + self._interval - self._clock()
                if remaining > 0:
                    self._cond.wait(remaining)
                    continue
                try:
                    self._flush_locked()
                except Exception as err:  # reported by the next call on the writer
                    self._error = err
                    return


# -- reading -----------------------------------------------------------------------------------


class _Truncated(Exception):
    """The file ended inside a record."""


class _ExactReader:
    """A binary stream whose reads return exactly the bytes asked for or raise _Truncated.

    mcap's stream reader trusts short reads (it raises only on an empty one), so a record cut
    by the end of the file would surface later as a decompression or struct error that cannot
    be told from corruption. Making every short read a _Truncated keeps the two apart.
    """

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw

    def read(self, size: int = -1) -> bytes:
        data = self._raw.read(size)
        if size is not None and size >= 0 and len(data) < size:
            raise _Truncated()
        return data

    def seekable(self) -> bool:
        return False


def read(path: str | os.PathLike[str]) -> Iterator[LogRecord]:
    """Every message of ``path`` in file order (the order of writing).

    Reads a file whose writer was killed: the messages of every complete chunk are yielded and
    the iteration ends quietly at the cut. Raises LogFormatError for a file that is not MCAP,
    is corrupt before its end, or holds a channel that is not JSON.
    """
    name = os.fspath(path)
    with open(name, "rb") as raw:
        head = raw.read(len(_MCAP_MAGIC))
        if not _MCAP_MAGIC.startswith(head):
            raise LogFormatError(f"{name}: not an MCAP file (bad magic bytes {head!r})")
        if len(head) < len(_MCAP_MAGIC):
            return  # killed before the header reached the disk: an empty log
        raw.seek(0)
        # validate_crcs: a chunk whose bytes changed must fail, not decode into other records.
        reader = NonSeekingReader(_ExactReader(raw), validate_crcs=True)  # type: ignore[arg-type]
        messages = reader.iter_messages(log_time_order=False)
        while True:
            try:
                schema, channel, message = next(messages)
            except (StopIteration, _Truncated):
                return
            except (McapError, struct.error, ValueError) as err:
                raise LogFormatError(f"{name}: corrupt MCAP data: {err}") from err
            except Exception as err:  # zstandard and lz4 raise their own error classes
                raise LogFormatError(f"{name}: corrupt MCAP chunk: {err}") from err
            if channel.message_encoding != "json":
                raise LogFormatError(
                    f"{name}: channel {channel.topic} uses message encoding "
                    f"{channel.message_encoding!r}; p3dx logs are 'json'"
                )
            try:
                data = json.loads(message.data)
            except ValueError as err:
                raise LogFormatError(
                    f"{name}: message on {channel.topic} at log time {message.log_time} ns "
                    f"is not JSON: {err}"
                ) from err
            yield LogRecord(
                topic=channel.topic,
                schema=schema.name if schema is not None else "",
                t=message.log_time / _NS_PER_S,
                data=data,
            )


def read_raw(path: str | os.PathLike[str]) -> Iterator[RawRecord]:
    """The raw link bytes of every robot in ``path``, in file order (truncated files too)."""
    name = os.fspath(path)
    for record in read(name):
        if record.schema != RAW_BYTES:
            continue
        match = _RAW_TOPIC.fullmatch(record.topic)
        if match is None:
            raise LogFormatError(f"{name}: {RAW_BYTES} on unexpected topic {record.topic}")
        try:
            data = base64.b64decode(record.data["data"], validate=True)
        except (KeyError, TypeError, ValueError) as err:
            raise LogFormatError(
                f"{name}: {record.topic} at t={record.t:.9f} s: field 'data' must be base64"
            ) from err
        yield RawRecord(robot=match.group(1), direction=match.group(2), t=record.t, data=data)
