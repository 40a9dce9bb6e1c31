"""The operator's side of the fleet, as `p3dx fleet` uses it: finding the fleet (its file,
its robots), :class:`Watcher` (every robot's latest state, events, acknowledgements), and the
commands, each sent until every robot it concerns acknowledged it or the timeout, and told:
who accepted, who rejected it and why, who did not answer (`stop_every_robot`,
`start_mission`, `change_formation`, `status`). Output goes to the watcher's ``out``."""

from __future__ import annotations

import math
import os
import socket
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from p3dx.errors import Failure
from p3dx.fleet.config import ConfigError
from p3dx.fleet.status import LiveTable, header, running, say_line, waiting_for, watch

#: where a fleet config is looked for when none is given
FLEET_ENV = "P3DX_FLEET"
DEFAULT_FLEET_FILE = "fleet.yaml"


class FleetFailure(Failure):
    """A command that could not be carried out (robots not seen, no mission running)."""


@dataclass(frozen=True)
class FleetTarget:
    """Where the fleet is: its name, how to join its bus, its robots (None: not listed)."""

    fleet: str
    bus: Any  # p3dx.fleet.BusConfig
    robots: tuple[str, ...] | None


def sender_name(bus: Any = None) -> str:
    """Who this CLI is in its messages: with security its certificate's name (the daemons
    obey only operators), else a name of this host and process."""
    if bus is not None and bus.config.security is not None:
        return str(bus.config.security.identity)
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())
    return f"cli-{host[:40]}-{os.getpid()}"


def config_path(config: str | None) -> Path | None:
    """The fleet config: ``config``, else $P3DX_FLEET, else ./fleet.yaml if there is one."""
    if config:
        return Path(config)
    env = os.environ.get(FLEET_ENV)
    if env:
        return Path(env)
    local = Path(DEFAULT_FLEET_FILE)
    return local if local.is_file() else None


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
        raise ConfigError(f"{path}: robots: expected a list of robot names, got {robots!r}")
    if sec_robots is not None and set(map(str, sec_robots)) != set(robots):
        raise ConfigError(f"{path}: robots: {', '.join(robots)} differ from security.robots "
                        f"({', '.join(map(str, sec_robots))})")
    return tuple(robots)


def find_fleet(config: str | None = None, fleet: str | None = None,
               connect: Sequence[str] = (), listen: Sequence[str] = (),
               scouting: bool = False) -> FleetTarget:
    """The fleet from its config (see `config_path`: a fleet file, or any daemon's config)
    and the options that override it; ConfigError naming what is wrong."""
    from p3dx.fleet import NAME_RE, BusConfig, parse_bus_config, parse_daemon_config
    from p3dx.fleet.config import with_security
    from p3dx.safe_yaml import load_file

    name = None
    bus = BusConfig()
    security, base = None, Path(".")
    robots: tuple[str, ...] | None = None
    path = config_path(config)
    if path is not None and not (fleet and connect):
        data, _ = load_file(path, ConfigError, "config")
        if isinstance(data, dict) and "robot" in data:
            d = parse_daemon_config(data, str(path), path.parent)
            name = d.fleet
            bus = BusConfig((), d.bus.listen + d.bus.connect, "peer", d.bus.multicast_scouting)
        else:
            if not isinstance(data, dict) or set(data) - {"fleet", "zenoh", "security",
                                                          "robots", "demo"}:
                raise ConfigError(f"{path}: expected a mapping with fleet, zenoh, robots "
                                  "and security (or a daemon config)")
            name = data.get("fleet")
            bus = parse_bus_config(data.get("zenoh"), str(path))
        security, base = data.get("security"), path.parent
        robots = _robot_list(data, path)
    name = fleet or name
    if not name:
        raise ConfigError(f"no fleet config: give --config FILE, set ${FLEET_ENV}, or have a "
                          f"./{DEFAULT_FLEET_FILE} (`p3dx fleet demo` writes one)")
    if not NAME_RE.fullmatch(name):
        raise ConfigError(f"--fleet {name!r}: expected letters, digits, _ and -")
    try:
        extra_connect = parse_bus_config({"connect": list(connect)}, "--connect").connect
        extra_listen = parse_bus_config({"listen": list(listen)}, "--listen").listen
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("--connect: zenoh.", "")
                          .replace("--listen: zenoh.", "")) from None
    # Checked on what is used in the end: a --connect off loopback needs security too.
    final = with_security(BusConfig(tuple(extra_listen or bus.listen),
                                    tuple(extra_connect or bus.connect
                                          or ("tcp/127.0.0.1:7447",)),
                                    "peer", scouting or bus.multicast_scouting),
                          security, str(config or "--connect"), base)
    return FleetTarget(name, final, robots)


