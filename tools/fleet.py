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
import math
import os
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from p3dx.tools.cli import ToolError, ToolFailure

#: the modes of a robot whose part of a mission is not over
_RUN_MODES = ("waiting", "track", "posture", "leader-lost")
#: where a fleet config is looked for when --config is not given
FLEET_ENV = "P3DX_FLEET"
DEFAULT_FLEET_FILE = "fleet.yaml"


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



def _sender(bus: Any = None) -> str:
    """Who this CLI is in its messages: with security its certificate's name (the daemons
    obey only operators), else a name of this host and process."""
    if bus is not None and bus.config.security is not None:
        return str(bus.config.security.identity)
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())
    return f"cli-{host[:40]}-{os.getpid()}"


def config_path(args: argparse.Namespace) -> Path | None:
    """The fleet config: --config, else $P3DX_FLEET, else ./fleet.yaml if there is one."""
    if args.config:
        return Path(args.config)
    env = os.environ.get(FLEET_ENV)
    if env:
        return Path(env)
    local = Path(DEFAULT_FLEET_FILE)
    return local if local.is_file() else None


def resolve(args: argparse.Namespace) -> tuple[str, Any]:
    """Fleet name and BusConfig from the fleet config (see `config_path`) and the options."""
    fleet, bus, _robots = resolve_fleet(args)
    return fleet, bus


def _robot_list(data: dict[str, Any], path: Path) -> tuple[str, ...] | None:
    """The fleet's robots as its file names them: ``robots:``, else ``security.robots``."""
    from p3dx.fleet import NAME_RE

    robots = data.get("robots")
    sec = data.get("security")
    sec_robots = sec.get("robots") if isinstance(sec, dict) else None
    if robots is None:
        robots = sec_robots
    if robots is None:
        return None
    if not isinstance(robots, list) or not robots \
            or not all(isinstance(r, str) and NAME_RE.fullmatch(r) for r in robots):
        raise ToolError(f"{path}: robots: expected a list of robot names, got {robots!r}")
    if sec_robots is not None and set(map(str, sec_robots)) != set(robots):
        raise ToolError(f"{path}: robots: {', '.join(robots)} differ from security.robots "
                        f"({', '.join(map(str, sec_robots))})")
    return tuple(robots)


def resolve_fleet(args: argparse.Namespace) -> tuple[str, Any, tuple[str, ...] | None]:
    """Fleet name, BusConfig and the fleet's robots (None: the config does not list them)
    from the fleet config (see `config_path`) and the options."""
    from p3dx.fleet import BusConfig, ConfigError, parse_bus_config, parse_daemon_config
    from p3dx.fleet.config import with_security

    fleet = None
    bus = BusConfig()
    security, base = None, Path(".")
    robots: tuple[str, ...] | None = None
    path = config_path(args)
    if path is not None and not (args.fleet and args.connect):
        from p3dx.safe_yaml import load_file

        data, _ = load_file(path, ToolError, "config")
        try:
            if isinstance(data, dict) and "robot" in data:
                d = parse_daemon_config(data, str(path), path.parent)
                fleet = d.fleet
                bus = BusConfig((), d.bus.listen + d.bus.connect, "peer",
                                d.bus.multicast_scouting)
            else:
                if not isinstance(data, dict) or set(data) - {"fleet", "zenoh", "security",
                                                              "robots", "demo"}:
                    raise ToolError(f"{path}: expected a mapping with fleet, zenoh, robots "
                                    "and security (or a daemon config)")
                fleet = data.get("fleet")
                bus = parse_bus_config(data.get("zenoh"), str(path))
            security, base = data.get("security"), path.parent
            robots = _robot_list(data, path)
        except ConfigError as exc:
            raise ToolError(str(exc)) from None
    fleet = args.fleet or fleet
    if not fleet:
        raise ToolError(f"no fleet config: give --config FILE, set ${FLEET_ENV}, or have a "
                        f"./{DEFAULT_FLEET_FILE} (`p3dx fleet demo` writes one)")
    from p3dx.fleet import NAME_RE

    if not NAME_RE.fullmatch(fleet):
        raise ToolError(f"--fleet {fleet!r}: expected letters, digits, _ and -")
    try:
        extra_connect = parse_bus_config({"connect": args.connect}, "--connect").connect
        extra_listen = parse_bus_config({"listen": args.listen}, "--listen").listen
    except ConfigError as exc:
        raise ToolError(str(exc).replace("--connect: zenoh.", "").replace("--listen: zenoh.",
                                                                          "")) from None
    connect = extra_connect or bus.connect or ("tcp/127.0.0.1:7447",)
    listen = extra_listen or bus.listen
    try:
        # Checked on what is used in the end: a --connect off loopback needs security too.
        return fleet, with_security(BusConfig(tuple(listen), tuple(connect), "peer",
                                              args.scouting or bus.multicast_scouting),
                                    security, str(args.config or "--connect"), base), robots
    except ConfigError as exc:
        raise ToolError(str(exc)) from None


