"""``p3dx bench ros2``: latency and CPU of the ROS 2 bridge for three robots on ptys.

Three emulated robots are served on pseudo-terminals by ``p3dx emulate`` in a child process, and
a ROS-2-like peer runs in a second child (neither's CPU is counted): it subscribes to every
robot's ``odom`` and publishes ``cmd_vel`` at 10 Hz per robot, each Twist carrying the time it
was written in ``angular.x`` (ignored by a differential drive; CLOCK_MONOTONIC is one clock for
all processes of a machine). This process runs one `RobotNode` per robot on one participant.

Figures: SIP arrival (the read that brought its last byte returned) → ``odom`` written;
``cmd_vel`` taken from DDS → VEL/RVEL written to the port; and, for information, the peer's write
→ VEL on the wire (adds DDS delivery over loopback). CPU is this process's user + system time over
the window, per robot, as a share of one core. DDS stays on loopback (the bundled
``fixtures/ros2/loopback.xml``) in domain 49. Goals: p99 <= 2 ms for both latencies.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from p3dx.tools.bench_goals import Goal, goal_lines, goals_json
from p3dx.tools.cli import ToolFailure
from p3dx.tools.extras import require

ROBOTS = 3
DOMAIN = 49
LOOPBACK = Path(__file__).resolve().parent.parent / "fixtures" / "ros2" / "loopback.xml"
GOAL_P99_MS = 2.0


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, round(q / 100.0 * (len(ordered) - 1))))
    return ordered[k]


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _env() -> dict[str, str]:
    env = dict(os.environ)
    if "CYCLONEDDS_URI" not in env:
        env["CYCLONEDDS_URI"] = LOOPBACK.as_uri()
    return env


def _start_emulator(prefix: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "p3dx", "emulate", "--robots", str(ROBOTS), "--no-tcp",
         "--pty", prefix],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.strip() == "ready":
            return proc
    proc.kill()
    err = proc.stderr.read() if proc.stderr else ""
    raise ToolFailure(f"the emulator did not start: {err.strip() or 'no ready line'}")


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.terminate()
    try:
        proc.wait(5.0)
    except subprocess.TimeoutExpired:
        proc.kill()


def _peer(seconds: float) -> int:
    """The peer child: subscribe to the robots' odom, publish their cmd_vel at 10 Hz."""
    from p3dx.ros2 import messages as R
    from p3dx.ros2.node import QOS_DEFAULT, Ros2Context

    with Ros2Context(DOMAIN) as ctx:
        node = ctx.node("bench_peer")
        writers = [node.publisher(f"/r{i + 1}/cmd_vel", R.Twist) for i in range(ROBOTS)]
        readers = [node.subscription(f"/r{i + 1}/odom", R.Odometry, QOS_DEFAULT)
                   for i in range(ROBOTS)]
        print("ready", flush=True)
        end = time.monotonic() + seconds
        nxt = time.monotonic()
        k = 0
        while time.monotonic() < end:
            for w in writers:
                # a new velocity each time (1 mm/s steps), so bytes always go out
                v = 0.1 + 0.001 * (k % 100)
                w.write(R.Twist(R.Vector3(v), R.Vector3(time.monotonic(), 0.0, 0.0)))
            for r in readers:
                r.take(N=64)
            k += 1
            nxt += 0.1
            time.sleep(max(0.0, nxt - time.monotonic()))
    return 0


