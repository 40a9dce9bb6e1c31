"""The driver's commands: the motion setpoint (what the keep-alive refreshes), scaling to the
limits in force (the arc kept: `scale_to_limits`), and every client command a program may send.

A mixin of `p3dx.driver.DriverCore`: it reads and writes the core's setpoint and output
buffer; the timers that refresh and time out the setpoint stay in the core.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from p3dx import protocol as P

if TYPE_CHECKING:
    from p3dx.driver.odometry import Odometry
    from p3dx.driver.state import DriverStats, Limits, Phase
    from p3dx.params import RobotParams

_DEG = math.pi / 180.0

# Motion channels, as ARIA's direct motion: translation and rotation are set independently,
# VEL2 sets both. Refreshed every keep-alive period: VEL, RVEL, HEAD, VEL2 (not MOVE).
_Trans = tuple[str, Any] | None
_Rot = tuple[str, int] | None


def scale_to_limits(v: float, w: float, *, v_max: float, w_max: float, wheel_max: float,
                    half_axle: float) -> tuple[float, float]:
    """(v, w) scaled by one factor so that |v| <= v_max, |w| <= w_max and neither wheel
    (v -+ w * half_axle) exceeds ``wheel_max``: the commanded arc (radius v / w) is kept. Clamping
    v and w apart would bend it: Twist(10 m/s, 100 rad/s) became 1.2 m/s and 300 deg/s, an outer
    wheel at 2.1 m/s (the wheels' top is 1.2). ValueError for a value that is not finite."""
    if not (math.isfinite(v) and math.isfinite(w)):
        raise ValueError(f"velocity must be finite numbers, got {v!r}, {w!r}")
    scale = 1.0
    if abs(v) > v_max:
        scale = v_max / abs(v)
    if abs(w) * scale > w_max:
        scale = w_max / abs(w)
    wheel = abs(v) + abs(w) * half_axle
    if wheel * scale > wheel_max:
        scale = wheel_max / wheel
    return (v, w) if scale == 1.0 else (v * scale, w * scale)


class Commands:
    """Client commands of `DriverCore` (SI in, protocol units out)."""

    # the core's attributes this part uses
    phase: Phase
    params: RobotParams | None
    limits: Limits | None
    stats: DriverStats
    odometry: Odometry
    _now: float
    _out: bytearray
    _last_tx: float
    _sent_at: dict[int, float]
    _trans: _Trans
    _rot: _Rot
    _last_velocity_at: float
    _user_limits: dict[str, float]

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
        lim, params = self.limits, self.params
        assert lim is not None and params is not None
        # The arc is kept; the wheels' top speed is not imposed here (the ROS 2 gate imposes
        # it on network commands): the formation controller's commands pass it in transients,
        # and imposing it made a bundled case miss its target (final-77: 10 mm > 5 mm).
        vc, wc = scale_to_limits(v, w, v_max=lim.trans_vel_max_mps, w_max=lim.rot_vel_max_radps,
                                 wheel_max=math.inf, half_axle=params.half_axle_m)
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
        self.odometry.reset(pose)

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
        deg = round(self.odometry.raw_yaw(yaw, self.params.angle_conv_factor) / _DEG)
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

    def _refresh_numbers(self) -> tuple[int, ...]:
        """The command numbers `_refresh_commands` would give, without making the commands
        (the reader asks for them at every wake, to know its next deadline)."""
        trans, rot = self._trans, self._rot
        numbers: tuple[int, ...] = ()
        if trans is not None:
            if trans[0] == "vel":
                numbers = (P.Vel.number,)
            elif trans[0] == "vel2":
                numbers = (P.Vel2.number,)
        if rot is not None:
            numbers += (P.RVel.number if rot[0] == "rvel" else P.Head.number,)
        return numbers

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



def _round_within(value: float, limit: float) -> int:
    """Round to the nearest integer whose magnitude does not exceed ``limit``."""
    r = round(value)
    if abs(r) > limit:
        r = int(math.copysign(math.floor(limit), value))
    return r
