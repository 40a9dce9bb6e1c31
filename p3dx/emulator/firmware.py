"""The ARCOS firmware of one Pioneer 3-DX, with its plant, as a sans-I/O core.

``feed(bytes, now) -> bytes`` takes what the client sent and returns the replies;
``advance(now) -> bytes`` returns the SIPs (and streamed packets) due by ``now``;
``next_deadline()`` says when the next one is due. Nothing here reads a clock or a port.

What a client sees (PROTOCOL.md 2.3, 4, 7, 8):

* Handshake: waiting for SYNC0 → SYNC1 → SYNC2 (``state`` ``"wait"``), then ``"synced"``, then
  ``"open"`` after OPEN. Stray bytes (``WMS2\\r``) are skipped by the decoder; an out-of-order SYNC
  restarts at SYNC0 as ARCOS does (a SYNC0 is answered in any handshake state, so a client that
  lost a reply simply starts over). CLOSE, with or without argument, stops the SIPs, disables
  the motors, restores the FLASH defaults and the default HOST baud, and returns to waiting.
* Motion: VEL/RVEL (and VEL2, ROTATE, STOP, E_STOP, the MOVE and HEAD loops) set targets; the
  firmware shapes its setpoints toward them at its acceleration (speed magnitude growing) and
  deceleration (shrinking) limits and clamps them to its working maximum velocities. The shaped
  setpoints are the inputs ``(uc, wc)`` of the paper's eq. (1); the plant turns them into motion.
  Shaping is continuous in time (piecewise linear), and the plant is integrated exactly across
  every corner of it (see *Integration*).
* Watchdog: with no command at all for ``Watchdog`` ms the targets drop to zero (the robot
  decelerates to a stop); the stored setpoints come back with the next command.
* SIP every ``SipCycle``: 0x33 while moving, 0x32 stopped, 15-bit XPOS/YPOS, 4096-unit THPOS, wheel
  velocities from DiffConvFactor, ROTVEL in 0.1 °/s, a slowly draining battery, stall and
  bumper bits, FLAGS, sonar readings fired since the last SIP, and the ARCOS tail.

Poses. The plant state is the paper's offset point ``(x, y, psi, u, w)`` in the world frame. The
odometry a SIP reports and the "truth" are both of the axle centre. Odometry starts at 0, 0, 0
(power-on) and is the truth seen from the start pose, unless slip or odometry noise is set:
slip moves the truth but not the wheels, noise perturbs what the encoders count.

Integration. The plant is integrated lazily, only when the firmware needs a state (a SIP, a
command, a true-pose query), by classical RK4 in steps of at most ``max_step_s`` (0.1 s), and
every step is cut at the corners of the shaped setpoints (start and end of a ramp, zero
crossing), at the watchdog expiry and at the 10 ms servo ticks of the position loops. Within a
step the inputs are linear in time, which RK4 integrates to its full order: 60 s of driving
with a new command every cycle stays within 0.002 mm of a 1 ms integration (``p3dx bench
emulator``). The step function is the arithmetic of :func:`p3dx.control.model.step` written for
one robot in plain floats (tests check that both agree): a numpy step costs about 140 µs even
for 3 robots, so a world batched into one (N, 5) array stepped every 10 ms could not run 3
robots faster than about 70× real time, and the cuts at each robot's own corners could not be
shared.
"""

from __future__ import annotations

import math
import random
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from p3dx import protocol as P
from p3dx.params import RobotParams

__all__ = [
    "BAUDS",
    "Firmware",
    "FirmwareStats",
    "Wall",
    "baud_code",
]

#: HOSTBAUD codes 0..4 (PROTOCOL.md 3, #50).
BAUDS: tuple[int, ...] = (9600, 19200, 38400, 57600, 115200)

Link = Literal["tcp", "serial"]
Wall = tuple[float, float, float, float]  # x1, y1, x2, y2 in metres, world frame

TWO_PI = 2.0 * math.pi
HEADING_UNITS = 4096  # ARCOS THPOS units per turn
SERVO_PERIOD_S = 0.01  # the position loops (MOVE, HEAD) update their velocity target this often
SONAR_HALF_BEAM_RAD = math.radians(15.0)  # Polaroid 6500 transducer, about 30° full beam
EPS_T = 1e-9  # seconds: times closer than this are the same instant

# FLASH values the params do not carry (typical P3-DX ARCOS values).
_TICKS_MM = 128
_REV_COUNT = 16570
_PWM_MAX = 1000
_FIRMWARE_VERSION = "2.8"
_IDLE_DRAIN_V_PER_S = 0.1 / 3600.0  # electronics: 0.1 V an hour
_DRIVE_DRAIN_V_PER_M = 0.3 / 1000.0  # motors: 0.3 V a kilometre
_MIN_BATTERY_V = 10.0


_UNITS_PER_RAD = HEADING_UNITS / TWO_PI
_DECIDEG_PER_RAD = 1800.0 / math.pi


_make_sip = P.Sip._make
# Tail fields a P3-DX does not send (after FAULTFLAGS), and no extra bytes.
_SIP_ABSENT = (None,) * (len(P.Sip._fields) - 22) + (b"",)


def _s16(v: int) -> int:
    return v if -32768 <= v <= 32767 else (32767 if v > 0 else -32768)


def baud_code(baud: int) -> int:
    """HOSTBAUD code of a baud rate (9600 → 0 … 115200 → 4)."""
    try:
        return BAUDS.index(baud)
    except ValueError:
        raise ValueError(f"baud: expected one of {BAUDS}, got {baud!r}") from None


def wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    return math.pi - (math.pi - a) % TWO_PI


@dataclass
class FirmwareStats:
    """Counters of what the firmware received and did. ``commands`` counts every frame
    handled, by command name; ``ignored`` those that had no effect (unknown here, not allowed
    in the current state, or motion with the motors off)."""

    frames: int = 0
    sessions: int = 0  # OPENs
    closes: int = 0
    sips: int = 0
    sips_paused: int = 0  # SIPs not sent because of a configured pause
    watchdog_stops: int = 0
    stall_steps: int = 0  # integration steps blocked by a wall
    # Counted by command class on the hot path; named when asked.
    _by_class: dict[type, int] = field(default_factory=dict, repr=False)
    ignored: Counter[str] = field(default_factory=Counter)

    @property
    def commands(self) -> Counter[str]:
        return Counter({_command_name(c): n for c, n in self._by_class.items()})

    @property
    def ignored_total(self) -> int:
        return sum(self.ignored.values())


