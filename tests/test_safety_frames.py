"""A false frame whose checksum matches by chance can never command anything (issue 9).

The decoder accepts such a frame (1 in 65,536 false headers: inherent to the protocol's 16-bit
checksum), so the driver judges every SIP against physics: a position step the robot cannot
make in the time since the last SIP at its top speed, a heading step beyond its top rotation
rate, wheel or rotation velocities beyond the robot's top values. Such a SIP is flagged (a
`Notice`, the ``implausible_sips`` counter), never becomes a `State` (no controller sees it, the
pose does not move) and does not keep the link alive; the next good SIP carries on.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
from test_driver_core import Bench, sh_firmware

from p3dx import protocol as P
from p3dx.driver import DriverCore, Notice, State


def _replace_sip(after: int, change: Callable[[P.Sip], P.Sip]) -> Callable[[bytes], bytes]:
    """A filter on robot→client bytes: the SIP number ``after`` (counting from 1) is replaced
    by a changed SIP, re-framed with a valid checksum, as a false frame would be."""
    seen = [0]
    dec = P.Decoder("robot")

    def f(data: bytes) -> bytes:
        out = bytearray()
        for packet in dec.feed(data):
            if isinstance(packet, P.Sip):
                seen[0] += 1
                if seen[0] == after:
                    packet = change(packet)
            out += packet.encode()
        return bytes(out)

    return f


CASES: dict[str, Callable[[P.Sip], P.Sip]] = {
    "position jump": lambda s: s._replace(xpos=(s.xpos + 3000) & 0xFFFF),
    "heading jump": lambda s: s._replace(thpos=(s.thpos + 1024) % 4096),
    "wheel velocity": lambda s: s._replace(l_vel=9000, r_vel=9000),
    "rotation rate": lambda s: s._replace(rotvel=30000),
}


def _drive(bench: Bench) -> None:
    bench.connect()
    bench.core.enable_motors(bench.t)
    bench.core.set_velocity(0.3, 0.2, bench.t)

    def keep(b: Bench, st: object) -> None:
        b.core.set_velocity(0.3, 0.2, b.t)

    bench.controller = keep


@pytest.mark.parametrize("case", list(CASES))
def test_a_one_off_impossible_sip_is_flagged_and_never_used(case: str) -> None:
    clean = Bench(DriverCore(link="tcp"), sh_firmware())
    _drive(clean)
    clean.run(3.0)
    n_clean = len(clean.states)

    bench = Bench(DriverCore(link="tcp"), sh_firmware(), to_core=_replace_sip(25, CASES[case]))
    _drive(bench)
    bench.run(3.0)
    counters = bench.core.counters()
    assert counters["implausible_sips"] == 1
    assert counters["lost"] == 0
    notices = [e for e in bench.of(Notice) if "implausible SIP" in e.message]
    assert len(notices) == 1
    assert len(bench.states) == n_clean - 1  # the false one never became a state
    # the pose never jumped: every step between states is one the robot can make
    for (a, _), (b, _) in zip(bench.states, bench.states[1:], strict=False):
        assert math.hypot(b.x - a.x, b.y - a.y) < 0.1
        assert abs(math.remainder(b.yaw - a.yaw, 2 * math.pi)) < 0.2
        assert abs(b.v) < 1.0 and abs(b.w) < 2.0
    # and the run ends where the clean run ends
    last, clean_last = bench.states[-1][0], clean.states[-1][0]
    assert math.hypot(last.x - clean_last.x, last.y - clean_last.y) < 0.03


def test_a_lasting_jump_of_the_counters_is_taken_after_two_agreeing_sips() -> None:
    # The robot's counters really jumped (reset, SETO by another program): two SIPs in a row
    # agree with each other, so the driver takes the new counters as the origin and the pose
    # carries on from where it was, without a jump.
    jump = 4000
    seen = [0]
    dec = P.Decoder("robot")

    def shift(data: bytes) -> bytes:
        out = bytearray()
        for packet in dec.feed(data):
            if isinstance(packet, P.Sip):
                seen[0] += 1
                if seen[0] >= 25:
                    packet = packet._replace(xpos=(packet.xpos + jump) & 0xFFFF)
            out += packet.encode()
        return bytes(out)

    bench = Bench(DriverCore(link="tcp"), sh_firmware(), to_core=shift)
    _drive(bench)
    bench.run(3.0)
    c = bench.core.counters()
    assert c["implausible_sips"] == 1 and c["lost"] == 0
    for (a, _), (b, _) in zip(bench.states, bench.states[1:], strict=False):
        assert math.hypot(b.x - a.x, b.y - a.y) < 0.1
    assert any("counters jumped" in e.message for e in bench.of(Notice))


def test_implausible_sips_do_not_keep_the_link_alive() -> None:
    # Only false frames from some point on (every SIP a position jump): the link is Lost after
    # the usual 8 cycles, as if nothing came.
    seen = [0]
    dec = P.Decoder("robot")

    def garble(data: bytes) -> bytes:
        out = bytearray()
        for packet in dec.feed(data):
            if isinstance(packet, P.Sip):
                seen[0] += 1
                if seen[0] >= 25:
                    packet = packet._replace(xpos=(packet.xpos + 3000 * (seen[0] % 2 + 1))
                                             & 0xFFFF, l_vel=9000)
            out += packet.encode()
        return bytes(out)

    bench = Bench(DriverCore(link="tcp", reconnect=False), sh_firmware(), to_core=garble)
    _drive(bench)
    bench.run(4.0)
    assert bench.core.counters()["lost"] == 1
    assert max(e.state.seq for e in bench.events if isinstance(e, State)) == 24  # none after
