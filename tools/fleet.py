"""``p3dx fleet``: start, stop or e-stop a mission on a fleet of daemons, and watch it.

    p3dx fleet demo                      # emulated robots + daemons on free ports, ./fleet.yaml
    p3dx fleet start exp-line            # a bundled mission name or a MISSION.yaml
    p3dx fleet status [--once]
    p3dx fleet formation "{column: {spacing_m: 0.8}}" --in 2
    p3dx fleet stop | estop
    p3dx fleet demo --stop

The fleet is found by ``--config FILE``, else ``$P3DX_FLEET``, else ``./fleet.yaml``: a fleet
file (``fleet`` and ``zenoh`` sections) or any daemon config (this program then connects to
that daemon's listen endpoints); ``--fleet`` and ``--connect`` override it. ``start`` sends the
mission YAML text itself with a start time slightly in the future (so that all daemons start
together), then shows every robot's state live until the mission ends and prints the per-robot
figures of ``p3dx run`` (Ctrl-C sends stop; ``--detach`` returns at once). Every control
message is re-sent until each robot it concerns answered (accepted, or rejected with the
reason), for at most ``--timeout`` s; the exit status is 0 only if all accepted.
"""

from __future__ import annotations

import argparse
from typing import Any

from p3dx.fleet.operator import DEFAULT_FLEET_FILE, FLEET_ENV
from p3dx.tools.cli import ToolError, ToolFailure


def _common(p: argparse.ArgumentParser, defaults: bool) -> None:
    """The options of every action; accepted before the action and after it."""

    def d(value: Any) -> Any:
        return value if defaults else argparse.SUPPRESS

    p.add_argument("--config", metavar="FILE", default=d(None),
                   help=f"fleet YAML (fleet, zenoh) or a daemon config to reach the fleet by "
                        f"(default ${FLEET_ENV}, else ./{DEFAULT_FLEET_FILE})")
    p.add_argument("--fleet", default=d(None), help="fleet name (overrides the config's)")
    p.add_argument("--connect", action="append", default=d([]), metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeat)")
    p.add_argument("--listen", action="append", default=d([]), metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (default none)")
    p.add_argument("--scouting", action="store_true", default=d(False),
                   help="multicast scouting on")
    p.add_argument("--timeout", type=float, default=d(2.0), metavar="S",
                   help="wait this long for the robots to be seen and to acknowledge")


def add_arguments(p: argparse.ArgumentParser) -> None:
    _common(p, True)
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    common = argparse.ArgumentParser(add_help=False)
    _common(common, False)
    s = sub.add_parser("start", help="send a mission and watch it", parents=[common])
    s.add_argument("mission", help="mission YAML, or the name of a bundled one (exp-line …)")
    s.add_argument("--in", dest="delay", type=float, default=2.0, metavar="S",
                   help="start the mission S seconds from now (default 2)")
    s.add_argument("--duration", type=float, metavar="S", help="cut the mission to S seconds")
    s.add_argument("--detach", action="store_true", help="send and return; do not watch")
    s.add_argument("--force", action="store_true",
                   help="start even if some of the mission's robots are not seen")
    sub.add_parser("stop", help="stop the mission (robots stop, motors stay on)",
                   parents=[common])
    sub.add_parser("estop", help="emergency stop every robot (E_STOP at the maximum "
                                 "deceleration)", parents=[common])
    st = sub.add_parser("status", help="show every robot's state and events live",
                        parents=[common])
    st.add_argument("--once", action="store_true", help="print one table and return")
    f = sub.add_parser("formation", help="change the formation of the running mission",
                       parents=[common])
    f.add_argument("shape", help="a mission-file shape, e.g. \"{column: {spacing_m: 0.8}}\"")
    f.add_argument("--in", dest="delay", type=float, default=1.0, metavar="S",
                   help="change S seconds from now (default 1)")
    f.add_argument("--blend", type=float, default=4.0, metavar="S",
                   help="blend to the new shape over S seconds (default 4)")
    from p3dx.tools import fleet_keys

    fleet_keys.add_arguments(sub.add_parser(
        "keys", help="make a fleet CA and a certificate per robot and operator",
        parents=[common]))
    from p3dx.tools import fleet_demo

    dm = sub.add_parser("demo", help="emulated robots and their daemons on free ports, in the "
                                     "background; writes ./fleet.yaml", parents=[common])
    fleet_demo.add_arguments(dm)


def _check_options(args: argparse.Namespace) -> None:
    """Options in the ranges the daemons accept, before anything is sent: out of them, every
    daemon would refuse the message as out of range, answer nothing and keep the error."""
    def within(name: str, value: float | None, lo: float, hi: float) -> None:
        if value is not None and not lo <= value <= hi:  # NaN fails too
            raise ToolError(f"{name}: expected {lo:g} to {hi:g} seconds, got {value}")

    within("--timeout", getattr(args, "timeout", None), 0.1, 600.0)
    if args.action == "start":
        within("--in", args.delay, 0.2, 60.0)
    if args.action == "formation":
        within("--in", args.delay, 0.2, 600.0)
        within("--blend", args.blend, 0.0, 600.0)  # the message's bound


def run(args: argparse.Namespace) -> int:
    if args.action in ("keys", "demo"):
        from p3dx.tools import fleet_demo, fleet_keys

        return (fleet_keys if args.action == "keys" else fleet_demo).run(args)
    _check_options(args)
    from p3dx.tools.extras import require

    require("zenoh", "fleet")
    from p3dx.control.mission import MissionError
    from p3dx.fleet import ConfigError
    from p3dx.fleet import operator as op

    try:
        if args.action == "start":  # the mission first: a bad one is refused as such
            mission, text, source = op.load_start(args.mission, args.duration)
        target = op.find_fleet(args.config, args.fleet, args.connect, args.listen,
                               args.scouting)
        w = op.open_fleet(target, args.action)
    except (ConfigError, MissionError) as exc:
        raise ToolError(str(exc)) from None
    try:
        if args.action in ("stop", "estop"):
            return op.stop_every_robot(w, args.action == "estop", args.timeout)
        if args.action == "status":
            return op.status(w, args.once, args.timeout)
        if args.action == "formation":
            return op.change_formation(w, args.shape, args.delay, args.blend, args.timeout)
        return op.start_mission(w, mission, text, source, delay=args.delay,
                                timeout=args.timeout, force=args.force, detach=args.detach)
    except ConfigError as exc:
        raise ToolError(str(exc)) from None
    except op.FleetFailure as exc:
        raise ToolFailure(str(exc)) from None
    except KeyboardInterrupt:
        return 130
    finally:
        op.close_bus(w.bus)
