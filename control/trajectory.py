"""Reference trajectories for the leader: segments placed one after another in time.

A :class:`Reference` is a start pose and a sequence of segments (:class:`Line`,
:class:`Circle`, :class:`Eight`, :class:`Lemniscate`, :class:`Hold`, :class:`Turn`); the
helper :func:`polyline` builds waypoint paths with stops and turns at the corners (the
paper's right-angle experiment). ``Reference.sample(t)`` gives a :class:`RefPoint` at any
time ``t`` (a float or an array of times).

Placement. Each segment starts at the pose (position and heading) where the previous one
ended, the first one at the reference's start pose, unless the segment is given its own
start (``Line(start=...)``, ``Circle(centre=...)``, ``Eight(start=...)``,
``Lemniscate(centre=...)``, ``Hold(position=...)``): then the reference jumps there, which is
the caller's choice. Headings likewise carry over unless given. Before t = 0 the reference
holds the first segment's start pose; after the last segment it holds the final pose.

Headings: for moving segments ``psi`` is the direction of travel and ``w`` its rate; for
:class:`Hold` the held heading (w = 0); :class:`Turn` turns on the spot with a smoothstep
profile. ``moving`` is False during holds and turns (the metrics exclude those).
Units SI; angles in rad, counter-clockwise from +x.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .model import wrap_angle

FloatArray = NDArray[np.float64]

# (x, y, vx, vy, psi, w) as arrays over local times tau in [0, duration].
_Kinematics = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]


class RefPoint(NamedTuple):
    """A reference sample. Fields are floats (``moving`` a bool) for a scalar t, arrays of
    t's shape for an array of times."""

    x: FloatArray
    y: FloatArray
    vx: FloatArray
    vy: FloatArray
    psi: FloatArray
    w: FloatArray
    moving: NDArray[np.bool_]


class _Placed(NamedTuple):
    duration: float
    moving: bool
    evaluate: Callable[[FloatArray], _Kinematics]
    end_xy: tuple[float, float]
    end_heading: float


def _positive(value: float, what: str) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{what} must be a number > 0, got {value!r}")
    return float(value)


def _nonnegative(value: float, what: str) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{what} must be a number >= 0, got {value!r}")
    return float(value)


def _xy(value: ArrayLike, what: str) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be a finite (x, y) pair, got {value!r}")
    return float(arr[0]), float(arr[1])


def _hold_at(
    x: float, y: float, psi: float, tau: FloatArray
) -> _Kinematics:
    zero = np.zeros_like(tau)
    return zero + x, zero + y, zero, zero.copy(), zero + psi, zero.copy()


@dataclass(frozen=True)
class Line:
    """Straight line at constant ``speed`` for ``duration`` s or ``length`` m (give one).

    ``heading`` defaults to the previous heading, ``start`` to the previous end.
    """

    speed: float
    duration: float | None = None
    length: float | None = None
    heading: float | None = None
    start: tuple[float, float] | None = None

    def _place(self, start: tuple[float, float], heading: float) -> _Placed:
        speed = _nonnegative(self.speed, "Line.speed")
        if (self.duration is None) == (self.length is None):
            raise ValueError("Line: give exactly one of duration and length")
        if self.duration is not None:
            duration = _nonnegative(self.duration, "Line.duration")
        else:
            length = _nonnegative(self.length, "Line.length")  # type: ignore[arg-type]
            if length > 0 and speed == 0:
                raise ValueError("Line: a length needs a speed > 0")
            duration = length / speed if length > 0 else 0.0
        x0, y0 = start if self.start is None else _xy(self.start, "Line.start")
        h = heading if self.heading is None else float(self.heading)
        vx, vy = speed * math.cos(h), speed * math.sin(h)

        def evaluate(tau: FloatArray) -> _Kinematics:
            zero = np.zeros_like(tau)
            return x0 + vx * tau, y0 + vy * tau, zero + vx, zero + vy, zero + h, zero.copy()

        end = (x0 + vx * duration, y0 + vy * duration)
        return _Placed(duration, speed > 0, evaluate, end, h)


