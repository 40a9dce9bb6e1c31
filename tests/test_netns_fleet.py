"""The fleet on a network of computers (issue 18): each robot's daemon and emulated robot on
a computer of its own (a network namespace, `tests/netns.py`), the operator on another, Zenoh
over mutual TLS on their addresses; loss and delay made by the kernel (iptables) and a
relay, clocks off by a shifted wall clock. Each test reproduces a defect of the issue:

* an e-stop reaches every robot's firmware on a quiet network, under 5 % loss, and with the
  leader and a follower behind 100-200 ms (it missed the slow ones, exit 0);
* clocks 0.3 s off (a follower's ahead, the leader's behind) run the formation: each daemon
  measures its peers' clocks on the bus (`p3dx.fleet.clock`), reads its leader's states on
  its own clock and starts on its leader's; ``p3dx fleet status`` shows the offsets (a
  follower 0.3 s ahead never moved, and the start said "mission done"); 3 s off, the start
  is refused saying why, and an e-stop still stops every robot (it was refused);
* a daemon's ``--listen`` cannot drop its security; a superseded start replayed is refused;
* a fleet command returns within its timeout while a robot's address does not answer (it
  waited 10 s for the link it was still opening).

The partitions' defects are `tests/test_netns_safety.py`'s. One fleet serves the module's
tests (each starts its own mission where the robots stand); the lab is taken down after the
module, on failure too. ``P3DX_NETNS_REPEAT=N`` repeats each e-stop N times (the README's
figures: ``tests/netns_bench.py``).
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections.abc import Iterator

import pytest
from netns import (
    RELAY_PORT,
    REPEAT,
    STILL,
    Fleet,
    Lab,
    assert_estopped,
    estop_verdict,
    mission_here,
    reset,
    restart_with_clocks,
    start_mission,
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


@pytest.mark.parametrize("condition", ["nominal", "loss-5%", "delay-r1-r3-100-200ms"])
def test_estop_reaches_every_robot(net: Fleet, condition: str) -> None:
    f = net
    for _ in range(REPEAT):
        if condition == "loss-5%":
            for h in f.hosts.values():
                f.lab.loss(h, 0.05)
        elif condition.startswith("delay"):
            f.relays["r1"].set_delay(0.1, 0.2)
            f.relays["r3"].set_delay(0.1, 0.2)
        start_mission(f)
        t = time.time()
        run = f.cli("estop")
        accepted, missed = estop_verdict(run.stdout)
        # Every robot of the fleet's config, whether or not it answered in the first moments.
        assert accepted | missed == set(f.names), run.stdout + run.stderr
        assert run.returncode == (0 if not missed else 1), run.stdout
        assert_estopped(f, sorted(accepted), t, time.time())
        # Under these conditions every robot can be reached within the timeout.
        assert not missed, run.stdout
        f.clear()


def _measured(status: str, robot: str, peer: str) -> float | None:
    """The offset of ``peer``'s clock that ``robot``'s daemon measured (`fleet status`)."""
    m = re.search(rf"clocks of {robot}'s peers: .*\b{peer} ([+-][0-9.]+) s", status)
    return None if m is None else float(m.group(1))


@pytest.mark.parametrize("offsets", [{"r2": 0.3}, {"r1": -0.3}],
                         ids=["follower+0.3s", "leader-0.3s"])
def test_clocks_a_few_tenths_off_are_measured_and_run_the_formation(
        clocks: Fleet, offsets: dict[str, float]) -> None:
    f = clocks
    restart_with_clocks(f, offsets)
    (off_robot, offset), = offsets.items()
    other = "r3"
    status = f.cli("status", "--once").stdout
    # measured on the bus, both ways, to a few milliseconds on this network
    assert _measured(status, other, off_robot) == pytest.approx(offset, abs=0.02), status
    assert _measured(status, off_robot, other) == pytest.approx(-offset, abs=0.02), status
    path = mission_here(f, 12.0, "clocks")
    run = f.cli("start", str(path), "--in", "1")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "mission done" in run.stdout, run.stdout
    # Every robot moved (a follower 0.3 s ahead of its leader's clock never did, and the
    # start said "mission done" all the same).
    t_end = time.time()
    for n in f.names:
        assert f.truth(n).speed_max(t_end - 12.0) > 0.1, f"{n} never moved"


@pytest.mark.parametrize("offsets", [{"r2": 3.0}, {"r1": -3.0}],
                         ids=["follower+3s", "leader-3s"])
def test_clocks_seconds_off_refuse_the_start_saying_why(clocks: Fleet,
                                                      offsets: dict[str, float]) -> None:
    f = clocks
    restart_with_clocks(f, offsets)
    t = time.time()
    run = f.cli("start", str(mission_here(f, 10.0, "clocks")), "--in", "1", "--detach")
    assert run.returncode == 1, run.stdout + run.stderr
    # every daemon sees the clock that is off; the others name it, with the offset measured
    (off_robot, offset), = offsets.items()
    for n in f.names:
        if n != off_robot:
            m = re.search(rf"rejected by {n}: .*{off_robot}'s clock is ([+-][0-9.]+) s "
                          r".*synchronise", run.stdout)
            assert m is not None, run.stdout
            seen = float(m.group(1))
            assert seen == pytest.approx(offset, abs=0.05), run.stdout
    time.sleep(2.0)
    for n in f.names:
        assert f.truth(n).speed_max(t) < STILL, f"{n} moved on a start that was refused"
    # Safety messages do not depend on the clocks agreeing: an e-stop stamped 3 s in the
    # future of r1's clock was refused ("rejected (clock) ... in the future").
    t_sent = time.time()
    run = f.cli("estop")
    assert run.returncode == 0, run.stdout + run.stderr
    assert estop_verdict(run.stdout) == (set(f.names), set())
    for n in f.names:
        assert f.truth(n).first("E_STOP", t_sent) is not None, f"{n}: e-stop refused"


def test_a_daemons_listen_option_cannot_drop_its_security(net: Fleet) -> None:
    f = net
    host = f.hosts["r3"]
    f.daemons["r3"].stop()
    try:
        run = f.lab.p3dx(host, "daemon", str(f.configs["r3"]), "--listen",
                         f"tcp/{host.address}:7449", "--connect",
                         f"tls/{f.hosts['r1'].address}:{RELAY_PORT}", timeout=20)
        # Refused before anything is opened, naming the option (a plain endpoint off
        # loopback needs TLS); never "no security".
        assert run.returncode == 2, run.stdout + run.stderr
        assert "no security" not in run.stdout
        assert "tls" in run.stderr.lower(), run.stderr
    finally:
        f.start_daemons(robots=["r3"])


_REPLAY = r"""
import json, sys, time
from p3dx import fleet as FL
from p3dx.fleet.operator import find_fleet, open_fleet
target = find_fleet(sys.argv[1])
fleet = target.fleet
text = open(sys.argv[2]).read()
w = open_fleet(target, "start", out=sys.stderr)
bus = w.bus
robots = {"r1", "r2", "r3"}
assert not w.wait_for(robots, 10.0)
w.settle(1.0)
with w.lock:
    clears = tuple(sorted({s.estop for s in w.states.values() if s.estop}))
