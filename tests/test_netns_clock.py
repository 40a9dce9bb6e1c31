"""`p3dx.fleet.clock`: a peer's clock offset from round trips (the network tests' clocks,
measured on the bus by the daemons). Properties first, then two books exchanging messages
over a simulated link with asymmetric delays and a clock that is off."""

from __future__ import annotations

import json
import math
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from p3dx.fleet import clock as C
from p3dx.fleet.messages import MessageError

T0 = 1.8e9
times = st.floats(-5.0, 5.0, allow_nan=False)
delays = st.floats(0.0, 0.5, allow_nan=False)


@given(times, delays, delays, st.floats(0.0, 2.0, allow_nan=False))
def test_the_true_offset_lies_within_half_the_round_trip(offset: float, up: float,
                                                         down: float, hold: float) -> None:
    t1 = T0
    t2 = t1 + up + offset  # the peer's clock is ``offset`` ahead
    t3 = t2 + hold
    t4 = t3 - offset + down
    ex = C.exchange(t1, t2, t3, t4)
    assert ex is not None
    assert ex.rtt_s == pytest.approx(up + down, abs=1e-6)
    assert abs(ex.offset_s - offset) <= ex.rtt_s / 2 + 1e-6
    if up == down:
        assert ex.offset_s == pytest.approx(offset, abs=1e-6)


def test_times_that_are_not_one_round_trip_give_no_exchange() -> None:
    assert C.exchange(T0, T0 + 1, T0 + 0.5, T0 + 1) is None  # answered before heard
    assert C.exchange(T0, T0, T0 + C.MAX_HOLD_S + 1, T0 + C.MAX_HOLD_S + 1) is None
    assert C.exchange(T0, T0 + 0.2, T0 + 0.2, T0 - 0.1) is None  # back before it left
    assert C.exchange(T0, math.nan, T0, T0) is None


def test_the_estimate_is_the_shortest_round_trips_and_ages_out() -> None:
    pc = C.PeerClock()
    pc.add(C.Exchange(0.31, 0.200, T0))
    pc.add(C.Exchange(0.30, 0.002, T0 + 1))
    pc.add(C.Exchange(0.35, 0.150, T0 + 2))
    e = pc.estimate(T0 + 2)
    assert e is not None and e.offset_s == 0.30 and e.uncertainty_s == 0.001
    assert e.samples == 3
    assert pc.estimate(T0 + 1 + C.MAX_AGE_S + 0.5).offset_s == 0.35
    assert pc.estimate(T0 + 2 + C.MAX_AGE_S + 1) is None


def _link(a: C.ClockBook, b: C.ClockBook, clock_a: float, clock_b: float, t: float,
          rng: random.Random, delay: tuple[float, float]) -> None:
    """a sends at true time t; b hears it after a random delay (true times; each book reads
    its own clock: true + its offset)."""
    msg = a.outgoing(t + clock_a)
    d = rng.uniform(*delay)
    b.heard(C.decode_clock(C.encode_clock(msg)), t + d + clock_b)


@pytest.mark.parametrize("offset", [0.3, -0.3, 3.0, -3.0, 0.0])
def test_two_daemons_measure_each_others_clock(offset: float) -> None:
    rng = random.Random(1)
    a, b = C.ClockBook("r1"), C.ClockBook("r2")
    for i in range(20):
        t = T0 + i * C.PERIOD_S
        _link(a, b, 0.0, offset, t, rng, (0.1, 0.2))  # 100-200 ms each way, at random
        _link(b, a, offset, 0.0, t + 0.25, rng, (0.1, 0.2))
    now_a, now_b = T0 + 10.5, T0 + 10.5 + offset
    ea, eb = a.estimate("r2", now_a), b.estimate("r1", now_b)
    assert ea is not None and eb is not None
    assert abs(ea.offset_s - offset) <= ea.uncertainty_s + 1e-9
    assert abs(eb.offset_s + offset) <= eb.uncertainty_s + 1e-9
    assert ea.uncertainty_s <= 0.2  # half a round trip of 200-400 ms
    assert abs(ea.offset_s - offset) < 0.06  # the asymmetry is at most 100 ms a way
    # a time on r2's clock, on r1's
    assert a.to_local("r2", T0 + 5 + offset, now_a) == pytest.approx(T0 + 5, abs=0.06)
    # what r2 reports about r1, as r1 hears it
    assert a.reported["r2"]["r1"][0] == pytest.approx(-offset, abs=0.06)
    reason = C.refusal(a, ["r2"], now_a, C.DEFAULT_TOLERANCE_S)
    if abs(offset) > 1.0:
        assert reason is not None and "r2's clock is" in reason and "NTP" in reason
    else:
        assert reason is None


def test_a_peer_not_measured_yet_is_not_a_reason_and_times_stay() -> None:
    a = C.ClockBook("r1")
    assert C.refusal(a, ["r2", "r3"], T0, 1.0) is None
    assert a.to_local("r2", T0 + 3, T0) == T0 + 3
    assert a.heard(C.ClockMsg("r1", T0, {}, {}), T0) is None  # its own message


@given(st.binary(max_size=200))
def test_junk_is_refused_as_a_message_error(payload: bytes) -> None:
    try:
        C.decode_clock(payload)
    except MessageError:
        pass


@pytest.mark.parametrize("change", [
    {"t": True}, {"t": 5}, {"sender": "a b"}, {"echo": {"r2": [1.0]}},
    {"echo": {"r2": [1.0, float("nan")]}}, {"offsets": []}, {"extra": 1}, {"v": 2},
    {"echo": {f"r{i}": [1.0, 2.0] for i in range(C.MAX_PEERS + 1)}}])
def test_malformed_clock_messages_are_refused(change: dict) -> None:
    obj = json.loads(C.encode_clock(C.ClockMsg("r1", T0, {"r2": (T0, T0)}, {})))
    obj.update(change)
    with pytest.raises(MessageError):
        C.decode_clock(json.dumps(obj).encode())
