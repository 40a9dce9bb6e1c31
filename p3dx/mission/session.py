"""A mission run as ``p3dx run`` runs it: which robots (emulated in lock-step, emulated in
real time over pseudo-terminals, or real ones), their faults, the log, and the run itself.

`run_session(mission, setup)` opens the robots `setup` names, runs the mission's controller
on them (`p3dx.mission.runner.run_mission`) and closes everything, whatever happens:
robots stopped and closed, a real-time emulator stopped, the log closed.
"""

from __future__ import annotations

import dataclasses
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from p3dx.control.mission import Mission
from p3dx.driver.urls import UrlError, check_url, missing_device
from p3dx.errors import InputError, MissionFailure, RobotConnectionError
from p3dx.mission import runner as R
from p3dx.params import RobotParams, builtin_params

__all__ = [
    "ROBUST_THETA",
    "MissionLog",
    "RunSetup",
    "mission_faults",
    "mission_params",
    "placement",
    "robot_urls",
    "robust_faults",
    "run_session",
]

# The robustness preset of the missions issue: theta off by 20 % (a different pattern per
# robot), one sample of loop latency (half each way) and 5 mm/s noise on the wheel velocities.
ROBUST_THETA = ((1.2, 0.8, 1.2, 0.8, 1.2, 0.8), (0.8, 1.2, 0.8, 1.2, 0.8, 1.2),
                (1.2, 1.2, 0.8, 0.8, 1.2, 1.2), (0.8, 0.8, 1.2, 1.2, 0.8, 0.8))


def robust_faults(mission: Mission) -> list[Any]:
    from p3dx.emulator import Faults

    return [Faults(theta_scale=ROBUST_THETA[i % len(ROBUST_THETA)], latency_s=mission.t0_s / 2,
                   velocity_noise_mps=0.005) for i in range(mission.n_robots)]


def mission_faults(mission: Mission) -> list[Any]:
    """The mission file's own ``emulator`` section as per-robot faults."""
    from p3dx.emulator import Faults

    e = mission.emulator
    return [Faults(theta_scale=e.theta_scale[i] if e.theta_scale else 1.0,
                   latency_s=e.latency_cycles * mission.t0_s / 2,
                   velocity_noise_mps=e.velocity_noise_mps, slip=e.slip)
            for i in range(mission.n_robots)]


def mission_params(mission: Mission, params: RobotParams | None) -> list[RobotParams | None]:
    """Each robot's params: its own file (``robots[i].params``), else ``params`` (``--params``),
    else None (the built-in P3-DX's). A file that cannot be read is bad input naming the
    robot's field."""
    from p3dx.params import load_params

    out: list[RobotParams | None] = []
    for i, robot in enumerate(mission.robots):
        if robot.params is None:
            out.append(params)
            continue
        try:
            out.append(load_params(robot.params))
        except (OSError, ValueError) as exc:
            raise InputError(f"{mission.source}: robots[{i}].params: {exc}") from None
    return out


def robot_urls(mission: Mission, given: Sequence[str]) -> list[str]:
    """One URL per mission robot, leader first, from ``NAME=URL`` items and the mission's own
    ``url`` fields; every URL checked before the first robot is opened."""
    urls: dict[str, str] = {}
    names = [r.name for r in mission.robots]
    for item in given:
        name, sep, url = item.partition("=")
        if not sep or not url:
            raise InputError(f"--robot {item!r}: expected NAME=URL, e.g. r1=/dev/ttyUSB0")
        if name not in names:
            raise InputError(f"--robot {item!r}: no robot {name!r} in the mission "
                             f"(robots: {', '.join(names)})")
        urls[name] = url
    for spec in mission.robots:
        if spec.name not in urls and spec.url:
            urls[spec.name] = spec.url
    missing = [n for n in names if n not in urls]
    if missing:
        raise InputError(f"no URL for robot(s) {', '.join(missing)}: give --robot NAME=URL for "
                         "every robot of the mission (or none, for emulated robots)")
    # Every URL, then every device path, before any robot is opened or the operator asked:
    # each one that cannot work is named, not only the first.
    bad = []
    for name in names:
        try:
            check_url(urls[name])
        except UrlError as exc:
            bad.append(f"--robot {name}: {exc}")
    if bad:
        raise InputError("; ".join(bad))
    missing = [f"--robot {n}: {text}" for n in names
               if (text := missing_device(urls[n])) is not None]
    if missing:
        raise RobotConnectionError("; ".join(missing))
    return [urls[n] for n in names]


#: the width a terminal has at least: the placement table fits it
TERMINAL_COLUMNS = 80
_URL_WIDTH = 26


