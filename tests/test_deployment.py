"""docs/deployment.md, the lab's three-computer deployment, run verbatim on three network
namespaces (`tests/netns.py`) at the page's addresses: ``ops`` 10.0.0.10, ``r1`` 10.0.0.11,
``r2`` 10.0.0.12. The page is read in order:

* ``<!-- deploy-file COMPUTER:PATH … FIXTURE -->``: the block after it (if any) must be the
  fixture's text exactly; the fixture is put at PATH on each COMPUTER;
* ``<!-- deploy-run COMPUTER … -->``: each command of the ```sh block after it is run on
  each COMPUTER (``ops`` in its ``lab/`` directory), and must exit 0;
* ``<!-- deploy-copy ops -->``: each ``scp FILE… USER@ADDRESS:DIR`` line is a copy from
  ``ops``'s ``lab/`` to the computer at ADDRESS;
* ``systemctl enable --now UNIT`` in a text block: UNIT starts there on every robot's
  computer, its ``ExecStart=`` run verbatim with its ``EnvironmentFile=`` and, as systemd
  would give it, ``$NOTIFY_SOCKET`` (it must say ``READY=1``) and ``$WATCHDOG_USEC`` from
  ``WatchdogSec=`` (it must ping at least twice per period).

These stand in for what a namespace is not: each computer's ``/`` is a directory of its own
(absolute paths of the page are taken there), ``/opt/p3dx/venv/bin/`` is this environment's,
and the robot's adapter (the udev rule's ``/dev/p3dx-robot``) is a pseudo-terminal served by
``p3dx emulate`` with the robot at its start in the page's mission. What cannot run here
(udev, systemd itself, users) is checked: the units' and the rule's settings. Last, the
ROS 2 unit (which the daemon's excludes) runs on r2 and must be ready and ping too.
"""

from __future__ import annotations

import configparser
import math
import os
import re
import shlex
import shutil
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from netns import Lab, Proc

from p3dx.control.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "deployment.md"
BIN = Path(sys.executable).parent
COMPUTERS = {"ops": 10, "r1": 11, "r2": 12}
ROBOTS = ("r1", "r2")

pytestmark = pytest.mark.timeout(400)


@dataclass
class Step:
    kind: str  # file, run, copy, enable
    computers: tuple[str, ...]
    text: str  # the block's text ("" if none)
    dest: tuple[tuple[str, str], ...] = ()  # (computer, path) of a file
    fixture: str = ""
    line: int = 0


def read_page(text: str) -> list[Step]:
    lines = text.splitlines()
    steps: list[Step] = []
    i = 0
    while i < len(lines):
        m = re.match(r"<!-- deploy-(file|run|copy) (.*?) -->$", lines[i].strip())
        block, end = _block_after(lines, i + 1)
        if m:
            kind, args = m.group(1), m.group(2).split()
            if kind == "file":
                dest = tuple(tuple(a.split(":", 1)) for a in args[:-1])
                steps.append(Step("file", tuple(c for c, _ in dest), block or "", dest,
                                  args[-1], i + 1))
            else:
                steps.append(Step(kind, tuple(args), block or "", line=i + 1))
            i = end if block is not None else i + 1
            continue
        if lines[i].startswith("```"):
            if block is None:
                block, end = _block_after(lines, i)
            for unit in re.findall(r"systemctl enable --now ([\w@.-]+)", block or ""):
                steps.append(Step("enable", ROBOTS, unit, line=i + 1))
            i = end
            continue
        i += 1
    return steps


def _block_after(lines: list[str], i: int) -> tuple[str | None, int]:
    """The fenced block starting at line ``i`` (blank lines before it skipped)."""
    j = i
    while j < len(lines) and not lines[j].strip():
        j += 1
    if j >= len(lines) or not lines[j].startswith("```"):
        return None, i
    k = j + 1
    while k < len(lines) and not lines[k].startswith("```"):
        k += 1
    return "\n".join(lines[j + 1:k]) + "\n", k + 1


