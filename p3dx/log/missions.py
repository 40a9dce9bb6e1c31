"""The missions in MCAP logs, one at a time: what `p3dx plot` draws.

A ``p3dx run --log`` log holds one mission (its ``/mission/info``, then ``/mission/formation``
every cycle, without a mission id). A daemon's log holds every mission the robot ran while the
daemon was up, each delimited: ``/mission/info`` (its id, name, robots, ``start_t``) when the
daemon installs it, its cycles, and ``/mission/end`` (how it ended: done, stopped, estop, lost
…). Records are grouped by mission id, so a cycle logged just after the end record (a stop
racing the control step) still belongs to its mission, and logs written before the delimiters
existed are still split by the id in every cycle.

Time is the mission's own: ``t_s``, 0 at the mission's start, from every cycle record. Several
robots' daemon logs of one mission combine into one record (each robot taken from its own log),
aligned by the control step ``k``; a step nobody logged is a gap (NaN), never a straight line.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from p3dx.control.mission import RunRecord
from p3dx.errors import InputError


class MissionLogError(InputError):
    """A log that does not hold what was asked of it (message names the file)."""


@dataclass
class MissionSegment:
    """One mission as one log holds it."""

    path: str
    mission: str | None  # the mission id (None: a `p3dx run` log's single mission)
    info: dict[str, Any] | None = None  # its /mission/info (None in logs that predate it)
    end: dict[str, Any] | None = None  # its /mission/end (None: the log stops before its end)
    rows: list[dict[str, Any]] = field(default_factory=list)  # its /mission/formation records
    row_times: list[float] = field(default_factory=list)  # the log time of each row

    @property
    def name(self) -> str | None:
        return str(self.info["name"]) if self.info and self.info.get("name") else None

    @property
    def robot(self) -> str | None:
        """The robot whose daemon wrote this (None for a `p3dx run` log)."""
        if self.info and self.info.get("robot"):
            return str(self.info["robot"])
        for row in self.rows:
            if row.get("robot"):
                return str(row["robot"])
        return None

    def describe(self) -> str:
        """``exp-line (id exp-line-123, estop at 1.4 s)``: for titles and messages."""
        what = self.name or "mission"
        bits = [f"id {self.mission}"] if self.mission else []
        if self.end is not None:
            t_end = self.end.get("t_s")
            bits.append(f"{self.end.get('how', 'ended')}"
                        + (f" at {t_end:.1f} s" if isinstance(t_end, int | float) else ""))
        return f"{what} ({', '.join(bits)})" if bits else what


def read_segments(path: str | os.PathLike[str]) -> list[MissionSegment]:
    """The missions of one log in the order they started (see the module doc)."""
    from p3dx.log.mcap_log import LogFormatError, read

    path = str(path)
    segments: list[MissionSegment] = []
    latest: dict[str | None, MissionSegment] = {}  # mission id -> its latest segment
    try:
        for rec in read(path):
            if rec.topic not in ("/mission/info", "/mission/end", "/mission/formation"):
                continue
            data = rec.data
            mid = data.get("mission")
            mid = None if mid is None else str(mid)
            seg = latest.get(mid)
            if rec.topic == "/mission/info":
                # A new start (a re-sent start of the same id is never installed twice,
                # so the same id again is that mission restarted: drawn apart).
                seg = MissionSegment(path, mid, info=data)
                segments.append(seg)
                latest[mid] = seg
            elif rec.topic == "/mission/end":
                if seg is not None:
                    seg.end = data
            else:
                if seg is None:
                    seg = MissionSegment(path, mid)
                    segments.append(seg)
                    latest[mid] = seg
                seg.rows.append(data)
                seg.row_times.append(rec.t)
    except (LogFormatError, OSError) as exc:
        raise MissionLogError(str(exc)) from None
    return segments


@dataclass
class _Series:
    """One robot's cycles in one segment, by control step."""

    k: np.ndarray  # (n,) int
    t: np.ndarray  # (n,) mission time (s)
    measured: np.ndarray  # (n, 5) x, y, psi, u, w of its offset point
    xy: np.ndarray  # (n, 2) as the plot draws it (truth when the log has it)
    psi: np.ndarray  # (n,)
    xi_d: np.ndarray  # (n, 2) its desired place