def _short(text: str, width: int) -> str:
    """``text`` in ``width`` characters: a longer one keeps its end (a device's or a port's
    distinguishing part) behind an ellipsis."""
    return text if len(text) <= width else "…" + text[-(width - 1):]


def placement(mission: Mission, urls: Sequence[str], a_m: float) -> list[str]:
    """Where each real robot must stand before it moves: a table that fits 80 columns, a
    heading line and one line per robot (mission frame: its axle centre, where its odometry
    starts, and heading; and the point the controller steers, ``a_m`` ahead of the axle)."""
    import math

    lines = [f"  {'robot':<6} {'URL':<{_URL_WIDTH}} {'axle x':>7} {'axle y':>7} {'facing':>7}"
             f" {'point x':>8} {'point y':>8}"]
    for spec, url in zip(mission.robots, urls, strict=True):
        x, y, yaw = spec.start
        ax, ay, _ = R.axle_start(spec.start, a_m)
        lines.append(f"  {_short(spec.name, 6):<6} {_short(url, _URL_WIDTH):<{_URL_WIDTH}} "
                     f"{ax:>+7.2f} {ay:>+7.2f} {math.degrees(yaw):>+6.0f}° {x:>+8.2f} "
                     f"{y:>+8.2f}")
    return lines


class MissionLog:
    """What a log records beside the robots' own records: the mission and its steps.

    Every robot, threaded or lock-step, logs its bytes, commands, states and poses itself
    (`p3dx.log.records`), so the mission adds only ``/mission/info`` and ``/mission/formation``
    (with the controller's ``uc``, ``wc``). One clock per log, the one the robots' records
    use: in lock-step the virtual clock (0 when the run starts, the handshake before the
    mission's first step), in real time the wall clock. The mission time (k * t0, from 0) is
    the field ``t_s`` of every mission record.
    """

    def __init__(self, path: str, *, wall_clock: bool = False) -> None:
        from p3dx.log import LogWriter

        self.writer = LogWriter(path)
        # Cycle times are monotonic in real time: the link's own wall offset, taken the same way
        self.offset = time.time() - time.monotonic() if wall_clock else 0.0

    def step(self, mission: Mission, names: list[str], k: int, cycle: Any, res: Any) -> None:
        from p3dx.log import records

        t = cycle.t + self.offset
        if k == 0:  # what the log is of (`p3dx plot` titles its figure with the name)
            records.write_mission_info(self.writer, t, mission, names)
        actual = cycle.truth if cycle.truth is not None else cycle.measured
        records.write_formation(self.writer, t, k=k, t_s=k * mission.t0_s, names=names,
                                actual=actual, measured=cycle.measured, res=res)

    def close(self) -> None:
        self.writer.close()


@dataclass(frozen=True)
class RunSetup:
    """Which robots a run drives, and how.

    ``robots``: ``NAME=URL`` items for real robots (all of the mission's, or none: the
    mission's own ``url`` fields count too); with none, emulated robots: in lock-step by
    default, on pseudo-terminals through the threaded driver with ``realtime``. ``robust``:
    the robustness preset (θ 20 % off, a sample of latency, 5 mm/s noise) instead of the
    mission's ``emulator`` section. ``serial``: lock-step over serial lines with their wire
    times; ``no_hostbaud``: the lines stay at 9600; ``usb_latency_ms``: a USB adapter's timer.
    ``confirm(mission, urls, lines)``: called with the placement lines before real robots
    move; it raises to refuse. ``wrap_fleet(fleet, mission) -> (fleet, bridge)``: e.g. the
    ROS 2 bridge (its ``step(k, xi_d)`` is called each step, ``close()`` at the end).
    """

    robots: tuple[str, ...] = ()
    realtime: bool = False
    robust: bool = False
    serial: bool = False
    no_hostbaud: bool = False
    usb_latency_ms: float | None = None
    params: RobotParams | None = None
    log: str | None = None
    confirm: Callable[[Mission, list[str], list[str]], None] | None = None
    wrap_fleet: Callable[[Any, Mission], tuple[Any, Any]] | None = None
    on_step: Callable[[int, Any, Any], None] | None = None

    def real(self, mission: Mission) -> bool:
        return bool(self.robots or any(r.url for r in mission.robots))

    def serial_kind(self) -> str:
        """How the serial lines run, for the report line."""
        baud = "9600 baud" if self.no_hostbaud else "38400 baud (HOSTBAUD)"
        ms = self.usb_latency_ms
        return baud + (f", USB adapter {ms:g} ms" if ms else "")


