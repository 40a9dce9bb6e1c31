"""A formation mission as data: robots, the leader's reference, a formation schedule, gains.

:class:`Mission` and its parts, the bounds every mission keeps (:data:`MAX_DURATION_S`, …),
:func:`control_every` (the control period in SIPs) and :func:`pair_mission` (the mission as
one follower sees it). Reading one from YAML is `control/mission_file.py`; the control step
`control/mission_control.py`; the figures of a run `control/metrics.py`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from p3dx.errors import InputError

from . import formation as F
from . import trajectory as T

Law = Literal["paper", "feedforward"]

class MissionError(InputError):
    """A mission file that does not say what it must; the message names file and field."""


# Bounds on every size a mission sets (a file or a fleet message): past them it is refused, so
# that nothing a mission says can exhaust the computer. With them a run's record is at most
# MAX_DURATION_S / t0 samples of MAX_ROBOTS robots, and a controller's tables are a few blocks
# of samples whatever the duration (MissionController).
MAX_DURATION_S = 3600.0
#: The control period runs on SIPs: a whole multiple of the robots' SIP cycle (0.1 s on a
#: P3-DX, SipCycle in its params), checked against the robots by :func:`control_every`.
MIN_T0_S = 0.01
MAX_T0_S = 1.0
MAX_ROBOTS = 20
MAX_SEGMENTS = 1000
MAX_FORMATION_CHANGES = 1000
MAX_NAME_CHARS = 64
#: A robot's name is a Zenoh key chunk (p3dx/<fleet>/<robot>/state), an MCAP topic part
#: (/<robot>/pose), a ROS 2 namespace (/<robot>/odom) and a TF frame prefix at once: letters,
#: digits and underscores, a letter first (ROS), no "/", "*", "$", "#" or "-" (Zenoh, ROS).
ROBOT_NAME_RULE = "a letter, then up to 31 letters, digits or _"
ROBOT_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")
MAX_TEXT_CHARS = 2000
#: A reference speed past any ground robot's (a P3-DX tops out near 1.5 m/s): a speed of
#: 1e308 would make a segment last no time at all and turn it silently into a hold.
MAX_SPEED_MPS = 10.0


# ---------------------------------------------------------------------------------------------
# The mission


@dataclass(frozen=True)
class RobotSpec:
    name: str
    start: tuple[float, float, float]  # x_m, y_m, yaw_rad of the offset point, world frame
    url: str | None = None  # a real robot; None = emulated
    #: the robot's own params file (its theta, limits, geometry), resolved against the
    #: mission file's folder; None: the run's (--params, else the built-in P3-DX's)
    params: str | None = None


@dataclass(frozen=True)
class FormationChange:
    t_s: float
    shape: F.Shape
    blend_s: float


@dataclass(frozen=True)
class ControllerConfig:
    law: Law = "feedforward"
    # 0.25 rather than the paper's 0.35: with one sample of command latency and theta off by
    # 20 %, 0.35 sits on the edge of a limit cycle of the leader's heading (measured).
    kx: float = 0.25
    ky: float = 0.25
    ku: float = 0.8
    kw: float = 0.8
    #: alpha_d follows the reference heading (steadier) or the measured leader heading (paper)
    heading_source: Literal["reference", "leader"] = "reference"
    #: command limits of the mission below the robot's own (None: the robot's, from its
    #: CONFIG packet or params; the smaller applies)
    v_max_mps: float | None = None
    #: the turn-rate bound is the controller's own, below the robot's 300 deg/s (None: the
    #: law's, :func:`turn_rate_bound_dps`)
    w_max_dps: float | None = None
    #: the offset point's speed toward its place is bounded by this in transients, or by what
    #: its place needs plus POINT_SPEED_HEADROOM_MPS where that is more: a bound for
    #: metre-scale errors that never cuts into what the reference needs
    point_speed_max_mps: float = 0.6
    #: estimate the command latency online and control past it (control/latency.py)
    latency_compensation: bool = True
    #: the formation turns with the reference heading averaged over +-this (s): where the
    #: curvature jumps (the eight's crossing, a line into an arc) the followers' places then
    #: move without a velocity step they could not follow, and with an acceleration that grows
    #: with their distance l over 2 s only; on arcs and lines the average is the heading itself.
    #: Measured on generated missions: the outer robot of a 5.4 m line abreast entering an arc,
    #: 10.3 mm at 0.5 s, 4.1 mm at 1.5 s; a 6-robot column on an eight 17.0, 6.0, 3.8 at 2.5 s.
    heading_smoothing_s: float = 2.0


#: The feedforward law's turn-rate bound (deg/s). In transients the velocity map asks for
#: |eta|/a rad/s; above ~120 deg/s the metre-scale start errors drive a limit cycle (exp-line:
#: 147 mm at 150 deg/s), and at 100 deg/s a start 0.7 m ahead of the reference and 80 deg off
#: it, on arcs at 0.42 m/s with theta 20 % off, one sample of latency and wheel noise, still
#: did in 3 of 4 noise seeds (140-149 mm; none at 70 deg/s: 9-11 mm). Measured.
FEEDFORWARD_W_MAX_DPS = 70.0
#: The `paper` law keeps the bound its figures were measured with.
PAPER_W_MAX_DPS = 100.0


def turn_rate_bound_dps(c: ControllerConfig) -> float:
    """The controller's turn-rate bound: the mission's ``w_max_dps``, else its law's."""
    if c.w_max_dps is not None:
        return c.w_max_dps
    return PAPER_W_MAX_DPS if c.law == "paper" else FEEDFORWARD_W_MAX_DPS