def _start_time(seg: MissionSegment) -> float | None:
    """The log time of the mission's t_s = 0: its info's, else from a cycle's t_s."""
    if seg.info and seg.info.get("start_t") is not None:
        return float(seg.info["start_t"])
    for t, row in zip(seg.row_times, seg.rows, strict=True):
        if row.get("t_s") is not None:
            return t - float(row["t_s"])
    return None


def _row_time(seg: MissionSegment, i: int, start: float | None) -> float | None:
    row = seg.rows[i]
    if row.get("t_s") is not None:
        return float(row["t_s"])
    # A cycle logged as its mission was being stopped has no t_s: its log time says it.
    return seg.row_times[i] - start if start is not None else None


def _series(seg: MissionSegment) -> dict[str, _Series]:
    """Every robot a segment's cycles name (a follower's log names its leader too)."""
    rows: dict[str, list[tuple[int, float, Any, Any, Any, Any]]] = {}
    start = _start_time(seg)
    for i, row in enumerate(seg.rows):
        t = _row_time(seg, i, start)
        if t is None or row.get("k") is None:
            continue
        names = [str(n) for n in row["names"]]
        if len(names) != len(row["xy"]) and row.get("robot"):
            # Daemons before the fix logged a follower's cycle stopped during its step as
            # its robot alone, with the leader's state still first: the robot's is last.
            names = [""] * (len(row["xy"]) - 1) + [str(row["robot"])]
        for j, name in enumerate(names):
            if not name:
                continue
            rows.setdefault(name, []).append(
                (int(row["k"]), t, row["measured"][j], row["xy"][j], row["psi"][j],
                 row["xi_d"][j]))
    out = {}
    for name, items in rows.items():
        items.sort(key=lambda r: r[0])
        out[name] = _Series(
            k=np.array([r[0] for r in items]), t=np.array([r[1] for r in items], float),
            measured=np.array([r[2] for r in items], float).reshape(-1, 5),
            xy=np.array([r[3] for r in items], float).reshape(-1, 2),
            psi=np.array([r[4] for r in items], float),
            xi_d=np.array([r[5] for r in items], float).reshape(-1, 2))
    return out


@dataclass
class MissionPlot:
    """What one figure draws: the mission's record, its robots, where it came from."""

    mission: str | None
    names: list[str]
    record: RunRecord
    segments: list[MissionSegment]  # one per log that had it
    sources: dict[str, str]  # robot -> the log it was taken from

    @property
    def title(self) -> str:
        seg = self.segments[0]
        return seg.describe() if seg.name or seg.mission else Path(seg.path).stem

    @property
    def info(self) -> dict[str, Any] | None:
        return next((s.info for s in self.segments if s.info), None)


def _assemble(series: dict[str, _Series], names: Sequence[str]) -> RunRecord:
    """One record over every step from the first to the last any robot logged: a step a
    robot did not log is NaN for it (a gap in its lines), a step none logged NaN for all."""
    k0 = min(int(series[n].k[0]) for n in names)
    k1 = max(int(series[n].k[-1]) for n in names)
    size, m = k1 - k0 + 1, len(names)
    t = np.full(size, np.nan)
    xy = np.full((size, m, 2), np.nan)
    psi = np.full((size, m), np.nan)
    xi_d = np.full((size, m, 2), np.nan)
    u = np.full((size, m), np.nan)
    w = np.full((size, m), np.nan)
    # The mission time of a step: the first robot's (the leader's when it is there).
    for j in reversed(range(m)):
        s = series[names[j]]
        idx = s.k - k0
        t[idx] = s.t
    for j, name in enumerate(names):
        s = series[name]
        idx = s.k - k0
        xy[idx, j] = s.xy
        psi[idx, j] = s.psi
        xi_d[idx, j] = s.xi_d
        u[idx, j] = s.measured[:, 3]
        w[idx, j] = s.measured[:, 4]
    zero = np.zeros((size, m))
    return RunRecord(t=t, xy=xy, psi=psi, xi_d=xi_d, z=np.full((size, m, 2), np.nan),
                     zd=np.full((size, m, 2), np.nan), u=u, w=w, uc=zero, wc=zero,
                     moving=np.ones(size, bool), ref_psi=np.zeros(size))


