"""``p3dx emulate``: serve emulated Pioneer 3-DX robots on TCP ports and pseudo-terminals.

Prints one line per robot with its endpoints, then ``ready``, and serves until SIGINT or
SIGTERM; on exit the pty links are removed. On stderr it says when a client connects to a robot
(opens a session) and leaves (closes it, or falls silent: the watchdog stops the robot).
Serving is always in real time (``--realtime`` is accepted for symmetry with ``p3dx run``;
lock-step worlds are a library API, `p3dx.emulator.World`).

Ptys carry the bytes at the baud in force, ten bits a byte, both ways (``--no-pacing``: all at
once); TCP links are unpaced unless ``--pace BAUD``. ``--usb-latency-ms`` adds a USB serial
adapter's latency timer to every robot. ``--loop-stats FILE`` writes, on exit, each client's
loop as the robots saw it: from a SIP's first byte on the wire to the last byte of the
client's answer, beside the physical floor (both wire times).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
from typing import Any

from p3dx.signals import on_signals
from p3dx.tools.cli import ToolError


def _pose(text: str) -> tuple[float, float, float]:
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected X_M,Y_M,YAW_DEG (e.g. 0,1.5,90), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    return x, y, math.radians(yaw)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=None, metavar="N",
                   help="number of robots (default 1, or as many as the world file has)")
    p.add_argument("--tcp", type=int, default=8101, metavar="BASEPORT",
                   help="TCP port of the first robot, next ports for the others "
                        "(default 8101 like MobileSim; 0 = free ports)")
    p.add_argument("--no-tcp", action="store_true", help="serve on ptys only")
    p.add_argument("--pty", metavar="LINKPREFIX", default=None,
                   help="also serve each robot on a pty with a symlink LINKPREFIX<index> "
                        "(or a pattern with {i} / {name})")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; 0.0.0.0 for all)")
    p.add_argument("--world", metavar="FILE", help="world YAML: robots, poses, faults, walls")
    p.add_argument("--pose", type=_pose, action="append", metavar="X,Y,YAW_DEG",
                   help="start pose of a robot (repeat once per robot, in order)")
    p.add_argument("--subtype", default="p3dx-sh", choices=("p3dx-sh", "p3dx"),
                   help="robot subtype reported in SYNC2 and CONFIG (default p3dx-sh)")
    p.add_argument("--name", default=None,
                   help="robot name in SYNC2 and CONFIG (default robot1, robot2, ...)")
    p.add_argument("--seed", type=int, default=0, help="seed for the fault and noise generators")
    p.add_argument("--pace", type=int, metavar="BAUD",
                   help="carry TCP links at this baud too (default: unpaced, like MobileSim)")
    p.add_argument("--no-pacing", action="store_true",
                   help="ptys deliver bytes at once instead of at the baud in force")
    p.add_argument("--usb-latency-ms", type=float, metavar="MS",
                   help="a USB serial adapter's latency timer on every robot, both directions "
                        "(FTDI: 16 by default, 1 with low_latency)")
    p.add_argument("--loop-stats", metavar="FILE.json",
                   help="on exit, write each client's SIP -> answer times as the robots saw them")
    p.add_argument("--realtime", action="store_true",
                   help="run on the wall clock (the only serving mode; accepted for symmetry)")


def _build_world(args: argparse.Namespace) -> Any:
    from dataclasses import replace

    from p3dx.emulator import World, WorldError, default_robots, load_world
    from p3dx.emulator.firmware import BAUDS

    try:
        if args.world:
            spec = load_world(args.world)
            robots = list(spec.robots)
            walls = spec.walls
            if args.robots is not None and args.robots != len(robots):
                raise ToolError(f"--robots {args.robots}: the world file {args.world} has "
                                f"{len(robots)} robots")
            if args.pose:
                if len(args.pose) != len(robots):
                    raise ToolError(f"--pose given {len(args.pose)} times for "
                                    f"{len(robots)} robots")
                robots = [replace(r, pose=pose) for r, pose in zip(robots, args.pose, strict=True)]
        else:
            n = 1 if args.robots is None else args.robots
            if n < 1:
                raise ToolError(f"--robots: expected at least 1, got {n}")
            if args.pose and len(args.pose) != n:
                raise ToolError(f"--pose given {len(args.pose)} times for {n} robots")
            robots = list(default_robots(n, args.pose, subtype=args.subtype))
            walls = ()
        if args.name:
            robots = [replace(r, name=args.name if len(robots) == 1 else f"{args.name}{i + 1}")
                      for i, r in enumerate(robots)]
        ms = getattr(args, "usb_latency_ms", None)
        if ms is not None:
            if not 0.0 <= ms <= 255.0:
                raise ToolError(f"--usb-latency-ms: expected a timer period in [0, 255] ms, "
                                f"got {ms:g}")
            robots = [replace(r, faults=replace(r.faults, usb_latency_ms=ms)) for r in robots]
        pace = getattr(args, "pace", None)
        if pace is not None and pace not in BAUDS:
            raise ToolError(f"--pace: expected one of {', '.join(map(str, BAUDS))}, got {pace}")
        return World(robots, walls=walls, seed=args.seed, pace_tcp=pace,
                     pacing=not getattr(args, "no_pacing", False))
    except WorldError as exc:
        raise ToolError(str(exc)) from None


class SessionWatcher:
    """Says on stderr when a client opens a session on a robot and when it leaves.

    The server thread owns the firmwares; this thread only reads their session state and
    watchdog flag every 50 ms (plain attribute reads), so serving is untouched. A client that
    vanishes without CLOSE (a killed program, a pulled cable) keeps its session open in the
    firmware, as on a robot: it shows as the 2 s watchdog stopping the robot.
    """

    def __init__(self, world: Any, out: Any = None, period_s: float = 0.05) -> None:
        self.world = world
        self.out = sys.stderr if out is None else out
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="p3dx-emulate-sessions",
                                        daemon=True)

    def __enter__(self) -> SessionWatcher:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def _say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def _run(self) -> None:
        fws = list(self.world.firmwares)
        opened = [fw.state == "open" for fw in fws]
        tripped = [bool(fw.watchdog_tripped) for fw in fws]
        while not self._stop.wait(self.period_s):
            for i, fw in enumerate(fws):
                now_open, now_tripped = fw.state == "open", bool(fw.watchdog_tripped)
                if now_open and not opened[i]:
                    self._say(f"{fw.name}: client connected (session open over {fw.link})")
                elif opened[i] and not now_open:
                    self._say(f"{fw.name}: client left (session closed)")
                elif now_open and now_tripped and not tripped[i]:
                    self._say(f"{fw.name}: client silent for {fw.params.watchdog_s:g} s: "
                              "watchdog stopped the robot (client gone?)")
                elif now_open and tripped[i] and not now_tripped:
                    self._say(f"{fw.name}: client commanding again")
                opened[i], tripped[i] = now_open, now_tripped


def run(args: argparse.Namespace) -> int:
    from p3dx.emulator import Server

    world = _build_world(args)
    tcp = None if args.no_tcp else args.tcp
    if tcp is None and args.pty is None:
        raise ToolError("--no-tcp needs --pty: the robots must be served somewhere")
    if tcp is not None and not 0 <= tcp <= 65535 - len(world) + 1:
        raise ToolError(f"--tcp: expected a port 0..{65536 - len(world)}, got {tcp}")
    try:
        server = Server(world, tcp_base=tcp, pty_prefix=args.pty, host=args.host)
    except OSError as exc:
        raise ToolError(str(exc)) from None
    try:
        with on_signals(lambda signum: server.stop()):
            for ep in server.endpoints:
                print(ep.describe())
            print("ready", flush=True)
            with SessionWatcher(world):
                server.serve_forever()
    finally:
        server.close()
    if getattr(args, "loop_stats", None):
        write_loop_stats(world, args.loop_stats)
    print("stopped", file=sys.stderr)
    return 0


def write_loop_stats(world: Any, path: str) -> None:
    robots = [{"name": name, "sip_start_s": [lt.t for lt in loops],
               "latency_s": [lt.latency_s for lt in loops],
               "floor_s": [lt.floor_s for lt in loops]}
              for name, loops in zip(world.names, world.loop_times, strict=True)]
    try:
        with open(path, "w", encoding="utf-8") as f:
            json.dump({"robots": robots}, f)
    except OSError as exc:
        raise ToolError(f"--loop-stats {path}: cannot write: {exc.strerror or exc}") from None
