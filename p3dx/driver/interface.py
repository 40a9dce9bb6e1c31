"""What every robot object offers, whichever clock it runs on: `p3dx.driver.Robot` (threads,
the wall clock) and `p3dx.driver.lockstep.LockstepRobot` (a virtual clock).

Both *have* a `DriverCore` (``core``): the state and the link's facts are read from it, and
every command goes through it. What differs is how a command reaches the core and how time
passes (`_command`, `wait_state`, `clock`), which each shell says itself.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

from p3dx import protocol as P
from p3dx.driver.core import DriverCore
from p3dx.driver.state import Event, Identity, Limits, RobotState
from p3dx.params import RobotParams

__all__ = ["Listener", "RobotInterface"]


class Listener:
    """A callback and whether it takes states only (`on_state`) or every event."""

    __slots__ = ("callback", "states_only")

    def __init__(self, callback: Callable[[Any], None], states_only: bool) -> None:
        self.callback = callback
        self.states_only = states_only


class RobotInterface(ABC):
    """State from the core, commands through it (see the module doc). Commands return False
    when the robot is not connected (during a reconnection, say): they are dropped, not
    queued."""

    core: DriverCore
    _listeners: list[Listener]

    @abstractmethod
    def _command(self, method: str, *args: Any, **kwargs: Any) -> bool:
        """Call the core's ``method`` at this shell's time and write what it has to send."""

    @abstractmethod
    def clock(self) -> float:
        """The time base of ``state.t`` and of events."""

    @abstractmethod
    def wait_state(self, timeout: float = 1.0, newer_than: int | None = None) -> RobotState:
        """The next state newer than ``newer_than`` (a seq; default: the latest now)."""

    # -- state and the link's facts --------------------------------------------------------

    @property
    def state(self) -> RobotState | None:
        """The latest state (None before the first SIP); ``stale`` once the link is lost."""
        return self.core.state

    @property
    def connected(self) -> bool:
        return self.core.connected

    @property
    def identity(self) -> Identity | None:
        return self.core.identity

    @property
    def config(self) -> P.Config | None:
        return self.core.config

    @property
    def params(self) -> RobotParams | None:
        return self.core.params

    @property
    def limits(self) -> Limits | None:
        return self.core.limits

    @property
    def baud(self) -> int:
        return self.core.baud

    # -- listeners -------------------------------------------------------------------------

    def on_state(self, callback: Callable[[RobotState], None]) -> Callable[[RobotState], None]:
        """Call ``callback(state)`` on each fresh SIP (a `Robot`: on its callback thread, never
        the reader's; a `LockstepRobot`: inside the call that waits). Returns it."""
        self._listeners.append(Listener(callback, True))
        return callback

    def on_event(self, callback: Callable[[Event], None]) -> Callable[[Event], None]:
        """Call ``callback(event)`` for every driver event, in order. Returns it."""
        self._listeners.append(Listener(callback, False))
        return callback

    def remove_listener(self, callback: Callable[[Any], None]) -> None:
        self._listeners = [x for x in self._listeners if x.callback is not callback]

    # -- commands --------------------------------------------------------------------------

    def enable_motors(self) -> bool:
        return self._command("enable_motors")

    def disable_motors(self) -> bool:
        return self._command("disable_motors")

    def set_velocity(self, v: float, w: float) -> bool:
        """v m/s forward, w rad/s counter-clockwise; clamped to `limits`."""
        return self._command("set_velocity", v, w)

    def set_wheel_velocities(self, left: float, right: float) -> bool:
        return self._command("set_wheel_velocities", left, right)

    def stop(self) -> bool:
        return self._command("stop")

    def e_stop(self) -> bool:
        return self._command("e_stop")

    def set_limits(self, **limits: float | None) -> bool:
        """trans_vel_max, rot_vel_max, trans_accel, trans_decel, rot_accel, rot_decel (SI)."""
        return self._command("set_limits", **limits)

    def sonar(self, on: bool) -> bool:
        return self._command("sonar", on)

    def move(self, d: float) -> bool:
        return self._command("move", d)

    def turn_to(self, yaw: float) -> bool:
        return self._command("turn_to", yaw)

    def send(self, command: P.Command) -> bool:
        return self._command("send", command)