def open_fleet(target: FleetTarget, action: str, out: Any = None) -> Watcher:
    """A bus on the fleet and a `Watcher` of it (close it with ``watcher.bus.close()``)."""
    from p3dx.fleet import Bus
    from p3dx.fleet.daemon import zenoh_error

    check_operator(target.bus, action)
    try:
        bus = Bus(target.fleet, target.bus)
    except Exception as exc:  # zenoh.ZError
        raise ConfigError(f"zenoh: {zenoh_error(exc)}") from None
    w = Watcher(bus, target.fleet, out)
    w.robots = target.robots
    return w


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
        #: each daemon's measured offsets of its peers' clocks (`p3dx.fleet.clock`)
        self.clocks: dict[str, dict[str, tuple[float, float]]] = {}
        bus.subscribe(f"p3dx/{fleet}/*/clock", self._on_clock)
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

    def _on_clock(self, payload: bytes, key: str, t_rx: float) -> None:
        from p3dx.fleet.clock import decode_clock

        try:
            msg = decode_clock(payload)
        except self.FL.MessageError:
            return
        if msg.sender == self.FL.robot_of_key(key):
            with self.changed:
                self.clocks[msg.sender] = dict(msg.offsets)
                self.changed.notify_all()

    def clock_lines(self) -> list[str]:
        """Each daemon's measured offsets of its peers' clocks, one line per daemon."""
        with self.lock:
            clocks = {n: dict(v) for n, v in self.clocks.items()}
        return [f"  clocks of {n}'s peers: " + (", ".join(
                    f"{p} {off:+.3f} s (±{unc * 1000:.0f} ms)"
                    for p, (off, unc) in sorted(peers.items())) or "not measured yet")
                for n, peers in sorted(clocks.items())]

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

    def print(self, line: str) -> None:
        """A line of the command's output, written whole (`p3dx.fleet.status.say_line`)."""
        say_line(self.out, line)

    def say(self, line: str) -> None:
        """An event line; the live table (if any) is redrawn below it."""
        live = self.live
        if live is not None:
            live.above(line)
        else:
            say_line(self.out, line)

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
        say_line(self.out, line)
        for r in rejected:
            say_line(self.out, f"{what}: rejected by {r}: {got[r][1]}")
        return 0 if robots and not missing and not rejected else 1

    def table(self, names: list[str] | None = None) -> str:
        with self.lock:
            states = dict(self.states)
            alive = set(self.alive)
        names = names or sorted(set(states) | alive)
        # Rows of 72 columns; a robot's error on a line of its own under its row (a
        # terminal's LiveTable wraps what is longer than its 79 columns).
        lines = [f"  {'robot':<8}{'mode':<12}{'k':>6}{'x m':>8}{'y m':>8}{'err mm':>8}"
                 f"{'u m/s':>8}{'w deg/s':>9}{'rej':>5}"]
        for name in names:
            s = states.get(name)
            if s is None:
                lines.append(f"  {name:<8}{'(alive)' if name in alive else '(not seen)':<12}")
                continue
            err = "-" if s.err_m is None else f"{s.err_m * 1000:.1f}"
            k = "-" if s.k is None else str(s.k)
            age = time.time() - s.t
            mode = s.mode if age < 1.0 else f"{s.mode}?{age:.0f}s"
            lines.append(f"  {name[:8]:<8}{mode[:11]:<12}{k[-6:]:>6}{s.state[0]:>8.2f}"
                         f"{s.state[1]:>8.2f}{err[:7]:>8}{s.state[3]:>8.3f}"
                         f"{math.degrees(s.state[4]):>9.1f}{s.rejected:>5}")
            if s.error:
                lines.append(f"  {'':<8}error: {s.error}")
        return "\n".join(lines)


def check_operator(bus_cfg: Any, action: str) -> None:
    """With security, only an operator's certificate commands: say so before the daemons
    ignore it."""
    sec = bus_cfg.security
    if action in ("start", "stop", "estop", "formation") and sec is not None \
            and not sec.is_operator:
        raise ConfigError(f"{action}: this certificate is {sec.identity!r}'s, not an operator's "
                        f"(security.operators: {', '.join(sec.operators)}): the fleet would "
                        "refuse it")


