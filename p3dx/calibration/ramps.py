"""The firmware's acceleration ramps and the plant they drive, in plain floats.

`shaped_setpoints` reconstructs the setpoint the firmware actually follows from the commands a
client sent (each VEL/RVEL sets a target; the setpoint ramps toward it at the working
acceleration or deceleration: the SETA/SETRA values sent, else the CONFIG packet's);
`effective_inputs` turns a ramp into the zero-order-hold input of a first-order row;
`simulate_states` / `simulate_velocities` integrate eq. (1) driven by those setpoints
(planning and validation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from p3dx import protocol as P
from p3dx.params import RobotParams

FloatArray = NDArray[np.float64]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class RampLimits:
    """The firmware's setpoint shaping at the start of a recording (SI); SETA/SETRA/SETV/
    SETRV commands in the recording change the working values from there."""

    trans_accel: float
    trans_decel: float
    rot_accel: float
    rot_decel: float
    trans_accel_top: float
    rot_accel_top: float
    trans_vel_max: float
    rot_vel_max: float
    trans_vel_top: float
    rot_vel_top: float
    watchdog_s: float = 2.0

    @classmethod
    def from_params(cls, p: RobotParams) -> RampLimits:
        """FLASH defaults from the parameters (what a robot starts with)."""
        return cls(p.trans_accel_mps2, p.trans_decel_mps2, p.rot_accel_radps2,
                   p.rot_decel_radps2, p.trans_accel_top_mps2, p.rot_accel_top_radps2,
                   p.trans_vel_max_mps, p.rot_vel_max_radps, p.trans_vel_top_mps,
                   p.rot_vel_top_radps, p.watchdog_s)

    @classmethod
    def from_config(cls, c: P.Config, p: RobotParams) -> RampLimits:
        """The robot's CONFIG packet (protocol units), the parameters where a field is absent."""
        base = cls.from_params(p)

        def mm(v: int | None, fallback: float) -> float:
            return v / 1000.0 if v else fallback

        def deg(v: int | None, fallback: float) -> float:
            return v * _DEG if v else fallback

        return cls(
            mm(c.trans_accel, base.trans_accel), mm(c.trans_decel, base.trans_decel),
            deg(c.rot_accel, base.rot_accel), deg(c.rot_decel, base.rot_decel),
            mm(c.trans_accel_top, base.trans_accel_top), deg(c.rot_accel_top, base.rot_accel_top),
            mm(c.trans_vel_max, base.trans_vel_max), deg(c.rot_vel_max, base.rot_vel_max),
            mm(c.trans_vel_top, base.trans_vel_top), deg(c.rot_vel_top, base.rot_vel_top),
            c.watchdog / 1000.0 if c.watchdog else base.watchdog_s)

    def with_top_accelerations(self) -> RampLimits:
        """What ``set_limits`` to the top values leaves in force (the calibration's setting)."""
        return RampLimits(self.trans_accel_top, self.trans_accel_top, self.rot_accel_top,
                          self.rot_accel_top, self.trans_accel_top, self.rot_accel_top,
                          self.trans_vel_max, self.rot_vel_max, self.trans_vel_top,
                          self.rot_vel_top, self.watchdog_s)