class Watcher:
    """The fleet as seen from here: latest state per robot, events, acknowledgements."""

    def __init__(self, bus: Any, fleet: str, out: Any = None) -> None:
        from p3dx import fleet as FL

        self.FL = FL
        self.bus = bus
        self.fleet = fleet
        self.out = out if out is not None else sys.stdout  # the stdout of now, not of import
        self.states: dict[str, Any] = {}
        self.alive: set[str] = set()
        #: the fleet's robots as its config lists them (None: not listed)
        self.robots: tuple[str, ...] | None = None
        #: per control message (its ref), each robot's first answer: (level, text)
        self.answers: dict[str, dict[str, tuple[str, str]]] = {}
        self.events: list[tuple[str, str, str]] = []
        self.rejected = 0
        self.live: LiveTable | None = None
        #: (mission id, MissionTrace) of the mission being watched: its states are kept
        self.trace: tuple[str, Any] | None = None
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)
        bus.subscribe(f"p3dx/{fleet}/*/state", self._on_state)
        bus.subscribe(f"p3dx/{fleet}/*/event", self._on_event)
        bus.watch_alive("*", self._on_alive)

    def _decode(self, payload: bytes, key: str) -> Any:
        FL = self.FL
        try:
            msg = FL.decode(payload, FL.MAX_STATE_BYTES)
            if msg.sender != FL.robot_of_key(key):
                raise FL.MessageError("sender", f"{msg.sender} on {key}")
            return msg
        except FL.MessageError:
            with self.lock:
                self.rejected += 1
            return None

    def _on_state(self, payload: bytes, key: str, t_rx: float) -> None:
        msg = self._decode(payload, key)
        if isinstance(msg, self.FL.StateMsg):
            with self.changed:
                self.states[msg.sender] = msg
                if self.trace is not None and msg.mission == self.trace[0] \
                        and msg.mode in ("track", "posture"):
                    self.trace[1].add(msg.sender, msg.k, msg.t_s, msg.state, msg.cmd)
                self.changed.notify_all()

    def _on_event(self, payload: bytes, key: str, t_rx: float) -> None:
        msg = self._decode(payload, key)
        if not isinstance(msg, self.FL.EventMsg):
            return
        with self.changed:
            self.events.append((msg.sender, msg.level, msg.text))
            first = True
            if msg.ref:
                answered = self.answers.setdefault(msg.ref, {})
                first = msg.sender not in answered
                answered.setdefault(msg.sender, (msg.level, msg.text))
            self.changed.notify_all()
        if first:  # the re-sent copies of a message are answered again: say it once
            self.say(f"  [{msg.sender}] {msg.level}: {msg.text}")

    def say(self, line: str) -> None:
        """An event line; the live table (if any) is redrawn below it."""
        live = self.live
        if live is not None:
            live.above(line)
        else:
            print(line, file=self.out, flush=True)

    def _on_alive(self, robot: str, alive: bool) -> None:
        with self.changed:
            if alive:
                self.alive.add(robot)
            else:
                self.alive.discard(robot)
            self.changed.notify_all()
        if not alive:
            self.say(f"  [{robot}] gone (liveliness token dropped)")

    def wait_for(self, robots: set[str], timeout: float) -> set[str]:
        """Wait until every robot of ``robots`` is alive; returns those still missing."""
        end = time.monotonic() + timeout
        with self.changed:
            while not robots <= self.alive:
                left = end - time.monotonic()
                if left <= 0:
                    break
                self.changed.wait(left)
            return robots - self.alive

    def wait_states(self, robots: set[str], timeout: float) -> None:
        """Wait until a state of every robot of ``robots`` arrived (at most ``timeout`` s)."""
        with self.changed:
            self.changed.wait_for(lambda: robots <= set(self.states), timeout)

    def settle(self, wait: float) -> None:
        """Give the liveliness history and the first states up to ``wait`` s to arrive."""
        end = time.monotonic() + wait
        with self.changed:
            while time.monotonic() < end and not (self.alive and self.alive <= set(self.states)):
                self.changed.wait(max(0.0, end - time.monotonic()))

    def send(self, msg: Any, robots: set[str], timeout: float, *,
             also_seen: bool = False, at_least: float = 0.0) -> set[str]:
        """Publish ``msg`` every 0.1 s until each of ``robots`` acknowledged it, for at most
        ``timeout`` s; returns the silent ones. ``also_seen``: every robot seen meanwhile
        must acknowledge too (added to ``robots``), and the sending lasts ``at_least`` s
        (the liveliness of robots slow to be seen has that long to arrive)."""
        FL = self.FL
        ref = f"{msg.type}:{msg.sender}:{msg.seq}"
        payload = FL.encode(msg)
        start = time.monotonic()
        end = start + timeout

        def answered() -> set[str]:
            return set(self.answers.get(ref, {}))

        def targets() -> set[str]:
            if also_seen:
                robots.update(self.alive, self.states)
            return robots

        def over() -> bool:
            return targets() <= answered() and time.monotonic() - start >= at_least

        while True:
            self.bus.publish(FL.mission_key(self.fleet), payload)
            with self.changed:
                self.changed.wait_for(over, 0.1)
                missing = targets() - answered()
                if over() or time.monotonic() >= end:
                    return missing

    def verdict(self, what: str, msg: Any, robots: set[str], missing: set[str]) -> int:
        """Print who accepted ``msg``, who rejected it (with the reason) and who did not
        answer; 0 only if every robot of ``robots`` accepted."""
        ref = f"{msg.type}:{msg.sender}:{msg.seq}"
        with self.lock:
            got = dict(self.answers.get(ref, {}))
        accepted = sorted(r for r in robots if r in got and got[r][0] != "error")
        rejected = sorted(r for r in robots if r in got and got[r][0] == "error")
        line = f"{what}: accepted by {', '.join(accepted) or 'nobody'}"
        if missing:
            line += f"; no answer from {', '.join(sorted(missing))}"
        print(line, file=self.out, flush=True)
        for r in rejected:
            print(f"{what}: rejected by {r}: {got[r][1]}", file=self.out, flush=True)
        return 0 if robots and not missing and not rejected else 1

    def table(self, names: list[str] | None = None) -> str:
        with self.lock:
            states = dict(self.states)
            alive = set(self.alive)
        names = names or sorted(set(states) | alive)
        lines = [f"  {'robot':<8}{'mode':<12}{'k':>6}{'x m':>9}{'y m':>9}{'err mm':>9}"
                 f"{'u m/s':>8}{'w deg/s':>9}{'rej':>5}  error"]
        for name in names:
            s = states.get(name)
            if s is None:
                lines.append(f"  {name:<8}{'(alive)' if name in alive else '(not seen)':<12}")
                continue
            err = "-" if s.err_m is None else f"{s.err_m * 1000:.1f}"
            k = "-" if s.k is None else str(s.k)
            age = time.time() - s.t
            mode = s.mode if age < 1.0 else f"{s.mode}?{age:.0f}s"
            lines.append(f"  {name:<8}{mode:<12}{k:>6}{s.state[0]:>9.3f}{s.state[1]:>9.3f}"
                         f"{err:>9}{s.state[3]:>8.3f}{math.degrees(s.state[4]):>9.1f}"
                         f"{s.rejected:>5}  {s.error or ''}")
        return "\n".join(lines)


