"""Reading a mission from YAML (the format of README "Missions").

``load_mission(path)`` reads and validates the file; every mistake is one
:class:`~p3dx.control.mission_spec.MissionError` naming the file, the field and what was
expected. A hold with a new heading is planned here as a turn on the spot (HOLD_SWING_MPS).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from p3dx.safe_yaml import quote

from . import formation as F
from . import trajectory as T
from .mission_spec import (
    MAX_DURATION_S,
    MAX_FORMATION_CHANGES,
    MAX_NAME_CHARS,
    MAX_ROBOTS,
    MAX_SEGMENTS,
    MAX_SPEED_MPS,
    MAX_T0_S,
    MAX_TEXT_CHARS,
    MIN_T0_S,
    ROBOT_NAME_RE,
    ROBOT_NAME_RULE,
    ControllerConfig,
    EmulatorConfig,
    FormationChange,
    Mission,
    MissionError,
    RobotSpec,
)

#: The largest magnitude of any number of a mission (m, s, m/s, degrees, turns): 100 km is
#: far beyond any floor a P3-DX drives, and within it a reference's arithmetic keeps far
#: below a millimetre (a circle of radius 1e20 m put its reference 6 km off by cancellation,
#: and NaN at 1e308).
MAX_MAGNITUDE = 1.0e5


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
        if abs(value) > MAX_MAGNITUDE:
            self.fail(key, f"expected a number within +-{MAX_MAGNITUDE:g}, got {quote(value)}")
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
                or not all(isinstance(v, int | float) and not isinstance(v, bool)
                           and _finite(v) and abs(v) <= MAX_MAGNITUDE for v in item)):
            raise MissionError(f"{f.source}: {where}: expected [x_m, y_m], numbers within "
                               f"+-{MAX_MAGNITUDE:g}, got {quote(item)}")
        out.append((float(item[0]), float(item[1])))
    return out


def _speed(f: _Fields, *, stop: bool = False) -> float:
    """A segment's speed: > 0 (``stop``: >= 0), at most MAX_SPEED_MPS."""
    if stop:
        return f.number("speed_mps", lo=0, hi=MAX_SPEED_MPS)
    return f.number("speed_mps", positive=True, hi=MAX_SPEED_MPS)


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


#: How far a first polyline's first point may lie from reference.start (m): rounding only.
POLYLINE_START_TOLERANCE_M = 0.01


def _polyline_from_start(where: str, item: Any, start: tuple[float, float],
                         source: str) -> None:
    """A polyline starts at its first point: as the first segment, a first point away from
    reference.start would replace it silently (issue 20), so it is refused."""
    if not isinstance(item, dict) or set(item) != {"polyline"}:
        return
    body = item["polyline"]
    points = body.get("points_m") if isinstance(body, dict) else None
    if not isinstance(points, list) or not points or not isinstance(points[0], list) \
            or len(points[0]) != 2 or not all(isinstance(v, (int, float)) for v in points[0]):
        return  # _segment says what is wrong with it
    x, y = (float(v) for v in points[0])
    if math.isfinite(x) and math.isfinite(y) and \
            math.hypot(x - start[0], y - start[1]) > POLYLINE_START_TOLERANCE_M:
        raise MissionError(
            f"{source}: {where}.polyline.points_m[0]: expected the reference's start "
            f"[{start[0]:g}, {start[1]:g}] (a polyline starts at its first point; as the first "
            f"segment it would replace reference.start), got {quote(points[0])}")


