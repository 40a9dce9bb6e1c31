"""A daemon that restarts during a mission never rejoins it (its robot link, and with it the
odometry, restarted: it does not know where its robot stands in the mission's frame). It hears
from its peers' states that the mission runs without it and says so; a restarted leader ends
its followers' parts (stopped, saying why); a restarted follower leaves the others going.
In this process step by step first, then with real daemons killed (SIGKILL) and restarted
against emulated robots."""

from __future__ import annotations

import dataclasses
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import MISSION, TEXT, control, make_daemon, sip

from p3dx import fleet as FL
from p3dx.paths import fixture

ROBOTS = ("r1", "r2", "r3")


def _state(sender: str, mission: str | None, mode: str, *, t_s: float | None = 5.0,
           robots: tuple[str, ...] | None = ROBOTS) -> bytes:
    t = time.time()
    start = MISSION.robots[ROBOTS.index(sender)].start
    return FL.encode(FL.StateMsg(sender, t, 1, t - 0.01, (start[0], start[1], start[2], 0.3, 0.0),
                                 0.2, mode, mission=mission, k=None if t_s is None else 50,
                                 t_s=t_s, robots=robots))


def _here(d, name: str) -> None:
    sip(d, time.time() - 0.02, *MISSION.robots[ROBOTS.index(name)].start)


def test_a_leader_has_left_only_when_off_the_mission_for_half_a_second() -> None:
    from p3dx.fleet.restarts import LeaderPresence

    p = LeaderPresence()
    # Never seen on it, mission not a second old: its worker may still be building it.
    assert not any(p.off_mission(t, 0.9) for t in (0.0, 0.6, 5.0))
    p = LeaderPresence()
    p.on_mission()
    assert not p.off_mission(10.0, 3.0) and not p.off_mission(10.4, 3.4)
    p.on_mission()  # a state on the mission in between: a stray state, not a restart
    assert not p.off_mission(10.6, 3.6) and not p.off_mission(11.0, 4.0)
    assert p.off_mission(11.1, 4.1)
    # never seen on it, but the mission is past the time by which it would have joined
    p = LeaderPresence()
    assert not p.off_mission(0.0, 1.0) and p.off_mission(0.5, 1.5)


def test_a_follower_whose_leader_came_back_without_the_mission_stops_for_good() -> None:
    d, fake, bus = make_daemon("r2")
    try:
        now = time.time()
        _here(d, "r2")
        control(d, FL.StartMsg("cli", now, 1, "m-1", now - 0.2, TEXT))
        leader = bus.subs["p3dx/f/r1/state"]
        leader(_state("r1", "m-1", "track"), "p3dx/f/r1/state", time.time())
        _here(d, "r2")
        assert bus.states()[-1].mode == "track"
        assert bus.states()[-1].robots == ROBOTS  # what a restarted peer learns it is in
        # The leader's daemon restarted: its states are on no mission. Held 0.5 s (the
        # restarted leader hears meanwhile what it left), then this follower's part ends.
        leader(_state("r1", None, "idle", t_s=None, robots=None), "p3dx/f/r1/state",
               time.time())
        assert d.role is not None
        time.sleep(0.55)
        leader(_state("r1", None, "idle", t_s=None, robots=None), "p3dx/f/r1/state",
               time.time())
        assert d.role is None and fake.commands()[-1] == ("stop",)
        _here(d, "r2")
        last = bus.states()[-1]
        assert last.mode == "stopped" and last.mission == "m-1"
        assert "leader r1 left the mission (its daemon is on no mission, idle" in last.error
        assert [e.text for e in bus.events() if "left the mission" in e.text] == [last.error]
        # Nothing resumes it: a state of the leader on the mission again moves nothing.
        n = len(fake.commands())
        leader(_state("r1", "m-1", "track"), "p3dx/f/r1/state", time.time())
        _here(d, "r2")
        assert len(fake.commands()) == n and bus.states()[-1].mode == "stopped"
    finally:
        d.close()