def _open(args: argparse.Namespace) -> tuple[Any, Watcher, str]:
    from p3dx.tools.extras import require

    require("zenoh", "fleet")
    from p3dx.fleet import Bus

    fleet, bus_cfg, robots = resolve_fleet(args)
    _operator(bus_cfg, args.action)
    try:
        bus = Bus(fleet, bus_cfg)
    except Exception as exc:  # zenoh.ZError
        raise ToolError(f"zenoh: {_zenoh_error(exc)}") from None
    w = Watcher(bus, fleet)
    w.robots = robots
    return bus, w, fleet


class LiveTable:
    """The status table: redrawn in place on a terminal (cursor up, clear), one plain block
    per update when stdout is not one (a pipe, a log). Event lines go above it."""

    def __init__(self, out: Any) -> None:
        self.out = out
        self.tty = bool(getattr(out, "isatty", lambda: False)())
        self.drawn = 0  # lines of the table on the screen now
        self._lock = threading.Lock()

    def show(self, text: str) -> None:
        with self._lock:
            if self.tty and self.drawn:
                self.out.write(f"\x1b[{self.drawn}F\x1b[J")
            self.out.write(text + "\n")
            self.out.flush()
            self.drawn = text.count("\n") + 1 if self.tty else 0

    def above(self, line: str) -> None:
        """A line printed above the table (which is drawn again at the next update)."""
        with self._lock:
            if self.tty and self.drawn:
                self.out.write(f"\x1b[{self.drawn}F\x1b[J")
                self.drawn = 0
            self.out.write(line + "\n")
            self.out.flush()


