"""A robot that loses its fleet stops and stays stopped (issue 18): a follower whose leader
is gone longer than `LEADER_GONE_S` ends its part; one back from a shorter outage resumes only
near its place and slowly; a leader none of whose followers runs the mission any more ends
its part; nothing resumes after a partition. Two daemons of one robot name both say so and
refuse missions. The role step by step first, then the daemon with a fake robot and bus, then
real Zenoh sessions on loopback with emulated robots and a partition (`Bus.cut`)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import MISSION, PARAMS, TEXT, LoopbackFleet, control, make_daemon, sip, wait

from p3dx import fleet as FL
from p3dx.fleet.outage import (
    FOLLOWERS_GONE_S,
    LEADER_GONE_S,
    RESUME_RADIUS_M,
    RESUME_SPEED_MPS,
    FollowersWatch,
)

NOW = 1.7e9


def _role(index: int) -> FL.FormationRole:
    return FL.FormationRole(MISSION, index, start_t=NOW, phase_s=0.0, theta=PARAMS.theta,
                            a=PARAMS.a_m, v_max=1.2, w_max=5.0, accel=(2.0, 5.2))


def _aligned(state) -> FL.Aligned:
    s = tuple(float(v) for v in state)
    return FL.Aligned(s, 0.0, FL.LeaderSample(NOW, s, 0.2, NOW, NOW))  # type: ignore[arg-type]


def _lead_at(t_s: float) -> np.ndarray:
    p = MISSION.reference.sample(t_s)
    return np.array([float(p.x), float(p.y), float(p.psi), 0.3, 0.0])


def _track(role: FL.FormationRole, until_s: float) -> np.ndarray:
    """Steps with the leader on its reference and the follower exactly at its place."""
    own = None
    for k in range(int(round(until_s / 0.1))):
        t = NOW + k * 0.1
        d = role.step(t, own if own is not None else np.array([*MISSION.robots[1].start, 0, 0]),
                      _aligned(_lead_at(k * 0.1)))
        own = np.array([d.xi_d[0], d.xi_d[1], float(_lead_at(k * 0.1)[2]), 0.3, 0.0])
    return own


# ---------------------------------------------------------------------------------------------
# The role


def test_a_follower_whose_leader_is_gone_too_long_ends_its_part() -> None:
    role = _role(1)
    own = _track(role, 15.0)
    t = NOW + 15.0
    steps = []
    while not role.finished:
        steps.append(role.step(t, own, None))
        t += 0.1
        assert t < NOW + 15.0 + 3.0
    assert {d.mode for d in steps[:-1]} == {"leader-lost"}
    assert steps[-1].mode == "stopped" and steps[-1].command == (0.0, 0.0)
    assert "no usable state for" in steps[-1].end
    assert t - (NOW + 15.0) == pytest.approx(LEADER_GONE_S + 0.1, abs=0.11)
    # the leader back: nothing resumes
    assert role.step(t, own, _aligned(_lead_at(t - NOW))).mode == "done"
    assert role.step(t + 0.1, own, _aligned(_lead_at(t - NOW))).command is None


def test_a_follower_back_from_a_short_outage_resumes_near_its_place_and_slowly() -> None:
    role = _role(1)
    own = _track(role, 15.0)
    for k in range(5):  # 0.5 s without its leader, which drives on
        assert role.step(NOW + 15.0 + k * 0.1, own, None).mode == "leader-lost"
    t = NOW + 15.5
    # 0.4 m behind its place: it resumes, no faster than RESUME_SPEED_MPS
    lead = _lead_at(15.5)
    place = role.step(t, own, _aligned(lead)).xi_d
    assert np.hypot(own[0] - place[0], own[1] - place[1]) < RESUME_RADIUS_M
    behind = own.copy()
    heading = float(lead[2])
    behind[:2] = np.array(place) - 0.4 * np.array([np.cos(heading), np.sin(heading)])
    role2 = _role(1)
    _track(role2, 15.0)
    for k in range(5):
        role2.step(NOW + 15.0 + k * 0.1, behind, None)
    speeds, capped = [], []
    for k in range(40):
        d = role2.step(t + k * 0.1, behind, _aligned(_lead_at(15.5 + k * 0.1)))
        assert d.mode == "track" and d.end is None, d
        (capped if role2.resuming or k == 0 else speeds).append(d.command[0])
        # the robot does what it is told (a unicycle, for the test)
        u, w = d.command
        behind = behind + np.array([u * 0.1 * np.cos(behind[2]), u * 0.1 * np.sin(behind[2]),
                                    w * 0.1, 0.0, 0.0])
        behind[3:] = (u, w)
    assert max(capped) <= RESUME_SPEED_MPS + 1e-9 and max(capped) > 0.45, capped
    assert speeds and not role2.resuming  # back at its place: the law's own limits again


def test_a_follower_back_far_from_its_place_ends_its_part() -> None:
    """Before: it dashed 1.7-6.8 m at 0.77 m/s across the formation's area."""
    role = _role(1)
    own = _track(role, 15.0)
    for k in range(9):
        role.step(NOW + 15.0 + k * 0.1, own, None)
    far = own.copy()  # the place drove 0.27 m on meanwhile, and the robot was pushed back
    far[0] -= RESUME_RADIUS_M
    d = role.step(NOW + 15.9, far, _aligned(_lead_at(15.9)))
    assert d.mode == "stopped" and d.command == (0.0, 0.0) and role.finished
    assert f"it resumes only within {RESUME_RADIUS_M:g} m of that" in d.end


