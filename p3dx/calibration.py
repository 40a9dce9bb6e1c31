"""Identifying the paper's theta1..theta6 on a robot: the pure parts of ``p3dx calibrate``.

Pieces, in the order a calibration uses them (none opens a port or reads a clock):

* **Area and plan.** `Area` is the free rectangle the user gives (the robot starts at its
  centre facing +x along the width). `plan_excitation` builds the excitation of eq. (1): steps
  and a sweep of ``uc`` driving back and forth, steps and a sweep of ``wc`` turning in place,
  held circles forward and backward, left and right (turning while driving: theta3 and,
  above all, theta5, whose effect is ~0.3 % of the w row), random steps of both, and a
  held-out validation block. Each segment is simulated with the model, from rest at its start
  pose, through the firmware's acceleration ramps, at the nominal theta and at livelier and
  wider-turning robots (20 % off); a segment whose path would leave the area is scaled down
  until it fits. Wheel speeds stay within the robot's speed limit.
* **Runner.** `ExcitationRunner` turns SIPs into commands: before every segment it brings the
  robot to the segment's start pose with a small odometry controller (`Recentre`) and waits
  until it is at rest, then plays the segment open loop. Before the first circles it fits a
  preliminary theta to what it has seen (`preliminary_theta`) and plans the circles for that
  robot (`replan_circles`). It raises `SafetyError` if the robot's footprint leaves the area
  or a return takes too long. It records `Marker`s (the SIP number at which each phase began)
  so that a log says which data were held out.
* **Recording.** `Recording` is what the fit needs from a run: SIP states (arrival time,
  sequence number, odometry, velocities) and every command the client *sent*, decoded from the
  raw bytes with ``p3dx.protocol.Decoder("client")``. `RecordingBuilder` makes one from bytes
  and states (lock-step runs); `recording_from_log` from an MCAP log of `p3dx.link.Robot`.
* **Fit.** `calibrate` reconstructs what actually drives the plant, the firmware's shaped
  setpoint: each VEL/RVEL (already quantised to 1 mm/s and 1 deg/s by the driver) sets a
  target, and the setpoint ramps toward it at the working acceleration or deceleration (the
  SETA/SETRA values sent, else the CONFIG packet's). The ramp is continuous, so over a SIP
  interval the input is not constant; for a first-order row the exact zero-order-hold
  equivalent is the interval's setpoint weighted by the kernel ``exp(-(t_k+1 - t)/tau)``, which
  depends on the unknown time constant, so the kernel is iterated with the fitted theta (it
  converges in two or three rounds). Those inputs go to `p3dx.control.model.fit_theta`
  (output-error least squares on the u and w rows, De la Cruz and Carelli's identification of
  eq. 1). The SIP measurement times are regularised from the sequence numbers; the delay
  between a command's write and its effect relative to the SIP grid (link transit both ways) is
  either given or found by minimising the residual.
* **Validation.** On the held-out block the fitted model is simulated from the commands alone
  (free run, from the measured velocities at the block's start) and compared with the measured
  velocities: R² and RMS per row.

Units: SI (m, s, rad). Poses are the axle centre in the odometry frame, which starts at (0, 0, 0).
"""

from __future__ import annotations

import base64
import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from p3dx import protocol as P
from p3dx.control.model import THETA_PAPER, ThetaFit, fit_theta
from p3dx.params import RobotParams

FloatArray = NDArray[np.float64]

__all__ = [
    "MARKER_TOPIC",
    "Area",
    "Calibration",
    "CalibrationError",
    "ExcitationRunner",
    "Marker",
    "Plan",
    "RampLimits",
    "Recentre",
    "Recording",
    "RecordingBuilder",
    "SafetyError",
    "Segment",
    "Shaped",
    "Validation",
    "CircleDesign",
    "calibrate",
    "calibrated_params",
    "effective_inputs",
    "circle_segment",
    "format_report",
    "parse_space",
    "plan_excitation",
    "predict_path",
    "preliminary_theta",
    "recording_from_log",
    "replan_circles",
    "shaped_setpoints",
    "simulate_velocities",
    "theta_errors",
    "yaml_comment",
]

#: Log topic of the calibration's phase markers (JSON: seq, name, kind).
MARKER_TOPIC = "/calibrate/segment"

_DEG = math.pi / 180.0


class CalibrationError(ValueError):
    """Data or settings a calibration cannot use; the message says what and where."""


class SafetyError(RuntimeError):
    """The robot left the area or could not return to its start: the run was stopped."""


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------------
# Area


def swept_radius(params: RobotParams) -> float:
    """Radius of the disc the robot's body sweeps turning about its axle centre, m: the far
    corner of the rectangle (length in front of and behind the axle, width), or the ARIA radius
    if that is larger."""
    corner = math.hypot(max(params.length_front_m, params.length_rear_m), params.width_m / 2.0)
    return max(corner, params.radius_m)


