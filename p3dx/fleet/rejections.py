"""Rejected messages in a daemon's log, rate-limited, pure: a flood of them (5,000 malformed
messages a second from an authenticated peer grew the MCAP by 0.5 GB an hour, one record
each) must not fill the disk. :class:`RejectionLog` lets through, per window of
:data:`WINDOW_S`, the first rejection of each reason in full, counts the others, and gives
one summary of those per window that had any (``/fleet/rejected/summary`` in the log).
Every rejection is still counted (the state's ``rejected``). Times are given (s)."""

from __future__ import annotations

from collections import Counter
from typing import Any

#: one summary record per this many seconds at most (s)
WINDOW_S = 1.0


class RejectionLog:
    """Which rejections to log in full, and the summaries of those that were not."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = window_s
        self._start: float | None = None
        self._seen: Counter[str] = Counter()

    def add(self, reason: str, now: float) -> tuple[bool, dict[str, Any] | None]:
        """A rejection with ``reason`` at ``now``: (log it in full?, the summary of the
        window that just ended, if one is due)."""
        summary = self.flush(now)
        if self._start is None:
            self._start = now
        self._seen[reason] += 1
        return self._seen[reason] == 1, summary

    def flush(self, now: float, *, final: bool = False) -> dict[str, Any] | None:
        """The summary of the current window once it is over (or ``final``): the
        rejections not logged in full, by reason; None when there were none. A new window
        starts."""
        if self._start is None or (not final and now - self._start < self.window_s):
            return None
        seen, start = self._seen, self._start
        self._seen, self._start = Counter(), None
        suppressed = {reason: n - 1 for reason, n in seen.items() if n > 1}
        if not suppressed:
            return None
        return {"t0": start, "window_s": round(now - start, 3), "suppressed": suppressed,
                "total": sum(suppressed.values())}
