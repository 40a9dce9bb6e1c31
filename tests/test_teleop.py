"""`p3dx teleop`: the key logic without a terminal, then the real program in a pseudo-terminal.

The end-to-end tests run ``python -m p3dx teleop`` with a pty as its stdin/stdout/stderr,
against an emulator `Server` in a thread of the test process, so they can write keys to the
pty master and look at the emulated firmware (its state, the commands it received, the true
pose).
"""

from __future__ import annotations

import fcntl
import io
import logging
import math
import os
import select
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from p3dx import protocol as P
from p3dx import teleop as TL
from p3dx.emulator import Server, World
from p3dx.teleop import (
    ESC,
    KEY_DOWN,
    KEY_LEFT,
    KEY_OTHER,
    KEY_RIGHT,
    KEY_UP,
    MIN_SPEED_MPS,
    Blocked,
    Drive,
    EStop,
    KeyDecoder,
    LinkView,
    Quit,
    Release,
    Speeds,
    Stop,
    TeleopState,
    ToggleMotors,
    help_lines,
    render_status,
)
from p3dx.tools import cli

DEG = math.pi / 180.0

# --------------------------------------------------------------------------------------------
# Key map and teleop state


def _state(speed: float = 0.3, turn_deg: float = 40.0, **kw: float) -> TeleopState:
    return TeleopState(speed, turn_deg * DEG, **kw)


@pytest.mark.parametrize(("key", "sv", "sw"), [
    ("i", 1, 0), (",", -1, 0), ("j", 0, 1), ("l", 0, -1),
    ("u", 1, 1), ("o", 1, -1), ("m", -1, -1), (".", -1, 1),
    (KEY_UP, 1, 0), (KEY_DOWN, -1, 0), (KEY_LEFT, 0, 1), (KEY_RIGHT, 0, -1),
])
def test_direction_keys_drive_at_the_set_speeds(key: str, sv: int, sw: int) -> None:
    ts = _state(0.25, 30.0)
    action = ts.press(key)
    assert action == Drive(sv * 0.25, sw * 30.0 * DEG)
    assert ts.last_drive == action


@pytest.mark.parametrize("key", ["k", " "])
def test_k_and_space_stop(key: str) -> None:
    ts = _state()
    ts.press("i")
    assert ts.press(key) == Stop(unknown=False)
    assert ts.last_drive == Drive(0.0, 0.0)


@pytest.mark.parametrize("key", ["a", "7", "I", KEY_OTHER, "\t"])
def test_unbound_keys_stop_like_teleop_twist_keyboard(key: str) -> None:
    ts = _state()
    ts.press("i")
    assert ts.press(key) == Stop(unknown=True)


@pytest.mark.parametrize(("key", "fv", "fw"), [
    ("q", 1.1, 1.1), ("z", 0.9, 0.9), ("w", 1.1, 1.0), ("x", 0.9, 1.0),
    ("e", 1.0, 1.1), ("c", 1.0, 0.9),
])
def test_scale_keys(key: str, fv: float, fw: float) -> None:
    ts = _state(0.3, 40.0)
    action = ts.press(key)
    assert action == Speeds(pytest.approx(0.3 * fv), pytest.approx(40 * DEG * fw))
    # The next direction key uses the new speeds.
    assert ts.press("u") == Drive(pytest.approx(0.3 * fv), pytest.approx(40 * DEG * fw))


@given(st.lists(st.sampled_from("qzwxec"), max_size=60))
def test_scaling_is_the_product_of_the_factors_within_the_limits(keys: list[str]) -> None:
    vmax, wmax = 0.75, 100 * DEG
    ts = _state(0.3, 40.0, max_speed=vmax, max_turn=wmax)
    v, w = 0.3, 40 * DEG
    factors = {"q": (1.1, 1.1), "z": (0.9, 0.9), "w": (1.1, 1), "x": (0.9, 1),
               "e": (1, 1.1), "c": (1, 0.9)}
    for key in keys:
        fv, fw = factors[key]
        v = min(max(v * fv, MIN_SPEED_MPS), vmax)
        w = min(max(w * fw, 1 * DEG), wmax)
        ts.press(key)
    assert ts.speed == pytest.approx(v)
    assert ts.turn == pytest.approx(w)
    assert MIN_SPEED_MPS <= ts.speed <= vmax
    assert 1 * DEG <= ts.turn <= wmax