@dataclass(frozen=True)
class Circle:
    """Arc of a circle at constant ``speed``, for ``duration`` s or ``turns`` (give one).

    ``direction`` +1 counter-clockwise (left turn), -1 clockwise. Placement: with ``centre``
    the arc starts at ``centre + radius*(cos, sin)(start_angle)`` (start_angle default 0);
    without it, at the previous end, with the centre at ``start - radius*(cos, sin)
    (start_angle)`` if start_angle is given, else tangent to the previous heading.
    Turn rate ``w = direction*speed/radius``.
    """

    radius: float
    speed: float
    duration: float | None = None
    turns: float | None = None
    direction: int = 1
    start_angle: float | None = None
    centre: tuple[float, float] | None = None

    def _place(self, start: tuple[float, float], heading: float) -> _Placed:
        radius = _positive(self.radius, "Circle.radius")
        speed = _positive(self.speed, "Circle.speed")
        if self.direction not in (1, -1):
            raise ValueError(f"Circle.direction must be +1 or -1, got {self.direction!r}")
        d = float(self.direction)
        if (self.duration is None) == (self.turns is None):
            raise ValueError("Circle: give exactly one of duration and turns")
        if self.duration is not None:
            duration = _nonnegative(self.duration, "Circle.duration")
        else:
            turns = _nonnegative(self.turns, "Circle.turns")  # type: ignore[arg-type]
            duration = turns * 2.0 * math.pi * radius / speed
        if self.centre is not None:
            cx, cy = _xy(self.centre, "Circle.centre")
            phi0 = 0.0 if self.start_angle is None else float(self.start_angle)
        elif self.start_angle is not None:
            phi0 = float(self.start_angle)
            cx, cy = start[0] - radius * math.cos(phi0), start[1] - radius * math.sin(phi0)
        else:
            cx = start[0] - d * radius * math.sin(heading)
            cy = start[1] + d * radius * math.cos(heading)
            phi0 = heading - d * 0.5 * math.pi
        rate = d * speed / radius
        evaluate = _arc(cx, cy, radius, phi0, rate)
        end = evaluate(np.array([duration]))
        return _Placed(duration, True, evaluate, (end[0][0], end[1][0]), end[4][0])


def _arc(
    cx: float, cy: float, radius: float, phi0: float, rate: float
) -> Callable[[FloatArray], _Kinematics]:
    d = math.copysign(1.0, rate)

    def evaluate(tau: FloatArray) -> _Kinematics:
        ang = phi0 + rate * tau
        c, s = np.cos(ang), np.sin(ang)
        return (
            cx + radius * c,
            cy + radius * s,
            -radius * rate * s,
            radius * rate * c,
            wrap_angle(ang + d * 0.5 * np.pi),
            np.full_like(tau, rate),
        )

    return evaluate


@dataclass(frozen=True)
class Eight:
    """Figure eight of two tangent circles of ``radius``: a counter-clockwise circle on the
    left of the start heading, then a clockwise one on the right, ``laps`` times (fractions
    allowed). They touch at the start point, where the heading is continuous. Turn rate
    +-speed/radius. ``heading`` defaults to the previous heading, ``start`` to the previous
    end."""

    radius: float
    speed: float
    laps: float = 1.0
    heading: float | None = None
    start: tuple[float, float] | None = None

    def _place(self, start: tuple[float, float], heading: float) -> _Placed:
        radius = _positive(self.radius, "Eight.radius")
        speed = _positive(self.speed, "Eight.speed")
        laps = _nonnegative(self.laps, "Eight.laps")
        x0, y0 = start if self.start is None else _xy(self.start, "Eight.start")
        h = heading if self.heading is None else float(self.heading)
        half = 2.0 * math.pi * radius / speed  # one circle
        nx, ny = -math.sin(h), math.cos(h)  # left normal
        left = _arc(x0 + radius * nx, y0 + radius * ny, radius, h - 0.5 * math.pi, speed / radius)
        right = _arc(
            x0 - radius * nx, y0 - radius * ny, radius, h + 0.5 * math.pi, -speed / radius
        )

        def evaluate(tau: FloatArray) -> _Kinematics:
            local = np.mod(tau, 2.0 * half)
            # The end of a whole number of laps is the start point, not the next lap's start.
            local = np.where((tau > 0) & (local == 0.0), 2.0 * half, local)
            on_right = local >= half
            a = left(local)
            b = right(local - half)
            return tuple(np.where(on_right, bi, ai) for ai, bi in zip(a, b, strict=True))  # type: ignore[return-value]

        duration = laps * 2.0 * half
        end = evaluate(np.array([duration]))
        return _Placed(duration, True, evaluate, (end[0][0], end[1][0]), end[4][0])