def _waiting_for(w: Watcher, names: list[str], mission_id: str | None) -> str:
    """What a mission waits for: robots not seen, gone, not on it (a daemon restarted
    during it never rejoins), waiting for their leader, or stopped on a fault."""
    with w.lock:
        states = {n: w.states.get(n) for n in names}
        alive = set(w.alive)
    on = [s for s in states.values() if s is not None and s.mission == mission_id]
    leader = next((s.robots[0] for s in on if s.robots), None)
    # Before every daemon installed the mission, a robot not on it yet is no news (a start
    # is refused 0.5 s late: past 1 s of mission time, one not on it never will be).
    under_way = any((s.t_s is not None and s.t_s > 1.0) or (s.k is not None and s.k >= 10)
                    for s in on)
    notes = []
    for n, st in states.items():
        who = f"leader {n}" if n == leader else n
        if n not in alive:
            notes.append(f"{who} {'not seen' if st is None else 'gone'} (daemon stopped or "
                         "unreachable)"
                         + (": its followers stop until it is back" if n == leader else ""))
        elif st is not None and mission_id and st.mission != mission_id and not under_way:
            notes.append(f"{who} not on mission {mission_id} yet")
        elif st is not None and mission_id and st.mission != mission_id:
            notes.append(f"{who} left mission {mission_id} (its daemon restarted? {st.mode}; "
                         + ("its followers stop; start a new mission)" if n == leader else
                            "the others go on without it)"))
        elif st is not None and st.mode == "leader-lost":
            notes.append(f"{n} waits for its leader")
        elif st is not None and st.mode in ("lost", "motors-off", "stalled", "estop"):
            notes.append(f"{who} {st.mode}")
    return "; ".join(notes)


def _running(w: Watcher) -> tuple[str | None, list[str]]:
    """The one mission robots run now (None: none, or several) and its robots."""
    with w.lock:
        running = {s.mission: s.robots for s in w.states.values()
                   if s.mission and s.mode in _RUN_MODES}
        seen = sorted(set(w.alive) | set(w.states))
    if len(running) != 1:
        return None, seen
    mid, robots = running.popitem()
    return mid, list(robots or seen)


