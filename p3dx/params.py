"""Robot parameters: one frozen `RobotParams` per robot model, from YAML or ARIA `.p` files.

Physical quantities are SI (m, s, rad, m/s, rad/s, m/s², rad/s²) and say their unit in the field
name; the protocol conversion factors keep ARIA's units (PROTOCOL.md 6.2) because that is how
owners know them.

Where values come from:

* `builtin_params(subtype)` reads ``fixtures/params/<subtype>.yaml`` (p3dx, p3dx-sh).
* `load_params(path)` reads a YAML file (``.yaml``/``.yml``) or an ARIA ``.p`` file.

  - A YAML file that names every field stands alone (`base` is ignored). A partial YAML file
    overlays `base` if given, else the built-in named by its ``subtype`` key, else by its
    ``model`` key; with none of these it is an error.
  - A ``.p`` file always overlays: `base` if given, else the built-in named by its ``Subclass``
    key, else by the file's stem (``p3dx-sh.p``), as ARIA does. Known keys are converted to SI;
    ARIA's 0 for MaxVelocity, TransVelMax and the other "use the robot's config" keys keeps the
    base value, and RobotLengthFront/Rear 0 mean half of RobotLength; other ARIA keys (laser,
    IR, GPS, ...) are ignored. The model name becomes the file's stem. Sections may be written
    ``Section Name`` (what ARIA writes) or ``[Name]``; both are only read past.
  - A name that is not a built-in but starts with one (``p3dx-sh-lms1xx``, ARIA's accessory
    variants) starts from that built-in.

Every problem is a `ParamsError` that names the file, the line, the key and what was expected.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import numbers
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from p3dx.errors import InputError, P3dxError
from p3dx.paths import fixture
from p3dx.safe_yaml import MAX_FILE_BYTES, YamlLimitError, quote
from p3dx.safe_yaml import Loader as SafeYamlLoader

__all__ = [
    "BUILTIN_SUBTYPES",
    "ParamsError",
    "RobotParams",
    "UnknownRobotError",
    "builtin_params",
    "format_params_yaml",
    "load_params",
    "params_to_yaml",
]

BUILTIN_SUBTYPES: tuple[str, ...] = ("p3dx", "p3dx-sh")

# Bauds a P3-DX HOST port can be switched to; 0 is ARIA's "do not switch".
_BAUDS = (0, 9600, 19200, 38400, 57600, 115200)

# ARIA reads a sonar number as s8, so no robot can have more than 128 sonars.
_MAX_SONARS = 128


# --------------------------------------------------------------------------------------------
# Errors


class ParamsError(InputError):
    """A bad parameter file or value: ``file:line: key: what was expected, got what``."""

    def __init__(
        self,
        problem: str,
        *,
        path: str | Path | None = None,
        key: str | None = None,
        line: int | None = None,
        field: str | None = None,
        index: tuple[int, ...] = (),
        related: str | None = None,
    ) -> None:
        self.problem = problem
        self.path = None if path is None else str(path)
        self.key = key
        self.line = line
        # The RobotParams field and position inside it, so that a loader can add the location.
        self.field = field
        self.index = index
        self.related = related  # another field the problem involves (e.g. the ceiling)
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = []
        if self.path is not None:
            parts.append(self.path if self.line is None else f"{self.path}:{self.line}")
        if self.key is not None:
            parts.append(self.key)
        parts.append(self.problem)
        return ": ".join(parts)

    def located(
        self, path: str | Path, line: int | None = None, key: str | None = None
    ) -> ParamsError:
        """The same problem, placed in a file."""
        return ParamsError(
            self.problem,
            path=path,
            key=self.key if key is None else key,
            line=line,
            field=self.field,
            index=self.index,
            related=self.related,
        )


class UnknownRobotError(P3dxError, LookupError):
    """No built-in parameters for that subtype."""


# --------------------------------------------------------------------------------------------
# Value checks: each returns the normalised value or raises _Problem.


class _Problem(Exception):
    def __init__(self, message: str, index: tuple[int, ...] = ()) -> None:
        super().__init__(message)
        self.message = message
        self.index = index


def _describe(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, str):
        return quote(value)
    if isinstance(value, dict):
        return "a mapping"
    if _is_sequence(value):
        return f"a list of {len(value)}"  # type: ignore[arg-type]
    return quote(value)


def _is_sequence(value: object) -> bool:
    # Lists, tuples and numpy arrays (the calibration tool passes arrays).
    return (
        hasattr(value, "__len__")
        and hasattr(value, "__iter__")
        and not isinstance(value, (str, bytes, dict))
    )


def _finite(value: object, what: str = "a number") -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _Problem(f"expected {what}, got {_describe(value)}")
    try:
        result = float(value)
    except OverflowError:
        raise _Problem(f"expected {what}, got {quote(value)} (too large)") from None
    if not math.isfinite(result):
        raise _Problem(f"expected {what}, got {result}")
    return result


def _positive(value: object) -> float:
    result = _finite(value, "a positive number")
    if result <= 0:
        raise _Problem(f"expected a positive number, got {result:g}")
    return result


def _non_negative(value: object) -> float:
    result = _finite(value, "a number >= 0")
    if result < 0:
        raise _Problem(f"expected a number >= 0, got {result:g}")
    return result


def _up_to(limit: float, why: str) -> Callable[[object], float]:
    def check(value: object) -> float:
        result = _positive(value)
        if result > limit:
            raise _Problem(f"expected a positive number <= {limit:g} ({why}), got {result:g}")
        return result

    return check


def _text(value: object) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _Problem(f"expected a non-empty string, got {_describe(value)}")
    return value


def _baud(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value not in _BAUDS:
        choices = ", ".join(str(b) for b in _BAUDS)
        raise _Problem(f"expected one of {choices} (0 = do not switch), got {_describe(value)}")
    return int(value)


def _sonar_poses(value: object) -> tuple[tuple[float, float, float], ...]:
    if not _is_sequence(value):
        raise _Problem(f"expected a list of [x_m, y_m, th_rad] triples, got {_describe(value)}")
    items = list(value)  # type: ignore[call-overload]
    if len(items) > _MAX_SONARS:
        raise _Problem(f"expected at most {_MAX_SONARS} sonars, got {len(items)}")
    poses = []
    for i, item in enumerate(items):
        if not _is_sequence(item) or len(item) != 3:
            raise _Problem(f"expected [x_m, y_m, th_rad], got {_describe(item)}", (i,))
        triple = []
        for j, number in enumerate(item):
            try:
                triple.append(_finite(number))
            except _Problem as problem:
                raise _Problem(problem.message, (i, j)) from None
        poses.append((triple[0], triple[1], triple[2]))
    return tuple(poses)


def _six_numbers(value: object) -> tuple[float, ...]:
    if not _is_sequence(value):
        raise _Problem(f"expected a list of 6 numbers, got {_describe(value)}")
    items = list(value)  # type: ignore[call-overload]
    if len(items) != 6:
        raise _Problem(f"expected a list of 6 numbers, got {len(items)}")
    numbers_ = []
    for i, item in enumerate(items):
        try:
            numbers_.append(_finite(item))
        except _Problem as problem:
            raise _Problem(problem.message, (i,)) from None
    return tuple(numbers_)


def _theta(value: object) -> tuple[float, ...]:
    theta = _six_numbers(value)
    # theta1 and theta2 are time-constant-like factors, theta4 and theta6 the steady-state gains
    # of eq. (1): if any of them is not positive the model is not a stable plant.
    for i in (0, 1, 3, 5):
        if theta[i] <= 0:
            raise _Problem(f"expected theta{i + 1} > 0, got {theta[i]:g}", (i,))
    return theta


def _theta_std(value: object) -> tuple[float, ...] | None:
    if value is None:
        return None
    std = _six_numbers(value)
    for i, s in enumerate(std):
        if s < 0:
            raise _Problem(f"expected a standard deviation >= 0, got {s:g}", (i,))
    return std


# --------------------------------------------------------------------------------------------
# The parameters


@dataclass(frozen=True)
class _Field:
    check: Callable[[object], Any]
    unit: str  # shown in the YAML comment
    note: str  # meaning and source, shown in the YAML comment


_P62 = "docs/PROTOCOL.md 6.2"
_FLASH = "ARCOS FLASH, docs/PROTOCOL.md 4.4"

_FIELDS: dict[str, _Field] = {
    "model": _Field(_text, "name", "robot model or individual robot this file describes"),
    "robot_class": _Field(_text, "text", f"ARIA Class, SYNC2/CONFIG type ({_P62}, 4.4 #1)"),
    "subtype": _Field(_text, "text", f"ARIA Subclass, SYNC2/CONFIG subtype ({_P62}, 6.1)"),
    "dist_conv_factor": _Field(_positive, "mm per XPOS/YPOS unit", f"DistConvFactor ({_P62})"),
    "angle_conv_factor": _Field(
        _positive, "rad per THPOS unit", f"AngleConvFactor, exact 2*pi/4096 ({_P62})"
    ),
    "vel_conv_factor": _Field(_positive, "mm/s per L/R VEL unit", f"VelConvFactor ({_P62})"),
    "range_conv_factor": _Field(_positive, "mm per sonar unit", f"RangeConvFactor ({_P62})"),
    "diff_conv_factor": _Field(_positive, "1/mm", f"DiffConvFactor, 1 / half-axle ({_P62}, 6.3)"),
    "vel2_divisor": _Field(_positive, "mm/s per VEL2 unit", f"Vel2Divisor ({_P62})"),
    "gyro_scaler": _Field(_positive, "factor", f"GyroScaler ({_P62})"),
    "radius_m": _Field(_positive, "m", f"RobotRadius ({_P62})"),
    "diagonal_m": _Field(_positive, "m", f"RobotDiagonal ({_P62})"),
    "width_m": _Field(_positive, "m", f"RobotWidth ({_P62})"),
    "length_m": _Field(_positive, "m", f"RobotLength ({_P62})"),
    "length_front_m": _Field(_positive, "m", f"RobotLengthFront, axle to front ({_P62})"),
    "length_rear_m": _Field(_positive, "m", f"RobotLengthRear, axle to rear ({_P62})"),
    "max_velocity_mps": _Field(_positive, "m/s", f"MaxVelocity, client absolute max ({_P62})"),
    "max_rot_velocity_radps": _Field(
        _positive, "rad/s", f"MaxRVelocity, client absolute max ({_P62})"
    ),
    "trans_vel_top_mps": _Field(_positive, "m/s", f"TransVelTop ({_FLASH} #6)"),
    "rot_vel_top_radps": _Field(_positive, "rad/s", f"RotVelTop ({_FLASH} #5)"),
    "trans_accel_top_mps2": _Field(_positive, "m/s^2", f"TransAccelTop ({_FLASH} #8)"),
    "rot_accel_top_radps2": _Field(_positive, "rad/s^2", f"RotAccelTop ({_FLASH} #7)"),
    "trans_vel_max_mps": _Field(_positive, "m/s", f"TransVelMax, working max ({_FLASH} #26)"),
    "rot_vel_max_radps": _Field(_positive, "rad/s", f"RotVelMax, working max ({_FLASH} #25)"),
    "trans_accel_mps2": _Field(_positive, "m/s^2", f"TransAccel ({_FLASH} #32)"),
    "trans_decel_mps2": _Field(_positive, "m/s^2", f"TransDecel ({_FLASH} #33)"),
    "rot_accel_radps2": _Field(_positive, "rad/s^2", f"RotAccel ({_FLASH} #27)"),
    "rot_decel_radps2": _Field(_positive, "rad/s^2", f"RotDecel ({_FLASH} #28)"),
    "sip_cycle_s": _Field(
        _up_to(0.255, "u8 ms in CONFIG"), "s", f"SipCycle, SIP period ({_FLASH} #11, 5)"
    ),
    "watchdog_s": _Field(
        _up_to(65.535, "u16 ms in CONFIG"), "s", f"Watchdog, stop without commands ({_FLASH} #19)"
    ),
    "switch_to_baud": _Field(
        _baud, "baud", f"SwitchToBaudRate, HOSTBAUD target, 0 = stay at 9600 ({_P62}, 2.1)"
    ),
    "sonar_cycle_s": _Field(
        _up_to(0.255, "u8 ms in CONFIG"), "s", f"SonarCycle, per-array ping period ({_FLASH} #40)"
    ),
    "low_battery_v": _Field(
        _up_to(6553.5, "u16 decivolts in CONFIG"), "V", f"LowBattery alarm ({_FLASH} #17)"
    ),
    "sonar_max_range_m": _Field(
        _positive, "m", "longest range a sonar reports; P3-DX sonars reach about 5 m"
    ),
    "sonar_poses": _Field(
        _sonar_poses,
        "[x m, y m, heading rad]",
        f"SonarUnit, robot frame x forward, y left, CCW ({_P62})",
    ),
    "theta": _Field(
        _theta, "paper units", "dynamic model, paper eq. (1), u in m/s, omega in rad/s"
    ),
    "a_m": _Field(_positive, "m", "controlled point ahead of the wheel axle (paper eq. 1)"),
    "theta_std": _Field(
        _theta_std, "paper units", "standard deviations of theta from calibration; null = none"
    ),
}

# (working value, its ceiling): the firmware clips the working values to the Top values.
_AT_MOST = (
    ("trans_vel_max_mps", "trans_vel_top_mps"),
    ("rot_vel_max_radps", "rot_vel_top_radps"),
    ("trans_accel_mps2", "trans_accel_top_mps2"),
    ("trans_decel_mps2", "trans_accel_top_mps2"),
    ("rot_accel_radps2", "rot_accel_top_radps2"),
    ("rot_decel_radps2", "rot_accel_top_radps2"),
)


@dataclass(frozen=True)
class RobotParams:
    """Everything the driver, emulator and controllers need to know about one robot model.

    Values are checked (and numbers normalised to float, lists to tuples) on construction, so
    every instance is valid; a bad value raises `ParamsError`.
    """

    # identity
    model: str
    robot_class: str
    subtype: str
    # protocol conversion factors, ARIA units
    dist_conv_factor: float
    angle_conv_factor: float
    vel_conv_factor: float
    range_conv_factor: float
    diff_conv_factor: float
    vel2_divisor: float
    gyro_scaler: float
    # geometry
    radius_m: float
    diagonal_m: float
    width_m: float
    length_m: float
    length_front_m: float
    length_rear_m: float
    # client-side absolute limits
    max_velocity_mps: float
    max_rot_velocity_radps: float
    # firmware (ARCOS FLASH) values
    trans_vel_top_mps: float
    rot_vel_top_radps: float
    trans_accel_top_mps2: float
    rot_accel_top_radps2: float
    trans_vel_max_mps: float
    rot_vel_max_radps: float
    trans_accel_mps2: float
    trans_decel_mps2: float
    rot_accel_radps2: float
    rot_decel_radps2: float
    sip_cycle_s: float
    watchdog_s: float
    switch_to_baud: int
    sonar_cycle_s: float
    low_battery_v: float
    sonar_max_range_m: float
    # sensors
    sonar_poses: tuple[tuple[float, float, float], ...]
    # dynamics
    theta: tuple[float, ...]
    a_m: float
    theta_std: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name, spec in _FIELDS.items():
            try:
                value = spec.check(getattr(self, name))
            except _Problem as problem:
                key = name + "".join(f"[{i}]" for i in problem.index)
                raise ParamsError(
                    problem.message, key=key, field=name, index=problem.index
                ) from None
            object.__setattr__(self, name, value)
        for working, top in _AT_MOST:
            if getattr(self, working) > getattr(self, top):
                raise ParamsError(
                    f"expected at most {top} {getattr(self, top):g}, "
                    f"got {getattr(self, working):g}",
                    key=working,
                    field=working,
                    related=top,
                )

    def replace(self, **changes: Any) -> RobotParams:
        """A copy with some fields changed (checked like a new instance)."""
        return dataclasses.replace(self, **changes)

    @property
    def half_axle_m(self) -> float:
        """Half the distance between the wheels: ω = (R − L) / 2 × DiffConvFactor."""
        return 1.0 / self.diff_conv_factor / 1000.0

    # Protocol units <-> SI. The to-units maps round to the nearest unit and do not wrap: the
    # 15-bit / 16-bit wrapping is the protocol's business.

    def pos_units_to_m(self, units: float) -> float:
        """XPOS/YPOS units to metres."""
        return units * self.dist_conv_factor / 1000.0

    def m_to_pos_units(self, m: float) -> int:
        return round(m * 1000.0 / self.dist_conv_factor)

    def heading_units_to_rad(self, units: float) -> float:
        """THPOS units to radians, with this file's AngleConvFactor.

        A ``.p`` file's 0.00153 is ARIA's rounded value and makes a full turn read as ≈ 359.1°;
        a firmware that must count 4096 units per turn should use the exact built-in value.
        """
        return units * self.angle_conv_factor

    def rad_to_heading_units(self, rad: float) -> int:
        return round(rad / self.angle_conv_factor)

    def vel_units_to_mps(self, units: float) -> float:
        """L VEL / R VEL units to m/s."""
        return units * self.vel_conv_factor / 1000.0

    def mps_to_vel_units(self, mps: float) -> int:
        return round(mps * 1000.0 / self.vel_conv_factor)

    def range_units_to_m(self, units: float) -> float:
        """Sonar range units to metres."""
        return units * self.range_conv_factor / 1000.0

    def m_to_range_units(self, m: float) -> int:
        return round(m * 1000.0 / self.range_conv_factor)

    def wheel_speeds_mps(self, v_mps: float, omega_radps: float) -> tuple[float, float]:
        """(left, right) wheel speeds for a body velocity (PROTOCOL.md 6.3)."""
        return v_mps - omega_radps * self.half_axle_m, v_mps + omega_radps * self.half_axle_m

    def body_velocity(self, left_mps: float, right_mps: float) -> tuple[float, float]:
        """(v m/s, ω rad/s) from the wheel speeds; the inverse of `wheel_speeds_mps`."""
        return (left_mps + right_mps) / 2.0, (right_mps - left_mps) / (2.0 * self.half_axle_m)


_ALL_FIELDS = tuple(f.name for f in dataclasses.fields(RobotParams))
_REQUIRED = frozenset(
    f.name
    for f in dataclasses.fields(RobotParams)
    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
)
assert set(_FIELDS) == set(_ALL_FIELDS), "every RobotParams field needs a check"


# --------------------------------------------------------------------------------------------
# Loading


@functools.cache
def builtin_params(subtype: str) -> RobotParams:
    """The bundled parameters for a subtype (case-insensitive, as ARIA lowercases SYNC2's)."""
    name = subtype.lower()
    if name not in BUILTIN_SUBTYPES:
        raise UnknownRobotError(
            f"no built-in parameters for subtype {subtype!r}; "
            f"known subtypes: {', '.join(BUILTIN_SUBTYPES)}"
        )
    return load_params(fixture("params", f"{name}.yaml"))


def load_params(path: str | Path, base: RobotParams | None = None) -> RobotParams:
    """Read a YAML (``.yaml``/``.yml``) or ARIA ``.p`` file; see the module docstring for
    how partial files overlay `base` or a built-in."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".yaml", ".yml", ".p"):
        raise ParamsError(
            f"expected a .yaml, .yml or .p parameter file, got {path.suffix or 'no extension'!r}",
            path=path,
        )
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as error:
        raise ParamsError(f"cannot read the file: {error.strerror or error}", path=path) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ParamsError(f"larger than {MAX_FILE_BYTES // 1024} KiB: not a parameter file",
                          path=path)
    if b"\0" in raw:
        raise ParamsError("a binary file, not a parameter file (YAML or ARIA .p text)",
                          path=path)
    if suffix == ".p":
        # ARIA files are ASCII; latin-1 maps every byte, so odd bytes in comments do no harm.
        return _load_aria(path, raw.decode("latin-1"), base)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ParamsError(f"expected UTF-8 text, {error.reason}", path=path) from None
    return _load_yaml(path, text, base)


def _resolve_base(
    path: Path, candidates: Iterable[tuple[str | None, str, int | None]], how_to_fix: str
) -> RobotParams:
    """The built-in named by the first usable (key, value, line) candidate.

    A name matches a built-in exactly or by its leading dash-separated parts, so that ARIA's
    variants with accessories (``p3dx-sh-lms1xx``) start from ``p3dx-sh``.
    """
    tried = list(candidates)
    for _key, value, _line in tried:
        parts = value.lower().split("-")
        for n in range(len(parts), 0, -1):
            if "-".join(parts[:n]) in BUILTIN_SUBTYPES:
                return builtin_params("-".join(parts[:n]))
    known = ", ".join(BUILTIN_SUBTYPES)
    if not tried:
        raise ParamsError(f"{how_to_fix}; known subtypes: {known}", path=path)
    key, value, line = tried[0]
    raise ParamsError(
        f"no built-in parameters for {quote(value)} to start from ({how_to_fix}); "
        f"known subtypes: {known}",
        path=path,
        key=key,
        line=line,
    )


# ---- YAML


class _YamlLoader(SafeYamlLoader):
    """The project's loader (`p3dx.safe_yaml`: limits on depth, aliases, sizes; ``1e-5`` is a
    float, as in YAML 1.2)."""


def _load_yaml(path: Path, text: str, base: RobotParams | None) -> RobotParams:
    try:
        root = yaml.compose(text, Loader=_YamlLoader)
    except YamlLimitError as error:
        raise ParamsError(error.problem, path=path, line=error.line) from None
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        problem = error.problem or error.context or "cannot parse"
        raise ParamsError(
            f"YAML syntax error: {problem}",
            path=path,
            line=None if mark is None else mark.line + 1,
        ) from None
    except yaml.YAMLError as error:
        raise ParamsError(f"YAML error: {error}", path=path) from None
    if root is None:
        raise ParamsError("expected a mapping of parameter names to values, got nothing", path=path)
    if not isinstance(root, yaml.MappingNode):
        raise ParamsError(
            "expected a mapping of parameter names to values",
            path=path,
            line=root.start_mark.line + 1,
        )

    constructor = _YamlLoader("")
    values: dict[str, Any] = {}
    nodes: dict[str, tuple[yaml.Node, yaml.Node]] = {}
    for key_node, value_node in root.value:
        line = key_node.start_mark.line + 1
        if not isinstance(key_node, yaml.ScalarNode):
            raise ParamsError(
                "expected a parameter name as key, got a list or mapping", path=path, line=line
            )
        key = key_node.value
        if key not in _FIELDS:
            close = difflib.get_close_matches(key, _ALL_FIELDS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else "; see fixtures/params/p3dx.yaml"
            shown = key if len(key) <= 64 else quote(key)
            raise ParamsError(f"unknown key {quote(key)}{hint}", path=path, key=shown,
                              line=line)
        if key in nodes:
            first = nodes[key][0].start_mark.line + 1
            raise ParamsError(f"given twice (first at line {first})", path=path, key=key, line=line)
        try:
            values[key] = constructor.construct_object(value_node, deep=True)
        except yaml.YAMLError as error:
            raise ParamsError(
                f"cannot read the value: {error}", path=path, key=key, line=line
            ) from None
        nodes[key] = (key_node, value_node)

    def located(error: ParamsError) -> ParamsError:
        if error.field not in nodes:
            if error.related in nodes:
                return error.located(path, nodes[error.related][0].start_mark.line + 1)
            return error.located(path)
        key_node, node = nodes[error.field]
        if not error.index:
            return error.located(path, key_node.start_mark.line + 1)
        for i in error.index:
            if isinstance(node, yaml.SequenceNode) and i < len(node.value):
                node = node.value[i]
        return error.located(path, node.start_mark.line + 1)

    missing = _REQUIRED - values.keys()
    try:
        if not missing:
            return RobotParams(**values)
        if base is None:
            candidates = [
                (key, values[key], nodes[key][0].start_mark.line + 1)
                for key in ("subtype", "model")
                if isinstance(values.get(key), str)
            ]
            shown = ", ".join(sorted(missing)[:3]) + (", ..." if len(missing) > 3 else "")
            how = f"a partial file (no {shown}) needs a subtype key naming a built-in, or a base"
            base = _resolve_base(path, candidates, how)
        return base.replace(**values)
    except ParamsError as error:
        if error.path is not None:
            raise
        raise located(error) from None


# ---- ARIA .p


@dataclass(frozen=True)
class _AriaKey:
    field: str
    scale: float = 1.0  # ARIA value × scale = our value
    zero_keeps_base: bool = False  # ARIA: 0 = "use the robot's config"
    text: bool = False


_MM = 1e-3
_DEG = math.pi / 180.0

# Keys are matched case-insensitively, as ArConfig does.
_ARIA_KEYS: dict[str, _AriaKey] = {
    name.lower(): spec
    for name, spec in {
        "Class": _AriaKey("robot_class", text=True),
        "Subclass": _AriaKey("subtype", text=True),
        "DistConvFactor": _AriaKey("dist_conv_factor"),
        "AngleConvFactor": _AriaKey("angle_conv_factor"),
        "VelConvFactor": _AriaKey("vel_conv_factor"),
        "RangeConvFactor": _AriaKey("range_conv_factor"),
        "DiffConvFactor": _AriaKey("diff_conv_factor"),
        "Vel2Divisor": _AriaKey("vel2_divisor"),
        "GyroScaler": _AriaKey("gyro_scaler"),
        "RobotRadius": _AriaKey("radius_m", _MM),
        "RobotDiagonal": _AriaKey("diagonal_m", _MM),
        "RobotWidth": _AriaKey("width_m", _MM),
        "RobotLength": _AriaKey("length_m", _MM),
        # 0 here means half of RobotLength (handled below).
        "RobotLengthFront": _AriaKey("length_front_m", _MM, zero_keeps_base=True),
        "RobotLengthRear": _AriaKey("length_rear_m", _MM, zero_keeps_base=True),
        "MaxVelocity": _AriaKey("max_velocity_mps", _MM, zero_keeps_base=True),
        "MaxRVelocity": _AriaKey("max_rot_velocity_radps", _DEG, zero_keeps_base=True),
        "TransVelMax": _AriaKey("trans_vel_max_mps", _MM, zero_keeps_base=True),
        "RotVelMax": _AriaKey("rot_vel_max_radps", _DEG, zero_keeps_base=True),
        "TransAccel": _AriaKey("trans_accel_mps2", _MM, zero_keeps_base=True),
        "TransDecel": _AriaKey("trans_decel_mps2", _MM, zero_keeps_base=True),
        "RotAccel": _AriaKey("rot_accel_radps2", _DEG, zero_keeps_base=True),
        "RotDecel": _AriaKey("rot_decel_radps2", _DEG, zero_keeps_base=True),
        "SwitchToBaudRate": _AriaKey("switch_to_baud"),
    }.items()
}

_ARIA_KEY_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def _aria_number(token: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise _Problem(f"expected a number, got {quote(token)}") from None
    if not math.isfinite(value):
        raise _Problem(f"expected a finite number, got {quote(token)}")
    return value


def _load_aria(path: Path, text: str, base: RobotParams | None) -> RobotParams:
    changes: dict[str, Any] = {}
    where: dict[str, tuple[str, int]] = {}  # field -> (ARIA key as written, line)
    half_length: set[str] = set()  # length_front_m / length_rear_m given as 0
    sonars: dict[int, tuple[float, float, float, int]] = {}
    sonar_num: tuple[int, int] | None = None  # (count, line)
    seen: dict[str, int] = {}

    for number, raw_line in enumerate(text.splitlines(), start=1):
        content = raw_line.split(";", 1)[0]
        stripped = content.strip()
        if not stripped:
            continue
        if stripped.startswith("["):
            if not stripped.endswith("]") or len(stripped) < 3:
                raise ParamsError(
                    f"expected a section header like [General settings], got {quote(stripped)}",
                    path=path,
                    line=number,
                )
            continue
        tokens = stripped.split()
        key = tokens[0]
        if not _ARIA_KEY_RE.fullmatch(key):
            if content[:1].isspace():
                # ARIA wraps long comments and some versions drop the ';' of the continuation
                # lines; ARIA itself ignores them.
                continue
            raise ParamsError(
                f"expected 'Key value', 'Section Name' or '[Section]', got {quote(stripped)}",
                path=path,
                line=number,
            )
        lowered = key.lower()
        args = tokens[1:]

        def bad(problem: str, key: str = key, line: int = number) -> ParamsError:
            return ParamsError(problem, path=path, key=key, line=line)

        if lowered == "section":
            continue
        if lowered in seen and (lowered in _ARIA_KEYS or lowered == "sonarnum"):
            raise bad(f"given twice (first at line {seen[lowered]})")
        seen[lowered] = number

        try:
            if lowered == "sonarunit":
                # SonarUnit N x_mm y_mm th_deg [MTX board fields, ignored]
                if len(args) < 4:
                    raise _Problem("expected 'SonarUnit N x_mm y_mm th_deg', got "
                                   f"{quote(stripped)}")
                index = _aria_number(args[0])
                if index != int(index) or not 0 <= index < _MAX_SONARS:
                    raise _Problem(f"expected a sonar number 0..{_MAX_SONARS - 1}, got {args[0]}")
                if int(index) in sonars:
                    first = sonars[int(index)][3]
                    raise _Problem(f"sonar {int(index)} given twice (first at line {first})")
                x, y, th = (_aria_number(token) for token in args[1:4])
                sonars[int(index)] = (x * _MM, y * _MM, th * _DEG, number)
                continue
            if lowered == "sonarnum":
                count = _aria_number(args[0]) if len(args) == 1 else -1.0
                if count != int(count) or not 0 <= count <= _MAX_SONARS:
                    raise _Problem(
                        f"expected a sonar count 0..{_MAX_SONARS}, got {quote(' '.join(args))}"
                    )
                sonar_num = (int(count), number)
                continue
            spec = _ARIA_KEYS.get(lowered)
            if spec is None:
                continue  # an ARIA key we do not use (laser, IR, GPS, ...)
            if len(args) != 1:
                got = "nothing" if not args else quote(" ".join(args))
                raise _Problem(f"expected one value, got {got}")
            if spec.text:
                value: Any = args[0]
            elif spec.field == "switch_to_baud":
                baud = _aria_number(args[0])
                if baud != int(baud) or int(baud) not in _BAUDS:
                    raise _Problem(_baud_choices(args[0]))
                value = int(baud)
            else:
                aria_value = _aria_number(args[0])
                if spec.zero_keeps_base:
                    if aria_value < 0:
                        raise _Problem(f"expected a number >= 0 (0 = keep), got {args[0]}")
                    if aria_value == 0:
                        if spec.field in ("length_front_m", "length_rear_m"):
                            half_length.add(spec.field)
                            where[spec.field] = (key, number)
                        continue
                elif aria_value <= 0:
                    raise _Problem(f"expected a positive number, got {args[0]}")
                value = aria_value * spec.scale
        except _Problem as problem:
            raise bad(problem.message) from None
        changes[spec.field] = value
        where[spec.field] = (key, number)

    if sonars:
        count = len(sonars)
        missing = [i for i in range(count) if i not in sonars]
        if missing:
            stray = max(sonars)
            raise ParamsError(
                f"expected sonar numbers 0..{count - 1} without gaps, {missing[0]} is missing",
                path=path,
                key="SonarUnit",
                line=sonars[stray][3],
            )
        changes["sonar_poses"] = tuple(sonars[i][:3] for i in range(count))
        where["sonar_poses"] = ("SonarUnit", sonars[0][3])

    if base is None:
        candidates = []
        if "subtype" in changes:
            candidates.append(("Subclass", changes["subtype"], where["subtype"][1]))
        candidates.append((None, path.stem, None))
        how = "a .p file overlays the built-in named by its Subclass line or file name, or a base"
        base = _resolve_base(path, candidates, how)

    if sonar_num is not None:
        listed = len(changes.get("sonar_poses", base.sonar_poses))
        if sonar_num[0] != listed:
            source = "SonarUnit lines in the file" if sonars else f"sonars of {base.model}"
            raise ParamsError(
                f"expected {listed} (the {source}), got {sonar_num[0]}",
                path=path,
                key="SonarNum",
                line=sonar_num[1],
            )

    length = changes.get("length_m", base.length_m)
    for name in half_length:
        changes[name] = length / 2.0
    changes["model"] = path.stem
    # A .p file's working maxima (TransVelMax 1500, say) come from a real robot whose FLASH
    # Top values we do not know: the Top values rise to them rather than refuse the file.
    for working, top in _AT_MOST:
        if working in changes and changes[working] > changes.get(top, getattr(base, top)):
            changes[top] = changes[working]
    try:
        return base.replace(**changes)
    except ParamsError as error:
        if error.field in where:
            aria_key, line = where[error.field]
            raise error.located(path, line, key=f"{aria_key} ({error.key})") from None
        raise error.located(path) from None


def _baud_choices(got: str) -> str:
    choices = ", ".join(str(b) for b in _BAUDS)
    return f"expected one of {choices} (0 = do not switch), got {got}"


# --------------------------------------------------------------------------------------------
# Writing


_SECTIONS = (
    ("identity", "model"),
    ("protocol conversion factors (ARIA units)", "dist_conv_factor"),
    ("geometry", "radius_m"),
    ("client-side absolute limits (ARIA MaxVelocity / MaxRVelocity)", "max_velocity_mps"),
    ("firmware values: reported in CONFIG and used by the emulated ARCOS", "trans_vel_top_mps"),
    ("sonar", "sonar_poses"),
    ("dynamics (paper eq. 1)", "theta"),
)


def _yaml_float(value: float) -> str:
    text = repr(float(value))
    # YAML 1.1 readers (PyYAML) need a dot before the exponent to see a float.
    if "e" in text and "." not in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _yaml_scalar(value: object) -> str:
    if isinstance(value, str):
        plain = re.fullmatch(r"[A-Za-z][A-Za-z0-9_.\-]*", value)
        if plain and yaml.load(value, Loader=_YamlLoader) == value:
            return value
        return _yaml_quoted(value)
    if isinstance(value, bool) or isinstance(value, int):
        return str(value).lower()
    return _yaml_float(float(value))  # type: ignore[arg-type]


def _yaml_quoted(text: str) -> str:
    """A YAML double-quoted scalar in plain ASCII: any text survives the round trip."""
    out = []
    for char in text:
        code = ord(char)
        if char in '"\\':
            out.append("\\" + char)
        elif 0x20 <= code < 0x7F:
            out.append(char)
        elif code < 0x10000:
            out.append(f"\\u{code:04x}")
        else:
            out.append(f"\\U{code:08x}")
    return '"' + "".join(out) + '"'


def _comment(name: str, value: object) -> str:
    spec = _FIELDS[name]
    unit = spec.unit
    if unit in ("rad/s", "rad/s^2") and isinstance(value, float):
        unit = f"{unit} (= {math.degrees(value):.6g} {unit.replace('rad', 'deg')})"
    return f"{unit}; {spec.note}"


def format_params_yaml(params: RobotParams, extra_comment: str | None = None) -> str:
    """The YAML text `params_to_yaml` writes: every field, each with its unit and source."""
    lines: list[str] = []
    if extra_comment:
        lines += [f"# {line}".rstrip() for line in extra_comment.splitlines()]
    lines += [
        "# Robot parameters for p3dx-bridge (read with p3dx.params.load_params).",
        "# SI units for physical quantities; conversion factors in ARIA's units.",
    ]
    starts = {first: title for title, first in _SECTIONS}
    for name in _ALL_FIELDS:
        if name in starts:
            lines += ["", f"# --- {starts[name]}"]
        value = getattr(params, name)
        if name == "sonar_poses":
            if not value:
                lines.append(f"sonar_poses: []  # {_comment(name, value)}")
                continue
            lines.append(f"sonar_poses:  # {_comment(name, value)}")
            for i, (x, y, th) in enumerate(value):
                numbers_ = ", ".join(_yaml_float(v) for v in (x, y, th))
                lines.append(
                    f"  - [{numbers_}]  # {i}: {x * 1000:.6g} mm, {y * 1000:.6g} mm, "
                    f"{math.degrees(th):.6g} deg"
                )
        elif name in ("theta", "theta_std"):
            if value is None:
                lines.append(f"{name}: null  # {_comment(name, value)}")
                continue
            lines.append(f"{name}:  # {_comment(name, value)}")
            lines += [f"  - {_yaml_float(v)}  # theta{i + 1}" for i, v in enumerate(value)]
        else:
            lines.append(f"{name}: {_yaml_scalar(value)}  # {_comment(name, value)}")
    return "\n".join(lines) + "\n"


def params_to_yaml(params: RobotParams, path: str | Path, extra_comment: str | None = None) -> None:
    """Write `params` as a full YAML file that `load_params` reads back equal.

    `extra_comment` (may span lines) goes at the top, e.g. how theta was identified.
    """
    Path(path).write_text(format_params_yaml(params, extra_comment), encoding="utf-8")
