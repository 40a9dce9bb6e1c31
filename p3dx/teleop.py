"""Driving a robot from the keyboard: what ``p3dx teleop`` is made of.

The keys are teleop_twist_keyboard's (the ROS tool Pioneer users know); see `help_lines`.
A terminal sends no key releases, only repeats of a held key, so every key press sends the
velocity again, which refreshes the driver's command timeout: the robot moves while a key
repeats and is commanded to stop at most that long after the last repeat.

Layout: the pure logic (`KeyMap`, `TeleopState`, `KeyDecoder`, `render_status`) knows nothing
of terminals or robots; `Session` is the shell: it reads keys from a raw terminal, drives the
robot and redraws the status block; `raw_terminal` puts the terminal into a raw mode (no echo,
no line buffering, no signal keys, so Ctrl-C arrives as a key and quits cleanly) and restores
it on every way out.
"""

from __future__ import annotations

import codecs
import logging
import math
import os
import select
import termios
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TextIO

__all__ = [
    "Action",
    "Blocked",
    "Drive",
    "EStop",
    "KeyDecoder",
    "KeyMap",
    "Quit",
    "Release",
    "Speeds",
    "Stop",
    "TeleopState",
    "ToggleMotors",
    "Screen",
    "Session",
    "render_status",
    "raw_terminal",
]

ESC = "\x1b"
CTRL_C = "\x03"
CTRL_D = "\x04"

# Named keys the decoder gives for escape sequences.
KEY_UP, KEY_DOWN, KEY_RIGHT, KEY_LEFT = "up", "down", "right", "left"
KEY_OTHER = "other"  # an escape sequence with no binding (F keys, Home, …)

# A lone ESC is the Esc key only when no sequence follows it this soon (terminals send a
# sequence's bytes in one write; 50 ms is what most curses programs wait).
ESC_WAIT_S = 0.05

REDRAW_S = 0.2  # status block redraw period (5 Hz)
#: The width every line is made for: an 80×24 terminal, last column free.
MAX_COLUMNS = 79
KEY_REDRAW_S = 0.05  # sooner redraw after a key, for feedback

SCALE_UP = 1.1
SCALE_DOWN = 0.9
MIN_SPEED_MPS = 0.01
MIN_TURN_RADPS = math.radians(1.0)

# --------------------------------------------------------------------------------------------
# Actions: what a key asks the shell to do


@dataclass(frozen=True)
class Drive:
    """Send velocity ``v`` m/s, ``w`` rad/s (again: each repeat refreshes the timeout)."""

    v: float
    w: float


@dataclass(frozen=True)
class Stop:
    """Command zero velocity. ``unknown``: the key had no binding (it stops, as in ROS)."""

    unknown: bool = False


@dataclass(frozen=True)
class Speeds:
    """The set speeds changed (the robot is not moved by this key)."""

    speed: float
    turn: float


@dataclass(frozen=True)
class ToggleMotors:
    pass


@dataclass(frozen=True)
class EStop:
    pass


@dataclass(frozen=True)
class Release:
    """Release the teleop e-stop latch."""


@dataclass(frozen=True)
class Blocked:
    """A motion key while the e-stop is latched: nothing is sent."""

    reason: str


@dataclass(frozen=True)
class Quit:
    """End the session; ``interrupted``: by Ctrl-C, which a raw terminal delivers as a key
    (the program then exits 130, as on SIGINT, not 0 as on Esc)."""

    interrupted: bool = False


Action = Drive | Stop | Speeds | ToggleMotors | EStop | Release | Blocked | Quit


# --------------------------------------------------------------------------------------------
# Key map


class KeyMap:
    """Which key does what: directions (unit v, unit w), scale factors, commands.

    Directions are teleop_twist_keyboard's ``moveBindings`` for a differential drive: the
    sign of w on the reversing keys is theirs (``m`` is (-1, -1), ``.`` is (-1, +1)), so ``m``
    reverses toward the left rear and ``.`` toward the right rear, like a car backing up.
    """

    MOVES: dict[str, tuple[int, int]] = {
        "i": (1, 0), "o": (1, -1), "j": (0, 1), "l": (0, -1),
        "u": (1, 1), ",": (-1, 0), ".": (-1, 1), "m": (-1, -1),
        "k": (0, 0), " ": (0, 0),
        KEY_UP: (1, 0), KEY_DOWN: (-1, 0), KEY_LEFT: (0, 1), KEY_RIGHT: (0, -1),
    }
    #: key -> (factor on the linear speed, factor on the angular speed)
    SCALES: dict[str, tuple[float, float]] = {
        "q": (SCALE_UP, SCALE_UP), "z": (SCALE_DOWN, SCALE_DOWN),
        "w": (SCALE_UP, 1.0), "x": (SCALE_DOWN, 1.0),
        "e": (1.0, SCALE_UP), "c": (1.0, SCALE_DOWN),
    }
    COMMANDS: dict[str, Callable[[], Action]] = {
        "t": ToggleMotors, "b": EStop, "r": Release,
        ESC: Quit, CTRL_C: lambda: Quit(interrupted=True), CTRL_D: Quit,
    }

    def direction(self, key: str) -> tuple[int, int] | None:
        return self.MOVES.get(key)

    def scale(self, key: str) -> tuple[float, float] | None:
        return self.SCALES.get(key)

    def command(self, key: str) -> Action | None:
        make = self.COMMANDS.get(key)
        return make() if make is not None else None


