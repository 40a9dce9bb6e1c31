"""A network of computers on this one: Linux network namespaces for the multi-host fleet tests.

Each `Host` is a network namespace with one interface, ``eth0``, on a bridge that lives in a
namespace of its own (the lab's switch), addresses 10.0.0.0/24: every lab is a closed world,
so parallel labs (xdist workers) may use the same addresses without meeting, and nothing of
the test's traffic touches this computer's own interfaces. What a real network does to a
fleet is made here by the kernel and a relay:

* loss: iptables' ``statistic --mode random --probability P`` DROP on a host's eth0, both ways;
* a partition: DROP of everything on a host's eth0 (and `heal` takes it back);
* delay: `Relay` (``tests/netns_relay.py``), a TCP relay in the host's namespace that holds
  each chunk a random time in [lo, hi] s before passing it on, in order; the daemon's own port
  is closed to the network (the relay reaches it over the host's loopback), so every byte to
  that daemon crosses the relay;
* a clock that is off: ``tests/netns_clock/sitecustomize.py`` shifts a program's wall clock
  (``time.time``) by a given offset, the monotonic clock left alone, as NTP leaves it
  (libfaketime, Debian's 0.9.10, breaks Python's ``time.sleep`` that way).

Every name of a lab (namespaces) carries a tag unique to the run and process; `Lab.close`
kills every process left in its namespaces and deletes them (their interfaces, routes and
iptables rules go with them), and a lab is always closed by the fixtures that make one, on
failure too. Needs root, ``ip`` (iproute2) and ``iptables``; `require_tools` installs the
Debian packages when they are missing (CI, as root).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

SUBNET = "10.0.0"
HERE = Path(__file__).resolve().parent
_PACKAGES = {"ip": "iproute2", "iptables": "iptables"}
_counter = itertools.count()
_install_lock = threading.Lock()


def _clock_env(offset_s: float) -> dict[str, str]:
    """The environment of a Python program whose wall clock is ``offset_s`` off
    (``tests/netns_clock/sitecustomize.py``)."""
    path = [str(HERE / "netns_clock"), *filter(None, [os.environ.get("PYTHONPATH")])]
    return {"PYTHONPATH": os.pathsep.join(path), "P3DX_TEST_CLOCK_OFFSET_S": repr(offset_s)}


class LabError(RuntimeError):
    """The lab could not be built (not root, a tool missing, a command that failed)."""


def require_tools() -> None:
    """Root, ip and iptables, installing the Debian packages of those missing
    (idempotent: apt-get does nothing for an installed package). A machine without them
    fails the tests that need them, saying why: they are never skipped."""
    if os.geteuid() != 0:
        raise LabError("the network-namespace tests need root (ip netns, iptables); CI runs "
                       "as root")
    with _install_lock:
        missing = [pkg for tool, pkg in _PACKAGES.items() if shutil.which(tool) is None]
        if missing:
            env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
            for argv in (["apt-get", "update", "-qq"],
                         ["apt-get", "install", "-y", "-qq", *sorted(set(missing))]):
                run = subprocess.run(argv, capture_output=True, text=True, env=env,
                                     timeout=600)
                if run.returncode != 0:
                    raise LabError(f"{' '.join(argv)}: {run.stderr[-500:]}")


def _run(argv: list[str], check: bool = True, timeout: float = 20.0) -> str:
    run = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    if check and run.returncode != 0:
        raise LabError(f"{' '.join(argv)}: {run.stderr.strip() or run.stdout.strip()}")
    return run.stdout


_LAB_NS = re.compile(r"p3lab-(\d+)-\d+-")


def sweep_stale() -> None:
    """Delete the namespaces of labs whose test process is gone (killed before its
    finalizers ran: SIGTERM, SIGKILL), and kill what still runs in them: a lab's names
    carry its process's id (`Lab.tag`)."""
    for line in _run(["ip", "netns", "list"], check=False).splitlines():
        ns = line.split()[0] if line.split() else ""
        m = _LAB_NS.match(ns)
        if m is None or Path(f"/proc/{int(m.group(1))}").exists():
            continue
        for pid in _run(["ip", "netns", "pids", ns], check=False).split():
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), signal.SIGKILL)
        _run(["ip", "netns", "del", ns], check=False)


