"""A formation mission: robots, the leader's reference, a formation schedule and gains.

``load_mission(path)`` reads and validates the YAML (documented in the README); every mistake
is one :class:`MissionError` naming the file, the field and what was expected.
:class:`MissionController` is the pure control step of a whole formation at T0: measured
offset-point states in, velocity commands out (eq. 30 in closed form, the velocity map that
replaces eq. 31, eq. 23, saturation; a turn-drive-turn manoeuvre for fixed points with a
heading). :func:`mission_metrics` turns a run's errors into the figures of the paper.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from p3dx.errors import InputError
from p3dx.safe_yaml import quote

from . import formation as F
from . import trajectory as T
from .dynamic import dynamic_control, saturate
from .latency import LatencyEstimator
from .posture import PostureController

FloatArray = NDArray[np.float64]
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


# ---------------------------------------------------------------------------------------------
# The mission


@dataclass(frozen=True)
class RobotSpec:
    name: str
    start: tuple[float, float, float]  # x_m, y_m, yaw_rad of the offset point, world frame
    url: str | None = None  # a real robot; None = emulated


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
    #: the turn-rate bound is the controller's own, below the robot's 300 deg/s: in transients
    #: the velocity map asks for |eta|/a rad/s, and above ~120 deg/s the metre-scale start
    #: errors drive a limit cycle (exp-line: 147 mm at 150 deg/s, 0.6 mm at 100; measured)
    w_max_dps: float | None = 100.0
    #: the offset point's speed toward its place is bounded by this in transients, or by what
    #: its place needs plus POINT_SPEED_HEADROOM_MPS where that is more: a bound for
    #: metre-scale errors that never cuts into what the reference needs
    point_speed_max_mps: float = 0.6
    #: estimate the command latency online and control past it (control/latency.py)
    latency_compensation: bool = True
    #: the formation turns with the reference heading averaged over +-this (s): where the
    #: curvature jumps (the eight's crossing) the followers' places then move without a
    #: velocity step they could not follow; on arcs and lines the average is the heading itself
    heading_smoothing_s: float = 0.5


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


# ---------------------------------------------------------------------------------------------
# YAML


class _Fields:
    """Reads one mapping of a mission file with the path of each field for messages."""

    def __init__(self, data: Any, path: str, source: str) -> None:
        self.source = source
        self.path = path
        if not isinstance(data, dict):
            self.fail("", f"expected a mapping, got {_kind(data)}")
        self.data = data
        self.used: set[str] = set()

    def where(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path and key else (self.path or key)

    def fail(self, key: str, what: str) -> None:
        raise MissionError(f"{self.source}: {self.where(key) or 'top level'}: {what}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                self.fail(key, f"required field is missing{self._typo_of(key)}")
            return default
        return self.data[key]

    def _typo_of(self, key: str) -> str:
        """A hint naming the unknown field that looks like the missing ``key``: a misspelt
        required field is reported as the typo it is, not only as a missing field."""
        import difflib

        unknown = [str(k) for k in self.data if k not in self.used]
        close = difflib.get_close_matches(key, unknown, n=1, cutoff=0.7)
        return f" (found the unknown field {quote(close[0])}: a misspelling of {key!r}?)" \
            if close else ""

    def number(self, key: str, default: Any = ..., *, lo: float | None = None,
               hi: float | None = None, positive: bool = False) -> float:
        value = self.raw(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        numeric = isinstance(value, int | float) and not isinstance(value, bool)
        if not numeric or not _finite(value):
            self.fail(key, f"expected a number, got {quote(value)}")
        if positive and not value > 0:
            self.fail(key, f"expected a number > 0, got {quote(value)}")
        if lo is not None and value < lo:
            self.fail(key, f"expected a number >= {lo}, got {quote(value)}")
        if hi is not None and value > hi:
            self.fail(key, f"expected a number <= {hi}, got {quote(value)}")
        return float(value)

    def text(self, key: str, default: Any = ..., choices: Sequence[str] | None = None,
             longest: int = MAX_NAME_CHARS) -> str:
        value = self.raw(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if not isinstance(value, str):
            self.fail(key, f"expected a string, got {quote(value)}")
        if len(value) > longest:
            self.fail(key, f"expected a string of at most {longest} characters, got "
                      f"{len(value)}")
        if choices is not None and value not in choices:
            self.fail(key, f"expected one of {', '.join(choices)}, got {quote(value)}")
        return value

    def integer(self, key: str, default: Any = ..., *, lo: int, hi: int) -> int:
        """A whole number in [lo, hi]: ``1.5`` is refused, not truncated (``2.0`` is 2)."""
        value = self.raw(key, default)
        whole = (isinstance(value, int) and not isinstance(value, bool)) or (
            isinstance(value, float) and math.isfinite(value) and value.is_integer())
        if not whole or not lo <= value <= hi:
            self.fail(key, f"expected a whole number from {lo} to {hi}, got {quote(value)}")
        return int(value)

    def name(self, key: str) -> str:
        """A robot name: see `ROBOT_NAME_RULE`."""
        value = self.text(key)
        if not ROBOT_NAME_RE.fullmatch(value):
            self.fail(key, f"expected a robot name ({ROBOT_NAME_RULE}), got {quote(value)}")
        return value

    def flag(self, key: str, default: bool) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            self.fail(key, f"expected true or false, got {quote(value)}")
        return value

    def sub(self, key: str, default: Any = ...) -> _Fields:
        return _Fields(self.raw(key, default), self.where(key), self.source)

    def items(self, key: str, most: int) -> list[tuple[str, Any]]:
        value = self.raw(key)
        if not isinstance(value, list) or not value:
            self.fail(key, f"expected a non-empty list, got {_kind(value)}")
        if len(value) > most:
            self.fail(key, f"expected at most {most} entries, got {len(value)}")
        return [(f"{self.where(key)}[{i}]", v) for i, v in enumerate(value)]

    def done(self) -> None:
        # str keys: YAML keys may be numbers, booleans or null as well, which do not sort
        # together with strings
        unknown = sorted(str(k) for k in set(self.data) - self.used)
        if unknown:
            import difflib

            key = unknown[0]
            close = difflib.get_close_matches(key, [str(k) for k in self.used], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            self.fail(key, f"unknown field{hint}")



def _finite(value: float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer beyond float range
        return False


def _kind(value: Any) -> str:
    return {dict: "a mapping", list: "a list", str: "a string", type(None): "nothing"}.get(
        type(value), repr(value))


def _pose(f: _Fields, heading_key: str = "yaw_deg") -> tuple[float, float, float]:
    pose = (f.number("x_m"), f.number("y_m"), math.radians(f.number(heading_key, 0.0)))
    f.done()
    return pose


def _xy_list(f: _Fields, key: str) -> list[tuple[float, float]]:
    out = []
    for where, item in f.items(key, MAX_SEGMENTS):
        if (not isinstance(item, list) or len(item) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in item)):
            raise MissionError(f"{f.source}: {where}: expected [x_m, y_m], got {quote(item)}")
        out.append((float(item[0]), float(item[1])))
    return out


def _direction(f: _Fields) -> int:
    return {"ccw": 1, "cw": -1}[f.text("direction", "ccw", choices=("ccw", "cw"))]


def _maybe_deg(f: _Fields, key: str) -> float | None:
    value = f.number(key, None)
    return None if value is None else math.radians(value)


def _maybe_xy(f: _Fields, key: str) -> tuple[float, float] | None:
    if not f.has(key):
        return None
    g = f.sub(key)
    xy = (g.number("x_m"), g.number("y_m"))
    g.done()
    return xy


def _segment(where: str, item: Any, source: str) -> list[T.Segment]:
    if not isinstance(item, dict) or len(item) != 1:
        raise MissionError(
            f"{source}: {where}: expected one of line, circle, eight, lemniscate, hold, turn, "
            f"polyline with its fields, got {quote(item)}")
    kind, body = next(iter(item.items()))
    f = _Fields(body, f"{where}.{kind}", source)
    seg: list[T.Segment]
    if kind == "line":
        seg = [T.Line(f.number("speed_mps", lo=0), duration=f.number("duration_s", None, lo=0),
                      length=f.number("length_m", None, lo=0), heading=_maybe_deg(f, "heading_deg"),
                      start=_maybe_xy(f, "start"))]
    elif kind == "circle":
        seg = [T.Circle(f.number("radius_m", positive=True), f.number("speed_mps", positive=True),
                        duration=f.number("duration_s", None, lo=0),
                        turns=f.number("turns", None, lo=0), direction=_direction(f),
                        start_angle=_maybe_deg(f, "start_angle_deg"),
                        centre=_maybe_xy(f, "centre"))]
    elif kind == "eight":
        seg = [T.Eight(f.number("radius_m", positive=True), f.number("speed_mps", positive=True),
                       laps=f.number("laps", 1.0, lo=0), heading=_maybe_deg(f, "heading_deg"),
                       start=_maybe_xy(f, "start"))]
    elif kind == "lemniscate":
        seg = [T.Lemniscate(f.number("half_width_m", positive=True),
                            f.number("speed_mps", positive=True),
                            laps=f.number("laps", 1.0, lo=0),
                            kind=f.text("kind", "gerono", choices=("gerono", "bernoulli")),  # type: ignore[arg-type]
                            heading=_maybe_deg(f, "heading_deg"), centre=_maybe_xy(f, "centre"))]
    elif kind == "hold":
        rate = f.number("turn_rate_dps", None, positive=True)
        seg = [T.Hold(f.number("duration_s", lo=0), heading=_maybe_deg(f, "heading_deg"),
                      position=_maybe_xy(f, "position"),
                      turn_rate=None if rate is None else math.radians(rate))]
    elif kind == "turn":
        seg = [T.Turn(math.radians(f.number("heading_deg")), f.number("duration_s", positive=True))]
    elif kind == "polyline":
        rate = f.number("turn_rate_dps", None, positive=True)
        seg = T.polyline(_xy_list(f, "points_m"), f.number("speed_mps", positive=True),
                         pause=f.number("pause_s", 0.0, lo=0),
                         turn_rate=None if rate is None else math.radians(rate),
                         final_heading=_maybe_deg(f, "final_heading_deg"))
    else:
        raise MissionError(
            f"{source}: {where}: unknown segment {quote(kind)}; expected line, circle, eight, "
            "lemniscate, hold, turn or polyline")
    f.done()
    return seg


def _shape(f: _Fields, n: int) -> F.Shape:
    if len(f.data) != 1:
        f.fail("", "expected one of triangle, column, line_abreast, wedge, custom")
    kind = next(iter(f.data))
    g = f.sub(kind)
    if kind == "triangle":
        if n != 3:
            f.fail(kind, f"a triangle needs 3 robots, the mission has {n}")
        shape = F.triangle(g.number("l2_m", positive=True), g.number("l3_m", positive=True),
                           math.radians(g.number("theta_f_deg", lo=0, hi=360)))
    elif kind in ("column", "line_abreast"):
        maker = F.column if kind == "column" else F.line_abreast
        shape = maker(n, g.number("spacing_m", positive=True))
    elif kind == "wedge":
        shape = F.wedge(n, g.number("spacing_m", positive=True),
                        math.radians(g.number("opening_deg", 60.0, lo=0, hi=360)))
    elif kind == "custom":
        dist, bearing = [], []
        for where, item in g.items("followers", MAX_ROBOTS):
            h = _Fields(item, where, f.source)
            dist.append(h.number("l_m", positive=True))
            bearing.append(math.radians(h.number("bearing_deg")))
            h.done()
        if len(dist) != n - 1:
            g.fail("followers", f"expected {n - 1} followers (one per robot after the leader), "
                   f"got {len(dist)}")
        shape = F.Shape(np.array(dist), np.array(bearing))
    else:
        f.fail(kind, "unknown shape; expected triangle, column, line_abreast, wedge or custom")
    g.done()
    f.used.add(kind)
    return shape


#: A hold with a new heading turns the formation round the leader (module doc of
#: control/feasibility.py): unless the file sets turn_rate_dps, at a peak rate that moves the
#: farthest follower's place at HOLD_SWING_MPS and turns at most HOLD_TURN_RATE_RADPS.
HOLD_SWING_MPS = 0.3
HOLD_TURN_RATE_RADPS = 0.5


def _plan_hold_turns(reference: T.Reference, changes: Sequence[FormationChange]) -> T.Reference:
    """The reference with each hold's heading change planned as a turn on the spot."""
    reach = max(float(np.max(c.shape.l)) if len(c.shape.l) else 0.0 for c in changes)
    rate = min(HOLD_TURN_RATE_RADPS, HOLD_SWING_MPS / reach) if reach > 0 else \
        HOLD_TURN_RATE_RADPS
    segments = [dataclasses.replace(s, turn_rate=rate)
                if isinstance(s, T.Hold) and s.heading is not None and s.turn_rate is None else s
                for s in reference.segments]
    if all(a is b for a, b in zip(segments, reference.segments, strict=True)):
        return reference
    start, heading = reference.placed_from
    return T.Reference(segments, start=start, heading=heading)


