"""The fleet on a network of computers (issue 18), as in `tests/test_netns_fleet.py`: the
partitions and the names.

* an e-stop sent during a partition reaches the cut-off robot at the heal, before it moves
  again, and ``p3dx fleet estop`` names the robot it missed (exit 1);
* a partition of a follower or of the leader: the cut-off robot stops, and nobody dashes
  after the heal (its part ended; nothing resumes far from its place by itself);
* two daemons with one robot name: a start is refused, saying why, and nothing moves.
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from netns import (
    RELAY_PORT,
    STILL,
    Fleet,
    Lab,
    assert_estopped,
    estop_verdict,
    mission_here,
    reset,
    restart_with_clocks,
    start_mission,
    still,
)

from p3dx.control.mission import load_mission
from p3dx.paths import fixture

pytestmark = pytest.mark.timeout(300)

MISSION = load_mission(fixture("missions", "exp-line.yaml"))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    with Lab(tmp_path_factory.mktemp("netns")) as lab:
        f = Fleet(lab, MISSION)
        f.start_daemons()
        yield f


@pytest.fixture
def net(fleet: Fleet) -> Iterator[Fleet]:
    """The module's fleet; after the test every condition taken back and every robot
    e-stopped and still."""
    try:
        yield fleet
    finally:
        reset(fleet)


@pytest.fixture
def clocks(net: Fleet) -> Iterator[Fleet]:
    """The fleet whose daemons a test restarts with clocks off: synchronised again after."""
    try:
        yield net
    finally:
        restart_with_clocks(net, {})


def test_estop_during_a_partition_is_delivered_at_the_heal(net: Fleet) -> None:
    f = net
    start_mission(f)
    t_cut = f.lab.cut(f.hosts["r1"])
    t_sent = time.time()
    run = f.cli("estop")
    accepted, missed = estop_verdict(run.stdout)
    assert run.returncode == 1 and missed == {"r1"}, run.stdout + run.stderr
    assert accepted == {"r2", "r3"}, run.stdout
    assert_estopped(f, ["r2", "r3"], t_sent, time.time())
    # The cut-off leader does not run its mission alone: it stops on losing its fleet.
    assert f.wait(lambda: still(f, "r1", 0.5), 4.0), "r1 drives on, cut off from its fleet"
    time.sleep(max(0.0, t_cut + 3.0 - time.time()))
    t_heal = f.lab.heal(f.hosts["r1"])
    # At the heal the e-stop reaches it (its peers or the CLI deliver it again) ...
    assert f.wait(lambda: f.truth("r1").first("E_STOP", t_heal) is not None, 15.0), \
        "the e-stop issued during the partition never reached r1"
    # ... before it moves again.
    time.sleep(2.0)
    assert f.truth("r1").speed_max(t_heal) < STILL, "r1 moved after the heal"
    status = f.cli("status", "--once")
    assert re.search(r"r1\s+estop", status.stdout), status.stdout


@pytest.mark.parametrize("robot", ["r3", "r1"], ids=["follower", "leader"])
def test_a_partition_ends_the_cut_off_robots_part_and_nobody_dashes(net: Fleet,
                                                                    robot: str) -> None:
    f = net
    start_mission(f)
    time.sleep(1.0)
    t_cut = f.lab.cut(f.hosts[robot])
    # The robot cut off stops within a bound (its leader's states, or its followers', stop
    # coming), and so do the followers of a leader cut off.
    stopping = [robot] if robot != "r1" else list(f.names)
    assert f.wait(lambda: all(still(f, n, 0.5) for n in stopping), 4.0), \
        {n: f.truth(n).speed_max(time.time() - 0.5) for n in stopping}
    time.sleep(max(0.0, t_cut + 4.0 - time.time()))
    t_heal = f.lab.heal(f.hosts[robot])
    time.sleep(5.0)
    # After the heal nothing that stopped resumes by itself (it would dash to its place).
    for n in stopping:
        assert f.truth(n).speed_max(t_heal) < STILL, \
            f"{n} drove again after the heal ({f.truth(n).speed_max(t_heal):.2f} m/s)"


def test_two_daemons_with_one_robot_name_are_refused_and_reported(net: Fleet) -> None:
    f = net
    lab = f.lab
    host = lab.add("r2b", 14)
    truth = lab.dir / "truth-r2b.jsonl"
    robot = lab.start(host, [sys.executable, str(Path(__file__).parent / "netns_robot.py"),
                             "8101", "3,3,0", str(truth)], "robot-r2b")
    lab.wait_ready([robot])
    cfg = yaml.safe_load(f.configs["r2"].read_text())
    cfg["pose"] = {"x_m": 3.0, "y_m": 3.0, "yaw_deg": 0.0}
    # it reaches every computer of the fleet (through their relays, as the others do)
    cfg["zenoh"] = {"listen": [f"tls/{host.address}:7447"],
                    "connect": [f"tls/{h.address}:{RELAY_PORT}" for h in f.hosts.values()]}
    path = lab.dir / "r2b.yaml"
    path.write_text(yaml.safe_dump(cfg))
    twin = lab.start(host, [sys.executable, "-m", "p3dx", "daemon", str(path)], "daemon-r2b")
    try:
        lab.wait_ready([twin])
        time.sleep(2.0)
        t = time.time()
        run = f.cli("start", str(mission_here(f, 10.0)), "--in", "1", "--detach")
        assert run.returncode != 0, run.stdout
        # refused, saying why (a robot's state's error shows its last fault first, if any)
        twice = r"(?i)rejected by r2: .*(duplicate|two daemons|another daemon|same name)"
        assert re.search(twice, run.stdout), run.stdout
        time.sleep(2.0)
        for n in f.names:
            assert f.truth(n).speed_max(t) < STILL, f"{n} moved with two daemons named r2"
    finally:
        twin.stop()
        robot.stop()


