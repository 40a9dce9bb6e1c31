"""p3dx.log: MCAP round trips, Foxglove message shapes, truncated files, threads, durability."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from p3dx import log
from p3dx.log import LogFormatError, LogRecord, LogWriter, RawRecord, read, read_raw

MCAP_MAGIC = b"\x89MCAP0\r\n"
UNIX_T0 = 1_700_000_000.0  # a Unix time: large seconds stress the float -> ns conversion

# -- the Foxglove message shapes, written here from the Foxglove definitions (not from p3dx.log)

TIME_SHAPE = {"sec": int, "nsec": int}
VECTOR3_SHAPE = {"x": float, "y": float, "z": float}
QUATERNION_SHAPE = {"x": float, "y": float, "z": float, "w": float}
POSE_IN_FRAME_SHAPE = {
    "timestamp": TIME_SHAPE,
    "frame_id": str,
    "pose": {"position": VECTOR3_SHAPE, "orientation": QUATERNION_SHAPE},
}
FRAME_TRANSFORM_SHAPE = {
    "timestamp": TIME_SHAPE,
    "parent_frame_id": str,
    "child_frame_id": str,
    "translation": VECTOR3_SHAPE,
    "rotation": QUATERNION_SHAPE,
}
JSON_SCHEMA_TYPE = {int: "integer", float: "number", str: "string"}


def check_shape(value: Any, shape: Any, where: str = "$") -> None:
    """Raise AssertionError unless ``value`` has exactly the keys and value types of ``shape``."""
    if isinstance(shape, dict):
        assert isinstance(value, dict), f"{where}: expected an object, got {value!r}"
        assert set(value) == set(shape), f"{where}: keys {sorted(value)} != {sorted(shape)}"
        for key, sub in shape.items():
            check_shape(value[key], sub, f"{where}.{key}")
    elif shape is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        assert ok and math.isfinite(value), f"{where}: expected a number, got {value!r}"
    elif shape is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        assert ok and value >= 0, f"{where}: expected an integer >= 0, got {value!r}"
    else:
        assert isinstance(value, shape), f"{where}: expected {shape.__name__}, got {value!r}"


def check_schema_declares(schema: dict[str, Any], shape: Any, where: str = "$") -> None:
    """The JSON schema declares every field of ``shape`` with the matching JSON type."""
    if isinstance(shape, dict):
        assert schema.get("type") == "object", f"{where}: schema type {schema.get('type')}"
        properties = schema.get("properties", {})
        for key, sub in shape.items():
            assert key in properties, f"{where}: schema lacks property {key}"
            check_schema_declares(properties[key], sub, f"{where}.{key}")
    else:
        assert schema.get("type") == JSON_SCHEMA_TYPE[shape], f"{where}: {schema}"


def test_shape_checker_rejects_wrong_messages() -> None:
    good = {"sec": 1, "nsec": 2}
    check_shape(good, TIME_SHAPE)
    for bad in ({"sec": 1}, {"sec": 1, "nsec": 2.5}, {"sec": 1, "nsec": 2, "x": 0}, [1, 2]):
        with pytest.raises(AssertionError):
            check_shape(bad, TIME_SHAPE)
    with pytest.raises(AssertionError):
        check_schema_declares(
            {"type": "object", "properties": {"sec": {"type": "number"}}}, TIME_SHAPE
        )


def schemas_and_channels(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return summary.schemas, summary.channels


# -- round trips -----------------------------------------------------------------------------

robots = st.sampled_from(["r1", "leader", "follower_2", "P3-DX"])
times = st.floats(min_value=0.0, max_value=4e9, allow_nan=False)
raw_records = st.lists(
    st.tuples(robots, st.sampled_from(["rx", "tx"]), times, st.binary(max_size=300)),
    max_size=20,
)


@settings(max_examples=60, deadline=None)
@given(records=raw_records)
def test_raw_bytes_round_trip(records: list[tuple[str, str, float, bytes]]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp, "raw.mcap")
        with LogWriter(path) as writer:
            for robot, direction, t, data in records:
                writer.raw(robot, direction, t, data)
        back = list(read_raw(path))
        assert [(r.robot, r.direction, r.data) for r in back] == [
            (robot, direction, data) for robot, direction, _, data in records
        ]
        for (_, _, t, _), record in zip(records, back, strict=True):
            assert record.t == pytest.approx(t, abs=1e-6)
        # Each raw record is also an ordinary record on its documented topic.
        assert [(r.topic, r.schema) for r in read(path)] == [
            (f"/{robot}/raw/{direction}", "p3dx.RawBytes") for robot, direction, _, _ in records
        ]


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=10,
)
json_objects = st.dictionaries(st.text(max_size=8), json_values, max_size=6)


@settings(max_examples=40, deadline=None)
@given(
    messages=st.lists(
        st.tuples(
            st.sampled_from(
                [("/r1/sip", log.SIP), ("/r1/cmd", log.COMMAND), ("/formation", log.FORMATION)]
            ),
            times,
            json_objects,
        ),
        max_size=12,
    )
)
def test_message_round_trip(messages: list[tuple[tuple[str, str], float, dict[str, Any]]]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp, "msg.mcap")
        with LogWriter(path) as writer:
            for (topic, schema), t, obj in messages:
                writer.message(topic, t, obj, schema)
        back = list(read(path))
        assert [(r.topic, r.schema, r.data) for r in back] == [
            (topic, schema, obj) for (topic, schema), _, obj in messages
        ]
        for (_, t, _), record in zip(messages, back, strict=True):
            assert record.t == pytest.approx(t, abs=1e-6)


def test_numpy_values_are_logged_as_json_numbers(tmp_path: Path) -> None:
    path = tmp_path / "np.mcap"
    with LogWriter(path) as writer:
        writer.message(
            "/formation", 1.0, {"q": np.array([0.5, -1.25]), "k": np.int64(7)}, log.FORMATION
        )
    (record,) = read(path)
    assert record.data == {"q": [0.5, -1.25], "k": 7}


@settings(max_examples=40, deadline=None)
@given(
    t=times,
    x=st.floats(-1e4, 1e4),
    y=st.floats(-1e4, 1e4),
    yaw=st.floats(-math.pi, math.pi),
)
def test_pose_round_trip_as_foxglove_messages(t: float, x: float, y: float, yaw: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp, "pose.mcap")
        with LogWriter(path) as writer:
            writer.pose("r1", t, x, y, yaw)
        pose, tf = read(path)
        assert (pose.topic, pose.schema) == ("/r1/pose", "foxglove.PoseInFrame")
        assert (tf.topic, tf.schema) == ("/tf", "foxglove.FrameTransform")
        check_shape(pose.data, POSE_IN_FRAME_SHAPE)
        check_shape(tf.data, FRAME_TRANSFORM_SHAPE)
        assert pose.data["frame_id"] == "r1/odom"
        assert (tf.data["parent_frame_id"], tf.data["child_frame_id"]) == (
            "r1/odom",
            "r1/base_link",
        )
        for record in (pose, tf):
            stamp = record.data["timestamp"]
            assert stamp["nsec"] < 1_000_000_000
            assert stamp["sec"] + stamp["nsec"] * 1e-9 == pytest.approx(t, abs=1e-6)
            assert record.t == pytest.approx(t, abs=1e-6)
        position, q = pose.data["pose"]["position"], pose.data["pose"]["orientation"]
        assert (position["x"], position["y"], position["z"]) == (x, y, 0.0)
        assert tf.data["translation"] == position and tf.data["rotation"] == q
        assert math.hypot(q["x"], q["y"], q["z"], q["w"]) == pytest.approx(1.0)
        assert (q["x"], q["y"]) == (0.0, 0.0)
        back_yaw = 2.0 * math.atan2(q["z"], q["w"])
        assert math.remainder(back_yaw - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_pose_in_another_frame(tmp_path: Path) -> None:
    path = tmp_path / "frame.mcap"
    with LogWriter(path) as writer:
        writer.pose("r2", 3.0, 1.0, 0.0, 0.0, frame_id="world")
    pose, tf = read(path)
    assert pose.data["frame_id"] == "world"
    assert (tf.data["parent_frame_id"], tf.data["child_frame_id"]) == ("world", "r2/base_link")


def test_schemas_are_real_json_schemas_registered_once(tmp_path: Path) -> None:
    path = tmp_path / "schemas.mcap"
    with LogWriter(path) as writer:
        for k in range(3):
            writer.pose("r1", k, 0.0, 0.0, 0.0)
            writer.pose("r2", k, 0.0, 0.0, 0.0)
            writer.raw("r1", "rx", k, b"x")
            writer.raw("r1", "tx", k, b"y")
            writer.message("/r1/sip", k, {"k": k}, log.SIP)
            writer.message("/r2/sip", k, {"k": k}, log.SIP)
    schemas, channels = schemas_and_channels(path)
    names = sorted(s.name for s in schemas.values())
    assert names == sorted(
        ["foxglove.PoseInFrame", "foxglove.FrameTransform", "p3dx.RawBytes", "p3dx.Sip"]
    )
    topics = sorted(c.topic for c in channels.values())
    expected = ["/r1/pose", "/r1/raw/rx", "/r1/raw/tx", "/r1/sip", "/r2/pose", "/r2/sip", "/tf"]
    assert topics == expected
    assert all(c.message_encoding == "json" for c in channels.values())
    by_name = {s.name: s for s in schemas.values()}
    assert all(s.encoding == "jsonschema" for s in schemas.values())
    check_schema_declares(json.loads(by_name["foxglove.PoseInFrame"].data), POSE_IN_FRAME_SHAPE)
    check_schema_declares(
        json.loads(by_name["foxglove.FrameTransform"].data), FRAME_TRANSFORM_SHAPE
    )
    check_schema_declares(
        json.loads(by_name["p3dx.RawBytes"].data), {"data": str, "direction": str}
    )
    assert json.loads(by_name["p3dx.Sip"].data)["type"] == "object"


# -- bad input ---------------------------------------------------------------------------------


def test_bad_arguments_are_refused_with_clear_errors(tmp_path: Path) -> None:
    with LogWriter(tmp_path / "bad.mcap") as writer:
        with pytest.raises(ValueError, match="direction"):
            writer.raw("r1", "up", 0.0, b"")
        with pytest.raises(ValueError, match="robot name"):
            writer.raw("r/1", "rx", 0.0, b"")
        with pytest.raises(ValueError, match="log time"):
            writer.message("/a", -1.0, {}, log.EVENT)
        with pytest.raises(ValueError, match="log time"):
            writer.pose("r1", math.nan, 0.0, 0.0, 0.0)
        with pytest.raises(ValueError, match="/a"):
            writer.message("/a", 1.0, {"x": math.inf}, log.EVENT)
        with pytest.raises(TypeError, match="/a"):
            writer.message("/a", 1.0, [1, 2], log.EVENT)  # type: ignore[arg-type]
        writer.message("/a", 1.0, {"x": 1}, log.EVENT)
        with pytest.raises(ValueError, match="carries schema p3dx.Event"):
            writer.message("/a", 2.0, {"x": 1}, log.COMMAND)
    # Refused messages left nothing behind; the good one is there.
    assert [(r.topic, r.data) for r in read(tmp_path / "bad.mcap")] == [("/a", {"x": 1})]
    with pytest.raises(ValueError, match="closed"):
        writer.message("/a", 3.0, {}, log.EVENT)


def test_reader_names_the_file_of_bad_input(tmp_path: Path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("hello, not a log\n")
    with pytest.raises(LogFormatError, match="notes.txt.*not an MCAP"):
        list(read(text))
    short = tmp_path / "short.bin"
    short.write_bytes(b"abc")
    with pytest.raises(LogFormatError, match="short.bin"):
        list(read(short))

    from mcap.writer import Writer

    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        schema_id = w.register_schema("pkg/Msg", "ros2msg", b"int32 x")
        channel_id = w.register_channel("/x", "cdr", schema_id)
        w.add_message(channel_id, log_time=1, data=b"\0\0\0\0", publish_time=1)
        w.finish()
    with pytest.raises(LogFormatError, match="foreign.mcap.*/x.*'cdr'"):
        list(read(foreign))


def test_corruption_inside_the_file_is_an_error_not_a_quiet_end(tmp_path: Path) -> None:
    path = tmp_path / "corrupt.mcap"
    with LogWriter(path) as writer:
        for k in range(3):
            writer.message("/a", k, {"payload": "z" * 200, "k": k}, log.EVENT)
            writer.flush()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == 3
    first = summary.chunk_indexes[0]
    data = bytearray(path.read_bytes())
    # Overwrite the middle of the first chunk's compressed payload.
    middle = first.chunk_start_offset + first.chunk_length - first.compressed_size // 2
    data[middle : middle + 4] = b"\xff\xff\xff\xff"
    path.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match="corrupt.mcap"):
        list(read(path))


# -- truncated files ---------------------------------------------------------------------------

CHUNKS = 8
PER_CHUNK = 5


@pytest.fixture(scope="module")
def chunked_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[int], list[int]]:
    """A closed log of CHUNKS chunks; returns its bytes, each chunk's end offset, counters."""
    path = tmp_path_factory.mktemp("trunc") / "full.mcap"
    with LogWriter(path) as writer:
        for c in range(CHUNKS):
            for m in range(PER_CHUNK):
                i = c * PER_CHUNK + m
                writer.message("/counter", 10.0 + 0.01 * i, {"i": i}, log.EVENT)
                if m == 0:
                    writer.raw("r1", "rx", 10.0 + 0.01 * i, bytes([i]) * 7)
            writer.flush()
    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == CHUNKS
    ends = [ci.chunk_start_offset + ci.chunk_length for ci in summary.chunk_indexes]
    assert ends == sorted(ends)
    return data, ends, list(range(CHUNKS * PER_CHUNK))


