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
    from p3dx.tools.daemon import Daemon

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
