"""Emulated Pioneer 3-DX robots: a world of firmware cores, served lock-step or on real ports.

Two ways to run the same cores (`p3dx.firmware.Firmware`), with the same bytes:

* Lock-step, virtual clock: ``World.feed(i, data, now)`` gives robot ``i`` the client's bytes and
  returns what comes back at once; ``World.advance(now)`` returns, per robot, what is due by
  ``now`` (SIPs, delayed bytes); ``World.next_deadline()`` says when to call it next. No threads,
  no sockets: a mission runner drives driver cores and this world directly.
* Real time, wall clock: `Server` serves every robot on a TCP port (8101, 8102, … like
  MobileSim) and/or a pseudo-terminal in raw mode behind a symlink, with one thread and a
  selector. Any serial client can open the pty; the emulator reads the line settings the client
  set on it and garbles the bytes both ways while they do not match the firmware's HOST baud,
  like a real UART at the wrong rate (serial links only).

Faults (`Faults`, per robot) act in both directions in both modes: dropped bytes, flipped bits,
latency, a severed link; and in the robot: a SIP pause, wheel slip, eq. (1)'s delta, odometry
and velocity noise, a scaled theta.

Disconnects: a TCP client that goes away without CLOSE leaves the firmware as it was, as when a
serial cable is pulled from a real robot (SIPs keep being produced and are dropped; the watchdog
stops the motion). The next client finds it open, and ARIA's "robot already open" path (CLOSE,
then a new handshake) takes over. One client per robot at a time: a second TCP connection to a
busy robot is closed at once, unless the current client has ended its session with CLOSE or
has been silent for a watchdog period: then the newcomer replaces it (AriaCoda keeps its socket
open after CLOSE and may come back on a new one).
"""

from __future__ import annotations

import contextlib
import heapq
import math
import os
import selectors
import socket
import termios
import time
import tty
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from p3dx.firmware import BAUDS, Firmware, Wall
from p3dx.params import ParamsError, RobotParams, UnknownRobotError, builtin_params, load_params

__all__ = [
    "DEFAULT_TCP_BASE",
    "Endpoint",
    "Faults",
    "Pipe",
    "RobotSpec",
    "Server",
    "World",
    "WorldError",
    "WorldSpec",
    "load_world",
    "serve",
]

DEFAULT_TCP_BASE = 8101

_SPEED_TO_BAUD = {getattr(termios, f"B{b}"): b for b in (*BAUDS, 1200, 2400, 4800, 230400)}
_BAUD_TO_SPEED = {b: s for s, b in _SPEED_TO_BAUD.items()}


class WorldError(ValueError):
    """A bad world file or robot/fault value: says where and what was expected."""


# ------------------------------------------------------------------------------------------
# Faults