def test_speeds_start_within_the_robot_limits() -> None:
    ts = _state(2.0, 400.0, max_speed=0.75, max_turn=100 * DEG)
    assert ts.speed == 0.75 and ts.turn == pytest.approx(100 * DEG)
    assert ts.press("q") == Speeds(0.75, pytest.approx(100 * DEG))


@pytest.mark.parametrize(("speed", "turn"), [(0.0, 40.0), (-0.1, 40.0), (0.3, math.nan)])
def test_bad_speeds_are_refused(speed: float, turn: float) -> None:
    with pytest.raises(ValueError, match="expected a number > 0"):
        TeleopState(speed, turn)


def test_estop_latches_until_released() -> None:
    ts = _state()
    ts.press("i")
    assert ts.press("b") == EStop()
    assert ts.last_drive == Drive(0.0, 0.0)
    for key in "i,jlk a":
        assert isinstance(ts.press(key), Blocked)
    assert ts.press("q") == Speeds(pytest.approx(0.33), pytest.approx(44 * DEG))
    assert ts.press("r") == Release()
    assert ts.press("i") == Drive(pytest.approx(0.33), 0.0)


@pytest.mark.parametrize(("key", "interrupted"), [(ESC, False), ("\x03", True),
                                                 ("\x04", False)])
def test_quit_keys(key: str, interrupted: bool) -> None:
    assert _state().press(key) == Quit(interrupted=interrupted)


def test_ctrl_c_exits_130_after_closing(emulator: _Emulator) -> None:
    term = _start(emulator)
    try:
        term.send(b"\x03")  # a raw terminal delivers Ctrl-C as this byte, not as SIGINT
        assert term.proc.wait(5.0) == 130
        _wait(lambda: emulator.fw.state == "wait", 1.0, "the firmware to see CLOSE")
        term.wait_for("session closed", 1.0)
    finally:
        term.close()


def test_t_toggles_motors_from_the_reported_state() -> None:
    ts = _state()
    assert ts.press("t") == ToggleMotors()
    assert ts.motors_target(reported=True, now=10.0) is False
    # A second tap before the SIPs show the change flips back from what was asked.
    assert ts.motors_target(reported=True, now=10.1) is True
    # Later the SIPs decide: the robot says off (motor button, reconnection) -> enable.
    assert ts.motors_target(reported=False, now=20.0) is True
    assert ts.motors_target(reported=None, now=30.0) is True


def test_motors_on_believes_the_last_request_until_the_sips_can_show_it() -> None:
    ts = _state()
    assert ts.motors_on(reported=True, now=0.0) is True
    ts.motors_asked(True, now=1.0)
    assert ts.motors_on(reported=False, now=1.1) is True  # the SIP is older than the ENABLE
    assert ts.motors_on(reported=False, now=1.0 + TeleopState.MOTOR_ECHO_S) is False


# --------------------------------------------------------------------------------------------
# Terminal input decoding


def test_arrow_sequences_and_other_sequences() -> None:
    d = KeyDecoder()
    assert d.feed(b"\x1b[A\x1b[B\x1b[C\x1b[D\x1bOA") == [KEY_UP, KEY_DOWN, KEY_RIGHT, KEY_LEFT,
                                                       KEY_UP]
    assert d.feed(b"\x1b[3~\x1b[1;5A\x1b[15~i") == [KEY_OTHER, KEY_OTHER, KEY_OTHER, "i"]
    assert d.pending_since is None


def test_lone_esc_waits_for_flush() -> None:
    d = KeyDecoder()
    assert d.feed(b"i\x1b", now=5.0) == ["i"]
    assert d.pending_since == 5.0
    assert d.feed(b"", now=5.01) == []
    assert d.pending_since == 5.0  # held since the ESC came, not since the last read
    assert d.flush() == [ESC]
    assert d.pending_since is None


def test_sequence_split_across_reads_is_one_key() -> None:
    d = KeyDecoder()
    assert d.feed(b"\x1b") == []
    assert d.feed(b"[") == []
    assert d.feed(b"A,") == [KEY_UP, ","]


def test_esc_then_a_key_is_esc_first() -> None:
    assert KeyDecoder().feed(b"\x1bi") == [ESC, "i"]