@dataclass(frozen=True)
class Lemniscate:
    """Lemniscate at constant ``speed``, ``laps`` times, of half-width ``half_width`` (m).

    ``kind="gerono"``: (x, y) = A (sin s, sin s cos s), half-height A/2;
    ``kind="bernoulli"``: (x, y) = A (sin s, sin s cos s) / (1 + cos^2 s), half-height
    A/(2 sqrt 2). The path starts at the crossing point (``centre``, default the previous
    end) heading along ``heading`` (default the previous heading), first round the lobe on
    the left of that heading. It is traversed at constant speed (arc length found once by
    Gauss quadrature, inverted by Hermite interpolation: position error ~1e-9 of A).
    """

    half_width: float
    speed: float
    laps: float = 1.0
    kind: Literal["gerono", "bernoulli"] = "gerono"
    heading: float | None = None
    centre: tuple[float, float] | None = None

    def _place(self, start: tuple[float, float], heading: float) -> _Placed:
        amp = _positive(self.half_width, "Lemniscate.half_width")
        speed = _positive(self.speed, "Lemniscate.speed")
        laps = _nonnegative(self.laps, "Lemniscate.laps")
        if self.kind not in ("gerono", "bernoulli"):
            raise ValueError(
                f"Lemniscate.kind must be 'gerono' or 'bernoulli', got {self.kind!r}"
            )
        x0, y0 = start if self.centre is None else _xy(self.centre, "Lemniscate.centre")
        h = heading if self.heading is None else float(self.heading)
        # The canonical curve leaves the crossing at +45 deg into the x > 0 lobe, which is on
        # the right of the direction of travel. Mirror y so that the first lobe is on the left
        # (like Eight), then rotate so the start heading is h.
        curve = _lemniscate_curve(self.kind)
        table = _ArcTable(curve)
        length = amp * table.length
        rot = h + 0.25 * math.pi  # after mirroring, the start direction is -45 deg
        cr, sr = math.cos(rot), math.sin(rot)

        def evaluate(tau: FloatArray) -> _Kinematics:
            sigma = np.mod(speed * tau / amp, table.length)
            sigma = np.where((tau > 0) & (sigma == 0.0), table.length, sigma)
            s = table.parameter(sigma)
            px, py, dx, dy, ddx, ddy = curve(s)
            py, dy, ddy = -py, -dy, -ddy  # mirror
            norm = np.hypot(dx, dy)
            tx, ty = dx / norm, dy / norm
            kappa = (dx * ddy - dy * ddx) / norm**3 / amp
            wx, wy = cr * tx - sr * ty, sr * tx + cr * ty
            return (
                x0 + amp * (cr * px - sr * py),
                y0 + amp * (sr * px + cr * py),
                speed * wx,
                speed * wy,
                np.arctan2(wy, wx),
                speed * kappa,
            )

        duration = laps * length / speed
        end = evaluate(np.array([duration]))
        return _Placed(duration, True, evaluate, (end[0][0], end[1][0]), end[4][0])


