"""Is a SIP physically possible? The guard against false frames.

The decoder resynchronises on any ``FA FB`` and accepts a frame whose 16-bit checksum matches:
in noise, about 1 false header in 65,536 passes, and it can hide up to 255 bytes (a whole SIP)
behind it. That is inherent to the protocol. What is not inherent is acting on it: a SIP is
judged against what the robot can do before it becomes state, so a false one is flagged and
dropped instead of moving the pose or feeding a controller.

Bounds, generous so that a real robot never trips them (a slipping wheel, a SIP that arrives
late, counters that carry on during a lost SIP), and far below what a random frame gives:

* the position step since the last accepted SIP ≤ 1.5 × top speed × elapsed time + 20 mm,
  where the elapsed time is at least one SIP cycle (SIPs are sent once per cycle, so two that
  arrive bunched still stand a cycle apart on the robot);
* the heading step ≤ 1.5 × top rotation rate × elapsed time + 5°;
* each wheel velocity ≤ 2 × top speed + 0.1 m/s (a wheel outruns the centre while turning);
* ROTVEL, when the SIP carries it, ≤ 1.5 × top rotation rate + 10 °/s.
"""

from __future__ import annotations

import math

_DEG = math.pi / 180.0


def implausible(
    step: tuple[int, int, int] | None,
    elapsed_s: float,
    l_vel: int,
    r_vel: int,
    rotvel: int | None,
    *,
    dist_conv_mm: float,
    angle_conv: float,
    vel_conv_mm: float,
    trans_top_mps: float,
    rot_top_radps: float,
) -> str | None:
    """Why this SIP cannot be true, or None. ``step`` is the raw counter change (dx, dy,
    dth) since the last accepted SIP (None: no previous SIP to compare with)."""
    wheel_max = 2.0 * trans_top_mps + 0.1
    for name, raw in (("left", l_vel), ("right", r_vel)):
        v = abs(raw) * vel_conv_mm / 1000.0
        if v > wheel_max:
            return f"{name} wheel at {v:.2f} m/s (top {trans_top_mps:.2f} m/s)"
    if rotvel is not None:
        w = abs(rotvel) * 0.1 * _DEG
        if w > 1.5 * rot_top_radps + 10.0 * _DEG:
            return (f"rotating at {w / _DEG:.0f} deg/s (top {rot_top_radps / _DEG:.0f} deg/s)")
    if step is None:
        return None
    dx, dy, dth = step
    dist = math.hypot(dx, dy) * dist_conv_mm / 1000.0
    dist_max = 1.5 * trans_top_mps * elapsed_s + 0.02
    if dist > dist_max:
        return f"position jumped {dist:.3f} m in {elapsed_s:.2f} s (at most {dist_max:.3f} m)"
    turn = abs(dth) * angle_conv
    turn_max = 1.5 * rot_top_radps * elapsed_s + 5.0 * _DEG
    if turn > turn_max:
        return (f"heading jumped {turn / _DEG:.0f} deg in {elapsed_s:.2f} s "
                f"(at most {turn_max / _DEG:.0f} deg)")
    return None