def stop_every_robot(w: Watcher, estop: bool, timeout: float) -> int:
    """Stop or e-stop: sent at once, then again every 0.1 s until every robot of the fleet's
    config (and any other seen) acknowledged it or ``timeout``; every robot that did not is
    named (exit 1). An e-stop carries a new id: the daemons latch it, and tell each other of
    it in their states (one that was away learns it from its peers before it drives)."""
    FL = w.FL
    sender = sender_name(w.bus)
    action = "estop" if estop else "stop"
    if estop:
        msg: Any = FL.EStopMsg(sender, time.time(), 1, "p3dx fleet estop",
                               FL.new_id(f"estop-{sender}"))
    else:
        msg = FL.StopMsg(sender, time.time(), 1, reason="p3dx fleet stop")
    listed = w.robots is not None
    robots = set(w.robots or ())
    if not listed:
        w.print(f"{action}: the fleet's robots are not listed in its config (robots: in the "
                f"fleet file): sent to those seen within {timeout:g} s")
    missing = w.send(msg, robots, timeout, also_seen=True, at_least=0.0 if listed else timeout)
    if not robots:  # an error, said as every command's are ("p3dx fleet: ...", stderr)
        raise FleetFailure(f"{action}: no robot of fleet {w.fleet} seen (sent anyway)")
    code = w.verdict(action, msg, robots, missing)
    if estop:
        w.print(f"estop: id {msg.id}, latched by every robot that got it (and learned by the "
                "others from their peers) until a start clears it")
    return code


def status(w: Watcher, once: bool, timeout: float) -> int:
    """Every robot's state: one table (``once``), else redrawn every 0.5 s until Ctrl-C."""
    if w.robots:  # every listed robot's state, for at most timeout
        w.wait_for(set(w.robots), timeout)
        w.wait_states(set(w.robots) & w.alive, timeout)
    w.settle(0.5)
    with w.lock:
        seen = set(w.alive) | set(w.states)
    if not seen:
        raise FleetFailure(f"status: no robot of fleet {w.fleet} seen on "
                           f"{', '.join(w.bus.config.connect) or '-'} (daemons running? "
                           "endpoints right?)")
    if once:
        w.print(w.table())
        # each daemon's clock message comes twice a second
        with w.changed:
            w.changed.wait_for(lambda: seen <= set(w.clocks), 1.0)
        for line in w.clock_lines():
            w.print(line)
        mid, robots = running(w)
        waiting = waiting_for(w, robots, mid) if mid else ""
        if waiting:
            w.print(f"mission {mid} waiting: {waiting}")
        return 0
    live = LiveTable(w.out)
    w.live = live
    while True:
        mid, robots = running(w)
        live.show(header(mid, waiting_for(w, robots, mid) if mid else "") + "\n" + w.table())
        time.sleep(0.5)


def _running_mission(w: Watcher, timeout: float) -> tuple[str, list[Any]]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with w.lock:
            states = [s for s in w.states.values() if s.mode in ("track", "posture")
                      and s.mission]
        if states:
            ids = {s.mission for s in states}
            if len(ids) > 1:
                raise FleetFailure(f"robots run different missions: {', '.join(sorted(ids))}")
            return ids.pop(), states
        time.sleep(0.05)
    raise FleetFailure("no robot is running a mission")


def change_formation(w: Watcher, shape_text: str, delay: float, blend: float,
                     timeout: float) -> int:
    """Change the running mission's formation to ``shape_text`` (a mission-file shape)
    ``delay`` s from now, blended over ``blend`` s; every robot on the mission must accept."""
    FL = w.FL
    from p3dx.safe_yaml import load

    shape = load(shape_text, "shape", ConfigError)
    if not isinstance(shape, dict):
        raise ConfigError("shape: expected a mapping such as {column: {spacing_m: 0.8}}")
    w.settle(0.5)  # every robot's latest state: all robots on the mission must answer
    mission_id, states = _running_mission(w, timeout)
    # Mission time now, from a running robot's sample counter and SIP time.
    s = states[0]
    t_now = (s.t_s or 0.0) + (time.time() - s.t_sip)
    t_s = round(t_now + delay, 3)
    msg = FL.FormationMsg(sender_name(w.bus), time.time(), 1, mission_id, t_s, shape, blend)
    # Every robot on the mission must take it (all change together), not only those seen
    # driving at this instant.
    with w.lock:
        robots = {x.sender for x in w.states.values() if x.mission == mission_id} \
            | {x.sender for x in states}
    missing = w.send(msg, robots, timeout)
    return w.verdict(f"formation change at mission time {t_s:g} s", msg, robots, missing)