@dataclass(frozen=True)
class EmulatorConfig:
    """Disturbances of emulated robots (robustness runs)."""

    theta_scale: tuple[tuple[float, ...], ...] = ()  # per robot, 6 factors (or empty)
    latency_cycles: int = 0
    velocity_noise_mps: float = 0.0
    slip: float = 0.0
    seed: int = 1


@dataclass(frozen=True)
class Mission:
    name: str
    duration_s: float
    t0_s: float
    robots: tuple[RobotSpec, ...]
    reference: T.Reference
    formation: tuple[FormationChange, ...]
    controller: ControllerConfig
    emulator: EmulatorConfig = field(default_factory=EmulatorConfig)
    paper_error_mm: float | None = None
    description: str = ""
    source: str = "<mission>"

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    def events(self) -> list[float]:
        """Times of formation changes and of the reference stopping or starting again."""
        times = [c.t_s for c in self.formation if c.t_s > 0]
        ts = np.arange(0.0, self.duration_s + 1e-9, self.t0_s)
        moving = np.asarray(self.reference.sample(ts).moving)
        flips = np.nonzero(moving[1:] != moving[:-1])[0]
        times += [float(ts[i + 1]) for i in flips]
        return sorted(set(round(t, 6) for t in times))

    def shape_at(self, t: float) -> F.Shape:
        """The desired shape at ``t``: the schedule, each change blended over its blend_s."""
        current = self.formation[0].shape
        for change in self.formation[1:]:
            if t < change.t_s:
                break
            s = 1.0 if change.blend_s <= 0 else (t - change.t_s) / change.blend_s
            current = F.blend_shape(current, change.shape, min(1.0, s))
        return current


def control_every(t0_s: float, sip_cycle_s: float, source: str = "<mission>") -> int:
    """How many SIPs one control period ``t0_s`` spans on robots that send a SIP every
    ``sip_cycle_s``: the controller steps on every k-th SIP and holds its command between.
    A period that is not a whole multiple of the SIP cycle is refused, naming those that work."""
    k = round(t0_s / sip_cycle_s)
    if k < 1 or abs(k * sip_cycle_s - t0_s) > 1e-6:
        works = ", ".join(f"{i * sip_cycle_s:g}" for i in range(1, 4))
        top = max(1, math.floor(MAX_T0_S / sip_cycle_s + 1e-9)) * sip_cycle_s
        raise MissionError(
            f"{source}: t0_s: expected a whole multiple of the robots' SIP cycle "
            f"({sip_cycle_s:g} s): {works}, ..., {top:g}; got {t0_s!r}")
    return int(k)


def pair_mission(mission: Mission, follower: int) -> Mission:
    """The mission as the leader and robot ``follower`` alone see it (Remark 6).

    The formation law is decentralised: a follower's command needs only its own state, the
    leader's and its own desired place. Running :class:`MissionController` on this two-robot
    mission with states ``[leader, follower]`` gives exactly the follower's row of the full
    formation (row 0 is the leader's own command, the same for every pair). This is what an
    on-robot daemon runs.
    """
    if not 1 <= follower < mission.n_robots:
        raise ValueError(f"follower: expected 1..{mission.n_robots - 1}, got {follower}")
    j = follower - 1
    changes = tuple(FormationChange(c.t_s, F.Shape(c.shape.l[j:j + 1], c.shape.bearing[j:j + 1]),
                                    c.blend_s) for c in mission.formation)
    scale = mission.emulator.theta_scale
    emulator = dataclasses.replace(
        mission.emulator, theta_scale=(scale[0], scale[follower]) if scale else ())
    return dataclasses.replace(mission, robots=(mission.robots[0], mission.robots[follower]),
                               formation=changes, emulator=emulator)
