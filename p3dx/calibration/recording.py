"""Log input: what a fit needs from a run, from bytes and states or from an MCAP log.

`Recording` holds SIP states (arrival time, sequence number, odometry, velocities) and every
command the client *sent*, decoded from the raw bytes with ``p3dx.protocol.Decoder("client")``.
`RecordingBuilder` makes one incrementally (lock-step runs); `recording_from_log` from any MCAP
log the project writes.
"""

from __future__ import annotations

import base64
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from p3dx import protocol as P
from p3dx.calibration.errors import CalibrationError
from p3dx.driver.odometry import Odometry
from p3dx.params import RobotParams, UnknownRobotError, builtin_params

FloatArray = NDArray[np.float64]

#: Log topic of the calibration's phase markers (JSON: seq, name, kind).
MARKER_TOPIC = "/calibrate/segment"


@dataclass(frozen=True)
class Marker:
    """A phase of the run began at SIP ``seq`` (its first command answered that SIP)."""

    seq: int
    name: str
    kind: str  # "recentre", "identify", "validate" or "end"


@dataclass
class Recording:
    """What a calibration needs from a run (see the module docstring). Times are on one clock:
    the log's (wall) or the lock-step's virtual one."""

    robot: str
    t: FloatArray  # SIP arrival times, s
    seq: NDArray[np.int64]
    x: FloatArray
    y: FloatArray
    yaw: FloatArray
    v: FloatArray
    w: FloatArray
    enabled: NDArray[np.bool_]
    commands: list[tuple[float, P.Command]]
    config: P.Config | None = None
    subtype: str | None = None
    markers: list[Marker] = field(default_factory=list)
    source: str = ""

    @property
    def samples(self) -> int:
        return len(self.t)


class RecordingBuilder:
    """Collects a `Recording`: ``tx(t, bytes)`` (what the client wrote), ``rx(t, bytes)``
    (for the CONFIG packet and SYNC2 subtype), ``state(...)`` per SIP, ``marker(...)``."""

    def __init__(self, robot: str, source: str = "", *, states_from_sips: bool = False,
                 params: RobotParams | None = None) -> None:
        self.robot = robot
        self.source = source
        # A log with raw bytes but no decoded states (a lock-step `p3dx run --log`): the
        # states are the SIPs in the received bytes, turned into SI as the driver does.
        self._sip_states = _SipStates(params) if states_from_sips else None
        self._tx = P.Decoder("client")
        self._rx = P.Decoder("robot")
        self.commands: list[tuple[float, P.Command]] = []
        self.rows: list[tuple[float, int, float, float, float, float, float, bool]] = []
        self.markers: list[Marker] = []
        self.config: P.Config | None = None
        self.subtype: str | None = None

    def tx(self, t: float, data: bytes) -> None:
        for cmd in self._tx.feed(data):
            if isinstance(cmd, P.Command):
                self.commands.append((t, cmd))

    def command(self, t: float, cmd: P.Command) -> None:
        self.commands.append((t, cmd))

    def rx(self, t: float, data: bytes) -> None:
        for pkt in self._rx.feed(data):
            if isinstance(pkt, P.Config):
                self.config = pkt
            elif isinstance(pkt, P.Sync2Reply):
                self.subtype = pkt.subtype.lower()
            elif isinstance(pkt, P.Sip) and self._sip_states is not None:
                self.rows.append(self._sip_states.row(t, pkt, self.subtype))

    def state(self, t: float, seq: int, x: float, y: float, yaw: float, v: float, w: float,
              enabled: bool) -> None:
        self.rows.append((t, seq, x, y, yaw, v, w, enabled))

    def marker(self, marker: Marker) -> None:
        self.markers.append(marker)

    def build(self) -> Recording:
        rows = sorted(self.rows, key=lambda r: r[1])
        cols = list(zip(*rows, strict=True)) if rows else [[]] * 8
        cmds = sorted(self.commands, key=lambda c: c[0])
        return Recording(
            self.robot, np.array(cols[0], dtype=float), np.array(cols[1], dtype=np.int64),
            np.array(cols[2], dtype=float), np.array(cols[3], dtype=float),
            np.array(cols[4], dtype=float), np.array(cols[5], dtype=float),
            np.array(cols[6], dtype=float), np.array(cols[7], dtype=bool), cmds, self.config,
            self.subtype, sorted(self.markers, key=lambda m: m.seq), self.source)


class _SipStates:
    """SIPs → state rows (t, seq, x, y, yaw, v, w, motors enabled) with the conversions of
    `p3dx.driver.DriverCore`: the pose by ARIA's odometry from the raw counters, v the mean
    wheel speed, w the SIP's ROTVEL (else from the wheel speeds)."""

    def __init__(self, params: RobotParams | None) -> None:
        self.params = params
        self.odometry = Odometry()
        self.seq = 0

    def row(self, t: float, sip: P.Sip, subtype: str | None
            ) -> tuple[float, int, float, float, float, float, float, bool]:
        if self.params is None:
            try:
                self.params = builtin_params(subtype or "p3dx-sh")
            except UnknownRobotError:
                self.params = builtin_params("p3dx-sh")
        p = self.params
        self.seq += 1
        x, y, yaw = self.odometry.update(sip.xpos, sip.ypos, sip.thpos, p.dist_conv_factor,
                                         p.angle_conv_factor)
        vconv = p.vel_conv_factor / 1000.0
        left, right = sip.l_vel * vconv, sip.r_vel * vconv
        w = (sip.rotvel * 0.1 * math.pi / 180.0 if sip.rotvel is not None
             else (right - left) * 500.0 * p.diff_conv_factor)
        return (t, self.seq, x, y, yaw, (left + right) * 0.5, w, bool(sip.flags & 0x0001))