def test_a_leader_installing_a_mission_after_its_follower_is_waited_for() -> None:
    d, fake, bus = make_daemon("r2")
    try:
        now = time.time()
        _here(d, "r2")
        control(d, FL.StartMsg("cli", now, 1, "m-2", now + 5.0, TEXT))
        leader = bus.subs["p3dx/f/r1/state"]
        # The leader still on its last mission (its worker builds m-2): not "left".
        for _ in range(2):
            leader(_state("r1", "m-1", "done"), "p3dx/f/r1/state", time.time())
            time.sleep(0.3)
        assert d.role is not None and bus.states()[-1].mode != "stopped"
    finally:
        d.close()


def test_an_idle_daemon_hears_that_a_mission_it_is_in_runs_without_it() -> None:
    d, fake, bus = make_daemon("r3")
    try:
        peers = bus.subs["p3dx/f/*/state"]
        _here(d, "r3")
        assert bus.states()[-1].error is None
        # Not news: a start in flight (waiting, or under a second of mission time), a
        # mission without this robot, junk.
        peers(_state("r1", "m-1", "waiting", t_s=-0.5), "p3dx/f/r1/state", time.time())
        peers(_state("r1", "m-1", "track", t_s=0.5), "p3dx/f/r1/state", time.time())
        peers(_state("r1", "m-1", "track", robots=("r1", "r2")), "p3dx/f/r1/state", time.time())
        peers(b"\x00junk", "p3dx/f/r1/state", time.time())
        _here(d, "r3")
        assert bus.states()[-1].error is None and not bus.events()
        # A follower's running state of m-1 naming r3: r3 says so, once, and moves nothing.
        for _ in range(3):
            peers(_state("r2", "m-1", "track"), "p3dx/f/r2/state", time.time())
        _here(d, "r3")
        last = bus.states()[-1]
        assert last.mode == "idle" and last.mission is None
        assert last.error.startswith("mission m-1 (robots r1, r2, r3) runs without this robot")
        assert "never joins a running mission; the others go on" in last.error
        assert [e.text for e in bus.events()] == [last.error]
        assert not fake.commands()
        # It lasts as long as the mission does: a second without news, and it is gone.
        time.sleep(1.1)
        _here(d, "r3")
        assert bus.states()[-1].error is None
        # A start of a new mission clears it for good.
        peers(_state("r2", "m-1", "track"), "p3dx/f/r2/state", time.time())
        now = time.time()
        control(d, FL.StartMsg("cli", now, 2, "m-2", now + 0.5, TEXT))
        _here(d, "r3")
        assert bus.states()[-1].error is None
    finally:
        d.close()
    # The leader's daemon hears that its followers wait for it.
    d, fake, bus = make_daemon("r1")
    try:
        bus.subs["p3dx/f/*/state"](_state("r2", "m-1", "leader-lost"), "p3dx/f/r2/state",
                                   time.time())
        _here(d, "r1")
        assert "waits for this robot, its leader" in bus.states()[-1].error
        assert "its followers stop" in bus.states()[-1].error
    finally:
        d.close()


def _speed(h, robot: str, t0: float, t1: float) -> float:
    t, s = h.world.truth_array(h.names.index(robot))
    mask = (t >= t0) & (t <= t1)
    return float(np.max(np.abs(s[mask, 3]))) if mask.any() else math.nan


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