def _lemniscate_curve(
    kind: str,
) -> Callable[[FloatArray], _Kinematics]:
    """Unit-amplitude curve: s -> (x, y, x', y', x'', y'')."""
    if kind == "gerono":

        def gerono(s: FloatArray) -> _Kinematics:
            sn, cs = np.sin(s), np.cos(s)
            s2, c2 = np.sin(2 * s), np.cos(2 * s)
            return sn, 0.5 * s2, cs, c2, -sn, -2.0 * s2

        return gerono

    def bernoulli(s: FloatArray) -> _Kinematics:
        sn, cs = np.sin(s), np.cos(s)
        den = 1.0 + cs * cs
        dden = -2.0 * sn * cs
        ddden = -2.0 * (cs * cs - sn * sn)
        nx, dnx, ddnx = sn, cs, -sn
        ny, dny, ddny = sn * cs, cs * cs - sn * sn, -4.0 * sn * cs

        def quotient(n: FloatArray, dn: FloatArray, ddn: FloatArray) -> tuple[FloatArray, ...]:
            q = n / den
            dq = (dn - q * dden) / den
            ddq = (ddn - 2.0 * dq * dden - q * ddden) / den
            return q, dq, ddq

        x, dx, ddx = quotient(nx, dnx, ddnx)
        y, dy, ddy = quotient(ny, dny, ddny)
        return x, y, dx, dy, ddx, ddy

    return bernoulli


class _ArcTable:
    """Arc length of a closed curve over s in [0, 2 pi] and its inverse."""

    _INTERVALS = 1024

    def __init__(self, curve: Callable[[FloatArray], _Kinematics]) -> None:
        nodes = np.linspace(0.0, 2.0 * math.pi, self._INTERVALS + 1)
        gx, gw = np.polynomial.legendre.leggauss(6)
        h = nodes[1] - nodes[0]
        mids = 0.5 * (nodes[:-1] + nodes[1:])
        pts = mids[:, None] + 0.5 * h * gx[None, :]
        _, _, dx, dy, _, _ = curve(pts)
        seg = 0.5 * h * (np.hypot(dx, dy) @ gw)
        self.sigma = np.concatenate([[0.0], np.cumsum(seg)])
        self.s = nodes
        _, _, dx, dy, _, _ = curve(nodes)
        self.slope = 1.0 / np.hypot(dx, dy)  # ds/dsigma at the nodes
        self.length = float(self.sigma[-1])

    def parameter(self, sigma: FloatArray) -> FloatArray:
        """s at arc length sigma (cubic Hermite in sigma with the exact slopes)."""
        j = np.clip(np.searchsorted(self.sigma, sigma, side="right") - 1, 0, self._INTERVALS - 1)
        s0, s1 = self.sigma[j], self.sigma[j + 1]
        dsig = s1 - s0
        t = (sigma - s0) / dsig
        t2, t3 = t * t, t * t * t
        h00 = 2 * t3 - 3 * t2 + 1
        h10 = t3 - 2 * t2 + t
        h01 = -2 * t3 + 3 * t2
        h11 = t3 - t2
        return (
            h00 * self.s[j]
            + h10 * dsig * self.slope[j]
            + h01 * self.s[j + 1]
            + h11 * dsig * self.slope[j + 1]
        )


@dataclass(frozen=True)
class Hold:
    """Stand still for ``duration`` s at ``position`` (default the previous end) with
    ``heading`` (default the previous heading). Not moving.

    With ``turn_rate`` (rad/s, peak) a new heading is reached by turning on the spot the
    shorter way, with a smoothstep profile as in :class:`Turn`, over 1.5 * angle / turn_rate
    (or the whole hold, if that is shorter); without it the heading jumps at the start."""

    duration: float
    heading: float | None = None
    position: tuple[float, float] | None = None
    turn_rate: float | None = None

    def _place(self, start: tuple[float, float], heading: float) -> _Placed:
        duration = _nonnegative(self.duration, "Hold.duration")
        x0, y0 = start if self.position is None else _xy(self.position, "Hold.position")
        h = heading if self.heading is None else float(wrap_angle(self.heading))
        delta = float(wrap_angle(h - heading))
        if self.turn_rate is None or delta == 0.0 or duration == 0.0:

            def evaluate(tau: FloatArray) -> _Kinematics:
                return _hold_at(x0, y0, h, tau)

            return _Placed(duration, False, evaluate, (x0, y0), h)
        rate = _positive(self.turn_rate, "Hold.turn_rate")
        turn = min(duration, 1.5 * abs(delta) / rate)
        h0 = heading

        def turning(tau: FloatArray) -> _Kinematics:
            s = np.clip(tau / turn, 0.0, 1.0)
            x, y, vx, vy, _, _ = _hold_at(x0, y0, 0.0, tau)
            psi = wrap_angle(h0 + delta * s * s * (3.0 - 2.0 * s))
            return x, y, vx, vy, psi, 6.0 * delta * s * (1.0 - s) / turn

        return _Placed(duration, False, turning, (x0, y0), float(wrap_angle(h0 + delta)))


