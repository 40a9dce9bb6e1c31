"""Is a mission feasible for its robots? The verdict ``p3dx check`` prints and ``p3dx run``
acts on: each robot's limits (its params, or those in force on the live robot), then what the
mission needs of it along the whole mission (`p3dx.control.feasibility`)."""

from __future__ import annotations

from typing import Any

from p3dx.control.feasibility import Feasibility, RobotLimits, check_mission
from p3dx.control.mission import Mission, MissionError, control_every
from p3dx.driver.urls import UrlError, check_url
from p3dx.errors import InputError, RobotConnectionError

__all__ = ["feasibility", "robot_limits"]


def _own_params(mission: Mission, params: Any) -> list[Any]:
    from p3dx.mission.session import mission_params

    return mission_params(mission, params)


def robot_limits(mission: Mission, params: Any, given: list[str]) -> list[RobotLimits]:
    """One :class:`RobotLimits` per robot: from its live CONFIG where a URL is given, else
    from its params (its own, ``robots[i].params``; ``params``; or the built-in P3-DX's)."""
    from p3dx.params import builtin_params

    own = _own_params(mission, params)
    names = [r.name for r in mission.robots]
    urls: dict[str, str] = {}
    for item in given:
        name, sep, url = item.partition("=")
        if not sep or not url:
            raise InputError(f"--robot {item!r}: expected NAME=URL, e.g. r1=/dev/ttyUSB0")
        if name not in names:
            raise InputError(f"--robot {item!r}: no robot {name!r} in the mission "
                            f"(robots: {', '.join(names)})")
        try:
            check_url(url)
        except UrlError as exc:
            raise InputError(f"--robot {name}: {exc}") from None
        urls[name] = url
    out = []
    for name, mine in zip(names, own, strict=True):
        if name not in urls:
            out.append(RobotLimits.of(mission, mine or builtin_params("p3dx-sh")))
            continue
        from p3dx.driver import Robot

        try:
            with Robot.connect(urls[name], params=mine) as robot:
                out.append(RobotLimits.of(mission, robot.params, robot.limits))
        except (OSError, TimeoutError, RuntimeError) as exc:
            raise RobotConnectionError(f"--robot {name}={urls[name]}: cannot read its limits "
                                       f"({exc})") from None
    return out


def feasibility(mission: Mission, params: Any, given: list[str] | None = None) -> Feasibility:
    """The verdict ``p3dx check`` prints and ``p3dx run`` acts on; a control period the
    robots' SIP cycle cannot give is bad input (`InputError`)."""
    from p3dx.params import builtin_params

    try:
        for mine in _own_params(mission, params):
            control_every(mission.t0_s, (mine or builtin_params("p3dx-sh")).sip_cycle_s,
                          mission.source)
    except MissionError as exc:
        raise InputError(str(exc)) from None
    return check_mission(mission, robot_limits(mission, params, given or []))
