"""The driver's public types: robot state, limits in force, events and counters.

Kept apart from the core (`p3dx.driver`) so that programs, logs and the fleet can name a
`RobotState` or an event without the handshake and timer machinery.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

from p3dx import protocol as P
from p3dx.errors import RobotConnectionError
from p3dx.params import RobotParams

_DEG = math.pi / 180.0

#: HOSTBAUD codes (PROTOCOL.md 3, #50)
BAUD_CODES: dict[int, int] = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}
STANDARD_BAUDS: tuple[int, ...] = tuple(BAUD_CODES)


class ConnectError(RobotConnectionError):
    """The robot could not be connected; the message says why (no reply, port busy, …)."""


# ---------------------------------------------------------------------------------------------
# State and events


class Identity(NamedTuple):
    """The SYNC2 reply: robot name, type and (lowercased) subtype."""

    name: str
    robot_type: str
    subtype: str


@dataclass(frozen=True, slots=True)
class SonarReading:
    """One sonar echo: the sonar's number, its range and its pose in the robot frame."""

    number: int
    range_m: float
    x_m: float
    y_m: float
    th_rad: float


@dataclass(frozen=True, slots=True)
class RobotState:
    """One SIP turned into robot state, SI units.

    ``t`` is the arrival time (the clock the core was given: monotonic in `Robot`), ``seq``
    counts SIPs since the core was made. Pose is the axle centre in the odometry frame: it
    starts at the initial pose (0, 0, 0 unless given) at the first SIP and keeps going across
    reconnections, as ARIA's does. ``sonar`` holds the readings that came in this SIP,
    ``sonar_ranges`` the latest range of every sonar (None before its first echo).
    ``stale`` is set on the last state once the link is lost.
    """

    t: float
    seq: int
    x: float
    y: float
    yaw: float
    v: float
    w: float
    left: float
    right: float
    battery_v: float
    stall_left: bool
    stall_right: bool
    front_bumpers: int
    rear_bumpers: int
    motors_enabled: bool
    estop: bool
    sonar_enabled: bool
    moving: bool
    sonar: tuple[SonarReading, ...]
    sonar_ranges: tuple[float | None, ...]
    flags: int
    stall_bumpers: int
    sip: P.Sip = field(repr=False)
    config: P.Config | None = field(default=None, repr=False)
    stale: bool = False

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.yaw)

    @property
    def stalled(self) -> bool:
        return self.stall_left or self.stall_right


@dataclass(frozen=True, slots=True)
class Limits:
    """Velocity and acceleration limits in force (SI).

    Commands are clamped to the working maxima (``trans_vel_max_mps``, ``rot_vel_max_radps``);
    `DriverCore.set_limits` may raise them up to the absolute ``*_top`` values. From the CONFIG
    packet when it came (PROTOCOL.md 2.2 step 5), else from the parameters.
    """

    trans_vel_max_mps: float
    rot_vel_max_radps: float
    trans_vel_top_mps: float
    rot_vel_top_radps: float
    trans_accel_mps2: float
    trans_decel_mps2: float
    rot_accel_radps2: float
    rot_decel_radps2: float
    trans_accel_top_mps2: float
    rot_accel_top_radps2: float
    #: "config" (the robot's CONFIG packet) or "params" (no CONFIG reply)
    source: str

    def ramps_at_top(self) -> dict[str, float]:
        """`DriverCore.set_limits` arguments that open the firmware's acceleration ramps to
        their Top values: what eq. (23) and the calibration assume (a command acts at once)."""
        return {"trans_accel": self.trans_accel_top_mps2, "trans_decel": self.trans_accel_top_mps2,
                "rot_accel": self.rot_accel_top_radps2, "rot_decel": self.rot_accel_top_radps2}

    @classmethod
    def from_params(cls, p: RobotParams) -> Limits:
        """ARIA without a CONFIG reply: absolute maxima from the params file (MaxVelocity,
        MaxRVelocity), accel ceilings 1 m/s² and 100 °/s²; working values from the params."""
        trans_top = p.max_velocity_mps
        rot_top = p.max_rot_velocity_radps
        acc_top = 1.0
        racc_top = 100.0 * _DEG
        return cls(
            trans_vel_max_mps=min(p.trans_vel_max_mps, trans_top),
            rot_vel_max_radps=min(p.rot_vel_max_radps, rot_top),
            trans_vel_top_mps=trans_top,
            rot_vel_top_radps=rot_top,
            trans_accel_mps2=min(p.trans_accel_mps2, acc_top),
            trans_decel_mps2=min(p.trans_decel_mps2, acc_top),
            rot_accel_radps2=min(p.rot_accel_radps2, racc_top),
            rot_decel_radps2=min(p.rot_decel_radps2, racc_top),
            trans_accel_top_mps2=acc_top,
            rot_accel_top_radps2=racc_top,
            source="params",
        )

    @classmethod
    def from_config(cls, c: P.Config, p: RobotParams) -> Limits:
        """From the robot's FLASH values; a zero or missing field falls back to the params."""

        def mm(value: int | None, fallback: float) -> float:
            return value / 1000.0 if value else fallback

        def deg(value: int | None, fallback: float) -> float:
            return value * _DEG if value else fallback

        trans_top = mm(c.trans_vel_top, p.trans_vel_top_mps)
        rot_top = deg(c.rot_vel_top, p.rot_vel_top_radps)
        acc_top = mm(c.trans_accel_top, p.trans_accel_top_mps2)
        racc_top = deg(c.rot_accel_top, p.rot_accel_top_radps2)
        return cls(
            trans_vel_max_mps=min(mm(c.trans_vel_max, p.trans_vel_max_mps), trans_top),
            rot_vel_max_radps=min(deg(c.rot_vel_max, p.rot_vel_max_radps), rot_top),
            trans_vel_top_mps=trans_top,
            rot_vel_top_radps=rot_top,
            trans_accel_mps2=min(mm(c.trans_accel, p.trans_accel_mps2), acc_top),
            trans_decel_mps2=min(mm(c.trans_decel, p.trans_decel_mps2), acc_top),
            rot_accel_radps2=min(deg(c.rot_accel, p.rot_accel_radps2), racc_top),
            rot_decel_radps2=min(deg(c.rot_decel, p.rot_decel_radps2), racc_top),
            trans_accel_top_mps2=acc_top,
            rot_accel_top_radps2=racc_top,
            source="config",
        )


