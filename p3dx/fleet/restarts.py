"""Daemon restarts during a mission, pure: a restarted daemon never rejoins (its robot link,
and with it the odometry, restarted: it does not know where its robot stands in the mission's
frame). `LeaderPresence` tells a follower when its leader has left the mission; `outside_notice`
tells a daemon on no mission that a mission it is in runs without it. Times are given."""

from __future__ import annotations

from collections.abc import Container
from dataclasses import dataclass

from p3dx.fleet.messages import StateMsg

#: a leader seen off its followers' mission this long has left it (restarted): long enough
#: for its restarted daemon to hear, from the followers' states, what it left (s)
LEADER_LEFT_S = 0.5
#: how long a peer's state saying "mission M runs, with this robot" stays news (s)
OUTSIDE_FRESH_S = 1.0
#: mission time after which a daemon not on a mission never will be (a start arrives at
#: least 0.2 s ahead and is refused 0.5 s late) (s)
JOIN_BY_S = 1.0
#: the modes of a robot whose part of a mission is not over (its mission is running)
RUNNING = ("track", "posture", "leader-lost")


@dataclass
class LeaderPresence:
    """Whether a follower's leader is on the follower's mission, from the leader's states.

    A state off the mission is normal before the leader installed it (its worker is still
    building it); after the leader was seen on it, or once the mission is `JOIN_BY_S` old,
    it means the leader's daemon left the mission: it restarted. Only a leader off the
    mission for `LEADER_LEFT_S` in a row has left (a stray state does not end a mission)."""

    seen_on_mission: bool = False
    off_since: float | None = None

    def on_mission(self) -> None:
        self.seen_on_mission = True
        self.off_since = None

    def off_mission(self, now: float, mission_time_s: float) -> bool:
        """A leader state off the mission at monotonic time ``now`` and mission time
        ``mission_time_s``; True: the leader has left the mission."""
        if not self.seen_on_mission and mission_time_s < JOIN_BY_S:
            return False
        if self.off_since is None:
            self.off_since = now
        return now - self.off_since >= LEADER_LEFT_S


def outside_notice(msg: StateMsg, me: str, known: Container[str]) -> str | None:
    """What daemon ``me``, running no mission, says on a peer's state ``msg`` of a running
    mission that lists it and that it does not know (``known``: the missions it ran, has in
    flight or cancelled); None when the state is no such news."""
    mid = msg.mission
    if mid is None or not msg.robots or me not in msg.robots or msg.sender == me \
            or msg.mode not in RUNNING or msg.t_s is None or msg.t_s < JOIN_BY_S \
            or mid in known:
        return None
    what, then = ("waits for this robot, its leader", "its followers stop") \
        if msg.robots[0] == me else ("runs without this robot", "the others go on")
    return (f"mission {mid} (robots {', '.join(msg.robots)}) {what}: this daemon is not on it "
            f"(restarted during it?) and never joins a running mission; {then}; start a new "
            "mission")