def run(args: argparse.Namespace) -> int:
    require("cyclonedds", "ros2")
    os.environ.update(_env())  # before this process's first participant
    from p3dx.driver import Robot
    from p3dx.ros2.node import RobotNode, Ros2Context

    cycles = 60 if args.quick else 300  # per robot and per figure
    odom_lat: list[float] = []
    cmd_lat: list[float] = []
    wire_lat: list[float] = []
    lock = threading.Lock()
    measuring = threading.Event()
    done = threading.Event()

    def count() -> None:
        if len(odom_lat) >= cycles * ROBOTS and len(cmd_lat) >= cycles * ROBOTS:
            done.set()

    def on_odom(state, t_written: float) -> None:  # noqa: ANN001
        if measuring.is_set():
            with lock:
                odom_lat.append(t_written - state.t)
                count()

    def on_cmd(twist, t_taken: float, t_sent: float) -> None:  # noqa: ANN001
        if measuring.is_set() and twist is not None:
            with lock:
                cmd_lat.append(t_sent - t_taken)
                wire_lat.append(t_sent - twist.angular.x)
                count()

    with tempfile.TemporaryDirectory(prefix="p3dx-bench-ros2-") as tmp:
        prefix = str(Path(tmp) / "robot")
        emulator = _start_emulator(prefix)
        peer: subprocess.Popen[str] | None = None
        robots: list[Robot] = []
        nodes: list[RobotNode] = []
        try:
            with Ros2Context(DOMAIN) as ctx:
                for i in range(ROBOTS):
                    robot = Robot.connect(f"{prefix}{i}", timeout=10.0, name=f"r{i + 1}")
                    robots.append(robot)
                    node = RobotNode(ctx, robot, f"r{i + 1}")
                    node.on_odom_published = on_odom
                    node.on_command_sent = on_cmd
                    nodes.append(node)
                    robot.enable_motors()
                window = cycles * 0.1 * 1.5 + 10.0
                peer = subprocess.Popen(
                    [sys.executable, "-m", "p3dx.tools.bench_ros2", "--peer", str(window)],
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
                assert peer.stdout is not None
                if peer.stdout.readline().strip() != "ready":
                    raise ToolFailure(f"the peer did not start: {peer.stderr.read().strip()}")
                time.sleep(1.0)  # discovery done, commands flowing
                cpu0, wall0 = _cpu_s(), time.monotonic()
                measuring.set()
                if not done.wait(timeout=window):
                    raise ToolFailure(f"only {len(odom_lat)} odom and {len(cmd_lat)} cmd_vel "
                                    f"samples measured")
                measuring.clear()
                cpu1, wall1 = _cpu_s(), time.monotonic()
                counters = [r.counters() for r in robots]
                errors = sum(n.publish_errors for n in nodes)
                for node in nodes:
                    node.close()
        finally:
            for robot in robots:
                robot.close()
            if peer is not None:
                _stop(peer)
            _stop(emulator)

    def ms(values: list[float], q: float) -> float:
        return round(1000.0 * _percentile(values, q), 3)

    cpu = 100.0 * (cpu1 - cpu0) / (wall1 - wall0)
    figures = {
        "robots": ROBOTS,
        "odom_samples": len(odom_lat),
        "cmd_vel_samples": len(cmd_lat),
        "sip_to_odom_p50_ms": round(1000.0 * statistics.median(odom_lat), 3),
        "sip_to_odom_p99_ms": ms(odom_lat, 99),
        "sip_to_odom_max_ms": round(1000.0 * max(odom_lat), 3),
        "cmd_vel_to_wire_p50_ms": round(1000.0 * statistics.median(cmd_lat), 3),
        "cmd_vel_to_wire_p99_ms": ms(cmd_lat, 99),
        "cmd_vel_to_wire_max_ms": round(1000.0 * max(cmd_lat), 3),
        "peer_write_to_wire_p50_ms": round(1000.0 * statistics.median(wire_lat), 3),
        "peer_write_to_wire_p99_ms": ms(wire_lat, 99),
        "cpu_percent_of_one_core_per_robot": round(cpu / ROBOTS, 2),
        "window_s": round(wall1 - wall0, 1),
        "links_lost": sum(c["lost"] for c in counters),
        "command_timeouts": sum(c["command_timeouts"] for c in counters),
        "publish_errors": errors,
        "cpus": os.cpu_count(),
    }
    met = goals(figures)
    figures |= goals_json(met)
    if args.json:
        print(json.dumps(figures))
    else:
        print(f"ros2: {ROBOTS} robots on ptys at 10 Hz, one DDS participant, cmd_vel at 10 Hz "
              f"per robot from a peer process, {figures['window_s']} s")
        print(f"  SIP -> odom written        p50 {figures['sip_to_odom_p50_ms']:.3f} ms   "
              f"p99 {figures['sip_to_odom_p99_ms']:.3f} ms   "
              f"max {figures['sip_to_odom_max_ms']:.3f} ms")
        print(f"  cmd_vel taken -> VEL sent  p50 {figures['cmd_vel_to_wire_p50_ms']:.3f} ms   "
              f"p99 {figures['cmd_vel_to_wire_p99_ms']:.3f} ms   "
              f"max {figures['cmd_vel_to_wire_max_ms']:.3f} ms")
        print(f"  peer write -> VEL sent     p50 {figures['peer_write_to_wire_p50_ms']:.3f} ms   "
              f"p99 {figures['peer_write_to_wire_p99_ms']:.3f} ms   (with DDS over loopback)")
        print(f"  CPU  {figures['cpu_percent_of_one_core_per_robot']:.2f} % of one core per "
              f"robot")
        print("\n".join(goal_lines(met)))
        if figures["links_lost"] or figures["command_timeouts"] or errors:
            print(f"  links lost {figures['links_lost']}, command timeouts "
                  f"{figures['command_timeouts']}, publish errors {errors}")
    return 0


def goals(figures: dict[str, float]) -> list[Goal]:
    """The issue's goal: p99 <= 2 ms from SIP to odom and from cmd_vel to the wire."""
    return [Goal("SIP -> odom written p99", figures["sip_to_odom_p99_ms"], "<=", GOAL_P99_MS,
                 "ms"),
            Goal("cmd_vel taken -> VEL sent p99", figures["cmd_vel_to_wire_p99_ms"], "<=",
                 GOAL_P99_MS, "ms")]


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--peer":
        sys.exit(_peer(float(sys.argv[2])))
    sys.exit("usage: p3dx bench ros2 (the --peer form is the benchmark's own child)")
