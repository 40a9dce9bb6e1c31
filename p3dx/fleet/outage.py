"""A robot that loses its fleet stops and stays stopped, pure: the bounds, and the leader's
watch over its followers (:class:`FollowersWatch`). Nothing resumes by itself far from its
place: a follower back from an outage shorter than :data:`LEADER_GONE_S` resumes only if its
place got at most :data:`RESUME_RADIUS_M` farther from it than it was before the outage, and
at most at :data:`RESUME_SPEED_MPS` until it is as close as it was (or within
:data:`RESUME_DONE_M`) (`p3dx.fleet.role.FormationRole`); anything else ends its part.
Times are given (monotonic seconds)."""

from __future__ import annotations

from collections.abc import Iterable

#: a follower stopped for want of its leader's state this long ends its part (s); a leader
#: gone for a shorter time (a frozen process, a short cut) lets it resume, within bounds
LEADER_GONE_S = 1.0
#: a leader that heard none of its followers run the mission for this long ends its part
#: (s): every follower is gone (cut off, stopped, restarted), so nobody is formed on it
FOLLOWERS_GONE_S = 1.0
#: a follower back from an outage resumes only if its place is at most this much farther
#: from it than before the outage (m; a leader at 0.3 m/s drives 0.39 m in 1.3 s)...
RESUME_RADIUS_M = 0.5
#: ...and drives at most this fast (m/s, forward) until it is as close as it was, or within
#: RESUME_DONE_M (m)
RESUME_SPEED_MPS = 0.5
RESUME_DONE_M = 0.1
#: a gap this long between two of this daemon's own control steps means this daemon itself
#: was stalled (a frozen process): its followers' silence meanwhile is not theirs (s)
OWN_STALL_S = 0.5
#: the modes of a follower that runs its part of the mission (it may be waiting for the
#: leader: that is not gone)
RUNNING = ("waiting", "track", "posture", "leader-lost")


class FollowersWatch:
    """A leader's view of its followers: when did it last hear one run the mission?

    ``since``: the monotonic time from which silence counts (the mission's start, or the
    install if later): followers still building the mission are not gone. Only silence
    while this daemon itself ran counts (`own_step` on each of its control steps). A leader
    that never heard a follower run the mission leads alone (started so, knowingly: `p3dx
    fleet start --force`); one that heard them and lost them all ends its part."""

    def __init__(self, followers: Iterable[str], since: float) -> None:
        self.followers = frozenset(followers)
        self.last_heard: float = since
        self.heard_any = False
        self._own_last: float | None = None

    def heard(self, robot: str, mode: str, now: float) -> None:
        """A state of ``robot`` on the mission with mode ``mode`` arrived at ``now``."""
        if robot in self.followers and mode in RUNNING:
            self.last_heard = max(self.last_heard, now)
            self.heard_any = True

    def own_step(self, now: float) -> None:
        if self._own_last is not None and now - self._own_last > OWN_STALL_S:
            # This daemon did not run (frozen, starved): count silence from now.
            self.last_heard = max(self.last_heard, now)
        self._own_last = now

    def gone(self, now: float) -> bool:
        """True when its followers, once heard, were not heard running the mission for
        FOLLOWERS_GONE_S."""
        return self.heard_any and now - self.last_heard >= FOLLOWERS_GONE_S

#: another daemon heard publishing as this robot within this long is still there (s)
DUPLICATE_FRESH_S = 2.0