def _segment(where: str, item: Any, source: str) -> list[T.Segment]:
    if not isinstance(item, dict) or len(item) != 1:
        raise MissionError(
            f"{source}: {where}: expected one of line, circle, eight, lemniscate, hold, turn, "
            f"polyline with its fields, got {quote(item)}")
    kind, body = next(iter(item.items()))
    f = _Fields(body, f"{where}.{kind}", source)
    seg: list[T.Segment]
    if kind == "line":
        seg = [T.Line(_speed(f, stop=True), duration=f.number("duration_s", None, lo=0),
                      length=f.number("length_m", None, lo=0), heading=_maybe_deg(f, "heading_deg"),
                      start=_maybe_xy(f, "start"))]
    elif kind == "circle":
        seg = [T.Circle(f.number("radius_m", positive=True), _speed(f),
                        duration=f.number("duration_s", None, lo=0),
                        turns=f.number("turns", None, lo=0), direction=_direction(f),
                        start_angle=_maybe_deg(f, "start_angle_deg"),
                        centre=_maybe_xy(f, "centre"))]
    elif kind == "eight":
        seg = [T.Eight(f.number("radius_m", positive=True), _speed(f),
                       laps=f.number("laps", 1.0, lo=0), heading=_maybe_deg(f, "heading_deg"),
                       start=_maybe_xy(f, "start"))]
    elif kind == "lemniscate":
        seg = [T.Lemniscate(f.number("half_width_m", positive=True),
                            _speed(f),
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
        seg = T.polyline(_xy_list(f, "points_m"), _speed(f),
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


def _check_reach(reference: T.Reference, duration: float, source: str) -> None:
    """The reference is a finite path within MAX_MAGNITUDE of the origin over the whole
    mission (sampled each second and at its end): numbers each in range can still combine
    into one that is not."""
    t = np.append(np.arange(0.0, duration, 1.0), duration)
    p = reference.sample(t)
    values = np.stack([p.x, p.y, p.vx, p.vy, p.psi, p.w])
    bad = ~(np.isfinite(values).all(axis=0) & (np.abs(values[:2]) <= MAX_MAGNITUDE).all(axis=0))
    if bad.any():
        k = int(np.argmax(bad))
        raise MissionError(f"{source}: reference: at t = {t[k]:g} s it is not a finite place "
                           f"within {MAX_MAGNITUDE:g} m of the origin (x = {float(p.x[k]):.6g}, "
                           f"y = {float(p.y[k]):.6g})")


def _params_path(path: str | None, source: str) -> str | None:
    """A robot's params file as the mission names it, relative to the mission file's folder
    (to the working directory for a mission that is not a file)."""
    if path is None:
        return None
    p = Path(path).expanduser()
    if not p.is_absolute() and not source.startswith("<"):
        p = Path(source).parent / p
    return str(p)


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
                                r.text("url", None, longest=MAX_TEXT_CHARS),
                                _params_path(r.text("params", None, longest=MAX_TEXT_CHARS),
                                             source)))
        r.done()
    names = [r.name for r in robots]
    if len(set(names)) != len(names):
        top.fail("robots", f"robot names must be unique, got {quote(names)}")
    n = len(robots)

    ref = top.sub("reference")
    rstart = ref.sub("start")
    start = (rstart.number("x_m"), rstart.number("y_m"))
    heading = math.radians(rstart.number("heading_deg", 0.0))
    rstart.done()
    segments: list[T.Segment] = []
    for where, item in ref.items("segments", MAX_SEGMENTS):
        if not segments:
            _polyline_from_start(where, item, start, source)
        segments += _segment(where, item, source)
        if len(segments) > MAX_SEGMENTS:
            ref.fail("segments", f"expected at most {MAX_SEGMENTS} segments (a polyline "
                     "counts its lines, pauses and turns), got more")
    ref.done()
    try:
        reference = T.Reference(segments, start=start, heading=heading)
    except ValueError as exc:
        raise MissionError(f"{source}: reference: {exc}") from None
    _check_reach(reference, duration, source)

    changes = []
    if n == 1:
        # One robot tracks the reference alone (its controlled point on it, the dynamic
        # controller as in a formation): no followers, no schedule.
        if "formation" in top.data:
            top.fail("formation", "a mission of one robot has no formation: leave it out")
        changes.append(FormationChange(0.0, F.Shape(np.zeros(0), np.zeros(0)), 0.0))
    for where, item in (top.items("formation", MAX_FORMATION_CHANGES) if n > 1 else []):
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
        w_max_dps=ctrl.number("w_max_dps", None, positive=True),
        point_speed_max_mps=ctrl.number("point_speed_max_mps", 0.6, positive=True),
        latency_compensation=ctrl.flag("latency_compensation", True),
        heading_smoothing_s=ctrl.number("heading_smoothing_s", 2.0, lo=0, hi=10),
    )
    gains.done()
    ctrl.done()

    emu = top.sub("emulator", {})
    scale: list[tuple[float, ...]] = []
    if emu.has("theta_scale"):
        for where, item in emu.items("theta_scale", MAX_ROBOTS):
            if (not isinstance(item, list) or len(item) != 6
                    or not all(isinstance(v, int | float) and not isinstance(v, bool)
                               and _finite(v) and v > 0 for v in item)):
                raise MissionError(f"{source}: {where}: expected a list of 6 finite factors > 0, "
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