def _command_name(cls: type) -> str:
    try:
        return cls().name  # type: ignore[no-any-return]
    except TypeError:
        return cls.__name__.upper()


class _Ramp:
    """One shaped setpoint: moves toward ``target`` at ``accel`` while its magnitude grows and
    at ``decel`` while it shrinks (a sign change first decelerates to zero)."""

    __slots__ = ("value", "target", "accel", "decel")

    def __init__(self, accel: float, decel: float) -> None:
        self.value = 0.0
        self.target = 0.0
        self.accel = accel
        self.decel = decel

    def plan(self) -> tuple[float, float, float]:
        """(slope, time to the next corner, value at that corner)."""
        v, t = self.value, self.target
        if v == t:
            return 0.0, math.inf, t
        sgn = 1.0 if t > v else -1.0
        if v * sgn < 0.0:  # magnitude shrinking toward zero
            rate = self.decel
            corner = t if t * sgn <= 0.0 else 0.0
        else:
            rate = self.accel
            corner = t
        return sgn * rate, (corner - v) / (sgn * rate), corner


class _Plant:
    """Eq. (1) for one robot, plain floats. State: offset point x, y, heading psi (unwrapped),
    speeds u, w, and the path length d = integral of u (the odometer)."""

    __slots__ = ("x", "y", "psi", "u", "w", "d", "a", "i1", "c3", "c4", "i2", "c5", "c6",
                 "du", "dw")

    def __init__(self, theta: Sequence[float], a: float) -> None:
        self.x = self.y = self.psi = self.u = self.w = self.d = 0.0
        self.a = a
        self.du = self.dw = 0.0
        self.set_theta(theta)

    def set_theta(self, theta: Sequence[float]) -> None:
        t1, t2, t3, t4, t5, t6 = (float(v) for v in theta)
        self.i1, self.c3, self.c4 = 1.0 / t1, t3 / t1, t4 / t1
        self.i2, self.c5, self.c6 = 1.0 / t2, t5 / t2, t6 / t2

    def step(self, h: float, uc: float, su: float, wc: float, sw: float) -> None:
        """RK4 over ``h`` with inputs uc + su*t and wc + sw*t (linear in time)."""
        cos, sin = math.cos, math.sin
        i1, c3, c4, i2, c5, c6, a = self.i1, self.c3, self.c4, self.i2, self.c5, self.c6, self.a
        h2 = 0.5 * h
        bu1 = uc * i1 + self.du
        bu2 = (uc + su * h2) * i1 + self.du
        bu4 = (uc + su * h) * i1 + self.du
        bw1 = wc * i2 + self.dw
        bw2 = (wc + sw * h2) * i2 + self.dw
        bw4 = (wc + sw * h) * i2 + self.dw
        p, u, w = self.psi, self.u, self.w

        ku1 = c3 * w * w - c4 * u + bu1
        kw1 = bw1 - (c5 * u + c6) * w
        cp, sp = cos(p), sin(p)
        aw = a * w
        kx1, ky1 = u * cp - aw * sp, u * sp + aw * cp

        u2, w2, p2 = u + h2 * ku1, w + h2 * kw1, p + h2 * w
        ku2 = c3 * w2 * w2 - c4 * u2 + bu2
        kw2 = bw2 - (c5 * u2 + c6) * w2
        cp, sp = cos(p2), sin(p2)
        aw = a * w2
        kx2, ky2 = u2 * cp - aw * sp, u2 * sp + aw * cp

        u3, w3, p3 = u + h2 * ku2, w + h2 * kw2, p + h2 * w2
        ku3 = c3 * w3 * w3 - c4 * u3 + bu2
        kw3 = bw2 - (c5 * u3 + c6) * w3
        cp, sp = cos(p3), sin(p3)
        aw = a * w3
        kx3, ky3 = u3 * cp - aw * sp, u3 * sp + aw * cp

        u4, w4, p4 = u + h * ku3, w + h * kw3, p + h * w3
        ku4 = c3 * w4 * w4 - c4 * u4 + bu4
        kw4 = bw4 - (c5 * u4 + c6) * w4
        cp, sp = cos(p4), sin(p4)
        aw = a * w4
        kx4, ky4 = u4 * cp - aw * sp, u4 * sp + aw * cp

        h6 = h / 6.0
        self.x += h6 * (kx1 + 2.0 * (kx2 + kx3) + kx4)
        self.y += h6 * (ky1 + 2.0 * (ky2 + ky3) + ky4)
        self.psi = p + h6 * (w + 2.0 * (w2 + w3) + w4)
        self.d += h6 * (u + 2.0 * (u2 + u3) + u4)
        self.u = u + h6 * (ku1 + 2.0 * (ku2 + ku3) + ku4)
        self.w = w + h6 * (kw1 + 2.0 * (kw2 + kw3) + kw4)