def parse_mission(data: Any, source: str = "<mission>") -> Mission:
    top = _Fields(data, "", source)
    name = top.text("name")
    description = top.text("description", "", longest=MAX_TEXT_CHARS)
    duration = top.number("duration_s", positive=True, hi=MAX_DURATION_S)
    t0 = top.number("t0_s", 0.1, positive=True, hi=MAX_T0_S)
    if t0 < MIN_T0_S:
        top.fail("t0_s", f"expected a control period of at least {MIN_T0_S} s: it is a whole "
                 "multiple of the robots' SIP cycle (0.1 s on a P3-DX: 0.1, 0.2, ..., 1.0), "
                 f"got {quote(t0)}")
    paper = top.number("paper_error_mm", None, positive=True)

    robots = []
    for where, item in top.items("robots", MAX_ROBOTS):
        r = _Fields(item, where, source)
        robots.append(RobotSpec(r.name("name"), _pose(r.sub("start")),
                                r.text("url", None, longest=MAX_TEXT_CHARS)))
        r.done()
    names = [r.name for r in robots]
    if len(set(names)) != len(names):
        top.fail("robots", f"robot names must be unique, got {quote(names)}")
    if len(robots) < 2:
        top.fail("robots", "a formation needs at least 2 robots (leader first)")
    n = len(robots)

    ref = top.sub("reference")
    rstart = ref.sub("start")
    start = (rstart.number("x_m"), rstart.number("y_m"))
    heading = math.radians(rstart.number("heading_deg", 0.0))
    rstart.done()
    segments: list[T.Segment] = []
    for where, item in ref.items("segments", MAX_SEGMENTS):
        segments += _segment(where, item, source)
        if len(segments) > MAX_SEGMENTS:
            ref.fail("segments", f"expected at most {MAX_SEGMENTS} segments (a polyline "
                     "counts its lines, pauses and turns), got more")
    ref.done()
    try:
        reference = T.Reference(segments, start=start, heading=heading)
    except ValueError as exc:
        raise MissionError(f"{source}: reference: {exc}") from None

    changes = []
    for where, item in top.items("formation", MAX_FORMATION_CHANGES):
        c = _Fields(item, where, source)
        t_s = c.number("t_s", lo=0)
        try:
            shape = _shape(c.sub("shape"), n)
        except ValueError as exc:
            if isinstance(exc, MissionError):
                raise
            raise MissionError(f"{source}: {where}.shape: {exc}") from None
        changes.append(FormationChange(t_s, shape, c.number("blend_s", 4.0, lo=0)))
        c.done()
    reference = _plan_hold_turns(reference, changes)
    if changes[0].t_s != 0:
        top.fail("formation", "the first entry must be at t_s: 0")
    if any(b.t_s <= a.t_s for a, b in zip(changes, changes[1:], strict=False)):
        top.fail("formation", "entries must have increasing t_s")

    ctrl = top.sub("controller", {})
    gains = ctrl.sub("gains", {})
    controller = ControllerConfig(
        law=ctrl.text("law", "feedforward", choices=("feedforward", "paper")),  # type: ignore[arg-type]
        kx=gains.number("kx", 0.25, positive=True, hi=1.0),
        ky=gains.number("ky", 0.25, positive=True, hi=1.0),
        ku=gains.number("ku", 0.8, positive=True, hi=1.0),
        kw=gains.number("kw", 0.8, positive=True, hi=1.0),
        heading_source=ctrl.text("heading_source", "reference",  # type: ignore[arg-type]
                                 choices=("reference", "leader")),
        v_max_mps=ctrl.number("v_max_mps", None, positive=True),
        w_max_dps=ctrl.number("w_max_dps", 100.0, positive=True),
        point_speed_max_mps=ctrl.number("point_speed_max_mps", 0.6, positive=True),
        latency_compensation=ctrl.flag("latency_compensation", True),
        heading_smoothing_s=ctrl.number("heading_smoothing_s", 0.5, lo=0, hi=10),
    )
    gains.done()
    ctrl.done()

    emu = top.sub("emulator", {})
    scale: list[tuple[float, ...]] = []
    if emu.has("theta_scale"):
        for where, item in emu.items("theta_scale", MAX_ROBOTS):
            if (not isinstance(item, list) or len(item) != 6
                    or not all(isinstance(v, int | float) and v > 0 for v in item)):
                raise MissionError(f"{source}: {where}: expected a list of 6 factors > 0, "
                                   f"got {quote(item)}")
            scale.append(tuple(float(v) for v in item))
        if len(scale) != n:
            emu.fail("theta_scale", f"expected one list per robot ({n}), got {len(scale)}")
    emulator = EmulatorConfig(
        theta_scale=tuple(scale),
        latency_cycles=emu.integer("latency_cycles", 0, lo=0, hi=10),
        velocity_noise_mps=emu.number("velocity_noise_mps", 0.0, lo=0, hi=1.0),
        slip=emu.number("slip", 0.0, lo=0, hi=0.5),
        seed=emu.integer("seed", 1, lo=0, hi=2**32 - 1),
    )
    emu.done()
    top.done()
    return Mission(name, duration, t0, tuple(robots), reference, tuple(changes), controller,
                   emulator, paper, description, source)


