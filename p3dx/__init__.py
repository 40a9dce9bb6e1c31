"""p3dx-bridge: talk to Pioneer 3-DX robots (ARCOS) from Python.

    import p3dx

    with p3dx.connect("/dev/ttyUSB0") as robot:      # or "socket://host:8101", or "sim://"
        robot.enable_motors()
        robot.set_velocity(0.3, 0.0)                   # m/s, rad/s; refresh within 0.6 s
        state = robot.wait_state()                     # pose, velocities, battery, flags, time

`connect` opens any URL pyserial opens (a serial device, ``socket://HOST:PORT``, a pty path)
as a threaded `Robot` on the wall clock, and ``sim://[NAME]`` as a `LockstepRobot`: an emulated
P3-DX on a virtual clock of its own, with the same API (time passes while it waits). The
controllers live in ``p3dx.control``, the programs behind the ``p3dx`` command in
``p3dx.tools``; docs/library.md shows the API with runnable examples.
"""

from __future__ import annotations

import os
from typing import Any

from p3dx.driver import (
    Closed,
    CommandTimeout,
    Connected,
    ConnectError,
    ConnectFailed,
    Event,
    Identity,
    Limits,
    Lost,
    Notice,
    Packet,
    Reconnected,
    Robot,
    RobotState,
    SetBaud,
    SonarReading,
    State,
)
from p3dx.driver.lockstep import LockstepRobot, LockstepWorld
from p3dx.errors import (
    Failure,
    InputError,
    MissionFailure,
    P3dxError,
    ProtocolError,
    RobotConnectionError,
)
from p3dx.params import RobotParams, load_params

__version__ = "0.1.0"

__all__ = [
    "Closed",
    "CommandTimeout",
    "ConnectError",
    "ConnectFailed",
    "Connected",
    "Event",
    "Failure",
    "Identity",
    "InputError",
    "Limits",
    "LockstepRobot",
    "LockstepWorld",
    "Lost",
    "MissionFailure",
    "Notice",
    "P3dxError",
    "Packet",
    "ProtocolError",
    "Reconnected",
    "Robot",
    "RobotConnectionError",
    "RobotParams",
    "RobotState",
    "SetBaud",
    "SonarReading",
    "State",
    "connect",
    "load_params",
]


def connect(url: str, *, params: RobotParams | str | os.PathLike[str] | None = None,
            log: Any = None, name: str = "robot",
            initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
            command_timeout: float | None = 0.6, timeout: float = 12.0,
            baud: int | None = None, reconnect: bool = True) -> Robot | LockstepRobot:
    """Connect to the robot at ``url`` and return it, connected, with a first state in hand.

    ``params``: `RobotParams` or a YAML / ARIA ``.p`` path (default: chosen by the robot's
    SYNC2 subtype). ``log``: an MCAP path or a `p3dx.log.LogWriter` to record into. ``name``:
    the robot's name in the log. ``initial_pose``: (x m, y m, yaw rad) the odometry starts
    at. ``command_timeout``: seconds without a new velocity after which the driver stops the
    robot (None: never). ``timeout``: seconds to wait for the connection. ``baud``: the
    serial baud to start at (9600). ``reconnect``: connect again after a lost link.

    Raises `ConnectError` (a `RobotConnectionError`) with the reason, `InputError` for a URL
    or params file that cannot be used.
    """
    if isinstance(params, (str, os.PathLike)):
        params = load_params(params)
    if str(url).startswith("sim://"):
        from p3dx.driver.lockstep import connect_sim

        if log is not None and not hasattr(log, "message"):
            from p3dx.log import LogWriter

            log = LogWriter(log)
        robot = connect_sim(str(url), params=params, log=log, initial_pose=initial_pose,
                            command_timeout=command_timeout, reconnect=reconnect)
        if name != "robot" and robot.name == "robot":
            robot.name = name
        return robot
    return Robot.connect(url, params=params, baud=baud, log=log, timeout=timeout, name=name,
                         initial_pose=initial_pose, command_timeout=command_timeout,
                         reconnect=reconnect)