def _compose(a: tuple[float, float, float], b: tuple[float, float, float]
             ) -> tuple[float, float, float]:
    """SE(2) a ∘ b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def beam_range(ox: float, oy: float, heading: float, walls: Sequence[Wall],
               half_beam: float = SONAR_HALF_BEAM_RAD) -> float:
    """Distance (m) from ``(ox, oy)`` to the nearest wall point inside the sonar cone of
    half-angle ``half_beam`` around ``heading``; ``inf`` if none.

    Exact for segments: the cone cuts a segment to a sub-segment whose ends are segment ends or
    crossings of the two edge rays, and the distance along it is convex, so the minimum is the
    foot of the perpendicular if it lies in the cone, else one of those ends.
    """
    dx, dy = math.cos(heading), math.sin(heading)
    cos_half = math.cos(half_beam)
    edges = [(math.cos(heading + s * half_beam), math.sin(heading + s * half_beam))
             for s in (-1.0, 1.0)]
    best = math.inf
    for x1, y1, x2, y2 in walls:
        ax, ay = x1 - ox, y1 - oy
        ex, ey = x2 - x1, y2 - y1
        ll = ex * ex + ey * ey
        points = [(ax, ay), (ax + ex, ay + ey)]
        if ll > 0.0:
            t = -(ax * ex + ay * ey) / ll
            if 0.0 < t < 1.0:
                points.append((ax + t * ex, ay + t * ey))
        for px, py in points:
            r = math.hypot(px, py)
            if r < best and px * dx + py * dy >= r * cos_half - 1e-12:
                best = r
        for rx, ry in edges:
            # ray o + s*(rx, ry) against segment a + t*e
            den = rx * ey - ry * ex
            if den == 0.0:
                continue
            s = (ax * ey - ay * ex) / den
            t = (ax * ry - ay * rx) / den
            if s > 0.0 and -1e-12 <= t <= 1.0 + 1e-12 and s < best:
                best = s
    return best


def _segment_distance(px: float, py: float, wall: Wall) -> tuple[float, float, float]:
    """Distance from a point to a segment and the direction (unit) from the point to it."""
    x1, y1, x2, y2 = wall
    ex, ey = x2 - x1, y2 - y1
    ll = ex * ex + ey * ey
    t = 0.0 if ll == 0.0 else max(0.0, min(1.0, ((px - x1) * ex + (py - y1) * ey) / ll))
    qx, qy = x1 + t * ex - px, y1 + t * ey - py
    r = math.hypot(qx, qy)
    if r == 0.0:
        return 0.0, 0.0, 0.0
    return r, qx / r, qy / r


class Firmware:
    """One emulated P3-DX: ARCOS firmware state and its plant. See the module docstring.

    ``params``: the robot model (FLASH defaults, conversion factors, theta, sonar poses).
    ``link``: ``"serial"`` reports ResetBaud 2 (HOSTBAUD allowed), ``"tcp"`` ResetBaud 0; the
    emulator sets it to the transport the client uses. ``start_pose``: the axle centre in the
    world frame, (x m, y m, yaw rad). ``walls``: segments for sonar and collisions.
    Plant faults: ``theta`` overrides params.theta (e.g. scaled); ``slip`` is the fraction of
    the wheels' motion the robot loses (the truth moves (1 - slip) as far as odometry says);
    ``delta`` the constant (dx, dy, du, dw) of eq. (1) (world-frame m/s for dx, dy; m/s² and
    rad/s² for du, dw); ``odom_noise`` the relative standard deviation of each wheel's
    measured distance; ``velocity_noise_mps`` noise on the SIP wheel velocities;
    ``sip_pause`` = (start_s, duration_s) a window with no SIPs.
    """

    def __init__(
        self,
        params: RobotParams,
        *,
        name: str = "Pioneer3",
        link: Link = "tcp",
        start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        serial_number: str = "EMU00001",
        robot_type: str | None = None,
        subtype: str | None = None,
        default_baud: int = 9600,
        battery_v: float = 13.0,
        walls: Sequence[Wall] = (),
        bumpers: bool = True,
        theta: Sequence[float] | None = None,
        slip: float = 0.0,
        delta: Sequence[float] | None = None,
        odom_noise: float = 0.0,
        velocity_noise_mps: float = 0.0,
        sip_pause: tuple[float, float] | None = None,
        seed: int = 0,
        max_step_s: float = 0.1,
        start_time: float = 0.0,
    ) -> None:
        if link not in ("tcp", "serial"):
            raise ValueError(f"link: expected 'tcp' or 'serial', got {link!r}")
        baud_code(default_baud)
        if not 0.0 <= slip < 1.0:
            raise ValueError(f"slip: expected a fraction in [0, 1), got {slip!r}")
        if max_step_s <= 0.0:
            raise ValueError(f"max_step_s: expected > 0, got {max_step_s!r}")
        self.params = params
        self.name = name
        self.link: Link = link
        self.serial_number = serial_number
        self.robot_type = robot_type or params.robot_class
        self.subtype = subtype or params.subtype
        self.default_baud = default_baud
        self.host_baud = default_baud
        self.walls: tuple[Wall, ...] = tuple(tuple(map(float, w)) for w in walls)  # type: ignore
        self.bumpers = bumpers
        self.slip = float(slip)
        self.odom_noise = float(odom_noise)
        self.velocity_noise_mps = float(velocity_noise_mps)
        self.sip_pause = sip_pause
        self.max_step_s = float(max_step_s)
        self.stats = FirmwareStats()
        self._rng = random.Random(seed)
        self._decoder = P.Decoder("client")
        self._sync_reply = [P.SyncReply(0).encode(), P.SyncReply(1).encode()]
        self._sync2_reply = P.Sync2Reply(name, self.robot_type, self.subtype).encode()

        self._half_axle = params.half_axle_m
        self._dist_units = 1000.0 / params.dist_conv_factor  # XPOS units per metre
        self._vel_units = 1000.0 / params.vel_conv_factor
        self._range_units = 1000.0 / params.range_conv_factor
        self._max_range_m = params.sonar_max_range_m
        self._sip_cycle = params.sip_cycle_s
        self._sonar_cycle = params.sonar_cycle_s
        n_sonar = len(params.sonar_poses)
        # ARCOS fires one sonar per array each sonar cycle; a P3-DX has a front and a rear ring.
        half = (n_sonar + 1) // 2 if n_sonar > 8 else n_sonar
        self._sonar_arrays = [list(range(0, half)), list(range(half, n_sonar))]
        self._sonar_arrays = [a for a in self._sonar_arrays if a]
        self._sonar_flags = sum(2 << k for k in range(len(self._sonar_arrays)))  # FLAGS 1-4
        self._sonar_order = [a + a for a in self._sonar_arrays]
        self._sonar_next = [0] * len(self._sonar_arrays)
        self._sonar_max_units = round(self._max_range_m * self._range_units)

        self.start_pose = (float(start_pose[0]), float(start_pose[1]), float(start_pose[2]))
        self._plant = _Plant(params.theta if theta is None else theta, params.a_m)
        dl = tuple(float(v) for v in delta) if delta is not None else (0.0, 0.0, 0.0, 0.0)
        if len(dl) != 4:
            raise ValueError(f"delta: expected 4 numbers (dx, dy, du, dw), got {len(dl)}")
        self._delta_xy = (dl[0], dl[1])
        self._plant.du, self._plant.dw = dl[2], dl[3]
        self._t = float(start_time)
        self._t0 = float(start_time)
        self._battery_v0 = float(battery_v)
        self._power_on()

    # --- state ---------------------------------------------------------------------------

    def _power_on(self) -> None:
        self._place(self.start_pose)
        self._plant.u = self._plant.w = 0.0
        self._plant.d = 0.0
        self._odom_origin = self.start_pose  # world pose of the odometry frame
        self._slip_x = self._slip_y = 0.0
        self._enc_left = self._enc_right = 0.0  # wheel path lengths, m
        self._noise_ref = (0.0, 0.0)  # wheel path lengths at the last SIP
        self._psi_offset = self._plant.psi  # heading jumps (SIM_SET_POSE) the wheels did not turn
        self._drive_m = 0.0
        self._sonar_fired = 0
        self._battery_v = self._battery_v0
        self._digout = 0
        self._phase = 0  # 0, 1, 2: waiting for SYNC n; 3: synced; 4: open
        self._reset_session()

    def _reset_session(self) -> None:
        """FLASH defaults and a quiet robot: power-on and CLOSE."""
        p = self.params
        self.trans_vel_max = p.trans_vel_max_mps
        self.rot_vel_max = p.rot_vel_max_radps
        self._trans = _Ramp(p.trans_accel_mps2, p.trans_decel_mps2)
        self._rot = _Ramp(p.rot_accel_radps2, p.rot_decel_radps2)
        self._trans_decel = p.trans_decel_mps2  # working decelerations (E_STOP uses the Top)
        self._rot_decel = p.rot_decel_radps2
        self.motors_enabled = False
        self.sonar_on = False
        self._vel_cmd = 0.0  # stored translational / rotational velocity setpoints
        self._rvel_cmd = 0.0
        self._trans_mode = "vel"  # or "move"
        self._rot_mode = "vel"  # or "head"
        self._move_goal = 0.0  # odometer value to reach
        self._head_goal = 0.0  # odometry heading to reach, rad
        self._estop = False
        self._watchdog_tripped = False
        self._last_command = self._t
        self._next_sip = math.inf
        self._next_servo = math.inf
        self._encoder_stream = False
        self._simstat_stream = False
        self._dirty = True  # targets to recompute before the plant moves
        self._stalled = False  # the last integration step was blocked
        self._stall_seen = False  # some step since the last SIP was blocked
        self._bumped = 0
        self._last_sip_t = self._t
        self.host_baud = self.default_baud

    @property
    def state(self) -> str:
        """``"wait"`` (handshake not done), ``"synced"`` (after SYNC2) or ``"open"``."""
        return "open" if self._phase == 4 else "synced" if self._phase == 3 else "wait"

    @property
    def time(self) -> float:
        """The time up to which the plant has been integrated."""
        return self._t

    @property
    def setpoints(self) -> tuple[float, float]:
        """The shaped setpoints (uc m/s, wc rad/s): the plant's inputs now."""
        return self._trans.value, self._rot.value

    @property
    def targets(self) -> tuple[float, float]:
        """What the setpoints are moving toward (after watchdog, clamps and loops)."""
        if self._dirty:
            self._refresh_targets()
        return self._trans.target, self._rot.target

    @property
    def accelerations(self) -> tuple[float, float, float, float]:
        """Working (trans accel, trans decel, rot accel, rot decel), SI."""
        return self._trans.accel, self._trans_decel, self._rot.accel, self._rot_decel

    @property
    def watchdog_tripped(self) -> bool:
        return self._watchdog_tripped

    @property
    def battery_v(self) -> float:
        return self._battery_v

    def next_deadline(self) -> float:
        """When :meth:`advance` next has something to send (``inf`` when not open)."""
        return self._next_sip

    def true_pose(self, now: float | None = None) -> tuple[float, float, float]:
        """The axle centre in the world frame (x m, y m, yaw rad in (-pi, pi])."""
        if now is not None:
            self._integrate_to(now)
        p = self._plant
        return (p.x + self._slip_x - p.a * math.cos(p.psi),
                p.y + self._slip_y - p.a * math.sin(p.psi), wrap_angle(p.psi))

    def true_state(self, now: float | None = None) -> tuple[float, float, float, float, float]:
        """The offset-point state of eq. (1) in the world frame: (x, y, psi, u, w)."""
        if now is not None:
            self._integrate_to(now)
        p = self._plant
        return (p.x + self._slip_x, p.y + self._slip_y, wrap_angle(p.psi), p.u, p.w)

    def odometry(self, now: float | None = None) -> tuple[float, float, float]:
        """The firmware's odometry of the axle centre (x m, y m, heading rad, unwrapped)."""
        if now is not None:
            self._integrate_to(now)
        return self._odometry()

    def _wheel_axle(self) -> tuple[float, float, float]:
        p = self._plant
        return (p.x - p.a * math.cos(p.psi), p.y - p.a * math.sin(p.psi), p.psi)

    def _odometry(self) -> tuple[float, float, float]:
        ax, ay, ath = self._wheel_axle()
        ox, oy, oth = self._odom_origin
        c, s = math.cos(oth), math.sin(oth)
        dx, dy = ax - ox, ay - oy
        return (c * dx + s * dy, -s * dx + c * dy, ath - oth)

    def _place(self, pose: tuple[float, float, float]) -> None:
        """Put the plant's axle centre at ``pose`` (world), keeping velocities."""
        p = self._plant
        p.psi = pose[2]
        p.x = pose[0] + p.a * math.cos(pose[2])
        p.y = pose[1] + p.a * math.sin(pose[2])

    # --- input ---------------------------------------------------------------------------

    def feed(self, data: bytes, now: float) -> bytes:
        """Bytes from the client at time ``now``; returns the immediate replies."""
        if now - self._t > EPS_T or self._dirty:
            self._integrate_to(now)
        out = bytearray()
        cmds = self._decoder.feed(data)
        self.stats.frames += len(cmds)
        for cmd in cmds:
            self._handle(cmd, out)
        return bytes(out) if out else b""

    @property
    def decoder_stats(self) -> P.DecoderStats:
        """Framing statistics of the bytes received (skipped bytes, bad checksums…)."""
        return self._decoder.stats

    def _handle(self, cmd: P.Command, out: bytearray) -> None:
        cls = type(cmd)
        counts = self.stats._by_class
        counts[cls] = counts.get(cls, 0) + 1
        phase = self._phase
        if phase == 4:
            # Open: every command feeds the watchdog.
            self._last_command = self._t
            if self._watchdog_tripped:
                self._watchdog_tripped = False
                self._dirty = True
            handler = _HANDLERS.get(cls)
            if handler is None:
                self.stats.ignored[cmd.name] += 1
                return
            handler(self, cmd, out)
            return
        n = cmd.number
        name = cmd.name
        if phase < 3:
            # Handshake. SYNC packets are the IDs 0, 1, 2 (any argument is ignored).
            if n == phase:
                if n < 2:
                    out += self._sync_reply[n]
                else:
                    out += self._sync2_reply
                self._phase = phase + 1
            elif n == 0:
                out += self._sync_reply[0]
                self._phase = 1
            else:
                self._phase = 0
                self.stats.ignored[name] += 1
            return
        if phase == 3:
            if n == 1:
                self._open()
            elif n == 0:  # the client starts over
                out += self._sync_reply[0]
                self._phase = 1
            elif n == 2:
                self._close()
            else:
                self.stats.ignored[name] += 1

    # --- sessions ------------------------------------------------------------------------

    def _open(self) -> None:
        self._phase = 4
        self._sonar_fired = int((self._t - self._t0) / self._sonar_cycle + 1e-9)
        self.stats.sessions += 1
        self._last_command = self._t
        self._sip_origin = self._t  # SIP k is due at origin + k cycles (no drift)
        self._sip_count = 1
        self._next_sip = self._t + self._sip_cycle
        self._last_sip_t = self._t
        self.sonar_on = True  # ARCOS fires the sonar from OPEN on unless told otherwise
        self._dirty = True

    def _close(self) -> None:
        self.stats.closes += 1
        self._set_motors(False)
        self._reset_session()
        self._phase = 0
        self._dirty = True

    # --- commands ------------------------------------------------------------------------

    def _cmd_pulse(self, cmd: P.Command, out: bytearray) -> None:
        pass

    def _cmd_open(self, cmd: P.Command, out: bytearray) -> None:
        self.stats.ignored[cmd.name] += 1  # already open

    def _cmd_close(self, cmd: P.Command, out: bytearray) -> None:
        self._close()

    def _cmd_enable(self, cmd: P.Enable, out: bytearray) -> None:
        self._set_motors(cmd.value != 0)

    def _set_motors(self, on: bool) -> None:
        if on == self.motors_enabled:
            return
        self.motors_enabled = on
        # Off: the velocity loops stop at once; stored setpoints are dropped so that enabling
        # again does not lurch into an old command.
        self._vel_cmd = self._rvel_cmd = 0.0
        self._trans_mode = self._rot_mode = "vel"
        self._trans.value = self._rot.value = 0.0
        self._estop = False
        self._dirty = True

    def _motion_allowed(self, cmd: P.Command) -> bool:
        if not self.motors_enabled:
            self.stats.ignored[cmd.name] += 1
            return False
        self._estop = False
        return True

    def _cmd_vel(self, cmd: P.Vel, out: bytearray) -> None:
        if self._motion_allowed(cmd):
            self._vel_cmd = cmd.value / 1000.0
            self._trans_mode = "vel"
            self._dirty = True

    def _cmd_rvel(self, cmd: P.RVel | P.Rotate, out: bytearray) -> None:
        if self._motion_allowed(cmd):
            self._rvel_cmd = math.radians(cmd.value)
            self._rot_mode = "vel"
            self._dirty = True

    def _cmd_vel2(self, cmd: P.Vel2, out: bytearray) -> None:
        if self._motion_allowed(cmd):
            div = self.params.vel2_divisor / 1000.0
            left, right = cmd.left * div, cmd.right * div
            self._vel_cmd = 0.5 * (left + right)
            self._rvel_cmd = (right - left) / (2.0 * self._half_axle)
            self._trans_mode = self._rot_mode = "vel"
            self._dirty = True

    def _cmd_stop(self, cmd: P.Command, out: bytearray) -> None:
        self._vel_cmd = self._rvel_cmd = 0.0
        self._trans_mode = self._rot_mode = "vel"
        self._dirty = True

    def _cmd_estop(self, cmd: P.Command, out: bytearray) -> None:
        self._vel_cmd = self._rvel_cmd = 0.0
        self._trans_mode = self._rot_mode = "vel"
        self._estop = True
        self._dirty = True

    def _cmd_move(self, cmd: P.Move, out: bytearray) -> None:
        if self._motion_allowed(cmd):
            self._trans_mode = "move"
            self._move_goal = self._plant.d + cmd.value / 1000.0
            self._servo_update()

    def _heading_now(self) -> float:
        return self._odometry()[2]

    def _cmd_head(self, cmd: P.Head, out: bytearray) -> None:
        if self._motion_allowed(cmd):
            self._start_heading(math.radians(cmd.value))

    def _cmd_dhead(self, cmd: P.DHead, out: bytearray) -> None:
        if self._motion_allowed(cmd):
            self._start_heading(self._heading_now() + math.radians(cmd.value))

    def _cmd_dchead(self, cmd: P.DCHead, out: bytearray) -> None:
        if self._motion_allowed(cmd):
            base = self._head_goal if self._rot_mode == "head" else self._heading_now()
            self._start_heading(base + math.radians(cmd.value))

    def _start_heading(self, goal: float) -> None:
        self._rot_mode = "head"
        self._head_goal = goal
        self._servo_update()

    def _cmd_setv(self, cmd: P.SetV, out: bytearray) -> None:
        self.trans_vel_max = min(abs(cmd.value) / 1000.0, self.params.trans_vel_top_mps)
        self._dirty = True

    def _cmd_setrv(self, cmd: P.SetRV, out: bytearray) -> None:
        self.rot_vel_max = min(math.radians(abs(cmd.value)), self.params.rot_vel_top_radps)
        self._dirty = True

    def _cmd_seta(self, cmd: P.SetA, out: bytearray) -> None:
        if cmd.value == 0:
            self.stats.ignored[cmd.name] += 1
            return
        v = min(abs(cmd.value) / 1000.0, self.params.trans_accel_top_mps2)
        if cmd.value > 0:
            self._trans.accel = v
        else:
            self._trans_decel = v
        self._dirty = True

    def _cmd_setra(self, cmd: P.SetRA, out: bytearray) -> None:
        if cmd.value == 0:
            self.stats.ignored[cmd.name] += 1
            return
        v = min(math.radians(abs(cmd.value)), self.params.rot_accel_top_radps2)
        if cmd.value > 0:
            self._rot.accel = v
        else:
            self._rot_decel = v
        self._dirty = True

    def _cmd_seto(self, cmd: P.Command, out: bytearray) -> None:
        self._odom_origin = self._wheel_axle()

    def _cmd_sonar(self, cmd: P.Sonar, out: bytearray) -> None:
        if cmd.value and not self.sonar_on:
            self._sonar_fired = int((self._t - self._t0) / self._sonar_cycle + 1e-9)
        self.sonar_on = cmd.value != 0

    def _cmd_config(self, cmd: P.Command, out: bytearray) -> None:
        out += self.config().encode()

    def _cmd_encoder(self, cmd: P.EncoderRequest, out: bytearray) -> None:
        self._encoder_stream = cmd.value > 0

    def _cmd_hostbaud(self, cmd: P.HostBaud, out: bytearray) -> None:
        # The switch happens right after the command: everything from now on is at the new rate.
        self.host_baud = BAUDS[cmd.value]

    def _cmd_digout(self, cmd: P.DigOut, out: bytearray) -> None:
        self._digout = (self._digout & ~cmd.mask) | (cmd.values & cmd.mask)

    def _cmd_sim_set_pose(self, cmd: P.SimSetPose, out: bytearray) -> None:
        # Move the truth; odometry keeps its value (the odometry frame moves with the robot).
        odom = self._odometry()
        pose = (cmd.x / 1000.0, cmd.y / 1000.0, math.radians(cmd.th))
        self._slip_x = self._slip_y = 0.0
        self._psi_offset -= self._plant.psi
        self._place(pose)
        self._psi_offset += self._plant.psi
        self._odom_origin = _compose(pose, _inverse(odom))

    def _cmd_sim_reset(self, cmd: P.Command, out: bytearray) -> None:
        self._psi_offset -= self._plant.psi
        self._place(self.start_pose)
        self._psi_offset += self._plant.psi
        p = self._plant
        p.u = p.w = 0.0
        self._slip_x = self._slip_y = 0.0
        self._odom_origin = self.start_pose
        self._vel_cmd = self._rvel_cmd = 0.0
        self._trans_mode = self._rot_mode = "vel"
        self._trans.value = self._rot.value = 0.0
        self._dirty = True

    def _cmd_sim_stat(self, cmd: P.SimStatRequest, out: bytearray) -> None:
        self._simstat_stream = cmd.value == 2
        if cmd.value == 1:
            out += self._simstat().encode()

    # --- targets and loops ---------------------------------------------------------------

    def _refresh_targets(self) -> None:
        """Recompute what the shaped setpoints move toward. Commands only mark the targets
        dirty; this runs once before the plant moves on (several commands often arrive in one
        chunk)."""
        self._dirty = False
        tr, rr = self._trans, self._rot
        if self._phase != 4 or not self.motors_enabled or self._watchdog_tripped:
            tt = rt = 0.0
        else:
            tt = self._move_output() if self._trans_mode == "move" else self._vel_cmd
            rt = self._head_output() if self._rot_mode == "head" else self._rvel_cmd
        vmax, wmax = self.trans_vel_max, self.rot_vel_max
        tr.target = max(-vmax, min(vmax, tt))
        rr.target = max(-wmax, min(wmax, rt))
        if self._estop:
            p = self.params
            tr.decel, rr.decel = p.trans_accel_top_mps2, p.rot_accel_top_radps2
        else:
            tr.decel, rr.decel = self._trans_decel, self._rot_decel
        servo = self._phase == 4 and (self._trans_mode == "move" or self._rot_mode == "head")
        if not servo:
            self._next_servo = math.inf
        elif self._next_servo == math.inf:
            self._next_servo = self._t + SERVO_PERIOD_S

    def _servo_update(self) -> None:
        self._next_servo = math.inf
        self._dirty = True

    # The position loops: a velocity that can still stop within the remaining error at the
    # working deceleration (with margin for the plant's lag), and a linear approach near zero.
    _LOOP_GAIN = 1.5  # 1/s
    _LOOP_BRAKE = 0.6  # fraction of the deceleration the profile plans with

    def _move_output(self) -> float:
        err = self._move_goal - self._plant.d
        mag = min(math.sqrt(2.0 * self._LOOP_BRAKE * self._trans_decel * abs(err)),
                  self._LOOP_GAIN * abs(err))
        return math.copysign(mag, err)

    def _head_output(self) -> float:
        err = wrap_angle(self._head_goal - self._heading_now())
        mag = min(math.sqrt(2.0 * self._LOOP_BRAKE * self._rot_decel * abs(err)),
                  self._LOOP_GAIN * 2.0 * abs(err))
        return math.copysign(mag, err)

    # --- integration ---------------------------------------------------------------------

    def _integrate_to(self, t_end: float) -> None:
        if self._dirty:
            self._refresh_targets()
        t = self._t
        if t_end - t <= EPS_T:
            if t_end > t:
                self._t = t_end
            return
        plant, tr, rr = self._plant, self._trans, self._rot
        step = plant.step
        max_step = self.max_step_s
        walls = self.walls
        slip = self.slip
        dx, dy = self._delta_xy
        drift = bool(slip or dx or dy)
        armed = self._phase == 4 and not self._watchdog_tripped
        t_wd = self._last_command + self.params.watchdog_s if armed else math.inf
        # Each ramp's (slope, time to its next corner, value there), re-planned only at corners
        # and when the targets change.
        su, hu, cu = tr.plan()
        sw, hw, cw = rr.plan()
        while t_end - t > EPS_T:
            if t_wd - t <= EPS_T or self._next_servo - t <= EPS_T:
                self._t = t
                if t_wd - t <= EPS_T:
                    self._watchdog_tripped = True
                    self.stats.watchdog_stops += 1
                    t_wd = math.inf
                if self._next_servo - t <= EPS_T:
                    self._next_servo = t + SERVO_PERIOD_S
                self._refresh_targets()
                su, hu, cu = tr.plan()
                sw, hw, cw = rr.plan()
            h = t_end - t
            if max_step < h:
                h = max_step
            if t_wd - t < h:
                h = t_wd - t
            if self._next_servo - t < h:
                h = self._next_servo - t
            if hu < h:
                h = hu
            if hw < h:
                h = hw
            if walls:
                before = (plant.x, plant.y, plant.psi, plant.d, self._slip_x, self._slip_y)
            if drift:
                x0, y0 = plant.x, plant.y
            step(h, tr.value, su, rr.value, sw)
            if su:
                if h >= hu - EPS_T:
                    tr.value = cu
                    su, hu, cu = tr.plan()
                else:
                    tr.value += su * h
                    hu -= h
            if sw:
                if h >= hw - EPS_T:
                    rr.value = cw
                    sw, hw, cw = rr.plan()
                else:
                    rr.value += sw * h
                    hw -= h
            if drift:
                # Slip and eq. (1)'s dx, dy move the truth, not the wheels.
                self._slip_x += dx * h - slip * (plant.x - x0)
                self._slip_y += dy * h - slip * (plant.y - y0)
            if walls:
                self._collide(before)
            t += h
        self._t = t_end

    def _collide(self, before: tuple[float, ...]) -> None:
        """Undo the translation of a step that brought the robot's disc into a wall (the
        heading change is kept: a robot against a wall can still turn)."""
        plant = self._plant
        a = plant.a
        radius = self.params.radius_m
        ax = plant.x + self._slip_x - a * math.cos(plant.psi)
        ay = plant.y + self._slip_y - a * math.sin(plant.psi)
        bx = before[0] + before[4] - a * math.cos(before[2])
        by = before[1] + before[5] - a * math.sin(before[2])
        hit = None
        for wall in self.walls:
            r, nx, ny = _segment_distance(ax, ay, wall)
            if r < radius and r < _segment_distance(bx, by, wall)[0] - 1e-12:
                hit = (nx, ny)
                break
        if hit is None:
            self._stalled = False
            return
        self.stats.stall_steps += 1
        self._slip_x, self._slip_y = before[4], before[5]
        plant.x = bx - self._slip_x + a * math.cos(plant.psi)
        plant.y = by - self._slip_y + a * math.sin(plant.psi)
        plant.d = before[3]
        plant.u = 0.0
        self._stalled = True
        self._stall_seen = True
        if self.bumpers:
            bearing = wrap_angle(math.atan2(hit[1], hit[0]) - plant.psi)
            front = abs(bearing) <= math.pi / 2
            # Five segments on each ring, numbered from the robot's left to its right.
            rel = math.pi / 2 + (-bearing if front else wrap_angle(bearing - math.pi))
            seg = min(4, max(0, int(rel / (math.pi / 5))))
            self._bumped |= (1 << (9 + seg)) if front else (1 << (1 + seg))

    # --- output --------------------------------------------------------------------------

    def advance(self, now: float) -> bytes:
        """The SIPs (and streamed ENCODER/SIMSTAT packets) due by ``now``."""
        if self._next_sip > now + EPS_T:
            return b""
        out = b""
        while self._next_sip <= now + EPS_T:
            t_sip = self._next_sip
            self._integrate_to(t_sip)
            self._sip_count += 1
            self._next_sip = self._sip_origin + self._sip_count * self._sip_cycle
            pause = self.sip_pause
            if pause is not None and (pause[0] - EPS_T <= t_sip - self._t0
                                      < pause[0] + pause[1] - EPS_T):
                self.stats.sips_paused += 1
                self._update_slow_state(t_sip)
                continue
            out += self._sip(t_sip).encode()
            self.stats.sips += 1
            if self._encoder_stream:
                out += self._encoder_packet().encode()
            if self._simstat_stream:
                out += self._simstat().encode()
        return out

    def _update_slow_state(self, t: float) -> list[tuple[int, int]]:
        """Battery, odometry noise and sonar firing up to ``t``; returns the sonar readings."""
        plant = self._plant
        half = self._half_axle
        turned = plant.psi - self._psi_offset
        left = plant.d - half * turned
        right = plant.d + half * turned
        ref_l, ref_r = self._noise_ref
        dl, dr = left - ref_l, right - ref_r
        self._noise_ref = (left, right)
        self._enc_left += dl
        self._enc_right += dr
        travelled = 0.5 * (abs(dl) + abs(dr))
        self._drive_m += travelled
        v = (self._battery_v0 - _IDLE_DRAIN_V_PER_S * (t - self._t0)
             - _DRIVE_DRAIN_V_PER_M * self._drive_m)
        self._battery_v = v if v > _MIN_BATTERY_V else _MIN_BATTERY_V
        if self.odom_noise and travelled:
            el = self._rng.gauss(0.0, self.odom_noise * abs(dl))
            er = self._rng.gauss(0.0, self.odom_noise * abs(dr))
            step = (0.5 * (el + er), 0.0, (er - el) / (2.0 * half))
            # odometry' = odometry ∘ step: move the odometry frame the other way.
            here = self._wheel_axle()
            self._odom_origin = _compose(_compose(_compose(here, _inverse(step)),
                                                  _inverse(here)), self._odom_origin)
        self._last_sip_t = t
        # One sonar per array every sonar cycle (counted from power-on).
        fired = int((t - self._t0) / self._sonar_cycle + 1e-9)
        fires = fired - self._sonar_fired
        self._sonar_fired = fired
        if fires > 0 and self.sonar_on and self._sonar_arrays:
            return self._fire_sonar(fires)
        return []

    def _fire_sonar(self, fires: int) -> list[tuple[int, int]]:
        numbers: list[int] = []
        for k, array in enumerate(self._sonar_arrays):
            nxt = self._sonar_next[k]
            m = len(array)
            take = fires if fires < m else m
            # the array's firing order, twice, so that a slice never wraps
            numbers += self._sonar_order[k][nxt:nxt + take]
            self._sonar_next[k] = (nxt + take) % m
        if not self.walls:
            max_units = self._sonar_max_units
            return [(n, max_units) for n in numbers]
        x, y, th = self.true_pose()
        c, s = math.cos(th), math.sin(th)
        out = []
        poses = self.params.sonar_poses
        for n in numbers:
            sx, sy, sth = poses[n]
            r = beam_range(x + c * sx - s * sy, y + s * sx + c * sy, th + sth, self.walls)
            out.append((n, self._sonar_max_units if r > self._max_range_m
                        else round(r * self._range_units)))
        return out

    def _sip(self, t: float) -> P.Sip:
        sonar = self._update_slow_state(t)
        plant = self._plant
        # odometry: the wheels' axle pose seen from the odometry frame (as _odometry)
        psi, a = plant.psi, plant.a
        gx, gy, gth = self._odom_origin
        c, s = math.cos(gth), math.sin(gth)
        ddx = plant.x - a * math.cos(psi) - gx
        ddy = plant.y - a * math.sin(psi) - gy
        ox, oy, oth = c * ddx + s * ddy, c * ddy - s * ddx, psi - gth
        du = self._dist_units
        xpos = round(ox * du) % 32768
        ypos = round(oy * du) % 32768
        thpos = round(oth * _UNITS_PER_RAD) % HEADING_UNITS
        half = self._half_axle
        u, w = plant.u, plant.w
        lv, rv = u - w * half, u + w * half
        if self.velocity_noise_mps:
            lv += self._rng.gauss(0.0, self.velocity_noise_mps)
            rv += self._rng.gauss(0.0, self.velocity_noise_mps)
            w = (rv - lv) / (2.0 * half)
        vu = self._vel_units
        l_vel, r_vel = _s16(round(lv * vu)), _s16(round(rv * vu))
        rotvel = _s16(round(w * _DECIDEG_PER_RAD))
        moving = l_vel or r_vel or self._trans.value or self._rot.value
        # MobileSim and ARCOS set both motor stall bits when the robot is blocked.
        stall = 0x101 if (self._stall_seen or self._stalled) else 0
        if self._bumped:
            stall |= self._bumped
            self._bumped = 0
        self._stall_seen = False
        flags = 1 if self.motors_enabled else 0
        if self.sonar_on:
            flags |= self._sonar_flags
        if self._rot_mode == "head":
            control = round(self._head_goal * _UNITS_PER_RAD) % HEADING_UNITS
        else:
            control = thpos
        decivolts = round(self._battery_v * 10.0)
        # Sip._make skips the keyword-argument __new__ (this runs for every SIP).
        return _make_sip((
            0x33 if moving else 0x32, xpos, ypos, thpos, l_vel, r_vel, min(255, decivolts),
            stall, control, flags, 0, tuple(sonar),
            0, 0, 0, 0, self._digout, decivolts, 0, rotvel, 0, *_SIP_ABSENT,
        ))

    def _encoder_packet(self) -> P.EncoderPacket:
        def ticks(m: float) -> int:
            v = round(m * 1000.0 * _TICKS_MM) & 0xFFFFFFFF
            return v - (1 << 32) if v & 0x80000000 else v

        return P.EncoderPacket(ticks(self._enc_left), ticks(self._enc_right))

    def _simstat(self) -> P.SimStat:
        x, y, th = self.true_pose()
        ms = round(self._sip_cycle * 1000.0)
        return P.SimStat(0, ms, ms, ms, round(x * 1000.0), round(y * 1000.0), 0,
                         round(math.degrees(th)))

    def config(self) -> P.Config:
        """The CONFIG packet (0x20) this firmware sends now: FLASH values and current ones."""
        p = self.params
        deg = math.degrees

        def mm(v: float) -> int:
            return round(v * 1000.0)

        return P.Config.filled(
            robot_type=self.robot_type, subtype=self.subtype, serial=self.serial_number,
            four_mots=0,
            rot_vel_top=round(deg(p.rot_vel_top_radps)), trans_vel_top=mm(p.trans_vel_top_mps),
            rot_accel_top=round(deg(p.rot_accel_top_radps2)),
            trans_accel_top=mm(p.trans_accel_top_mps2), pwm_max=_PWM_MAX,
            name=self.name, sip_cycle=round(self._sip_cycle * 1000.0),
            host_baud=baud_code(self.host_baud), aux1_baud=0, has_gripper=0,
            front_sonar=1 if len(self._sonar_arrays) >= 1 else 0,
            rear_sonar=1 if len(self._sonar_arrays) >= 2 else 0,
            low_battery=round(p.low_battery_v * 10.0), rev_count=_REV_COUNT,
            watchdog=round(p.watchdog_s * 1000.0), normal_mpacs=0, stall_val=200, stall_count=100,
            joy_vel=300, joy_rot_vel=50,
            rot_vel_max=round(deg(self.rot_vel_max)), trans_vel_max=mm(self.trans_vel_max),
            rot_accel=round(deg(self._rot.accel)), rot_decel=round(deg(self._rot_decel)),
            rot_kp=40, rot_kv=20, rot_ki=0,
            trans_accel=mm(self._trans.accel), trans_decel=mm(self._trans_decel),
            trans_kp=40, trans_kv=20, trans_ki=0,
            front_bumps=5 if self.bumpers else 0, rear_bumps=5 if self.bumpers else 0,
            has_charger=0, sonar_cycle=round(self._sonar_cycle * 1000.0),
            reset_baud=2 if self.link == "serial" else 0, gyro_type=0, drift_factor=0,
            aux2_baud=0, aux3_baud=0, ticks_mm=_TICKS_MM,
            shutdown_voltage=round(_MIN_BATTERY_V * 10.0), firmware_version=_FIRMWARE_VERSION,
            high_temperature_shutdown=-128,
        )


