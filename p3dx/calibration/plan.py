"""The excitation: the free area and the plan of segments played in it.

`Area` is the free rectangle the user gives (the robot starts at its centre facing +x along
the width). `plan_excitation` builds steps and sweeps of u and w, held circles forward and
backward, left and right (theta3 and, above all, theta5), random steps and a held-out
validation block; each segment is simulated through the firmware's ramps at the nominal
theta and at robots 20 % off, and scaled down until its path stays in the area.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from p3dx import protocol as P
from p3dx.calibration.errors import CalibrationError
from p3dx.calibration.ramps import RampLimits, effective_inputs, shaped_setpoints, simulate_states
from p3dx.control.model import THETA_PAPER, fit_theta
from p3dx.params import RobotParams

FloatArray = NDArray[np.float64]

_DEG = math.pi / 180.0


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
    states = simulate_states(theta, a, state0, 0.0, dt / substeps, n_cycles * substeps, shaped)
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