class _Ramp:
    """One shaped setpoint as the firmware moves it (magnitude growing at ``accel``, shrinking
    at ``decel``, a sign change through zero), recorded as piecewise-linear breakpoints."""

    def __init__(self, accel: float, decel: float, vmax: float, t0: float) -> None:
        self.value = 0.0
        self.target = 0.0
        self.command = 0.0
        self.accel = accel
        self.decel = decel
        self.vmax = vmax
        self.t = t0
        self.ts: list[float] = [t0]
        self.vs: list[float] = [0.0]

    def advance(self, t_end: float, decel: float | None = None) -> None:
        dec = self.decel if decel is None else decel
        while self.t < t_end:
            v, tg = self.value, self.target
            if v == tg:
                self.t = t_end
                break
            sgn = 1.0 if tg > v else -1.0
            if v * sgn < 0.0:
                rate, corner = dec, (tg if tg * sgn <= 0.0 else 0.0)
            else:
                rate, corner = self.accel, tg
            to_corner = (corner - v) / (sgn * rate)
            if self.t + to_corner >= t_end:
                self.value = v + sgn * rate * (t_end - self.t)
                self.t = t_end
            else:
                self.t += to_corner
                self.value = corner
                self.ts.append(self.t)
                self.vs.append(corner)
        self.ts.append(self.t)
        self.vs.append(self.value)

    def jump_to_zero(self, t: float) -> None:
        self.advance(t)
        self.value = 0.0
        self.ts.append(t + 1e-9)
        self.vs.append(0.0)
        self.t = t + 1e-9

    def set_command(self, value: float) -> None:
        self.command = value
        self.retarget(True)

    def retarget(self, active: bool) -> None:
        c = self.command if active else 0.0
        self.target = max(-self.vmax, min(self.vmax, c))

    def breakpoints(self) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(self.ts)
        v = np.asarray(self.vs)
        # keep the last of equal times (np.interp needs non-decreasing x; equal x is a jump)
        keep = np.append(np.diff(t) > 0, True)
        return t[keep], v[keep]


#: Motion commands the shaped-setpoint model does not cover (position loops, wheel speeds).
_UNSUPPORTED = (P.Vel2, P.Move, P.Head, P.DHead, P.DCHead)


@dataclass(frozen=True)
class Shaped:
    """The shaped setpoints as breakpoints (linear in between): translational ``(tu, vu)``
    and rotational ``(tw, vw)``; ``unsupported`` holds the times of motion commands the model
    cannot follow (data after them are not used)."""

    tu: FloatArray
    vu: FloatArray
    tw: FloatArray
    vw: FloatArray
    unsupported: tuple[float, ...]
    #: working (trans accel, trans decel, rot accel, rot decel) at the last motion command, SI
    accelerations: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def u_at(self, t: ArrayLike) -> FloatArray:
        return np.asarray(np.interp(t, self.tu, self.vu))

    def w_at(self, t: ArrayLike) -> FloatArray:
        return np.asarray(np.interp(t, self.tw, self.vw))


