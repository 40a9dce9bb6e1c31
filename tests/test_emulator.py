"""The emulator: lock-step World, fault pipes, world files, and real ports (TCP, pty, CLI)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from aria_client import (
    AriaClient,
    ConnectError,
    LockstepTransport,
    P2osClient,
    SerialTransport,
    TcpTransport,
)

from p3dx import protocol as P
from p3dx.emulator import (
    Faults,
    Pipe,
    RobotSpec,
    Server,
    World,
    WorldError,
    load_world,
    world_from_mapping,
)
from p3dx.params import builtin_params
from p3dx.paths import fixture

PRM = builtin_params("p3dx-sh")


# --- lock-step: the ARIA client on the virtual clock -----------------------------------


def test_aria_connects_over_serial_switches_baud_and_drives() -> None:
    world = World([RobotSpec(link="serial")])
    tr = LockstepTransport(world, serial=True, baud=9600)
    aria = AriaClient(tr)
    aria.connect()
    names = [c.name for _, c in aria.sent]
    assert names[:5] == ["SYNC", "SYNC", "SYNC", "OPEN", "CONFIG"]
    assert "HOSTBAUD" in names and tr.baud == 38400 and world.robot(0).host_baud == 38400
    assert aria.config is not None and aria.config.reset_baud == 2
    assert aria.connect_time < 0.5
    aria.enable_motors()
    aria.set_vel(300)
    aria.set_rot_vel(0)
    aria.run(4.0)
    assert aria.motors_enabled
    assert aria.velocity == pytest.approx(300 / PRM.theta[3], abs=1.5)
    x, y, th = world.true_poses()[0]
    # ARIA's pose is relative to its first SIP, which came before the robot moved.
    assert aria.pose[0] == pytest.approx(x * 1000, abs=1.0) and abs(aria.pose[1]) < 1
    aria.set_vel(0)
    aria.set_rot_vel(30)
    aria.run(3.0)
    assert aria.rotational_velocity == pytest.approx(30 / PRM.theta[5], abs=0.3)
    # The SIP's bytes took their wire time (13 ms at 38400): compare with the robot's heading
    # when it was measured.
    assert aria.pose[2] == pytest.approx(math.degrees(world.measured_states()[0][2]), abs=0.5)
    assert aria.pose[2] != pytest.approx(math.degrees(world.true_poses()[0][2]), abs=0.2)
    aria.disconnect()
    assert world.robot(0).state == "wait" and world.robot(0).host_baud == 9600
    assert tr.baud == 9600
    # A second session on the same link.
    again = AriaClient(tr)
    again.connect()
    assert again.config is not None and world.robot(0).stats.sessions == 2


def test_aria_over_tcp_link_keeps_its_baud() -> None:
    world = World(1)
    aria = AriaClient(LockstepTransport(world))
    aria.connect()
    assert aria.config is not None and aria.config.reset_baud == 0
    assert "HOSTBAUD" not in [c.name for _, c in aria.sent]
    assert aria.name == "robot1" and aria.subtype == "p3dx-sh"


def test_watchdog_stops_a_client_that_goes_quiet_and_resumes() -> None:
    world = World(1)
    tr = LockstepTransport(world)
    aria = AriaClient(tr)
    aria.connect()
    aria.enable_motors()
    aria.set_vel(300)
    aria.run(3.0)
    aria.keepalive = False  # the program hangs: no VEL refresh, no PULSE
    t_quiet = tr.now()
    last_sent = aria.sent[-1][0]
    aria.run(4.0)
    fw = world.robot(0)
    assert fw.watchdog_tripped and fw.stats.watchdog_stops == 1
    moving = [t for t, s in aria.sips if t > t_quiet and s.packet_id == 0x33]
    # The robot stops decelerating 2 s after the last command, and is stopped before the end.
    assert aria.velocity == 0
    stop_start = next(t for t, s in aria.sips if t > last_sent + 2.0)
    assert stop_start == pytest.approx(last_sent + 2.0, abs=0.11)
    assert max(moving) > last_sent + 2.0
    aria.keepalive = True
    aria.run(3.0)
    assert not fw.watchdog_tripped
    assert aria.velocity == pytest.approx(300 / PRM.theta[3], abs=1.5)


def test_a_client_at_the_wrong_baud_gets_nothing_until_it_finds_the_rate() -> None:
    world = World([RobotSpec(link="serial", default_baud=19200)])
    tr = LockstepTransport(world, serial=True, baud=9600)
    with pytest.raises(ConnectError):
        AriaClient(tr, try_harder=False).connect()
    assert world.robot(0).state == "wait"
    up, down = world.pipes(0)
    assert up is not None and up.garbled > 0
    # (the world's clock goes on from where the first client left it)
    tr2 = LockstepTransport(world, serial=True, baud=9600, start=tr.t)
    p2os = P2osClient(tr2, bauds=(9600, 19200))
    p2os.connect()
    tr2.sleep(0.01)  # OPEN is on the wire: 9 bytes at 19200 take 4.7 ms
    assert p2os.baud_used == 19200 and world.robot(0).state == "open"


def test_p2os_style_client_drives_lockstep() -> None:
    world = World(1)
    p2os = P2osClient(LockstepTransport(world))
    p2os.connect()
    assert (p2os.name, p2os.robot_type, p2os.subtype) == ("robot1", "Pioneer", "p3dx-sh")
    assert [c for c in p2os.sent] == [P.Sync(0), P.Sync(1), P.Sync(2), P.Open(), P.Pulse()]
    p2os.enable_motors()
    p2os.drive(200, 0, 3.0)
    assert p2os.x == pytest.approx(world.true_poses()[0][0] * 1000, abs=60)
    p2os.shutdown()
    assert world.robot(0).state == "wait"


# --- lock-step: the World ------------------------------------------------------------


def open_robot(world: World, i: int, t: float) -> None:
    for step in (0, 1, 2):
        world.feed(i, P.Sync(step).encode(), t)
    world.feed(i, P.Open().encode() + P.Enable(1).encode(), t)


def test_world_schedules_every_robot_and_reports_true_poses() -> None:
    poses = [(0.0, 0.0, 0.0), (1.0, 2.0, math.pi / 2), (-3.0, 0.5, -math.pi)]
    world = World([RobotSpec(name=f"r{i}", pose=p) for i, p in enumerate(poses)])
    assert world.names == ["r0", "r1", "r2"] and world.index("r2") == 2
    assert np.allclose(world.true_poses(), [[0, 0, 0], [1, 2, math.pi / 2], [-3, 0.5, math.pi]])
    assert world.next_deadline() == math.inf
    open_robot(world, 0, 0.0)
    open_robot(world, 2, 0.03)
    seen: dict[int, list[float]] = {0: [], 1: [], 2: []}
    while (t := world.next_deadline()) <= 1.0:
        for i, data in enumerate(world.advance(t)):
            if data:
                assert all(isinstance(p, P.Sip) for p in P.Decoder().feed(data))
                seen[i].append(round(t, 6))
    assert seen[0] == [round(0.1 * k, 6) for k in range(1, 11)]
    assert seen[2] == [round(0.03 + 0.1 * k, 6) for k in range(1, 10)]
    assert seen[1] == []
    world.feed(0, P.Vel(500).encode(), 1.0)
    states = world.true_states(2.0)
    assert states.shape == (3, 5) and states[0, 3] > 0.2 and states[1, 3] == 0.0
    # the offset point is a ahead of the axle centre
    assert states[1, 1] == pytest.approx(2.0 + PRM.a_m)


def test_world_from_the_fixture_file() -> None:
    spec = load_world(fixture("worlds", "corridor.yaml"))
    world = World(spec)
    assert world.names == ["leader", "left", "right"] and len(world.walls) == 3
    assert world.specs[1].faults.latency_s == 0.01
    assert world.robot(2).link == "serial"
    open_robot(world, 0, 0.0)
    sips = []
    while (t := world.next_deadline()) <= 1.0:
        sips += P.Decoder().feed(world.advance(t)[0])
    # The end wall is 12 m away, out of range. Sonar 3 (10°, a 30° beam) catches the left wall
    # at the edge of its cone; sonar 0 (90°) sees it square on.
    readings = {n: r for s in sips for n, r in s.sonar}
    assert readings[3] == round((2.0 - 0.027) / math.sin(math.radians(25)) * 1000)
    assert readings[0] == round((2.0 - 0.136) * 1000)
    assert readings[10] == 5000  # rear, facing 150°: the corridor is open behind


# --- faults --------------------------------------------------------------------------


def test_pipe_drops_bytes_with_probability_p() -> None:
    pipe = Pipe(Faults(drop_p=0.2), seed=1)
    data = bytes(range(256)) * 40
    pipe.send(data, 0.0)
    got = pipe.receive(0.0)
    n = len(data)
    assert abs(len(got) - 0.8 * n) < 4 * math.sqrt(n * 0.2 * 0.8)
    assert pipe.dropped == n - len(got)


def test_pipe_flips_single_bits() -> None:
    pipe = Pipe(Faults(flip_p=0.05), seed=2)
    data = bytes(10000)
    pipe.send(data, 0.0)
    got = pipe.receive(0.0)
    assert len(got) == len(data)
    changed = [b for b in got if b]
    assert all(bin(b).count("1") == 1 for b in changed)
    assert len(changed) == pipe.flipped and abs(len(changed) - 500) < 100


def test_flipped_bits_fail_checksums_not_the_firmware() -> None:
    world = World([RobotSpec(faults=Faults(flip_p=0.005))], seed=4)
    aria = AriaClient(LockstepTransport(world))
    aria.connect()  # with retries where a flip hit the handshake
    aria.enable_motors()
    aria.set_vel(200)
    aria.run(30.0)
    assert aria.decoder.stats.bad_checksums > 5 and len(aria.sips) > 200
    fw = world.robot(0)
    assert fw.decoder_stats.bad_checksums > 0 and fw.state == "open"
    up, down = world.pipes(0)
    assert up is not None and down is not None and up.flipped > 0 and down.flipped > 0


def test_latency_delays_both_directions() -> None:
    world = World([RobotSpec(faults=Faults(latency_s=0.05))])
    assert world.feed(0, P.Sync(0).encode(), 1.0) == b""
    assert world.next_deadline() == pytest.approx(1.05)  # the SYNC reaches the robot
    assert world.advance(1.05) == [b""]
    assert world.next_deadline() == pytest.approx(1.10)  # the reply reaches the client
    assert world.advance(1.0999) == [b""]
    assert world.advance(1.10) == [P.Sync(0).encode()]


def test_sever_cuts_the_link_for_a_time() -> None:
    world = World([RobotSpec(faults=Faults(sever_at_s=1.0, sever_for_s=2.0))])
    open_robot(world, 0, 0.0)
    times = []
    while (t := world.next_deadline()) <= 4.0:
        if world.advance(t)[0]:
            times.append(t)
        world.feed(0, P.Pulse().encode(), t)
    assert times and not [t for t in times if 1.0 <= t < 3.0]
    assert [t for t in times if t > 3.0]
    assert world.robot(0).state == "open"
    assert world.feed(0, P.ConfigRequest().encode(), 1.5) == b""  # nothing either way


def test_sip_pause_from_faults() -> None:
    world = World([RobotSpec(faults=Faults(pause=(0.5, 1.0)))])
    tr = LockstepTransport(world)
    aria = AriaClient(tr)
    aria.connect()
    aria.run(2.5)
    gaps = [b[0] - a[0] for a, b in zip(aria.sips, aria.sips[1:], strict=False)]
    assert max(gaps) == pytest.approx(1.1, abs=0.05)
    assert not aria.lost


def test_theta_scale_changes_the_dynamics() -> None:
    world = World([RobotSpec(), RobotSpec(name="heavy", faults=Faults(theta_scale=2.0))])
    for i in range(2):
        open_robot(world, i, 0.0)
        world.feed(i, P.Vel(300).encode(), 0.0)
    u = world.true_states(1.5)[:, 3]
    assert u[1] < u[0] - 0.02  # twice the inertia: slower
    world.feed(0, P.Pulse().encode(), 1.5)
    world.feed(1, P.Pulse().encode(), 1.5)
    u = world.true_states(3.0)[:, 3]
    assert u[1] == pytest.approx(0.3 / (2 * PRM.theta[3]), abs=0.01)  # steady state halved


def test_slip_and_noise_from_faults() -> None:
    world = World([RobotSpec(faults=Faults(slip=0.2, odom_noise=0.01))], seed=5)
    open_robot(world, 0, 0.0)
    world.feed(0, P.Vel(400).encode(), 0.0)
    while (t := world.next_deadline()) <= 5.0:
        world.advance(t)
        world.feed(0, P.Pulse().encode(), t)
    fw = world.robot(0)
    assert fw.true_pose()[0] == pytest.approx(0.8 * fw.odometry()[0], rel=0.05)
    assert fw.true_pose()[0] != pytest.approx(0.8 * fw.odometry()[0], rel=1e-6)


# --- world files ---------------------------------------------------------------------


def test_world_yaml_errors_name_the_file_and_field(tmp_path: Path) -> None:
    cases = {
        "robots: [{faults: {drop_p: 2}}]": "robots[0].faults.drop_p: expected a probability",
        "robots: [{faults: {jitter: 1}}]": "robots[0].faults: unknown fault 'jitter'",
        "robots: [{pose: {x_m: a}}]": "robots[0].pose.x_m: expected a number",
        "robots: [{pose: [1, 2]}]": "robots[0].pose: expected",
        "robots: [{subtype: amigo}]": "robots[0].subtype: no built-in parameters",
        "robots: [{name: a}, {name: a}]": "names must be unique",
        "walls_m: [[0, 0, 1]]": "walls_m[0]: expected [x1, y1, x2, y2]",
        "robot: []": "unknown keys ['robot']",
        "robots: [{link: usb}]": "robots[0].link: expected 'tcp' or 'serial'",
        "robots: [{faults: {theta_scale: [1, 2]}}]": "theta_scale: expected a factor or six",
        "[": "not valid YAML",
    }
    for text, message in cases.items():
        path = tmp_path / "w.yaml"
        path.write_text(text)
        with pytest.raises(WorldError) as err:
            load_world(path)
        assert str(err.value).startswith(str(path)) and message in str(err.value), text
    with pytest.raises(WorldError, match="cannot read"):
        load_world(tmp_path / "missing.yaml")


def test_world_mapping_defaults() -> None:
    spec = world_from_mapping({"robots": [{"name": "a", "pose": [1, 2, 90]}, {}]})
    assert spec.robots[0].pose == pytest.approx((1.0, 2.0, math.pi / 2))
    assert spec.robots[1].name == "robot2" and spec.robots[1].pose == (0.0, -1.0, 0.0)
    assert spec.walls == ()


# --- real ports ----------------------------------------------------------------------


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    world = World([RobotSpec(name="alpha"), RobotSpec(name="beta", default_baud=38400)])
    srv = Server(world, tcp_base=0, pty_prefix=str(tmp_path / "p3dx"))
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.stop()
    thread.join(5.0)
    srv.close()
    assert not list(tmp_path.glob("p3dx*"))  # links removed


def test_aria_over_tcp_connects_drives_and_reconnects(server: Server) -> None:
    world = server.world
    tr = TcpTransport(*server.endpoints[0].tcp)  # type: ignore[misc]
    try:
        aria = AriaClient(tr)
        aria.connect()
        assert aria.connect_time < 0.6 and aria.config is not None
        assert aria.config.reset_baud == 0 and aria.name == "alpha"
        aria.enable_motors()
        aria.set_vel(300)
        aria.set_rot_vel(0)
        aria.run(1.5)
        assert aria.motors_enabled
        x = world.robot(0).true_pose()[0] * 1000
        assert aria.pose[0] == pytest.approx(x, abs=25)  # one SIP apart at most
        assert 150 < aria.velocity < 310
        aria.set_vel(0)
        aria.set_rot_vel(30)
        aria.run(1.0)
        assert aria.rotational_velocity == pytest.approx(30 / PRM.theta[5], abs=2.0)
        aria.disconnect(close_wait=0.1)
        assert world.robot(0).state == "wait"
        again = AriaClient(tr)  # same socket, as AriaCoda keeps it open
        again.connect()
        assert world.robot(0).stats.sessions == 2
        again.disconnect(close_wait=0.0)
    finally:
        tr.close()


def test_one_tcp_client_per_robot_and_a_closed_session_gives_way(server: Server) -> None:
    host, port = server.endpoints[0].tcp  # type: ignore[misc]
    first = TcpTransport(host, port)
    aria = AriaClient(first)
    aria.connect()
    second = TcpTransport(host, port)  # turned away: the first client's session is open
    try:
        with pytest.raises(ConnectionError):
            second.write(P.Sync(0).encode())
            for _ in range(20):
                second.read(0.1)
        aria.run(0.3)
        assert not aria.lost and aria.sips
        aria.disconnect(close_wait=0.0)  # CLOSE, socket kept open (AriaCoda)
        third = TcpTransport(host, port)  # takes over from the closed session
        again = AriaClient(third)
        again.connect()
        assert server.world.robot(0).stats.sessions == 2
        with pytest.raises(ConnectionError):
            for _ in range(20):
                first.read(0.1)
        third.close()
    finally:
        first.close()
        second.close()


def test_a_dropped_client_leaves_the_robot_open_and_the_next_one_closes_it(
        server: Server) -> None:
    host, port = server.endpoints[0].tcp  # type: ignore[misc]
    tr = TcpTransport(host, port)
    AriaClient(tr).connect()
    tr.close()  # no CLOSE: like a pulled cable
    time.sleep(0.3)
    assert server.world.robot(0).state == "open"
    tr = TcpTransport(host, port)
    try:
        aria = AriaClient(tr)
        aria.connect()  # SIPs answer its SYNC0: CLOSE 1, then a new handshake
        sent = [c.name for _, c in aria.sent]
        assert sent.index("CLOSE") < sent.index("OPEN")
        assert server.world.robot(0).stats.sessions == 2
        aria.disconnect(close_wait=0.0)
    finally:
        tr.close()


def test_aria_over_a_pty_switches_to_38400(server: Server) -> None:
    tr = SerialTransport(server.endpoints[0].pty_link or "")
    try:
        aria = AriaClient(tr)
        aria.connect()
        assert aria.config is not None and aria.config.reset_baud == 2
        assert tr.baud == 38400 and server.world.robot(0).host_baud == 38400
        aria.enable_motors()
        aria.set_vel(300)
        aria.run(1.0)
        assert aria.velocity > 100 and aria.pose[0] > 30
        aria.disconnect(close_wait=0.1)
        assert server.world.robot(0).host_baud == 9600
        # The line was paced all along: each SIP's bytes took their wire time at the rate
        # in force, and the loop the robot saw was never faster than that.
        _, down = server.world.pipes(0)
        assert down is not None and down.paced
        loops = list(server.world.loop_times[0])
        assert loops and all(lt.latency_s >= lt.floor_s - 1e-6 > 0 for lt in loops)
        # ... and back: reopened at 9600 (ARIA's default), a new session switches again.
        tr.set_baud(9600)
        again = AriaClient(tr)
        again.connect()
        assert tr.baud == 38400 and server.world.robot(0).stats.sessions == 2
        again.enable_motors()
        again.set_vel(200)
        again.run(0.5)
        assert again.velocity > 50
        again.disconnect(close_wait=0.1)
        assert server.world.robot(0).host_baud == 9600
    finally:
        tr.close()


def test_p2os_over_a_pty_tries_other_bauds(server: Server) -> None:
    tr = SerialTransport(server.endpoints[1].pty_link or "")
    try:
        p2os = P2osClient(tr, tries_per_baud=2)
        p2os.connect()
        assert p2os.baud_used == 38400 and p2os.name == "beta"
        p2os.enable_motors()
        p2os.drive(250, 0, 1.0)
        assert p2os.sips and p2os.x > 50
        p2os.shutdown()
        time.sleep(0.1)
        assert server.world.robot(1).state == "wait"
    finally:
        tr.close()


def test_p2os_over_tcp(server: Server) -> None:
    tr = TcpTransport(*server.endpoints[1].tcp)  # type: ignore[misc]
    try:
        p2os = P2osClient(tr)
        p2os.connect()
        assert p2os.subtype == "p3dx-sh"
        p2os.shutdown()
    finally:
        tr.close()


def test_tcp_port_is_reusable_at_once() -> None:
    world = World(1)
    with Server(world, tcp_base=0) as srv:
        port = srv.endpoints[0].tcp[1]  # type: ignore[index]
    for _ in range(2):
        with Server(World(1), tcp_base=port) as srv:
            thread = threading.Thread(target=srv.serve_forever, daemon=True)
            thread.start()
            tr = TcpTransport("127.0.0.1", port)
            tr.write(P.Sync(0).encode())
            assert tr.read(1.0) == P.Sync(0).encode()
            tr.close()
            srv.stop()
            thread.join(5.0)


def test_cli_serves_prints_ready_and_exits_cleanly_on_sigterm(tmp_path: Path) -> None:
    prefix = str(tmp_path / "robot")
    stats = tmp_path / "loops.json"
    # TCP paced at 9600 through a 16 ms adapter; the loops the robots saw written on exit
    proc = subprocess.Popen(
        [sys.executable, "-m", "p3dx.tools.cli", "emulate", "--robots", "2", "--tcp", "0",
         "--pty", prefix, "--name", "emu", "--pace", "9600", "--usb-latency-ms", "16",
         "--loop-stats", str(stats)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline().strip() for _ in range(3)]
        assert lines[2] == "ready", lines
        assert lines[0].startswith("robot 0 emu1: tcp 127.0.0.1:")
        assert f"pty {prefix}0 -> /dev/" in lines[0] and f"pty {prefix}1" in lines[1]
        port = int(lines[1].split("tcp 127.0.0.1:")[1].split()[0])
        tr = TcpTransport("127.0.0.1", port)
        aria = AriaClient(tr)
        aria.connect()
        assert aria.name == "emu2"
        for k in range(3):  # ARIA answers the next SIP with each new velocity
            aria.set_vel(100 + 10 * k)
            aria.run(0.25)
        tr.close()
        assert os.path.islink(prefix + "0")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        assert not os.path.lexists(prefix + "0") and not os.path.lexists(prefix + "1")
        import json

        robots = json.loads(stats.read_text())["robots"]
        assert [r["name"] for r in robots] == ["emu1", "emu2"]
        lat, floor = robots[1]["latency_s"], robots[1]["floor_s"]
        assert len(lat) >= 3
        # at 9600 a SIP and a 9-byte VEL take >= 50 ms; the adapter adds up to 16 ms each way
        assert all(0.05 < f <= x < f + 0.032 + 0.05 for x, f in zip(lat, floor, strict=True))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_cli_reports_bad_world_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("robots: [{faults: {drop_p: -1}}]\n")
    proc = subprocess.run(
        [sys.executable, "-m", "p3dx.tools.cli", "emulate", "--world", str(bad)],
        capture_output=True, text=True, timeout=30,
    )
    assert proc.returncode == 2
    assert "drop_p" in proc.stderr and str(bad) in proc.stderr
    assert "Traceback" not in proc.stderr


def test_advance_due_lists_only_robots_with_bytes() -> None:
    world = World(4)
    open_robot(world, 1, 0.0)
    open_robot(world, 3, 0.05)
    got = []
    while (t := world.next_deadline()) <= 0.5:
        got += [(round(t, 3), i) for i, _ in world.advance_due(t)]
    assert got == [(0.1, 1), (0.15, 3), (0.2, 1), (0.25, 3), (0.3, 1), (0.35, 3), (0.4, 1),
                   (0.45, 3), (0.5, 1)]


def test_bench_scenario_runs_and_its_integration_step_costs_nothing_visible() -> None:
    from p3dx.tools.bench_emulator import _drive

    wall, cpu, poses, nbytes = _drive(2, 3.0)
    _, _, fine, _ = _drive(2, 3.0, max_step_s=0.002)
    assert nbytes > 2 * 30 * 40 and wall > 0 and cpu > 0
    assert poses[0][0] > 0.3 and poses[1] != poses[0]
    assert max(math.dist(a[:2], b[:2]) for a, b in zip(poses, fine, strict=True)) < 1e-6


def test_the_project_driver_core_finds_the_baud_and_drives_in_lockstep() -> None:
    # The driver core (p3dx.driver) against a serial robot left at 19200: silence at 9600,
    # the CLOSE sweep, the hunt, HOSTBAUD to 38400, then driving: all through garbled bytes
    # wherever the two ends disagree.
    from p3dx.driver import DriverCore

    world = World([RobotSpec(link="serial", default_baud=19200)])
    core = DriverCore(link="serial", baud=9600)
    world.set_client_baud(0, core.baud)
    t = 0.0
    core.start(t)
    driving_since = None
    while t < 8.0:
        while out := core.poll(t):
            world.set_client_baud(0, core.baud)  # the shell applies the baud, then writes
            core.feed(world.feed(0, out, t), t)
        world.set_client_baud(0, core.baud)
        t = max(t, min(world.next_deadline(), core.next_deadline()))
        for data in world.advance(t):
            if data:
                core.feed(data, t)
        if core.connected and driving_since is None:
            driving_since = t
            core.enable_motors(t)
        if driving_since is not None:
            core.set_velocity(0.3, math.radians(20), t)
    assert driving_since is not None and 2.0 < driving_since < 5.0
    assert core.baud == 38400 and world.robot(0).host_baud == 38400
    _, down = world.pipes(0)
    assert down is not None
    while (t := down.next_delivery()) < math.inf:  # the last SIP is still on the wire
        for data in world.advance(t):
            core.feed(data, t)
    x, y, yaw = world.robot(0).odometry()
    assert core.state is not None
    assert core.state.pose == pytest.approx((x, y, yaw), abs=0.01)
    assert x > 0.5 and yaw > math.radians(40)
    up, _ = world.pipes(0)
    assert up is not None and up.garbled > 0