def _order(names: Iterable[str], info: dict[str, Any] | None) -> list[str]:
    """The mission's order (leader first) where the log says it, else as first seen."""
    names = list(dict.fromkeys(names))
    listed = [str(n) for n in (info or {}).get("robots", [])]
    return [n for n in listed if n in names] + [n for n in names if n not in listed]


def mission_plot(segments: Sequence[MissionSegment]) -> MissionPlot:
    """One mission from one log, or from several robots' logs of it: each robot from its
    own log, a robot without a log of its own from the first log that names it (a
    follower's log holds its leader's state as it used it)."""
    chosen: dict[str, tuple[_Series, str]] = {}
    for own_first in (True, False):
        for seg in segments:
            for name, s in _series(seg).items():
                if name in chosen or (own_first and seg.robot not in (None, name)):
                    continue
                chosen[name] = (s, seg.path)
    if not chosen:
        seg = segments[0]
        raise MissionLogError(f"{seg.path}: {seg.describe()}: no step logged (it ended, or "
                              "the log stops, before its first step)")
    seen = [str(n) for s in segments for row in s.rows for n in row["names"]]
    names = _order([n for n in seen if n in chosen] + list(chosen),
                   next((s.info for s in segments if s.info), None))
    record = _assemble({n: chosen[n][0] for n in names}, names)
    return MissionPlot(segments[0].mission, names, record, list(segments),
                       {n: chosen[n][1] for n in names})


def missions_in(paths: Sequence[str]) -> list[list[MissionSegment]]:
    """The missions of one or several logs, in the order they first start: for each, its
    segment in every log that has it. Several logs are matched by mission id (daemon logs)."""
    per_log = [(p, read_segments(p)) for p in paths]
    for p, segs in per_log:
        if not any(s.rows or s.info for s in segs):
            raise MissionLogError(f"{p}: no /mission/formation messages (is it a mission log?)")
    if len(per_log) == 1:
        return [[s] for s in per_log[0][1]]
    for p, segs in per_log:
        if any(s.mission is None for s in segs):
            raise MissionLogError(f"{p}: a log without mission ids (p3dx run --log?): several "
                                  "logs are combined by mission id, as daemons log them")
    order: list[str] = []
    groups: dict[str, list[MissionSegment]] = {}
    for _, segs in per_log:
        for s in segs:
            assert s.mission is not None
            if s.mission not in groups:
                order.append(s.mission)
                groups[s.mission] = []
            groups[s.mission].append(s)
    return [groups[m] for m in order]


def pick(missions: list[list[MissionSegment]], which: str, where: str) -> list[MissionSegment]:
    """``which``: a mission's number (1 = the first in the log) or its id."""
    ids = [m[0].mission for m in missions]
    if which in ids:
        return missions[ids.index(which)]
    if which.isdigit() and 1 <= int(which) <= len(missions):
        return missions[int(which) - 1]
    listed = ", ".join(f"{i + 1} = {m[0].describe()}" for i, m in enumerate(missions))
    raise MissionLogError(f"{where}: no mission {which!r} (--mission takes a number or an id: "
                          f"{listed or 'none in it'})")


_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def file_part(mission: str) -> str:
    """A mission id as a piece of a file name."""
    return _UNSAFE.sub("_", mission).strip("._") or "mission"


def finite_rows(rec: RunRecord) -> np.ndarray:
    """Indices of the steps where every robot has a position (gaps left out)."""
    return np.flatnonzero(np.all(np.isfinite(rec.xy), axis=(1, 2)) & np.isfinite(rec.t))
