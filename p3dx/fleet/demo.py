"""A whole fleet on this computer, for trying `p3dx fleet` without robots: N emulated robots
served on free TCP ports, one daemon per robot (each its own robot link and Zenoh session,
on free loopback ports, no multicast), and the fleet file that lists them (``robots:``) and
how to reach them. ``p3dx fleet demo`` (tools/fleet_demo.py) runs it in a background process.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

FLEET = "demo"


def free_ports(n: int) -> list[int]:
    """``n`` TCP ports free on loopback now (bound and released; good enough for tests)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def serve(path: Path, out_dir: Path, n: int, done: threading.Event,
          echo: Callable[[str], None] = print) -> None:
    """Emulated robots r1..rN and their daemons until ``done`` is set; the fleet file is
    written at ``path`` (whole or not at all) once every daemon is up, daemon logs (one MCAP
    per robot) go to ``out_dir``. Each daemon stops its robot when it ends (stop, ENABLE 0,
    CLOSE)."""
    from p3dx import fleet as FL
    from p3dx.control.mission import load_mission
    from p3dx.emulator import RobotSpec, Server, World, default_robots
    from p3dx.fleet.daemon import Daemon
    from p3dx.mission.runner import axle_start
    from p3dx.params import builtin_params
    from p3dx.paths import fixture

    names = [f"r{i + 1}" for i in range(n)]
    # The robots stand where the bundled missions start them (r1..r3), others in a row.
    starts = {r.name: r.start for r in load_mission(fixture("missions", "exp-line.yaml")).robots}
    a = builtin_params("p3dx-sh").a_m
    specs = [RobotSpec(name=name, pose=axle_start(starts[name], a)) if name in starts
             else RobotSpec(name=name, pose=default_robots(n)[i].pose)
             for i, name in enumerate(names)]
    world = World(specs)
    server = Server(world, tcp_base=0)
    thread = threading.Thread(target=server.serve_forever, name="p3dx-demo-emulator",
                              daemon=True)
    thread.start()
    endpoints = [f"tcp/127.0.0.1:{p}" for p in free_ports(n)]
    daemons: list[Any] = []

    try:
        for i, name in enumerate(names):
            tcp = server.endpoints[i].tcp
            assert tcp is not None
            cfg = FL.parse_daemon_config({
                "fleet": FLEET, "robot": name, "url": f"socket://127.0.0.1:{tcp[1]}",
                "zenoh": {"listen": [endpoints[i]], "connect": endpoints[:i]}},
                f"demo {name}")
            daemons.append(Daemon(cfg, log_file=str(out_dir / f"{name}.mcap"), echo=echo))
            echo(f"{name}: emulated on TCP {tcp[1]}, daemon on {endpoints[i]}")
        # The robots' handshakes wait on the links: all at once (a daemon's own start is
        # sequential, as on a robot's computer).
        failed: list[BaseException] = []

        def start(d: Any) -> None:
            try:
                d.start()
            except BaseException as exc:  # noqa: BLE001 - reported below, in this thread
                failed.append(exc)

        starters = [threading.Thread(target=start, args=(d,)) for d in daemons]
        for t in starters:
            t.start()
        for t in starters:
            t.join()
        if failed:
            raise failed[0]
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(yaml.safe_dump({
            "fleet": FLEET, "robots": names, "zenoh": {"connect": endpoints},
            "demo": {"pid": os.getpid(), "ready": True, "robots": names, "zenoh": list(endpoints),
                     "robot_tcp": [server.endpoints[i].tcp[1] for i in range(n)],  # type: ignore[index]
                     "logs": str(out_dir)}}, sort_keys=False))
        tmp.replace(path)  # whole or not at all: the parent polls it
        echo("ready")
        while not done.wait(0.5):
            pass
    finally:
        for d in daemons:
            with contextlib.suppress(Exception):
                d.close()
        server.stop()
        thread.join(2.0)
        server.close()



