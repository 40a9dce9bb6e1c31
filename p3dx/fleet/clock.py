"""Clocks measured, not assumed: each daemon's offset to each peer's wall clock, from round
trips on the bus (issue 18, item 4). Pure: times in, estimates out; no clock is read here.

Every daemon publishes a `ClockMsg` on ``p3dx/<fleet>/<robot>/clock`` twice a second: its
send time, and for each peer the send time of the last message it heard from that peer and
when it heard it (an NTP exchange in symmetric mode, carried by messages that are sent
anyway). A daemon B that hears A's message at ``t4`` (B's clock) finds in it its own message
sent at ``t1`` (B's clock), heard by A at ``t2`` and answered at ``t3`` (A's clock)::

    offset(A - B) = ((t2 - t1) + (t3 - t4)) / 2        round trip = (t4 - t1) - (t3 - t2)

The round trip bounds the error (the true offset lies within half of it of the estimate,
whatever the asymmetry of the two ways); of the recent exchanges the one with the shortest
round trip gives the estimate (`PeerClock`), as NTP does. The estimates align leader states
(a follower reads its leader's SIP time on its own clock), put a follower's mission on its
leader's clock, are reported in ``p3dx fleet status``, and a daemon refuses a start when a
mission peer's offset is beyond what the fleet tolerates (`refusal`).
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from p3dx.fleet.messages import NAME_RE, MessageError

VERSION = 1
#: how often a daemon publishes its clock message (s)
PERIOD_S = 0.5
#: exchanges kept per peer (the last 15 s at PERIOD_S), and the oldest one used (s)
WINDOW = 30
MAX_AGE_S = 30.0
#: an exchange whose reply was held longer than this is dropped (a stale echo)
MAX_HOLD_S = 5.0
MAX_CLOCK_BYTES = 8192
MAX_PEERS = 64
#: the default of ``safety.max_clock_offset_s``: a peer's clock further off than this is
#: a computer without time synchronisation, and a mission with it is refused
DEFAULT_TOLERANCE_S = 1.0


def clock_key(fleet: str, robot: str) -> str:
    return f"p3dx/{fleet}/{robot}/clock"


@dataclass(frozen=True)
class Exchange:
    """One round trip to a peer: the peer's offset (peer - here) and the round trip (s)."""

    offset_s: float
    rtt_s: float
    t_local: float  # when it completed (this clock)


def exchange(t1: float, t2: float, t3: float, t4: float) -> Exchange | None:
    """The round trip of a message sent here at ``t1``, heard by the peer at ``t2``, answered
    at ``t3`` (peer's clock) and heard back here at ``t4``; None when the times are not
    those of one round trip (a negative round trip, a reply held too long, not finite)."""
    if not all(math.isfinite(v) for v in (t1, t2, t3, t4)):
        return None
    hold = t3 - t2
    rtt = (t4 - t1) - hold
    if rtt < 0 or not 0 <= hold <= MAX_HOLD_S:
        return None
    return Exchange(((t2 - t1) + (t3 - t4)) / 2.0, rtt, t4)


@dataclass(frozen=True)
class Estimate:
    """A peer's clock: ``offset_s`` (peer - here) within ``uncertainty_s`` (half the round
    trip of the exchange it comes from), from ``samples`` exchanges, the last at ``t_local``."""

    offset_s: float
    uncertainty_s: float
    samples: int
    t_local: float

    def describe(self) -> str:
        return f"{self.offset_s:+.3f} s (±{self.uncertainty_s * 1000:.0f} ms)"


class PeerClock:
    """The recent exchanges with one peer; the estimate is the one of the shortest round
    trip among those at most ``MAX_AGE_S`` old (the least disturbed by queues and delay)."""

    def __init__(self, window: int = WINDOW) -> None:
        self._exchanges: deque[Exchange] = deque(maxlen=window)

    def add(self, ex: Exchange) -> None:
        self._exchanges.append(ex)

    def estimate(self, now: float) -> Estimate | None:
        recent = [e for e in self._exchanges if now - e.t_local <= MAX_AGE_S]
        if not recent:
            return None
        best = min(recent, key=lambda e: e.rtt_s)
        return Estimate(best.offset_s, best.rtt_s / 2.0, len(recent),
                        max(e.t_local for e in recent))


@dataclass(frozen=True)
class ClockMsg:
    """What a daemon says about clocks: its send time ``t``; per peer, ``echo`` = (the
    peer's send time of its last message heard here, when it was heard, this clock); and
    its own estimates ``offsets`` = peer -> (offset s, uncertainty s), for the status."""

    sender: str
    t: float
    echo: Mapping[str, tuple[float, float]]
    offsets: Mapping[str, tuple[float, float]]
    type: str = "clock"


def encode_clock(msg: ClockMsg) -> bytes:
    return json.dumps({"v": VERSION, "type": "clock", "sender": msg.sender, "t": msg.t,
                       "echo": {k: list(v) for k, v in msg.echo.items()},
                       "offsets": {k: list(v) for k, v in msg.offsets.items()}},
                      separators=(",", ":")).encode()