@dataclass(frozen=True)
class Turn:
    """Turn on the spot to ``heading`` (the shorter way round) in ``duration`` s, with a
    smoothstep profile: the rate starts and ends at zero and peaks at 1.5 * angle/duration.
    Not moving (the position is held)."""

    heading: float
    duration: float

    def _place(self, start: tuple[float, float], heading: float) -> _Placed:
        duration = _nonnegative(self.duration, "Turn.duration")
        delta = float(wrap_angle(float(self.heading) - heading))
        if duration == 0 and delta != 0:
            raise ValueError("Turn: a turn needs a duration > 0")
        x0, y0 = start
        h0 = heading

        def evaluate(tau: FloatArray) -> _Kinematics:
            s = np.clip(tau / duration, 0.0, 1.0) if duration > 0 else np.ones_like(tau)
            x, y, vx, vy, _, _ = _hold_at(x0, y0, 0.0, tau)
            psi = wrap_angle(h0 + delta * s * s * (3.0 - 2.0 * s))
            rate = 6.0 * delta * s * (1.0 - s) / duration if duration > 0 else np.zeros_like(tau)
            return x, y, vx, vy, psi, rate

        return _Placed(duration, False, evaluate, start, float(wrap_angle(h0 + delta)))


Segment = Line | Circle | Eight | Lemniscate | Hold | Turn


