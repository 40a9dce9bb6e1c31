"""Missions that arrive over the network: size-checked YAML, validated missions, formation
changes applied to a running mission."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from p3dx.control.mission import Mission, MissionController, MissionError, parse_mission
from p3dx.fleet.messages import (
    MAX_MISSION_NODES,
    MAX_MISSION_ROBOTS,
    MAX_MISSION_YAML,
    FormationMsg,
)

# ---------------------------------------------------------------------------------------------
# Missions from the network


def _count_nodes(data: Any, limit: int) -> int:
    """Nodes of a YAML document, counting through aliases; stops past ``limit``."""
    count = 0
    stack = [data]
    while stack:
        item = stack.pop()
        count += 1
        if count > limit:
            return count
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return count


def mission_data(text: str, source: str) -> Any:
    """The YAML of a mission sent over the network, with size checks; MissionError."""
    if len(text) > MAX_MISSION_YAML:
        raise MissionError(f"{source}: mission YAML longer than {MAX_MISSION_YAML} characters")
    from p3dx.safe_yaml import load

    # The project's one loader: depth, alias and integer limits while parsing.
    data = load(text, source, MissionError, max_bytes=MAX_MISSION_YAML,
                max_nodes=MAX_MISSION_NODES)
    if _count_nodes(data, MAX_MISSION_NODES) > MAX_MISSION_NODES:
        raise MissionError(f"{source}: mission YAML has more than {MAX_MISSION_NODES} nodes")
    return data


#: the shortest sample time a daemon's memory bound is stated for (a P3-DX sends a SIP every
#: 100 ms; a shorter T0 only re-uses SIPs): a daemon accepts at most max_duration_s / this
#: samples, whatever T0 the mission asks for
MIN_BUDGET_T0_S = 0.1


def mission_from_text(text: str, source: str, *, max_duration_s: float = 3600.0) -> Mission:
    """Parse and validate a mission sent as YAML text; MissionError names what is wrong.

    A daemon's memory for a mission grows with its samples (duration_s / t0_s): at most
    ``max_duration_s / MIN_BUDGET_T0_S`` are accepted, so a tiny t0_s cannot exhaust it."""
    mission = parse_mission(mission_data(text, source), source)
    if mission.duration_s > max_duration_s:
        raise MissionError(f"{source}: duration_s: {mission.duration_s:g} s is longer than "
                           f"this daemon accepts ({max_duration_s:g} s)")
    samples = mission.duration_s / mission.t0_s
    budget = max_duration_s / MIN_BUDGET_T0_S
    if samples > budget:
        raise MissionError(f"{source}: t0_s: {mission.t0_s:g} s gives {samples:.3g} samples in "
                           f"{mission.duration_s:g} s; this daemon accepts at most "
                           f"{budget:.0f} (safety.max_mission_s / {MIN_BUDGET_T0_S:g} s)")
    if mission.n_robots > MAX_MISSION_ROBOTS:
        raise MissionError(f"{source}: robots: at most {MAX_MISSION_ROBOTS}")
    return mission


def start_gap(mission: Mission, index: int, position: tuple[float, float]) -> float:
    """How far robot ``index``'s place at t = 0 is from ``position`` (m): a daemon refuses a
    mission whose reference starts far from its robot (`p3dx check`: MAX_START_GAP_M)."""
    n = mission.n_robots
    ctl = MissionController(mission, np.zeros((n, 6)), np.full(n, 0.2), np.ones(n), np.ones(n))
    place = ctl.plan(np.array([0.0]))[0][index]
    return math.hypot(float(place[0]) - position[0], float(place[1]) - position[1])


def apply_formation_change(data: Any, msg: FormationMsg, source: str) -> tuple[Any, Mission]:
    """The mission data with the change at ``msg.t_s`` replacing the schedule from then on;
    validated as a whole. Returns (new data, new mission); MissionError if the shape is bad."""
    if not isinstance(data, dict) or not isinstance(data.get("formation"), list):
        raise MissionError(f"{source}: the running mission has no formation list")
    kept = [c for c in data["formation"] if isinstance(c, dict)
            and isinstance(c.get("t_s"), int | float) and c["t_s"] < msg.t_s]
    entry = {"t_s": msg.t_s, "shape": msg.shape, "blend_s": msg.blend_s}
    new = dict(data)
    new["formation"] = kept + [entry]
    if _count_nodes(new, MAX_MISSION_NODES) > MAX_MISSION_NODES:
        raise MissionError(f"{source}: formation change too large")
    return new, parse_mission(new, source)