def _pairs(obj: object, where: str) -> dict[str, tuple[float, float]]:
    if not isinstance(obj, dict) or len(obj) > MAX_PEERS:
        raise MessageError("schema", f"clock: {where}: expected a mapping of at most "
                                     f"{MAX_PEERS} peers")
    out = {}
    for name, pair in obj.items():
        if not isinstance(name, str) or not NAME_RE.fullmatch(name) \
                or not isinstance(pair, list) or len(pair) != 2 \
                or not all(isinstance(v, int | float) and not isinstance(v, bool)
                           and math.isfinite(v) and abs(v) < 1e10 for v in pair):
            raise MessageError("schema", f"clock: {where}: bad entry for {name!r}")
        out[name] = (float(pair[0]), float(pair[1]))
    return out


def decode_clock(payload: bytes) -> ClockMsg:
    """A `ClockMsg`, or MessageError (reason ``schema``) for anything else."""
    if len(payload) > MAX_CLOCK_BYTES:
        raise MessageError("size", f"clock message of {len(payload)} bytes")
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise MessageError("schema", "clock: not JSON") from None
    if not isinstance(obj, dict) or obj.get("type") != "clock" or obj.get("v") != VERSION \
            or set(obj) != {"v", "type", "sender", "t", "echo", "offsets"}:
        raise MessageError("schema", "clock: expected v, type, sender, t, echo, offsets")
    sender, t = obj["sender"], obj["t"]
    if not isinstance(sender, str) or not NAME_RE.fullmatch(sender):
        raise MessageError("schema", "clock: bad sender")
    if isinstance(t, bool) or not isinstance(t, int | float) or not 1e9 < t < 1e10:
        raise MessageError("schema", "clock: bad send time")
    return ClockMsg(sender, float(t), _pairs(obj["echo"], "echo"),
                    _pairs(obj["offsets"], "offsets"))


class ClockBook:
    """One daemon's clocks: what it echoes to its peers and its estimate of each.

    `heard` takes each peer's clock message as it arrives; `outgoing` makes this daemon's
    next one. Not thread-safe by itself: the daemon calls it under one lock."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.peers: dict[str, PeerClock] = {}
        #: per peer: (its send time of its last message heard here, when heard here)
        self._heard: dict[str, tuple[float, float]] = {}
        #: the peers' own estimates, as they reported them (peer -> {other: (off, unc)})
        self.reported: dict[str, dict[str, tuple[float, float]]] = {}

    def heard(self, msg: ClockMsg, t_rx: float) -> Exchange | None:
        if msg.sender == self.name:
            return None
        if len(self._heard) >= MAX_PEERS and msg.sender not in self._heard:
            return None
        self._heard[msg.sender] = (msg.t, t_rx)
        self.reported[msg.sender] = dict(msg.offsets)
        echo = msg.echo.get(self.name)
        if echo is None:
            return None
        ex = exchange(echo[0], echo[1], msg.t, t_rx)
        if ex is not None:
            self.peers.setdefault(msg.sender, PeerClock()).add(ex)
        return ex

    def outgoing(self, now: float) -> ClockMsg:
        echo = {p: v for p, v in self._heard.items() if now - v[1] <= MAX_HOLD_S}
        offsets = {p: (e.offset_s, e.uncertainty_s) for p, e in self.estimates(now).items()}
        return ClockMsg(self.name, now, echo, offsets)

    def estimate(self, peer: str, now: float) -> Estimate | None:
        pc = self.peers.get(peer)
        return None if pc is None else pc.estimate(now)

    def estimates(self, now: float) -> dict[str, Estimate]:
        out = {}
        for peer in sorted(self.peers):
            e = self.peers[peer].estimate(now)
            if e is not None:
                out[peer] = e
        return out

    def to_local(self, peer: str, t_peer: float, now: float) -> float:
        """A time on ``peer``'s clock on this one (unchanged while it is not measured)."""
        e = self.estimate(peer, now)
        return t_peer if e is None else t_peer - e.offset_s


def refusal(book: ClockBook, peers: Iterable[str], now: float,
            tolerance_s: float) -> str | None:
    """Why a mission with ``peers`` may not start on this daemon's clock: a peer whose clock
    is off by more than ``tolerance_s`` (beyond its uncertainty too); None if none is."""
    bad = []
    for peer in peers:
        e = book.estimate(peer, now)
        if e is not None and abs(e.offset_s) - e.uncertainty_s > tolerance_s:
            bad.append(f"{peer}'s clock is {e.describe()} off this one's")
    if not bad:
        return None
    return (f"{'; '.join(bad)}: beyond the {tolerance_s:g} s the fleet tolerates "
            "(safety.max_clock_offset_s); synchronise the computers' clocks (NTP, PTP)")
