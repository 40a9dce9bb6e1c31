"""The Pioneer 3-DX driver: a sans-I/O core (`DriverCore`) and the threaded shell (`Robot`).

The core takes bytes and time and gives events and bytes to send; it never reads a clock, opens
a port or sleeps, so the same object runs over a serial port (`p3dx.link.Robot`), in lock-step
with an emulated firmware, or under a test that feeds it hand-made bytes::

    core = DriverCore(link="tcp")
    core.start(now)
    out = core.poll(now)                    # bytes to write (SYNC0 …)
    events = core.feed(received, now)       # Connected, State, Lost, CommandTimeout, …
    core.set_velocity(0.3, 0.0, now)
    out = core.poll(now)                    # VEL + RVEL, at once
    wake_at = core.next_deadline()          # call poll(wake_at) if nothing arrives sooner

Connection follows ARIA's ``asyncConnectHandler`` (PROTOCOL.md 2.2): SYNC0/1/2 with a 1 s wait
each, the "robot already open" case (SIPs answer the SYNC: CLOSE 1, re-sync), the no-reply
recovery (CLOSE 1 at every baud, OPEN 1 to dislodge), OPEN 1, CONFIG 1 with or without a reply,
and HOSTBAUD with ARIA's fallback. Two additions: when a serial robot stays silent the core
hunts the other standard bauds, and it treats a 0x33 SIP like a 0x32 one (ARIA only closes on
0x32, so it cannot take over a real ARCOS robot that was left open and moving).

Units: SI at this boundary (m, s, rad); protocol units stay inside. Pose is the axle centre,
integrated from the SIP counters as ARIA does (4.2) and relative to the first SIP, offset by
``initial_pose``.

Baud changes (serial only) are the shell's job: after every `poll` it must first apply
`DriverCore.baud` to the port (draining output before the change) and then write the bytes
`poll` returned. The core never queues bytes ahead of a pending baud change in the same poll.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

from p3dx import protocol as P
from p3dx.params import BUILTIN_SUBTYPES, RobotParams, UnknownRobotError, builtin_params

if TYPE_CHECKING:
    from p3dx.link import Robot

__all__ = [
    "BAUD_CODES",
    "STANDARD_BAUDS",
    "CommandTimeout",
    "ConnectError",
    "ConnectFailed",
    "Closed",
    "Connected",
    "DriverCore",
    "DriverStats",
    "Event",
    "Identity",
    "Limits",
    "Lost",
    "Notice",
    "Packet",
    "Reconnected",
    "Robot",
    "RobotState",
    "SetBaud",
    "SonarReading",
    "State",
]

#: HOSTBAUD codes (PROTOCOL.md 3, #50)
BAUD_CODES: dict[int, int] = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}
STANDARD_BAUDS: tuple[int, ...] = tuple(BAUD_CODES)
# ARIA's order for the "close at every baud" recovery (PROTOCOL.md 2.2).
_SWEEP_BAUDS = (9600, 38400, 115200, 19200, 57600)

# ARIA's radio-modem string, written on serial links before the first SYNC (2.1).
MODEM_STRING = b"WMS2\r"

# A frame left half-way this long is given up (ARIA: 100 ms); SIPs come 100 ms apart, and
# the bytes of one frame follow each other within a few ms even at 9600 baud.
_FLUSH_GAP_S = 0.04

_TWO_PI = 2.0 * math.pi
_DEG = math.pi / 180.0


def _wrap(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle + math.pi) % _TWO_PI - math.pi


class ConnectError(ConnectionError):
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


Phase = Literal[
    "idle", "sync", "close_window", "open_delay", "config", "baud", "connected", "lost",
    "closing", "closed", "failed",
]

# Motion channels, as ARIA's direct motion: translation and rotation are set independently,
# VEL2 sets both. Refreshed every keep-alive period: VEL, RVEL, HEAD, VEL2 (not MOVE).
_Trans = tuple[str, Any] | None
_Rot = tuple[str, int] | None


# ---------------------------------------------------------------------------------------------
# The core


class DriverCore:
    """Sans-I/O Pioneer driver. See the module docstring for the calling pattern.

    Parameters:
        params: robot parameters; None chooses them from the SYNC2 subtype (`builtin_params`).
        link: ``"serial"`` (modem string, baud recovery and switch) or ``"tcp"``.
        baud: the baud the link starts at (serial); the core asks the shell for others.
        initial_pose: (x m, y m, yaw rad) the pose takes at the first SIP.
        command_timeout: seconds without a new velocity after which the core commands zero
            velocity itself; None switches this off.
        switch_to_baud: HOSTBAUD target; None uses ``params.switch_to_baud``, 0 never switches.
        auto_baud: on a silent serial link, try the other standard bauds.
        reconnect: after a `Lost`, keep trying to connect again (in-band, forever).
        sync_timeout_s, config_timeout_s: ARIA's 1 s waits.
        lost_after_cycles: SIP cycles without a SIP that make the link lost (8).
        keepalive_s: refresh period of the setpoints or PULSE (ARIA: 500 ms).
    """

    def __init__(
        self,
        params: RobotParams | None = None,
        *,
        link: Literal["serial", "tcp"] = "serial",
        baud: int = 9600,
        initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        command_timeout: float | None = 0.6,
        switch_to_baud: int | None = None,
        auto_baud: bool = True,
        reconnect: bool = True,
        sync_timeout_s: float = 1.0,
        config_timeout_s: float = 1.0,
        lost_after_cycles: int = 8,
        keepalive_s: float = 0.5,
        close_linger_s: float = 0.05,
    ) -> None:
        if link not in ("serial", "tcp"):
            raise ValueError(f"link: expected 'serial' or 'tcp', got {link!r}")
        if baud not in BAUD_CODES:
            raise ValueError(f"baud: expected one of {', '.join(map(str, STANDARD_BAUDS))}, "
                             f"got {baud!r}")
        if switch_to_baud not in (None, 0) and switch_to_baud not in BAUD_CODES:
            raise ValueError(f"switch_to_baud: expected 0 or one of "
                             f"{', '.join(map(str, STANDARD_BAUDS))}, got {switch_to_baud!r}")
        if command_timeout is not None and not command_timeout > 0:
            raise ValueError(f"command_timeout: expected seconds > 0 or None, "
                             f"got {command_timeout!r}")
        if len(initial_pose) != 3 or not all(math.isfinite(float(v)) for v in initial_pose):
            raise ValueError(f"initial_pose: expected (x_m, y_m, yaw_rad), got {initial_pose!r}")
        self.given_params = params
        self.params: RobotParams | None = params
        self.link = link
        self.serial = link == "serial"
        self.start_baud = baud
        #: the baud the link must run at now (the shell applies it before writing)
        self.baud = baud
        self.command_timeout = command_timeout
        self._switch_to_baud = switch_to_baud
        self.auto_baud = auto_baud
        self.reconnect = reconnect
        self.sync_timeout_s = sync_timeout_s
        self.config_timeout_s = config_timeout_s
        self.lost_after_cycles = lost_after_cycles
        self.keepalive_s = keepalive_s
        self.close_linger_s = close_linger_s

        self.stats = DriverStats()
        self.decoder = P.Decoder("robot")
        self._decoded = P.DecoderStats()  # the counts of the decoders drained before
        self.phase: Phase = "idle"
        self.identity: Identity | None = None
        self.config: P.Config | None = None
        self.limits: Limits | None = None
        #: the latest state (None before the first SIP)
        self.state: RobotState | None = None
        self.failure: str | None = None
        self.was_connected = False

        self._now = 0.0
        self._out = bytearray()
        self._events: list[Event] = []
        self._script: list[tuple[float, str, Any]] = []
        self._deadline = math.inf  # phase timer (sync wait, config wait, baud wait …)

        # handshake
        self._step = 0
        self._attempts = 0
        self._no_reply = 0
        self._answered = False
        self._hunt_index = 0
        self._config_resend_at = math.inf
        self._config_wanted = False
        self._sips_since_open = 0
        self._open_retried = False
        self._baud_wait_from = 0.0
        self._baud_give_up = math.inf
        self._baud_target = 0
        self._baud_from = baud

        # link timing
        self._last_rx = -math.inf
        self._last_sip = -math.inf
        self._last_tx = -math.inf
        self._sent_at: dict[int, float] = {}

        # odometry (raw 15-bit/16-bit values of the last SIP; None = next SIP sets the origin)
        x, y, yaw = (float(v) for v in initial_pose)
        self._pose = (x, y, _wrap(yaw))
        self._last_raw: tuple[int, int, int] | None = None
        self._origin = self._pose
        self._th0 = 0
        self._acc = [0, 0, 0]
        self._heading_period = 4096
        self._sonar_ranges: list[float | None] = []
        self._seq = 0

        # motion
        self._trans: _Trans = None
        self._rot: _Rot = None
        self._last_velocity_at = -math.inf
        self._user_limits: dict[str, float] = {}

    # -- properties ------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.phase == "connected"

    @property
    def closed(self) -> bool:
        return self.phase in ("closed", "failed")

    @property
    def sip_cycle_s(self) -> float:
        if self.config is not None and self.config.sip_cycle:
            return self.config.sip_cycle / 1000.0
        return self.params.sip_cycle_s if self.params is not None else 0.1

    @property
    def switch_to_baud(self) -> int:
        if self._switch_to_baud is not None:
            return self._switch_to_baud
        return self.params.switch_to_baud if self.params is not None else 0

    def counters(self) -> dict[str, int]:
        """Every counter of the core and its decoders, as one flat dict."""
        out = {f.name: getattr(self.stats, f.name) for f in fields(self.stats)}
        d, old = self.decoder.stats, self._decoded
        for f in fields(d):
            name = f.name if f.name != "frames" else "frames_rx"
            out[name] = getattr(d, f.name) + getattr(old, f.name)
        return out

    def _drain(self) -> None:
        """Drop the bytes received so far (a new decoder); keep their counts."""
        d, old = self.decoder.stats, self._decoded
        for f in fields(d):
            setattr(old, f.name, getattr(old, f.name) + getattr(d, f.name))
        self.decoder = P.Decoder("robot")

    # -- driving the core ------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Begin connecting (the port is open). Call `poll` for the first bytes."""
        self._now = now
        if self.phase not in ("idle", "lost", "failed"):
            raise RuntimeError(f"start: the core is {self.phase}")
        self.failure = None
        self._begin_sync(now, fresh=True)

    def restart(self, now: float) -> None:
        """The shell reopened the port after an I/O error: connect again."""
        self._now = now
        if self.phase in ("closing", "closed"):
            return
        self.baud = self.start_baud
        self._begin_sync(now, fresh=True)

    def link_lost(self, now: float, reason: str) -> None:
        """The shell hit a read/write error or EOF. Emits `Lost`; wait for `restart`."""
        self._now = now
        if self.phase in ("closing", "closed", "failed", "lost"):
            if self.phase == "closing":
                self._finish_close(now)
            return
        if self.phase == "connected":
            self._lose(now, reason)
        else:
            # Lost during the handshake: the shell reopens and restarts the handshake.
            self._events.append(Notice(now, f"link error while connecting: {reason}"))
        self.phase = "lost"
        self._script.clear()
        self._deadline = math.inf

    def feed(self, data: bytes, now: float) -> list[Event]:
        """Bytes from the robot. Returns the events they (and any earlier poll) caused."""
        self._now = now
        if data:
            self.stats.bytes_rx += len(data)
            self._last_rx = now
            for packet in self.decoder.feed(data):
                self._on_packet(packet, now)
        return self.take_events()

    def poll(self, now: float) -> bytes:
        """Run the timers due by ``now``; return every byte waiting to be written.

        Events the timers raise wait in the queue: `take_events` (or the next `feed`) gives
        them. Before writing, the shell applies `baud` if it changed.
        """
        self._now = now
        if self.decoder.pending and now >= self._last_rx + _FLUSH_GAP_S:
            # A frame left half-way is broken; flushing also frees the frames hidden behind
            # a false header with a large count.
            for packet in self.decoder.flush():
                self._on_packet(packet, now)
        self._run_script(now)
        if not self._script or self._script[0][0] > now:
            self._run_timers(now)
            self._run_script(now)
        out = bytes(self._out)
        self._out.clear()
        return out

    def take_events(self) -> list[Event]:
        events = self._events
        self._events = []
        return events

    def next_deadline(self) -> float:
        """The time at which `poll` must run next if no bytes arrive (inf: none)."""
        t = self._deadline
        if self._script:
            t = min(t, self._script[0][0])
        if self.decoder.pending:
            t = min(t, self._last_rx + _FLUSH_GAP_S)
        if self.phase == "config":
            t = min(t, self._config_resend_at)
        if self.phase == "connected":
            t = min(t, self._connected_deadline())
        return t

    def close(self, now: float) -> None:
        """Start the shutdown: stop, ENABLE 0, (100 ms) CLOSE 1. `Closed` when done."""
        self._now = now
        if self.phase in ("closing", "closed"):
            return
        self._script.clear()
        self._deadline = math.inf
        if self.phase in ("connected", "config", "baud", "open_delay"):
            self._trans = ("vel", 0)
            self._rot = ("rvel", 0)
            self._send(P.Vel(0), now)
            self._send(P.RVel(0), now)
            self._send(P.Enable(0), now)
            t = now + 0.1
            self._script = [(t, "send", P.Close(1)), (t + self.close_linger_s, "closed", None)]
            self.phase = "closing"
        elif self.phase in ("sync", "close_window"):
            # Synced or half-synced: CLOSE puts the robot back into its wait state.
            self._send(P.Close(1), now)
            self._script = [(now + self.close_linger_s, "closed", None)]
            self.phase = "closing"
        else:
            self._finish_close(now)

    # -- commands --------------------------------------------------------------------------

    # Every command returns False (and counts a dropped command) unless connected.

    def _ready(self, now: float | None) -> float | None:
        if now is not None:
            self._now = now
        if self.phase != "connected":
            self.stats.dropped_commands += 1
            return None
        return self._now

    def enable_motors(self, now: float | None = None) -> bool:
        t = self._ready(now)
        if t is None:
            return False
        self._send(P.Enable(1), t)
        return True

    def disable_motors(self, now: float | None = None) -> bool:
        t = self._ready(now)
        if t is None:
            return False
        self._trans = self._rot = None
        self._send(P.Enable(0), t)
        return True

    def set_velocity(self, v: float, w: float, now: float | None = None) -> bool:
        """Translational ``v`` (m/s) and rotational ``w`` (rad/s) velocity: VEL + RVEL."""
        t = self._ready(now)
        if t is None:
            return False
        lim = self.limits
        assert lim is not None
        vc = self._clamp(v, lim.trans_vel_max_mps)
        wc = self._clamp(w, lim.rot_vel_max_radps)
        if vc != v or wc != w:
            self.stats.clamped += 1
        mm = round(vc * 1000.0)
        dps = round(wc / _DEG)
        self._last_velocity_at = t
        self._set_trans(("vel", mm), t)
        self._set_rot(("rvel", dps), t)
        return True

    def set_wheel_velocities(self, left: float, right: float, now: float | None = None) -> bool:
        """Wheel speeds in m/s: VEL2 in units of ``vel2_divisor`` (20 mm/s)."""
        t = self._ready(now)
        if t is None:
            return False
        assert self.limits is not None and self.params is not None
        vmax = self.limits.trans_vel_max_mps
        div = self.params.vel2_divisor
        # ±127 units: ARIA's +128 wraps to −128 in the (char) cast.
        unit_max = min(127.0, vmax * 1000.0 / div)
        lu = left * 1000.0 / div
        ru = right * 1000.0 / div
        lc = self._clamp(lu, unit_max)
        rc = self._clamp(ru, unit_max)
        if lc != lu or rc != ru:
            self.stats.clamped += 1
        # Round toward zero beyond the limit so that the wheel never exceeds it.
        li = _round_within(lc, unit_max)
        ri = _round_within(rc, unit_max)
        self._last_velocity_at = t
        self._set_vel2(li, ri, t)
        return True

    def stop(self, now: float | None = None) -> bool:
        """Zero velocity (VEL 0 + RVEL 0, as ARIA's stop())."""
        t = self._ready(now)
        if t is None:
            return False
        self._last_velocity_at = t
        self._trans = self._rot = None
        self._set_trans(("vel", 0), t)
        self._set_rot(("rvel", 0), t)
        return True

    def e_stop(self, now: float | None = None) -> bool:
        """E_STOP: stop at the maximum deceleration; the setpoint becomes zero."""
        t = self._ready(now)
        if t is None:
            return False
        self._send(P.EStop(), t)
        self._trans = ("vel", 0)
        self._rot = ("rvel", 0)
        self._sent_at[P.Vel.number] = self._sent_at[P.RVel.number] = t
        return True

    def set_limits(
        self,
        trans_vel_max: float | None = None,
        rot_vel_max: float | None = None,
        trans_accel: float | None = None,
        trans_decel: float | None = None,
        rot_accel: float | None = None,
        rot_decel: float | None = None,
        now: float | None = None,
    ) -> bool:
        """Working limits (m/s, rad/s, m/s², rad/s²), clamped to the robot's Top values:
        SETV, SETRV, SETA ±, SETRA ±. They are sent again after a reconnection."""
        given = {
            "trans_vel_max": trans_vel_max, "rot_vel_max": rot_vel_max,
            "trans_accel": trans_accel, "trans_decel": trans_decel,
            "rot_accel": rot_accel, "rot_decel": rot_decel,
        }
        for key, value in given.items():
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"set_limits {key}: expected a positive number, got {value!r}")
        t = self._ready(now)
        if t is None:
            return False
        self._user_limits.update({k: float(v) for k, v in given.items() if v is not None})
        self._apply_limits(t, {k: v for k, v in given.items() if v is not None})
        return True

    def sonar(self, on: bool, now: float | None = None) -> bool:
        t = self._ready(now)
        if t is None:
            return False
        self._send(P.Sonar(1 if on else 0), t)
        return True

    def reset_odometry(
        self, pose: tuple[float, float, float] = (0.0, 0.0, 0.0), now: float | None = None
    ) -> None:
        """Set the pose to ``pose`` here and now, on the client side as ARIA's moveTo does
        (SETO would make the next SIP jump back by the whole raw distance)."""
        if now is not None:
            self._now = now
        x, y, yaw = (float(v) for v in pose)
        self._pose = (x, y, _wrap(yaw))
        if self._last_raw is not None:
            self._origin = self._pose
            self._th0 = self._last_raw[2]
            self._acc = [0, 0, 0]

    def move(self, d: float, now: float | None = None) -> bool:
        """Translate ``d`` metres (MOVE, mm; ±32.767 m at most, clamped)."""
        t = self._ready(now)
        if t is None:
            return False
        mm = round(d * 1000.0)
        if abs(mm) > 32767:
            self.stats.clamped += 1
            mm = 32767 if mm > 0 else -32767
        self._trans = ("move", mm)
        self._send(P.Move(mm), t)
        return True

    def turn_to(self, yaw: float, now: float | None = None) -> bool:
        """Turn to the heading ``yaw`` (rad) of the driver's frame: HEAD in the robot's frame."""
        t = self._ready(now)
        if t is None:
            return False
        assert self.params is not None
        raw_yaw = yaw - (self._origin[2] - self._th0 * self.params.angle_conv_factor)
        deg = round(_wrap(raw_yaw) / _DEG)
        if deg == -180:
            deg = 180
        self._set_rot(("head", deg), t)
        return True

    def send(self, command: P.Command, now: float | None = None) -> bool:
        """Any protocol command. Motion commands (VEL, RVEL, ROTATE, VEL2, HEAD, MOVE) become
        the setpoint the keep-alive refreshes; no clamping is applied to them."""
        if not isinstance(command, P.Command):
            raise TypeError(f"send: expected a p3dx.protocol command, got {command!r}")
        t = self._ready(now)
        if t is None:
            return False
        if isinstance(command, P.Vel):
            self._last_velocity_at = t
            self._set_trans(("vel", command.value), t, force=True)
        elif isinstance(command, P.RVel | P.Rotate):
            self._last_velocity_at = t
            self._rot = ("rvel", command.value)
            self._send(command, t)
            self._sent_at[P.RVel.number] = t
        elif isinstance(command, P.Vel2):
            self._last_velocity_at = t
            self._set_vel2(command.left, command.right, t, force=True)
        elif isinstance(command, P.Head):
            self._set_rot(("head", command.value), t, force=True)
        elif isinstance(command, P.Move):
            self._trans = ("move", command.value)
            self._send(command, t)
        else:
            if isinstance(command, P.Stop | P.EStop):
                self._trans, self._rot = ("vel", 0), ("rvel", 0)
            elif isinstance(command, P.Enable) and command.value == 0:
                self._trans = self._rot = None
            self._send(command, t)
        return True

    # -- internals: output -----------------------------------------------------------------

    def _send(self, command: P.Command | bytes, now: float) -> None:
        data = command if isinstance(command, bytes) else command.encode()
        self._out += data
        self.stats.bytes_tx += len(data)
        self._last_tx = now
        if not isinstance(command, bytes):
            self.stats.commands_sent += 1
            if not isinstance(command, P.Sync):
                self._sent_at[command.number] = now

    @staticmethod
    def _clamp(value: float, limit: float) -> float:
        if not math.isfinite(value):
            raise ValueError(f"velocity must be a finite number, got {value!r}")
        return max(-limit, min(limit, value))

    def _set_trans(self, trans: tuple[str, Any], now: float, force: bool = False) -> None:
        if force or trans != self._trans:
            self._trans = trans
            self._send(P.Vel(trans[1]), now)

    def _set_rot(self, rot: tuple[str, int], now: float, force: bool = False) -> None:
        if force or rot != self._rot:
            self._rot = rot
            self._send(P.RVel(rot[1]) if rot[0] == "rvel" else P.Head(rot[1]), now)

    def _set_vel2(self, left: int, right: int, now: float, force: bool = False) -> None:
        trans = ("vel2", (left, right))
        if force or trans != self._trans or self._rot is not None:
            self._trans = trans
            self._rot = None
            self._send(P.Vel2(left, right), now)

    def _refresh_commands(self) -> list[P.Command]:
        out: list[P.Command] = []
        trans, rot = self._trans, self._rot
        if trans is not None:
            if trans[0] == "vel":
                out.append(P.Vel(trans[1]))
            elif trans[0] == "vel2":
                out.append(P.Vel2(*trans[1]))
        if rot is not None:
            out.append(P.RVel(rot[1]) if rot[0] == "rvel" else P.Head(rot[1]))
        return out

    def _apply_limits(self, now: float, wanted: dict[str, float]) -> None:
        lim = self.limits
        assert lim is not None
        changes: dict[str, float] = {}
        for key, value in wanted.items():
            if key == "trans_vel_max":
                v = min(value, lim.trans_vel_top_mps)
                changes["trans_vel_max_mps"] = v
                self._send(P.SetV(min(32767, round(v * 1000.0))), now)
            elif key == "rot_vel_max":
                v = min(value, lim.rot_vel_top_radps)
                changes["rot_vel_max_radps"] = v
                self._send(P.SetRV(min(32767, round(v / _DEG))), now)
            elif key in ("trans_accel", "trans_decel"):
                v = min(value, lim.trans_accel_top_mps2)
                changes[f"{key}_mps2"] = v
                mm = max(1, min(32767, round(v * 1000.0)))
                self._send(P.SetA(mm if key == "trans_accel" else -mm), now)
            else:
                v = min(value, lim.rot_accel_top_radps2)
                changes[f"{key}_radps2"] = v
                dps = max(1, min(32767, round(v / _DEG)))
                self._send(P.SetRA(dps if key == "rot_accel" else -dps), now)
            if v < value:
                self.stats.clamped += 1
        self.limits = replace(lim, **changes)

    # -- internals: timers -----------------------------------------------------------------

    def _run_script(self, now: float) -> None:
        script = self._script
        while script and script[0][0] <= now:
            _, kind, arg = script[0]
            if kind == "baud" and self._out:
                # Bytes queued before a baud change go out first, at the old baud: the
                # shell writes them, then calls poll again at once (the deadline is past).
                return
            script.pop(0)
            if kind == "send":
                self._send(arg, now)
            elif kind == "baud":
                self._set_baud(arg, now)
            elif kind == "closed":
                self._finish_close(now)
            else:
                arg(now)

    def _run_timers(self, now: float) -> None:
        phase = self.phase
        if phase == "connected":
            self._connected_timers(now)
            return
        if now < self._deadline and not (phase == "config" and now >= self._config_resend_at):
            return
        if phase == "sync":
            self._sync_timeout(now)
        elif phase == "close_window":
            self._deadline = math.inf
            self._send_sync(now, 0)
        elif phase == "config":
            if now >= self._deadline:
                self._config_timeout(now)
            else:
                self._send(P.ConfigRequest(1), now)
                self._config_resend_at = self._next_config_resend(now)
        elif phase == "baud":
            self._baud_tick(now)

    def _connected_deadline(self) -> float:
        t = self._last_sip + self.lost_after_cycles * self.sip_cycle_s
        refresh = self._refresh_commands()
        if refresh:
            t = min(t, min(self._sent_at.get(c.number, -math.inf) for c in refresh)
                    + self.keepalive_s)
        else:
            t = min(t, self._last_tx + self.keepalive_s)
        if self.command_timeout is not None and self._velocity_nonzero():
            t = min(t, self._last_velocity_at + self.command_timeout)
        return t

    def _velocity_nonzero(self) -> bool:
        trans, rot = self._trans, self._rot
        if trans is not None:
            if trans[0] == "vel" and trans[1] != 0:
                return True
            if trans[0] == "vel2" and trans[1] != (0, 0):
                return True
        return rot is not None and rot[0] == "rvel" and rot[1] != 0

    def _connected_timers(self, now: float) -> None:
        cycle = self.sip_cycle_s
        if now >= self._last_sip + self.lost_after_cycles * cycle:
            self._lose(now, f"no SIP for {self.lost_after_cycles} cycles "
                            f"({self.lost_after_cycles * cycle:.1f} s)")
            self._after_lost(now)
            return
        if (self.command_timeout is not None and self._velocity_nonzero()
                and now >= self._last_velocity_at + self.command_timeout):
            idle = now - self._last_velocity_at
            self.stats.command_timeouts += 1
            self._trans = ("vel", 0)
            self._rot = ("rvel", 0)
            self._send(P.Vel(0), now)
            self._send(P.RVel(0), now)
            self._events.append(CommandTimeout(now, idle))
        refresh = self._refresh_commands()
        if refresh:
            due = [c for c in refresh
                   if now >= self._sent_at.get(c.number, -math.inf) + self.keepalive_s]
            if due:
                # Re-send the whole setpoint together, as ARIA's state reflector does.
                self.stats.refreshes += 1
                for c in refresh:
                    self._send(c, now)
        elif now >= self._last_tx + self.keepalive_s:
            self.stats.pulses += 1
            self._send(P.Pulse(), now)

    # -- internals: handshake --------------------------------------------------------------

    def _begin_sync(self, now: float, fresh: bool) -> None:
        self._script.clear()
        if fresh:
            self._drain()
            self._attempts = 0
            self._no_reply = 0
            self._answered = False
            self._hunt_index = 0
        self.identity = None
        self.config = None
        self._config_wanted = False
        self.phase = "sync"
        if self.serial and fresh:
            self._send(MODEM_STRING, now)
        self._send_sync(now, 0)

    def _send_sync(self, now: float, step: int) -> None:
        self.phase = "sync"
        self._step = step
        if step == 0:
            self._attempts += 1
            self.stats.sync_attempts += 1
        self._send(P.Sync(step), now)
        self._deadline = now + self.sync_timeout_s

    def _sync_timeout(self, now: float) -> None:
        self._no_reply += 1
        self.stats.no_reply += 1
        n = self._no_reply
        others = [b for b in STANDARD_BAUDS if b != self.start_baud]
        hunting = self.serial and self.auto_baud
        limit = 3 + len(others) + 1 if hunting else 6
        if (n >= limit or self._attempts > 50) and not self._reconnecting():
            bauds = f" at {', '.join(map(str, [self.start_baud] + others))} baud" if hunting \
                else ""
            self._fail(now, f"no reply from the robot to SYNC0 after {n} attempts{bauds}")
            return
        if n >= limit:
            # Reconnecting never gives up: start the recovery over.
            self._no_reply = n = 0
            self._answered = False
        if self.serial and n == 2 and not self._answered:
            # ARIA: a robot left open at another baud is closed at every baud.
            self._events.append(Notice(now, "no reply: sending CLOSE 1 at every baud"))
            script: list[tuple[float, str, Any]] = []
            t = now
            for b in _SWEEP_BAUDS:
                script += [(t, "baud", b), (t, "send", P.Close(1))]
                t += 0.003
            script += [(t, "baud", self.baud), (t, "call", self._sync_again)]
            self._script = script
            self._deadline = math.inf
            return
        if hunting and n >= 3 and not self._answered:
            self._hunt_index = (self._hunt_index + 1) % len(STANDARD_BAUDS)
            order = [self.start_baud] + others
            b = order[self._hunt_index % len(order)]
            if b != self.baud:
                self._events.append(Notice(now, f"no reply: trying {b} baud"))
                self._script = [(now, "baud", b), (now, "call", self._sync_again)]
                self._deadline = math.inf
                return
        self._sync_again(now)

    def _sync_again(self, now: float) -> None:
        if self._no_reply > 3:
            # ARIA: "dislodge" a robot that is synced but not open.
            self._send(P.Open(1), now)
        self._send_sync(now, 0)

    def _fail(self, now: float, reason: str) -> None:
        self.phase = "failed"
        self.failure = reason
        self._script.clear()
        self._deadline = math.inf
        self._events.append(ConnectFailed(now, reason))

    def _reconnecting(self) -> bool:
        return self.was_connected and self.reconnect

    def _on_packet(self, packet: Any, now: float) -> None:
        phase = self.phase
        if isinstance(packet, P.Sip):
            if phase in ("connected", "config", "baud", "open_delay", "closing"):
                self._on_sip(packet, now)
                if phase == "baud" and now >= self._baud_wait_from:
                    self._baud_ok(now)
                return
            if phase == "sync":
                # The robot is already open and streaming: close it and sync again.
                self.stats.already_open += 1
                self._answered = True
                self._events.append(Notice(now, "robot already open: sending CLOSE 1"))
                self._send(P.Close(1), now)
                self.phase = "close_window"
                self._deadline = now + 0.2
            elif phase == "close_window":
                self._send(P.Close(1), now)
            return
        if isinstance(packet, P.Unknown) and packet.packet_id in (0xFE, 0xFF):
            # Controller reset notice.
            if phase == "connected":
                self.stats.controller_resets += 1
                self._lose(now, f"controller reset (packet {packet.packet_id:#04x})")
                self._after_lost(now)
            elif phase == "sync":
                self._answered = True
                self._drain()
                self._send_sync(now, 0)
            return
        if phase == "sync":
            self._answered = True
            step = self._step
            if isinstance(packet, P.SyncReply) and packet.packet_id == step and step < 2:
                self._send_sync(now, step + 1)
            elif isinstance(packet, P.Sync2Reply) and step == 2:
                self._on_sync2(packet, now)
            elif isinstance(packet, P.SyncReply) and packet.packet_id < step:
                pass  # a late echo of an earlier step: keep waiting
            else:
                self._send_sync(now, 0)
            return
        if phase == "baud" and now >= self._baud_wait_from:
            self._baud_ok(now)
        if isinstance(packet, P.Config):
            if self._config_wanted and self.params is not None:
                self._config_wanted = False
                self.config = packet
                self.limits = Limits.from_config(packet, self.params)
                if phase == "config":
                    self._after_config(now)
                    return
            if phase == "connected":
                if self.config is packet and self._user_limits:
                    self._apply_limits(now, dict(self._user_limits))
                self.stats.packets += 1
                self._events.append(Packet(now, packet))
            return
        if phase == "connected":
            self.stats.packets += 1
            self._events.append(Packet(now, packet))

    def _on_sync2(self, reply: P.Sync2Reply, now: float) -> None:
        identity = Identity(reply.name, reply.robot_type, reply.subtype.lower())
        self.identity = identity
        params = self.given_params
        if params is None:
            params = _params_for_subtype(identity.subtype)
            if params is None:
                self._send(P.Close(1), now)
                self._fail(now, f"robot {identity.name!r} has unknown subtype "
                                f"{identity.subtype!r} (built-in: {', '.join(BUILTIN_SUBTYPES)});"
                                f" give a params file (YAML or ARIA .p)")
                return
            if params.subtype != identity.subtype:
                self._events.append(Notice(now, f"subtype {identity.subtype!r}: using the "
                                                f"{params.subtype!r} parameters"))
        self.params = params
        self._heading_period = _heading_period(params.angle_conv_factor)
        self._sonar_ranges = [None] * len(params.sonar_poses)
        self.phase = "open_delay"
        self._deadline = math.inf
        # ARIA sleeps one cycle, then OPEN 1 and CONFIG 1.
        t = now + 0.1
        self._script = [(t, "send", P.Open(1)), (t, "call", self._begin_config)]

    def _begin_config(self, now: float) -> None:
        assert self.params is not None
        self.phase = "config"
        self._config_wanted = True
        self.limits = Limits.from_params(self.params)
        self._send(P.ConfigRequest(1), now)
        self._deadline = now + self.config_timeout_s
        self._config_resend_at = self._next_config_resend(now)
        self._last_sip = now  # the loss timer starts at OPEN
        self._sips_since_open = 0
        self._open_retried = False

    def _config_timeout(self, now: float) -> None:
        if self._sips_since_open == 0 and not self._open_retried:
            # Neither CONFIG nor a SIP: the OPEN itself was probably lost on the line.
            self._open_retried = True
            self._events.append(Notice(now, "no SIP and no CONFIG after OPEN: OPEN again"))
            self._send(P.Open(1), now)
            self._send(P.ConfigRequest(1), now)
            self._deadline = now + 0.5
            self._config_resend_at = math.inf
            return
        self._after_config(now)

    def _next_config_resend(self, now: float) -> float:
        # ARIA re-sends CONFIG at most every 200 ms; none in the last few ms of the wait.
        t = now + 0.2
        return t if t < self._deadline - 0.01 else math.inf

    def _after_config(self, now: float) -> None:
        self._config_resend_at = math.inf
        target = self.switch_to_baud
        c = self.config
        if (self.serial and c is not None and c.reset_baud == 2 and target in BAUD_CODES
                and target > self.baud):
            self.phase = "baud"
            self._deadline = math.inf
            self._baud_target = target
            self._baud_from = self.baud
            self._drain()
            self._send(P.HostBaud(BAUD_CODES[target]), now)
            self._baud_wait_from = now + 0.02
            self._script = [
                (now + 0.01, "baud", target),
                (now + 0.02, "send", P.Pulse()),
                (now + 0.02, "call", self._baud_wait),
            ]
            return
        self._connected(now)

    def _baud_wait(self, now: float) -> None:
        self._deadline = now + 0.1
        self._baud_give_up = now + 0.9

    def _baud_tick(self, now: float) -> None:
        if now >= self._baud_give_up:
            self.stats.baud_switch_failures += 1
            self._events.append(Notice(now, f"no packet at {self._baud_target} baud: "
                                            f"staying at {self._baud_from}"))
            self._set_baud(self._baud_from, now)
            self._connected(now)
            return
        self._send(P.Pulse(), now)
        self._deadline = now + 0.1

    def _baud_ok(self, now: float) -> None:
        self.stats.baud_switches += 1
        self._script.clear()
        self._connected(now)

    def _set_baud(self, baud: int, now: float) -> None:
        if baud != self.baud:
            self.baud = baud
            self._drain()
            self._events.append(SetBaud(now, baud))

    def _connected(self, now: float) -> None:
        assert self.params is not None and self.identity is not None
        if self.limits is None:
            self.limits = Limits.from_params(self.params)
        self.phase = "connected"
        self._deadline = math.inf
        self._script.clear()
        self._trans = self._rot = None
        self._last_velocity_at = now
        self._last_sip = max(self._last_sip, now - self.sip_cycle_s)
        if self.config is None:
            # ARIA's config reader asks once more after connecting.
            self._send(P.ConfigRequest(1), now)
        if self._user_limits:
            self._apply_limits(now, dict(self._user_limits))
        kind = Reconnected if self.was_connected else Connected
        if self.was_connected:
            self.stats.reconnects += 1
        else:
            self.stats.connects += 1
        self.was_connected = True
        self._events.append(kind(now, self.identity, self.config, self.params, self.limits,
                                 self.baud))

    def _lose(self, now: float, reason: str) -> None:
        self.stats.lost += 1
        if self.state is not None:
            self.state = replace(self.state, stale=True)
        self._events.append(Lost(now, reason, self.state))
        self._trans = self._rot = None
        self._last_raw = None  # the next SIP re-defines the origin: the pose carries on

    def _after_lost(self, now: float) -> None:
        """In-band loss (no SIPs, controller reset): the robot may still hear us, so stop it
        first; then sync again from the start baud."""
        self._send(P.Vel(0), now)
        self._send(P.RVel(0), now)
        self._send(P.Enable(0), now)
        if not self.reconnect:
            self._fail(now, "link lost")
            return
        self.phase = "lost"
        self._deadline = math.inf
        self._script = [(now, "baud", self.start_baud),
                        (now, "call", lambda t: self._begin_sync(t, fresh=True))]

    def _finish_close(self, now: float) -> None:
        self.phase = "closed"
        self._script.clear()
        self._deadline = math.inf
        self._events.append(Closed(now))

    # -- internals: SIP → state ------------------------------------------------------------

    def _on_sip(self, sip: P.Sip, now: float) -> None:
        params = self.params
        assert params is not None
        self.stats.sips += 1
        self._seq += 1
        self._sips_since_open += 1
        self._last_sip = now
        x15 = sip.xpos & 0x7FFF
        y15 = sip.ypos & 0x7FFF
        th = sip.thpos
        last = self._last_raw
        acc = self._acc
        if last is None:
            self._origin = self._pose
            self._th0 = th
            acc[0] = acc[1] = acc[2] = 0
        else:
            dx = x15 - last[0]
            if dx > 0x1000:
                dx -= 0x8000
            elif dx < -0x1000:
                dx += 0x8000
            dy = y15 - last[1]
            if dy > 0x1000:
                dy -= 0x8000
            elif dy < -0x1000:
                dy += 0x8000
            period = self._heading_period
            dth = (th - last[2] + period // 2) % period - period // 2
            acc[0] += dx
            acc[1] += dy
            acc[2] += dth
        self._last_raw = (x15, y15, th)
        ox, oy, oyaw = self._origin
        dist = params.dist_conv_factor / 1000.0
        ang = params.angle_conv_factor
        rot = oyaw - self._th0 * ang
        c, s = math.cos(rot), math.sin(rot)
        ax, ay = acc[0] * dist, acc[1] * dist
        x = ox + c * ax - s * ay
        y = oy + s * ax + c * ay
        yaw = _wrap(oyaw + acc[2] * ang)
        self._pose = (x, y, yaw)

        vconv = params.vel_conv_factor / 1000.0
        left = sip.l_vel * vconv
        right = sip.r_vel * vconv
        if sip.rotvel is not None:
            w = sip.rotvel * 0.1 * _DEG
        else:
            w = (right - left) * 500.0 * params.diff_conv_factor
        battery = sip.battery_x10 / 10.0 if sip.battery_x10 is not None else sip.battery / 10.0
        readings: tuple[SonarReading, ...] = ()
        if sip.sonar:
            poses = params.sonar_poses
            rconv = params.range_conv_factor / 1000.0
            got = []
            ranges = self._sonar_ranges
            for number, rng in sip.sonar:
                if number >= len(poses):
                    self.stats.unknown_sonar += 1
                    continue
                r = rng * rconv
                ranges[number] = r
                got.append(SonarReading(number, r, *poses[number]))
            readings = tuple(got)
        sb = sip.stall_bumpers
        flags = sip.flags
        self.state = state = RobotState(
            now, self._seq, x, y, yaw, (left + right) * 0.5, w, left, right, battery,
            bool(sb & 0x0001), bool(sb & 0x0100), (sb >> 9) & 0x7F, (sb >> 1) & 0x7F,
            bool(flags & 0x0001), bool(flags & 0x0020), bool(flags & 0x001E),
            sip.packet_id == 0x33, readings, tuple(self._sonar_ranges), flags, sb, sip,
            self.config,
        )
        if self.phase == "connected":
            self._events.append(State(now, state))


def _params_for_subtype(subtype: str) -> RobotParams | None:
    """Built-in parameters of ``subtype``, or of its family for ARIA's accessory variants
    (``p3dx-sh-lms500`` is a ``p3dx-sh`` with a laser: same wheels, same counters)."""
    try:
        return builtin_params(subtype)
    except UnknownRobotError:
        pass
    for family in sorted(BUILTIN_SUBTYPES, key=len, reverse=True):
        if subtype.startswith(family + "-"):
            return builtin_params(family)
    return None


def _round_within(value: float, limit: float) -> int:
    """Round to the nearest integer whose magnitude does not exceed ``limit``."""
    r = round(value)
    if abs(r) > limit:
        r = int(math.copysign(math.floor(limit), value))
    return r


def _heading_period(angle_conv: float) -> int:
    """THPOS units per turn: 4096 on every Pioneer (a .p file's rounded 0.00153 still means
    4096 units); other factors give their own period."""
    units = _TWO_PI / angle_conv
    return 4096 if abs(units - 4096) < 0.01 * 4096 else max(2, round(units))


def __getattr__(name: str) -> Callable[..., Any] | type:
    # The threaded shell lives in p3dx.link (pyserial, threads); import it on first use.
    if name == "Robot":
        from p3dx.link import Robot

        return Robot
    raise AttributeError(f"module 'p3dx.driver' has no attribute {name!r}")
