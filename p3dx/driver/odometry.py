"""Odometry from the SIP's raw counters (PROTOCOL.md 4.2), as ARIA integrates it.

XPOS and YPOS are 15-bit counters that wrap, THPOS is the heading in 1/4096 turn; the pose
is the axle centre, relative to the first SIP and offset by the initial pose, and it keeps
going across reconnections (the next SIP after a loss re-defines the raw origin).
"""

from __future__ import annotations

import math

_TWO_PI = 2.0 * math.pi


def wrap(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle + math.pi) % _TWO_PI - math.pi


def heading_period(angle_conv: float) -> int:
    """THPOS units per turn: 4096 on every Pioneer (a .p file's rounded 0.00153 still means
    4096 units); other factors give their own period."""
    units = _TWO_PI / angle_conv
    return 4096 if abs(units - 4096) < 0.01 * 4096 else max(2, round(units))


def _unwrap15(delta: int) -> int:
    # A 15-bit counter moves far less than a quarter of its range between two SIPs.
    if delta > 0x1000:
        return delta - 0x8000
    if delta < -0x1000:
        return delta + 0x8000
    return delta


class Odometry:
    """Pose (x m, y m, yaw rad) from successive raw (XPOS, YPOS, THPOS) counters."""

    __slots__ = ("pose", "heading_period", "_last_raw", "_origin", "_th0", "_acc")

    def __init__(self, initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        x, y, yaw = (float(v) for v in initial_pose)
        self.pose = (x, y, wrap(yaw))
        #: THPOS units per turn (set from the parameters once they are known)
        self.heading_period = 4096
        self._last_raw: tuple[int, int, int] | None = None
        self._origin = self.pose
        self._th0 = 0
        self._acc = [0, 0, 0]

    @property
    def has_origin(self) -> bool:
        return self._last_raw is not None

    @staticmethod
    def raw(xpos: int, ypos: int, thpos: int) -> tuple[int, int, int]:
        """A SIP's counters as this class keeps them (15-bit positions)."""
        return (xpos & 0x7FFF, ypos & 0x7FFF, thpos)

    def raw_step(self, xpos: int, ypos: int, thpos: int,
                 since: tuple[int, int, int] | None = None) -> tuple[int, int, int] | None:
        """The raw counter change (dx, dy, dth) from the last SIP taken (or from ``since``)
        to this one, without taking it; None when there is nothing to compare with."""
        last = self._last_raw if since is None else since
        if last is None:
            return None
        period = self.heading_period
        return (_unwrap15((xpos & 0x7FFF) - last[0]), _unwrap15((ypos & 0x7FFF) - last[1]),
                (thpos - last[2] + period // 2) % period - period // 2)

    def update(self, xpos: int, ypos: int, thpos: int, dist_conv_mm: float,
               angle_conv: float) -> tuple[float, float, float]:
        """Take one SIP's counters; return the new pose."""
        step = self.raw_step(xpos, ypos, thpos)
        acc = self._acc
        if step is None:
            self._origin = self.pose
            self._th0 = thpos
            acc[0] = acc[1] = acc[2] = 0
        else:
            acc[0] += step[0]
            acc[1] += step[1]
            acc[2] += step[2]
        self._last_raw = (xpos & 0x7FFF, ypos & 0x7FFF, thpos)
        ox, oy, oyaw = self._origin
        dist = dist_conv_mm / 1000.0
        rot = oyaw - self._th0 * angle_conv
        c, s = math.cos(rot), math.sin(rot)
        ax, ay = acc[0] * dist, acc[1] * dist
        self.pose = (ox + c * ax - s * ay, oy + s * ax + c * ay, wrap(oyaw + acc[2] * angle_conv))
        return self.pose

    def forget_raw(self) -> None:
        """The link was lost: the next SIP re-defines the raw origin; the pose carries on."""
        self._last_raw = None

    def reset(self, pose: tuple[float, float, float]) -> None:
        """Set the pose here and now (client side, as ARIA's moveTo)."""
        x, y, yaw = (float(v) for v in pose)
        self.pose = (x, y, wrap(yaw))
        if self._last_raw is not None:
            self._origin = self.pose
            self._th0 = self._last_raw[2]
            self._acc = [0, 0, 0]

    def raw_yaw(self, yaw: float, angle_conv: float) -> float:
        """The robot's own heading (its THPOS frame) for the heading ``yaw`` of this frame."""
        return wrap(yaw - (self._origin[2] - self._th0 * angle_conv))