def test_utf8_split_across_reads() -> None:
    d = KeyDecoder()
    assert d.feed("é".encode()[:1]) == []
    assert d.feed("é".encode()[1:]) == ["é"]


_KEY_BYTES = {KEY_UP: b"\x1b[A", KEY_DOWN: b"\x1b[B", KEY_RIGHT: b"\x1bOC", KEY_LEFT: b"\x1b[D",
              KEY_OTHER: b"\x1b[5~"}


@given(st.lists(st.sampled_from(["i", "j", ",", " ", "\x03", "é", *_KEY_BYTES]), max_size=20)
       .map(lambda ks: [*ks, ESC]),
       st.lists(st.integers(0, 200), max_size=8))
def test_decoding_does_not_depend_on_the_chunking(keys: list[str], cuts: list[int]) -> None:
    data = b"".join(_KEY_BYTES.get(k, k.encode()) for k in keys)
    points = sorted({c % (len(data) + 1) for c in cuts})
    chunks = [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]
    d = KeyDecoder()
    out: list[str] = []
    for chunk in chunks:
        out += d.feed(chunk)
    out += d.flush()
    assert out == keys


# --------------------------------------------------------------------------------------------
# Status block


@dataclass
class _FakeState:
    x: float = 1.25
    y: float = -0.5
    yaw: float = math.radians(30.0)
    v: float = 0.2
    w: float = math.radians(-10.0)
    battery_v: float = 12.6
    motors_enabled: bool = True
    estop: bool = False
    stall_left: bool = False
    stall_right: bool = True
    front_bumpers: int = 0b00100
    rear_bumpers: int = 0
    stale: bool = False


def test_status_shows_the_state_and_the_link() -> None:
    ts = _state(0.3, 40.0, max_speed=0.75, max_turn=100 * DEG)
    ts.press("u")
    view = LinkView("connected", 0.6, driving_for=0.2, timed_out_ago=None, message="hi")
    text = "\n".join(render_status(_FakeState(), ts, view))
    for part in ("x   +1.250 m", "y   -0.500 m", "yaw   +30.0 deg", "v +0.200 m/s",
                 "w  -10.0 deg/s", "speed 0.30 m/s (max 0.75)", "turn 40 deg/s (max 100)",
                 "v +0.30 m/s  w +40 deg/s", "12.6 V", "enabled", "released", "RIGHT",
                 "front 00100", "connected", "stops in 0.4 s", "message   hi"):
        assert part in text, part
    ts.press("b")
    view = LinkView("RECONNECTING", 0.6, driving_for=None, timed_out_ago=1.5)
    text = "\n".join(render_status(_FakeState(motors_enabled=False, stale=True), ts, view))
    for part in ("OFF (t enables)", "E-STOP latched", "RECONNECTING (state stale)",
                 "stopped the robot 1.5 s ago"):
        assert part in text, part
    assert "(no SIP yet)" in "\n".join(render_status(None, ts, view))


def test_everything_fits_an_80_by_24_terminal() -> None:
    """The issue: at 80 columns `last key: v +0.` was cut and the key help wrapped."""
    ts = _state(1.2, 300.0, max_speed=1.2, max_turn=300 * DEG)
    ts.press("m")  # the longest command text: both negative
    ts.press("b")  # and the e-stop latch shown
    worst = _FakeState(x=-1234.567, y=-1234.567, yaw=math.radians(-179.9), v=-1.2,
                       w=math.radians(-300), motors_enabled=False, estop=True, stall_left=True,
                       front_bumpers=0b11111, rear_bumpers=0b11111, stale=True)
    views = [LinkView("LOST (reopening the port)", 0.6, driving_for=None, timed_out_ago=12.3,
                      message="x" * 200),
             LinkView("RECONNECTING", 10.0, driving_for=0.1, timed_out_ago=None,
                      message="e-stop latched: press r to release")]
    for view in views:
        for state in (worst, None):
            status = render_status(state, ts, view)
            assert all(len(line) <= 79 for line in status), [ln for ln in status
                                                              if len(ln) > 79]
    assert render_status(worst, ts, views[0])[-1].endswith("x…")  # cut visibly
    helps = help_lines(0.6)
    assert all(len(line) <= 79 for line in helps), helps
    # the screen: two title lines, the help, a blank line, the block
    assert 2 + len(helps) + 1 + len(render_status(worst, ts, views[0])) <= 24