def test_the_leaders_watch_counts_only_its_running_followers_while_it_runs() -> None:
    w = FollowersWatch(["r2", "r3"], since=10.0)
    assert not w.gone(10.5) and not w.gone(100.0)  # never heard: it leads alone (--force)
    w.heard("r2", "track", 11.0)
    w.heard("r9", "track", 12.0)  # not a follower of this mission
    w.heard("r3", "stopped", 12.0)  # ended its part: not running
    assert not w.gone(11.9) and w.gone(11.0 + FOLLOWERS_GONE_S)
    # this daemon frozen for 2 s: its followers' silence meanwhile is not theirs
    w.own_step(11.2)
    w.own_step(13.2)
    assert not w.gone(13.3)
    assert not FollowersWatch([], since=0.0).gone(100.0)  # a mission of one robot


# ---------------------------------------------------------------------------------------------
# The daemon, step by step


def test_a_leader_whose_followers_all_went_silent_ends_its_part() -> None:
    d, fake, bus = make_daemon("r1")
    try:
        now = time.time()
        sip(d, now - 0.05, *MISSION.robots[0].start)
        control(d, FL.StartMsg("cli", now, 1, "m-1", now, TEXT))
        peers = bus.subs["p3dx/f/*/state"]

        def follower(name: str, mode: str = "track") -> None:
            t = time.time()
            start = MISSION.robots[int(name[1]) - 1].start
            peers(FL.encode(FL.StateMsg(name, t, 1, t, (*start, 0.0, 0.0), 0.2, mode,
                                        mission="m-1", instance=name)),
                  f"p3dx/f/{name}/state", time.time())

        end = time.monotonic() + FOLLOWERS_GONE_S + 0.5
        while time.monotonic() < end:  # its followers run: it leads on
            follower("r2")
            follower("r3", "leader-lost")
            sip(d, time.time(), *MISSION.robots[0].start)
            time.sleep(0.05)
        assert d.role is not None and bus.states()[-1].mode == "track"
        assert fake.commands()[-1][0] == "vel"
        while d.role is not None:  # silent (cut off, or gone)
            sip(d, time.time(), *MISSION.robots[0].start)
            time.sleep(0.05)
            assert time.monotonic() < end + FOLLOWERS_GONE_S + 2.0, "the leader drove on"
        assert fake.commands()[-1] == ("stop",)
        sip(d, time.time(), *MISSION.robots[0].start)
        last = bus.states()[-1]
        assert last.mode == "stopped" and "no follower heard running the mission" in last.error
        assert "start a new mission" in last.error
        follower("r2")  # back: nothing resumes
        sip(d, time.time(), *MISSION.robots[0].start)
        assert d.role is None and fake.commands()[-1] == ("stop",)
    finally:
        d.close()


