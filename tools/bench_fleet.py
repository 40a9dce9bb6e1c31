"""``p3dx bench fleet``: the fleet bus in the loop, three daemons as processes.

Three emulated robots are served on TCP by this process (a `RecordingWorld` that keeps the
truth at every SIP and every command as the firmware received it); three ``p3dx daemon``
processes drive them, talking over Zenoh on loopback (explicit endpoints, no scouting); a
formation mission is started with ``p3dx fleet start``. The figures come from the followers'
MCAP logs (``/<robot>/fleet/cycle``):

* leader-state transport: the leader's publish to its arrival at the follower (same clock);
* leader state publish -> follower's controller: to the moment the follower's step read it
  (this includes waiting for the follower's own SIP, up to one cycle: the SIPs of two robots
  are not in phase);
* a follower's cycle, SIP in -> command out (the SIP read returned -> the command's write
  returned), with the leader's state from the bus, the alignment and the control step in it;
* the formation errors against the emulator's truth.

`FleetHarness` is also what the end-to-end tests use.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from p3dx import protocol as P
from p3dx.control import formation as F
from p3dx.control.mission import Mission, MissionController, load_mission, steady_mask
from p3dx.emulator import RobotSpec, Server, World
from p3dx.fleet.demo import free_ports
from p3dx.mission.runner import axle_start
from p3dx.params import builtin_params
from p3dx.paths import fixture
from p3dx.tools.bench_goals import Goal, goal_lines, goals_json

MISSION = "exp-line.yaml"


class RecordingWorld(World):
    """A `World` that records, per robot, the truth when each SIP goes out and every command
    as it arrives, on the wall clock (``time.time()``). Runs in the server's thread."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        n = len(self.firmwares)
        self.truth: list[list[tuple[float, tuple[float, ...]]]] = [[] for _ in range(n)]
        self.commands: list[list[tuple[float, str, dict[str, Any]]]] = [[] for _ in range(n)]
        self._decoders = [P.Decoder("client") for _ in range(n)]

    def advance_due(self, now: float) -> list[tuple[int, bytes]]:
        out = super().advance_due(now)
        if out:
            t = time.time()
            for i, _ in out:
                self.truth[i].append((t, self.firmwares[i].true_state()))
        return out

    def feed(self, i: int, data: bytes, now: float) -> bytes:
        t = time.time()
        for cmd in self._decoders[i].feed(data):
            self.commands[i].append((t, P.packet_name(cmd), P.packet_fields(cmd)))
        return super().feed(i, data, now)

    def truth_array(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        rows = list(self.truth[i])
        return (np.array([t for t, _ in rows]), np.array([s for _, s in rows]).reshape(-1, 5))


def desired_positions(mission: Mission, t: np.ndarray) -> np.ndarray:
    """(K, N, 2): every robot's desired offset-point position at mission times ``t``, from
    the reference (the leader's) and the formation relative to it (the followers')."""
    p = builtin_params("p3dx-sh")
    n = mission.n_robots
    ctl = MissionController(mission, np.tile(p.theta, (n, 1)), np.full(n, p.a_m),
                            np.full(n, 1.0), np.full(n, 1.0))
    return np.array([F.phi_inv(ctl.desired(float(tau))) for tau in t])


def truth_errors(mission: Mission, world: RecordingWorld, start_t: float,
                 window: tuple[float, float] | None = None) -> dict[str, Any]:
    """Largest |ex|, |ey| (mm) of each robot against the truth, sampled at its SIPs, over
    ``window`` (mission s; default the steady window of `mission_metrics`)."""
    out: dict[str, Any] = {}
    for i, spec in enumerate(mission.robots):
        t, s = world.truth_array(i)
        tau = t - start_t
        keep = (tau >= 0) & (tau < mission.duration_s)
        tau, s = tau[keep], s[keep]
        if window is None:
            mask = steady_mask(mission, tau, np.asarray(mission.reference.sample(tau).moving))
        else:
            mask = (tau >= window[0]) & (tau < window[1])
        if not mask.any():
            out[spec.name] = None
            continue
        xi_d = desired_positions(mission, tau[mask])[:, i, :]
        err = s[mask, :2] - xi_d
        out[spec.name] = {"ss_max_mm": float(np.max(np.abs(err)) * 1000),
                          "rms_mm": float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))) * 1000),
                          "samples": int(mask.sum())}
    return out


