"""Shared by the fleet tests: a fake robot and a fake bus for a daemon in this process (the
daemon's own logic, step by step, no threads racing the assertions), and the mission used."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from types import SimpleNamespace

from p3dx import fleet as FL
from p3dx.control.mission import load_mission
from p3dx.driver import Limits
from p3dx.params import builtin_params
from p3dx.paths import fixture

MISSION = load_mission(fixture("missions", "exp-line.yaml"))
PARAMS = builtin_params("p3dx-sh")
TEXT = Path(fixture("missions", "exp-line.yaml")).read_text()


class FakeRobot:
    def __init__(self) -> None:
        self.limits = dataclasses.replace(
            Limits.from_params(PARAMS), trans_vel_max_mps=1.2, rot_vel_max_radps=5.2,
            trans_accel_top_mps2=2.0, rot_accel_top_radps2=5.2)
        self.params = PARAMS
        self.calls: list[tuple] = []
        self.last_tx_time = 0.0

    def _call(self, *call: object) -> bool:
        self.calls.append(call)
        self.last_tx_time = time.monotonic()
        return True

    def set_velocity(self, v: float, w: float) -> bool:
        return self._call("vel", v, w)

    def stop(self) -> bool:
        return self._call("stop")

    def e_stop(self) -> bool:
        return self._call("e_stop")

    def enable_motors(self) -> bool:
        return self._call("enable")

    def set_limits(self, **limits: float) -> bool:
        return self._call("limits")

    def reset_odometry(self, pose: tuple[float, float, float]) -> None:
        self._call("reset", pose)

    def on_state(self, cb: object) -> None:
        self.state_cb = cb

    def on_event(self, cb: object) -> None:
        pass

    def close(self) -> None:
        self._call("close")

    def commands(self) -> list[tuple]:
        return [c for c in self.calls if c[0] in ("vel", "stop", "e_stop")]


class FakeBus:
    def __init__(self) -> None:
        self.published: list[tuple[str, object]] = []
        self.subs: dict[str, object] = {}
        self.alive_handlers: dict[str, object] = {}

    def publish(self, key: str, payload: bytes) -> None:
        self.published.append((key, FL.decode(payload)))

    def subscribe(self, key: str, handler: object) -> str:
        self.subs[key] = handler
        return key

    def unsubscribe(self, sub: object) -> None:
        self.subs.pop(sub, None)  # type: ignore[arg-type]

    def declare_alive(self, robot: str) -> None:
        pass

    def watch_alive(self, robot: str, handler: object) -> tuple[str, str]:
        self.alive_handlers[robot] = handler
        return ("alive", robot)

    def close(self) -> None:
        pass

    def states(self) -> list[FL.StateMsg]:
        return [m for k, m in self.published if isinstance(m, FL.StateMsg)]

    def events(self) -> list[FL.EventMsg]:
        return [m for k, m in self.published if isinstance(m, FL.EventMsg)]


def make_daemon(robot: str):
    from p3dx.fleet.daemon import Daemon

    pose = MISSION.robots[["r1", "r2", "r3"].index(robot)].start
    cfg = FL.parse_daemon_config({"fleet": "f", "robot": robot, "url": "loop://",
                                  "pose": {"x_m": pose[0] - 0.2 * math.cos(pose[2]),
                                           "y_m": pose[1] - 0.2 * math.sin(pose[2]),
                                           "yaw_deg": math.degrees(pose[2])}})
    d = Daemon(cfg)
    fake, bus = FakeRobot(), FakeBus()
    d.attach(fake, bus)
    return d, fake, bus


def sip(d, t_wall: float, x: float, y: float, yaw: float, v: float = 0.0) -> None:
    mono = t_wall - (time.time() - time.monotonic())
    a = PARAMS.a_m
    d.on_sip(SimpleNamespace(t=mono, x=x - a * math.cos(yaw), y=y - a * math.sin(yaw),
                             yaw=yaw, v=v, w=0.0, battery_v=13.0))


def control(d, msg: FL.Message) -> None:
    d.on_control(FL.encode(msg), "p3dx/f/mission", time.time())
    d.drain()


class LoopbackFleet:
    """Emulated robots (a `RecordingWorld` served on TCP) and one in-process `Daemon` per
    robot, each with its own robot link and real Zenoh session on free loopback ports, and a
    fleet file listing the robots (``robots:``). ``only``: the names whose daemons run
    (the others are listed in the fleet file but absent: unreachable). `cut` partitions a
    daemon from the others (its bus drops everything it sends and receives)."""

    def __init__(self, tmp_path: Path, names: tuple[str, ...] = ("r1", "r2", "r3"), *,
                 fleet: str = "lf", only: tuple[str, ...] | None = None,
                 mission=MISSION) -> None:
        from p3dx.emulator import RobotSpec, Server
        from p3dx.mission.runner import axle_start
        from p3dx.tools.bench_fleet import RecordingWorld, free_ports

        self.names = names
        self.fleet = fleet
        self.dir = tmp_path
        self.poses = [axle_start(r.start, PARAMS.a_m) for r in mission.robots[:len(names)]]
        self.world = RecordingWorld([RobotSpec(name=n, pose=p)
                                     for n, p in zip(names, self.poses, strict=True)])
        self.server = Server(self.world, tcp_base=0)
        import threading

        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self._thread.start()
        self.endpoints = [f"tcp/127.0.0.1:{p}" for p in free_ports(len(names) + 1)]
        self.daemons: dict[str, object] = {}
        self.fleet_file = tmp_path / "fleet.yaml"
        import yaml

        self.fleet_file.write_text(yaml.safe_dump({
            "fleet": fleet, "robots": list(names),
            "zenoh": {"connect": self.endpoints[:len(names)]}}))
        for name in (only if only is not None else names):
            self.start_daemon(name)

    def config(self, name: str):
        i = self.names.index(name)
        x, y, yaw = self.poses[i]
        return FL.parse_daemon_config({
            "fleet": self.fleet, "robot": name,
            "url": f"socket://127.0.0.1:{self.server.endpoints[i].tcp[1]}",
            "pose": {"x_m": x, "y_m": y, "yaw_deg": math.degrees(yaw)},
            "zenoh": {"listen": [self.endpoints[i]],
                      "connect": [e for e in self.endpoints[:len(self.names)]
                                  if e != self.endpoints[i]]}})

    def start_daemon(self, name: str):
        from p3dx.fleet.daemon import Daemon

        d = Daemon(self.config(name))
        d.start()
        self.daemons[name] = d
        return d

    def cut(self, name: str, on: bool = True) -> None:
        self.daemons[name].bus.cut = on  # type: ignore[attr-defined]

    def cli(self, capsys, *args: str) -> tuple[int, str]:
        """``p3dx fleet --config <fleet file> ARGS`` in this process: (exit code, stdout)."""
        from p3dx.tools.cli import main

        capsys.readouterr()
        code = main(["fleet", "--config", str(self.fleet_file), *args])
        return code, capsys.readouterr().out

    def commands(self, name: str, after: float = 0.0) -> list[tuple[float, str, dict]]:
        i = self.names.index(name)
        return [c for c in list(self.world.commands[i]) if c[0] >= after]

    def close(self) -> None:
        for d in self.daemons.values():
            try:
                d.close()  # type: ignore[attr-defined]
            except Exception:  # noqa: BLE001 - closing everything regardless
                pass
        self.server.stop()
        self._thread.join(2.0)
        self.server.close()

    def __enter__(self) -> LoopbackFleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait(pred, timeout: float, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())