@pytest.mark.timeout(180)
def test_daemons_killed_and_restarted_during_a_mission(tmp_path: Path) -> None:
    """kill -9 of a follower's daemon, restarted: the others go on, it says the mission runs
    without it; then of the leader's: the followers stop at once, and when it is back (not
    on the mission) they end their parts saying why; `fleet status` says what happened."""
    from p3dx.tools.bench_fleet import FleetHarness, mission_text

    mission = dataclasses.replace(MISSION, duration_s=60.0)
    (tmp_path / "m.yaml").write_text(
        mission_text(Path(fixture("missions", "exp-line.yaml")), 60.0))
    seen: dict[str, list[tuple[float, FL.StateMsg]]] = {r: [] for r in ROBOTS}

    def on_state(payload: bytes, key: str, t_rx: float) -> None:
        msg = FL.decode(payload)
        seen[msg.sender].append((t_rx, msg))

    def last(robot: str) -> FL.StateMsg:
        return seen[robot][-1][1]

    with FleetHarness(mission, tmp_path, fleet="restart", log=False) as h:
        h.bus().subscribe(f"p3dx/{h.fleet}/*/state", on_state)
        # `p3dx fleet start` watching the mission (60 s): it returns when nobody runs it.
        watch = subprocess.Popen([sys.executable, "-m", "p3dx", "fleet", "--config",
                                  str(h.fleet_config), "start", str(tmp_path / "m.yaml"), "--in",
                                  "1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True)
        try:
            assert _wait(lambda: all(seen[r] and last(r).mode == "track"
                                     and (last(r).t_s or 0) > 2.0 for r in ROBOTS), 15.0)
        except AssertionError:
            watch.kill()
            raise AssertionError(watch.communicate()[0]) from None
        mid = last("r1").mission

        # --- a follower's daemon killed and restarted: the leader and r2 go on
        h.signal("r3", signal.SIGKILL)
        r3_ready = h.restart("r3")
        assert _wait(lambda: "runs without this robot" in (last("r3").error or ""), 10.0), \
            last("r3")
        r3 = last("r3")
        assert r3.mode == "idle" and r3.mission is None and f"mission {mid} " in r3.error
        assert last("r1").mode == "track" and last("r2").mode == "track"
        status = h.cli("status", "--once")
        assert status.returncode == 0, status.stdout + status.stderr
        assert f"r3 left mission {mid} (its daemon restarted? idle; the others go on" \
            in status.stdout, status.stdout
        t_back = time.time()
        assert _wait(lambda: _speed(h, "r3", t_back, time.time()) < 0.02, 3.0)

        # --- the leader's daemon killed: its followers stop at once, wait at most
        # LEADER_GONE_S, and end their parts saying why (a restart takes longer)
        from p3dx.fleet.outage import LEADER_GONE_S

        t_kill = h.signal("r1", signal.SIGKILL)
        assert _wait(lambda: last("r2").mode == "leader-lost", 2.0), last("r2")
        assert _wait(lambda: last("r2").mode == "stopped", LEADER_GONE_S + 5.0), last("r2")
        assert "leader r1: no usable state for" in last("r2").error, last("r2").error
        assert last("r2").mission == mid
        t_restart = h.restart("r1")
        report = {
            "r3 told after ready s": round(next(t for t, m in seen["r3"] if t > r3_ready
                                                and m.error) - r3_ready, 3),
            "r2 stopped after r1 killed s": round(next(t for t, m in seen["r2"] if t > t_kill
                                                       and m.mode == "stopped") - t_kill, 3)}
        print(report)
        # back, without the mission: nobody runs it any more, nothing resumes
        assert _wait(lambda: seen["r1"] and seen["r1"][-1][0] > t_restart, 5.0)
        time.sleep(1.0)
        assert last("r1").mode == "idle" and last("r2").mode == "stopped"
        assert _speed(h, "r2", t_kill + 1.0, time.time()) < 0.02
        status = h.cli("status", "--once")
        # (a robot's error is on the line under its row: the table fits 80 columns)
        assert re.search(r"r2\s+stopped [^\n]*\n\s+error: [^\n]*leader r1: no usable state",
                         status.stdout), \
            status.stdout
        try:
            out = watch.communicate(timeout=10)[0]
        except subprocess.TimeoutExpired:
            watch.kill()
            raise AssertionError(f"fleet start still watching: {watch.communicate()[0]}") \
                from None
        assert watch.returncode == 1, out
        assert "start: accepted by r1, r2, r3" in out
        # in the header of the watch's table, while it lasted
        assert f"r3 left mission {mid} (its daemon restarted? idle" in out
        assert "leader r1 gone (daemon stopped or unreachable): its followers stop until it " \
            "is back" in out
        assert "\x1b" not in out  # not a terminal: plain lines
        assert re.search(r"not done: r1, r2, r3 \(leader r1 left mission .*its followers stop",
                         out), out[-3000:]
        h.stop_daemons()