class _Proc:
    def __init__(self, name: str, argv: list[str], err_path: Path) -> None:
        self.name = name
        self.err_path = err_path
        self._err = open(err_path, "w")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._err, text=True)
        self.lines: list[str] = []
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if line.strip() == "ready":
                self.ready.set()

    def stderr(self) -> str:
        self._err.flush()
        return self.err_path.read_text()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._err.close()


class FleetHarness:
    """Emulated robots served here, one ``p3dx daemon`` process per robot, Zenoh on loopback.

    ``mission`` gives the robots and their start poses (the emulator places each robot there;
    each daemon's config holds that pose, so the odometry is in the fleet's frame across
    missions). Use as a context manager; `stop_daemons` sends SIGTERM and returns the exit
    codes.
    """

    def __init__(self, mission: Mission, workdir: str | os.PathLike[str], *,
                 fleet: str = "bench", log: bool = True) -> None:
        self.mission = mission
        self.dir = Path(workdir)
        self.fleet = fleet
        self.names = [r.name for r in mission.robots]
        a = builtin_params("p3dx-sh").a_m
        self.poses = [axle_start(r.start, a) for r in mission.robots]
        self.world = RecordingWorld([RobotSpec(name=n, pose=p)
                                     for n, p in zip(self.names, self.poses, strict=True)])
        self.server: Server | None = None
        self._thread: threading.Thread | None = None
        self.procs: dict[str, _Proc] = {}
        self.log = log
        self.endpoints: list[str] = []
        self.configs: dict[str, Path] = {}
        self.fleet_config = self.dir / "fleet.yaml"
        self._bus: Any = None

    # -- bring-up ---------------------------------------------------------------------------

    def start(self, timeout: float = 30.0) -> None:
        self.server = Server(self.world, tcp_base=0)
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self._thread.start()
        ports = free_ports(len(self.names))
        self.endpoints = [f"tcp/127.0.0.1:{p}" for p in ports]
        for i, (name, ep) in enumerate(zip(self.names, self.server.endpoints, strict=True)):
            assert ep.tcp is not None
            x, y, yaw = self.poses[i]
            cfg = {"fleet": self.fleet, "robot": name, "url": f"socket://127.0.0.1:{ep.tcp[1]}",
                   "pose": {"x_m": x, "y_m": y, "yaw_deg": math.degrees(yaw)},
                   "zenoh": {"listen": [self.endpoints[i]], "connect": self.endpoints[:i]}}
            if self.log:
                cfg["log"] = f"{name}.mcap"
            path = self.dir / f"{name}.yaml"
            path.write_text(yaml.safe_dump(cfg, sort_keys=False))
            self.configs[name] = path
        self.fleet_config.write_text(yaml.safe_dump(
            {"fleet": self.fleet, "robots": self.names, "zenoh": {"connect": self.endpoints}},
            sort_keys=False))
        for name in self.names:
            self.procs[name] = _Proc(name, [sys.executable, "-m", "p3dx", "daemon",
                                            str(self.configs[name])],
                                     self.dir / f"{name}.stderr")
        deadline = time.monotonic() + timeout
        for name, p in self.procs.items():
            while not p.ready.wait(0.1):
                if p.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"daemon {name} did not start: {p.stderr()[-2000:]}")

    def __enter__(self) -> FleetHarness:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- acting -----------------------------------------------------------------------------

    def cli(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        """``p3dx fleet --config <fleet.yaml> ARGS`` in a child process."""
        return subprocess.run([sys.executable, "-m", "p3dx", "fleet", "--config",
                               str(self.fleet_config), *args],
                              capture_output=True, text=True, timeout=timeout)

    def bus(self) -> Any:
        """A Zenoh session of this process on the fleet (connected to every daemon)."""
        if self._bus is None:
            from p3dx.fleet import Bus, BusConfig

            self._bus = Bus(self.fleet, BusConfig((), tuple(self.endpoints)))
        return self._bus

    def signal(self, name: str, sig: int) -> float:
        """Send ``sig`` to robot ``name``'s daemon; returns the wall time just before."""
        t = time.time()
        self.procs[name].proc.send_signal(sig)
        return t

    def restart(self, name: str, timeout: float = 30.0) -> float:
        """Run robot ``name``'s daemon again, with the same config, once the last one has
        exited (a test kills it first); its log and stderr go to new files (``-<n>``).
        Returns the wall time it said ready."""
        old = self.procs[name]
        old.proc.wait(timeout)
        old.close()
        n = sum(1 for p in self.dir.glob(f"{name}-*.stderr")) + 2
        argv = [sys.executable, "-m", "p3dx", "daemon", str(self.configs[name])]
        if self.log:
            argv += ["--log", str(self.dir / f"{name}-{n}.mcap")]
        p = _Proc(name, argv, self.dir / f"{name}-{n}.stderr")
        self.procs[name] = p
        deadline = time.monotonic() + timeout
        while not p.ready.wait(0.1):
            if p.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"daemon {name} did not start again: {p.stderr()[-2000:]}")
        return time.time()

    def stop_daemons(self, timeout: float = 10.0) -> dict[str, int | None]:
        for p in self.procs.values():
            if p.proc.poll() is None:
                p.proc.send_signal(signal.SIGTERM)
        codes: dict[str, int | None] = {}
        for name, p in self.procs.items():
            try:
                codes[name] = p.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                p.proc.kill()
                codes[name] = None
        return codes

    def close(self) -> None:
        if self._bus is not None:
            with contextlib.suppress(Exception):
                self._bus.close()
            self._bus = None
        for p in self.procs.values():
            if p.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.proc.send_signal(signal.SIGCONT)
                p.proc.kill()
                p.proc.wait(5)
            p.close()
        if self.server is not None:
            self.server.stop()
            if self._thread is not None:
                self._thread.join(2.0)
            self.server.close()
            self.server = None

    # -- results ----------------------------------------------------------------------------

    def log_path(self, name: str) -> Path:
        return self.dir / f"{name}.mcap"

    def records(self, name: str, topic: str | None = None) -> list[Any]:
        from p3dx.log import read

        return [r for r in read(self.log_path(name)) if topic is None or r.topic == topic]

    def commands(self, name: str, after: float = 0.0) -> list[tuple[float, str, dict[str, Any]]]:
        i = self.names.index(name)
        return [c for c in list(self.world.commands[i]) if c[0] >= after]