def counters_in_prefix(data: bytes, cut: int, where: Path) -> list[int]:
    where.write_bytes(data[:cut])
    return [r.data["i"] for r in read(where) if r.topic == "/counter"]


def expected_counters(ends: list[int], cut: int) -> list[int]:
    complete = sum(1 for end in ends if end <= cut)
    return list(range(complete * PER_CHUNK))


def test_truncated_at_every_chunk_boundary(
    chunked_log: tuple[bytes, list[int], list[int]], tmp_path: Path
) -> None:
    data, ends, everything = chunked_log
    where = tmp_path / "cut.mcap"
    assert counters_in_prefix(data, len(data), where) == everything
    for cut in [0, 1, 7, 8, 9, 20] + [e + d for e in ends for d in (-1, 0, 1)]:
        assert counters_in_prefix(data, cut, where) == expected_counters(ends, cut), cut
    # Cut anywhere after the last chunk (message indexes, summary, footer): nothing is lost.
    for cut in range(ends[-1], len(data) + 1, 7):
        assert counters_in_prefix(data, cut, where) == everything


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(fraction=st.floats(0.0, 1.0))
def test_truncated_anywhere_yields_every_complete_chunk(
    chunked_log: tuple[bytes, list[int], list[int]], tmp_path: Path, fraction: float
) -> None:
    data, ends, _ = chunked_log
    cut = round(fraction * len(data))
    where = tmp_path / "cut.mcap"
    assert counters_in_prefix(data, cut, where) == expected_counters(ends, cut)
    raw_robots = [r.data for r in read_raw(where)]
    assert raw_robots == [bytes([c * PER_CHUNK]) * 7 for c in range(sum(e <= cut for e in ends))]


