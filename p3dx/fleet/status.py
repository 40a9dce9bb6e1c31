"""What the fleet's status says, as `p3dx fleet status` and a watching `p3dx fleet start`
print it: the live table (redrawn in place on a terminal), what a running mission waits for,
and the watch of a mission until it ends, with the per-robot figures of `p3dx run`."""

from __future__ import annotations

import threading
import time
from typing import Any

#: the modes of a robot whose part of a mission is not over
RUN_MODES = ("waiting", "track", "posture", "leader-lost")


#: every line to the terminal is written whole, under this lock: Zenoh's threads print the
#: robots' events while the main thread prints its own lines and redraws the table
OUT_LOCK = threading.RLock()
#: the columns the table takes at most: an 80-column terminal wraps a line of 80 on some
#: terminals, and a line the terminal wrapped leaves stale ones when the table is redrawn
#: (the cursor goes back over the lines written, not the rows they took)
TABLE_COLUMNS = 79


def say_line(out: Any, line: str) -> None:
    """``line`` and its newline in one write (print() makes two, which another thread's
    line can come between: "starts in 0.97 smission exp-line-…")."""
    with OUT_LOCK:
        out.write(line + "\n")
        out.flush()


def wrapped(text: str, width: int = TABLE_COLUMNS) -> str:
    """Every line of ``text`` within ``width`` columns, a longer one wrapped (not cut)."""
    import textwrap

    out = []
    for line in text.split("\n"):
        if len(line) <= width:
            out.append(line)
        else:
            indent = " " * min(len(line) - len(line.lstrip()) + 4, 20)
            out += textwrap.wrap(line, width, subsequent_indent=indent,
                                 break_on_hyphens=False) or [""]
    return "\n".join(out)


class LiveTable:
    """The status table: redrawn in place on a terminal (cursor up, clear), one plain block
    per update when stdout is not one (a pipe, a log). Event lines go above it."""

    def __init__(self, out: Any) -> None:
        self.out = out
        self.tty = bool(getattr(out, "isatty", lambda: False)())
        self.drawn = 0  # lines of the table on the screen now
        self._lock = OUT_LOCK

    def show(self, text: str) -> None:
        if self.tty:  # a terminal's 80 columns; a pipe gets the lines whole
            text = wrapped(text)
        with self._lock:
            if self.tty and self.drawn:
                self.out.write(f"\x1b[{self.drawn}F\x1b[J")
            self.out.write(text + "\n")
            self.out.flush()
            self.drawn = text.count("\n") + 1 if self.tty else 0

    def above(self, line: str) -> None:
        """A line printed above the table (which is drawn again at the next update)."""
        with self._lock:
            if self.tty and self.drawn:
                self.out.write(f"\x1b[{self.drawn}F\x1b[J")
                self.drawn = 0
            self.out.write(line + "\n")
            self.out.flush()


def waiting_for(w: Any, names: list[str], mission_id: str | None) -> str:
    """What a mission waits for: robots not seen, gone, not on it (a daemon restarted
    during it never rejoins), waiting for their leader, or stopped on a fault."""
    with w.lock:
        states = {n: w.states.get(n) for n in names}
        alive = set(w.alive)
    on = [s for s in states.values() if s is not None and s.mission == mission_id]
    leader = next((s.robots[0] for s in on if s.robots), None)
    # Before every daemon installed the mission, a robot not on it yet is no news (a start
    # is refused 0.5 s late: past 1 s of mission time, one not on it never will be).
    under_way = any((s.t_s is not None and s.t_s > 1.0) or (s.k is not None and s.k >= 10)
                    for s in on)
    notes = []
    for n, st in states.items():
        who = f"leader {n}" if n == leader else n
        if n not in alive:
            notes.append(f"{who} {'not seen' if st is None else 'gone'} (daemon stopped or "
                         "unreachable)"
                         + (": its followers stop until it is back" if n == leader else ""))
        elif st is not None and mission_id and st.mission != mission_id and not under_way:
            notes.append(f"{who} not on mission {mission_id} yet")
        elif st is not None and mission_id and st.mission != mission_id:
            notes.append(f"{who} left mission {mission_id} (its daemon restarted? {st.mode}; "
                         + ("its followers stop; start a new mission)" if n == leader else
                            "the others go on without it)"))
        elif st is not None and st.mode == "leader-lost":
            notes.append(f"{n} waits for its leader")
        elif st is not None and st.mode in ("lost", "motors-off", "stalled", "estop"):
            notes.append(f"{who} {st.mode}")
    return "; ".join(notes)


def running(w: Any) -> tuple[str | None, list[str]]:
    """The one mission robots run now (None: none, or several) and its robots."""
    with w.lock:
        running = {s.mission: s.robots for s in w.states.values()
                   if s.mission and s.mode in RUN_MODES}
        seen = sorted(set(w.alive) | set(w.states))
    if len(running) != 1:
        return None, seen
    mid, robots = running.popitem()
    return mid, list(robots or seen)


def header(mission_id: str | None, waiting: str) -> str:
    line = time.strftime("%H:%M:%S") + (f"  mission {mission_id}" if mission_id else "")
    return line + (f"  waiting: {waiting}" if waiting else "")


def watch(w: Any, names: list[str], until: float, mission_id: str,
           mission: Any) -> int:
    """The live table until the mission is over, then the figures of `p3dx run`; exit code."""
    from p3dx.fleet.summary import MissionTrace

    trace = MissionTrace(mission, names)
    w.trace = (mission_id, trace)
    live = LiveTable(w.out)
    w.live = live
    started = False
    while time.time() < until:
        time.sleep(0.5)
        live.show(header(mission_id, waiting_for(w, names, mission_id)) + "\n"
                  + w.table(names))
        with w.lock:
            states = [w.states.get(n) for n in names]
        ours = [s for s in states if s is not None and s.mission == mission_id]
        if any(s.mode not in ("waiting", "idle") for s in ours):
            started = True
        # Over when no robot runs it any more: all done, or the others ended (a restarted
        # leader's followers stop for good; a robot not on it never joins it).
        if started and not any(s.mode in RUN_MODES for s in ours):
            break
    w.live = None
    with w.lock:
        final = [w.states.get(n) for n in names]
        metrics = trace.metrics()
    if metrics is not None:
        from p3dx.mission.report import report_lines

        print("\n".join(report_lines(mission, metrics,
                                      f"fleet of {len(names)} daemons (their odometry)",
                                      {"wall_s": mission.duration_s})), file=w.out)
    bad = [n for n, s in zip(names, final, strict=True) if s is None or s.mode != "done"]
    if bad:
        why = waiting_for(w, names, mission_id)
        print(f"  not done: {', '.join(bad)}" + (f" ({why})" if why else ""), file=w.out,
              flush=True)
        return 1
    print("  mission done", file=w.out, flush=True)
    return 0


