"""The Pioneer 3-DX driver: the sans-I/O core and the shells that move its bytes.

* `core` — `DriverCore`: bytes and time in, events and bytes out (phases, timers, SIP → state);
  it *has* its handshake (`handshake`), its command state (`commands`) and its odometry
  (`odometry`); `state` holds the public types (RobotState, Limits, events, counters) and
  `sip_check` the false-frame guard.
* `robot` — `Robot`: the threaded shell over any pyserial port, on the wall clock.
* `lockstep` — `LockstepRobot`: the same API on a virtual clock shared with emulated robots.
* `urls` — what a robot URL may be, checked before pyserial sees it.
"""

from __future__ import annotations

from p3dx.driver.core import DriverCore
from p3dx.driver.handshake import MODEM_STRING
from p3dx.driver.robot import Robot
from p3dx.driver.state import (
    BAUD_CODES,
    STANDARD_BAUDS,
    Closed,
    CommandTimeout,
    Connected,
    ConnectError,
    ConnectFailed,
    DriverStats,
    Event,
    Identity,
    Limits,
    Lost,
    Notice,
    Packet,
    Reconnected,
    RobotState,
    SetBaud,
    SonarReading,
    State,
)

__all__ = [
    "BAUD_CODES",
    "MODEM_STRING",
    "STANDARD_BAUDS",
    "Closed",
    "CommandTimeout",
    "ConnectError",
    "ConnectFailed",
    "Connected",
    "DriverCore",
    "DriverStats",
    "Event",
    "Identity",
    "Limits",
    "Lost",
    "Notice",
    "Packet",
    "Reconnected",
    "Robot",
    "RobotState",
    "SetBaud",
    "SonarReading",
    "State",
]