def test_two_daemons_of_one_robot_name_both_say_so_and_refuse_missions() -> None:
    """Before: both drove as that robot; status showed one row."""
    d, fake, bus = make_daemon("r2")
    try:
        peers = bus.subs["p3dx/f/*/state"]
        t = time.time()
        other = FL.StateMsg("r2", t, 1, t, (*MISSION.robots[1].start, 0.0, 0.0), 0.2, "idle",
                            instance="other-one", up_s=3600.0)
        peers(FL.encode(other), "p3dx/f/r2/state", time.time())
        sip(d, time.time(), *MISSION.robots[1].start)
        err = bus.states()[-1].error
        assert "robot name r2 is used by another daemon too (instance other-one, started " \
               "before this one" in err, err
        control(d, FL.StartMsg("cli", time.time(), 1, "m-1", time.time() + 0.5, TEXT))
        assert d.role is None and bus.events()[-1].level == "error"
        assert "missions refused while both run" in bus.events()[-1].text
    finally:
        d.close()


# ---------------------------------------------------------------------------------------------
# Real Zenoh sessions on loopback, emulated robots, partitions


def _moving(h: LoopbackFleet, robot: str, after: float) -> list:
    return [c for c in h.commands(robot, after=after) if c[1] == "VEL" and c[2]["value"] != 0]


@pytest.mark.timeout(120)
def test_after_a_partition_nothing_resumes(tmp_path: Path, capsys) -> None:
    """Before: followers resumed after a partition and dashed to their places."""
    with LoopbackFleet(tmp_path) as h:
        code, out = h.cli(capsys, "start", "exp-line", "--duration", "30", "--in", "0.5",
                          "--detach")
        assert code == 0, out
        r1, r2, r3 = (h.daemons[n] for n in ("r1", "r2", "r3"))
        assert wait(lambda: all(d.mode == "track" for d in (r1, r2, r3))
                    and (r1.last_k or 0) > 20, 10.0)
        # A follower cut off for longer than the bound: its part ends, the others go on.
        h.cut("r2")
        assert wait(lambda: r2.role is None, LEADER_GONE_S + 3.0), r2.mode
        assert r2.mode == "stopped" and "no usable state" in r2.fault
        t_heal = time.time()
        h.cut("r2", False)
        time.sleep(1.0)
        assert r2.role is None and not _moving(h, "r2", t_heal + 0.2)
        assert r1.mode == "track" and r3.mode == "track"
        # The leader cut off: its last follower ends its part, and so does the leader.
        h.cut("r1")
        assert wait(lambda: r1.role is None and r3.role is None,
                    max(LEADER_GONE_S, FOLLOWERS_GONE_S) + 3.0), (r1.mode, r3.mode)
        assert "no follower heard running" in r1.fault and "no usable state" in r3.fault
        t_heal = time.time()
        h.cut("r1", False)
        time.sleep(1.0)
        for name in ("r1", "r2", "r3"):
            assert h.daemons[name].role is None and not _moving(h, name, t_heal + 0.2), name


@pytest.mark.timeout(90)
def test_a_second_daemon_of_a_robot_name_is_reported_and_refused(tmp_path: Path,
                                                                 capsys) -> None:
    import dataclasses

    from p3dx.fleet.daemon import Daemon

    with LoopbackFleet(tmp_path, only=("r1", "r2")) as h:
        cfg = dataclasses.replace(h.config("r3"), robot="r2")  # r3's robot, named r2
        twin = Daemon(cfg)
        twin.start()
        h.daemons["r2-twin"] = twin
        assert wait(lambda: twin._duplicate_text() and h.daemons["r2"]._duplicate_text(), 5.0)
        assert "started before this one" in twin._duplicate_text()
        assert "started after this one" in h.daemons["r2"]._duplicate_text()
        code, out = h.cli(capsys, "status", "--once")
        assert "robot name r2 is used by another daemon too" in out, out
        code, out = h.cli(capsys, "start", "exp-line", "--duration", "3", "--in", "1",
                          "--detach", "--force")  # r3's daemon is not there
        assert code == 1 and "rejected by r2" in out and "missions refused" in out, out
        assert all(d.role is None for d in h.daemons.values())