def help_lines(timeout_s: float) -> list[str]:
    """The key help shown above the status block."""
    return [
        "   u    i    o     i / ,  forward / backward      q / z  both speeds +/-10%",
        "   j    k    l     j / l  turn left / right       w / x  linear speed +/-10%",
        "   m    ,    .     u o m .  arcs (arrows: i , j l)  e / c  angular speed +/-10%",
        "space/k: stop   t: motors on/off   b: E-STOP (r releases)   Esc or Ctrl-C: quit",
        f"Hold a key to keep moving: the robot stops {timeout_s:g} s after the last key.",
    ]


# --------------------------------------------------------------------------------------------
# Teleop state


class TeleopState:
    """Set speeds, the e-stop latch and the motor toggle; `press` maps a key to an `Action`.

    ``speed`` m/s and ``turn`` rad/s are the magnitudes the direction keys use; scaling keeps
    them within [MIN, max] (the robot's working maxima once known).
    """

    #: within this long after a motor command, toggle from what was asked, not from the SIPs
    #: (the next SIP shows the change up to a cycle later; a double tap must still flip twice)
    MOTOR_ECHO_S = 0.3

    def __init__(self, speed: float, turn: float, *, max_speed: float = math.inf,
                 max_turn: float = math.inf, keymap: KeyMap | None = None) -> None:
        for name, value in (("speed", speed), ("turn", turn)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a number > 0, got {value!r}")
        self.keymap = keymap or KeyMap()
        self.max_speed = max_speed
        self.max_turn = max_turn
        self.speed = self._clamp(speed, MIN_SPEED_MPS, max_speed)
        self.turn = self._clamp(turn, MIN_TURN_RADPS, max_turn)
        self.estop_latched = False
        self.last_drive: Drive | None = None  # the last velocity sent by a key
        self._motors_asked: bool | None = None
        self._motors_asked_at = -math.inf

    @staticmethod
    def _clamp(value: float, lo: float, hi: float) -> float:
        return max(min(lo, hi), min(value, hi))

    def press(self, key: str) -> Action:
        km = self.keymap
        command = km.command(key)
        if command is not None:
            if isinstance(command, EStop):
                self.estop_latched = True
                self.last_drive = Drive(0.0, 0.0)
            elif isinstance(command, Release):
                self.estop_latched = False
            return command
        scale = km.scale(key)
        if scale is not None:
            self.speed = self._clamp(self.speed * scale[0], MIN_SPEED_MPS, self.max_speed)
            self.turn = self._clamp(self.turn * scale[1], MIN_TURN_RADPS, self.max_turn)
            return Speeds(self.speed, self.turn)
        direction = km.direction(key)
        if self.estop_latched:
            # Nothing moves the robot until the user releases the latch on purpose.
            return Blocked("e-stop latched: press r to release")
        if direction is None:
            self.last_drive = Drive(0.0, 0.0)
            return Stop(unknown=True)
        if direction == (0, 0):
            self.last_drive = Drive(0.0, 0.0)
            return Stop()
        drive = Drive(direction[0] * self.speed, direction[1] * self.turn)
        self.last_drive = drive
        return drive

    def motors_on(self, reported: bool | None, now: float) -> bool:
        """Whether the motors are on as far as the user can tell: what was last asked, for
        `MOTOR_ECHO_S` after asking, then what the SIPs report."""
        if self._motors_asked is not None and now - self._motors_asked_at < self.MOTOR_ECHO_S:
            return self._motors_asked
        return bool(reported)

    def motors_asked(self, on: bool, now: float) -> None:
        """Record a motor command sent at ``now`` (by a toggle or at start)."""
        self._motors_asked = on
        self._motors_asked_at = now

    def motors_target(self, reported: bool | None, now: float) -> bool:
        """What a motor toggle at ``now`` asks for (and records), given the SIPs' report."""
        target = not self.motors_on(reported, now)
        self.motors_asked(target, now)
        return target


# --------------------------------------------------------------------------------------------
# Terminal bytes -> keys


class KeyDecoder:
    """Terminal input bytes to keys: characters, arrow names, `KEY_OTHER`, and Esc.

    A lone ESC byte is held back until `flush` (no sequence followed within `ESC_WAIT_S`):
    then it is the Esc key. ``ESC [ … final`` and ``ESC O x`` are sequences.
    """

    _ARROWS = {"A": KEY_UP, "B": KEY_DOWN, "C": KEY_RIGHT, "D": KEY_LEFT}

    def __init__(self) -> None:
        self._text = codecs.getincrementaldecoder("utf-8")(errors="replace")
        self._buf = ""
        #: when the bytes now held back arrived (None: nothing held)
        self.pending_since: float | None = None

    def feed(self, data: bytes, now: float = 0.0) -> list[str]:
        self._buf += self._text.decode(data)
        keys = self._scan(final=False)
        self.pending_since = (now if self.pending_since is None else self.pending_since) \
            if self._buf else None
        return keys

    def flush(self) -> list[str]:
        """No more bytes came: what is held back is keys (a lone ESC is Esc)."""
        keys = self._scan(final=True)
        self.pending_since = None
        return keys

    def _scan(self, final: bool) -> list[str]:
        keys: list[str] = []
        buf = self._buf
        i = 0
        while i < len(buf):
            ch = buf[i]
            if ch != ESC:
                keys.append(ch)
                i += 1
                continue
            if i + 1 >= len(buf):
                if not final:
                    break
                keys.append(ESC)
                i += 1
                continue
            intro = buf[i + 1]
            if intro == "O":
                if i + 2 >= len(buf):
                    if not final:
                        break
                    keys.append(ESC)
                    i += 1
                    continue
                keys.append(self._ARROWS.get(buf[i + 2], KEY_OTHER))
                i += 3
                continue
            if intro == "[":
                j = i + 2
                # CSI: parameter and intermediate bytes 0x20-0x3F, then a final 0x40-0x7E.
                while j < len(buf) and not ("\x40" <= buf[j] <= "\x7e"):
                    j += 1
                if j >= len(buf):
                    if not final:
                        break
                    keys.append(ESC)
                    i += 1
                    continue
                params, end = buf[i + 2:j], buf[j]
                plain = params == "" or params == "1"
                keys.append(self._ARROWS.get(end, KEY_OTHER) if plain else KEY_OTHER)
                i = j + 1
                continue
            # ESC then an ordinary key (Alt+key, or Esc typed just before a key): Esc first.
            keys.append(ESC)
            i += 1
        self._buf = buf[i:]
        return keys


# --------------------------------------------------------------------------------------------
# Status block


@dataclass(frozen=True)
class LinkView:
    """What the shell knows of the link, for `render_status`."""

    phase: str  # "connected", "lost", "reconnecting", "connecting", "closed"
    timeout_s: float
    #: seconds since the last nonzero Drive (None: the last key did not drive)
    driving_for: float | None
    #: seconds since the driver's command timeout stopped the robot (None: not since the key)
    timed_out_ago: float | None
    message: str = ""


def _flag(on: bool, yes: str = "yes", no: str = "no") -> str:
    return yes if on else no


def render_status(state: Any, teleop: TeleopState, link: LinkView) -> list[str]:
    """The status lines: pose, velocities, set speeds, battery, flags, link. ``state`` is a
    `p3dx.driver.RobotState` or None (no SIP yet)."""
    lines = []
    if state is None:
        lines += ["pose      (no SIP yet)", "velocity  -"]
    else:
        lines.append(f"pose      x {state.x:+8.3f} m   y {state.y:+8.3f} m   "
                     f"yaw {math.degrees(state.yaw):+7.1f} deg")
        lines.append(f"velocity  v {state.v:+6.3f} m/s   w {math.degrees(state.w):+6.1f} deg/s")
    cmd = teleop.last_drive
    cmd_text = "-" if cmd is None else \
        f"v {cmd.v:+.2f} m/s  w {math.degrees(cmd.w):+.0f} deg/s"
    top_v = "" if not math.isfinite(teleop.max_speed) else f" (max {teleop.max_speed:.2f})"
    top_w = "" if not math.isfinite(teleop.max_turn) else \
        f" (max {math.degrees(teleop.max_turn):.0f})"
    lines.append(f"set       speed {teleop.speed:.2f} m/s{top_v}   "
                 f"turn {math.degrees(teleop.turn):.0f} deg/s{top_w}")
    lines.append(f"last key  {cmd_text}")
    if state is None:
        lines += ["battery   -", "motors    -", "stall     -"]
    else:
        latch = "   E-STOP latched (r)" if teleop.estop_latched else ""
        lines.append(f"battery   {state.battery_v:.1f} V")
        lines.append(f"motors    {_flag(state.motors_enabled, 'enabled', 'OFF (t enables)')}   "
                     f"e-stop button {_flag(state.estop, 'PRESSED', 'released')}{latch}")
        stall = "none" if not (state.stall_left or state.stall_right) else \
            " ".join(s for s, on in (("LEFT", state.stall_left), ("RIGHT", state.stall_right))
                     if on)
        lines.append(f"stall     {stall}   bumpers front {state.front_bumpers:05b} "
                     f"rear {state.rear_bumpers:05b}")
    if link.driving_for is not None and link.driving_for < link.timeout_s:
        timer = f"driving: stops in {link.timeout_s - link.driving_for:.1f} s without a key"
    elif link.timed_out_ago is not None:
        timer = f"command timeout stopped the robot {link.timed_out_ago:.1f} s ago"
    else:
        timer = "idle"
    stale = " (state stale)" if state is not None and state.stale else ""
    lines.append(f"link      {link.phase}{stale}   command timeout {link.timeout_s:g} s")
    lines.append(f"timer     {timer}")
    lines.append(f"message   {link.message}")
    # Everything fits an 80-column terminal (the last column left free: a full line wraps
    # on some terminals); only free text (a link-loss reason) can be longer: cut visibly.
    return [line if len(line) <= MAX_COLUMNS else line[:MAX_COLUMNS - 1] + "…"
            for line in lines]


class Screen:
    """Writes the help once and redraws the status block in place with ANSI cursor moves."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self._drawn = 0

    def _width(self) -> int:
        try:
            cols = os.get_terminal_size(self.out.fileno()).columns
        except (OSError, ValueError):
            cols = 0
        return cols if cols > 0 else 100

    def write(self, text: str) -> None:
        try:
            self.out.write(text)
            self.out.flush()
        except (OSError, ValueError):
            pass  # the terminal went away (SIGHUP follows): nothing to show it on

    def lines(self, lines: list[str]) -> None:
        width = self._width() - 1  # a full-width line would wrap on some terminals
        parts = []
        if self._drawn:
            parts.append(f"\x1b[{self._drawn}F")  # to the start of the block's first line
        for line in lines:
            parts.append("\x1b[2K" + line[:width] + "\n")
        self._drawn = len(lines)
        self.write("".join(parts))


@contextmanager
def raw_terminal(fd: int) -> Iterator[None]:
    """No echo, no line buffering, no signal keys or flow control; output processing kept
    (so ``\\n`` still starts a new line). Always restored."""
    saved = termios.tcgetattr(fd)
    mode = termios.tcgetattr(fd)
    mode[0] &= ~(termios.IXON | termios.ICRNL | termios.INLCR | termios.IGNCR)  # iflag
    mode[3] &= ~(termios.ECHO | termios.ICANON | termios.ISIG | termios.IEXTEN)  # lflag
    mode[6] = list(mode[6])
    mode[6][termios.VMIN] = 1
    mode[6][termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSAFLUSH, mode)
    try:
        yield
    finally:
        try:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        except termios.error:
            pass  # the terminal is gone


class Notices(logging.Handler):
    """The driver's log notices (``p3dx.*`` loggers: link lost, command timeout …) while the
    status block is on screen: kept for its message line. Written to the terminal they would
    scroll the screen and leave stale lines above the block."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.texts: deque[str] = deque(maxlen=20)  # appended by the driver's threads

    def emit(self, record: logging.LogRecord) -> None:
        self.texts.append(record.getMessage())


@contextmanager
def notices_to(handler: Notices) -> Iterator[None]:
    """Route the ``p3dx`` loggers to ``handler`` only (not to stderr), and back."""
    logger = logging.getLogger("p3dx")
    propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def _link_phase(robot: Any) -> str:
    phase = robot.core.phase
    if phase == "connected":
        return "connected"
    if phase in ("closing", "closed", "failed"):
        return "closed"
    if phase == "lost":
        return "LOST (reopening the port)"
    return "RECONNECTING" if robot.core.was_connected else "connecting"


def _describe_event(ev: Any) -> str | None:
    from p3dx.driver import CommandTimeout, Lost, Reconnected

    if isinstance(ev, Reconnected):
        return "reconnected: motors are off, press t to enable"
    if isinstance(ev, Lost):
        return f"link lost: {ev.reason}"
    if isinstance(ev, CommandTimeout):
        return f"no key for {ev.idle_s:.2f} s: stopped"
    return None


class Session:
    """One teleop session on a connected robot: keys in, commands out, status drawn."""

    def __init__(self, robot: Any, teleop: TeleopState, timeout_s: float, fd: int,
                 screen: Screen, notices: Notices | None = None) -> None:
        from p3dx.driver import CommandTimeout

        self.notices = notices if notices is not None else Notices()
        self.robot = robot
        self.teleop = teleop
        self.timeout_s = timeout_s
        self.fd = fd
        self.screen = screen
        self.decoder = KeyDecoder()
        self.events: deque[Any] = deque(maxlen=100)  # appended by the reader thread
        self.message = "ready"
        self.last_drive_at: float | None = None
        self.timed_out_at: float | None = None
        self._timeout_type = CommandTimeout
        self.interrupted = False  # quit by Ctrl-C
        robot.on_event(self.events.append)

    def apply(self, action: Action, now: float) -> bool:
        """Carry out ``action``; False means quit."""
        robot = self.robot
        if isinstance(action, Quit):
            self.interrupted = action.interrupted
            return False
        if isinstance(action, Drive):
            ok = robot.set_velocity(action.v, action.w)
            self.last_drive_at = now
            self.timed_out_at = None
            state = robot.state
            if not ok:
                self.message = "not connected: key dropped"
            elif state is not None and not self.teleop.motors_on(state.motors_enabled, now):
                self.message = "motors are off: press t to enable them"
            else:
                self.message = ""
        elif isinstance(action, Stop):
            robot.stop()
            self.last_drive_at = None
            self.message = "unbound key: stopped" if action.unknown else "stop"
        elif isinstance(action, Speeds):
            self.message = (f"speed {action.speed:.2f} m/s, "
                            f"turn {math.degrees(action.turn):.0f} deg/s")
        elif isinstance(action, ToggleMotors):
            state = robot.state
            on = self.teleop.motors_target(state.motors_enabled if state else None, now)
            ok = robot.enable_motors() if on else robot.disable_motors()
            self.last_drive_at = None
            self.message = ("motors on" if on else "motors off") if ok else \
                "not connected: key dropped"
        elif isinstance(action, EStop):
            robot.e_stop()
            self.last_drive_at = None
            self.message = "E-STOP: motion keys blocked, press r to release"
        elif isinstance(action, Release):
            self.message = "e-stop released"
        elif isinstance(action, Blocked):
            self.message = action.reason
        return True

    def take_events(self, now: float) -> None:
        # Notices first: an event that has a shorter text of its own (the command timeout is
        # both logged and an event, logged first) then overrides its notice.
        while self.notices.texts:
            self.message = f"driver: {self.notices.texts.popleft()}"
        while self.events:
            ev = self.events.popleft()
            if isinstance(ev, self._timeout_type):
                self.timed_out_at = now
                self.last_drive_at = None
            text = _describe_event(ev)
            if text:
                self.message = text

    def draw(self, now: float) -> None:
        view = LinkView(
            phase=_link_phase(self.robot),
            timeout_s=self.timeout_s,
            driving_for=None if self.last_drive_at is None else now - self.last_drive_at,
            timed_out_ago=None if self.timed_out_at is None else now - self.timed_out_at,
            message=self.message,
        )
        self.screen.lines(render_status(self.robot.state, self.teleop, view))

    def loop(self) -> None:
        next_draw = 0.0
        while True:
            now = time.monotonic()
            wait = max(0.0, next_draw - now)
            if self.decoder.pending_since is not None:
                wait = min(wait, max(0.0, self.decoder.pending_since + ESC_WAIT_S - now))
            readable, _, _ = select.select([self.fd], [], [], wait)
            now = time.monotonic()
            keys: list[str] = []
            if readable:
                try:
                    data = os.read(self.fd, 1024)
                except OSError:
                    data = b""
                if not data:
                    self.message = "terminal closed"
                    return
                keys = self.decoder.feed(data, now)
            if (self.decoder.pending_since is not None
                    and now >= self.decoder.pending_since + ESC_WAIT_S):
                keys += self.decoder.flush()
            for key in keys:
                if not self.apply(self.teleop.press(key), now):
                    return
            self.take_events(now)
            if keys:
                next_draw = min(next_draw, now + KEY_REDRAW_S)
            if now >= next_draw:
                self.draw(now)
                next_draw = now + REDRAW_S