def shaped_setpoints(commands: Sequence[tuple[float, P.Command]], limits: RampLimits,
                     latency_s: float = 0.0, *, t_end: float | None = None,
                     ramps: bool = True) -> Shaped:
    """The firmware's shaped setpoints ``(uc, wc)`` from the commands it received.

    ``commands``: (time written, command), time-ordered; each acts ``latency_s`` later.
    Follows ARCOS as the emulated firmware does (``p3dx.emulator.firmware``): motion is ignored
    with the motors off, ENABLE 0 and CLOSE drop the setpoints at once, E_STOP decelerates at
    the top rate, no command for ``watchdog_s`` makes the targets zero until the next command.
    ``ramps=False``: setpoints jump to their targets (what a fit that ignores the shaping
    assumes; for comparison).
    """
    if not ramps:
        big = 1e9
        limits = RampLimits(big, big, big, big, big, big, limits.trans_vel_max,
                            limits.rot_vel_max, limits.trans_vel_top, limits.rot_vel_top,
                            limits.watchdog_s)
    t0 = (commands[0][0] if commands else 0.0) + latency_s
    tr = _Ramp(limits.trans_accel, limits.trans_decel, limits.trans_vel_max, t0)
    rr = _Ramp(limits.rot_accel, limits.rot_decel, limits.rot_vel_max, t0)
    enabled = False
    estop = False
    tripped = False
    last_cmd = -math.inf
    unsupported: list[float] = []
    in_motion = (tr.accel, tr.decel, rr.accel, rr.decel)

    def advance(t: float) -> None:
        dec_u = limits.trans_accel_top if estop else None
        dec_w = limits.rot_accel_top if estop else None
        tr.advance(t, dec_u)
        rr.advance(t, dec_w)

    for t_sent, cmd in commands:
        t = t_sent + latency_s
        if enabled and not tripped and t - last_cmd > limits.watchdog_s:
            advance(last_cmd + limits.watchdog_s)
            tripped = True
            tr.retarget(False)
            rr.retarget(False)
        advance(t)
        last_cmd = t
        if tripped:
            tripped = False
            tr.retarget(enabled)
            rr.retarget(enabled)
        if isinstance(cmd, P.Enable):
            on = cmd.value != 0
            if on != enabled:
                enabled = on
                estop = False
                for ramp in (tr, rr):
                    ramp.command = 0.0
                    ramp.jump_to_zero(t)
                    ramp.retarget(enabled)
        elif isinstance(cmd, P.Close):
            enabled = estop = False
            for ramp in (tr, rr):
                ramp.command = 0.0
                ramp.jump_to_zero(t)
                ramp.retarget(False)
            tr.accel, tr.decel = limits.trans_accel, limits.trans_decel
            rr.accel, rr.decel = limits.rot_accel, limits.rot_decel
            tr.vmax, rr.vmax = limits.trans_vel_max, limits.rot_vel_max
        elif isinstance(cmd, P.Vel):
            if enabled:
                estop = False
                tr.set_command(cmd.value / 1000.0)
                in_motion = (tr.accel, tr.decel, rr.accel, rr.decel)
        elif isinstance(cmd, P.RVel | P.Rotate):
            if enabled:
                estop = False
                rr.set_command(cmd.value * _DEG)
                in_motion = (tr.accel, tr.decel, rr.accel, rr.decel)
        elif isinstance(cmd, P.Stop):
            tr.set_command(0.0)
            rr.set_command(0.0)
            tr.retarget(enabled)
            rr.retarget(enabled)
        elif isinstance(cmd, P.EStop):
            tr.set_command(0.0)
            rr.set_command(0.0)
            estop = True
        elif isinstance(cmd, P.SetA) and cmd.value != 0 and ramps:
            v = min(abs(cmd.value) / 1000.0, limits.trans_accel_top)
            if cmd.value > 0:
                tr.accel = v
            else:
                tr.decel = v
        elif isinstance(cmd, P.SetRA) and cmd.value != 0 and ramps:
            v = min(abs(cmd.value) * _DEG, limits.rot_accel_top)
            if cmd.value > 0:
                rr.accel = v
            else:
                rr.decel = v
        elif isinstance(cmd, P.SetV):
            tr.vmax = min(abs(cmd.value) / 1000.0, limits.trans_vel_top)
            tr.retarget(enabled)
        elif isinstance(cmd, P.SetRV):
            rr.vmax = min(abs(cmd.value) * _DEG, limits.rot_vel_top)
            rr.retarget(enabled)
        elif isinstance(cmd, _UNSUPPORTED) and enabled:
            unsupported.append(t)
    end = t_end if t_end is not None else (commands[-1][0] + latency_s if commands else t0)
    if enabled and not tripped and end - last_cmd > limits.watchdog_s:
        advance(last_cmd + limits.watchdog_s)
        tr.retarget(False)
        rr.retarget(False)
    advance(max(end, tr.t))
    tu, vu = tr.breakpoints()
    tw, vw = rr.breakpoints()
    return Shaped(tu, vu, tw, vw, tuple(unsupported), in_motion)


def effective_inputs(shaped_t: FloatArray, shaped_v: FloatArray, starts: FloatArray, dt: float,
                     rate: float, points: int = 50) -> FloatArray:
    """The constant input over each ``[start, start + dt)`` that moves a first-order row
    ``y' = -rate*y + c*v(t)`` exactly as the shaped setpoint ``v(t)`` does: ``v`` weighted by
    ``rate*exp(-rate*(dt - s))/(1 - exp(-rate*dt))`` (midpoint rule, ``points`` per interval:
    exact for constant and linear pieces, O((dt/points)^2) at a ramp corner between points)."""
    s = (np.arange(points) + 0.5) * (dt / points)
    weights = np.exp(-rate * (dt - s))
    weights /= weights.sum()
    grid = starts[:, None] + s[None, :]
    values = np.interp(grid.ravel(), shaped_t, shaped_v).reshape(grid.shape)
    return np.asarray(values @ weights)