def _faults(mission: Mission, setup: RunSetup) -> list[Any]:
    faults = robust_faults(mission) if setup.robust else mission_faults(mission)
    ms = setup.usb_latency_ms
    if ms is None:
        return faults
    if not 0.0 <= ms <= 255.0:
        raise InputError(f"--usb-latency-ms: expected a timer period in [0, 255] ms, got {ms:g}")
    return [dataclasses.replace(f, usb_latency_ms=ms) for f in faults]


class _Emulated:
    """Emulated robots served in real time on pseudo-terminals, in a thread of their own."""

    def __init__(self, mission: Mission, bases: list[RobotParams], faults: list[Any]) -> None:
        from p3dx.emulator import RobotSpec, Server, World

        self.world = World([RobotSpec(name=r.name, pose=R.axle_start(r.start, b.a_m),
                                      params=b, faults=f)
                            for r, f, b in zip(mission.robots, faults, bases, strict=True)])
        self._tmp = tempfile.TemporaryDirectory(prefix="p3dx-run-")
        self.server = Server(self.world, tcp_base=None,
                             pty_prefix=str(Path(self._tmp.name) / "robot"))
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self._thread.start()
        self.urls = [ep.pty_link for ep in self.server.endpoints]

    def close(self) -> None:
        self.server.stop()
        self._thread.join(2.0)
        self.server.close()
        self._tmp.cleanup()


def run_session(mission: Mission, setup: RunSetup) -> tuple[R.MissionRun, str]:
    """Run ``mission`` on the robots ``setup`` names; returns the run and what the robots
    were (for the report line). `MissionFailure` if a robot is lost or does not connect."""
    real = setup.real(mission)
    urls: list[str] = []
    if real:  # refused before anything is made (the log) or the operator is asked
        if setup.robust:
            raise InputError("--robust applies to emulated robots only")
        if setup.usb_latency_ms is not None:
            raise InputError("--usb-latency-ms applies to emulated robots only")
        urls = robot_urls(mission, setup.robots)
    log = MissionLog(setup.log, wall_clock=real or setup.realtime) if setup.log else None
    writer = log.writer if log else None
    emulated: _Emulated | None = None
    bridge = None
    driver_options = {"switch_to_baud": 0} if setup.no_hostbaud else {}
    # Each robot's own params (robots[i].params), else --params, else the built-in.
    per_robot = mission_params(mission, setup.params)
    try:
        if real:
            a_m = (setup.params or builtin_params("p3dx-sh")).a_m
            if setup.confirm is not None:
                setup.confirm(mission, urls, placement(mission, urls, a_m))
            fleet: Any = R.ThreadedFleet(mission, urls, log=writer, params=per_robot,
                                         **driver_options)
            kind = "real robots"
        else:
            faults = _faults(mission, setup)
            if setup.realtime:
                emulated = _Emulated(mission, [p or builtin_params("p3dx-sh")
                                               for p in per_robot], faults)
                fleet = R.ThreadedFleet(mission, emulated.urls, world=emulated.world,
                                        log=writer, params=per_robot, **driver_options)
                kind = f"emulated, real time over pseudo-terminals at {setup.serial_kind()}"
            elif setup.serial or setup.no_hostbaud or setup.usb_latency_ms is not None:
                fleet = R.LockstepFleet(mission, per_robot, faults=faults, log=writer,
                                        link="serial", **driver_options)
                kind = f"emulated, lock-step over serial lines at {setup.serial_kind()}"
            else:
                fleet = R.LockstepFleet(mission, per_robot, faults=faults, log=writer)
                kind = "emulated, lock-step"
        if setup.wrap_fleet is not None:
            fleet, bridge = setup.wrap_fleet(fleet, mission)

        def on_step(k: int, cycle: Any, res: Any) -> None:
            if log:
                log.step(mission, fleet.names, k, cycle, res)
            if bridge is not None:
                bridge.step(k, res.xi_d)
            if setup.on_step is not None:
                setup.on_step(k, cycle, res)

        start = time.monotonic()
        run = R.run_mission(mission, fleet, on_step=on_step,
                            steps=int(round(mission.duration_s / mission.t0_s)))
        run.info["wall_s"] = time.monotonic() - start
        run.info["misses"] = getattr(fleet, "misses", 0)
        return run, kind
    except R.FleetError as exc:  # a robot lost or not connected: a failure while running
        raise MissionFailure(str(exc)) from None
    finally:
        if bridge is not None:
            bridge.close()
        if emulated is not None:
            emulated.close()
        if log:
            log.close()
