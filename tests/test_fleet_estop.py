"""E-stop and stop as acknowledged, latched, re-sent commands that do not depend on clocks
(issue 18): the CLI sends to every robot its fleet file lists and names the ones that did not
acknowledge; a daemon cut off during an e-stop learns it from its peers' states when the link
is back; an e-stop is known by its id, not by the time its sender's clock gave it; a start
that does not name the latched e-stop is refused, a superseded start replayed is refused.
Step by step in this process first (fake robot and bus), then with real Zenoh sessions on
loopback and emulated robots (`fleet_helpers.LoopbackFleet`)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from fleet_helpers import MISSION, TEXT, LoopbackFleet, control, make_daemon, sip, wait

from p3dx import fleet as FL
from p3dx.fleet.latch import EStopLatch, StartLedger


def _peer_state(sender: str, estop: str | None, *, t: float | None = None,
                instance: str = "peer-1") -> bytes:
    t = time.time() if t is None else t
    start = MISSION.robots[["r1", "r2", "r3"].index(sender)].start
    return FL.encode(FL.StateMsg(sender, t, 1, t - 0.01, (start[0], start[1], start[2], 0.0, 0.0),
                                 0.2, "idle", estop=estop, instance=instance, up_s=5.0))


# ---------------------------------------------------------------------------------------------
# The rules, pure


def test_the_latch_latches_each_estop_once_and_only_a_start_naming_it_clears_it() -> None:
    latch = EStopLatch(memory=4)
    assert latch.latch("e1") and latch.latched == "e1" and latch.latest == "e1"
    assert not latch.latch("e1")  # a copy: nothing new
    assert not latch.allows(()) and not latch.allows(("e0",)) and latch.allows(("e1",))
    assert latch.clear("s1", ("e1",)) == ["e1"]
    assert latch.latched is None and latch.status("e1") == "cleared"
    assert not latch.latch("e1")  # a replay of a cleared one does not latch again
    # A start naming e-stops this daemon never saw: known as cleared, a peer carrying one
    # later does not latch it.
    latch.clear("s2", ("e9",))
    assert latch.status("e9") == "cleared" and not latch.latch("e9")
    # Bounded memory: the cleared ones are forgotten first, the latched one never.
    latch.clear("s3", tuple(f"x{i}" for i in range(10)))
    assert len(latch._known) == 4
    latch.latch("e3")
    latch.clear("s4", ())
    latch.latch("e4")
    latch.clear("s5", tuple(f"y{i}" for i in range(10)))
    latch.latch("e5")
    assert len(latch._known) == 4 and latch.latched == "e5" and latch.status("e5") == "latched"


def test_a_start_superseded_stays_superseded() -> None:
    ledger = StartLedger()
    ledger.received("m-1", "alice", 100.0)
    ledger.received("m-2", "alice", 200.0)
    assert ledger.refusal("m-1", "alice", 100.0) is None  # nothing installed yet
    ledger.installed("m-2")
    assert "superseded by start m-2" in ledger.refusal("m-1", "alice", 100.0)
    assert ledger.refusal("m-2", "alice", 200.0) is None  # its own re-sent copies
    # never seen here, but its sender sent it before a start of its received here
    assert "before its start m-2" in ledger.refusal("m-0", "alice", 50.0)
    assert ledger.refusal("m-0", "bob", 50.0) is None  # another sender's clock: not compared
    assert ledger.refusal("m-3", "alice", 300.0) is None


# ---------------------------------------------------------------------------------------------
# The daemon, step by step (fake robot and bus)


def test_an_estop_from_an_operator_whose_clock_is_ahead_is_obeyed() -> None:
    """Refused before ("rejected (clock) ... in the future") by a daemon 3.5 s behind."""
    d, fake, bus = make_daemon("r1")
    try:
        d.on_control(FL.encode(FL.EStopMsg("op", time.time() + 3.5, 1, id="e-ahead")),
                     "p3dx/f/mission", time.time())
        assert d.estopped and fake.commands()[-1] == ("e_stop",)
        assert d.counters.total_rejected == 0
        # and from one far behind (an e-stop held up somewhere is still an e-stop)
        d2, fake2, _ = make_daemon("r2")
        try:
            d2.on_control(FL.encode(FL.EStopMsg("op", time.time() - 3600, 1, id="e-late")),
                          "p3dx/f/mission", time.time())
            assert d2.estopped and fake2.commands()[-1] == ("e_stop",)
        finally:
            d2.close()
    finally:
        d.close()


def test_a_peer_state_carrying_an_unknown_estop_latches_it_and_never_clears_one() -> None:
    d, fake, bus = make_daemon("r2")
    try:
        now = time.time()
        sip(d, now - 0.05, *MISSION.robots[1].start)
        control(d, FL.StartMsg("cli", now, 1, "m-1", now, TEXT))
        assert d.role is not None
        peers = bus.subs["p3dx/f/*/state"]
        # A peer's state stamped by a clock far off still delivers its e-stop.
        peers(_peer_state("r3", "e-away", t=now + 30.0), "p3dx/f/r3/state", time.time())
        assert d.estopped and d.role is None and fake.commands()[-1] == ("e_stop",)
        sip(d, time.time(), *MISSION.robots[1].start)
        assert bus.states()[-1].mode == "estop" and bus.states()[-1].estop == "e-away"
        # Peers' states never clear it (one without an e-stop, one with another known one).
        peers(_peer_state("r3", None), "p3dx/f/r3/state", time.time())
        assert d.estopped
        # A start that does not name it is refused; one that names it clears it.
        t = time.time()
        control(d, FL.StartMsg("cli", t, 2, "m-2", t, TEXT))
        assert d.estopped and "e-stop e-away is latched" in bus.events()[-1].text
        assert bus.events()[-1].level == "error"
        control(d, FL.StartMsg("cli", t, 3, "m-3", t, TEXT, clears=("e-away",)))
        assert not d.estopped and d.role is not None
        # The same e-stop carried again by a peer (it still carries the latest it knows),
        # or re-sent by the operator: known, cleared, nothing happens.
        peers(_peer_state("r3", "e-away"), "p3dx/f/r3/state", time.time())
        control(d, FL.EStopMsg("op", time.time(), 9, id="e-away"))
        assert not d.estopped and d.role is not None
        assert "cleared by start m-3" in bus.events()[-1].text
        # Its own state on the bus is not a peer's.
        own = bus.states()[-1]
        peers(FL.encode(FL.StateMsg("r2", time.time(), 1, time.time(), own.state, 0.2, "track",
                                    estop="e-own", instance=d.instance)),
              "p3dx/f/r2/state", time.time())
        assert not d.estopped
    finally:
        d.close()


def test_a_leader_state_with_an_unknown_estop_stops_the_follower_before_it_is_used() -> None:
    d, fake, bus = make_daemon("r2")
    try:
        now = time.time()
        sip(d, now - 0.03, *MISSION.robots[1].start)
        control(d, FL.StartMsg("cli", now, 1, "m-1", now, TEXT))
        lead = MISSION.robots[0].start
        msg = FL.StateMsg("r1", now, 1, now, (lead[0], lead[1], lead[2], 0.3, 0.0), 0.2,
                          "track", mission="m-1", estop="e-1", instance="leader")
        bus.subs["p3dx/f/r1/state"](FL.encode(msg), "p3dx/f/r1/state", time.time())
        sip(d, now + 0.07, *MISSION.robots[1].start)
        assert d.estopped and not [c for c in fake.commands() if c[0] == "vel"], fake.commands()
    finally:
        d.close()


def test_an_estopped_daemon_whose_robot_link_drops_still_says_estop() -> None:
    """Found under load: a link lost and back after an e-stop made the state say lost, then
    stopped, while the e-stop was still latched (`fleet start` did not say it clears it)."""
    from p3dx.driver import Lost

    d, fake, bus = make_daemon("r1")
    try:
        control(d, FL.EStopMsg("op", time.time(), 1, id="e-1"))
        d._on_robot_event(Lost(0.0, "no SIP for 8 cycles", None))  # (its Reconnected
        # changes only a mode that says lost)
        sip(d, time.time(), *MISSION.robots[0].start)
        assert d.estopped and bus.states()[-1].mode == "estop"
    finally:
        d.close()


def test_a_superseded_start_replayed_is_refused() -> None:
    """Before: a start re-sent while its start time was ahead replaced the newer mission."""
    d, fake, bus = make_daemon("r1")
    try:
        now = time.time()
        sip(d, now - 0.05, *MISSION.robots[0].start)
        old = FL.StartMsg("alice", now, 1, "m-old", now + 5.0, TEXT)
        control(d, old)
        new = FL.StartMsg("alice", now + 0.1, 2, "m-new", now + 0.2, TEXT)
        control(d, new)
        assert d.mission_id == "m-new" and d.role is not None
        control(d, old)  # the replay, its start time still ahead
        assert d.mission_id == "m-new" and d.role is not None
        assert "superseded by start m-new" in bus.events()[-1].text
        assert bus.events()[-1].level == "error"
        # A start its sender stamped before m-new, never seen here: refused too.
        control(d, FL.StartMsg("alice", now - 1.0, 3, "m-older", now + 4.0, TEXT))
        assert d.mission_id == "m-new" and "received earlier" in bus.events()[-1].text
    finally:
        d.close()


# ---------------------------------------------------------------------------------------------
# Real Zenoh sessions on loopback, emulated robots, the CLI in this process


@pytest.mark.timeout(60)
def test_estop_names_every_listed_robot_that_did_not_acknowledge(tmp_path: Path,
                                                                 capsys) -> None:
    """Before: sent to the robots seen in 0.3 s, exit 0, the missing one not named."""
    with LoopbackFleet(tmp_path, only=("r1", "r2")) as h:
        code, out = h.cli(capsys, "estop", "--timeout", "1")
        assert code == 1, out
        assert "estop: accepted by r1, r2; no answer from r3" in out, out
        assert all(h.daemons[r].estopped for r in ("r1", "r2"))
        code, out = h.cli(capsys, "stop", "--timeout", "0.5")
        assert code == 1 and "no answer from r3" in out, out


@pytest.mark.timeout(90)
def test_a_leader_cut_off_during_an_estop_latches_it_when_the_link_is_back(
        tmp_path: Path, capsys) -> None:
    """Before: the cut-off leader drove on after the link came back; `fleet estop` said
    accepted by r2, r3 and exit 0."""
    with LoopbackFleet(tmp_path) as h:
        code, out = h.cli(capsys, "start", "exp-line", "--duration", "20", "--in", "0.5",
                          "--detach")
        assert code == 0, out
        r1 = h.daemons["r1"]
        assert wait(lambda: r1.mode == "track" and (r1.last_k or 0) > 10, 10.0), r1.mode
        h.cut("r1")
        code, out = h.cli(capsys, "estop", "--timeout", "1")
        assert code == 1 and "no answer from r1" in out, out
        assert h.daemons["r2"].estopped and h.daemons["r3"].estopped
        assert not r1.estopped
        t_heal = time.time()
        h.cut("r1", False)
        assert wait(lambda: r1.estopped, 3.0), r1.mode
        assert r1.mode == "estop" and r1.role is None
        e_stops = [c for c in h.commands("r1", after=t_heal) if c[1] == "E_STOP"]
        assert e_stops, h.commands("r1", after=t_heal)[-5:]
        # and the next start names it and clears it on every robot
        code, out = h.cli(capsys, "start", "exp-line", "--duration", "3", "--in", "0.5",
                          "--detach")
        assert code == 0, out
        assert "clears the e-stop latched on r1, r2, r3" in out, out
        assert wait(lambda: all(not d.estopped for d in h.daemons.values()), 3.0)


def test_estop_messages_carry_their_id_on_the_wire() -> None:
    msg = FL.EStopMsg("op", time.time(), 1, "why")
    again = FL.decode(FL.encode(msg))
    assert again == msg and msg.id.startswith("estop-")
    assert FL.EStopMsg("op", 1.7e9, 1).id != FL.EStopMsg("op", 1.7e9, 1).id
    obj = json.loads(FL.encode(msg))
    del obj["id"]
    with pytest.raises(FL.MessageError, match="'id' is missing"):
        FL.decode(json.dumps(obj).encode())
