"""User callbacks cannot hold the driver's safety timers hostage (issue 9, item 4).

The `Robot` shell runs listeners on a thread of their own; the reader thread that feeds the
core, runs the keep-alive, the command timeout and the Lost timer, and writes the bytes never
waits for them. Tested in real time against the emulator over TCP and a pty.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_driver_io import Emulator, _until, _url

from p3dx.driver import CommandTimeout, Event, Robot


@pytest.fixture
def emu(tmp_path: Path) -> Iterator[Emulator]:
    e = Emulator(str(tmp_path / "robot"))
    yield e
    if e.server is not None:
        e.stop()


@pytest.mark.parametrize("link", ["tcp", "pty"])
def test_a_blocking_state_callback_delays_neither_the_command_timeout_nor_the_link(
        emu: Emulator, link: str, caplog: pytest.LogCaptureFixture) -> None:
    block = threading.Event()
    blocked = threading.Event()  # set while the callback is stuck
    events: list[Event] = []

    def slow(_: object) -> None:
        if block.is_set():
            block.clear()
            blocked.set()
            time.sleep(2.5)  # a controller step stuck on a lock, a network call, a disk
            blocked.clear()

    fw = emu.firmware
    with caplog.at_level(logging.WARNING, logger="p3dx.driver"), \
            Robot.connect(_url(emu, link), timeout=5.0) as robot:
        robot.on_event(events.append)
        robot.on_state(slow)
        robot.enable_motors()
        robot.set_velocity(0.3, 0.0)
        t0 = time.monotonic()
        block.set()  # the next state's callback blocks; the program sends nothing more
        assert _until(lambda: fw.targets != (0.0, 0.0), 0.5)
        assert _until(lambda: fw.targets == (0.0, 0.0), 2.0)
        stopped_after = time.monotonic() - t0
        # the driver's own timer stopped the robot while the callback was still stuck: it did
        # not wait for it (checked by order, not by a wall-clock bound a loaded machine misses)
        assert blocked.is_set(), f"VEL 0 only after the callback returned ({stopped_after:.2f} s)"
        assert stopped_after >= 0.5, f"VEL 0 after {stopped_after:.2f} s"
        # while the callback still blocks: states keep arriving, the link stays up
        seq = robot.wait_state(timeout=0.5).seq
        assert robot.wait_state(timeout=0.5, newer_than=seq).seq > seq
        while time.monotonic() < t0 + 2.8:
            time.sleep(0.05)
        counters = robot.counters()
        assert counters["lost"] == 0 and robot.connected
        assert fw.stats.watchdog_stops == 0  # the keep-alive never went silent for 2 s
        assert counters["command_timeouts"] == 1
        assert counters["slow_callbacks"] >= 1
        # the events raised during the block are delivered afterwards, in order
        assert _until(lambda: any(isinstance(e, CommandTimeout) for e in events), 1.0)
    assert any("callback" in r.getMessage() and "slow" in r.getMessage()
               for r in caplog.records), [r.getMessage() for r in caplog.records]
