"""The Pioneer 3-DX driver: a sans-I/O core (`DriverCore`) and the threaded shell (`Robot`).

The core takes bytes and time and gives events and bytes to send; it never reads a clock, opens
a port or sleeps, so the same object runs over a serial port (`p3dx.driver.Robot`), in lock-step
with an emulated firmware, or under a test that feeds it hand-made bytes::

    core = DriverCore(link="tcp")
    core.start(now)
    out = core.poll(now)                    # bytes to write (SYNC0 …)
    events = core.feed(received, now)       # Connected, State, Lost, CommandTimeout, …
    core.set_velocity(0.3, 0.0, now)
    out = core.poll(now)                    # VEL + RVEL, at once
    wake_at = core.next_deadline()          # call poll(wake_at) if nothing arrives sooner

Connection follows ARIA's ``asyncConnectHandler`` (PROTOCOL.md 2.2): SYNC0/1/2 with a 1 s wait
each, the "robot already open" case (SIPs answer the SYNC: CLOSE 1, re-sync), the no-reply
recovery (CLOSE 1 at every baud, OPEN 1 to dislodge), OPEN 1, CONFIG 1 with or without a reply,
and HOSTBAUD with ARIA's fallback. Two additions: when a serial robot stays silent the core
hunts the other standard bauds, and it treats a 0x33 SIP like a 0x32 one (ARIA only closes on
0x32, so it cannot take over a real ARCOS robot that was left open and moving).

Units: SI at this boundary (m, s, rad); protocol units stay inside. Pose is the axle centre,
integrated from the SIP counters as ARIA does (4.2) and relative to the first SIP, offset by
``initial_pose``.

The core is split along its concepts: `p3dx.driver.state` (RobotState, Limits, events,
counters), `p3dx.driver.handshake` (connecting), `p3dx.driver.commands` (the setpoint and client
commands), `p3dx.driver.odometry` (raw counters to pose); this module keeps the phases, the
timers (keep-alive, command timeout, Lost), the packet dispatch and SIP → state.

Baud changes (serial only) are the shell's job: after every `poll` it must first apply
`DriverCore.baud` to the port (draining output before the change) and then write the bytes
`poll` returned. The core never queues bytes ahead of a pending baud change in the same poll.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import Any, Literal

from p3dx import protocol as P
from p3dx.driver.commands import Commands, _Rot, _Trans
from p3dx.driver.handshake import Handshake
from p3dx.driver.odometry import Odometry
from p3dx.driver.sip_check import implausible
from p3dx.driver.state import (
    BAUD_CODES,
    STANDARD_BAUDS,
    Closed,
    CommandTimeout,
    DriverStats,
    Event,
    Identity,
    Limits,
    Lost,
    Notice,
    Packet,
    Phase,
    RobotState,
    SonarReading,
    State,
)
from p3dx.params import RobotParams

__all__ = ["DriverCore"]

# A frame left half-way this long is given up (ARIA: 100 ms); SIPs come 100 ms apart, and
# the bytes of one frame follow each other within a few ms even at 9600 baud.
_FLUSH_GAP_S = 0.04

_DEG = math.pi / 180.0


# ---------------------------------------------------------------------------------------------
# The core


class DriverCore(Handshake, Commands):
    """Sans-I/O Pioneer driver. See the module docstring for the calling pattern.

    Parameters:
        params: robot parameters; None chooses them from the SYNC2 subtype (`builtin_params`).
        link: ``"serial"`` (modem string, baud recovery and switch) or ``"tcp"``.
        baud: the baud the link starts at (serial); the core asks the shell for others.
        initial_pose: (x m, y m, yaw rad) the pose takes at the first SIP.
        command_timeout: seconds without a new velocity after which the core commands zero
            velocity itself; None switches this off.
        switch_to_baud: HOSTBAUD target; None uses ``params.switch_to_baud``, 0 never switches.
        auto_baud: on a silent serial link, try the other standard bauds.
        reconnect: after a `Lost`, keep trying to connect again (in-band, forever).
        sync_timeout_s, config_timeout_s: ARIA's 1 s waits.
        lost_after_cycles: SIP cycles without a SIP that make the link lost (8).
        keepalive_s: refresh period of the setpoints or PULSE (ARIA: 500 ms).
    """

    def __init__(
        self,
        params: RobotParams | None = None,
        *,
        link: Literal["serial", "tcp"] = "serial",
        baud: int = 9600,
        initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        command_timeout: float | None = 0.6,
        switch_to_baud: int | None = None,
        auto_baud: bool = True,
        reconnect: bool = True,
        sync_timeout_s: float = 1.0,
        config_timeout_s: float = 1.0,
        lost_after_cycles: int = 8,
        keepalive_s: float = 0.5,
        close_linger_s: float = 0.05,
    ) -> None:
        if link not in ("serial", "tcp"):
            raise ValueError(f"link: expected 'serial' or 'tcp', got {link!r}")
        if baud not in BAUD_CODES:
            raise ValueError(f"baud: expected one of {', '.join(map(str, STANDARD_BAUDS))}, "
                             f"got {baud!r}")
        if switch_to_baud not in (None, 0) and switch_to_baud not in BAUD_CODES:
            raise ValueError(f"switch_to_baud: expected 0 or one of "
                             f"{', '.join(map(str, STANDARD_BAUDS))}, got {switch_to_baud!r}")
        if command_timeout is not None and not command_timeout > 0:
            raise ValueError(f"command_timeout: expected seconds > 0 or None, "
                             f"got {command_timeout!r}")
        if len(initial_pose) != 3 or not all(math.isfinite(float(v)) for v in initial_pose):
            raise ValueError(f"initial_pose: expected (x_m, y_m, yaw_rad), got {initial_pose!r}")
        self.given_params = params
        self.params: RobotParams | None = params
        self.link = link
        self.serial = link == "serial"
        self.start_baud = baud
        #: the baud the link must run at now (the shell applies it before writing)
        self.baud = baud
        self.command_timeout = command_timeout
        self._switch_to_baud = switch_to_baud
        self.auto_baud = auto_baud
        self.reconnect = reconnect
        self.sync_timeout_s = sync_timeout_s
        self.config_timeout_s = config_timeout_s
        self.lost_after_cycles = lost_after_cycles
        self.keepalive_s = keepalive_s
        self.close_linger_s = close_linger_s

        self.stats = DriverStats()
        self.decoder = P.Decoder("robot")
        self._decoded = P.DecoderStats()  # the counts of the decoders drained before
        self.phase: Phase = "idle"
        self.identity: Identity | None = None
        self.config: P.Config | None = None
        self.limits: Limits | None = None
        #: the latest state (None before the first SIP)
        self.state: RobotState | None = None
        self.failure: str | None = None
        self.was_connected = False

        self._now = 0.0
        self._out = bytearray()
        self._events: list[Event] = []
        self._script: list[tuple[float, str, Any]] = []
        self._deadline = math.inf  # phase timer (sync wait, config wait, baud wait …)

        # handshake
        self._step = 0
        self._attempts = 0
        self._no_reply = 0
        self._answered = False
        self._hunt_index = 0
        self._config_resend_at = math.inf
        self._config_wanted = False
        self._sips_since_open = 0
        self._open_retried = False
        self._baud_wait_from = 0.0
        self._baud_give_up = math.inf
        self._baud_target = 0
        self._baud_from = baud

        # link timing
        self._last_rx = -math.inf
        self._last_sip = -math.inf
        self._last_tx = -math.inf
        self._sent_at: dict[int, float] = {}

        # odometry (raw 15-bit/16-bit values of the last SIP; None = next SIP sets the origin)
        self.odometry = Odometry(initial_pose)
        self._sonar_ranges: list[float | None] = []
        self._seq = 0
        # the false-frame guard (`_plausible`)
        self._last_good_sip = -math.inf
        self._suspect: tuple[tuple[int, int, int], float] | None = None
        self._implausible_notice_at = -math.inf

        # motion
        self._trans: _Trans = None
        self._rot: _Rot = None
        self._last_velocity_at = -math.inf
        self._user_limits: dict[str, float] = {}

    # -- properties ------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.phase == "connected"

    @property
    def closed(self) -> bool:
        return self.phase in ("closed", "failed")

    @property
    def sip_cycle_s(self) -> float:
        if self.config is not None and self.config.sip_cycle:
            return self.config.sip_cycle / 1000.0
        return self.params.sip_cycle_s if self.params is not None else 0.1

    @property
    def switch_to_baud(self) -> int:
        if self._switch_to_baud is not None:
            return self._switch_to_baud
        return self.params.switch_to_baud if self.params is not None else 0

    def counters(self) -> dict[str, int]:
        """Every counter of the core and its decoders, as one flat dict."""
        out = {f.name: getattr(self.stats, f.name) for f in fields(self.stats)}
        d, old = self.decoder.stats, self._decoded
        for f in fields(d):
            name = f.name if f.name != "frames" else "frames_rx"
            out[name] = getattr(d, f.name) + getattr(old, f.name)
        return out

    def _drain(self) -> None:
        """Drop the bytes received so far (a new decoder); keep their counts."""
        d, old = self.decoder.stats, self._decoded
        for f in fields(d):
            setattr(old, f.name, getattr(old, f.name) + getattr(d, f.name))
        self.decoder = P.Decoder("robot")

    # -- driving the core ------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Begin connecting (the port is open). Call `poll` for the first bytes."""
        self._now = now
        if self.phase not in ("idle", "lost", "failed"):
            raise RuntimeError(f"start: the core is {self.phase}")
        self.failure = None
        self._begin_sync(now, fresh=True)

    def restart(self, now: float) -> None:
        """The shell reopened the port after an I/O error: connect again."""
        self._now = now
        if self.phase in ("closing", "closed"):
            return
        self.baud = self.start_baud
        self._begin_sync(now, fresh=True)

    def link_lost(self, now: float, reason: str) -> None:
        """The shell hit a read/write error or EOF. Emits `Lost`; wait for `restart`."""
        self._now = now
        if self.phase in ("closing", "closed", "failed", "lost"):
            if self.phase == "closing":
                self._finish_close(now)
            return
        if self.phase == "connected":
            self._lose(now, reason)
        else:
            # Lost during the handshake: the shell reopens and restarts the handshake.
            self._events.append(Notice(now, f"link error while connecting: {reason}"))
        self.phase = "lost"
        self._script.clear()
        self._deadline = math.inf

    def feed(self, data: bytes, now: float) -> list[Event]:
        """Bytes from the robot. Returns the events they (and any earlier poll) caused."""
        self._now = now
        if data:
            self.stats.bytes_rx += len(data)
            self._last_rx = now
            for packet in self.decoder.feed(data):
                self._on_packet(packet, now)
        return self.take_events()

    def poll(self, now: float) -> bytes:
        """Run the timers due by ``now``; return every byte waiting to be written.

        Events the timers raise wait in the queue: `take_events` (or the next `feed`) gives
        them. Before writing, the shell applies `baud` if it changed.
        """
        self._now = now
        if self.decoder.pending and now >= self._last_rx + _FLUSH_GAP_S:
            # A frame left half-way is broken; flushing also frees the frames hidden behind
            # a false header with a large count.
            for packet in self.decoder.flush():
                self._on_packet(packet, now)
        self._run_script(now)
        if not self._script or self._script[0][0] > now:
            self._run_timers(now)
            self._run_script(now)
        out = bytes(self._out)
        self._out.clear()
        return out

    def take_events(self) -> list[Event]:
        events = self._events
        self._events = []
        return events

    def next_deadline(self) -> float:
        """The time at which `poll` must run next if no bytes arrive (inf: none)."""
        t = self._deadline
        if self._script:
            t = min(t, self._script[0][0])
        if self.decoder.pending:
            t = min(t, self._last_rx + _FLUSH_GAP_S)
        if self.phase == "config":
            t = min(t, self._config_resend_at)
        if self.phase == "connected":
            t = min(t, self._connected_deadline())
        return t

    def close(self, now: float) -> None:
        """Start the shutdown: stop, ENABLE 0, (100 ms) CLOSE 1. `Closed` when done."""
        self._now = now
        if self.phase in ("closing", "closed"):
            return
        self._script.clear()
        self._deadline = math.inf
        if self.phase in ("connected", "config", "baud", "open_delay"):
            self._trans = ("vel", 0)
            self._rot = ("rvel", 0)
            self._send(P.Vel(0), now)
            self._send(P.RVel(0), now)
            self._send(P.Enable(0), now)
            t = now + 0.1
            self._script = [(t, "send", P.Close(1)), (t + self.close_linger_s, "closed", None)]
            self.phase = "closing"
        elif self.phase in ("sync", "close_window"):
            # Synced or half-synced: CLOSE puts the robot back into its wait state.
            self._send(P.Close(1), now)
            self._script = [(now + self.close_linger_s, "closed", None)]
            self.phase = "closing"
        else:
            self._finish_close(now)

    # -- internals: timers -----------------------------------------------------------------

    def _run_script(self, now: float) -> None:
        script = self._script
        while script and script[0][0] <= now:
            _, kind, arg = script[0]
            if kind == "baud" and self._out:
                # Bytes queued before a baud change go out first, at the old baud: the
                # shell writes them, then calls poll again at once (the deadline is past).
                return
            script.pop(0)
            if kind == "send":
                self._send(arg, now)
            elif kind == "baud":
                self._set_baud(arg, now)
            elif kind == "closed":
                self._finish_close(now)
            else:
                arg(now)

    def _run_timers(self, now: float) -> None:
        phase = self.phase
        if phase == "connected":
            self._connected_timers(now)
            return
        if now < self._deadline and not (phase == "config" and now >= self._config_resend_at):
            return
        if phase == "sync":
            self._sync_timeout(now)
        elif phase == "close_window":
            self._deadline = math.inf
            self._send_sync(now, 0)
        elif phase == "config":
            if now >= self._deadline:
                self._config_timeout(now)
            else:
                self._send(P.ConfigRequest(1), now)
                self._config_resend_at = self._next_config_resend(now)
        elif phase == "baud":
            self._baud_tick(now)

    def _connected_deadline(self) -> float:
        t = self._last_sip + self.lost_after_cycles * self.sip_cycle_s
        refresh = self._refresh_numbers()
        if refresh:
            sent_at = self._sent_at
            t = min(t, min(sent_at.get(number, -math.inf) for number in refresh)
                    + self.keepalive_s)
        else:
            t = min(t, self._last_tx + self.keepalive_s)
        if self.command_timeout is not None and self._velocity_nonzero():
            t = min(t, self._last_velocity_at + self.command_timeout)
        return t

    def _velocity_nonzero(self) -> bool:
        trans, rot = self._trans, self._rot
        if trans is not None:
            if trans[0] == "vel" and trans[1] != 0:
                return True
            if trans[0] == "vel2" and trans[1] != (0, 0):
                return True
        return rot is not None and rot[0] == "rvel" and rot[1] != 0

    def _connected_timers(self, now: float) -> None:
        cycle = self.sip_cycle_s
        if now >= self._last_sip + self.lost_after_cycles * cycle:
            self._lose(now, f"no SIP for {self.lost_after_cycles} cycles "
                            f"({self.lost_after_cycles * cycle:.1f} s)")
            self._after_lost(now)
            return
        if (self.command_timeout is not None and self._velocity_nonzero()
                and now >= self._last_velocity_at + self.command_timeout):
            idle = now - self._last_velocity_at
            self.stats.command_timeouts += 1
            self._trans = ("vel", 0)
            self._rot = ("rvel", 0)
            self._send(P.Vel(0), now)
            self._send(P.RVel(0), now)
            self._events.append(CommandTimeout(now, idle))
        numbers = self._refresh_numbers()
        if numbers:
            if any(now >= self._sent_at.get(number, -math.inf) + self.keepalive_s
                   for number in numbers):
                # Re-send the whole setpoint together, as ARIA's state reflector does.
                self.stats.refreshes += 1
                for c in self._refresh_commands():
                    self._send(c, now)
        elif now >= self._last_tx + self.keepalive_s:
            self.stats.pulses += 1
            self._send(P.Pulse(), now)

    def _on_packet(self, packet: Any, now: float) -> None:
        phase = self.phase
        if isinstance(packet, P.Sip):
            if phase in ("connected", "config", "baud", "open_delay", "closing"):
                self._on_sip(packet, now)
                if phase == "baud" and now >= self._baud_wait_from:
                    self._baud_ok(now)
                return
            if phase == "sync":
                # The robot is already open and streaming: close it and sync again.
                self.stats.already_open += 1
                self._answered = True
                self._events.append(Notice(now, "robot already open: sending CLOSE 1"))
                self._send(P.Close(1), now)
                self.phase = "close_window"
                self._deadline = now + 0.2
            elif phase == "close_window":
                self._send(P.Close(1), now)
            return
        if isinstance(packet, P.Unknown) and packet.packet_id in (0xFE, 0xFF):
            # Controller reset notice.
            if phase == "connected":
                self.stats.controller_resets += 1
                self._lose(now, f"controller reset (packet {packet.packet_id:#04x})")
                self._after_lost(now)
            elif phase == "sync":
                self._answered = True
                self._drain()
                self._send_sync(now, 0)
            return
        if phase == "sync":
            self._answered = True
            step = self._step
            if isinstance(packet, P.SyncReply) and packet.packet_id == step and step < 2:
                self._send_sync(now, step + 1)
            elif isinstance(packet, P.Sync2Reply) and step == 2:
                self._on_sync2(packet, now)
            elif isinstance(packet, P.SyncReply) and packet.packet_id < step:
                pass  # a late echo of an earlier step: keep waiting
            else:
                self._send_sync(now, 0)
            return
        if phase == "baud" and now >= self._baud_wait_from:
            self._baud_ok(now)
        if isinstance(packet, P.Config):
            if self._config_wanted and self.params is not None:
                self._config_wanted = False
                self.config = packet
                self.limits = Limits.from_config(packet, self.params)
                if phase == "config":
                    self._after_config(now)
                    return
            if phase == "connected":
                if self.config is packet and self._user_limits:
                    self._apply_limits(now, dict(self._user_limits))
                self.stats.packets += 1
                self._events.append(Packet(now, packet))
            return
        if phase == "connected":
            self.stats.packets += 1
            self._events.append(Packet(now, packet))

    def _lose(self, now: float, reason: str) -> None:
        self.stats.lost += 1
        if self.state is not None:
            self.state = replace(self.state, stale=True)
        self._events.append(Lost(now, reason, self.state))
        self._trans = self._rot = None
        self.odometry.forget_raw()

    def _after_lost(self, now: float) -> None:
        """In-band loss (no SIPs, controller reset): the robot may still hear us, so stop it
        first; then sync again from the start baud."""
        self._send(P.Vel(0), now)
        self._send(P.RVel(0), now)
        self._send(P.Enable(0), now)
        if not self.reconnect:
            self._fail(now, "link lost")
            return
        self.phase = "lost"
        self._deadline = math.inf
        self._script = [(now, "baud", self.start_baud),
                        (now, "call", lambda t: self._begin_sync(t, fresh=True))]

    def _finish_close(self, now: float) -> None:
        self.phase = "closed"
        self._script.clear()
        self._deadline = math.inf
        self._events.append(Closed(now))

    # -- internals: SIP → state ------------------------------------------------------------

    def _on_sip(self, sip: P.Sip, now: float) -> None:
        params = self.params
        assert params is not None
        self.stats.sips += 1
        self._sips_since_open += 1
        if not self._plausible(sip, now, params):
            return
        self._seq += 1
        self._last_sip = now
        self._last_good_sip = now
        x, y, yaw = self.odometry.update(sip.xpos, sip.ypos, sip.thpos,
                                         params.dist_conv_factor, params.angle_conv_factor)

        vconv = params.vel_conv_factor / 1000.0
        left = sip.l_vel * vconv
        right = sip.r_vel * vconv
        if sip.rotvel is not None:
            w = sip.rotvel * 0.1 * _DEG
        else:
            w = (right - left) * 500.0 * params.diff_conv_factor
        battery = sip.battery_x10 / 10.0 if sip.battery_x10 is not None else sip.battery / 10.0
        readings: tuple[SonarReading, ...] = ()
        if sip.sonar:
            poses = params.sonar_poses
            rconv = params.range_conv_factor / 1000.0
            got = []
            ranges = self._sonar_ranges
            for number, rng in sip.sonar:
                if number >= len(poses):
                    self.stats.unknown_sonar += 1
                    continue
                r = rng * rconv
                ranges[number] = r
                got.append(SonarReading(number, r, *poses[number]))
            readings = tuple(got)
        sb = sip.stall_bumpers
        flags = sip.flags
        self.state = state = RobotState(
            now, self._seq, x, y, yaw, (left + right) * 0.5, w, left, right, battery,
            bool(sb & 0x0001), bool(sb & 0x0100), (sb >> 9) & 0x7F, (sb >> 1) & 0x7F,
            bool(flags & 0x0001), bool(flags & 0x0020), bool(flags & 0x001E),
            sip.packet_id == 0x33, readings, tuple(self._sonar_ranges), flags, sb, sip,
            self.config,
        )
        if self.phase == "connected":
            self._events.append(State(now, state))

    def _plausible(self, sip: P.Sip, now: float, params: RobotParams) -> bool:
        """False for a SIP the robot cannot have sent (see `p3dx.driver.sip_check`): it is counted,
        reported (a `Notice` at most once a second) and dropped: no state, no pose change, and
        it does not keep the link alive. Counters that jump for good (two SIPs in a row agree
        with each other) are taken as a new origin, the pose carrying on."""
        lim = self.limits or Limits.from_params(params)
        odo = self.odometry
        check = {
            "dist_conv_mm": params.dist_conv_factor, "angle_conv": params.angle_conv_factor,
            "vel_conv_mm": params.vel_conv_factor, "trans_top_mps": lim.trans_vel_top_mps,
            "rot_top_radps": lim.rot_vel_top_radps,
        }
        elapsed = max(now - self._last_good_sip, self.sip_cycle_s)
        why = implausible(odo.raw_step(sip.xpos, sip.ypos, sip.thpos), elapsed, sip.l_vel,
                          sip.r_vel, sip.rotvel, **check)
        if why is None:
            self._suspect = None
            return True
        suspect = self._suspect
        raw = odo.raw(sip.xpos, sip.ypos, sip.thpos)
        if suspect is not None and implausible(
                odo.raw_step(sip.xpos, sip.ypos, sip.thpos, since=suspect[0]),
                max(now - suspect[1], self.sip_cycle_s), sip.l_vel, sip.r_vel, sip.rotvel,
                **check) is None:
            # Two SIPs in a row agree: the counters really moved (a firmware reset, SETO by
            # another client). Take them as the new origin; the pose carries on.
            self._suspect = None
            odo.forget_raw()
            self._events.append(Notice(now, f"odometry counters jumped ({why}) and stayed: "
                                            f"taken as the new origin"))
            return True
        self._suspect = (raw, now)
        self.stats.implausible_sips += 1
        if now >= self._implausible_notice_at + 1.0:
            self._implausible_notice_at = now
            self._events.append(Notice(now, f"implausible SIP ignored: {why} (a false frame; "
                                            f"{self.stats.implausible_sips} so far)"))
        return False