now = time.time()
old = FL.StartMsg("alice", now, 1, "netns-old", now + 6.0, text, "", clears)
new = FL.StartMsg("alice", now + 0.01, 2, "netns-new", now + 1.0, text, "", clears)
def accepted(msg):
    w.send(msg, robots, 3.0)
    ref = f"{msg.type}:{msg.sender}:{msg.seq}"
    with w.lock:
        return sorted(r for r, (level, _) in w.answers.get(ref, {}).items() if level != "error")
out = {"old": accepted(old), "new": accepted(new)}
time.sleep(1.5)
# The superseded start, replayed verbatim (its start time still ahead).
replay = FL.encode(old)
for _ in range(3):
    bus.publish(FL.mission_key(fleet), replay)
    time.sleep(0.2)
time.sleep(5.5)
with w.lock:
    out["modes"] = {n: (s.mission, s.mode) for n, s in w.states.items()}
print(json.dumps(out))
bus.close()
"""


def test_a_superseded_start_replayed_is_refused(net: Fleet) -> None:
    f = net
    script = f.lab.dir / "replay.py"
    script.write_text(_REPLAY)
    mission = mission_here(f, 20.0)
    run = f.lab.run(f.operator, [sys.executable, str(script), str(f.fleet_file), str(mission)],
                    timeout=60)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["old"] == out["new"] == ["r1", "r2", "r3"], out
    # 5.5 s after the replay (past the old start time): every robot still on the newer one.
    assert {n: m[0] for n, m in out["modes"].items()} == \
        {n: "netns-new" for n in f.names}, out["modes"]


def test_a_fleet_command_returns_once_done_while_an_address_does_not_answer(net: Fleet) -> None:
    f = net
    f.lab.cut(f.hosts["r3"])
    verdict = "stop: accepted by r1, r2; no answer from r3"
    proc = f.lab.start(f.operator, [sys.executable, "-m", "p3dx", "fleet", "--config",
                                    str(f.fleet_file), "stop", "--timeout", "2"],
                       "fleet-stop-r3-cut", ready_line=verdict)
    assert proc.ready.wait(60.0), proc.lines + [proc.text()]
    said = time.monotonic()
    code = proc.popen.wait(60.0)
    gone = time.monotonic()
    assert code == 1, proc.lines
    # Once it has said so, it exits: its close does not wait for the link it is still
    # opening to the address that does not answer (it waited 10 s for it, every command).
    assert gone - said < 3.0, f"p3dx fleet stop exited {gone - said:.1f} s after its verdict"