def _header(mission_id: str | None, waiting: str) -> str:
    line = time.strftime("%H:%M:%S") + (f"  mission {mission_id}" if mission_id else "")
    return line + (f"  waiting: {waiting}" if waiting else "")


def _watch(w: Watcher, names: list[str], until: float, mission_id: str,
           mission: Any) -> int:
    """The live table until the mission is over, then the figures of `p3dx run`; exit code."""
    from p3dx.fleet.summary import MissionTrace

    trace = MissionTrace(mission, names)
    w.trace = (mission_id, trace)
    live = LiveTable(w.out)
    w.live = live
    started = False
    while time.time() < until:
        time.sleep(0.5)
        live.show(_header(mission_id, _waiting_for(w, names, mission_id)) + "\n"
                  + w.table(names))
        with w.lock:
            states = [w.states.get(n) for n in names]
        ours = [s for s in states if s is not None and s.mission == mission_id]
        if any(s.mode not in ("waiting", "idle") for s in ours):
            started = True
        # Over when no robot runs it any more: all done, or the others ended (a restarted
        # leader's followers stop for good; a robot not on it never joins it).
        if started and not any(s.mode in _RUN_MODES for s in ours):
            break
    w.live = None
    with w.lock:
        final = [w.states.get(n) for n in names]
        metrics = trace.metrics()
    if metrics is not None:
        from p3dx.mission.report import report_lines

        print("\n".join(report_lines(mission, metrics,
                                      f"fleet of {len(names)} daemons (their odometry)",
                                      {"wall_s": mission.duration_s})), file=w.out)
    bad = [n for n, s in zip(names, final, strict=True) if s is None or s.mode != "done"]
    if bad:
        why = _waiting_for(w, names, mission_id)
        print(f"  not done: {', '.join(bad)}" + (f" ({why})" if why else ""), file=w.out,
              flush=True)
        return 1
    print("  mission done", file=w.out, flush=True)
    return 0


def _operator(bus_cfg: Any, action: str) -> None:
    """With security, only an operator's certificate commands: say so before the daemons
    ignore it."""
    sec = bus_cfg.security
    if action in ("start", "stop", "estop", "formation") and sec is not None \
            and not sec.is_operator:
        raise ToolError(f"{action}: this certificate is {sec.identity!r}'s, not an operator's "
                        f"(security.operators: {', '.join(sec.operators)}): the fleet would "
                        "refuse it")


def _check_options(args: argparse.Namespace) -> None:
    """Options in the ranges the daemons accept, before anything is sent: out of them, every
    daemon would refuse the message as out of range, answer nothing and keep the error."""
    def within(name: str, value: float | None, lo: float, hi: float) -> None:
        if value is not None and not lo <= value <= hi:  # NaN fails too
            raise ToolError(f"{name}: expected {lo:g} to {hi:g} seconds, got {value}")

    within("--timeout", getattr(args, "timeout", None), 0.1, 600.0)
    if args.action == "formation":
        within("--in", args.delay, 0.2, 600.0)
        within("--blend", args.blend, 0.0, 600.0)  # the message's bound