def polyline(
    points: ArrayLike,
    speed: float,
    *,
    pause: float = 0.0,
    turn_rate: float | None = None,
    final_heading: float | None = None,
) -> list[Segment]:
    """Segments through the waypoints ``points`` ``(K, 2)`` at ``speed``.

    The first line starts at ``points[0]`` (its own start). At each inner corner the
    reference stops for ``pause`` s (if > 0) and, if ``turn_rate`` (rad/s, peak) is given,
    turns on the spot to the next leg's heading (:class:`Turn`); with neither it drives
    through the corner and the heading jumps. At the end it turns to ``final_heading`` if
    given (``turn_rate`` default 0.5 rad/s then). The right-angle experiment of the paper:
    ``polyline([(-1, 0), (8, 0), (8, -5)], 0.245, pause=1, turn_rate=0.3)``.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        raise ValueError(f"polyline: points must be K >= 2 finite (x, y) pairs, got {points!r}")
    speed = _positive(speed, "polyline speed")
    pause = _nonnegative(pause, "polyline pause")
    if turn_rate is not None:
        turn_rate = _positive(turn_rate, "polyline turn_rate")
    legs = np.diff(pts, axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    if np.any(lengths == 0):
        raise ValueError("polyline: consecutive points must differ")
    headings = np.arctan2(legs[:, 1], legs[:, 0])
    out: list[Segment] = []
    for i, (length, h) in enumerate(zip(lengths, headings, strict=True)):
        if i > 0:
            if pause > 0:
                out.append(Hold(pause))
            if turn_rate is not None:
                angle = abs(float(wrap_angle(h - headings[i - 1])))
                out.append(Turn(float(h), 1.5 * angle / turn_rate))
        out.append(
            Line(
                speed,
                length=float(length),
                heading=float(h),
                start=(float(pts[0, 0]), float(pts[0, 1])) if i == 0 else None,
            )
        )
    if final_heading is not None:
        rate = 0.5 if turn_rate is None else turn_rate
        angle = abs(float(wrap_angle(final_heading - headings[-1])))
        if pause > 0:
            out.append(Hold(pause))
        out.append(Turn(float(final_heading), 1.5 * angle / rate))
    return out


class Reference:
    """Segments placed one after another in time from a start pose (see the module doc).

    >>> ref = Reference([Circle(5.0, 0.2625, turns=1)], start=(0.0, 0.0), heading=0.0)
    >>> ref.sample(0.0).w  # doctest: +ELLIPSIS
    0.0525...
    """

    def __init__(
        self,
        segments: Sequence[Segment],
        start: tuple[float, float] = (0.0, 0.0),
        heading: float = 0.0,
    ) -> None:
        pos = _xy(start, "Reference start")
        h = float(wrap_angle(heading))
        self.start_pose = (pos[0], pos[1], h)
        #: the start and heading the segments were placed from (to place others alike)
        self.placed_from = (pos, h)
        placed: list[_Placed] = []
        for i, seg in enumerate(segments):
            place = getattr(seg, "_place", None)
            if place is None:
                raise ValueError(f"Reference: segment {i} is not a segment: {seg!r}")
            p = place(pos, h)
            placed.append(p)
            pos, h = p.end_xy, float(wrap_angle(p.end_heading))
        if placed:
            # Before t = 0, hold where the first segment starts (it may have its own start).
            first = placed[0].evaluate(np.zeros(1))
            self.start_pose = (float(first[0][0]), float(first[1][0]), float(first[4][0]))
        self.segments = tuple(segments)
        self._placed = tuple(placed)
        self._starts = np.concatenate(
            [[0.0], np.cumsum([p.duration for p in placed])]
        )
        self._starts_list = self._starts.tolist()
        self.end_pose = (pos[0], pos[1], h)

    @property
    def duration(self) -> float:
        """Total duration of the segments, s."""
        return float(self._starts[-1])

    @property
    def segment_starts(self) -> FloatArray:
        """Start time of each segment, s (and the end time last)."""
        return self._starts.copy()

    @property
    def phase_changes(self) -> FloatArray:
        """The times the reference starts or stops moving, sorted: between segments that
        differ, and its start and end where a moving segment is there (it is held before
        and after)."""
        phases = [False, *(p.moving for p in self._placed), False]
        return np.array([float(self._starts[i]) for i in range(len(self._starts))
                         if phases[i] != phases[i + 1]])

    def moving_at(self, t: float) -> bool:
        """``sample(t).moving`` for one time, without evaluating the pose (a controller asks
        it every sample)."""
        starts = self._starts
        if not 0.0 <= t < starts[-1]:
            return False
        return self._placed[bisect.bisect_right(self._starts_list, t) - 1].moving

    def sample(self, t: ArrayLike) -> RefPoint:
        """The reference at time(s) ``t``: scalar t gives floats, an array gives arrays."""
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        flat = tt.ravel()
        out = [np.empty_like(flat) for _ in range(6)]
        moving = np.zeros(flat.shape, dtype=bool)

        before = flat < 0.0
        after = flat >= self._starts[-1]
        idx = np.searchsorted(self._starts, flat, side="right") - 1
        for mask, pose in ((before, self.start_pose), (after, self.end_pose)):
            if np.any(mask):
                vals = _hold_at(pose[0], pose[1], pose[2], flat[mask])
                for o, v in zip(out, vals, strict=True):
                    o[mask] = v
        inside = ~(before | after)
        for i in np.unique(idx[inside]):
            mask = inside & (idx == i)
            seg = self._placed[i]
            vals = seg.evaluate(flat[mask] - self._starts[i])
            for o, v in zip(out, vals, strict=True):
                o[mask] = v
            moving[mask] = seg.moving
        out[4] = wrap_angle(out[4])
        if scalar:
            return RefPoint(*(float(o[0]) for o in out), bool(moving[0]))  # type: ignore[arg-type]
        shape = tt.shape
        return RefPoint(*(o.reshape(shape) for o in out), moving.reshape(shape))
