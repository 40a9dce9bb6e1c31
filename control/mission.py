"""A formation mission: robots, the leader's reference, a formation schedule and gains.

The public names of the mission, in one place. They live along their concepts:

* `control/mission_spec.py`: the mission as data (:class:`Mission` and its parts, the bounds
  it keeps, :func:`control_every`, :func:`pair_mission`);
* `control/mission_file.py`: reading it from YAML (:func:`load_mission`,
  :func:`parse_mission`; every mistake one :class:`MissionError` naming file and field);
* `control/mission_control.py`: the pure control step of a whole formation at T0
  (:class:`MissionController`);
* `control/metrics.py`: a run's figures (:class:`RunRecord`, :func:`mission_metrics`).
"""

from __future__ import annotations

from .metrics import RunRecord, Window, mission_metrics, steady_mask, steady_windows
from .mission_control import (
    PAPER_LAW_V_MAX_MPS,
    POINT_SPEED_HEADROOM_MPS,
    MissionController,
    StepResult,
)
from .mission_file import HOLD_SWING_MPS, HOLD_TURN_RATE_RADPS, load_mission, parse_mission
from .mission_spec import (
    MAX_DURATION_S,
    MAX_FORMATION_CHANGES,
    MAX_NAME_CHARS,
    MAX_ROBOTS,
    MAX_SEGMENTS,
    MAX_T0_S,
    MAX_TEXT_CHARS,
    MIN_T0_S,
    ROBOT_NAME_RE,
    ROBOT_NAME_RULE,
    ControllerConfig,
    EmulatorConfig,
    FormationChange,
    Law,
    Mission,
    MissionError,
    RobotSpec,
    control_every,
    pair_mission,
    turn_rate_bound_dps,
)

__all__ = [
    "HOLD_SWING_MPS", "HOLD_TURN_RATE_RADPS", "MAX_DURATION_S", "MAX_FORMATION_CHANGES",
    "MAX_NAME_CHARS", "MAX_ROBOTS", "MAX_SEGMENTS", "MAX_T0_S", "MAX_TEXT_CHARS", "MIN_T0_S",
    "PAPER_LAW_V_MAX_MPS", "POINT_SPEED_HEADROOM_MPS", "ROBOT_NAME_RE", "ROBOT_NAME_RULE",
    "ControllerConfig", "EmulatorConfig", "FormationChange", "Law", "Mission", "MissionController",
    "MissionError", "RobotSpec", "RunRecord", "StepResult", "Window", "control_every",
    "load_mission", "mission_metrics", "pair_mission", "parse_mission", "steady_mask",
    "steady_windows",
    "turn_rate_bound_dps",
]