def _number(value: object, where: str, lo: float | None = None, hi: float | None = None,
            what: str = "a number") -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise WorldError(f"{where}: expected {what}, got {value!r}")
    v = float(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise WorldError(f"{where}: expected {what}, got {value!r}")
    return v


def _numbers(value: object, n: int, where: str, what: str) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise WorldError(f"{where}: expected {what}, got {value!r}")
    return tuple(_number(v, f"{where}[{k}]") for k, v in enumerate(value))


@dataclass(frozen=True)
class Faults:
    """Faults of one robot. Link faults act on both directions of its link.

    ``drop_p``: probability that a byte is lost; ``flip_p``: that one of its bits flips;
    ``latency_s``: delivery delay each way; ``sever_at_s`` / ``sever_for_s``: the link carries
    nothing from that time on, for that long (None: for good). Robot faults: ``pause`` =
    (start_s, duration_s) without SIPs; ``slip``: fraction of the wheel motion lost (the truth
    moves less than the odometry says); ``delta``: constant (dx, dy, du, dw) of eq. (1);
    ``odom_noise``: relative standard deviation of each wheel's measured distance;
    ``velocity_noise_mps``: noise on the SIP wheel velocities; ``theta_scale``: a factor (or six)
    on the robot's theta, for robustness tests. Times are from the world's start.
    """

    drop_p: float = 0.0
    flip_p: float = 0.0
    latency_s: float = 0.0
    sever_at_s: float | None = None
    sever_for_s: float | None = None
    pause: tuple[float, float] | None = None
    slip: float = 0.0
    delta: tuple[float, float, float, float] | None = None
    odom_noise: float = 0.0
    velocity_noise_mps: float = 0.0
    theta_scale: float | tuple[float, ...] = 1.0

    def __post_init__(self) -> None:
        # Validate whatever way the object was made (from YAML or in code).
        checked = Faults._check(dict((f.name, getattr(self, f.name)) for f in fields(self)),
                                "faults")
        for k, v in checked.items():
            object.__setattr__(self, k, v)

    @property
    def link_faults(self) -> bool:
        return bool(self.drop_p or self.flip_p or self.latency_s or self.sever_at_s is not None)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None, where: str = "faults") -> Faults:
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise WorldError(f"{where}: expected a mapping of fault settings, got {data!r}")
        names = [f.name for f in fields(cls)]
        for key in data:
            if key not in names:
                raise WorldError(f"{where}: unknown fault {key!r} (known: {', '.join(names)})")
        return cls(**cls._check(dict(data), where))

    @staticmethod
    def _check(d: dict[str, Any], where: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in d.items():
            w = f"{where}.{key}"
            if key in ("drop_p", "flip_p"):
                out[key] = _number(value, w, 0.0, 1.0, "a probability in [0, 1]")
            elif key in ("latency_s", "odom_noise", "velocity_noise_mps"):
                out[key] = _number(value, w, 0.0, None, "a number >= 0")
            elif key in ("sever_at_s", "sever_for_s"):
                out[key] = None if value is None else _number(value, w, 0.0, None,
                                                              "a time >= 0 (s) or null")
            elif key == "slip":
                out[key] = _number(value, w, 0.0, 0.99, "a fraction in [0, 0.99]")
            elif key == "pause":
                if value is None:
                    out[key] = None
                else:
                    if isinstance(value, Mapping):
                        value = [value.get("start_s"), value.get("duration_s")]
                    start, dur = _numbers(value, 2, w, "[start_s, duration_s]")
                    if start < 0 or dur < 0:
                        raise WorldError(f"{w}: expected times >= 0, got {value!r}")
                    out[key] = (start, dur)
            elif key == "delta":
                out[key] = None if value is None else _numbers(value, 4, w, "[dx, dy, du, dw]")
            elif key == "theta_scale":
                if isinstance(value, list | tuple):
                    scale = _numbers(value, 6, w, "a factor or six factors")
                    bad = [s for s in scale if s <= 0]
                else:
                    scale = _number(value, w, what="a factor > 0 or six factors")
                    bad = [scale] if scale <= 0 else []
                if bad:
                    raise WorldError(f"{w}: expected factors > 0, got {value!r}")
                out[key] = scale
            else:
                out[key] = value
        return out


# ------------------------------------------------------------------------------------------
# World description


@dataclass(frozen=True)
class RobotSpec:
    """One emulated robot. ``pose`` is the axle centre in the world (x m, y m, yaw rad).

    ``params`` defaults to the built-in parameters of ``subtype``. ``link`` is what the
    firmware reports and emulates in lock-step (``"serial"``: ResetBaud 2, HOSTBAUD, baud
    mismatches garble bytes); a server sets it to the transport the client uses.
    """

    name: str = "robot1"
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    subtype: str = "p3dx-sh"
    params: RobotParams | None = None
    link: str = "tcp"
    faults: Faults = field(default_factory=Faults)
    serial_number: str | None = None
    default_baud: int = 9600
    battery_v: float = 13.0
    bumpers: bool = True

    def robot_params(self) -> RobotParams:
        if self.params is not None:
            return self.params
        try:
            return builtin_params(self.subtype)
        except UnknownRobotError as exc:
            raise WorldError(str(exc)) from None


@dataclass(frozen=True)
class WorldSpec:
    robots: tuple[RobotSpec, ...]
    walls: tuple[Wall, ...] = ()


def default_robots(n: int, poses: Sequence[tuple[float, float, float]] | None = None,
                   **common: Any) -> tuple[RobotSpec, ...]:
    """``n`` robots named robot1… standing in a column one metre apart (or at ``poses``)."""
    if n < 1:
        raise WorldError(f"robots: expected at least 1, got {n}")
    if poses is not None and len(poses) not in (0, n):
        raise WorldError(f"poses: {len(poses)} given for {n} robots")
    return tuple(
        RobotSpec(name=f"robot{i + 1}",
                  pose=tuple(poses[i]) if poses else (0.0, -1.0 * i, 0.0),  # type: ignore[arg-type]
                  serial_number=f"EMU{i + 1:05d}", **common)
        for i in range(n)
    )


_ROBOT_KEYS = ("name", "pose", "subtype", "params", "link", "faults", "serial_number",
               "default_baud", "battery_v", "bumpers")


def _robot_from_yaml(data: object, where: str, index: int, base_dir: Path) -> RobotSpec:
    if not isinstance(data, Mapping):
        raise WorldError(f"{where}: expected a mapping (name, pose, faults…), got {data!r}")
    for key in data:
        if key not in _ROBOT_KEYS:
            raise WorldError(f"{where}: unknown key {key!r} (known: {', '.join(_ROBOT_KEYS)})")
    name = data.get("name", f"robot{index + 1}")
    if not isinstance(name, str) or not name or "\x00" in name:
        raise WorldError(f"{where}.name: expected a non-empty string, got {name!r}")
    pose_raw = data.get("pose", {"x_m": 0.0, "y_m": -1.0 * index, "yaw_deg": 0.0})
    if isinstance(pose_raw, Mapping):
        unknown = set(pose_raw) - {"x_m", "y_m", "yaw_deg"}
        if unknown:
            raise WorldError(f"{where}.pose: unknown keys {sorted(unknown)} "
                             "(expected x_m, y_m, yaw_deg)")
        x = _number(pose_raw.get("x_m", 0.0), f"{where}.pose.x_m")
        y = _number(pose_raw.get("y_m", 0.0), f"{where}.pose.y_m")
        yaw = _number(pose_raw.get("yaw_deg", 0.0), f"{where}.pose.yaw_deg")
    else:
        x, y, yaw = _numbers(pose_raw, 3, f"{where}.pose", "{x_m, y_m, yaw_deg} or [x_m, y_m, "
                             "yaw_deg]")
    subtype = data.get("subtype", "p3dx-sh")
    if not isinstance(subtype, str):
        raise WorldError(f"{where}.subtype: expected a string, got {subtype!r}")
    params = None
    if "params" in data:
        path = data["params"]
        if not isinstance(path, str):
            raise WorldError(f"{where}.params: expected a file path, got {path!r}")
        p = Path(path) if Path(path).is_absolute() else base_dir / path
        try:
            params = load_params(p)
        except ParamsError as exc:
            raise WorldError(f"{where}.params: {exc}") from None
    else:
        try:
            builtin_params(subtype)
        except UnknownRobotError as exc:
            raise WorldError(f"{where}.subtype: {exc}") from None
    link = data.get("link", "tcp")
    if link not in ("tcp", "serial"):
        raise WorldError(f"{where}.link: expected 'tcp' or 'serial', got {link!r}")
    baud = data.get("default_baud", 9600)
    if baud not in BAUDS:
        raise WorldError(f"{where}.default_baud: expected one of {BAUDS}, got {baud!r}")
    battery = _number(data.get("battery_v", 13.0), f"{where}.battery_v", 10.0, 25.5,
                      "a voltage in [10, 25.5]")
    bumpers = data.get("bumpers", True)
    if not isinstance(bumpers, bool):
        raise WorldError(f"{where}.bumpers: expected true or false, got {bumpers!r}")
    serial_number = data.get("serial_number", f"EMU{index + 1:05d}")
    if not isinstance(serial_number, str):
        raise WorldError(f"{where}.serial_number: expected a string, got {serial_number!r}")
    return RobotSpec(
        name=name, pose=(x, y, math.radians(yaw)), subtype=subtype, params=params, link=link,
        faults=Faults.from_mapping(data.get("faults"), f"{where}.faults"),
        serial_number=serial_number, default_baud=baud, battery_v=battery, bumpers=bumpers,
    )


def load_world(path: str | Path) -> WorldSpec:
    """Read a world YAML file::

        walls_m:                     # segments [x1, y1, x2, y2], metres, world frame
          - [-1.0, 2.0, 10.0, 2.0]
        robots:
          - name: leader
            pose: {x_m: 0.0, y_m: 0.0, yaw_deg: 0.0}   # axle centre
            subtype: p3dx-sh          # or params: file.yaml / file.p
            link: serial              # tcp (default) or serial, for lock-step runs
            faults: {drop_p: 0.01, latency_s: 0.02, pause: [5.0, 1.0], slip: 0.05}

    Errors name the file and the field.
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise WorldError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise WorldError(f"{path}: expected UTF-8 text") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise WorldError(f"{path}: not valid YAML: {exc}") from None
    try:
        return world_from_mapping(data, path.parent)
    except WorldError as exc:
        raise WorldError(f"{path}: {exc}") from None


def world_from_mapping(data: object, base_dir: Path = Path(".")) -> WorldSpec:
    if not isinstance(data, Mapping):
        raise WorldError(f"expected a mapping with 'robots' and 'walls_m', got {data!r}")
    unknown = set(data) - {"robots", "walls_m"}
    if unknown:
        raise WorldError(f"unknown keys {sorted(unknown)} (expected robots, walls_m)")
    robots_raw = data.get("robots") or [{}]
    if not isinstance(robots_raw, list):
        raise WorldError(f"robots: expected a list of robots, got {robots_raw!r}")
    robots = tuple(_robot_from_yaml(r, f"robots[{i}]", i, base_dir)
                   for i, r in enumerate(robots_raw))
    names = [r.name for r in robots]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise WorldError(f"robots: names must be unique, repeated: {sorted(dup)}")
    walls_raw = data.get("walls_m") or []
    if not isinstance(walls_raw, list):
        raise WorldError(f"walls_m: expected a list of [x1, y1, x2, y2], got {walls_raw!r}")
    walls = tuple(_numbers(w, 4, f"walls_m[{i}]", "[x1, y1, x2, y2] in metres")
                  for i, w in enumerate(walls_raw))
    return WorldSpec(robots, walls)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------
# Links


class Pipe:
    """One direction of an emulated link: bytes go in at ``now`` and come out at ``now +
    latency``, less what the faults take. ``garble`` marks bytes sent at the wrong baud."""

    def __init__(self, faults: Faults | None = None, *, seed: int = 0) -> None:
        self.faults = faults or Faults()
        self._rng = np.random.default_rng(seed)
        self._queue: deque[tuple[float, bytes]] = deque()
        self.sent = 0
        self.dropped = 0
        self.flipped = 0
        self.garbled = 0
        self.severed = 0

    def send(self, data: bytes, now: float, *, garble: bool = False) -> None:
        if not data:
            return
        f = self.faults
        self.sent += len(data)
        if f.sever_at_s is not None and now >= f.sever_at_s and (
            f.sever_for_s is None or now < f.sever_at_s + f.sever_for_s
        ):
            self.severed += len(data)
            return
        if garble:
            data = self._garble(data)
        if f.drop_p or f.flip_p:
            arr = np.frombuffer(data, dtype=np.uint8).copy()
            if f.flip_p:
                hit = self._rng.random(arr.size) < f.flip_p
                n = int(hit.sum())
                if n:
                    bits = (1 << self._rng.integers(0, 8, n)).astype(np.uint8)
                    arr[hit] ^= bits
                    self.flipped += n
            if f.drop_p:
                keep = self._rng.random(arr.size) >= f.drop_p
                self.dropped += int(arr.size - keep.sum())
                arr = arr[keep]
            data = arr.tobytes()
            if not data:
                return
        self._queue.append((now + f.latency_s, data))

    def _garble(self, data: bytes) -> bytes:
        # A UART at the wrong rate frames garbage: about a third of the bytes lost and the rest
        # random. Random bytes make a valid frame about once in 2**32 tries.
        n = len(data)
        self.garbled += n
        keep = int(self._rng.binomial(n, 2.0 / 3.0))
        return self._rng.integers(0, 256, keep, dtype=np.uint8).tobytes()

    def next_delivery(self) -> float:
        return self._queue[0][0] if self._queue else math.inf

    def pop_due(self, now: float) -> tuple[float, bytes] | None:
        """The oldest chunk if it is due by ``now``."""
        if self._queue and self._queue[0][0] <= now + 1e-9:
            return self._queue.popleft()
        return None

    def receive(self, now: float) -> bytes:
        """Everything due by ``now``."""
        q = self._queue
        if not q:
            return b""
        if len(q) == 1 and q[0][0] <= now + 1e-9:
            return q.popleft()[1]
        out = bytearray()
        while q and q[0][0] <= now + 1e-9:
            out += q.popleft()[1]
        return bytes(out)


BaudSource = int | Callable[[], int | None]


class World:
    """N emulated robots, each a firmware core behind a faulty link (see the module docstring).

    ``robots``: specs, a `WorldSpec` (its walls are used) or a count (`default_robots`).
    ``params`` replaces the built-in parameters of every spec that has none. ``max_step_s``:
    the longest plant integration step (the steps are cut at every input corner anyway).
    """

    def __init__(
        self,
        robots: Sequence[RobotSpec] | WorldSpec | int = 1,
        *,
        walls: Sequence[Wall] = (),
        params: RobotParams | None = None,
        seed: int = 0,
        max_step_s: float = 0.1,
        start_time: float = 0.0,
    ) -> None:
        if isinstance(robots, int):
            specs = default_robots(robots)
        elif isinstance(robots, WorldSpec):
            specs = robots.robots
            walls = tuple(walls) + robots.walls
        else:
            specs = tuple(robots)
        if not specs:
            raise WorldError("robots: expected at least one robot")
        self.specs: tuple[RobotSpec, ...] = specs
        self.walls: tuple[Wall, ...] = tuple(tuple(map(float, w)) for w in walls)  # type: ignore
        self.firmwares: list[Firmware] = []
        self._up: list[Pipe | None] = []
        self._down: list[Pipe | None] = []
        for i, spec in enumerate(specs):
            prm = spec.params or params or spec.robot_params()
            f = spec.faults
            theta = np.asarray(prm.theta, dtype=float) * np.asarray(f.theta_scale, dtype=float)
            self.firmwares.append(Firmware(
                prm, name=spec.name, link=spec.link, start_pose=spec.pose,  # type: ignore[arg-type]
                serial_number=spec.serial_number or f"EMU{i + 1:05d}",
                default_baud=spec.default_baud, battery_v=spec.battery_v, walls=self.walls,
                bumpers=spec.bumpers, theta=tuple(theta.tolist()), slip=f.slip, delta=f.delta,
                odom_noise=f.odom_noise, velocity_noise_mps=f.velocity_noise_mps,
                sip_pause=f.pause, seed=seed * 1000 + i, max_step_s=max_step_s,
                start_time=start_time,
            ))
            # Pipes only where something can happen to the bytes; the rest take a fast path.
            needs = f.link_faults or spec.link == "serial"
            self._up.append(Pipe(f, seed=seed * 1000 + 2 * i + 1) if needs else None)
            self._down.append(Pipe(f, seed=seed * 1000 + 2 * i + 2) if needs else None)
        n = len(specs)
        self._baud: list[BaudSource] = [s.default_baud for s in specs]
        self.baud_emulation = True
        self._deadline = [math.inf] * n
        self._heap: list[tuple[float, int]] = []
        self._now = start_time
        self._empty = [b""] * n
        for i in range(n):
            self._schedule(i)

    # --- lock-step API ---------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.firmwares)

    @property
    def names(self) -> list[str]:
        return [fw.name for fw in self.firmwares]

    def robot(self, i: int) -> Firmware:
        return self.firmwares[i]

    def index(self, name: str) -> int:
        for i, fw in enumerate(self.firmwares):
            if fw.name == name:
                return i
        raise KeyError(f"no robot named {name!r} (robots: {', '.join(self.names)})")

    def set_client_baud(self, i: int, baud: BaudSource) -> None:
        """The baud the client's side of robot ``i``'s serial link is set to (or a function
        that reads it, e.g. from a pty). Bytes cross a serial link intact only when it equals
        the firmware's HOST baud."""
        self._baud[i] = baud
        self._ensure_pipes(i)

    def set_link(self, i: int, link: str) -> None:
        """Which transport robot ``i``'s client uses now (``"tcp"`` or ``"serial"``)."""
        fw = self.firmwares[i]
        if fw.link != link:
            fw.link = link  # type: ignore[assignment]
            if link == "serial":
                self._ensure_pipes(i)

    def _ensure_pipes(self, i: int) -> None:
        if self._up[i] is None:
            f = self.specs[i].faults
            self._up[i] = Pipe(f, seed=7919 * (i + 1))
            self._down[i] = Pipe(f, seed=7927 * (i + 1))

    def _garble(self, i: int) -> bool:
        fw = self.firmwares[i]
        if fw.link != "serial" or not self.baud_emulation:
            return False
        src = self._baud[i]
        baud = src() if callable(src) else src
        return baud is not None and baud != fw.host_baud

    def feed(self, i: int, data: bytes, now: float) -> bytes:
        """Robot ``i`` receives ``data`` sent by its client at ``now``; returns the bytes that
        reach the client by ``now`` (the immediate replies when the link has no latency)."""
        if now > self._now:
            self._now = now
        up = self._up[i]
        fw = self.firmwares[i]
        if up is None:
            out = fw.feed(data, now)
            self._schedule(i)
            return out
        up.send(data, now, garble=self._garble(i))
        out = self._run(i, now)
        self._schedule(i)
        return out

    def advance(self, now: float) -> list[bytes]:
        """Per robot, the bytes due by ``now`` (SIPs and delayed bytes); b"" for most."""
        result = list(self._empty)
        for i, data in self.advance_due(now):
            result[i] = data
        return result

    def advance_due(self, now: float) -> list[tuple[int, bytes]]:
        """Like `advance`, but only the robots that have bytes: ``[(index, bytes), …]``.
        With many robots whose SIPs fall at different times this saves scanning N entries."""
        if now > self._now:
            self._now = now
        heap = self._heap
        if not heap or heap[0][0] > now + 1e-9:
            return []
        deadline = self._deadline
        due = []
        while heap and heap[0][0] <= now + 1e-9:
            t, i = heapq.heappop(heap)
            if t == deadline[i]:
                deadline[i] = math.inf
                due.append(i)
        out = []
        for i in due:
            if self._up[i] is None:
                data = self.firmwares[i].advance(now)
            else:
                data = self._run(i, now)
            self._schedule(i)
            if data:
                out.append((i, data))
        return out

    def next_deadline(self) -> float:
        """The earliest time at which `advance` has something to give."""
        heap = self._heap
        while heap and heap[0][0] != self._deadline[heap[0][1]]:
            heapq.heappop(heap)
        return heap[0][0] if heap else math.inf

    def true_poses(self, now: float | None = None) -> np.ndarray:
        """(N, 3): each robot's axle centre in the world (x m, y m, yaw rad) at ``now``
        (default: as each firmware last left it, without integrating: safe to read from
        another thread while a `Server` runs the world)."""
        return np.array([fw.true_pose(now) for fw in self.firmwares])

    def true_states(self, now: float | None = None) -> np.ndarray:
        """(N, 5): each robot's offset-point state of eq. (1), (x, y, psi, u, w), at ``now``
        (default: as each firmware last left it, as `true_poses`)."""
        return np.array([fw.true_state(now) for fw in self.firmwares])

    def _run(self, i: int, now: float) -> bytes:
        """Deliver robot ``i``'s delayed input and produce its output in time order."""
        fw, up, down = self.firmwares[i], self._up[i], self._down[i]
        assert up is not None and down is not None
        while True:
            t_up = up.next_delivery()
            t_fw = fw.next_deadline()
            if min(t_up, t_fw) > now + 1e-9:
                break
            if t_up <= t_fw:
                chunk = up.pop_due(now)
                assert chunk is not None
                out = fw.feed(chunk[1], chunk[0])
                t = chunk[0]
            else:
                out = fw.advance(t_fw)
                t = t_fw
            if out:
                down.send(out, t, garble=self._garble(i))
        return down.receive(now)

    def _schedule(self, i: int) -> None:
        fw = self.firmwares[i]
        d = fw.next_deadline()
        up, down = self._up[i], self._down[i]
        if up is not None and down is not None:
            d = min(d, up.next_delivery(), down.next_delivery())
        if d != self._deadline[i]:
            self._deadline[i] = d
            if d < math.inf:
                heapq.heappush(self._heap, (d, i))

    def pipes(self, i: int) -> tuple[Pipe | None, Pipe | None]:
        """(client → robot, robot → client) pipes of robot ``i`` (None: ideal fast path)."""
        return self._up[i], self._down[i]


# ------------------------------------------------------------------------------------------
# Real time


@dataclass
class Endpoint:
    """Where robot ``index`` is served."""

    index: int
    name: str
    tcp: tuple[str, int] | None = None
    pty_link: str | None = None
    pty_device: str | None = None

    def describe(self) -> str:
        parts = [f"robot {self.index} {self.name}:"]
        if self.tcp:
            parts.append(f"tcp {self.tcp[0]}:{self.tcp[1]}")
        if self.pty_link:
            parts.append(f"pty {self.pty_link} -> {self.pty_device}")
        return " ".join(parts)


class _Pty:
    def __init__(self, link: str) -> None:
        self.master, self.slave = os.openpty()
        # Raw, 8N1, no echo, 9600 until the client sets its own rate.
        tty.setraw(self.slave)
        attrs = termios.tcgetattr(self.slave)
        attrs[4] = attrs[5] = termios.B9600
        termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self.slave)
        self.link = link
        p = Path(link)
        if p.is_symlink():
            p.unlink()
        elif p.exists():
            self.close_fds()
            raise OSError(f"pty link {link}: a file of that name exists and is not a symlink")
        try:
            os.symlink(self.device, link)
        except OSError:
            self.close_fds()
            raise

    def baud(self) -> int | None:
        try:
            return _SPEED_TO_BAUD.get(termios.tcgetattr(self.master)[4])
        except termios.error:
            return None

    def close_fds(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def close(self) -> None:
        p = Path(self.link)
        with contextlib.suppress(OSError):
            if p.is_symlink() and os.readlink(p) == self.device:
                p.unlink()
        self.close_fds()


class Server:
    """Serve a `World` in real time on TCP ports and/or ptys, from one thread.

    ``tcp_base``: port of the first robot (the others follow); 0 picks free ports; None: no
    TCP. ``pty_prefix``: make a pty per robot with a symlink named ``prefix + index`` (or
    ``prefix.format(i=index, name=name)`` if it has braces); None: no ptys. The world's clock
    is ``clock() - start``. Use as a context manager, or call `close` (removes the links).
    """

    def __init__(
        self,
        world: World,
        *,
        tcp_base: int | None = DEFAULT_TCP_BASE,
        pty_prefix: str | None = None,
        host: str = "127.0.0.1",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if tcp_base is None and pty_prefix is None:
            raise ValueError("serve: give a TCP base port, a pty prefix or both")
        self.world = world
        self._clock = clock
        self._start = clock()
        self._sel = selectors.DefaultSelector()
        self._listeners: list[socket.socket | None] = []
        self._clients: list[socket.socket | None] = [None] * len(world)
        self._last_rx = [0.0] * len(world)  # when each TCP client last sent something
        self._ptys: list[_Pty | None] = []
        self.endpoints: list[Endpoint] = []
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", -1))
        self._stopping = False
        self.dropped_out = 0  # bytes a transport would not take (client not reading)
        try:
            for i, fw in enumerate(world.firmwares):
                ep = Endpoint(i, fw.name)
                if tcp_base is not None:
                    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    try:
                        s.bind((host, 0 if tcp_base == 0 else tcp_base + i))
                    except OSError as exc:
                        s.close()
                        raise OSError(f"robot {i}: cannot listen on {host}:"
                                      f"{tcp_base + i}: {exc.strerror or exc}") from None
                    s.listen(4)
                    s.setblocking(False)
                    self._sel.register(s, selectors.EVENT_READ, ("listen", i))
                    self._listeners.append(s)
                    ep.tcp = (host, s.getsockname()[1])
                else:
                    self._listeners.append(None)
                if pty_prefix is not None:
                    name = (pty_prefix.format(i=i, name=fw.name) if "{" in pty_prefix
                            else f"{pty_prefix}{i}")
                    pty = _Pty(name)
                    self._ptys.append(pty)
                    self._sel.register(pty.master, selectors.EVENT_READ, ("pty", i))
                    world.set_client_baud(i, pty.baud)
                    ep.pty_link, ep.pty_device = pty.link, pty.device
                else:
                    self._ptys.append(None)
                self.endpoints.append(ep)
        except BaseException:
            self.close()
            raise

    def now(self) -> float:
        return self._clock() - self._start

    def stop(self) -> None:
        """Make `serve_forever` return (safe from other threads and signal handlers)."""
        self._stopping = True
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def serve_forever(self) -> None:
        world = self.world
        while not self._stopping:
            now = self.now()
            timeout = min(max(world.next_deadline() - now, 0.0), 0.5)
            for key, _ in self._sel.select(timeout):
                kind, i = key.data
                if kind == "wake":
                    with contextlib.suppress(OSError):
                        os.read(self._wake_r, 512)
                elif kind == "listen":
                    self._accept(i)
                elif kind == "tcp":
                    self._read_tcp(i)
                elif kind == "pty":
                    self._read_pty(i)
            outs = world.advance(self.now())
            for i, data in enumerate(outs):
                if data:
                    self._write(i, data)

    def _accept(self, i: int) -> None:
        listener = self._listeners[i]
        assert listener is not None
        try:
            conn, _ = listener.accept()
        except OSError:
            return
        if self._clients[i] is not None:
            # One client per robot. The newcomer takes over if the current client has no
            # session (it sent CLOSE: AriaCoda keeps its socket open after disconnecting and
            # may reconnect on a new one) or has been silent for a watchdog period; otherwise
            # it is turned away.
            fw = self.world.firmwares[i]
            idle = self.now() - self._last_rx[i] >= fw.params.watchdog_s
            if fw.state == "open" and fw.link == "tcp" and not idle:
                conn.close()
                return
            self._drop_client(i)
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._clients[i] = conn
        self._last_rx[i] = self.now()
        self._sel.register(conn, selectors.EVENT_READ, ("tcp", i))

    def _drop_client(self, i: int) -> None:
        conn = self._clients[i]
        if conn is not None:
            with contextlib.suppress(Exception):
                self._sel.unregister(conn)
            conn.close()
            self._clients[i] = None

    def _read_tcp(self, i: int) -> None:
        conn = self._clients[i]
        if conn is None:
            return
        try:
            data = conn.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop_client(i)  # the firmware keeps its state, like a pulled cable
            return
        self._last_rx[i] = now = self.now()
        self.world.set_link(i, "tcp")
        out = self.world.feed(i, data, now)
        if out:
            self._write(i, out)

    def _read_pty(self, i: int) -> None:
        pty = self._ptys[i]
        assert pty is not None
        try:
            data = os.read(pty.master, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if not data:
            return
        self.world.set_link(i, "serial")
        out = self.world.feed(i, data, self.now())
        if out:
            self._write(i, out)

    def _write(self, i: int, data: bytes) -> None:
        # Output goes to the transport of the robot's current link; nothing waits for a slow
        # reader (a serial line has no flow control here either): what does not fit is dropped.
        if self.world.firmwares[i].link == "tcp":
            conn = self._clients[i]
            if conn is None:
                return
            try:
                n = conn.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self._drop_client(i)
                return
        else:
            pty = self._ptys[i]
            if pty is None:
                return
            try:
                n = os.write(pty.master, data)
            except BlockingIOError:
                n = 0
            except OSError:
                return
        self.dropped_out += len(data) - n

    def close(self) -> None:
        for i in range(len(self._clients)):
            self._drop_client(i)
        for s in self._listeners:
            if s is not None:
                with contextlib.suppress(Exception):
                    self._sel.unregister(s)
                s.close()
        self._listeners = []
        for pty in self._ptys:
            if pty is not None:
                with contextlib.suppress(Exception):
                    self._sel.unregister(pty.master)
                pty.close()
        self._ptys = []
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1
        with contextlib.suppress(Exception):
            self._sel.close()

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(world: World, tcp_base: int | None = DEFAULT_TCP_BASE, pty_prefix: str | None = None,
          **kwargs: Any) -> None:
    """Serve ``world`` until `Server.stop` or KeyboardInterrupt; links are removed on exit."""
    with Server(world, tcp_base=tcp_base, pty_prefix=pty_prefix, **kwargs) as server:
        with contextlib.suppress(KeyboardInterrupt):
            server.serve_forever()
