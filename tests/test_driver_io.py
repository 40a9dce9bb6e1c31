"""The `Robot` shell in real time against the emulator, over TCP and a pty.

The emulator (`p3dx.emulator.Server`) runs in a thread of the test process, so the tests can
look at what its firmware saw, kill it and start it again on the same port or pty link.
"""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from p3dx import log as plog
from p3dx import protocol as P
from p3dx.driver import CommandTimeout, ConnectError, Event, Lost, Reconnected, Robot
from p3dx.driver.robot import _open_error
from p3dx.emulator import RobotSpec, Server, World
from p3dx.paths import fixture
from p3dx.tools import cli


class Emulator:
    """An emulator served from a thread; `restart` brings it back on the same endpoints."""

    def __init__(self, pty_prefix: str, specs: list[RobotSpec] | None = None) -> None:
        self.pty_prefix = pty_prefix
        self.specs = specs or [RobotSpec()]
        self.port = 0
        self.server: Server | None = None
        self.thread: threading.Thread | None = None
        self.start()

    def start(self) -> None:
        self.world = World(self.specs)
        self.server = Server(self.world, tcp_base=self.port, pty_prefix=self.pty_prefix)
        self.port = self.server.endpoints[0].tcp[1]  # type: ignore[index]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        assert self.server is not None and self.thread is not None
        self.server.stop()
        self.thread.join(5.0)
        self.server.close()
        self.server = None

    def restart(self, pause: float = 0.0) -> None:
        self.stop()
        time.sleep(pause)
        self.start()

    @property
    def tcp(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    @property
    def pty(self) -> str:
        return f"{self.pty_prefix}0"

    @property
    def firmware(self):  # noqa: ANN201
        return self.world.robot(0)

    def truth(self) -> tuple[float, float, float]:
        assert self.server is not None
        return tuple(self.world.true_poses(self.server.now())[0])  # type: ignore[return-value]


@pytest.fixture
def emu(tmp_path: Path) -> Iterator[Emulator]:
    e = Emulator(str(tmp_path / "robot"))
    yield e
    if e.server is not None:
        e.stop()


def _url(emu: Emulator, link: str) -> str:
    return emu.tcp if link == "tcp" else emu.pty


def _until(cond, timeout: float = 5.0, step: float = 0.02) -> bool:  # noqa: ANN001
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


@pytest.mark.parametrize("link", ["tcp", "pty"])
def test_connect_drive_and_close(emu: Emulator, link: str) -> None:
    with Robot.connect(_url(emu, link), timeout=5.0) as robot:
        # connected at the first SYNC: no 1 s sync wait was needed (counted, not timed, so
        # that a loaded machine gives the same verdict)
        c = robot.counters()
        assert c["sync_attempts"] == 1 and c["no_reply"] == 0 and c["already_open"] == 0, c
        assert robot.connected and robot.state is not None
        assert robot.identity is not None and robot.identity.subtype == "p3dx-sh"
        assert robot.identity.name == "robot1"
        assert robot.config is not None and robot.config.serial == "EMU00001"
        if link == "pty":  # serial: HOSTBAUD 38400, and the pty really runs at 38400
            assert robot.baud == 38400 and emu.firmware.host_baud == 38400
        assert robot.enable_motors()
        for _ in range(8):
            robot.set_velocity(0.3, 0.3)
            state = robot.wait_state(timeout=1.0)
        assert state.motors_enabled and state.v > 0.1
        truth = emu.truth()
        assert math.hypot(state.x - truth[0], state.y - truth[1]) < 0.05
        assert emu.firmware.motors_enabled
    fw = emu.firmware
    assert fw.state == "wait" and not fw.motors_enabled and fw.stats.closes == 1
    assert robot.core.closed
    with pytest.raises(ConnectError):
        robot.wait_state(timeout=0.1)
    # the next connection works at once: the robot was left closed, not open
    with Robot.connect(_url(emu, link), timeout=5.0) as again:
        assert again.connected
        c = again.counters()
        assert c["sync_attempts"] == 1 and c["no_reply"] == 0 and c["already_open"] == 0, c


def test_states_callbacks_and_thread_safe_commands(emu: Emulator) -> None:
    seen: list[int] = []
    with Robot.connect(emu.tcp, timeout=5.0) as robot:
        robot.on_state(lambda s: seen.append(s.seq))

        def bad(_: object) -> None:
            raise RuntimeError("listener bug")

        robot.on_state(bad)
        robot.enable_motors()
        errors: list[BaseException] = []

        def hammer(k: int) -> None:
            try:
                for i in range(100):
                    robot.set_velocity(0.01 * (i % 10), 0.01 * k)
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)

        threads = [threading.Thread(target=hammer, args=(k,)) for k in range(4)]
        for th in threads:
            th.start()
        got = []
        for st in robot.states():
            got.append(st.seq)
            if len(got) == 5:
                break
        for th in threads:
            th.join()
        assert not errors
        assert got == list(range(got[0], got[0] + 5))  # every state, in order
        first = robot.wait_state().seq
        assert robot.wait_state(newer_than=first).seq > first
        # the frames on the wire were never interleaved: the firmware saw no bad frame
        stats = emu.firmware.decoder_stats
        assert stats.bad_checksums == 0 and stats.skipped_bytes == 0
        assert robot.callback_errors >= 5  # the bad listener did not stop the others
        assert robot.connected
    assert seen and seen == sorted(seen)


