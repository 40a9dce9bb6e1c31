"""What a daemon remembers of the fleet's commands, pure: the e-stops it knows
(:class:`EStopLatch`) and the starts it received (:class:`StartLedger`). No clock is compared
with another computer's: commands are told apart by their ids, ordered by arrival (and, for
one sender's starts, by that sender's own clock)."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass

#: how many e-stop and start ids a daemon remembers (the oldest are forgotten first)
MEMORY = 256


class EStopLatch:
    """The e-stops a daemon knows, each latched until a start clears it.

    An e-stop is known by its id. One not known yet latches, whoever delivers it: the
    operator's command, or a peer's state carrying it (the daemon was away when it was
    issued). A known one delivered again changes nothing (a re-sent copy, a replay). Only a
    start that names the latched e-stop in its ``clears`` clears it, and every e-stop latched
    before it: a network peer's state never clears anything."""

    def __init__(self, memory: int = MEMORY) -> None:
        self.memory = memory
        #: id -> None while latched, else the id of the start that cleared it
        self._known: OrderedDict[str, str | None] = OrderedDict()
        #: the latest e-stop known (what this daemon's state carries)
        self.latest: str | None = None
        #: the e-stop latched now (None: none)
        self.latched: str | None = None

    def status(self, estop_id: str) -> str:
        """``new``, ``latched`` or ``cleared`` (by a start since)."""
        if estop_id not in self._known:
            return "new"
        return "latched" if self._known[estop_id] is None else "cleared"

    def cleared_by(self, estop_id: str) -> str | None:
        return self._known.get(estop_id)

    def latch(self, estop_id: str) -> bool:
        """Latch ``estop_id``; False if it was known already (nothing changes)."""
        if estop_id in self._known:
            return False
        self._remember(estop_id, None)
        self.latest = self.latched = estop_id
        return True

    def allows(self, clears: Iterable[str]) -> bool:
        """Whether a start that names ``clears`` may run here: nothing is latched, or it
        names the e-stop latched."""
        return self.latched is None or self.latched in set(clears)

    def clear(self, start_id: str, clears: Iterable[str]) -> list[str]:
        """Start ``start_id`` (which names ``clears``) is installed: every latched e-stop is
        cleared by it, and the ones it names that were not known are known as cleared (a
        peer still carrying one does not latch this daemon). Returns those it cleared."""
        done = [i for i, by in self._known.items() if by is None]
        for i in done:
            self._known[i] = start_id
        for i in clears:
            if i not in self._known:
                self._remember(i, start_id)
                self.latest = self.latest or i
        self.latched = None
        return done

    def _remember(self, estop_id: str, value: str | None) -> None:
        self._known[estop_id] = value
        self._known.move_to_end(estop_id)
        while len(self._known) > self.memory:
            # the oldest cleared one goes first: a latched e-stop is never forgotten
            victim = next((i for i, by in self._known.items()
                           if by is not None and i != self.latest), None)
            del self._known[victim if victim is not None else next(iter(self._known))]


@dataclass(frozen=True)
class _Seen:
    sender: str
    t: float


class StartLedger:
    """The starts a daemon received, by id: a start installed supersedes, for good, every
    start received before it; one of those sent again is refused (a replay, or a copy held
    up in the network), as is a start that its own sender stamped before a newer start of
    its that this daemon received (one sender's clock compared only with itself)."""

    def __init__(self, memory: int = MEMORY) -> None:
        self.memory = memory
        #: id -> who sent it, and the id of the start that superseded it (None: not)
        self._seen: OrderedDict[str, tuple[_Seen, str | None]] = OrderedDict()
        #: per sender, its newest start received: (its time by the sender's clock, id)
        self._newest: OrderedDict[str, tuple[float, str]] = OrderedDict()

    def refusal(self, start_id: str, sender: str, t: float) -> str | None:
        """Why a start must be refused (None: it may go on)."""
        entry = self._seen.get(start_id)
        if entry is not None and entry[1] is not None:
            return (f"mission {start_id}: superseded by start {entry[1]} received after it; "
                    "a superseded start never runs again")
        newest = self._newest.get(sender)
        if entry is None and newest is not None and t < newest[0]:
            return (f"mission {start_id}: {sender} sent it before its start {newest[1]} "
                    "received earlier (a replayed start? a clock stepped back?); refused")
        return None

    def received(self, start_id: str, sender: str, t: float) -> None:
        if start_id not in self._seen:
            self._seen[start_id] = (_Seen(sender, t), None)
            while len(self._seen) > self.memory:
                self._seen.popitem(last=False)
        newest = self._newest.get(sender)
        if newest is None or t > newest[0]:
            self._newest[sender] = (t, start_id)
            self._newest.move_to_end(sender)
            while len(self._newest) > self.memory:
                self._newest.popitem(last=False)

    def installed(self, start_id: str) -> None:
        """``start_id`` runs now: every other start received supersedes."""
        for i, (seen, by) in list(self._seen.items()):
            if i != start_id and by is None:
                self._seen[i] = (seen, start_id)

    def __contains__(self, start_id: object) -> bool:
        return start_id in self._seen