def run(args: argparse.Namespace) -> int:
    if args.action == "keys":
        from p3dx.tools import fleet_keys

        return fleet_keys.run(args)
    _check_options(args)
    if args.action == "start":
        return _start(args)
    if args.action == "demo":
        from p3dx.tools import fleet_demo

        return fleet_demo.run(args)
    bus, w, fleet = _open(args)
    try:
        sender = _sender(bus)
        if args.action in ("stop", "estop"):
            return _stop_every_robot(args, w, sender)
        if args.action == "status":
            if w.robots:  # every listed robot's state, for at most --timeout
                w.wait_for(set(w.robots), args.timeout)
                w.wait_states(set(w.robots) & w.alive, args.timeout)
            w.settle(0.5)
            with w.lock:
                seen = set(w.alive) | set(w.states)
            if not seen:
                print(f"status: no robot of fleet {fleet} seen on "
                      f"{', '.join(w.bus.config.connect) or '-'} (daemons running? endpoints "
                      "right?)")
                return 1
            if args.once:
                print(w.table())
                mid, robots = _running(w)
                waiting = _waiting_for(w, robots, mid) if mid else ""
                if waiting:
                    print(f"mission {mid} waiting: {waiting}")
                return 0
            live = LiveTable(sys.stdout)
            w.live = live
            while True:
                mid, robots = _running(w)
                live.show(_header(mid, _waiting_for(w, robots, mid) if mid else "") + "\n"
                          + w.table())
                time.sleep(0.5)
        if args.action == "formation":
            return _formation(args, w, sender)
        raise ToolError(f"unknown action {args.action}")
    except KeyboardInterrupt:
        return 130
    finally:
        bus.close()


def _stop_every_robot(args: argparse.Namespace, w: Watcher, sender: str) -> int:
    """Stop or e-stop: sent at once, then again every 0.1 s until every robot of the fleet's
    config (and any other seen) acknowledged it or ``--timeout``; every robot that did not is
    named (exit 1). An e-stop carries a new id: the daemons latch it, and tell each other of
    it in their states (one that was away learns it from its peers before it drives)."""
    FL = w.FL
    if args.action == "estop":
        msg: Any = FL.EStopMsg(sender, time.time(), 1, "p3dx fleet estop",
                               FL.new_id(f"estop-{sender}"))
    else:
        msg = FL.StopMsg(sender, time.time(), 1, reason="p3dx fleet stop")
    listed = w.robots is not None
    robots = set(w.robots or ())
    if not listed:
        print(f"{args.action}: the fleet's robots are not listed in its config (robots: in "
              f"the fleet file): sent to those seen within {args.timeout:g} s", flush=True)
    missing = w.send(msg, robots, args.timeout, also_seen=True,
                     at_least=0.0 if listed else args.timeout)
    if not robots:
        print(f"{args.action}: no robot of fleet {w.fleet} seen (sent anyway)")
        return 1
    code = w.verdict(args.action, msg, robots, missing)
    if args.action == "estop":
        print(f"estop: id {msg.id}, latched by every robot that got it (and learned by the "
              "others from their peers) until a start clears it", flush=True)
    return code


def _running_mission(w: Watcher, timeout: float) -> tuple[str, list[Any]]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with w.lock:
            states = [s for s in w.states.values() if s.mode in ("track", "posture")
                      and s.mission]
        if states:
            ids = {s.mission for s in states}
            if len(ids) > 1:
                raise ToolFailure(f"robots run different missions: {', '.join(sorted(ids))}")
            return ids.pop(), states
        time.sleep(0.05)
    raise ToolFailure("no robot is running a mission")


def _formation(args: argparse.Namespace, w: Watcher, sender: str) -> int:
    FL = w.FL
    from p3dx.safe_yaml import load

    shape = load(args.shape, "shape", ToolError)
    if not isinstance(shape, dict):
        raise ToolError("shape: expected a mapping such as {column: {spacing_m: 0.8}}")
    w.settle(0.5)  # every robot's latest state: all robots on the mission must answer
    mission_id, states = _running_mission(w, args.timeout)
    # Mission time now, from a running robot's sample counter and SIP time.
    s = states[0]
    t_now = (s.t_s or 0.0) + (time.time() - s.t_sip)
    t_s = round(t_now + args.delay, 3)
    msg = FL.FormationMsg(sender, time.time(), 1, mission_id, t_s, shape, args.blend)
    # Every robot on the mission must take it (all change together), not only those seen
    # driving at this instant.
    with w.lock:
        robots = {x.sender for x in w.states.values() if x.mission == mission_id} \
            | {x.sender for x in states}
    missing = w.send(msg, robots, args.timeout)
    return w.verdict(f"formation change at mission time {t_s:g} s", msg, robots, missing)