@dataclass(frozen=True)
class Area:
    """The free rectangle, ``width_m`` along the robot's starting heading (+x), ``height_m``
    across it, centred on the start.

    The axle centre may go anywhere the body's swept disc (``body_radius_m``) stays inside;
    crossing that is a `SafetyError`. Plans keep a further ``margin_m`` plus the return
    tolerance ``return_tol_m`` (a segment starts where the last return ended, not exactly at
    the centre).
    """

    width_m: float
    height_m: float
    body_radius_m: float = 0.37
    margin_m: float = 0.05
    return_tol_m: float = 0.04

    def __post_init__(self) -> None:
        for name in ("width_m", "height_m", "body_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise CalibrationError(f"area {name}: expected a positive number, got {v!r}")
        hx, hy = self.plan_half
        if min(hx, hy) < 0.12:
            need = 2 * (self.body_radius_m + self.margin_m + self.return_tol_m + 0.12)
            raise CalibrationError(
                f"space {self.width_m:g}x{self.height_m:g} m is too small for calibration: "
                f"the robot sweeps a {2 * self.body_radius_m:.2f} m disc; give at least "
                f"{need:.2f}x{need:.2f} m")

    @property
    def abort_half(self) -> tuple[float, float]:
        """Half-extents of the box the axle centre must not leave (x, y)."""
        r = self.body_radius_m
        return self.width_m / 2 - r, self.height_m / 2 - r

    @property
    def plan_half(self) -> tuple[float, float]:
        """Half-extents of the box a planned segment keeps the axle centre in (x, y)."""
        ax, ay = self.abort_half
        keep = self.margin_m + self.return_tol_m
        return ax - keep, ay - keep


def parse_space(text: str, params: RobotParams) -> Area:
    """``"2x2"`` or ``"3.5x2"`` (metres, width along the starting heading x height)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*[xX×]\s*([0-9]*\.?[0-9]+)\s*", text)
    if m is None:
        raise CalibrationError(f"--space {text!r}: expected WxH in metres, e.g. 2x2 or 3x1.5")
    return Area(float(m.group(1)), float(m.group(2)), body_radius_m=swept_radius(params))


# ---------------------------------------------------------------------------------------------
# Firmware ramps and the shaped setpoint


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
    Follows ARCOS as the emulated firmware does (``p3dx.firmware``): motion is ignored with the
    motors off, ENABLE 0 and CLOSE drop the setpoints at once, E_STOP decelerates at the top
    rate, no command for ``watchdog_s`` makes the targets zero until the next command.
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


# ---------------------------------------------------------------------------------------------
# The plant, in plain floats (planning and validation)


def _simulate(theta: Sequence[float], a: float, state0: Sequence[float], t0: float, h: float,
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
    states = _simulate(theta, 0.0, (0.0, 0.0, 0.0, u0, w0), t0, dt / substeps,
                       (n - 1) * substeps, shaped, positions=False)
    return states[::substeps, 3].copy(), states[::substeps, 4].copy()


# ---------------------------------------------------------------------------------------------
# Excitation


@dataclass(frozen=True)
class Segment:
    """An open-loop stretch of the excitation: one command per SIP cycle, played from rest at
    the pose ``start`` (axle centre, odometry frame; the runner returns there first)."""

    name: str
    kind: Literal["identify", "validate"]
    uc: FloatArray
    wc: FloatArray
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    circle: CircleDesign | None = None  # held circles: re-planned once theta is roughly known

    def __post_init__(self) -> None:
        if len(self.uc) != len(self.wc) or len(self.uc) == 0:
            raise ValueError(f"segment {self.name}: uc and wc must have the same length > 0")

    @property
    def cycles(self) -> int:
        return len(self.uc)

    def scaled(self, su: float, sw: float = 1.0) -> Segment:
        """Translational commands times ``su``, rotational times ``sw``; the start offset
        scales with the translation (it is planned in proportion to the path's size)."""
        x, y, yaw = self.start
        return Segment(self.name, self.kind, self.uc * su, self.wc * sw, (x * su, y * su, yaw),
                       self.circle)


def _hold(levels: Sequence[float], hold_s: float | Sequence[float], dt: float) -> FloatArray:
    holds = [hold_s] * len(levels) if isinstance(hold_s, int | float) else list(hold_s)
    return np.concatenate([np.full(max(1, round(h / dt)), float(v))
                           for v, h in zip(levels, holds, strict=True)])


def _chirp(amp: float, f0: float, f1: float, duration: float, dt: float) -> FloatArray:
    t = np.arange(round(duration / dt)) * dt
    phase = 2 * math.pi * (f0 * t + 0.5 * (f1 - f0) / duration * t * t)
    return amp * np.sin(phase)


def _zeros(n: int) -> FloatArray:
    return np.zeros(n)


def _with_rest(uc: FloatArray, wc: FloatArray, dt: float, rest_s: float = 0.5
               ) -> tuple[FloatArray, FloatArray]:
    """Append a zero command so that every segment also shows the deceleration to rest."""
    r = round(rest_s / dt)
    return np.concatenate([uc, np.zeros(r)]), np.concatenate([wc, np.zeros(r)])


def _seg(name: str, kind: Literal["identify", "validate"], uc: FloatArray, wc: FloatArray,
         dt: float, start: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Segment:
    u, w = _with_rest(uc, wc, dt)
    return Segment(name, kind, u, w, start)


def _random_steps(rng: np.random.Generator, duration: float, dt: float, u_amp: float,
                  w_amp: float) -> tuple[FloatArray, FloatArray]:
    """Steps of random levels and random holds (0.3-1.2 s) on both channels; the sign of u
    alternates so that the robot goes back and forth."""
    n = round(duration / dt)
    uc, wc = np.empty(0), np.empty(0)
    sign = 1.0
    while len(uc) < n:
        hold = rng.uniform(0.3, 1.2)
        uc = np.concatenate([uc, _hold([sign * rng.uniform(0.2, 1.0) * u_amp], hold, dt)])
        sign = -sign
    while len(wc) < n:
        hold = rng.uniform(0.3, 1.2)
        wc = np.concatenate([wc, _hold([rng.uniform(-1.0, 1.0) * w_amp], hold, dt)])
    return uc[:n], wc[:n]


@dataclass(frozen=True)
class CircleDesign:
    """Held circles: ``turns`` full turns, forward or backward, left or right.

    Held circles are the best source of theta5: u*w stays at its largest for many samples,
    and its sign against w flips with the sign of u. The largest u*w the wheels allow is with
    the inner wheel at rest (radius = half the axle). Each direction is its own segment: after
    a few turns the heading is wherever the true turn rate took it, and a circle started from
    there would not be the one planned.
    """

    forward: bool
    left: bool
    turns: int

    @property
    def label(self) -> str:
        return (f"circles {'forward' if self.forward else 'backward'} "
                f"{'left' if self.left else 'right'}")


def circle_segment(design: CircleDesign, theta: Sequence[float], *, v_max: float,
                   w_max: float, half_axle: float, dt: float) -> Segment:
    """The commands that hold the robot of ``theta`` on circles of radius ``half_axle`` with
    the outer wheel at 95 % of ``v_max`` (steady state of eq. 1's rows 4-5), commands within
    80 % of the limits. The segment starts at ``(0, -u/w, 0)``: the circle is centred on the
    area's centre."""
    _, _, t3, t4, t5, t6 = (float(v) for v in theta)
    su = 1.0 if design.forward else -1.0
    sw = 1.0 if design.left else -1.0
    u = 0.95 * v_max / 2.0
    w = u / half_axle

    def commands(u: float, w: float) -> tuple[float, float]:
        return t4 * u - t3 * w * w, (t6 + t5 * u) * w

    uc, wc = commands(su * u, sw * w)
    k = min(1.0, 0.8 * v_max / abs(uc), 0.8 * w_max / abs(wc))
    if k < 1.0:
        u, w = u * k, w * k
        uc, wc = commands(su * u, sw * w)
    n = round(design.turns * 2 * math.pi / w / dt)
    seg = _seg(design.label, "identify", np.full(n, uc), np.full(n, wc), dt,
               start=(0.0, -(su * u) / (sw * w), 0.0))
    return Segment(seg.name, seg.kind, seg.uc, seg.wc, seg.start, design)


def nominal_segments(dt: float, *, quick: bool = False, seed: int = 1) -> list[Segment]:
    """The excitation before it is fitted to an area and the robot's limits (amplitudes for a
    P3-DX in 2x2 m; `plan_excitation` scales them).

    Identification: steps and a sweep of uc driving back and forth (theta1, theta4), then,
    where that left the robot, steps and a sweep of wc turning in place (theta2, theta6, and
    theta3 through w² in the u row); held circles left and right, forward and backward, at
    the largest u*w the wheels allow (theta5, theta3); random steps of both. Validation, held
    out of the fit: random steps of both, then a sweep of wc. ``quick``: a short version
    (about a fifth) for trying the tool and for tests; it does not pin theta3 and theta5 down.
    """
    rng = np.random.default_rng(seed)
    segs: list[Segment] = []
    if quick:
        uc = _hold([0.35, -0.35, 0.2, -0.2], 0.6, dt)
        wc = _hold([1.0, -2.0, 3.0, -0.6, 0.0], 0.6, dt)
        ur, wr = _random_steps(rng, 3.0, dt, 0.35, 2.5)
        segs.append(_seg("drive, spin and random steps", "identify",
                         np.concatenate([uc, _zeros(len(wc)), ur]),
                         np.concatenate([_zeros(len(uc)), wc, wr]), dt))
        uc, wc = _random_steps(rng, 3.0, dt, 0.35, 2.0)
        segs.append(_seg("validation steps", "validate", uc, wc, dt))
        return segs
    uc = np.concatenate([_hold([0.4, 0.0, -0.4, 0.0, 0.2, -0.2, 0.0], 0.8, dt),
                         _chirp(0.35, 0.4, 1.5, 3.0, dt)])
    wc = np.concatenate([_hold([0.6, -0.6, 1.5, -1.5, 3.0, -3.0, 0.0], 0.8, dt),
                         _chirp(2.0, 0.2, 1.5, 4.0, dt)])
    segs.append(_seg("drive steps and sweep", "identify", uc, _zeros(len(uc)), dt))
    segs.append(_seg("spin steps and sweep", "identify", _zeros(len(wc)), wc, dt))
    for forward in (True, False):
        for left in (True, False):
            segs.append(circle_segment(CircleDesign(forward, left, 5), THETA_PAPER,
                                       v_max=1.2, w_max=300 * _DEG, half_axle=0.1786, dt=dt))
    uc, wc = _random_steps(rng, 5.0, dt, 0.4, 2.5)
    segs.append(_seg("random steps", "identify", uc, wc, dt))
    uc, wc = _random_steps(rng, 6.0, dt, 0.4, 2.5)
    wc2 = _chirp(1.5, 0.3, 1.2, 3.0, dt)
    segs.append(_seg("validation steps and sweep", "validate",
                     np.concatenate([uc, _zeros(len(wc2))]), np.concatenate([wc, wc2]), dt))
    return segs


def _commands_for(uc: FloatArray, wc: FloatArray, dt: float) -> list[tuple[float, P.Command]]:
    """The VEL/RVEL a driver sends for per-cycle commands (quantised as `DriverCore` does)."""
    out: list[tuple[float, P.Command]] = [(0.0, P.Enable(1))]
    for k, (u, w) in enumerate(zip(uc.tolist(), wc.tolist(), strict=True)):
        out.append((k * dt, P.Vel(round(u * 1000.0))))
        out.append((k * dt, P.RVel(round(w / _DEG))))
    out.append((len(uc) * dt, P.Vel(0)))
    out.append((len(uc) * dt, P.RVel(0)))
    return out


def predict_path(segment: Segment, theta: Sequence[float], a: float, dt: float,
                 limits: RampLimits, *, substeps: int = 4, tail_s: float = 1.0) -> FloatArray:
    """Axle-centre poses (x, y, yaw) every ``dt/substeps`` of ``segment`` played from rest at
    its start pose, through the firmware's ramps, and ``tail_s`` of stopping after it."""
    cmds = _commands_for(segment.uc, segment.wc, dt)
    n_cycles = segment.cycles + round(tail_s / dt)
    shaped = shaped_setpoints(cmds, limits, t_end=n_cycles * dt)
    x0, y0, yaw0 = segment.start
    state0 = (x0 + a * math.cos(yaw0), y0 + a * math.sin(yaw0), yaw0, 0.0, 0.0)
    states = _simulate(theta, a, state0, 0.0, dt / substeps, n_cycles * substeps, shaped)
    x = states[:, 0] - a * np.cos(states[:, 2])
    y = states[:, 1] - a * np.sin(states[:, 2])
    return np.column_stack([x, y, states[:, 2]])


@dataclass(frozen=True)
class Plan:
    """The excitation fitted to an area: segments, cycle, area, planned extents."""

    segments: tuple[Segment, ...]
    dt: float
    area: Area
    extent: tuple[float, float]  # largest |x|, |y| of the axle centre over all segments, m
    theta: tuple[float, ...] = tuple(THETA_PAPER)
    a: float = 0.2
    v_max: float = 1.2
    w_max: float = 300 * _DEG
    half_axle: float = 0.1786
    limits: RampLimits | None = None

    @property
    def open_loop_s(self) -> float:
        return sum(s.cycles for s in self.segments) * self.dt

    @property
    def identify_s(self) -> float:
        return sum(s.cycles for s in self.segments if s.kind == "identify") * self.dt

    @property
    def validate_s(self) -> float:
        return sum(s.cycles for s in self.segments if s.kind == "validate") * self.dt


def _planning_thetas(theta: Sequence[float], spread: float = 0.2) -> list[FloatArray]:
    """The robots a plan must keep inside the area: theta; a livelier one (``spread`` less
    inertia and damping: faster, and further for the same command); a wider-turning one
    (theta4 ``spread`` low, theta6 as much high: circles 1.5 times the planned radius at
    20 %)."""
    th = np.asarray(theta, dtype=float)
    lo, hi = 1.0 - spread, 1.0 + spread
    return [th, th * np.array([lo, lo, 1.0, lo, 1.0, lo]),
            th * np.array([1.0, 1.0, 1.0, lo, 1.0, hi])]


def _fit_to_area(seg: Segment, thetas: Sequence[FloatArray], *, area: Area, a: float,
                 dt: float, v_max: float, w_max: float, half_axle: float,
                 limits: RampLimits) -> tuple[Segment, float, float] | None:
    """``seg`` within the limits, its translation scaled by 0.85 until every theta's path
    stays in ``area.plan_half`` (down to a quarter); None if it cannot fit. The wheel limit
    is checked on the commands, except for circles, which `circle_segment` designed for the
    wheels' actual speeds."""
    hx, hy = area.plan_half
    sw = min(1.0, 0.8 * w_max / max(1e-9, float(np.max(np.abs(seg.wc)))))
    su = 1.0
    moving = np.abs(seg.uc) > 1e-9
    if seg.circle is None and moving.any():
        room = 0.95 * v_max - half_axle * np.abs(seg.wc * sw)
        su = min(1.0, float(np.min(room[moving] / np.abs(seg.uc[moving]))))
    while su >= 0.25:
        cand = seg.scaled(su, sw)
        paths = [predict_path(cand, th, a, dt, limits) for th in thetas]
        mx = max(float(np.max(np.abs(p[:, 0]))) for p in paths)
        my = max(float(np.max(np.abs(p[:, 1]))) for p in paths)
        if mx <= hx and my <= hy:
            return cand, mx, my
        su *= 0.85
    return None


def plan_excitation(area: Area, *, theta: Sequence[float] = THETA_PAPER, a: float = 0.2,
                    dt: float = 0.1, v_max: float = 1.2, w_max: float = 300 * _DEG,
                    half_axle: float = 0.1786, limits: RampLimits | None = None,
                    quick: bool = False, seed: int = 1) -> Plan:
    """Scale the nominal excitation to ``area`` and the robot's limits.

    Every segment is simulated (`predict_path`) at theta and at livelier and wider-turning
    robots (`_planning_thetas`); while a path leaves ``area.plan_half``, the segment's
    translational commands are scaled by 0.85 (down to a quarter; a segment that still does
    not fit is left out). Commands are kept within 80 % of ``w_max`` and, wheel by wheel
    (``|uc| + half_axle*|wc|``), within 95 % of ``v_max``: the firmware limits u and w
    separately, but a wheel is no faster than the robot. The circles are planned for theta
    here; `ExcitationRunner` plans them again from the first segments' data.
    """
    if limits is None:
        limits = RampLimits(2.0, 2.0, 300 * _DEG, 300 * _DEG, 2.0, 300 * _DEG, v_max, w_max,
                            v_max, w_max)
    thetas = _planning_thetas(theta)
    out: list[Segment] = []
    ex = ey = 0.0
    for seg in nominal_segments(dt, quick=quick, seed=seed):
        if seg.circle is not None:
            seg = circle_segment(seg.circle, theta, v_max=v_max, w_max=w_max,
                                 half_axle=half_axle, dt=dt)
        fitted = _fit_to_area(seg, thetas, area=area, a=a, dt=dt, v_max=v_max, w_max=w_max,
                              half_axle=half_axle, limits=limits)
        if fitted is not None:
            out.append(fitted[0])
            ex, ey = max(ex, fitted[1]), max(ey, fitted[2])
    if not any(s.kind == "validate" for s in out) or not any(s.kind == "identify" for s in out):
        raise CalibrationError(f"space {area.width_m:g}x{area.height_m:g} m: the excitation "
                               "does not fit; give a larger space")
    return Plan(tuple(out), dt, area, (ex, ey), tuple(float(v) for v in theta), a, v_max,
                w_max, half_axle, limits)


def replan_circles(plan: Plan, segment: Segment, theta: Sequence[float]) -> Segment | None:
    """``segment``'s circles planned again for a robot now known to be close to ``theta``
    (area checked with a 5 % spread); None if it has no circle design or does not fit."""
    if segment.circle is None:
        return None
    limits = plan.limits or RampLimits(2.0, 2.0, 300 * _DEG, 300 * _DEG, 2.0, 300 * _DEG,
                                       plan.v_max, plan.w_max, plan.v_max, plan.w_max)
    seg = circle_segment(segment.circle, theta, v_max=plan.v_max, w_max=plan.w_max,
                         half_axle=plan.half_axle, dt=plan.dt)
    fitted = _fit_to_area(seg, _planning_thetas(theta, 0.05), area=plan.area, a=plan.a,
                          dt=plan.dt, v_max=plan.v_max, w_max=plan.w_max,
                          half_axle=plan.half_axle, limits=limits)
    return None if fitted is None else fitted[0]


def preliminary_theta(v: FloatArray, w: FloatArray, uc: FloatArray, wc: FloatArray, dt: float,
                      limits: RampLimits, theta0: Sequence[float]) -> FloatArray | None:
    """A quick theta from a run so far: ``v[k], w[k]`` measured at SIP k, ``uc[k], wc[k]`` the
    commands answered to it, taken to act at once (no latency), through the ramps. Only
    theta1, 2, 4, 6 are taken from the data (before any turning while driving, theta3 and
    theta5 are not determined; for planning they hardly matter): theta3 and theta5 are
    ``theta0``'s. None if the data give no plausible theta (within a factor of two of
    ``theta0``)."""
    n = len(v)
    cmds: list[tuple[float, P.Command]] = [(-1.0, P.Enable(1))]
    for k in range(n):
        cmds.append((k * dt, P.Vel(round(float(uc[k]) * 1000.0))))
        cmds.append((k * dt, P.RVel(round(float(wc[k]) / _DEG))))
    shaped = shaped_setpoints(cmds, limits, t_end=n * dt)
    th0 = np.asarray(theta0, dtype=float)
    starts = np.arange(n) * dt
    ue = effective_inputs(shaped.tu, shaped.vu, starts, dt, th0[3] / th0[0])
    we = effective_inputs(shaped.tw, shaped.vw, starts, dt, th0[5] / th0[1])
    try:
        fit = fit_theta(ue, we, v, w, dt, iterations=15)
    except ValueError:
        return None
    ratio = fit.theta[[0, 1, 3, 5]] / th0[[0, 1, 3, 5]]
    if not np.all((ratio > 0.5) & (ratio < 2.0)):
        return None
    out = np.array(fit.theta, dtype=float)
    out[[2, 4]] = th0[[2, 4]]
    return out


# ---------------------------------------------------------------------------------------------
# Running the excitation


@dataclass(frozen=True)
class Marker:
    """A phase of the run began at SIP ``seq`` (its first command answered that SIP)."""

    seq: int
    name: str
    kind: str  # "recentre", "identify", "validate" or "end"


class Recentre:
    """Back to a pose (the start, or the next segment's start) on odometry: turn toward it
    (forward or backward, whichever needs less turning), drive with a proportional law, turn
    to its heading, then wait until the robot is at rest. Gains are low (the robot's lag is
    ~0.25 s plus a cycle)."""

    def __init__(self, *, pos_tol: float = 0.03, yaw_tol: float = 2.0 * _DEG,
                 u_max: float = 0.5, w_max: float = 2.0, k_pos: float = 1.8,
                 k_yaw: float = 2.0, rest_u: float = 0.02, rest_w: float = 0.08,
                 rest_cycles: int = 3) -> None:
        self.pos_tol, self.yaw_tol = pos_tol, yaw_tol
        self.u_max, self.w_max = u_max, w_max
        self.k_pos, self.k_yaw = k_pos, k_yaw
        self.rest_u, self.rest_w, self.rest_cycles = rest_u, rest_w, rest_cycles
        self.reset()

    def reset(self, goal: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.goal = goal
        self.phase = "go"
        self._rest = 0

    def _turn(self, err: float) -> float:
        w = max(-self.w_max, min(self.w_max, self.k_yaw * err))
        # at least 2 deg/s: RVEL counts whole degrees, and less would stall short of the goal
        return math.copysign(max(abs(w), 2.0 * _DEG), err)

    def step(self, x: float, y: float, yaw: float, v: float, w: float
             ) -> tuple[float, float, bool]:
        """Command for this cycle and whether the robot is back and at rest."""
        gx, gy, gyaw = self.goal
        dx, dy = gx - x, gy - y
        dist = math.hypot(dx, dy)
        if self.phase != "go" and dist > 2.5 * self.pos_tol:
            self.phase = "go"
        if self.phase == "go":
            if dist <= self.pos_tol:
                self.phase = "align"
            else:
                err = _wrap(math.atan2(dy, dx) - yaw)
                direction = 1.0
                if abs(err) > math.pi / 2:
                    err, direction = _wrap(err - math.pi), -1.0
                wc = self._turn(err)
                if abs(err) > 0.3:
                    return 0.0, wc, False
                uc = direction * min(self.k_pos * dist, self.u_max) * math.cos(err)
                return uc, wc, False
        err = _wrap(gyaw - yaw)
        if self.phase == "align":
            if abs(err) <= self.yaw_tol:
                self.phase = "settle"
                self._rest = 0
            else:
                return 0.0, self._turn(err), False
        if abs(err) > 2.0 * self.yaw_tol:
            self.phase = "align"
            return 0.0, self._turn(err), False
        self._rest = self._rest + 1 if abs(v) < self.rest_u and abs(w) < self.rest_w else 0
        return 0.0, 0.0, self._rest >= self.rest_cycles


@dataclass
class _Phase:
    kind: str
    segment: Segment | None
    name: str
    goal: tuple[float, float, float] = (0.0, 0.0, 0.0)


class ExcitationRunner:
    """The excitation as a state machine on SIPs: ``step(seq, x, y, yaw, v, w)`` gives the
    command for the cycle (or None when finished). Returns between segments; raises
    `SafetyError` if the axle centre leaves ``area.abort_half`` or a return takes longer than
    ``return_timeout_s``. ``on_marker(marker, index, count)`` is called at each phase start.

    Before the first circle segment it fits a preliminary theta to what it has seen and
    commanded so far (`preliminary_theta`) and plans the circles again for that robot
    (`replan_circles`): a robot 20 % more damped than nominal would otherwise circle at 0.7
    of the planned u*w, and a livelier one would drive its outer wheel past the speed limit.
    ``adapted_theta`` keeps the preliminary theta (None if there was none).
    """

    def __init__(self, plan: Plan, *, v_max: float, w_max: float,
                 recentre: Recentre | None = None, return_timeout_s: float = 30.0,
                 on_marker: Callable[[Marker, int, int], None] | None = None) -> None:
        self.plan = plan
        self.v_max, self.w_max = v_max, w_max
        self.recentre = recentre or Recentre()
        self.return_cycles = round(return_timeout_s / plan.dt)
        self.on_marker = on_marker
        self.phases: list[_Phase] = []
        for seg in plan.segments:
            self.phases.append(_Phase("recentre", None, f"return before {seg.name}", seg.start))
            self.phases.append(_Phase(seg.kind, seg, seg.name))
        self.phases.append(_Phase("recentre", None, "return to the start"))
        self.markers: list[Marker] = []
        self._index = -1
        self._start_seq = 0
        self.finished = False
        self.adapted_theta: FloatArray | None = None
        self._adapt_pending = any(s.circle is not None for s in plan.segments)
        self._history: dict[int, tuple[float, float, float, float]] = {}

    def _adapt(self) -> None:
        """Plan the circles again from a preliminary fit of the run so far."""
        self._adapt_pending = False
        if len(self._history) < 100:
            return
        seqs = np.array(sorted(self._history))
        rows = np.array([self._history[k] for k in seqs])
        full = np.arange(seqs[0], seqs[-1] + 1)
        v = np.interp(full, seqs, rows[:, 0])
        w = np.interp(full, seqs, rows[:, 1])
        # a command holds until the next one (a missed SIP got none)
        idx = np.searchsorted(seqs, full, side="right") - 1
        uc, wc = rows[idx, 2], rows[idx, 3]
        plan = self.plan
        limits = plan.limits or RampLimits(2.0, 2.0, 300 * _DEG, 300 * _DEG, 2.0, 300 * _DEG,
                                           plan.v_max, plan.w_max, plan.v_max, plan.w_max)
        theta = preliminary_theta(v, w, uc, wc, plan.dt, limits, plan.theta)
        if theta is None:
            return
        self.adapted_theta = theta
        for i, ph in enumerate(self.phases):
            if ph.segment is not None and ph.segment.circle is not None:
                new = replan_circles(plan, ph.segment, theta)
                if new is not None:
                    ph.segment = new
                    self.phases[i - 1].goal = new.start

    @property
    def phase(self) -> _Phase | None:
        return self.phases[self._index] if 0 <= self._index < len(self.phases) else None

    def _begin(self, index: int, seq: int) -> None:
        self._index = index
        self._start_seq = seq
        if index >= len(self.phases):
            marker = Marker(seq, "end", "end")
            self.finished = True
        else:
            ph = self.phases[index]
            marker = Marker(seq, ph.name, ph.kind)
            if ph.kind == "recentre":
                nxt = self.phases[index + 1].segment if index + 1 < len(self.phases) else None
                if self._adapt_pending and nxt is not None and nxt.circle is not None:
                    self._adapt()
                self.recentre.reset(ph.goal)
        self.markers.append(marker)
        if self.on_marker is not None:
            self.on_marker(marker, index, len(self.phases))

    def _check_area(self, x: float, y: float) -> None:
        ax, ay = self.plan.area.abort_half
        if abs(x) > ax or abs(y) > ay:
            ph = self.phase
            raise SafetyError(
                f"{ph.name if ph else 'start'}: the robot left the safe area: axle centre at "
                f"({x:+.2f}, {y:+.2f}) m, allowed "
                f"|x| <= {ax:.2f}, |y| <= {ay:.2f} m (space {self.plan.area.width_m:g}x"
                f"{self.plan.area.height_m:g} m, body radius {self.plan.area.body_radius_m:.2f} m)")

    def _clip(self, uc: float, wc: float) -> tuple[float, float]:
        return (max(-self.v_max, min(self.v_max, uc)), max(-self.w_max, min(self.w_max, wc)))

    def step(self, seq: int, x: float, y: float, yaw: float, v: float, w: float
             ) -> tuple[float, float] | None:
        if self.finished:
            return None
        self._check_area(x, y)
        if self._index < 0:
            self._begin(0, seq)
        cmd = self._command(seq, x, y, yaw, v, w)
        if cmd is not None:
            self._history[seq] = (v, w, cmd[0], cmd[1])
        return cmd

    def _command(self, seq: int, x: float, y: float, yaw: float, v: float, w: float
                 ) -> tuple[float, float] | None:
        while True:
            ph = self.phases[self._index]
            k = seq - self._start_seq
            if ph.segment is not None:
                if k < ph.segment.cycles:
                    return self._clip(float(ph.segment.uc[k]), float(ph.segment.wc[k]))
            else:
                uc, wc, done = self.recentre.step(x, y, yaw, v, w)
                if not done:
                    if k > self.return_cycles:
                        raise SafetyError(
                            f"{ph.name}: the robot did not get back to its start within "
                            f"{self.return_cycles * self.plan.dt:g} s (at ({x:+.2f}, {y:+.2f}) m, "
                            f"heading {math.degrees(yaw):+.0f} deg)")
                    return self._clip(uc, wc)
            self._begin(self._index + 1, seq)
            if self.finished:
                return None


# ---------------------------------------------------------------------------------------------
# Recordings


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

    def __init__(self, robot: str, source: str = "") -> None:
        self.robot = robot
        self.source = source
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


_STATE_TOPIC = re.compile(r"/([A-Za-z0-9_\-]+)/state")
_COMMAND_TOPIC = re.compile(r"/([A-Za-z0-9_\-]+)/command")
_RAW_TOPIC = re.compile(r"/([A-Za-z0-9_\-]+)/raw/(rx|tx)")
_COMMAND_BY_NAME: dict[str, type[P.Command]] = {
    "VEL": P.Vel, "RVEL": P.RVel, "ROTATE": P.Rotate, "STOP": P.Stop, "E_STOP": P.EStop,
    "ENABLE": P.Enable, "SETA": P.SetA, "SETRA": P.SetRA, "SETV": P.SetV, "SETRV": P.SetRV,
    "CLOSE": P.Close, "VEL2": P.Vel2, "MOVE": P.Move, "HEAD": P.Head, "DHEAD": P.DHead,
    "DCHEAD": P.DCHead, "PULSE": P.Pulse,
}


def recording_from_log(path: str | os.PathLike[str], robot: str | None = None) -> Recording:
    """Extract a `Recording` from an MCAP log written by `p3dx.link.Robot` (or this tool).

    States come from ``/<robot>/state``; commands from the raw ``/<robot>/raw/tx`` bytes
    decoded as the firmware would, or, in a log without raw bytes, from ``/<robot>/command``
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
    robots = sorted({m.group(1) for r in records if (m := _STATE_TOPIC.fullmatch(r.topic))})
    if not robots:
        raise CalibrationError(f"{name}: no /<robot>/state messages (a log of p3dx.link.Robot "
                               "or of p3dx calibrate is needed)")
    if robot is None:
        if len(robots) > 1:
            raise CalibrationError(f"{name}: several robots ({', '.join(robots)}); "
                                   "choose one with --name")
        robot = robots[0]
    elif robot not in robots:
        raise CalibrationError(f"{name}: no robot {robot!r} (robots: {', '.join(robots)})")
    b = RecordingBuilder(robot, source=name)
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


# ---------------------------------------------------------------------------------------------
# The fit


@dataclass(frozen=True)
class Validation:
    """Free-run simulation of the fitted model against measured velocities."""

    t: FloatArray
    u: FloatArray
    w: FloatArray
    u_sim: FloatArray
    w_sim: FloatArray

    @staticmethod
    def _r2(y: FloatArray, ys: FloatArray) -> float:
        tot = float(np.sum((y - y.mean()) ** 2))
        return 1.0 - float(np.sum((y - ys) ** 2)) / tot if tot > 0 else float("nan")

    @property
    def r2_u(self) -> float:
        return self._r2(self.u, self.u_sim)

    @property
    def r2_w(self) -> float:
        return self._r2(self.w, self.w_sim)

    @property
    def rms_u(self) -> float:
        return float(np.sqrt(np.mean((self.u - self.u_sim) ** 2)))

    @property
    def rms_w(self) -> float:
        return float(np.sqrt(np.mean((self.w - self.w_sim) ** 2)))

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0


@dataclass(frozen=True)
class Calibration:
    """Result of `calibrate`."""

    theta: FloatArray
    stderr: FloatArray
    fit: ThetaFit
    naive: ThetaFit | None  # the same fit with the raw commands as steps (ramps ignored)
    latency_s: float
    latency_estimated: bool
    dt: float
    limits: RampLimits  # the firmware's at the start of the recording
    accelerations: tuple[float, float, float, float]  # in force at the last motion command
    validation: Validation  # the held-out block
    in_sample: Validation  # the identification block, simulated the same way
    holdout: str  # how the held-out block was chosen
    robot: str
    source: str
    missing: int  # SIPs missing from the sequence (filled by interpolation)
    kernel_rounds: int


def _sip_times(rec: Recording) -> tuple[FloatArray, float, float]:
    """Measurement times on the arrival clock: ``t0 + T*seq``, T from a line fit, t0 from the
    earliest arrivals (delays only add). Raises if the SIP clock jumps (a reconnection)."""
    seq = rec.seq.astype(float)
    if len(seq) < 20:
        raise CalibrationError(f"{rec.source or rec.robot}: only {len(seq)} SIPs; "
                               "need at least 20")
    slope, _ = np.polyfit(seq, rec.t, 1)
    t0 = float(np.min(rec.t - slope * seq))
    resid = rec.t - (t0 + slope * seq)
    worst = int(np.argmax(resid))
    if resid[worst] > 0.5 * slope:
        raise CalibrationError(
            f"{rec.source or rec.robot}: the SIP timing jumps by {resid[worst] * 1000:.0f} ms "
            f"at t = {rec.t[worst] - rec.t[0]:.1f} s (SIP {rec.seq[worst]}): the link was "
            "interrupted or the robot restarted; calibrate from an uninterrupted run")
    return t0 + slope * seq, float(slope), t0


def _fill(rec: Recording) -> tuple[Recording, int]:
    """Make the sequence contiguous: missing SIPs get interpolated values (counted)."""
    seq = rec.seq
    keep = np.append(np.diff(seq) > 0, True)
    if not np.all(keep):
        rec = _select(rec, keep)
        seq = rec.seq
    full = np.arange(seq[0], seq[-1] + 1)
    missing = len(full) - len(seq)
    if missing == 0:
        return rec, 0
    if missing > 0.02 * len(full):
        raise CalibrationError(f"{rec.source or rec.robot}: {missing} of {len(full)} SIPs are "
                               "missing (more than 2 %); the link was too lossy")
    s = seq.astype(float)

    def fill(v: FloatArray) -> FloatArray:
        return np.interp(full, s, v)

    enabled = np.interp(full, s, rec.enabled.astype(float)) > 0.999
    return Recording(rec.robot, fill(rec.t), full.astype(np.int64), fill(rec.x), fill(rec.y),
                     fill(np.unwrap(rec.yaw)), fill(rec.v), fill(rec.w), enabled, rec.commands,
                     rec.config, rec.subtype, rec.markers, rec.source), missing


def _select(rec: Recording, mask: NDArray[np.bool_]) -> Recording:
    return Recording(rec.robot, rec.t[mask], rec.seq[mask], rec.x[mask], rec.y[mask],
                     rec.yaw[mask], rec.v[mask], rec.w[mask], rec.enabled[mask], rec.commands,
                     rec.config, rec.subtype, rec.markers, rec.source)


def _windows(rec: Recording, holdout_fraction: float) -> tuple[slice, slice, str]:
    """Sample slices (identification, validation) and a description of the hold-out."""
    seq = rec.seq
    on = np.flatnonzero(rec.enabled)
    if len(on) == 0:
        raise CalibrationError(f"{rec.source or rec.robot}: the motors were never enabled")
    lo = int(on[0])
    off_after = np.flatnonzero(~rec.enabled[lo:])
    end = lo + int(off_after[0]) if len(off_after) else len(seq)
    val = [m for m in rec.markers if m.kind == "validate"]
    if val:
        first = min(m.seq for m in val)
        later = [m.seq for m in rec.markers if m.seq > first and m.kind != "validate"]
        last = min(later) if later else int(seq[-1]) + 1
        a = int(np.searchsorted(seq, first))
        b = int(np.searchsorted(seq, last))
        a, b = max(a, lo), min(b, end)
        if b - a >= 20 and a - lo >= 40:
            return slice(lo, a), slice(a, b), "the run's validation segments"
    n = end - lo
    cut = lo + int(round(n * (1.0 - holdout_fraction)))
    return slice(lo, cut), slice(cut, end), f"the last {holdout_fraction:.0%} of the samples"


def _fit_once(rec: Recording, tm: FloatArray, dt: float, window: slice, limits: RampLimits,
              latency: float, kernel_theta: Sequence[float], iterations: int = 30,
              steps: bool = False) -> tuple[ThetaFit, Shaped]:
    shaped = shaped_setpoints(rec.commands, limits, latency, t_end=float(tm[-1]) + dt,
                              ramps=not steps)
    th = kernel_theta
    starts = tm[window]
    uc = effective_inputs(shaped.tu, shaped.vu, starts, dt, th[3] / th[0])
    wc = effective_inputs(shaped.tw, shaped.vw, starts, dt, th[5] / th[1])
    try:
        fit = fit_theta(uc, wc, rec.v[window], rec.w[window], dt, iterations=iterations)
    except ValueError as exc:
        raise CalibrationError(f"{rec.source or rec.robot}: {exc}") from None
    return fit, shaped


def _cost(fit: ThetaFit, rec: Recording, window: slice) -> float:
    vu = float(np.var(rec.v[window])) or 1.0
    vw = float(np.var(rec.w[window])) or 1.0
    return fit.rms_u ** 2 / vu + fit.rms_w ** 2 / vw


def _estimate_latency(cost: Callable[[float], float], max_latency_s: float) -> float:
    """The latency in [0, max] that minimises ``cost``: a grid every 10 ms, then
    golden-section search between the best point's neighbours (to about 0.2 ms)."""
    grid = np.linspace(0.0, max_latency_s, max(3, round(max_latency_s / 0.01) + 1))
    costs = [cost(float(L)) for L in grid]
    i = int(np.argmin(costs))
    lo, hi = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, len(grid) - 1)])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = cost(a), cost(b)
    while hi - lo > 2e-4:
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = cost(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = cost(b)
    best, best_cost = (a, fa) if fa < fb else (b, fb)
    return best if best_cost < costs[i] else float(grid[i])


def _initial_limits(rec: Recording, params: RobotParams) -> RampLimits:
    if rec.config is not None:
        return RampLimits.from_config(rec.config, params)
    return RampLimits.from_params(params)


def calibrate(rec: Recording, params: RobotParams, *, latency_s: float | None = None,
              holdout_fraction: float = 0.25, max_latency_s: float = 0.2,
              kernel_rounds: int = 4) -> Calibration:
    """Fit theta to ``rec`` (see the module docstring) and validate it on held-out data.

    ``params``: the robot's parameters (nominal theta for the first kernel, FLASH defaults
    when the recording has no CONFIG packet). ``latency_s``: delay from a command's write to
    its effect, relative to the SIP measurement grid; None estimates it in
    [0, ``max_latency_s``] by the residual. Held out: the run's validation segments if the
    recording has markers, else the last ``holdout_fraction`` of the samples.
    """
    rec, missing = _fill(rec)
    tm, dt, _ = _sip_times(rec)
    fit_w, val_w, holdout = _windows(rec, holdout_fraction)
    if fit_w.stop - fit_w.start < 40 or val_w.stop - val_w.start < 20:
        raise CalibrationError(f"{rec.source or rec.robot}: too little data with the motors on "
                               f"({fit_w.stop - fit_w.start} samples to fit, "
                               f"{val_w.stop - val_w.start} to validate)")
    limits = _initial_limits(rec, params)
    u_fit, w_fit = rec.v[fit_w], rec.w[fit_w]
    if np.std(u_fit) < 0.02 or np.std(w_fit) < 0.05:
        raise CalibrationError(
            f"{rec.source or rec.robot}: the data do not excite the model (std of u "
            f"{np.std(u_fit):.3f} m/s, of w {np.std(w_fit):.3f} rad/s): drive and turn "
            "with steps of both")
    theta0 = np.asarray(params.theta, dtype=float)
    t_lo, t_hi = float(tm[fit_w.start]), float(tm[val_w.stop - 1])
    odd = [t for t in shaped_setpoints(rec.commands, limits).unsupported if t_lo <= t <= t_hi]
    if odd:
        raise CalibrationError(
            f"{rec.source or rec.robot}: {len(odd)} VEL2/MOVE/HEAD commands in the data (first "
            f"at t = {odd[0] - float(tm[0]):.1f} s); the fit models VEL/RVEL only")

    estimated = latency_s is None
    if latency_s is None:
        def cost(L: float) -> float:
            try:
                return _cost(_fit_once(rec, tm, dt, fit_w, limits, L, theta0, 10)[0], rec, fit_w)
            except CalibrationError:  # a delay so wrong that the data fit no first-order model
                return math.inf

        latency_s = _estimate_latency(cost, max_latency_s)
    if not (math.isfinite(latency_s) and latency_s >= 0):
        raise CalibrationError(f"latency: expected seconds >= 0, got {latency_s!r}")

    kernel = theta0
    fit, shaped = _fit_once(rec, tm, dt, fit_w, limits, latency_s, kernel)
    rounds = 1
    for _ in range(kernel_rounds - 1):
        if np.all(np.abs(fit.theta - kernel) <= 1e-5 * np.abs(kernel) + 1e-9):
            break
        kernel = fit.theta
        fit, shaped = _fit_once(rec, tm, dt, fit_w, limits, latency_s, kernel)
        rounds += 1
    try:
        naive: ThetaFit | None = _fit_once(rec, tm, dt, fit_w, limits, latency_s, kernel,
                                           steps=True)[0]
    except CalibrationError:
        naive = None

    def sim(window: slice) -> Validation:
        n = window.stop - window.start
        us, ws = simulate_velocities(fit.theta, shaped, float(tm[window.start]), dt, n,
                                     float(rec.v[window.start]), float(rec.w[window.start]))
        return Validation(tm[window] - tm[0], rec.v[window], rec.w[window], us, ws)

    return Calibration(
        theta=fit.theta, stderr=fit.stderr, fit=fit, naive=naive, latency_s=float(latency_s),
        latency_estimated=estimated, dt=dt, limits=limits,
        accelerations=shaped.accelerations, validation=sim(val_w),
        in_sample=sim(fit_w), holdout=holdout, robot=rec.robot, source=rec.source,
        missing=missing, kernel_rounds=rounds)


# ---------------------------------------------------------------------------------------------
# Report


def theta_errors(estimate: Sequence[float], truth: Sequence[float]) -> list[float]:
    """Errors as the targets state them: relative for theta1, 2, 4, 6; absolute for 3, 5."""
    est, tru = np.asarray(estimate, float), np.asarray(truth, float)
    return [float((est[i] - tru[i]) / tru[i]) if i in (0, 1, 3, 5) else float(est[i] - tru[i])
            for i in range(6)]


def calibrated_params(base: RobotParams, cal: Calibration) -> RobotParams:
    """``base`` with the identified theta and its standard errors."""
    return base.replace(theta=tuple(float(v) for v in cal.theta),
                        theta_std=tuple(float(v) for v in cal.stderr))


def yaml_comment(cal: Calibration, *, when: str, excitation_s: float | None = None) -> str:
    """The header a calibrated params file carries: method, data, residuals, validation."""
    v = cal.validation
    lines = [
        f"theta identified by p3dx calibrate, {when}, robot {cal.robot}"
        + (f", from {cal.source}" if cal.source else ""),
        "method: output-error least squares on eq. (1)'s u and omega rows from the SIP "
        "velocities (p3dx.control.model.fit_theta),",
        "  inputs = the firmware's shaped setpoints: VEL/RVEL as sent, ramped at the working "
        f"accelerations ({cal.accelerations[0]:g} m/s^2, "
        f"{math.degrees(cal.accelerations[2]):.4g} deg/s^2 at the last command),",
        f"  command latency {cal.latency_s * 1000:.1f} ms "
        f"({'estimated' if cal.latency_estimated else 'given'}), SIP cycle "
        f"{cal.dt * 1000:.2f} ms" + (f", excitation {excitation_s:.1f} s" if excitation_s else ""),
        f"fit: {cal.fit.samples} samples ({cal.fit.samples * cal.dt:.1f} s), residual RMS "
        f"u {cal.fit.rms_u * 1000:.2f} mm/s, omega {math.degrees(cal.fit.rms_w):.2f} deg/s",
        f"held out ({cal.holdout}): {len(v.t)} samples ({len(v.t) * cal.dt:.1f} s), "
        f"simulated vs measured R^2 u {v.r2_u:.4f}, omega {v.r2_w:.4f}; RMS "
        f"u {v.rms_u * 1000:.2f} mm/s, omega {math.degrees(v.rms_w):.2f} deg/s",
        "theta_std: standard errors of the fit (white-noise assumption: optimistic if the "
        "robot has process noise)",
    ]
    return "\n".join(lines)


def format_report(cal: Calibration, *, nominal: Sequence[float] = THETA_PAPER,
                  truth: Sequence[float] | None = None,
                  excitation_s: float | None = None) -> str:
    """A human-readable table of the result."""
    head = f"  {'':8}{'nominal':>13}{'estimate':>13}{'std err':>11}"
    if truth is not None:
        head += f"{'true':>13}{'error':>10}"
        errs = theta_errors(cal.theta, truth)
    out = [f"theta of {cal.robot}" + (f" from {cal.source}" if cal.source else ""), head]
    for i in range(6):
        row = (f"  theta{i + 1:<3}{nominal[i]:>13.6g}{cal.theta[i]:>13.6g}"
               f"{cal.stderr[i]:>11.2g}")
        if truth is not None:
            e = errs[i]
            row += f"{truth[i]:>13.6g}" + (f"{e * 100:>9.2f}%" if i in (0, 1, 3, 5)
                                           else f"{e:>+10.5f}")
        out.append(row)
    v = cal.validation
    tail = [
        f"  fit: {cal.fit.samples} samples, residual RMS u {cal.fit.rms_u * 1000:.2f} mm/s, "
        f"omega {math.degrees(cal.fit.rms_w):.2f} deg/s; command latency "
        f"{cal.latency_s * 1000:.1f} ms ({'estimated' if cal.latency_estimated else 'given'})",
    ]
    if cal.naive is not None:
        tail.append(f"  (ignoring the firmware ramps: RMS u {cal.naive.rms_u * 1000:.2f} mm/s, "
                    f"omega {math.degrees(cal.naive.rms_w):.2f} deg/s)")
    tail.append(f"  held out ({cal.holdout}, {len(v.t) * cal.dt:.1f} s): R^2 u {v.r2_u:.4f}, "
                f"omega {v.r2_w:.4f}; RMS u {v.rms_u * 1000:.2f} mm/s, "
                f"omega {math.degrees(v.rms_w):.2f} deg/s")
    if excitation_s is not None:
        tail.append(f"  excitation: {excitation_s:.1f} s")
    if cal.missing:
        tail.append(f"  {cal.missing} missing SIPs were interpolated")
    return "\n".join(out + tail)