def mission_text(mission_path: Path, duration_s: float | None = None,
                 **changes: Any) -> str:
    """A mission file's YAML with its duration cut (and top-level fields replaced)."""
    data = yaml.safe_load(mission_path.read_text())
    if duration_s is not None:
        data["duration_s"] = min(float(duration_s), float(data["duration_s"]))
    data.update(changes)
    return yaml.safe_dump(data, sort_keys=False)


def mission_start_time(records: Sequence[Any]) -> float | None:
    """The wall-clock start of the mission in a daemon's log (from its cycle records)."""
    for r in records:
        if r.topic == "/mission/formation" and r.data.get("t_s") is not None:
            return r.t - float(r.data["t_s"])
    return None


def _stats(values: Sequence[float], scale: float = 1000.0) -> dict[str, Any]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float) * scale
    if not len(v):
        return {"n": 0}
    return {"n": int(len(v)), "p50": float(np.percentile(v, 50)),
            "p99": float(np.percentile(v, 99)), "max": float(v.max())}


def follower_figures(records: Sequence[Any], robot: str) -> dict[str, Any]:
    cycles = [r.data for r in records if r.topic == f"/{robot}/fleet/cycle"]
    used = [c for c in cycles if c.get("leader")]
    seen: dict[float, float] = {}
    for c in used:
        seen[c["leader"]["t_pub"]] = c["leader"]["t_rx"] - c["leader"]["t_pub"]
    return {
        "transport_ms": _stats(list(seen.values())),
        "publish_to_controller_ms": _stats([c["t_use"] - c["leader"]["t_pub"] for c in used]),
        "alignment_horizon_ms": _stats([c["leader"]["age_s"] for c in used]),
        "sip_to_command_ms": _stats([c["sip_to_cmd_s"] for c in cycles]),
        "control_step_ms": _stats([c["step_s"] for c in cycles]),
        "cycles": len(cycles),
    }