_STATE_TOPIC = re.compile(r"/([A-Za-z0-9_\-]+)/state")
_COMMAND_TOPIC = re.compile(r"/([A-Za-z0-9_\-]+)/command")
_RAW_TOPIC = re.compile(r"/([A-Za-z0-9_\-]+)/raw/(rx|tx)")
_COMMAND_BY_NAME: dict[str, type[P.Command]] = {
    "VEL": P.Vel, "RVEL": P.RVel, "ROTATE": P.Rotate, "STOP": P.Stop, "E_STOP": P.EStop,
    "ENABLE": P.Enable, "SETA": P.SetA, "SETRA": P.SetRA, "SETV": P.SetV, "SETRV": P.SetRV,
    "CLOSE": P.Close, "VEL2": P.Vel2, "MOVE": P.Move, "HEAD": P.Head, "DHEAD": P.DHead,
    "DCHEAD": P.DCHead, "PULSE": P.Pulse,
}


def recording_from_log(path: str | os.PathLike[str], robot: str | None = None, *,
                       params: RobotParams | None = None) -> Recording:
    """Extract a `Recording` from any MCAP log the project writes: `p3dx.driver.Robot`'s (a
    real-time `p3dx run`, `p3dx daemon`, `p3dx calibrate` on a robot), `p3dx calibrate
    --emulated`'s, or a lock-step `p3dx run --log`'s (raw bytes only).

    States come from ``/<robot>/state``, or where a robot has none, from the SIPs in its
    ``/<robot>/raw/rx`` bytes (converted with ``params``, default the built-in ones of the
    subtype its SYNC2 reply names); commands from the raw ``/<robot>/raw/tx`` bytes decoded
    as the firmware would, or, in a log without raw bytes, from ``/<robot>/command``
    (``{"name", "fields"}`` messages, as `Robot` writes them); the CONFIG packet and subtype
    from ``/<robot>/raw/rx``; phase markers from ``/calibrate/segment``.
    """
    from p3dx.log import RAW_BYTES, LogFormatError, read

    name = os.fspath(path)
    try:
        records = list(read(name))
    except FileNotFoundError:
        raise CalibrationError(f"{name}: no such file") from None
    except LogFormatError as exc:
        raise CalibrationError(str(exc)) from None
    with_states = {m.group(1) for r in records if (m := _STATE_TOPIC.fullmatch(r.topic))}
    with_sips = {m.group(1) for r in records
                 if (m := _RAW_TOPIC.fullmatch(r.topic)) and m.group(2) == "rx"}
    robots = sorted(with_states | with_sips)
    if not robots:
        raise CalibrationError(f"{name}: no robot in the log (neither /<robot>/state messages "
                               "nor /<robot>/raw/rx bytes)")
    if robot is None:
        if len(robots) > 1:
            raise CalibrationError(f"{name}: several robots ({', '.join(robots)}); "
                                   "choose one with --name")
        robot = robots[0]
    elif robot not in robots:
        raise CalibrationError(f"{name}: no robot {robot!r} (robots: {', '.join(robots)})")
    b = RecordingBuilder(robot, source=name, states_from_sips=robot not in with_states,
                         params=params)
    raw_tx = False
    logged_commands: list[tuple[float, P.Command]] = []
    for r in records:
        topic = r.topic
        try:
            if topic == f"/{robot}/state":
                d = r.data
                b.state(r.t, int(d["seq"]), float(d["x"]), float(d["y"]), float(d["yaw"]),
                        float(d["v"]), float(d["w"]), bool(d.get("motors_enabled", True)))
            elif r.schema == RAW_BYTES and (m := _RAW_TOPIC.fullmatch(topic)) \
                    and m.group(1) == robot:
                data = base64.b64decode(r.data["data"], validate=True)
                if m.group(2) == "tx":
                    raw_tx = True
                    b.tx(r.t, data)
                else:
                    b.rx(r.t, data)
            elif topic == f"/{robot}/command":
                cls = _COMMAND_BY_NAME.get(str(r.data.get("name", "")))
                if cls is not None and isinstance(r.data.get("fields"), dict):
                    logged_commands.append((r.t, cls(**r.data["fields"])))
            elif topic == MARKER_TOPIC and r.data.get("robot", robot) == robot:
                d = r.data
                b.marker(Marker(int(d["seq"]), str(d["name"]), str(d["kind"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{name}: bad message on {topic} at t={r.t:.3f} s: "
                                   f"{type(exc).__name__}: {exc}") from None
    if not raw_tx:
        for t, cmd in logged_commands:
            b.command(t, cmd)
    rec = b.build()
    if not rec.commands:
        raise CalibrationError(f"{name}: robot {robot}: no commands in the log (neither "
                               f"/{robot}/raw/tx bytes nor /{robot}/command messages)")
    return rec
