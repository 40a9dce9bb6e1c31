"""Closing the terminal (SIGHUP) of a program that drives a robot stops it like SIGTERM does.

Each program runs in a child process whose controlling terminal is a pseudo-terminal; the test
closes the terminal's master side, so the kernel hangs the session up exactly as when a user
closes a terminal window, and then looks at what the emulated firmware saw: stop, ENABLE 0 and
CLOSE, rather than the firmware's 2 s watchdog.
"""

from __future__ import annotations

import fcntl
import os
import pty
import select
import subprocess
import sys
import termios
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_driver_io import _CHILD, Emulator, _until

from p3dx.emulator import RobotSpec


@pytest.fixture
def emu3(tmp_path: Path) -> Iterator[Emulator]:
    e = Emulator(str(tmp_path / "robot"), [RobotSpec(name=f"r{i + 1}") for i in range(3)])
    yield e
    if e.server is not None:
        e.stop()


def _make_controlling_tty() -> None:
    # In the child, after setsid: the pty on fd 0 becomes the session's controlling terminal.
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


class Terminal:
    """A child process in its own session on a pty; `hang_up` closes the terminal."""

    def __init__(self, argv: list[str]) -> None:
        self.master, slave = pty.openpty()
        env = dict(os.environ, TERM="xterm", COLUMNS="80", LINES="24")
        self.proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave,
                                     start_new_session=True, preexec_fn=_make_controlling_tty,
                                     env=env)
        os.close(slave)
        self.output = b""

    def read(self, seconds: float) -> bytes:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            ready, _, _ = select.select([self.master], [], [], min(left, 0.05))
            if ready:
                try:
                    chunk = os.read(self.master, 4096)
                except OSError:
                    break
                if not chunk:
                    break
                self.output += chunk
        return self.output

    def hang_up(self) -> int:
        os.close(self.master)
        try:
            return self.proc.wait(8.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise


def _drives(emu: Emulator, term: Terminal, index: int = 0) -> bool:
    fw = emu.world.robot(index)
    return _until(lambda: (term.read(0.05) is not None and fw.motors_enabled
                           and any(t != 0 for t in fw.targets)), 10.0)


def _stopped_cleanly(emu: Emulator, index: int = 0) -> None:
    fw = emu.world.robot(index)
    assert fw.stats.closes >= 1 and fw.state == "wait", "no CLOSE: left to the watchdog"
    assert not fw.motors_enabled
    assert fw.stats.commands["ENABLE"] >= 2  # ENABLE 1, then ENABLE 0 on the way out


def test_hangup_of_a_driver_program_stops_the_robot(emu3: Emulator) -> None:
    term = Terminal([sys.executable, "-c", _CHILD, emu3.pty, ""])
    assert _drives(emu3, term), term.output.decode(errors="replace")
    term.hang_up()
    _stopped_cleanly(emu3)


def _run_argv(emu: Emulator) -> list[str]:
    from p3dx.tools import cli

    argv = [sys.executable, "-m", "p3dx.tools.cli", "run", "sim-line", "--duration", "30"]
    argv += [f"--robot=r{i + 1}={emu.pty_prefix}{i}" for i in range(3)]
    run_parser = cli.build_parser()._subparsers._group_actions[0].choices["run"]  # type: ignore[union-attr]
    if any("--yes" in a.option_strings for a in run_parser._actions):
        argv.append("--yes")  # the start-pose confirmation is not what this test is about
    return argv


def test_hangup_of_a_foreground_run_stops_every_robot(emu3: Emulator) -> None:
    term = Terminal(_run_argv(emu3))
    assert _drives(emu3, term), term.output.decode(errors="replace")
    term.hang_up()
    for i in range(3):
        _stopped_cleanly(emu3, i)


def test_hangup_of_teleop_stops_the_robot(emu3: Emulator) -> None:
    term = Terminal([sys.executable, "-m", "p3dx.tools.cli", "teleop", emu3.pty])
    fw = emu3.world.robot(0)
    assert _until(lambda: term.read(0.05) is not None and fw.state != "wait"
                  and fw.stats.sessions >= 1, 10.0), term.output
    term.read(0.5)  # teleop enables the motors after connecting
    term.hang_up()
    assert fw.stats.closes >= 1 and fw.state == "wait", "no CLOSE: left to the watchdog"
    assert not fw.motors_enabled