def mission_path(name: str) -> Path:
    """A mission file, or the bundled mission of that name (as `p3dx run` takes them); neither:
    InputError with the closest bundled names."""
    from p3dx.paths import mission_file

    return mission_file(name)


def _start(args: argparse.Namespace) -> int:
    from p3dx.control.mission import MissionError, load_mission

    path = mission_path(args.mission)
    try:
        mission = load_mission(path)
        text = path.read_text()
    except MissionError as exc:
        raise ToolError(str(exc)) from None
    if args.duration is not None:
        if not args.duration > 0:
            raise ToolError(f"--duration: expected seconds > 0, got {args.duration}")
        from p3dx.safe_yaml import load

        data = load(text, str(path), ToolError)
        data["duration_s"] = min(float(args.duration), mission.duration_s)
        text = yaml.safe_dump(data, sort_keys=False)
        mission = load_mission_text(text, str(path))
    if not 0.2 <= args.delay <= 60:
        raise ToolError(f"--in: expected 0.2 to 60 seconds, got {args.delay}")
    names = [r.name for r in mission.robots]
    bus, w, fleet = _open(args)
    FL = w.FL
    try:
        missing = w.wait_for(set(names), args.timeout)
        if missing and not args.force:
            raise ToolFailure(f"robot(s) {', '.join(sorted(missing))} of the mission are not "
                            f"seen on fleet {fleet} (daemons running? endpoints right?); "
                            "--force starts anyway")
        w.settle(min(1.0, args.timeout))  # the robots' states: the e-stops they carry
        clears = _estops_seen(w)
        start_t = time.time() + args.delay
        mission_id = f"{mission.name}-{int(start_t * 1000) % 10**9}"
        msg = FL.StartMsg(_sender(bus), time.time(), 1, mission_id, start_t, text, path.name,
                          clears)
        robots = set(names) - missing
        silent = w.send(msg, robots, args.timeout)
        print(f"mission {mission_id} ({mission.name}, {mission.duration_s:g} s, robots "
              f"{', '.join(names)}) starts at {time.strftime('%H:%M:%S', time.localtime(start_t))}",
              flush=True)
        # --force: the robots not seen are left out knowingly; every other must accept.
        code = w.verdict("start", msg, robots if args.force else set(names),
                         silent if args.force else silent | missing)
        if code != 0:
            # Some robot will not run it: nobody should (a formation with a hole).
            stop = FL.StopMsg(_sender(bus), time.time(), 2, mission_id, "not every robot accepted")
            w.send(stop, robots, 1.0)
            print(f"  mission {mission_id} stopped: not every robot accepted it", flush=True)
            return code
        if args.detach:
            return 0
        try:
            return _watch(w, names, start_t + mission.duration_s + 5.0, mission_id, mission)
        except KeyboardInterrupt:
            stop = FL.StopMsg(_sender(bus), time.time(), 2, mission_id,
                              "Ctrl-C in p3dx fleet start")
            w.send(stop, set(names), 1.0)
            print("  stopped (Ctrl-C)")
            return 130
    finally:
        bus.close()


def _estops_seen(w: Watcher) -> tuple[str, ...]:
    """The e-stops the robots' states carry (the latest each knows): a start names them to
    clear them (a latched daemon starts nothing else); said when one is latched."""
    with w.lock:
        states = list(w.states.values())
    ids = sorted({s.estop for s in states if s.estop})[-16:]
    latched = sorted(s.sender for s in states if s.mode == "estop")
    if latched:
        print(f"start: clears the e-stop latched on {', '.join(latched)}", flush=True)
    return tuple(ids)


def load_mission_text(text: str, source: str) -> Any:
    from p3dx.control.mission import MissionError
    from p3dx.fleet import mission_from_text

    try:
        return mission_from_text(text, source)
    except MissionError as exc:
        raise ToolError(str(exc)) from None


def _zenoh_error(exc: BaseException) -> str:
    """Zenoh's message without the Rust source locations it appends."""
    return str(exc).split(" at /")[0].replace(": [", ": ").rstrip(".[ ") or type(exc).__name__