_HANDLERS = {
    P.Pulse: Firmware._cmd_pulse,
    P.Open: Firmware._cmd_open,
    P.Close: Firmware._cmd_close,
    P.Enable: Firmware._cmd_enable,
    P.SetA: Firmware._cmd_seta,
    P.SetV: Firmware._cmd_setv,
    P.SetO: Firmware._cmd_seto,
    P.Move: Firmware._cmd_move,
    P.Rotate: Firmware._cmd_rvel,
    P.SetRV: Firmware._cmd_setrv,
    P.Vel: Firmware._cmd_vel,
    P.Head: Firmware._cmd_head,
    P.DHead: Firmware._cmd_dhead,
    P.ConfigRequest: Firmware._cmd_config,
    P.EncoderRequest: Firmware._cmd_encoder,
    P.RVel: Firmware._cmd_rvel,
    P.DCHead: Firmware._cmd_dchead,
    P.SetRA: Firmware._cmd_setra,
    P.Sonar: Firmware._cmd_sonar,
    P.Stop: Firmware._cmd_stop,
    P.DigOut: Firmware._cmd_digout,
    P.Vel2: Firmware._cmd_vel2,
    P.HostBaud: Firmware._cmd_hostbaud,
    P.EStop: Firmware._cmd_estop,
    P.SimSetPose: Firmware._cmd_sim_set_pose,
    P.SimReset: Firmware._cmd_sim_reset,
    P.SimStatRequest: Firmware._cmd_sim_stat,
}