def load_mission(path: str | Path) -> Mission:
    from p3dx.paths import read_yaml

    data, p = read_yaml(path, MissionError, "mission file")
    return parse_mission(data, str(p))


# ---------------------------------------------------------------------------------------------
# The control step

#: Samples per block of the controller's reference tables (see MissionController._block).
_BLOCK = 256
#: What the offset point may move faster than its place, to close an error (m/s).
POINT_SPEED_HEADROOM_MPS = 0.15
#: The `paper` law's command bound when the mission sets none (m/s).
PAPER_LAW_V_MAX_MPS = 0.75


@dataclass
class StepResult:
    uc: FloatArray  # (N,) commands, m/s
    wc: FloatArray  # (N,) rad/s
    xi_d: FloatArray  # (N, 2) desired offset-point positions at k
    zd: FloatArray  # (N, 2) desired formation state at k
    z: FloatArray  # (N, 2) measured formation state
    mode: str  # "track" or "posture"


class MissionController:
    """The whole formation's control step, vectorised over robots (decentralised in form:
    each follower's row uses only its own state, the leader's and its desired shape).

    ``theta`` ``(N, 6)`` and ``a`` ``(N,)`` are the controller's model of each robot;
    ``v_max``, ``w_max`` the command limits (from the robot's config); ``accel`` ``(N, 2)``
    the firmware's translational and rotational acceleration limits (m/s², rad/s²), None for
    none. The firmware ramps its setpoints at those limits, so a command it cannot reach in
    one sample only arrives later, while eq. (23) assumes it acts at once: the step limits
    each command's change per sample to what the ramp allows, which keeps the controller's
    picture of the robot true (without it the metre-scale initial errors drive a limit cycle).
    """

    def __init__(self, mission: Mission, theta: FloatArray, a: FloatArray,
                 v_max: FloatArray, w_max: FloatArray,
                 accel: FloatArray | None = None) -> None:
        self.m = mission
        self.theta = np.asarray(theta, float)
        self.a = np.asarray(a, float)
        c = mission.controller
        v_cap = c.v_max_mps
        if v_cap is None:
            # The paper law keeps the bound its figures were measured with: above it, its
            # lagging transients on exp-line settle at 98 mm instead of 65 (measured).
            v_cap = PAPER_LAW_V_MAX_MPS if c.law == "paper" else math.inf
        self.v_max = np.minimum(np.asarray(v_max, float), v_cap)
        self.w_max = np.minimum(np.asarray(w_max, float),
                                math.inf if c.w_max_dps is None else math.radians(c.w_max_dps))
        self.kx, self.ky, self.ku, self.kw = c.kx, c.ky, c.ku, c.kw
        self.law = c.law
        self._posture: PostureController | None = None
        self._posture_goal: tuple[float, float, float] | None = None
        n = len(self.a)
        self.accel = None if accel is None else np.broadcast_to(np.asarray(accel, float), (n, 2))
        self._last = np.zeros((n, 2))
        # The paper law is the paper's, as printed: no latency compensation.
        self.latency = (LatencyEstimator(self.theta, self.a, mission.t0_s)
                        if c.latency_compensation and c.law == "feedforward" else None)
        self.delay = 0
        self.eta_max = c.point_speed_max_mps
        self._window = np.linspace(-1.0, 1.0, 11)
        self._tabulate()

    def reset(self) -> None:
        """Forget the commands sent and the posture goal (the robots were stopped by someone
        else: a fleet follower whose leader was lost): the next step starts from rest, as a
        controller built afresh would, without tabulating the mission again."""
        c = self.m.controller
        self._posture = None
        self._posture_goal = None
        self._last = np.zeros_like(self._last)
        self.latency = (LatencyEstimator(self.theta, self.a, self.m.t0_s)
                        if c.latency_compensation and c.law == "feedforward" else None)
        self.delay = 0

    def change_formation(self, mission: Mission) -> None:
        """Take ``mission``'s formation schedule from now on (a fleet's formation change).
        A different reference object is tabulated again (lazily, a block at a time)."""
        if mission.n_robots != self.m.n_robots:
            raise ValueError(f"change_formation: {mission.n_robots} robots, the controller has "
                             f"{self.m.n_robots}")
        old = self.m
        self.m = mission
        if mission.reference is not old.reference:
            self._tabulate()

    def _heading_of(self, t: FloatArray) -> FloatArray:
        """The reference heading averaged over t +- heading_smoothing_s (the reference is known
        ahead, so the average has no lag: on a line or an arc it is the heading itself).

        The average never reaches across the reference stopping or starting: the window
        narrows, symmetrically, to the samples of the same phase (moving or stopped) as t.
        So the followers' places do not start to swing round the leader before the reference
        has stopped (a turn in a stop is a transition, left out of steady state), nor keep
        swinging once it moves again."""
        h = self.m.controller.heading_smoothing_s
        if h <= 0:
            return np.asarray(self.m.reference.sample(t).psi, float)
        ref = self.m.reference.sample(t[:, None] + self._window * h)
        psi = np.unwrap(np.asarray(ref.psi), axis=1)
        moving = np.asarray(ref.moving)
        same = moving == moving[:, len(self._window) // 2][:, None]
        # Symmetric: a pair of offsets counts only if both sides are in the phase, so that
        # the window narrows to the sample itself at the stop and the heading does not jump.
        same &= same[:, ::-1]
        mean = (psi * same).sum(axis=1) / same.sum(axis=1)
        return np.remainder(mean + np.pi, 2 * np.pi) - np.pi

    def _tabulate(self) -> None:
        """Forget the reference tables (a new reference): they are built again on demand."""
        self._grid_step = self.m.t0_s / 2
        self._blocks: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._stop: tuple[int, int, tuple[float, float, float] | None] | None = None

    def _block(self, b: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Block ``b`` of the reference and formation heading on the half-sample grid (the
        control step asks for them at (k + delay) T0 and one sample later). Built when first
        asked for and kept with the one before it only: the memory of the tables is two
        blocks, whatever the mission's duration."""
        block = self._blocks.get(b)
        if block is None:
            ts = (b * _BLOCK + np.arange(_BLOCK)) * self._grid_step
            ref = self.m.reference.sample(ts)
            block = (np.asarray(ref.x, float), np.asarray(ref.y, float), self._heading_of(ts))
            for old in [key for key in self._blocks if key not in (b - 1, b)]:
                del self._blocks[old]
            self._blocks[b] = block
        return block

    def plan(self, ts: FloatArray) -> FloatArray:
        """The desired places ``(K, N, 2)`` of every robot at times ``ts``, with the formation
        turned by the reference heading as the step turns it (control/feasibility.py checks
        this plan against the robots' limits)."""
        ts = np.asarray(ts, float)
        out = np.empty((len(ts), self.m.n_robots, 2))
        for start in range(0, len(ts), _BLOCK):
            t = ts[start:start + _BLOCK]
            ref = self.m.reference.sample(t)
            heading = self._heading_of(t)
            lead = np.stack([np.asarray(ref.x, float), np.asarray(ref.y, float)], axis=-1)
            for j, tj in enumerate(t):
                out[start + j] = F.desired_positions(lead[j], heading[j], self.m.shape_at(tj))
        return out

    def formation_heading(self, t: float) -> float:
        return float(self._reference_at(t)[2])

    def _reference_at(self, t: float) -> tuple[float, float, float]:
        i = int(round(t / self._grid_step))
        if i >= 0 and abs(i * self._grid_step - t) < 1e-9:
            x, y, heading = self._block(i // _BLOCK)
            j = i % _BLOCK
            return (float(x[j]), float(y[j]), float(heading[j]))
        ref = self.m.reference.sample(t)
        return (float(ref.x), float(ref.y), float(self._heading_of(np.array([t]))[0]))

    def desired(self, t: float, leader_psi: float | None = None) -> FloatArray:
        x, y, heading = self._reference_at(t)
        if self.m.controller.heading_source == "leader" and leader_psi is not None:
            heading = leader_psi
        return F.desired_formation((x, y), heading, self.m.shape_at(t))

    def _goal(self, k: int) -> tuple[float, float, float] | None:
        """The leader's goal pose at sample k while the reference is stopped (None while it
        moves): the pose the stop ends with, at its last sample (its position, with the
        heading reached by any turn in it). Found by looking ahead a block at a time, once
        per stop."""
        t0 = self.m.t0_s
        last = int(round(self.m.duration_s / t0)) + 1  # samples past the end hold the end
        k = min(k, last)
        if self._stop is not None and self._stop[0] <= k < self._stop[1]:
            return self._stop[2]
        if self.m.reference.sample(k * t0).moving:
            return None
        end = k + 1
        while end <= last:
            ks = np.arange(end, min(end + _BLOCK, last + 1))
            moving = np.nonzero(np.asarray(self.m.reference.sample(ks * t0).moving))[0]
            if moving.size:
                end = int(ks[moving[0]])
                break
            end = int(ks[-1]) + 1
        ref = self.m.reference.sample((end - 1) * t0)
        goal = (float(ref.x), float(ref.y), float(ref.psi))
        self._stop = (k, end, goal)
        return goal

    def step(self, k: int, states: FloatArray) -> StepResult:
        """``states`` ``(N, 5)``: measured offset-point (x, y, psi, u, w) at sample k."""
        measured = np.asarray(states, float)
        t0 = self.m.t0_s
        zd_now = self.desired(k * t0, measured[0, 2])
        # Past a command latency, control the state the robots will be in when it arrives.
        half = 0
        if self.latency is not None:
            self.latency.observe(measured)
            half = int(self.latency.half_delay.max())
        s = self.latency.predict(measured, half) if half else measured
        delay = half / 2
        t = (k + delay) * t0
        zd = self.desired(t, s[0, 2]) if half else zd_now
        zd_next = self.desired(t + t0, s[0, 2])
        eta = F.formation_control(s[:, :2], zd, zd_next, t0, self.kx, self.ky, law=self.law)
        # Bound the offset point's speed (a metre of error over T0 asks for 10 m/s): the
        # point then heads for its place at a speed the robot has, and the velocity map gives
        # body velocities in proportion.
        speed = np.hypot(eta[:, 0], eta[:, 1])
        need = np.hypot(*(F.phi_inv(zd_next) - F.phi_inv(zd)).T) / t0
        cap = np.maximum(self.eta_max, need + POINT_SPEED_HEADROOM_MPS)
        eta *= np.minimum(1.0, cap / np.maximum(speed, 1e-12))[:, None]
        ud, wd = F.velocity_map(eta, s[:, 2], self.a)
        mode = "track"
        goal = self._goal(k + 1 + math.ceil(delay))
        if goal is not None:
            if self._posture is None or self._posture_goal != goal:
                self._posture = PostureController(goal, self.a[0], v_max=0.3,
                                                  w_max=float(min(1.0, self.w_max[0])))
                self._posture_goal = goal
            cmd = self._posture.step(s[0])
            ud[0], wd[0] = float(np.ravel(cmd.ud)[0]), float(np.ravel(cmd.wd)[0])
            mode = "posture"
        else:
            self._posture = None
            self._posture_goal = None
        du = dw = 0.0
        if self.latency is not None:
            du, dw = self.latency.disturbance[:, 0], self.latency.disturbance[:, 1]
        uc, wc = dynamic_control(s, ud, wd, self.theta, t0, self.ku, self.kw, du, dw,
                                 law=self.law)
        # Scale both together: the offset point keeps its direction of motion.
        uc, wc = saturate(uc, wc, self.v_max, self.w_max, mode="scale")
        if self.accel is not None:
            reach = self.accel * t0
            uc = np.clip(uc, self._last[:, 0] - reach[:, 0], self._last[:, 0] + reach[:, 0])
            wc = np.clip(wc, self._last[:, 1] - reach[:, 1], self._last[:, 1] + reach[:, 1])
        self._last = np.stack([uc, wc], axis=-1)
        if self.latency:
            self.latency.sent(uc, wc)
        self.delay = delay
        return StepResult(np.asarray(uc), np.asarray(wc), F.phi_inv(zd_now), zd_now,
                          F.phi(measured[:, :2]), mode)


# ---------------------------------------------------------------------------------------------
# Metrics


@dataclass(frozen=True)
class RunRecord:
    """What a run produced, sampled at every control step k."""

    t: FloatArray  # (K,)
    xy: FloatArray  # (K, N, 2) actual offset-point positions (truth if known)
    psi: FloatArray  # (K, N) actual headings
    xi_d: FloatArray  # (K, N, 2) desired positions
    z: FloatArray  # (K, N, 2) measured formation states
    zd: FloatArray  # (K, N, 2) desired formation states
    u: FloatArray  # (K, N) measured linear velocity
    w: FloatArray  # (K, N)
    uc: FloatArray  # (K, N) commands
    wc: FloatArray  # (K, N)
    moving: NDArray[np.bool_]  # (K,) reference moving at t
    ref_psi: FloatArray  # (K,)


def steady_mask(mission: Mission, t: FloatArray, moving: NDArray[np.bool_],
                events: Sequence[float] | None = None) -> NDArray[np.bool_]:
    """Steady state: reference moving, from min(15 s, first event - 7 s) on, leaving out the
    10 s after each formation change or reference stop/start (``events``: mission.events())."""
    if events is None:
        events = mission.events()
    first = min([15.0] + [e - 7.0 for e in events])
    mask = moving & (t >= first)
    for e in events:
        mask &= ~((t >= e) & (t < e + 10.0))
    return mask


def _hold_blocks(moving: NDArray[np.bool_]) -> list[tuple[int, int]]:
    blocks = []
    k = 0
    n = len(moving)
    while k < n:
        if not moving[k]:
            j = k
            while j < n and not moving[j]:
                j += 1
            blocks.append((k, j))
            k = j
        else:
            k += 1
    return blocks


def mission_metrics(mission: Mission, rec: RunRecord, names: Sequence[str]) -> dict[str, Any]:
    """The figures of a run (mm, degrees, s), overall and per robot."""
    err = rec.xy - rec.xi_d  # (K, N, 2)
    norm = np.hypot(err[..., 0], err[..., 1])
    events = mission.events()
    ss = steady_mask(mission, rec.t, rec.moving, events)
    if not ss.any():
        # A run too short for the steady window (a test, --duration): its second half.
        ss = rec.moving & (rec.t >= rec.t[-1] / 2)
    ez = F.formation_error(rec.z, rec.zd)  # (K, N, 2), alpha rows wrapped

    first_event = events[0] if events else float(rec.t[-1]) + 1.0

    def converge(i: int) -> float | None:
        window = rec.t < first_event
        bad = np.nonzero(window & (norm[:, i] > 0.05))[0]
        if not window.any():
            return None
        if len(bad) == 0:
            return 0.0
        last = bad[-1]
        if last + 1 >= len(rec.t) or not window[last + 1]:
            return None
        return float(rec.t[last + 1])

    holds = [(a, b) for a, b in _hold_blocks(rec.moving) if b - a >= 5 and a > 0]
    per_robot: dict[str, Any] = {}
    for i, name in enumerate(names):
        r: dict[str, Any] = {}
        if ss.any():
            r["ss_max_mm"] = float(np.max(np.abs(err[ss, i, :])) * 1000)
            r["rms_mm"] = float(np.sqrt(np.mean(norm[ss, i] ** 2)) * 1000)
            if i > 0:
                r["ss_alpha_max_deg"] = float(np.degrees(np.max(np.abs(ez[ss, i, 0]))))
                r["ss_l_max_mm"] = float(np.max(np.abs(ez[ss, i, 1])) * 1000)
        if holds:
            # Error at the end of each stop, once the robots have settled.
            r["hold_max_mm"] = float(max(norm[b - 1, i] for _, b in holds) * 1000)
            last = holds[-1][1] - 1
            if i == 0 and last == len(rec.t) - 1:
                # The fixed point the mission ends at: the leader's heading there.
                r["final_heading_error_deg"] = abs(math.degrees(math.remainder(
                    float(rec.psi[last, 0] - rec.ref_psi[last]), 2 * math.pi)))
        r["t_converge_s"] = converge(i)
        per_robot[name] = r

    def worst(key: str) -> float | None:
        values = [r[key] for r in per_robot.values() if r.get(key) is not None]
        return max(values) if values else None

    return {
        "mission": mission.name,
        "ss_max_mm": worst("ss_max_mm"),
        "rms_mm": worst("rms_mm"),
        "hold_max_mm": worst("hold_max_mm"),
        "final_heading_error_deg": worst("final_heading_error_deg"),
        "t_converge_s": worst("t_converge_s"),
        "paper_error_mm": mission.paper_error_mm,
        "robots": per_robot,
    }