def test_command_timeout_in_real_time(emu: Emulator) -> None:
    events: list[Event] = []
    with Robot.connect(emu.tcp, timeout=5.0, command_timeout=0.3) as robot:
        robot.on_event(events.append)
        robot.enable_motors()
        t0 = time.monotonic()
        robot.set_velocity(0.4, 0.0)  # and then the program "hangs"
        assert _until(lambda: any(isinstance(e, CommandTimeout) for e in events), 2.0)
        (ct,) = [e for e in events if isinstance(e, CommandTimeout)]
        assert 0.28 <= ct.t - t0 <= 0.5
        assert robot.counters()["command_timeouts"] == 1
        assert _until(lambda: emu.firmware.targets == (0.0, 0.0), 1.0)


@pytest.mark.parametrize("link", ["tcp", "pty"])
def test_emulator_killed_and_restarted_gives_lost_then_reconnected(emu: Emulator,
                                                                    link: str) -> None:
    events: list[Event] = []
    with Robot.connect(_url(emu, link), timeout=5.0) as robot:
        robot.on_event(events.append)
        robot.enable_motors()
        robot.set_velocity(0.2, 0.0)
        robot.wait_state()
        before = robot.state
        emu.restart(pause=0.5)
        assert _until(lambda: any(isinstance(e, Reconnected) for e in events), 8.0)
        kinds = [type(e) for e in events if isinstance(e, Lost | Reconnected)]
        assert kinds == [Lost, Reconnected]
        lost = next(e for e in events if isinstance(e, Lost))
        assert lost.state is not None and lost.state.stale
        assert robot.connected
        st = robot.wait_state(timeout=1.0)
        assert not st.motors_enabled and not emu.firmware.motors_enabled
        assert not st.stale and st.seq > before.seq
        # the pose carries on from the last one before the loss
        assert math.hypot(st.x - lost.state.x, st.y - lost.state.y) < 0.05
        assert robot.set_velocity(0.1, 0.0)  # commands work again


def test_connect_errors_say_why(emu: Emulator, tmp_path: Path) -> None:
    with Robot.connect(emu.pty, timeout=5.0):
        with pytest.raises(ConnectError, match="port busy"):
            Robot.connect(emu.pty, timeout=2.0)
    with pytest.raises(ConnectError, match="no such device"):
        Robot.connect(str(tmp_path / "ttyUSB9"), timeout=1.0)
    with pytest.raises(ConnectError, match="connection refused"):
        Robot.connect("socket://127.0.0.1:1", timeout=1.0)
    denied = OSError(errno.EACCES, "could not open port /dev/ttyS0: [Errno 13] Permission denied")
    assert "permission denied" in _open_error("/dev/ttyS0", denied)
    # a robot that never answers: the handshake gives up with the reason
    silent = tmp_path / "silent"
    master, slave = os.openpty()
    try:
        os.symlink(os.ttyname(slave), silent)
        with pytest.raises(ConnectError, match="no reply"):
            Robot.connect(str(silent), timeout=5.0, sync_timeout_s=0.1, auto_baud=False)
    finally:
        os.close(master)
        os.close(slave)


def test_unknown_subtype_is_refused(tmp_path: Path) -> None:
    from p3dx.params import builtin_params

    odd = builtin_params("p3dx-sh").replace(subtype="p3at-sh")
    e = Emulator(str(tmp_path / "odd"), [RobotSpec(params=odd)])
    try:
        with pytest.raises(ConnectError, match="unknown subtype 'p3at-sh'"):
            Robot.connect(e.tcp, timeout=3.0)
        # a parameter file given by path (YAML or ARIA .p) is used whatever the subtype
        with Robot.connect(e.tcp, params=fixture("params", "p3dx.yaml"), timeout=3.0) as robot:
            assert robot.identity.subtype == "p3at-sh"
            assert robot.params is not None and robot.params.dist_conv_factor == 0.485
    finally:
        e.stop()