def _fmt(s: dict[str, Any]) -> str:
    if not s.get("n"):
        return "-"
    return f"p50 {s['p50']:7.3f}  p99 {s['p99']:7.3f}  max {s['max']:7.3f}  (n {s['n']})"


def run(args: argparse.Namespace) -> int:
    import tempfile

    from p3dx.tools.extras import require

    require("zenoh", "fleet")
    duration = 10.0 if args.quick else 30.0
    path = fixture("missions", MISSION)
    mission = load_mission(path)
    mission = dataclasses.replace(mission, duration_s=duration)
    with tempfile.TemporaryDirectory(prefix="p3dx-bench-fleet-") as tmp:
        mpath = Path(tmp) / "mission.yaml"
        mpath.write_text(mission_text(path, duration))
        with FleetHarness(mission, tmp) as h:
            started = h.cli("start", str(mpath), "--in", "1.5", "--detach")
            if started.returncode != 0:
                print(started.stdout + started.stderr, file=sys.stderr)
                return 1
            time.sleep(1.5 + duration + 1.0)
            codes = h.stop_daemons()
            names = h.names
            recs = {n: h.records(n) for n in names}
            start_t = mission_start_time(recs[names[0]])
            window = None if duration >= 20 else (duration / 2, duration)
            errors = truth_errors(mission, h.world, start_t, window) if start_t else {}
    figures = {n: follower_figures(recs[n], n) for n in names[1:]}
    leader_cycles = [r.data for r in recs[names[0]] if r.topic == f"/{names[0]}/fleet/cycle"]
    result = {
        "mission": f"{mission.name} cut to {duration:g} s, {len(names)} daemons as processes, "
                   "Zenoh peers on loopback TCP",
        "followers": figures,
        "leader_sip_to_command_ms": _stats([c["sip_to_cmd_s"] for c in leader_cycles]),
        "formation_truth_error": errors,
        "exit_codes": codes,
    }
    if args.json:
        print(json.dumps(result | goals_json(goals(result))))
        return 0
    print(f"bench fleet: {result['mission']}")
    for n, f in figures.items():
        print(f"  follower {n} ({f['cycles']} cycles)")
        print(f"    leader state transport (publish -> arrival)   ms  {_fmt(f['transport_ms'])}")
        print(f"    leader state publish -> follower controller   ms  "
              f"{_fmt(f['publish_to_controller_ms'])}")
        print(f"    alignment horizon (own SIP - leader SIP)      ms  "
              f"{_fmt(f['alignment_horizon_ms'])}")
        print(f"    cycle: SIP in -> command out                  ms  "
              f"{_fmt(f['sip_to_command_ms'])}")
        print(f"    control step                                  ms  "
              f"{_fmt(f['control_step_ms'])}")
    print(f"  leader cycle: SIP in -> command out             ms  "
          f"{_fmt(result['leader_sip_to_command_ms'])}")
    for n, e in errors.items():
        if e:
            print(f"  {n}: formation error vs truth (steady) max {e['ss_max_mm']:.1f} mm, "
                  f"rms {e['rms_mm']:.1f} mm")
    print("\n".join(goal_lines(goals(result))))
    return 0


def goals(result: dict) -> list[Goal]:
    """Issue 6 asks for the figures, with no goal to meet."""
    return []
