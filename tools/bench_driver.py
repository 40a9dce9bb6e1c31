"""``p3dx bench driver``: SIP-to-command latency and CPU of three `Robot`s on ptys.

Three emulated robots are served on pseudo-terminals by ``p3dx emulate`` in a child process
(so that its CPU is not counted). Each `Robot` runs a trivial controller in its state callback:
every fresh SIP gives a new velocity, whose bytes go out at once. Latency is from the SIP's
arrival (the read that brought its last byte returned) to the write of the command returning.
CPU is this process's user + system time over the measuring window, as a share of one core.
Goals: p99 <= 2 ms, CPU < 5 % of one core for the three robots.

``--client COMMAND`` (issue 23) runs a program of someone else's once per robot against a fresh
emulator of the same kind (``{device}`` in it becomes the robot's pty) for the same window, and
compares CPU per robot-minute, the client's process (all its threads) against this one: goal
the driver at most 1.5x the client's. The client must answer SIPs as the driver does (a new
velocity on every SIP); the emulator's count of answered SIPs is printed beside it. An ARIA
client is the anchor (AriaCoda's ``ArRobot`` with a user task calling ``setVel`` and
``setRotVel`` each cycle: README, Performance).

The ptys carry the bytes at the baud in force (``--baud 9600``: the driver stays there;
``--baud 38400``, the default: it switches with HOSTBAUD), optionally through a USB adapter's
latency timer (``--usb-latency-ms``). The loop as the robot sees it is measured by the
emulator: from the moment a SIP's first byte goes on the wire to the moment the last byte of
the driver's answer has arrived, beside its physical floor (the SIP's and the answer's wire
time at that baud).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from p3dx.tools.bench_goals import Goal, goal_lines, goals_json
from p3dx.tools.cli import ToolError, ToolFailure

ROBOTS = 3
#: a client program's connection (ARIA's: SYNCs, CONFIG, HOSTBAUD) is over by then
CLIENT_SETTLE_S = 5.0
GOAL_CPU_VS_CLIENT = 1.5


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, round(q / 100.0 * (len(ordered) - 1))))
    return ordered[k]


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _start_emulator(prefix: str, stats: str, usb_ms: float | None) -> subprocess.Popen[str]:
    extra = ["--usb-latency-ms", f"{usb_ms:g}"] if usb_ms else []
    proc = subprocess.Popen(
        [sys.executable, "-m", "p3dx", "emulate", "--robots", str(ROBOTS), "--no-tcp",
         "--pty", prefix, "--loop-stats", stats, *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    deadline = time.monotonic() + 10.0
    for line in proc.stdout:
        if line.strip() == "ready":
            return proc
        if time.monotonic() > deadline:
            break
    proc.kill()
    err = proc.stderr.read() if proc.stderr else ""
    raise ToolFailure(f"the emulator did not start: {err.strip() or 'no ready line'}")


def _process_cpu_s(pid: int) -> float:
    """User + system CPU of a running process, all its threads (Linux /proc)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _client_figures(template: str, usb_ms: float | None, window_s: float,
                    cycles: int) -> dict[str, float]:
    """CPU per robot-minute of ``template`` run once per robot on a fresh emulator."""
    with tempfile.TemporaryDirectory(prefix="p3dx-bench-client-") as tmp:
        prefix = str(Path(tmp) / "robot")
        stats_path = Path(tmp) / "loops.json"
        emulator = _start_emulator(prefix, str(stats_path), usb_ms)
        clients: list[subprocess.Popen[bytes]] = []
        try:
            for i in range(ROBOTS):
                argv = shlex.split(template.replace("{device}", f"{prefix}{i}"))
                try:
                    clients.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL,
                                                    stderr=subprocess.PIPE))
                except OSError as exc:
                    raise ToolError(f"--client: cannot run {argv[0]!r}: {exc}") from None
            time.sleep(CLIENT_SETTLE_S)
            for c in clients:
                if c.poll() is not None:
                    err = c.stderr.read().decode(errors="replace") if c.stderr else ""
                    raise ToolFailure(f"--client exited with status {c.returncode} before "
                                      f"the window: {err.strip()[-300:]}")
            cpu0 = sum(_process_cpu_s(c.pid) for c in clients)
            wall0 = time.monotonic()
            time.sleep(window_s)
            cpu1 = sum(_process_cpu_s(c.pid) for c in clients)
            wall1 = time.monotonic()
        finally:
            for c in clients:
                c.send_signal(signal.SIGTERM)
            for c in clients:
                try:
                    c.wait(5.0)
                except subprocess.TimeoutExpired:
                    c.kill()
            emulator.send_signal(signal.SIGTERM)
            try:
                emulator.wait(5.0)
            except subprocess.TimeoutExpired:
                emulator.kill()
        wire = _wire_figures(stats_path, cycles)
    minutes = (wall1 - wall0) / 60.0
    return {"client_cpu_s_per_robot_minute": round((cpu1 - cpu0) / ROBOTS / minutes, 4),
            "client_window_s": round(wall1 - wall0, 1),
            "client_wire_p50_ms": wire["wire_p50_ms"], "client_wire_cycles": wire["wire_cycles"]}