def simulate_states(theta: Sequence[float], a: float, state0: Sequence[float], t0: float, h: float,
              n: int, shaped: Shaped, *, positions: bool = True) -> FloatArray:
    """Eq. (1) by RK4 with steps ``h`` from ``t0``, driven by the shaped setpoints (linear
    within a step, which RK4 integrates to full order). Returns the ``n + 1`` states."""
    t1, t2, t3, t4, t5, t6 = (float(v) for v in theta)
    i1, c3, c4 = 1.0 / t1, t3 / t1, t4 / t1
    i2, c5, c6 = 1.0 / t2, t5 / t2, t6 / t2
    times = t0 + 0.5 * h * np.arange(2 * n + 1)
    ucs = shaped.u_at(times).tolist()
    wcs = shaped.w_at(times).tolist()
    x, y, p, u, w = (float(v) for v in state0)
    out = [(x, y, p, u, w)]
    cos, sin = math.cos, math.sin
    h2, h6 = 0.5 * h, h / 6.0
    for k in range(n):
        b1, b2, b4 = ucs[2 * k] * i1, ucs[2 * k + 1] * i1, ucs[2 * k + 2] * i1
        e1, e2, e4 = wcs[2 * k] * i2, wcs[2 * k + 1] * i2, wcs[2 * k + 2] * i2
        ku1 = c3 * w * w - c4 * u + b1
        kw1 = e1 - (c5 * u + c6) * w
        u2, w2 = u + h2 * ku1, w + h2 * kw1
        ku2 = c3 * w2 * w2 - c4 * u2 + b2
        kw2 = e2 - (c5 * u2 + c6) * w2
        u3, w3 = u + h2 * ku2, w + h2 * kw2
        ku3 = c3 * w3 * w3 - c4 * u3 + b2
        kw3 = e2 - (c5 * u3 + c6) * w3
        u4, w4 = u + h * ku3, w + h * kw3
        ku4 = c3 * w4 * w4 - c4 * u4 + b4
        kw4 = e4 - (c5 * u4 + c6) * w4
        if positions:
            p2, p3, p4 = p + h2 * w, p + h2 * w2, p + h * w3
            kx = (u * cos(p) - a * w * sin(p) + 2 * (u2 * cos(p2) - a * w2 * sin(p2))
                  + 2 * (u3 * cos(p3) - a * w3 * sin(p3)) + u4 * cos(p4) - a * w4 * sin(p4))
            ky = (u * sin(p) + a * w * cos(p) + 2 * (u2 * sin(p2) + a * w2 * cos(p2))
                  + 2 * (u3 * sin(p3) + a * w3 * cos(p3)) + u4 * sin(p4) + a * w4 * cos(p4))
            x += h6 * kx
            y += h6 * ky
            p += h6 * (w + 2.0 * (w2 + w3) + w4)
        u += h6 * (ku1 + 2.0 * (ku2 + ku3) + ku4)
        w += h6 * (kw1 + 2.0 * (kw2 + kw3) + kw4)
        out.append((x, y, p, u, w))
    return np.array(out)


def simulate_velocities(theta: Sequence[float], shaped: Shaped, t0: float, dt: float, n: int,
                        u0: float, w0: float, substeps: int = 10) -> tuple[FloatArray, FloatArray]:
    """Free-run ``(u, w)`` of eq. (1) at ``t0 + k*dt``, k = 0..n-1, from ``(u0, w0)``, driven by
    the shaped setpoints only (no measurement feeds back)."""
    states = simulate_states(theta, 0.0, (0.0, 0.0, 0.0, u0, w0), t0, dt / substeps,
                       (n - 1) * substeps, shaped, positions=False)
    return states[::substeps, 3].copy(), states[::substeps, 4].copy()
