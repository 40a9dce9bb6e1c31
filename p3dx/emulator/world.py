"""Emulated Pioneer 3-DX robots: a world of firmware cores, served lock-step or on real ports.

Two ways to run the same cores (`p3dx.emulator.firmware.Firmware`), with the same bytes:

* Lock-step, virtual clock: ``World.feed(i, data, now)`` gives robot ``i`` the client's bytes and
  returns what comes back at once; ``World.advance(now)`` returns, per robot, what is due by
  ``now`` (SIPs, delayed bytes); ``World.next_deadline()`` says when to call it next. No threads,
  no sockets: a mission runner drives driver cores and this world directly.
* Real time, wall clock: `p3dx.emulator.server.Server` serves the same world on TCP ports
  and pseudo-terminals.

Links (`p3dx.emulator.pacing.Pipe`, one per direction). A serial link runs at the baud in force: the
firmware sends at its HOST baud, the client at the rate it set (a pty's line settings, or what
a lock-step caller says with `World.set_client_baud`), ten bits a byte, so a SIP's bytes leave
over their wire time and a command acts when its last byte has arrived, in lock-step (virtual
time) as in real time. Bytes that arrive at a UART running at another rate than the sender's
come out garbled, so baud hunting and HOSTBAUD are exercised for real. TCP links are not paced
(MobileSim's behaviour) unless ``pace_tcp`` gives a baud.

Faults (`p3dx.emulator.Faults`, per robot) act in both directions in both modes: dropped bytes,
flipped bits, latency, a severed link, a USB adapter's latency timer; and in the robot: a SIP
pause, wheel slip, eq. (1)'s delta, odometry and velocity noise, a scaled theta.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from p3dx.emulator.faults import Faults, WorldError, _number, _numbers
from p3dx.emulator.firmware import BAUDS, Firmware, Wall
from p3dx.emulator.pacing import Pipe, wire_time
from p3dx.params import ParamsError, RobotParams, UnknownRobotError, builtin_params, load_params

__all__ = [
    "Faults",
    "LoopTime",
    "Pipe",
    "RobotSpec",
    "World",
    "WorldError",
    "WorldSpec",
    "load_world",
]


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
    from p3dx.safe_yaml import load_file

    path = Path(path)
    data, _ = load_file(path, WorldError, "world file")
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


BaudSource = int | Callable[[], int | None]


class LoopTime(NamedTuple):
    """One turn of a client's loop as the robot sees it: from the moment a SIP's first byte
    went on the wire to the moment the last byte of the client's next write arrived, and the
    physical floor of that (the SIP's and the write's wire time)."""

    t: float  # when the SIP started
    latency_s: float
    floor_s: float


class World:
    """N emulated robots, each a firmware core behind a faulty link (see the module docstring).

    ``robots``: specs, a `WorldSpec` (its walls are used) or a count (`default_robots`).
    ``params`` replaces the built-in parameters of every spec that has none. ``max_step_s``:
    the longest plant integration step (the steps are cut at every input corner anyway).
    ``pacing``: serial links run at the baud in force (False: bytes cross at once, as before
    links had timing). ``pace_tcp``: TCP links run at this baud too (None: unpaced).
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
        pacing: bool = True,
        pace_tcp: int | None = None,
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
        if pace_tcp is not None and pace_tcp not in BAUDS:
            raise WorldError(f"pace: expected one of {BAUDS}, got {pace_tcp!r}")
        self.specs: tuple[RobotSpec, ...] = specs
        self.walls: tuple[Wall, ...] = tuple(tuple(map(float, w)) for w in walls)  # type: ignore
        self.pacing = pacing
        self.pace_tcp = pace_tcp
        self.firmwares: list[Firmware] = []
        self._up: list[Pipe | None] = []
        self._down: list[Pipe | None] = []
        self._seed = seed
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
            self._up.append(None)
            self._down.append(None)
            # Pipes only where something can happen to the bytes; the rest take a fast path.
            if f.link_faults or spec.link == "serial" or pace_tcp is not None:
                self._ensure_pipes(i)
        n = len(specs)
        self._baud: list[BaudSource] = [s.default_baud for s in specs]
        self.baud_emulation = True
        self._deadline = [math.inf] * n
        self._heap: list[tuple[float, int]] = []
        self._now = start_time
        self._empty = [b""] * n
        #: what the world's time 0 is on the clock of whoever serves it (`Server` sets it)
        self.clock_origin = 0.0
        # The SIP each client has got and not yet answered: (wire start, bytes, baud).
        self._unanswered: list[tuple[float, int, int | None] | None] = [None] * n
        #: per robot, the latest turns of its client's loop (see `LoopTime`)
        self.loop_times: list[deque[LoopTime]] = [deque(maxlen=100_000) for _ in range(n)]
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
        that reads it, e.g. from a pty). Bytes cross a serial link intact only when both ends
        run at the same rate; the client's bytes are paced at this rate."""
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
            to_client, to_robot = f.usb_latency_s
            base = self._seed * 1000 + 2 * i
            self._up[i] = Pipe(f, seed=base + 1, usb_latency_s=to_robot)
            self._down[i] = Pipe(f, seed=base + 2, usb_latency_s=to_client)

    def client_baud(self, i: int) -> int | None:
        src = self._baud[i]
        return src() if callable(src) else src

    def _rates(self, i: int, up: bool) -> tuple[int | None, int | None]:
        """(the sender's baud for the garble check, the rate to pace at) of a write now."""
        fw = self.firmwares[i]
        if fw.link != "serial":
            return None, self.pace_tcp
        baud = self.client_baud(i) if up else fw.host_baud
        if baud is None:
            baud = fw.host_baud
        return baud, baud if self.pacing else None

    def _intact(self, i: int, sent_at: int | None, receiver: int | None) -> bool:
        if sent_at is None or receiver is None or not self.baud_emulation:
            return True
        return self.firmwares[i].link != "serial" or sent_at == receiver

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
            if self._unanswered[i] is not None:
                self._answered(i, now, now, len(data), None)
            return out
        baud, pace = self._rates(i, up=True)
        last = up.send(data, now, baud=baud, pace=pace)
        if last is not None and self._unanswered[i] is not None:
            self._answered(i, now, last, len(data), pace)
        out = self._run(i, now)
        self._schedule(i)
        return out

    def _answered(self, i: int, now: float, last: float, n: int, pace: int | None) -> None:
        start, sip_bytes, sip_pace = self._unanswered[i]  # type: ignore[misc]
        self._unanswered[i] = None
        floor = ((wire_time(sip_bytes, sip_pace) if sip_pace else 0.0)
                 + (wire_time(n, pace) if pace else 0.0))
        self.loop_times[i].append(LoopTime(start, last - start, floor))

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
                t_sip = self.firmwares[i].next_deadline()
                data = self.firmwares[i].advance(now)
                if data:
                    self._unanswered[i] = (t_sip, len(data), None)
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

    def measured_states(self, received: Sequence[float] | None = None) -> np.ndarray:
        """(N, 5): each robot's true offset-point state when the newest SIP its client has
        received was measured. A SIP on the way (its wire time, a USB timer, a latency) reports
        where the robot was when it was sent: errors then compare like with like.
        ``received``: per robot, the world time by which the client had the SIP (a reader on
        another thread may come late, after the next SIP was delivered); default: the newest.
        Safe to read from another thread while a `Server` runs the world."""
        out = []
        for i, (fw, down) in enumerate(zip(self.firmwares, self._down, strict=True)):
            got = down.delivered if down is not None else None
            if got is not None and received is not None and down is not None:
                by = received[i] + 1e-6
                for entry in reversed(down.delivered_log):
                    if entry[2] <= by:
                        got = entry
                        break
            out.append(got[0][0] if got is not None else fw.true_state())
        return np.array(out)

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
                piece = up.pop_due(now)
                assert piece is not None
                data = piece.data
                if not self._intact(i, piece.baud, fw.host_baud):
                    data = up.garble(data)
                out = fw.feed(data, piece.t)
                t = piece.t
                tag = None
            else:
                out = fw.advance(t_fw)
                t = t_fw
                tag = fw.true_state()  # the plant when this SIP was measured
            if out:
                baud, pace = self._rates(i, up=False)
                down.send(out, t, baud=baud, pace=pace,
                          tag=None if tag is None else (tag, len(out), pace))
        return self._receive(i, now)

    def _receive(self, i: int, now: float) -> bytes:
        down = self._down[i]
        assert down is not None
        out = bytearray()
        while (piece := down.pop_due(now)) is not None:
            data = piece.data
            if not self._intact(i, piece.baud, self.client_baud(i)):
                data = down.garble(data)
            out += data
            if piece.tag is not None:
                _, nbytes, pace = piece.tag
                start = piece.wire_start if piece.wire_start is not None else piece.t
                self._unanswered[i] = (start, nbytes, pace)
        return bytes(out)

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