@dataclass
class Proc:
    """A program running in a host's namespace, its own process group; output to a file."""

    name: str
    popen: subprocess.Popen[str]
    out_path: Path
    _out: IO[str]
    lines: list[str] = field(default_factory=list)
    ready: threading.Event = field(default_factory=threading.Event)

    def text(self) -> str:
        with contextlib.suppress(Exception):
            self._out.flush()
        return self.out_path.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, sig)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout``; the exit status (None if killed)."""
        if self.popen.poll() is None:
            self.signal(signal.SIGCONT)
            self.signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.popen.wait(5)
                return None
        with contextlib.suppress(Exception):
            self._out.close()
        return self.popen.returncode


@dataclass(frozen=True)
class Host:
    name: str
    ns: str
    address: str


class Lab:
    """Namespaces on a bridge (see the module doc). Use as a context manager."""

    def __init__(self, workdir: Path) -> None:
        require_tools()
        sweep_stale()
        self.dir = Path(workdir)
        self.tag = f"{os.getpid()}-{next(_counter)}"
        self.switch = f"p3lab-{self.tag}-switch"
        self.hosts: dict[str, Host] = {}
        self.procs: list[Proc] = []
        self._namespaces: list[str] = []
        self._add_ns(self.switch)
        _run(["ip", "-n", self.switch, "link", "add", "br0", "type", "bridge"])
        _run(["ip", "-n", self.switch, "link", "set", "br0", "up"])

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _add_ns(self, ns: str) -> None:
        _run(["ip", "netns", "add", ns])
        self._namespaces.append(ns)
        _run(["ip", "-n", ns, "link", "set", "lo", "up"])

    def add(self, name: str, last_octet: int) -> Host:
        """A computer ``name`` at 10.0.0.<last_octet> on the lab's bridge."""
        ns = f"p3lab-{self.tag}-{name}"
        self._add_ns(ns)
        port = f"p{name}"[:15]
        _run(["ip", "link", "add", "name", "eth0", "netns", ns, "type",
              "veth", "peer", "name", port, "netns", self.switch])
        address = f"{SUBNET}.{last_octet}"
        _run(["ip", "-n", ns, "addr", "add", f"{address}/24", "dev", "eth0"])
        _run(["ip", "-n", ns, "link", "set", "eth0", "up"])
        _run(["ip", "-n", self.switch, "link", "set", port, "master", "br0"])
        _run(["ip", "-n", self.switch, "link", "set", port, "up"])
        # The hooks the conditions go in: cleared by `heal` without touching other rules.
        for chain, hook, flag in (("P3IN", "INPUT", "-i"), ("P3OUT", "OUTPUT", "-o")):
            _run(["ip", "netns", "exec", ns, "iptables", "-N", chain])
            _run(["ip", "netns", "exec", ns, "iptables", "-A", hook, flag, "eth0", "-j", chain])
        host = Host(name, ns, address)
        self.hosts[name] = host
        return host

    # -- running programs -------------------------------------------------------------------

    def start(self, host: Host, argv: list[str], name: str, *, cwd: Path | None = None,
              env: dict[str, str] | None = None, clock_offset_s: float | None = None,
              ready_line: str | None = "ready") -> Proc:
        """``argv`` in ``host``'s namespace (``ip netns exec``), in a process group of its
        own; with ``clock_offset_s`` its wall clock is that far off (`_clock_env`)."""
        full_env = {**os.environ, **(env or {})}
        full_env.pop("PYTEST_XDIST_WORKER", None)
        if clock_offset_s is not None:
            full_env.update(_clock_env(clock_offset_s))
        out_path = self.dir / f"{name}.out"
        for i in itertools.count(2):  # a program started again keeps the last one's output
            if not out_path.exists():
                break
            out_path = self.dir / f"{name}-{i}.out"
        out = open(out_path, "w")  # noqa: SIM115 - closed by Proc.stop
        popen = subprocess.Popen(["ip", "netns", "exec", host.ns, *argv], cwd=cwd or self.dir,
                                 env=full_env, stdout=subprocess.PIPE, stderr=out, text=True,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
        proc = Proc(name, popen, out_path, out)
        self.procs.append(proc)

        def read() -> None:
            assert popen.stdout is not None
            for line in popen.stdout:
                proc.lines.append(line.rstrip("\n"))
                out.write(line)
                if ready_line is not None and line.strip() == ready_line:
                    proc.ready.set()

        threading.Thread(target=read, daemon=True).start()
        return proc

    def wait_ready(self, procs: list[Proc], timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        for p in procs:
            while not p.ready.wait(0.1):
                if p.popen.poll() is not None or time.monotonic() > deadline:
                    raise LabError(f"{p.name} did not start: {p.text()[-3000:]}")

    def run(self, host: Host, argv: list[str], *, timeout: float = 120.0,
            cwd: Path | None = None, env: dict[str, str] | None = None,
            clock_offset_s: float | None = None) -> subprocess.CompletedProcess[str]:
        """``argv`` in ``host``'s namespace to its end (stdout and stderr kept)."""
        full_env = {**os.environ, **(env or {})}
        if clock_offset_s is not None:
            full_env.update(_clock_env(clock_offset_s))
        return subprocess.run(["ip", "netns", "exec", host.ns, *argv], cwd=cwd or self.dir,
                              env=full_env, capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)

    def p3dx(self, host: Host, *args: str, **kw: Any) -> subprocess.CompletedProcess[str]:
        return self.run(host, [sys.executable, "-m", "p3dx", *args], **kw)

    # -- what the network does --------------------------------------------------------------

    def iptables(self, host: Host, *rule: str) -> None:
        _run(["ip", "netns", "exec", host.ns, "iptables", *rule])

    def loss(self, host: Host, probability: float) -> None:
        """Drop each packet in or out of ``host``'s eth0 with ``probability``."""
        for chain in ("P3IN", "P3OUT"):
            self.iptables(host, "-A", chain, "-m", "statistic", "--mode", "random",
                          "--probability", f"{probability:g}", "-j", "DROP")

    def cut(self, host: Host) -> float:
        """Partition ``host`` from the network (both ways); the wall time just after."""
        for chain in ("P3IN", "P3OUT"):
            self.iptables(host, "-A", chain, "-j", "DROP")
        return time.time()

    def heal(self, host: Host) -> float:
        """Take back every condition on ``host`` (loss, cut); the wall time just after."""
        for chain in ("P3IN", "P3OUT"):
            self.iptables(host, "-F", chain)
        return time.time()

    def close_port(self, host: Host, port: int) -> None:
        """Nobody on the network reaches ``host``'s TCP ``port`` (its loopback still does)."""
        self.iptables(host, "-A", "INPUT", "-i", "eth0", "-p", "tcp", "--dport", str(port),
                      "-j", "DROP")

    def no_outgoing(self, host: Host, port: int) -> None:
        """``host`` opens no connection to ``port`` on another computer (it is reached)."""
        self.iptables(host, "-A", "OUTPUT", "-o", "eth0", "-p", "tcp", "--syn", "--dport",
                      str(port), "-j", "DROP")

    # -- the end ----------------------------------------------------------------------------

    def close(self) -> None:
        for p in reversed(self.procs):
            with contextlib.suppress(Exception):
                p.stop(timeout=5.0)
        for ns in reversed(self._namespaces):
            # Anything still running in it (a child a program left): ours, killed by pid.
            pids = _run(["ip", "netns", "pids", ns], check=False).split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            _run(["ip", "netns", "del", ns], check=False)
        self._namespaces.clear()


class Relay:
    """A delaying TCP relay in a host's namespace (``tests/netns_relay.py``): it listens on
    ``listen_port`` of the host's address and passes each connection on to ``to_port`` of
    the same address, each chunk held ``set_delay(lo, hi)`` s (0 at first)."""

    def __init__(self, lab: Lab, host: Host, listen_port: int, to_port: int) -> None:
        self.control = lab.dir / f"relay-{host.name}.delay"
        self.control.write_text("0 0\n")
        self.proc = lab.start(host, [sys.executable, str(HERE / "netns_relay.py"),
                                     f"{host.address}:{listen_port}",
                                     f"{host.address}:{to_port}", str(self.control)],
                              f"relay-{host.name}")

    def set_delay(self, lo: float, hi: float | None = None) -> None:
        tmp = self.control.with_suffix(".tmp")
        tmp.write_text(f"{lo} {lo if hi is None else hi}\n")
        tmp.replace(self.control)
        time.sleep(0.3)  # the relay reads it every 0.1 s


# ---------------------------------------------------------------------------------------------
# A fleet on the lab: three robot computers and an operator's


ROBOT_PORT = 8101  # each robot's emulated serial line, on its own computer's loopback
ZENOH_PORT = 7447  # each daemon's own Zenoh port (closed to the network: see Relay)
RELAY_PORT = 7446  # where the network reaches each daemon, through its relay
OPERATOR = "alice"


@dataclass
class Truth:
    """What one robot's firmware lived (``tests/netns_robot.py``), on the real clock."""

    t: Any  # (K,) wall s
    s: Any  # (K, 5) axle x, y, yaw, v, w
    commands: list[tuple[float, str]]

    def speed_max(self, t0: float, t1: float = float("inf")) -> float:
        import numpy as np

        mask = (self.t >= t0) & (self.t <= t1)
        return float(np.max(np.abs(self.s[mask, 3]))) if mask.any() else 0.0

    def first(self, command: str, after: float = 0.0) -> float | None:
        return next((t for t, c in self.commands if c == command and t >= after), None)

    def last_moving(self, threshold: float = 0.02) -> float | None:
        import numpy as np

        moving = np.abs(self.s[:, 3]) > threshold
        return float(self.t[moving][-1]) if moving.any() else None


class Fleet:
    """Robots r1..rN, each on its own computer (namespace 10.0.0.1N) with its emulated robot
    and its daemon behind a `Relay`, and the operator's computer (10.0.0.10) with the fleet
    file; Zenoh over mutual TLS on those addresses, certificates by ``p3dx fleet keys``.

    Links: every robot's daemon is reached through its relay only, and each pair of
    computers has one link, opened by the later robot (or the operator) towards the earlier
    one (the one it connects to delays it): r2 -> r1, r1 -> r3, r2 -> r3, operator -> each.
    So with r1 and r3 delayed, every link that touches them is delayed once.
    """

    CONNECTS = {"r1": ("r3",), "r2": ("r1", "r3"), "r3": ()}

    def __init__(self, lab: Lab, mission: Any, *, fleet: str = "lab",
                 clock_offsets: dict[str, float] | None = None,
                 names: dict[str, str] | None = None, log: bool = False) -> None:
        import yaml

        from p3dx.mission.runner import axle_start
        from p3dx.params import builtin_params

        self.lab = lab
        self.mission = mission
        self.fleet = fleet
        self.names = [r.name for r in mission.robots]
        self.operator = lab.add("operator", 10)
        self.hosts = {n: lab.add(n, 11 + i) for i, n in enumerate(self.names)}
        keys = lab.dir / "keys"
        hosts = [f"--host={n}={h.address}" for n, h in self.hosts.items()]
        made = lab.p3dx(self.operator, "fleet", "keys", str(keys), "--robots", *self.names,
                        "--operators", OPERATOR, *hosts, "--fleet", fleet)
        if made.returncode != 0:
            raise LabError(f"p3dx fleet keys: {made.stderr}")
        a = builtin_params("p3dx-sh").a_m
        self.configs: dict[str, Path] = {}
        self.truth_files: dict[str, Path] = {}
        self.robots: dict[str, Proc] = {}
        self.relays: dict[str, Relay] = {}
        self.daemons: dict[str, Proc] = {}
        self.clock_offsets = dict(clock_offsets or {})
        self.log = log

        def security(name: str) -> dict[str, Any]:
            return {"ca": str(keys / "ca.pem"), "certificate": str(keys / f"{name}.pem"),
                    "private_key": str(keys / f"{name}.key"), "robots": list(self.names),
                    "operators": [OPERATOR]}

        for spec in mission.robots:
            n, host = spec.name, self.hosts[spec.name]
            x, y, yaw = axle_start(spec.start, a)
            self.truth_files[n] = lab.dir / f"truth-{n}.jsonl"
            self.robots[n] = lab.start(host, [sys.executable, str(HERE / "netns_robot.py"),
                                              str(ROBOT_PORT), f"{x},{y},{math.degrees(yaw)}",
                                              str(self.truth_files[n])], f"robot-{n}")
            self.relays[n] = Relay(lab, host, RELAY_PORT, ZENOH_PORT)
            lab.close_port(host, ZENOH_PORT)
            lab.no_outgoing(host, ZENOH_PORT)
            cfg = {"fleet": fleet, "robot": (names or {}).get(n, n),
                   "url": f"socket://127.0.0.1:{ROBOT_PORT}",
                   "pose": {"x_m": x, "y_m": y, "yaw_deg": math.degrees(yaw)},
                   "zenoh": {"listen": [f"tls/{host.address}:{ZENOH_PORT}"],
                             "connect": [f"tls/{self.hosts[m].address}:{RELAY_PORT}"
                                         for m in self.CONNECTS.get(n, ()) if m in self.hosts]},
                   "security": security(n)}
            if log:
                cfg["log"] = f"{n}.mcap"
            self.configs[n] = lab.dir / f"{n}.yaml"
            self.configs[n].write_text(yaml.safe_dump(cfg, sort_keys=False))
        self.fleet_file = lab.dir / "fleet.yaml"
        self.fleet_file.write_text(yaml.safe_dump({
            "fleet": fleet,
            "zenoh": {"connect": [f"tls/{h.address}:{RELAY_PORT}" for h in self.hosts.values()]},
            "security": security(OPERATOR)}, sort_keys=False))
        lab.wait_ready([*self.robots.values(), *(r.proc for r in self.relays.values())])

    def start_daemons(self, *extra: str, robots: list[str] | None = None) -> None:
        """Each robot's daemon, its config's pose where its robot stands now (a daemon
        started again starts its odometry there)."""
        import yaml

        for n in robots or self.names:
            truth = self.truth(n)
            if len(truth.t):
                cfg = yaml.safe_load(self.configs[n].read_text())
                x, y, yaw = (float(v) for v in truth.s[-1, :3])
                cfg["pose"] = {"x_m": x, "y_m": y, "yaw_deg": math.degrees(yaw)}
                self.configs[n].write_text(yaml.safe_dump(cfg, sort_keys=False))
            self.daemons[n] = self.lab.start(
                self.hosts[n], [sys.executable, "-m", "p3dx", "daemon", str(self.configs[n]),
                                *extra], f"daemon-{n}",
                clock_offset_s=self.clock_offsets.get(n))
        self.lab.wait_ready([self.daemons[n] for n in robots or self.names])

    def cli(self, *args: str, timeout: float = 120.0,
            clock_offset_s: float | None = None) -> subprocess.CompletedProcess[str]:
        """``p3dx fleet --config fleet.yaml ARGS`` on the operator's computer."""
        return self.lab.p3dx(self.operator, "fleet", "--config", str(self.fleet_file), *args,
                             timeout=timeout, clock_offset_s=clock_offset_s)

    def cli_background(self, *args: str, name: str) -> Proc:
        return self.lab.start(self.operator, [sys.executable, "-m", "p3dx", "fleet", "--config",
                                              str(self.fleet_file), *args], name,
                              ready_line=None)

    def truth(self, robot: str) -> Truth:
        import json

        import numpy as np

        ts, ss, cmds = [], [], []
        path = self.truth_files[robot]
        text = path.read_text() if path.exists() else ""
        for line in text.splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue  # a line being written
            if "s" in row:
                ts.append(row["t"])
                ss.append(row["s"])
            else:
                cmds.append((row["t"], row["cmd"]))
        return Truth(np.array(ts), np.array(ss).reshape(-1, 5), cmds)

    def wait(self, pred: Any, timeout: float, step: float = 0.1) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            time.sleep(step)
        return bool(pred())

    def all_moving(self, since: float) -> bool:
        return all(self.truth(n).speed_max(since) > 0.05 for n in self.names)

    def clear(self) -> None:
        """Every host's conditions off and every relay's delay 0."""
        for n, h in self.hosts.items():
            self.lab.heal(h)
            self.relays[n].set_delay(0.0)
        self.lab.heal(self.operator)


# ---------------------------------------------------------------------------------------------
# What the tests do with a fleet (tests/test_netns_*.py)

#: a robot is still when its firmware's speed is below this (m/s)
STILL = 0.02
#: the offset point's distance ahead of the axle (the emulated P3-DX's)
A_M = 0.2
REPEAT = int(os.environ.get("P3DX_NETNS_REPEAT", "1"))


def reset(f: Fleet) -> None:
    """After a test: every condition taken back, every daemon still running, every robot
    e-stopped and still."""
    f.clear()
    for name, d in f.daemons.items():
        assert d.popen.poll() is None, f"daemon {name} exited: {d.text()[-2000:]}"
    f.cli("estop", "--timeout", "3")
    f.wait(lambda: all(still(f, n, 1.0) for n in f.names), 10.0)


def still(f: Fleet, robot: str, over_s: float) -> bool:
    tr = f.truth(robot)
    return len(tr.t) > 0 and tr.speed_max(time.time() - over_s) < STILL


def mission_here(f: Fleet, duration_s: float, name: str = "netns") -> Path:
    """exp-line's formation and law, from where the robots stand now: the leader's line
    starts at its offset point along its heading, each follower starts where it is."""
    import yaml

    from p3dx.paths import fixture

    data = yaml.safe_load(Path(fixture("missions", "exp-line.yaml")).read_text())
    starts = []
    for spec in f.mission.robots:
        x, y, yaw = f.truth(spec.name).s[-1, :3]
        starts.append({"name": spec.name, "start": {
            "x_m": round(float(x + A_M * math.cos(yaw)), 4),
            "y_m": round(float(y + A_M * math.sin(yaw)), 4),
            "yaw_deg": round(math.degrees(float(yaw)), 3)}})
    lead = starts[0]["start"]
    data.update(name=name, duration_s=duration_s, robots=starts)
    data["reference"] = {"start": {"x_m": lead["x_m"], "y_m": lead["y_m"],
                                   "heading_deg": lead["yaw_deg"]},
                         "segments": [{"line": {"speed_mps": 0.3, "duration_s": duration_s}}]}
    path = f.lab.dir / f"{name}-{time.monotonic_ns()}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def start_mission(f: Fleet, duration_s: float = 30.0, *extra: str) -> float:
    """A mission from where the robots stand, detached; once every robot drives."""
    # --timeout 5: under 5 % loss a robot's link may take a few seconds to come up (lost SYNs
    # and handshakes are re-sent after 1 s, then 3 s), and the start waits to see them all
    run = f.cli("start", str(mission_here(f, duration_s)), "--in", "1", "--detach",
                "--timeout", "5", *extra)
    t = time.time()
    assert run.returncode == 0, run.stdout + run.stderr
    assert f.wait(lambda: f.all_moving(t), 10.0), \
        {n: f.truth(n).speed_max(t) for n in f.names}
    return t


def estop_verdict(out: str) -> tuple[set[str], set[str]]:
    """Who `p3dx fleet estop` says accepted, and who it names as not reached."""
    accepted, missed = set(), set()
    for line in out.splitlines():
        m = re.match(r"estop: accepted by ([^;]*)(?:; no answer from (.*))?$", line.strip())
        if m:
            accepted = {r.strip() for r in m.group(1).split(",") if r.strip() != "nobody"}
            missed = {r.strip() for r in (m.group(2) or "").split(",") if r.strip()}
    return accepted, missed


def assert_estopped(f: Fleet, robots: list[str], t_sent: float, t_done: float) -> None:
    """Each robot's firmware got E_STOP between ``t_sent`` (the command started) and
    ``t_done`` (it returned, having heard each of them acknowledge), and stands still."""
    for n in robots:
        tr = f.truth(n)
        got = tr.first("E_STOP", t_sent)
        assert got is not None, f"{n}: no E_STOP reached its firmware"
        assert got <= t_done, f"{n}: E_STOP {got - t_done:.2f} s after its acknowledgement"
    assert f.wait(lambda: all(still(f, n, 0.5) for n in robots), 5.0), \
        {n: f.truth(n).speed_max(time.time() - 0.5) for n in robots}


def restart_with_clocks(f: Fleet, offsets: dict[str, float]) -> None:
    for d in f.daemons.values():
        d.stop()
    f.clock_offsets = dict(offsets)
    f.start_daemons()
    f.wait(lambda: f.cli("status", "--once").stdout.count("idle") >= len(f.names), 15.0)


