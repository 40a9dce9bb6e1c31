"""One record shape per topic: what every writer of a log writes and every reader expects.

A robot's records (the same whether a threaded `p3dx.driver.Robot`, a lock-step
`p3dx.driver.lockstep.LockstepRobot` or a daemon writes them):

    /<robot>/raw/rx, /<robot>/raw/tx   the bytes (`LogWriter.raw`)
    /<robot>/command  p3dx.Command     {"name": "VEL", "fields": {...}}: each protocol command sent
    /<robot>/sip      p3dx.Sip         the SIP's fields as decoded
    /<robot>/state    p3dx.RobotState  the driver's state (SI units)
    /<robot>/pose, /tf                 odometry for Foxglove (`LogWriter.pose`)
    /<robot>/event    p3dx.Event       {"type", "text"}: the driver's events

A mission's records (``p3dx run``, ``p3dx daemon``):

    /mission/info       p3dx.Mission    what the log is of (name, robots, t0)
    /mission/formation  p3dx.Formation  one control step: states, places, commands, mode
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from p3dx import protocol as P
from p3dx.log.mcap_log import COMMAND, EVENT, FORMATION, SIP

ROBOT_STATE = "p3dx.RobotState"
MISSION = "p3dx.Mission"

__all__ = [
    "MISSION",
    "ROBOT_STATE",
    "command_topic",
    "write_command",
    "write_event",
    "write_formation",
    "write_mission_info",
    "write_state",
]


def command_topic(robot: str) -> str:
    return f"/{robot}/command"


def write_command(writer: Any, robot: str, t: float, cmd: P.Command) -> None:
    writer.message(command_topic(robot), t,
                   {"name": P.packet_name(cmd), "fields": P.packet_fields(cmd)}, COMMAND)


def write_state(writer: Any, robot: str, t: float, st: Any) -> None:
    """A `RobotState` as its three records: the SIP, the state and the pose (with /tf)."""
    writer.message(f"/{robot}/sip", t, P.packet_fields(st.sip), SIP)
    writer.message(f"/{robot}/state", t, {
        "seq": st.seq, "x": st.x, "y": st.y, "yaw": st.yaw, "v": st.v, "w": st.w,
        "left": st.left, "right": st.right, "battery_v": st.battery_v,
        "motors_enabled": st.motors_enabled, "estop": st.estop,
        "stall_left": st.stall_left, "stall_right": st.stall_right,
        "front_bumpers": st.front_bumpers, "rear_bumpers": st.rear_bumpers,
        "sonar": [[r.number, r.range_m] for r in st.sonar],
    }, ROBOT_STATE)
    writer.pose(robot, t, st.x, st.y, st.yaw)


def write_event(writer: Any, robot: str, t: float, kind: str, text: str) -> None:
    writer.message(f"/{robot}/event", t, {"type": kind, "text": text}, EVENT)


def write_mission_info(writer: Any, t: float, mission: Any, names: Sequence[str]) -> None:
    writer.message("/mission/info", t, {
        "name": mission.name, "description": mission.description,
        "source": str(mission.source), "duration_s": mission.duration_s,
        "t0_s": mission.t0_s, "robots": list(names)}, MISSION)


def write_formation(writer: Any, t: float, *, k: int, t_s: float, names: Sequence[str],
                    actual: Any, measured: Any, res: Any) -> None:
    """One control step: ``actual`` the (N, 5) states the errors are of (the truth where
    known), ``measured`` from odometry, ``res`` the controller's step."""
    writer.message("/mission/formation", t, {
        "k": k, "t_s": t_s, "names": list(names),
        "xy": actual[:, :2], "psi": actual[:, 2], "measured": measured,
        "xi_d": res.xi_d, "z": res.z, "zd": res.zd, "mode": res.mode,
        "uc": res.uc, "wc": res.wc,
    }, FORMATION)