@dataclass(frozen=True, slots=True)
class Event:
    """Base of the driver's events; ``t`` is the time the core was given when it happened."""

    t: float


@dataclass(frozen=True, slots=True)
class Connected(Event):
    """The handshake finished: identity, CONFIG packet (None if the robot sent none), the
    parameters chosen, the limits in force and the baud the link runs at."""

    identity: Identity
    config: P.Config | None
    params: RobotParams
    limits: Limits
    baud: int


@dataclass(frozen=True, slots=True)
class Reconnected(Connected):
    """Connected again after a `Lost`. Motors are off until the program enables them."""


@dataclass(frozen=True, slots=True)
class ConnectFailed(Event):
    reason: str


@dataclass(frozen=True, slots=True)
class State(Event):
    """A fresh SIP, as robot state."""

    state: RobotState


@dataclass(frozen=True, slots=True)
class Lost(Event):
    """The link is lost (``reason``); ``state`` is the last state, marked stale."""

    reason: str
    state: RobotState | None


@dataclass(frozen=True, slots=True)
class CommandTimeout(Event):
    """The program gave no velocity for ``idle_s``: the driver commanded zero velocity."""

    idle_s: float


@dataclass(frozen=True, slots=True)
class SetBaud(Event):
    """The link must run at ``baud`` from now on (the core's ``baud`` already says so)."""

    baud: int


@dataclass(frozen=True, slots=True)
class Packet(Event):
    """A robot packet other than a SIP (late CONFIG, ENCODER, SIMSTAT, unknown IDs)."""

    packet: Any


@dataclass(frozen=True, slots=True)
class Notice(Event):
    """Something worth a log line (robot already open, baud hunt, clamping started …)."""

    message: str


@dataclass(frozen=True, slots=True)
class Closed(Event):
    """The shutdown sequence (stop, ENABLE 0, CLOSE 1) is done; the port may be closed."""


@dataclass
class DriverStats:
    """Counters of one core (the decoder's are merged in by `DriverCore.counters`)."""

    sips: int = 0
    packets: int = 0
    bytes_rx: int = 0
    bytes_tx: int = 0
    commands_sent: int = 0
    pulses: int = 0
    refreshes: int = 0
    command_timeouts: int = 0
    clamped: int = 0
    dropped_commands: int = 0
    connects: int = 0
    lost: int = 0
    reconnects: int = 0
    sync_attempts: int = 0
    no_reply: int = 0
    already_open: int = 0
    baud_switches: int = 0
    baud_switch_failures: int = 0
    unknown_sonar: int = 0
    controller_resets: int = 0
    #: SIPs dropped as physically impossible (false frames, `p3dx.driver.sip_check`)
    implausible_sips: int = 0


Phase = Literal[
    "idle", "sync", "close_window", "open_delay", "config", "baud", "connected", "lost",
    "closing", "closed", "failed",
]


def describe(ev: Event) -> str:
    """One line saying what an event is, for logs and terminals."""
    if isinstance(ev, Reconnected | Connected):
        kind = "reconnected" if isinstance(ev, Reconnected) else "connected"
        cfg = "" if ev.config is not None else ", no CONFIG reply"
        return (f"{kind} to {ev.identity.name} ({ev.identity.robot_type} {ev.identity.subtype})"
                f" at {ev.baud} baud{cfg}")
    if isinstance(ev, Lost):
        return f"link lost: {ev.reason}"
    if isinstance(ev, CommandTimeout):
        return (f"no velocity command for {ev.idle_s:.2f} s: commanded zero velocity "
                f"(command timeout)")
    if isinstance(ev, ConnectFailed):
        return f"connect failed: {ev.reason}"
    if isinstance(ev, SetBaud):
        return f"link baud now {ev.baud}"
    if isinstance(ev, Notice):
        return ev.message
    return type(ev).__name__