def test_wrong_baud_first_over_a_pty(tmp_path: Path) -> None:
    e = Emulator(str(tmp_path / "fast"), [RobotSpec(default_baud=19200)])
    try:
        with Robot.connect(e.pty, timeout=6.0, sync_timeout_s=0.3) as robot:
            assert robot.connected and robot.counters()["no_reply"] >= 2
            # found at 19200, then switched up to 38400 like any serial robot
            assert robot.baud == 38400 and e.firmware.host_baud == 38400
            robot.wait_state()
    finally:
        e.stop()


def test_info_json(emu: Emulator, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["info", emu.tcp, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["name"], report["type"], report["subtype"]) == ("robot1", "Pioneer", "p3dx-sh")
    assert report["config"]["serial"] == "EMU00001"
    assert report["config"]["trans_vel_top"] == 1200
    assert report["battery_v"] == pytest.approx(13.0, abs=0.1)
    assert report["pose"] == {"x": 0.0, "y": 0.0, "yaw": 0.0}
    assert report["counters"]["sips"] >= 3
    assert emu.firmware.state == "wait" and emu.firmware.stats.closes == 1
    assert cli.main(["info", emu.pty]) == 0
    text = capsys.readouterr().out
    assert "robot1 (Pioneer p3dx-sh)" in text and "38400 baud" in text
    assert cli.main(["info", "socket://127.0.0.1:1", "--timeout", "1"]) == 1
    assert "connection refused" in capsys.readouterr().err


def test_log_records_bytes_sips_commands_events_and_poses(emu: Emulator, tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Robot.connect(emu.tcp, timeout=5.0, log=path, name="r1") as robot:
        robot.enable_motors()
        for _ in range(5):
            robot.set_velocity(0.2, 0.0)
            robot.wait_state()
    records = list(plog.read(path))
    topics = {r.topic for r in records}
    assert {"/r1/raw/rx", "/r1/raw/tx", "/r1/sip", "/r1/state", "/r1/pose", "/tf",
            "/r1/command", "/r1/event"} <= topics
    commands = [r.data["name"] for r in records if r.topic == "/r1/command"]
    assert commands[-2:] == ["ENABLE", "CLOSE"] and "VEL" in commands
    events = [r.data["type"] for r in records if r.topic == "/r1/event"]
    assert events[0] == "Connected" and events[-1] == "Closed"
    raw_rx = b"".join(r.data for r in plog.read_raw(path) if r.direction == "rx")
    sips = [P.packet_fields(p) for p in P.Decoder("robot").feed(raw_rx) if isinstance(p, P.Sip)]
    logged = [r.data for r in records if r.topic == "/r1/sip"]
    # every SIP that became a state is logged decoded: a contiguous run of the raw ones (the
    # first comes during the CONFIG wait, before the connection is declared)
    start = sips.index(logged[0])
    assert sips[start : start + len(logged)] == logged and len(sips) - len(logged) <= 2


_CHILD = textwrap.dedent("""
    import sys, time
    from p3dx.driver import Robot
    with Robot.connect(sys.argv[1], timeout=5.0, log=sys.argv[2] or None) as robot:
        robot.enable_motors()
        print("driving", flush=True)
        while True:
            robot.set_velocity(0.2, 0.1)
            robot.wait_state(timeout=1.0)
""")


def _child(url: str, log_path: str = "") -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, url, log_path],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.strip() == "driving", proc.stderr.read() if proc.stderr else line
    return proc


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_killed_driver_disables_motors_and_closes(emu: Emulator, sig: int) -> None:
    proc = _child(emu.tcp)
    assert _until(lambda: emu.firmware.motors_enabled and emu.firmware.targets[0] > 0, 3.0)
    proc.send_signal(sig)
    proc.wait(5.0)
    fw = emu.firmware
    assert fw.stats.closes == 1 and fw.state == "wait"
    assert not fw.motors_enabled
    assert fw.stats.commands["ENABLE"] >= 2  # ENABLE 1, then ENABLE 0 on the way out
    with Robot.connect(emu.tcp, timeout=3.0) as robot:  # and it connects again at once
        assert robot.connected


def test_mcap_of_a_killed_process_reads_back_all_but_the_last_second(emu: Emulator,
                                                                      tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = _child(emu.tcp, str(path))
    start = time.time()
    time.sleep(1.6)
    killed_at = time.time()
    proc.send_signal(signal.SIGKILL)
    proc.wait(5.0)
    records = list(plog.read(path))
    sip_times = [r.t for r in records if r.topic == "/robot/sip"]
    assert sip_times and sip_times[0] >= start - 1.0
    assert sip_times[-1] >= killed_at - 1.0
    # no holes: one SIP every 100 ms up to there
    assert len(sip_times) >= (sip_times[-1] - sip_times[0]) / 0.1 - 1
    assert {"/robot/pose", "/robot/raw/rx", "/robot/command"} <= {r.topic for r in records}
