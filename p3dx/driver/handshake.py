"""The driver's connection handshake, as ARIA's ``asyncConnectHandler`` (PROTOCOL.md 2.2).

SYNC0/1/2 with a 1 s wait each, the "robot already open" case, the no-reply recovery (CLOSE 1
at every baud, OPEN 1 to dislodge), the baud hunt on a silent serial link, OPEN 1, CONFIG 1
with or without a reply, and HOSTBAUD with ARIA's fallback. A mixin of
`p3dx.driver.DriverCore`: the core's phase, timers and script drive it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from p3dx import protocol as P
from p3dx.driver.odometry import heading_period
from p3dx.driver.state import (
    BAUD_CODES,
    STANDARD_BAUDS,
    Connected,
    ConnectFailed,
    Identity,
    Limits,
    Notice,
    Reconnected,
    SetBaud,
)
from p3dx.params import BUILTIN_SUBTYPES, RobotParams, UnknownRobotError, builtin_params

if TYPE_CHECKING:
    from p3dx.driver.odometry import Odometry
    from p3dx.driver.state import DriverStats, Event, Phase

# ARIA's order for the "close at every baud" recovery (PROTOCOL.md 2.2).
_SWEEP_BAUDS = (9600, 38400, 115200, 19200, 57600)

# ARIA's radio-modem string, written on serial links before the first SYNC (2.1).
MODEM_STRING = b"WMS2\r"


class Handshake:
    """Connection phases of `DriverCore` (sync, close_window, open_delay, config, baud)."""

    # the core's attributes this part uses
    phase: Phase
    params: RobotParams | None
    given_params: RobotParams | None
    identity: Identity | None
    config: P.Config | None
    limits: Limits | None
    stats: DriverStats
    odometry: Odometry
    serial: bool
    baud: int
    start_baud: int
    auto_baud: bool
    reconnect: bool
    was_connected: bool
    failure: str | None
    sync_timeout_s: float
    config_timeout_s: float
    _events: list[Event]
    _script: list[tuple[float, str, Any]]
    _deadline: float
    _user_limits: dict[str, float]

    # -- internals: handshake --------------------------------------------------------------

    def _begin_sync(self, now: float, fresh: bool) -> None:
        self._script.clear()
        if fresh:
            self._drain()
            self._attempts = 0
            self._no_reply = 0
            self._answered = False
            self._hunt_index = 0
        self.identity = None
        self.config = None
        self._config_wanted = False
        self.phase = "sync"
        if self.serial and fresh:
            self._send(MODEM_STRING, now)
        self._send_sync(now, 0)

    def _send_sync(self, now: float, step: int) -> None:
        self.phase = "sync"
        self._step = step
        if step == 0:
            self._attempts += 1
            self.stats.sync_attempts += 1
        self._send(P.Sync(step), now)
        self._deadline = now + self.sync_timeout_s

    def _sync_timeout(self, now: float) -> None:
        self._no_reply += 1
        self.stats.no_reply += 1
        n = self._no_reply
        others = [b for b in STANDARD_BAUDS if b != self.start_baud]
        hunting = self.serial and self.auto_baud
        limit = 3 + len(others) + 1 if hunting else 6
        if (n >= limit or self._attempts > 50) and not self._reconnecting():
            bauds = f" at {', '.join(map(str, [self.start_baud] + others))} baud" if hunting \
                else ""
            self._fail(now, f"no reply from the robot to SYNC0 after {n} attempts{bauds}")
            return
        if n >= limit:
            # Reconnecting never gives up: start the recovery over.
            self._no_reply = n = 0
            self._answered = False
        if self.serial and n == 2 and not self._answered:
            # ARIA: a robot left open at another baud is closed at every baud.
            self._events.append(Notice(now, "no reply: sending CLOSE 1 at every baud"))
            script: list[tuple[float, str, Any]] = []
            t = now
            for b in _SWEEP_BAUDS:
                script += [(t, "baud", b), (t, "send", P.Close(1))]
                t += 0.003
            script += [(t, "baud", self.baud), (t, "call", self._sync_again)]
            self._script = script
            self._deadline = math.inf
            return
        if hunting and n >= 3 and not self._answered:
            self._hunt_index = (self._hunt_index + 1) % len(STANDARD_BAUDS)
            order = [self.start_baud] + others
            b = order[self._hunt_index % len(order)]
            if b != self.baud:
                self._events.append(Notice(now, f"no reply: trying {b} baud"))
                self._script = [(now, "baud", b), (now, "call", self._sync_again)]
                self._deadline = math.inf
                return
        self._sync_again(now)

    def _sync_again(self, now: float) -> None:
        if self._no_reply > 3:
            # ARIA: "dislodge" a robot that is synced but not open.
            self._send(P.Open(1), now)
        self._send_sync(now, 0)

    def _fail(self, now: float, reason: str) -> None:
        self.phase = "failed"
        self.failure = reason
        self._script.clear()
        self._deadline = math.inf
        self._events.append(ConnectFailed(now, reason))

    def _reconnecting(self) -> bool:
        return self.was_connected and self.reconnect

    def _on_sync2(self, reply: P.Sync2Reply, now: float) -> None:
        identity = Identity(reply.name, reply.robot_type, reply.subtype.lower())
        self.identity = identity
        params = self.given_params
        if params is None:
            params = _params_for_subtype(identity.subtype)
            if params is None:
                self._send(P.Close(1), now)
                self._fail(now, f"robot {identity.name!r} has unknown subtype "
                                f"{identity.subtype!r} (built-in: {', '.join(BUILTIN_SUBTYPES)});"
                                f" give a params file (YAML or ARIA .p)")
                return
            if params.subtype != identity.subtype:
                self._events.append(Notice(now, f"subtype {identity.subtype!r}: using the "
                                                f"{params.subtype!r} parameters"))
        self.params = params
        self.odometry.heading_period = heading_period(params.angle_conv_factor)
        self._sonar_ranges = [None] * len(params.sonar_poses)
        self.phase = "open_delay"
        self._deadline = math.inf
        # ARIA sleeps one cycle, then OPEN 1 and CONFIG 1.
        t = now + 0.1
        self._script = [(t, "send", P.Open(1)), (t, "call", self._begin_config)]

    def _begin_config(self, now: float) -> None:
        assert self.params is not None
        self.phase = "config"
        self._config_wanted = True
        self.limits = Limits.from_params(self.params)
        self._send(P.ConfigRequest(1), now)
        self._deadline = now + self.config_timeout_s
        self._config_resend_at = self._next_config_resend(now)
        self._last_sip = now  # the loss timer starts at OPEN
        self._sips_since_open = 0
        self._open_retried = False

    def _config_timeout(self, now: float) -> None:
        if self._sips_since_open == 0 and not self._open_retried:
            # Neither CONFIG nor a SIP: the OPEN itself was probably lost on the line.
            self._open_retried = True
            self._events.append(Notice(now, "no SIP and no CONFIG after OPEN: OPEN again"))
            self._send(P.Open(1), now)
            self._send(P.ConfigRequest(1), now)
            self._deadline = now + 0.5
            self._config_resend_at = math.inf
            return
        self._after_config(now)

    def _next_config_resend(self, now: float) -> float:
        # ARIA re-sends CONFIG at most every 200 ms; none in the last few ms of the wait.
        t = now + 0.2
        return t if t < self._deadline - 0.01 else math.inf

    def _after_config(self, now: float) -> None:
        self._config_resend_at = math.inf
        target = self.switch_to_baud
        c = self.config
        if (self.serial and c is not None and c.reset_baud == 2 and target in BAUD_CODES
                and target > self.baud):
            self.phase = "baud"
            self._deadline = math.inf
            self._baud_target = target
            self._baud_from = self.baud
            self._drain()
            self._send(P.HostBaud(BAUD_CODES[target]), now)
            self._baud_wait_from = now + 0.02
            self._script = [
                (now + 0.01, "baud", target),
                (now + 0.02, "send", P.Pulse()),
                (now + 0.02, "call", self._baud_wait),
            ]
            return
        self._connected(now)

    def _baud_wait(self, now: float) -> None:
        self._deadline = now + 0.1
        self._baud_give_up = now + 0.9

    def _baud_tick(self, now: float) -> None:
        if now >= self._baud_give_up:
            self.stats.baud_switch_failures += 1
            self._events.append(Notice(now, f"no packet at {self._baud_target} baud: "
                                            f"staying at {self._baud_from}"))
            self._set_baud(self._baud_from, now)
            self._connected(now)
            return
        self._send(P.Pulse(), now)
        self._deadline = now + 0.1

    def _baud_ok(self, now: float) -> None:
        self.stats.baud_switches += 1
        self._script.clear()
        self._connected(now)

    def _set_baud(self, baud: int, now: float) -> None:
        if baud != self.baud:
            self.baud = baud
            self._drain()
            self._events.append(SetBaud(now, baud))

    def _connected(self, now: float) -> None:
        assert self.params is not None and self.identity is not None
        if self.limits is None:
            self.limits = Limits.from_params(self.params)
        self.phase = "connected"
        self._deadline = math.inf
        self._script.clear()
        self._trans = self._rot = None
        self._last_velocity_at = now
        self._last_sip = max(self._last_sip, now - self.sip_cycle_s)
        if self.config is None:
            # ARIA's config reader asks once more after connecting.
            self._send(P.ConfigRequest(1), now)
        if self._user_limits:
            self._apply_limits(now, dict(self._user_limits))
        kind = Reconnected if self.was_connected else Connected
        if self.was_connected:
            self.stats.reconnects += 1
        else:
            self.stats.connects += 1
        self.was_connected = True
        self._events.append(kind(now, self.identity, self.config, self.params, self.limits,
                                 self.baud))



def _params_for_subtype(subtype: str) -> RobotParams | None:
    """Built-in parameters of ``subtype``, or of its family for ARIA's accessory variants
    (``p3dx-sh-lms500`` is a ``p3dx-sh`` with a laser: same wheels, same counters)."""
    try:
        return builtin_params(subtype)
    except UnknownRobotError:
        pass
    for family in sorted(BUILTIN_SUBTYPES, key=len, reverse=True):
        if subtype.startswith(family + "-"):
            return builtin_params(family)
    return None