CHILD = r"""
import sys, time
from p3dx.log import LogWriter, EVENT
writer = LogWriter(sys.argv[1])  # default chunk_interval_s
print("ready", flush=True)
i = 0
tick = time.monotonic()
while True:
    t = time.time()
    writer.message("/counter", t, {"i": i}, EVENT)
    sys.stdout.write(f"{i} {t!r}\n")  # one write per line: a kill cannot split it
    sys.stdout.flush()
    i += 1
    tick += 0.01
    time.sleep(max(0.0, tick - time.monotonic()))
"""


def test_sigkilled_writer_loses_at_most_about_a_second(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        time.sleep(2.5)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        # Through the same text stream as the "ready" line: its buffer may already hold the
        # first counters (communicate(timeout=…) would read the raw pipe and lose them).
        out = child.stdout.read() if child.stdout is not None else ""
        child.wait(10)
    assert child.returncode == -signal.SIGKILL
    written = {}
    for line in out.split("\n")[:-1]:  # the text after the last newline may be cut short
        parts = line.split()
        if len(parts) == 2:
            written[int(parts[0])] = float(parts[1])
    last_written = max(written)
    assert last_written > 150  # the child ran for its ~2.5 s

    assert not path.read_bytes().endswith(MCAP_MAGIC)  # really no footer
    records = list(read(path))
    counters = [r.data["i"] for r in records]
    assert counters == list(range(len(counters)))  # in order, no gaps, no duplicates
    times_read = [r.t for r in records]
    assert times_read == sorted(times_read)
    for record in records:
        assert record.t == pytest.approx(written[record.data["i"]], abs=1e-6)
    last_read = counters[-1]
    # 0.5 s chunks: the loss is one chunk interval plus scheduling; the promise is ~1 s.
    assert written[last_written] - written[last_read] <= 1.0
    assert last_written - last_read <= 100


# -- durability without a footer -------------------------------------------------------------


class SteppedClock:
    """A clock the test moves by hand; tells when the flusher thread has looked at it."""

    def __init__(self) -> None:
        self.now = 0.0
        self.seen_by_flusher = threading.Event()

    def __call__(self) -> float:
        if threading.current_thread() is not threading.main_thread():
            self.seen_by_flusher.set()
        return self.now


def test_a_write_closes_a_chunk_older_than_the_interval(tmp_path: Path) -> None:
    path = tmp_path / "stepped.mcap"
    clock = SteppedClock()
    writer = LogWriter(path, chunk_interval_s=10.0, clock=clock)
    try:
        writer.message("/a", 1.0, {"k": 1}, log.EVENT)
        # The flusher has read the clock (at 0) and now sleeps ~10 s of real time.
        assert clock.seen_by_flusher.wait(5.0)
        assert list(read(path)) == []  # still in the open chunk
        clock.now = 5.0
        writer.message("/a", 2.0, {"k": 2}, log.EVENT)
        assert list(read(path)) == []
        clock.now = 10.0
        writer.message("/a", 3.0, {"k": 3}, log.EVENT)
        assert [r.data["k"] for r in read(path)] == [1, 2, 3]  # readable while still open
    finally:
        writer.close()
    assert [r.data["k"] for r in read(path)] == [1, 2, 3]


def test_the_timer_closes_the_chunk_when_no_message_follows(tmp_path: Path) -> None:
    path = tmp_path / "idle.mcap"
    with LogWriter(path, chunk_interval_s=0.05) as writer:
        writer.message("/a", 1.0, {"k": 1}, log.EVENT)
        writer.raw("r1", "tx", 1.0, b"\xfa\xfb")
        seen: list[LogRecord] = []
        deadline = time.monotonic() + 5.0  # normally one or two rounds of 50 ms
        while not seen and time.monotonic() < deadline:
            time.sleep(0.05)
            seen = list(read(path))
        assert [r.topic for r in seen] == ["/a", "/r1/raw/tx"]
        assert list(read_raw(path)) == [RawRecord("r1", "tx", 1.0, b"\xfa\xfb")]


# -- threads and closing ---------------------------------------------------------------------


def test_concurrent_writers_lose_nothing(tmp_path: Path) -> None:
    path = tmp_path / "threads.mcap"
    count = 1500
    start = threading.Barrier(3)

    def produce(writer: LogWriter, name: str) -> None:
        start.wait()
        for i in range(count):
            if name == "driver":
                writer.raw("r1", "rx", 1.0 + i * 1e-3, i.to_bytes(2, "little"))
            elif name == "pose":
                writer.pose("r1", 1.0 + i * 1e-3, i * 0.01, 0.0, 0.0)
            else:
                writer.message("/user", 1.0 + i * 1e-3, {"i": i}, log.COMMAND)

    with LogWriter(path, chunk_interval_s=0.005) as writer:
        threads = [
            threading.Thread(target=produce, args=(writer, name))
            for name in ("driver", "pose", "user")
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()

    records = list(read(path))
    assert [int.from_bytes(r.data, "little") for r in read_raw(path)] == list(range(count))
    assert [r.data["i"] for r in records if r.topic == "/user"] == list(range(count))
    xs = [r.data["pose"]["position"]["x"] for r in records if r.topic == "/r1/pose"]
    assert xs == [i * 0.01 for i in range(count)]
    assert sum(r.topic == "/tf" for r in records) == count
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 4 * count
        assert len(summary.chunk_indexes) > 1
        assert sum(1 for _ in reader.iter_messages()) == 4 * count


def test_context_manager_writes_a_complete_indexed_file(tmp_path: Path) -> None:
    path = tmp_path / "ctx.mcap"
    with LogWriter(path) as writer:
        writer.pose("r1", 2.0, 1.0, 2.0, 0.3)
        writer.message("/events", 1.0, {"event": "start"}, log.MISSION_EVENT)
    assert writer.closed
    writer.close()  # idempotent
    data = path.read_bytes()
    assert data.startswith(MCAP_MAGIC) and data.endswith(MCAP_MAGIC)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert type(reader).__name__ == "SeekingReader"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 3
        # The index orders by log time: the event (t = 1) comes before the pose (t = 2).
        topics = [channel.topic for _, channel, _ in reader.iter_messages(log_time_order=True)]
    assert topics == ["/events", "/r1/pose", "/tf"]


def test_context_manager_closes_the_file_when_the_body_raises(tmp_path: Path) -> None:
    path = tmp_path / "raised.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with LogWriter(path) as writer:
            writer.message("/a", 1.0, {"k": 1}, log.EVENT)
            raise RuntimeError("boom")
    assert path.read_bytes().endswith(MCAP_MAGIC)
    assert [r.data for r in read(path)] == [{"k": 1}]


def test_an_empty_log_is_valid(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    LogWriter(path).close()
    assert list(read(path)) == []
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None


# -- one clock per log (the issue: a real-time run interleaved mission-time records, 0…T s,
#    i.e. 1970, with the driver's wall-clock records on /rN/command, /rN/pose and /tf)


def _mission_log(tmp_path: Path, *extra: str) -> tuple[list[LogRecord], float, float]:
    from p3dx.tools import cli

    path = tmp_path / "run.mcap"
    before = time.time()
    assert cli.main(["run", "exp-line", "--json", "--log", str(path), *extra]) == 0
    return list(read(path)), before, time.time()


def _formation_clock(records: list[LogRecord]) -> np.ndarray:
    """log time - mission time of every /mission/formation record (its clock's offset)."""
    cycles = [r for r in records if r.topic == "/mission/formation"]
    t_s = np.array([r.data["t_s"] for r in cycles])
    assert len(cycles) > 10 and t_s[0] == 0.0 and np.all(np.diff(t_s) > 0)
    return np.array([r.t for r in cycles]) - t_s


def test_a_realtime_run_log_is_on_the_wall_clock_only(tmp_path: Path) -> None:
    records, before, after = _mission_log(tmp_path, "--realtime", "--duration", "2")
    times = np.array([r.t for r in records])
    assert before - 1.0 <= times.min() and times.max() <= after + 1.0, (times.min(), before)
    # the mission time is a field; its offset to the log time is when the mission started
    offset = _formation_clock(records)
    assert before <= offset.min() and offset.max() - offset.min() < 1.0
    # the robots' poses, /tf and commands are the driver's, once each, on that same clock
    topics = {r.topic for r in records}
    assert {"/r1/pose", "/tf", "/r1/command", "/r1/state", "/r1/raw/tx"} <= topics
    commands = [r.data for r in records if r.topic == "/r1/command"]
    assert commands and all("name" in c for c in commands)  # protocol commands, one shape
    sips = sum(r.topic == "/r1/state" for r in records)
    assert sum(r.topic == "/r1/pose" for r in records) == sips
    cycle = next(r.data for r in records if r.topic == "/mission/formation")
    assert len(cycle["uc"]) == len(cycle["wc"]) == 3  # the controller's output is kept


def test_a_lockstep_run_log_is_on_its_virtual_clock(tmp_path: Path) -> None:
    records, _, _ = _mission_log(tmp_path, "--duration", "3")
    times = np.array([r.t for r in records])
    assert times.min() == 0.0 and times.max() < 5.0  # from 0 at the start of the run
    offset = _formation_clock(records)
    # the mission's first step follows the handshake; after it, one clock for both
    assert 0.0 < offset.min() < 2.0 and offset.max() - offset.min() < 1e-6
    # the robots record themselves as in real time (one shape per topic): a pose per state,
    # at the SIP's time, and the protocol commands sent
    pose_times = [r.t for r in records if r.topic == "/r2/pose"]
    state_times = [r.t for r in records if r.topic == "/r2/state"]
    assert len(pose_times) > 20 and pose_times == state_times
    commands = [r.data for r in records if r.topic == "/r2/command"]
    assert commands and all("name" in c and "fields" in c for c in commands)
    assert {"/r2/raw/rx", "/r2/raw/tx", "/r2/sip", "/tf"} <= {r.topic for r in records}


def test_close_returns_when_an_interrupted_write_left_the_lock_held(tmp_path: Path) -> None:
    """A Ctrl-C between a write's lock acquisition and its ``with`` block leaves the writer's
    reentrant lock held by the main thread: close() must still finish the file and return
    (it used to wait for the flusher thread, blocked on that lock, forever)."""
    import threading

    from p3dx.log import LogWriter, read

    w = LogWriter(tmp_path / "x.mcap")
    w.message("/a", 1.0, {"v": 1}, "p3dx.Event")
    done = threading.Event()

    def interrupted_then_closed() -> None:
        w._cond.acquire()  # what the interrupted ``with self._cond:`` leaves behind
        w.close()
        done.set()

    t = threading.Thread(target=interrupted_then_closed, daemon=True)
    t.start()
    assert done.wait(30.0), "close() hung"
    assert [r.data for r in read(tmp_path / "x.mcap")] == [{"v": 1}]


# ---------------------------------------------------------------------------------------------
# A log for weeks of uptime: files rotated by size and age, the oldest deleted


def _rotating_writes(log, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        log.message("/r1/event", float(i), {"i": i, "pad": "x" * 200}, "p3dx.Event")
        log.flush()  # a chunk per message: what a long run's half-second chunks add up to


def test_a_rotating_log_starts_new_files_by_size_and_keeps_the_newest(tmp_path: Path) -> None:
    from p3dx.log import read
    from p3dx.log.rotating import RotatingLog, Rotation

    old = tmp_path / "r1-old.mcap"  # a file of an earlier run the template also names
    old.write_bytes(b"")
    os.utime(old, (1.0, 1.0))
    log = RotatingLog(str(tmp_path / "r1-{time}.mcap"), "r1",
                      Rotation(max_bytes=8_000, max_age_s=1e9, keep=3))
    _rotating_writes(log, 400)
    log.close()
    files = sorted(tmp_path.glob("r1-*.mcap"), key=os.path.getmtime)
    assert len(files) == 3 and old not in files, files
    got = [[r.data["i"] for r in read(f)] for f in files]  # every file a whole MCAP
    assert all(got) and got[-1][-1] == 399
    flat = [i for part in got for i in part]
    assert flat == list(range(flat[0], 400))  # the newest messages, none lost between files
    assert log._count > 3  # it did start more files than it kept


def test_a_rotating_log_starts_a_new_file_by_age(tmp_path: Path) -> None:
    from p3dx.log.rotating import RotatingLog, Rotation

    now = [1_000_000.0]
    log = RotatingLog(str(tmp_path / "r2.mcap"), "r2",
                      Rotation(max_bytes=10**9, max_age_s=3600, keep=0), clock=lambda: now[0])
    for _ in range(5):
        _rotating_writes(log, 3)
        now[0] += 3601
    log.close()
    assert [Path(p).name for p in log.files] == [
        "r2.mcap", "r2-1.mcap", "r2-2.mcap", "r2-3.mcap", "r2-4.mcap"]


def test_a_rotating_logs_memory_stays_flat_where_one_file_grows(tmp_path: Path) -> None:
    """One MCAP file keeps every chunk's index in memory until it is finished: a daemon's
    grew 6.4 MB an hour. Rotated, the memory stays that of one file's index."""
    import tracemalloc

    from p3dx.log import LogWriter
    from p3dx.log.rotating import RotatingLog, Rotation

    def growth(log) -> int:
        _rotating_writes(log, 300)
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            _rotating_writes(log, 1500, start=300)
            return tracemalloc.get_traced_memory()[0] - before
        finally:
            tracemalloc.stop()
            log.close()

    single = growth(LogWriter(tmp_path / "one.mcap"))
    rotated = growth(RotatingLog(str(tmp_path / "rot-{time}.mcap"), "r1",
                                 Rotation(max_bytes=30_000, max_age_s=1e9, keep=2)))
    assert single > 150_000, single  # the index of 1500 chunks, kept
    assert rotated < single / 4, (rotated, single)


def test_a_restarted_rotating_log_keeps_the_earlier_file(tmp_path: Path) -> None:
    """A daemon restarted (systemd) with a template without {time} must not overwrite the log
    of its previous run: the new run starts the next free name."""
    from p3dx.log import read
    from p3dx.log.rotating import RotatingLog, Rotation

    for run in range(3):
        log = RotatingLog(str(tmp_path / "r1.mcap"), "r1", Rotation(keep=0))
        _rotating_writes(log, 2, start=10 * run)
        log.close()
    names = sorted(p.name for p in tmp_path.glob("r1*.mcap"))
    assert names == ["r1-1.mcap", "r1-2.mcap", "r1.mcap"]
    assert [r.data["i"] for r in read(tmp_path / "r1.mcap")] == [0, 1]