def test_driver_notices_go_to_the_message_line_not_the_terminal(
        caplog: pytest.LogCaptureFixture) -> None:
    """A command-timeout warning from the driver's logger while the block is on screen
    reaches no handler above ``p3dx`` (stderr, here pytest's capture); after, it does again."""
    notices = TL.Notices()
    with TL.notices_to(notices):
        logging.getLogger("p3dx.link").warning(
            "%s: %s", "teleop", "no velocity command for 0.60 s: commanded zero velocity")
    logging.getLogger("p3dx.link").warning("after the session: on stderr again")
    assert [r.getMessage() for r in caplog.records] == ["after the session: on stderr again"]
    session = TL.Session.__new__(TL.Session)  # only the message logic, no robot
    session.notices, session.events, session.message = notices, deque(), ""
    session.timed_out_at = session.last_drive_at = None
    session._timeout_type = type(None)
    session.take_events(0.0)
    assert session.message == ("driver: teleop: no velocity command for 0.60 s: commanded "
                               "zero velocity")


# --------------------------------------------------------------------------------------------
# Command line, without a terminal


def test_stdin_not_a_terminal_is_a_one_line_error(monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    assert cli.main(["teleop", "socket://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("p3dx teleop: stdin is not a terminal") and "\n" not in err


@pytest.mark.parametrize("option", ["--speed", "--turn", "--timeout"])
def test_bad_option_values(option: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["teleop", "socket://127.0.0.1:9", option, "0"]) == 2
    assert f"{option}: expected a number > 0" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# End to end in a pseudo-terminal


class _Emulator:
    """One emulated robot served from a thread; records the commands its firmware receives."""

    def __init__(self) -> None:
        self.world = World(1)
        self.server = Server(self.world, tcp_base=0)
        host, port = self.server.endpoints[0].tcp  # type: ignore[misc]
        self.url = f"socket://{host}:{port}"
        self.commands: list[tuple[float, Any]] = []  # (server time, command)
        decoder = P.Decoder("client")
        feed = self.world.feed

        def recording_feed(i: int, data: bytes, now: float) -> bytes:
            self.commands.extend((now, c) for c in decoder.feed(data))
            return feed(i, data, now)

        self.world.feed = recording_feed  # type: ignore[method-assign]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    @property
    def fw(self) -> Any:
        return self.world.robot(0)

    def now(self) -> float:
        return self.server.now()

    def pose(self) -> tuple[float, float, float]:
        # Without a time argument: the pose the server thread last integrated to (at most a
        # SIP cycle old); integrating from this thread would race with the server's.
        x, y, yaw = self.world.true_poses()[0]
        return float(x), float(y), float(yaw)

    def close(self) -> None:
        self.server.stop()
        self.thread.join(5.0)
        self.server.close()


class _Terminal:
    """``python -m p3dx teleop …`` with a pty as stdin, stdout and stderr."""

    def __init__(self, *args: str) -> None:
        self.master, self.slave = os.openpty()
        # The smallest terminal teleop is made for: 80 columns, 24 rows.
        fcntl.ioctl(self.slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "p3dx", "teleop", *args],
            stdin=self.slave, stdout=self.slave, stderr=self.slave, start_new_session=True,
            close_fds=True)
        self.output = bytearray()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        # Drain the master all along, so that the program never blocks on a full pty.
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.05)
            if ready:
                try:
                    data = os.read(self.master, 65536)
                except OSError:
                    return
                if not data:
                    return
                self.output += data

    def send(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def text(self) -> str:
        return self.output.decode(errors="replace")

    def wait_for(self, text: str, timeout: float) -> None:
        _wait(lambda: text in self.text(), timeout,
              f"{text!r} on the terminal (got {self.text()[-600:]!r})")

    def lflag(self) -> int:
        return termios.tcgetattr(self.slave)[3]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)
        self._stop.set()
        self._reader.join(2.0)
        os.close(self.master)
        os.close(self.slave)


def _wait(cond: Callable[[], bool], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.fixture
def emulator() -> Iterator[_Emulator]:
    emu = _Emulator()
    yield emu
    emu.close()


def _start(emu: _Emulator, *args: str) -> _Terminal:
    term = _Terminal(emu.url, *args)
    try:
        term.wait_for("Esc or Ctrl-C: quit", 15.0)
        _wait(lambda: emu.fw.state == "open" and emu.fw.motors_enabled, 5.0,
              "the session to open with the motors on")
        term.wait_for("link      connected", 2.0)
    except BaseException:
        term.close()
        raise
    return term


def _hold(term: _Terminal, emu: _Emulator, key: bytes, seconds: float,
          every: float = 0.1) -> tuple[float, float]:
    """Send ``key`` every ``every`` s for ``seconds`` (a held key's repeats).
    Returns the server times of the first and the last key."""
    first = emu.now()
    t0 = time.monotonic()
    n = round(seconds / every)
    last = first
    for k in range(n + 1):
        time.sleep(max(0.0, t0 + k * every - time.monotonic()))
        term.send(key)
        last = emu.now()
    return first, last


def _wait_still(emu: _Emulator, timeout: float = 5.0, quiet: float = 0.3) -> float:
    """Wait until the robot is at a standstill (below 5 mm/s and 0.5 deg/s over 0.2 s windows
    for ``quiet`` s); returns the server time at which it last moved faster."""
    window, eps_v, eps_w = 0.2, 0.005, 0.5 * DEG
    end = time.monotonic() + timeout
    samples: list[tuple[float, tuple[float, float, float]]] = [(emu.now(), emu.pose())]
    moving_at = samples[0][0]
    while True:
        time.sleep(0.02)
        t, pose = emu.now(), emu.pose()
        samples.append((t, pose))
        while len(samples) > 2 and t - samples[1][0] >= window:
            samples.pop(0)
        t0, p0 = samples[0]
        if t - t0 >= window:
            dt = t - t0
            if (math.hypot(pose[0] - p0[0], pose[1] - p0[1]) > eps_v * dt
                    or abs(math.remainder(pose[2] - p0[2], 2 * math.pi)) > eps_w * dt):
                moving_at = t
            elif t - moving_at >= quiet:
                return moving_at
        if time.monotonic() > end:
            raise AssertionError("the robot did not come to a standstill")


def _moved(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float]:
    """Distance (m) and absolute turn (deg) from pose a to pose b."""
    return (math.hypot(b[0] - a[0], b[1] - a[1]),
            abs(math.degrees(math.remainder(b[2] - a[2], 2 * math.pi))))


def _velocity_commands(emu: _Emulator, since: float) -> list[tuple[float, int]]:
    return [(t, c.value) for t, c in list(emu.commands) if isinstance(c, P.Vel) and t >= since]


def test_drive_in_a_pseudo_terminal(emulator: _Emulator) -> None:
    emu = emulator
    fw = emu.fw
    speed, timeout = 0.3, 0.6
    term = _start(emu, "--speed", str(speed), "--turn", "40", "--timeout", str(timeout))
    try:
        assert not term.lflag() & (termios.ECHO | termios.ICANON)  # raw while running

        # Hold i: forward at the set speed, after the firmware's acceleration ramp, less what
        # the plant of eq. (1) lags its setpoint (time constant tau = theta1 / theta4).
        x0, y0, yaw0 = emu.pose()
        first, last = _hold(term, emu, b"i", 1.5)
        x1, y1, _ = emu.pose()
        accel, decel = fw.params.trans_accel_mps2, fw.params.trans_decel_mps2
        tau = fw.params.theta[0] / fw.params.theta[3]
        held = last - first
        ramp = speed / accel
        assert held > ramp + tau
        expected = speed * (held - ramp / 2 - tau)
        # The pose read back is at most a SIP cycle (0.1 s) old.
        assert expected - speed * 0.15 < x1 - x0 < expected + 0.03, (x1 - x0, expected)
        assert abs(y1 - y0) < 0.01

        # Keys stopped: the driver's command timeout sends VEL 0 at `timeout` after the last.
        still_since = _wait_still(emu)
        vels = _velocity_commands(emu, first)
        assert all(v == round(speed * 1000) for t, v in vels if t <= last), vels
        stop_at = next(t for t, v in vels if v == 0)
        assert timeout - 0.05 < stop_at - last < timeout + 0.1, stop_at - last
        # ... then the robot decelerates at its working deceleration and, the plant lagging
        # its setpoint, comes to a standstill (< 5 mm/s) a few tau after the setpoint is 0.
        settle = speed / decel + tau * math.log(decel * tau / 0.005)
        assert still_since - last < timeout + settle + 0.3, (still_since - last, settle)
        x2, _, _ = emu.pose()
        assert x2 > x1
        term.wait_for("command timeout stopped the robot", 2.0)
        # The driver's warning went to the status block, not raw onto the terminal, and the
        # last key's command is shown whole at 80 columns.
        assert "commanded zero velocity" not in term.text()
        term.wait_for("no key for 0.60 s: stopped", 1.0)
        assert "last key  v +0.30 m/s  w +0 deg/s" in term.text()

        # Hold j: turn left on the spot.
        xa, ya, yawa = emu.pose()
        _hold(term, emu, b"j", 1.0)
        _wait_still(emu)
        xb, yb, yawb = emu.pose()
        turned = math.degrees(math.remainder(yawb - yawa, 2 * math.pi))
        assert 25.0 < turned < 90.0, turned
        assert math.hypot(xb - xa, yb - ya) < 0.02

        # t: motors off in the firmware; i no longer moves the robot.
        term.send(b"t")
        _wait(lambda: not fw.motors_enabled, 1.0, "the motors to go off")
        term.wait_for("OFF (t enables)", 2.0)
        ignored = fw.stats.ignored["VEL"]
        before = emu.pose()
        _hold(term, emu, b"i", 0.5)
        time.sleep(0.3)
        distance, turn = _moved(before, emu.pose())
        assert distance < 0.002 and turn < 0.5
        assert fw.stats.ignored["VEL"] > ignored  # i sent VEL; the firmware had motors off
        term.wait_for("motors are off: press t", 1.0)

        # t again, drive, then b: E_STOP stops at once and latches against motion keys.
        term.send(b"t")
        _wait(lambda: fw.motors_enabled, 1.0, "the motors to come back on")
        _hold(term, emu, b"i", 0.8)
        assert fw.setpoints[0] > 0.1
        term.send(b"b")
        # E_STOP ramps the setpoint down at the top deceleration (2 m/s^2: in about 0.1 s);
        # the firmware shows it at its next integration (a SIP cycle at most).
        _wait(lambda: fw.setpoints == (0.0, 0.0), 0.35, "the E_STOP setpoint to reach zero")
        t_estop = next(t for t, c in list(emu.commands) if isinstance(c, P.EStop))
        _wait_still(emu)
        before = emu.pose()
        _hold(term, emu, b"i", 0.4)
        time.sleep(0.3)
        distance, _ = _moved(before, emu.pose())
        assert distance < 0.002
        assert not [v for t, v in _velocity_commands(emu, t_estop) if v != 0]
        term.wait_for("e-stop latched: press r", 1.0)

        # Esc quits: exit 0, CLOSE seen by the firmware, terminal restored.
        term.send(ESC.encode())
        assert term.proc.wait(5.0) == 0
        _wait(lambda: fw.state == "wait", 1.0, "the firmware to see CLOSE")
        assert not fw.motors_enabled
        assert any(isinstance(c, P.Close) for _, c in list(emu.commands))
        assert term.lflag() & termios.ECHO and term.lflag() & termios.ICANON
        term.wait_for("session closed", 1.0)
        assert "\x1b[?25h" in term.text()  # cursor shown again
    finally:
        term.close()


def test_sigterm_stops_closes_and_restores_the_terminal(emulator: _Emulator) -> None:
    emu = emulator
    term = _start(emu)
    try:
        saw = emu.now()
        _hold(term, emu, b"i", 0.3)
        _wait(lambda: any(v > 0 for _, v in _velocity_commands(emu, saw)), 1.0, "VEL > 0")
        term.proc.send_signal(signal.SIGTERM)
        assert term.proc.wait(5.0) == 128 + signal.SIGTERM
        _wait(lambda: emu.fw.state == "wait", 1.0, "the firmware to see CLOSE")
        enables = [c.value for _, c in list(emu.commands) if isinstance(c, P.Enable)]
        assert enables[-1] == 0
        assert term.lflag() & termios.ECHO and term.lflag() & termios.ICANON
    finally:
        term.close()
