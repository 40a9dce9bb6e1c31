"""What the programs tell the person at the robots: `run` shows where real robots must stand and
waits for a "y" before they move, says when it was interrupted; `emulate` says when a client
connects and leaves; `info` says what its pose is relative to. Against emulated robots on TCP."""

from __future__ import annotations

import contextlib
import io
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from p3dx.emulator import Server, World
from p3dx.tools import cli

P3DX = [sys.executable, "-m", "p3dx"]


@pytest.fixture()
def three_robots() -> Iterator[tuple[World, list[str]]]:
    """Three emulated robots served on free TCP ports, and the --robot arguments for them."""
    world = World(3)
    with Server(world, tcp_base=0) as srv:
        thread = threading.Thread(target=srv.serve_forever, daemon=True)
        thread.start()
        try:
            yield world, [f"r{i + 1}=socket://127.0.0.1:{ep.tcp[1]}"
                          for i, ep in enumerate(srv.endpoints)]
        finally:
            srv.stop()
            thread.join(5.0)


def _run_argv(robots: list[str], *extra: str) -> list[str]:
    argv = ["run", "sim-circle", "--duration", "0.5"]
    for r in robots:
        argv += ["--robot", r]
    return argv + list(extra)


@contextlib.contextmanager
def _tty_answering(answer: str, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """stdin is a terminal (a pty) on which the operator has typed ``answer``."""
    master, slave = os.openpty()
    os.write(master, answer.encode())
    with open(slave, encoding="utf-8") as tty:
        with monkeypatch.context() as m:
            m.setattr(sys, "stdin", tty)
            try:
                yield
            finally:
                os.close(master)


def _nothing_connected(world: World) -> bool:
    return all(fw.state == "wait" and not fw.motors_enabled for fw in world.firmwares)


def test_real_robots_without_a_terminal_are_refused_before_connecting(
        three_robots: tuple[World, list[str]], monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    world, robots = three_robots
    monkeypatch.setattr(sys, "stdin", io.StringIO("y\n"))  # a pipe: nobody to ask
    assert cli.main(_run_argv(robots)) == 2
    err = capsys.readouterr().err
    # Where each must stand: sim-circle's r2 starts with its controlled point at (-1.5, 0),
    # i.e. its axle centre a = 0.2 m behind.
    assert re.search(r"\n  r2 +socket://127\.0\.0\.1:\d+ +-1\.70 +\+0\.00 +\+0° +-1\.50 "
                     r"+\+0\.00\n", err), err
    assert max(len(line) for line in err.splitlines()[:-1]) <= 80, err  # an 80-column terminal
    assert "stdin is not a terminal" in err and "--yes" in err
    assert _nothing_connected(world)


def test_real_robots_wait_for_a_yes(three_robots: tuple[World, list[str]],
                                    monkeypatch: pytest.MonkeyPatch,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    world, robots = three_robots
    with _tty_answering("n\n", monkeypatch):
        assert cli.main(_run_argv(robots)) == 1
    err = capsys.readouterr().err
    assert "Start? [y/N]" in err and "not started" in err and "did not move" in err
    assert _nothing_connected(world)

    start = world.true_poses().copy()
    with _tty_answering("y\n", monkeypatch):
        assert cli.main(_run_argv(robots, "--json")) == 0
    moved = abs(world.true_poses() - start).max()
    assert moved > 0.005  # it drove, then stopped and closed: motors off, session over
    assert all(fw.state == "wait" and not fw.motors_enabled for fw in world.firmwares)


def test_yes_starts_without_asking(three_robots: tuple[World, list[str]],
                                   monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    world, robots = three_robots
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    assert cli.main(_run_argv(robots, "--yes", "--json")) == 0
    err = capsys.readouterr().err
    assert "axle centre" in err and "[y/N]" not in err  # shown, not asked


def test_ctrl_c_in_run_says_interrupted(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen(P3DX + ["run", "sim-eight", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not log.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # the mission is running
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert re.search(r"p3dx run: interrupted at t = [\d.]+ s of 300; robots stopped; log so "
                     r"far: ", err), err
    assert "Traceback" not in err and out == ""


def test_emulate_says_when_a_client_connects_and_leaves() -> None:
    proc = subprocess.Popen(P3DX + ["emulate", "--tcp", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert proc.stdout.readline() == "ready\n"
        port = int(re.search(r"tcp 127\.0\.0\.1:(\d+)", first).group(1))
        info = subprocess.run(P3DX + ["info", f"socket://127.0.0.1:{port}"],
                              capture_output=True, text=True, timeout=30)
        assert info.returncode == 0, info.stderr
        # info: the pose is the driver's odometry, which starts at this connection.
        assert re.search(r"pose +x 0\.000 m, y 0\.000 m, yaw 0\.0 deg relative to the robot's "
                         r"pose at this connection", info.stdout), info.stdout
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert err.splitlines() == ["robot1: client connected (session open over tcp)",
                                "robot1: client left (session closed)", "stopped"], err