def load_start(mission: str, duration: float | None) -> tuple[Any, str, str]:
    """The mission (a file or a bundled mission's name), its YAML text (cut to ``duration``
    s if given) and its file's name; ConfigError/MissionError for bad input."""
    from p3dx.control.mission import load_mission
    from p3dx.fleet import mission_from_text
    from p3dx.paths import mission_file
    from p3dx.safe_yaml import load

    path = mission_file(mission)
    loaded = load_mission(path)
    text = path.read_text()
    if duration is not None:
        if not duration > 0:
            raise ConfigError(f"--duration: expected seconds > 0, got {duration}")
        data = load(text, str(path), ConfigError)
        data["duration_s"] = min(float(duration), loaded.duration_s)
        text = yaml.safe_dump(data, sort_keys=False)
        loaded = mission_from_text(text, str(path))
    return loaded, text, path.name


def start_mission(w: Watcher, mission: Any, text: str, source: str, *, delay: float,
                  timeout: float, force: bool = False, detach: bool = False) -> int:
    """Send the start of ``mission`` (its YAML ``text``) to start ``delay`` s from now, to
    every robot of it, until each answered; stop it on the others if any did not accept;
    then (unless ``detach``) watch it until it ends. Names the e-stops it clears."""
    FL = w.FL
    if not 0.2 <= delay <= 60:
        raise ConfigError(f"--in: expected 0.2 to 60 seconds, got {delay}")
    names = [r.name for r in mission.robots]
    sender = sender_name(w.bus)
    missing = w.wait_for(set(names), timeout)
    if missing and not force:
        raise FleetFailure(f"robot(s) {', '.join(sorted(missing))} of the mission are not "
                           f"seen on fleet {w.fleet} (daemons running? endpoints right?); "
                           "--force starts anyway")
    w.settle(min(1.0, timeout))  # the robots' states: the e-stops they carry
    clears = _estops_seen(w)
    start_t = time.time() + delay
    mission_id = f"{mission.name}-{int(start_t * 1000) % 10**9}"
    msg = FL.StartMsg(sender, time.time(), 1, mission_id, start_t, text, source, clears)
    robots = set(names) - missing
    silent = w.send(msg, robots, timeout)
    w.print(f"mission {mission_id} ({mission.name}, {mission.duration_s:g} s, robots "
            f"{', '.join(names)}) starts at {time.strftime('%H:%M:%S', time.localtime(start_t))}")
    # force: the robots not seen are left out knowingly; every other must accept.
    code = w.verdict("start", msg, robots if force else set(names),
                     silent if force else silent | missing)
    if code != 0:
        # Some robot will not run it: nobody should (a formation with a hole).
        stop = FL.StopMsg(sender, time.time(), 2, mission_id, "not every robot accepted")
        w.send(stop, robots, 1.0)
        w.print(f"  mission {mission_id} stopped: not every robot accepted it")
        return code
    if detach:
        return 0
    try:
        return watch(w, names, start_t + mission.duration_s + 5.0, mission_id, mission)
    except KeyboardInterrupt:
        stop = FL.StopMsg(sender, time.time(), 2, mission_id, "Ctrl-C in p3dx fleet start")
        w.send(stop, set(names), 1.0)
        w.print("  stopped (Ctrl-C)")
        return 130


def _estops_seen(w: Watcher) -> tuple[str, ...]:
    """The e-stops the robots' states carry (the latest each knows): a start names them to
    clear them (a latched daemon starts nothing else); said when one is latched."""
    with w.lock:
        states = list(w.states.values())
    ids = sorted({s.estop for s in states if s.estop})[-16:]
    latched = sorted(s.sender for s in states if s.mode == "estop")
    if latched:
        w.print(f"start: clears the e-stop latched on {', '.join(latched)}")
    return tuple(ids)


#: how long a command waits for its Zenoh session to close before it exits anyway
CLOSE_WAIT_S = 0.5


def close_bus(bus: Any, wait_s: float = CLOSE_WAIT_S) -> None:
    """Close the session, waiting at most ``wait_s``: Zenoh's close waits for every link it
    is still opening, and one to an address that does not answer holds it for the link's
    open timeout (10 s) after the command's work is done (issue 18, item 7). Everything the
    command sent went out before; the process exits and the links go with it."""
    import threading

    closing = threading.Thread(target=bus.close, name="p3dx-fleet-close", daemon=True)
    closing.start()
    closing.join(wait_s)