class Computers:
    """Each computer's ``/`` as a directory, and the page's paths and commands there."""

    def __init__(self, lab: Lab) -> None:
        self.lab = lab
        self.hosts = {c: lab.add(c, n) for c, n in COMPUTERS.items()}
        self.roots = {c: lab.dir / c for c in COMPUTERS}
        for r in self.roots.values():
            r.mkdir()
        (self.roots["ops"] / "lab").mkdir()

    def path(self, computer: str, path: str) -> Path:
        if path.startswith("/"):
            return self.roots[computer] / path.lstrip("/")
        return self.roots[computer] / path  # ops's lab/…

    def text(self, computer: str, text: str) -> str:
        """The page's absolute paths on ``computer``'s root (this environment's venv)."""
        root = str(self.roots[computer])
        text = text.replace("/opt/p3dx/venv/bin/", f"{BIN}/")
        for prefix in ("/etc/p3dx", "/var/log/p3dx", "/dev/p3dx-robot"):
            text = text.replace(prefix, root + prefix)
        return text

    def cwd(self, computer: str) -> Path:
        return self.roots[computer] / ("lab" if computer == "ops" else "")

    def env(self) -> dict[str, str]:
        return {"PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}


class NotifySocket:
    """systemd's end of ``$NOTIFY_SOCKET``: the datagrams a unit's program sends."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.messages: list[tuple[float, str]] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        while True:
            try:
                data = self.sock.recv(4096)
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode(errors="replace")))

    def got(self, line: str) -> list[float]:
        return [t for t, m in list(self.messages) if line in m.splitlines()]

    def close(self) -> None:
        self.sock.close()


def unit(text: str) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(text)
    return cp


def _env_file(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            k, _, v = line.partition("=")
            out[k.strip()] = v.strip()
    return out


def start_unit(c: Computers, computer: str, unit_path: Path, notify: NotifySocket,
               name: str) -> tuple[Proc, float]:
    """The unit's ExecStart= as systemd runs it; (the program, WatchdogSec)."""
    u = unit(unit_path.read_text())
    s = u["Service"]
    env = c.env()
    if "EnvironmentFile" in s:
        env.update(_env_file(Path(s["EnvironmentFile"].lstrip("-"))))
    watchdog = float(s.get("WatchdogSec", "0"))
    env.update(NOTIFY_SOCKET=str(notify.path), WATCHDOG_USEC=str(int(watchdog * 1e6)))
    argv = [re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)], a)
            for a in shlex.split(s["ExecStart"])]
    proc = c.lab.start(c.hosts[computer], argv, name, cwd=c.cwd(computer), env=env,
                       ready_line=None)
    return proc, watchdog


def check_ready(proc: Proc, notify: NotifySocket, watchdog: float, timeout: float = 60.0) \
        -> None:
    deadline = time.monotonic() + timeout
    while not notify.got("READY=1"):
        assert proc.popen.poll() is None, f"{proc.name} exited: {proc.text()[-3000:]}"
        assert time.monotonic() < deadline, f"{proc.name}: no READY=1: {proc.text()[-3000:]}"
        time.sleep(0.1)
    t_ready = notify.got("READY=1")[0]
    time.sleep(watchdog + 0.2)
    pings = [t for t in notify.got("WATCHDOG=1") if t >= t_ready]
    assert len(pings) >= 2, f"{proc.name}: {len(pings)} watchdog pings in {watchdog} s"


def check_static(c: Computers) -> None:
    """What CI cannot run: the units' settings and the udev rule."""
    for name in ("p3dx-daemon.service", "p3dx-ros2.service"):
        u = unit(c.path("r1", f"/etc/systemd/system/{name}").read_text())
        s = u["Service"]
        assert s["Type"] == "notify" and float(s["WatchdogSec"]) > 0, name
        assert s["Restart"] in ("on-failure", "always"), name
        assert s["User"] == "p3dx" and "dialout" in s["SupplementaryGroups"].split(), name
        other = "p3dx-ros2.service" if name == "p3dx-daemon.service" else "p3dx-daemon.service"
        assert u["Unit"]["Conflicts"] == other, name
    for r in ROBOTS:
        rule = c.path(r, "/etc/udev/rules.d/99-p3dx-robot.rules").read_text()
        rules = [ln for ln in rule.splitlines() if ln.strip() and not ln.startswith("#")]
        tty = next(ln for ln in rules if 'SUBSYSTEM=="tty"' in ln)
        serial = re.search(r'ATTRS\{serial\}=="([^"]+)"', tty)
        assert serial and 'SYMLINK+="p3dx-robot"' in tty, tty
        assert 'GROUP="dialout"' in tty and 'MODE="0660"' in tty, tty
        latency = next(ln for ln in rules if "latency_timer" in ln)
        assert 'ATTR{latency_timer}="1"' in latency and serial.group(1) in latency, latency
        cfg = c.path(r, "/etc/p3dx/robot.yaml").read_text()
        assert "url: /dev/p3dx-robot" in c.text(r, cfg).replace(str(c.roots[r]), ""), cfg