def _wire_figures(path: Path, cycles: int) -> dict[str, float]:
    """The emulator's view of the loops: the last ``cycles`` of each robot before the end
    (leaving out the handshake and the close)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ToolFailure(f"the emulator wrote no loop stats ({exc})") from None
    lat, floor = [], []
    for r in data["robots"]:
        lat += r["latency_s"][-cycles - 3:-3]
        floor += r["floor_s"][-cycles - 3:-3]
    if not lat:
        raise ToolFailure("the emulator saw no answered SIP")
    return {"wire_p50_ms": round(1000 * statistics.median(lat), 2),
            "wire_p99_ms": round(1000 * _percentile(lat, 99), 2),
            "wire_floor_ms": round(1000 * statistics.median(floor), 2),
            "wire_cycles": len(lat)}


def run(args: argparse.Namespace) -> int:
    from p3dx.driver import Robot

    cycles = 60 if args.quick else 400  # per robot; 3 robots: >= 1,200 cycles in all
    baud = getattr(args, "baud", None) or 38400
    usb_ms = getattr(args, "usb_latency_ms", None)
    if usb_ms is not None and not 0.0 <= usb_ms <= 255.0:
        raise ToolError(f"--usb-latency-ms: expected a timer period in [0, 255] ms, got {usb_ms:g}")
    with tempfile.TemporaryDirectory(prefix="p3dx-bench-") as tmp:
        prefix = str(Path(tmp) / "robot")
        stats_path = Path(tmp) / "loops.json"
        emulator = _start_emulator(prefix, str(stats_path), usb_ms)
        robots: list[Robot] = []
        try:
            latencies: list[list[float]] = [[] for _ in range(ROBOTS)]
            done = threading.Event()
            measuring = threading.Event()
            remaining = [cycles] * ROBOTS
            lock = threading.Lock()

            def controller(i: int, robot: Robot):  # noqa: ANN202
                def on_state(state) -> None:  # noqa: ANN001
                    # A new velocity every cycle (1 mm/s steps), so bytes always go out.
                    k = state.seq % 200
                    robot.set_velocity(0.1 + 0.001 * k, 0.2 if k < 100 else -0.2)
                    if not measuring.is_set() or remaining[i] <= 0:
                        return
                    sent = robot.last_tx_time
                    if sent >= state.t:
                        latencies[i].append(sent - state.t)
                        with lock:
                            remaining[i] -= 1
                            if all(r <= 0 for r in remaining):
                                done.set()

                return on_state

            for i in range(ROBOTS):
                robot = Robot.connect(f"{prefix}{i}", timeout=10.0, name=f"robot{i + 1}",
                                      switch_to_baud=0 if baud == 9600 else baud)
                robots.append(robot)
                robot.on_state(controller(i, robot))
                robot.enable_motors()
            time.sleep(0.5)  # settle: baud switch done, SIPs flowing
            cpu0, wall0 = _cpu_s(), time.monotonic()
            measuring.set()
            if not done.wait(timeout=cycles * 0.1 * 2 + 10.0):
                raise ToolFailure(f"only {sum(len(x) for x in latencies)} cycles measured")
            cpu1, wall1 = _cpu_s(), time.monotonic()
            counters = [r.counters() for r in robots]
            bauds = [r.baud for r in robots]
        finally:
            for robot in robots:
                robot.close()
            emulator.send_signal(signal.SIGTERM)  # it writes the loop stats on the way out
            try:
                emulator.wait(5.0)
            except subprocess.TimeoutExpired:
                emulator.kill()
        wire = _wire_figures(stats_path, cycles)
    pooled = [x * 1000.0 for lat in latencies for x in lat]
    client = getattr(args, "client", None)
    vs_client: dict[str, object] = {}
    if client:
        vs_client = _client_figures(client, usb_ms, wall1 - wall0, cycles)
    driver_per_robot_minute = (cpu1 - cpu0) / ROBOTS / ((wall1 - wall0) / 60.0)
    if vs_client:
        vs_client["client"] = client
        vs_client["cpu_vs_client"] = round(
            driver_per_robot_minute / max(float(vs_client["client_cpu_s_per_robot_minute"]),
                                          1e-9), 2)
        vs_client["goal_cpu_vs_client"] = GOAL_CPU_VS_CLIENT
    figures = {
        "robots": ROBOTS,
        "cycles": len(pooled),
        "latency_p50_ms": round(statistics.median(pooled), 3),
        "latency_p99_ms": round(_percentile(pooled, 99), 3),
        "latency_max_ms": round(max(pooled), 3),
        "cpu_percent_of_one_core": round(100.0 * (cpu1 - cpu0) / (wall1 - wall0), 2),
        "cpu_s_per_robot_minute": round(driver_per_robot_minute, 4),
        "window_s": round(wall1 - wall0, 1),
        "links_lost": sum(c["lost"] for c in counters),
        "command_timeouts": sum(c["command_timeouts"] for c in counters),
        "cpus": os.cpu_count(),
        "baud": baud,
        "bauds_in_force": bauds,
        "usb_latency_ms": usb_ms or 0.0,
        **wire,
        "goal_latency_p99_ms": 2.0,
        "goal_cpu_percent": 5.0,
        **vs_client,
    }
    met = goals(figures)
    if args.json:
        print(json.dumps(figures | goals_json(met)))
    else:
        print(f"driver: {ROBOTS} robots on ptys at 10 Hz, trivial controller, "
              f"{figures['cycles']} cycles over {figures['window_s']} s")
        print(f"  SIP -> command latency  p50 {figures['latency_p50_ms']:.3f} ms   "
              f"p99 {figures['latency_p99_ms']:.3f} ms   max {figures['latency_max_ms']:.3f} ms")
        print(f"  CPU  {figures['cpu_percent_of_one_core']:.2f} % of one core for "
              f"{ROBOTS} robots: {figures['cpu_s_per_robot_minute']:.3f} CPU-s per "
              f"robot-minute")
        if vs_client:
            print(f"  client {client!r}: {vs_client['client_cpu_s_per_robot_minute']:.3f} "
                  f"CPU-s per robot-minute over {vs_client['client_window_s']} s "
                  f"({vs_client['client_wire_cycles']} SIPs answered, p50 "
                  f"{vs_client['client_wire_p50_ms']:.1f} ms on the wire): the driver "
                  f"{vs_client['cpu_vs_client']}x it")
        usb = f", USB adapter {usb_ms:g} ms" if usb_ms else ""
        print(f"  on the wire at {baud} baud{usb}: SIP first byte -> command last byte  "
              f"p50 {figures['wire_p50_ms']:.1f} ms   p99 {figures['wire_p99_ms']:.1f} ms   "
              f"(physical floor {figures['wire_floor_ms']:.1f} ms: both wire times)")
        if figures["links_lost"] or figures["command_timeouts"]:
            print(f"  links lost {figures['links_lost']}, command timeouts "
                  f"{figures['command_timeouts']}")
        print("\n".join(goal_lines(met)))
    return 0


def goals(figures: dict) -> list[Goal]:
    """Issue 4: p99 at most 2 ms, under 5 % of one core for three robots; issue 23 (with
    ``--client``): CPU per robot at most 1.5x the client's."""
    out = [Goal("SIP -> command latency p99", figures["latency_p99_ms"], "<=",
                figures["goal_latency_p99_ms"], "ms"),
           Goal(f"CPU for {figures['robots']} robots", figures["cpu_percent_of_one_core"], "<",
                figures["goal_cpu_percent"], "% of one core")]
    if "cpu_vs_client" in figures:
        out.append(Goal("CPU per robot vs the client's", figures["cpu_vs_client"], "<=",
                        figures["goal_cpu_vs_client"], "x"))
    return out