def test_the_three_computer_deployment_runs_as_documented(tmp_path: Path) -> None:
    steps = read_page(PAGE.read_text())
    kinds = {s.kind for s in steps}
    assert kinds == {"file", "run", "copy", "enable"}, kinds
    with Lab(tmp_path) as lab:
        c = Computers(lab)
        # The robots behind /dev/p3dx-robot, at their starts in the page's mission.
        mission = load_mission(ROOT / "fixtures" / "deploy" / "ops" / "pair-line.yaml")
        emulators = []
        for i, r in enumerate(ROBOTS):
            x, y, yaw = mission.robots[i].start
            ax, ay = x - 0.2 * math.cos(yaw), y - 0.2 * math.sin(yaw)
            link = c.path(r, "/dev/p3dx-robot")
            link.parent.mkdir(parents=True)
            emulators.append(lab.start(c.hosts[r], [
                str(BIN / "p3dx"), "emulate", "--no-tcp", "--pty", f"{link}-pty{{i}}",
                f"--pose={ax},{ay},{math.degrees(yaw)}"], f"emulate-{r}"))
        lab.wait_ready(emulators)
        for r in ROBOTS:
            link = c.path(r, "/dev/p3dx-robot")
            link.symlink_to(os.readlink(f"{link}-pty0") if os.path.islink(f"{link}-pty0")
                            else f"{link}-pty0")
        notify = {r: NotifySocket(tmp_path / f"notify-{r}") for r in ROBOTS}
        units: dict[str, Proc] = {}
        try:
            for step in steps:
                where = f"docs/deployment.md line {step.line}"
                if step.kind == "file":
                    fixture = (ROOT / step.fixture).read_text()
                    if step.text:
                        assert step.text == fixture, f"{where}: differs from {step.fixture}"
                    for computer, path in step.dest:
                        dest = c.path(computer, path)
                        dest.parent.mkdir(parents=True, exist_ok=True)
                        dest.write_text(c.text(computer, fixture))
                elif step.kind == "copy":
                    for line in step.text.splitlines():
                        argv = shlex.split(line)
                        assert argv[0] == "scp", f"{where}: {line}"
                        address, _, where_to = argv[-1].partition("@")[2].partition(":")
                        to = next(n for n, o in COMPUTERS.items() if f"10.0.0.{o}" == address)
                        target = c.path(to, where_to)
                        target.mkdir(parents=True, exist_ok=True)
                        for f in argv[1:-1]:
                            shutil.copy(c.path("ops", f"lab/{f}"), target)
                elif step.kind == "run":
                    for computer in step.computers:
                        for command in step.text.strip().splitlines():
                            run = lab.run(c.hosts[computer],
                                          ["bash", "-c", c.text(computer, command)],
                                          cwd=c.cwd(computer), env=c.env(), timeout=120)
                            assert run.returncode == 0, \
                                f"{where} on {computer}: {command}\n{run.stdout}\n{run.stderr}"
                            if "fleet start" in command:
                                assert "mission done" in run.stdout, run.stdout
                            if "fleet status" in command:
                                clocks = r"clocks of r1's peers: r2 [+-]0\.0"
                                assert re.search(clocks, run.stdout), run.stdout
                elif step.kind == "enable":
                    for r in ROBOTS:
                        proc, watchdog = start_unit(
                            c, r, c.path(r, f"/etc/systemd/system/{step.text}.service"),
                            notify[r], f"{step.text}-{r}")
                        units[r] = proc
                    for r in ROBOTS:
                        check_ready(units[r], notify[r], watchdog)
            check_static(c)
            # The ROS 2 unit instead of the daemon's (Conflicts=) on r2.
            assert units["r2"].stop() == 0, units["r2"].text()[-2000:]
            ros2 = NotifySocket(tmp_path / "notify-ros2")
            proc, watchdog = start_unit(c, "r2", c.path("r2", "/etc/systemd/system/"
                                                              "p3dx-ros2.service"),
                                        ros2, "p3dx-ros2-r2")
            check_ready(proc, ros2, watchdog)
            assert "served as node /r2/p3dx on DDS domain 7" in proc.text() + "\n".join(
                proc.lines), proc.lines
            assert proc.stop() in (0, 128 + 15), proc.text()[-2000:]
        finally:
            for n in notify.values():
                n.close()
