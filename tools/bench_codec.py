"""``p3dx bench codec``: SIP decode and encode throughput on a realistic stream, beside a plain
reference decoder written here (issue 23: the codec at least as fast as a plain decoder).

The reference is what a straightforward decoder of the same frames does and no more: hunt
``FA FB``, check the count and the checksum (``protocol.checksum`` on the frame's body), unpack
the SIP's layout with one cached ``struct`` per shape into a plain tuple. It gives tuples, not
packets: no named fields, no other packet types, no statistics, no never-raising guarantee.
``protocol.Decoder`` must match it while giving each SIP with its fields by name.

Both keep every SIP they decode (as a log reader does), so the garbage collector's share is
counted. Rates are by this process's CPU time: the machine is shared, and decoding is one busy
thread.
"""

from __future__ import annotations

import argparse
import gc
import json
import random
import statistics
import struct
import time
from collections.abc import Callable

from p3dx import protocol as P
from p3dx.tools.bench_goals import Goal, goal_lines, goals_json

GOAL_DECODE_SIPS_PER_S = 200_000
#: issue 23: decoding at least as fast as the reference decoder (aim: 2x)
GOAL_DECODE_VS_REFERENCE = 1.0


def realistic_sips(count: int, seed: int = 1) -> list[P.Sip]:
    """SIPs as a moving P3-DX sends them: full tail, a few new sonar readings each."""
    rng = random.Random(seed)
    sips = []
    x = y = 0
    th = 0
    for k in range(count):
        x = (x + rng.randint(20, 40)) & 0x7FFF
        y = (y + rng.randint(-5, 5)) & 0x7FFF
        th = (th + rng.randint(-10, 10)) % 4096
        sonar = tuple((rng.randrange(16), rng.randint(100, 5000)) for _ in range(rng.randint(2, 6)))
        sips.append(P.Sip(
            0x33, x, y, th, rng.randint(250, 350), rng.randint(250, 350), 125, 0, th, 0x1F, 0,
            sonar, 0, 0, 0, 0xFF, 0, 125 + (k & 1), 0, rng.randint(-300, 300), 0,
        ))
    return sips


class ReferenceDecoder:
    """The yardstick: a plain SIP decoder (see the module's docstring). SIPs only."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._layouts: dict[tuple[int, int], struct.Struct | None] = {}

    def feed(self, data: bytes) -> list[tuple[int, ...]]:
        buf = self._buf
        buf += data
        out = []
        pos = 0
        n = len(buf)
        while True:
            start = buf.find(b"\xfa\xfb", pos)
            if start < 0:  # keep a last FA: it may start a header
                pos = n - 1 if n and buf[n - 1] == 0xFA else n
                break
            if n - start < 3:
                pos = start
                break
            count = buf[start + 2]
            end = start + 3 + count
            if end > n:
                pos = start
                break
            body = buf[start + 3 : end - 2]
            if count < 3 or P.checksum(body) != (buf[end - 2] << 8) | buf[end - 1]:
                pos = start + 1
                continue
            if body[0] in (0x32, 0x33) and len(body) >= 20:
                layout = self._layout(len(body), body[19])
                if layout is not None:
                    out.append(layout.unpack_from(body))
            pos = end
        del buf[:pos]
        return out

    def _layout(self, size: int, n_sonar: int) -> struct.Struct | None:
        key = (size, n_sonar)
        if key not in self._layouts:
            fmt = "<BHHhhhBHhHBB" + "BH" * n_sonar
            for _, f in P.SIP_TAIL:
                if struct.calcsize(fmt + f) > size:
                    break
                fmt += f
            self._layouts[key] = struct.Struct(fmt) if struct.calcsize(fmt) <= size else None
        return self._layouts[key]


def _median_rate(fn: Callable[[], object], items: int, repeats: int) -> float:
    return _interleaved_rates({"": fn}, items, repeats)[""]


def _interleaved_rates(fns: dict[str, Callable[[], object]], items: int,
                       repeats: int) -> dict[str, float]:
    """Median rate of each, run in turns so that a busy moment of the machine hits all alike."""
    rates: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            gc.collect()
            t0 = time.process_time()
            kept = fn()
            rates[name].append(items / (time.process_time() - t0))
            del kept
    return {name: statistics.median(r) for name, r in rates.items()}


def run(args: argparse.Namespace) -> int:
    count = 20_000 if args.quick else 100_000
    repeats = 3 if args.quick else 7
    sips = realistic_sips(count)
    stream = b"".join(s.encode() for s in sips)
    chunk = 4096  # what a serial read loop hands over at a time
    chunks = [stream[i : i + chunk] for i in range(0, len(stream), chunk)]

    def decode() -> list[object]:
        decoder = P.Decoder()
        kept = [decoder.feed(c) for c in chunks]  # kept, as a log reader keeps them
        assert sum(map(len, kept)) == count
        return kept

    def reference() -> list[object]:
        decoder = ReferenceDecoder()
        kept = [decoder.feed(c) for c in chunks]
        assert sum(map(len, kept)) == count
        return kept

    def decode_and_read() -> None:
        decoder = P.Decoder()
        for c in chunks:
            for s in decoder.feed(c):
                s.xpos, s.ypos, s.thpos, s.l_vel, s.r_vel, s.battery, s.stall_bumpers  # noqa: B018
                s.flags, s.sonar, s.battery_x10, s.rotvel, s.fault_flags  # noqa: B018

    def encode() -> None:
        for s in sips:
            s.encode()

    rates = _interleaved_rates({"decode": decode, "reference": reference}, count, repeats)
    figures = {
        "sips": count,
        "bytes_per_sip": round(len(stream) / count, 1),
        "decode_sips_per_s": round(rates["decode"]),
        "reference_sips_per_s": round(rates["reference"]),
        "decode_vs_reference": round(rates["decode"] / rates["reference"], 2),
        "decode_read_fields_sips_per_s": round(_median_rate(decode_and_read, count, repeats)),
        "encode_sips_per_s": round(_median_rate(encode, count, repeats)),
        "goal_decode_sips_per_s": GOAL_DECODE_SIPS_PER_S,
    }
    met = goals(figures)
    if args.json:
        print(json.dumps(figures | goals_json(met)))
    else:
        print(f"codec: {count} SIPs ({figures['bytes_per_sip']} bytes each, 2-6 sonar readings, "
              f"full tail) in {chunk}-byte chunks, all kept; median of {repeats}, by CPU time")
        print(f"  decode                   {figures['decode_sips_per_s']:>10,} SIPs/s")
        print(f"  reference decoder        {figures['reference_sips_per_s']:>10,} SIPs/s "
              f"(plain tuples): decode is {figures['decode_vs_reference']}x it")
        print(f"  decode + read 12 fields  {figures['decode_read_fields_sips_per_s']:>10,} SIPs/s")
        print(f"  encode                   {figures['encode_sips_per_s']:>10,} SIPs/s")
        print("\n".join(goal_lines(met)))
    return 0


def goals(figures: dict) -> list[Goal]:
    """Issue 2: at least 200,000 SIPs decoded per second on one core; issue 23: at least as
    fast as the plain reference decoder."""
    return [Goal("decode", figures["decode_sips_per_s"], ">=", GOAL_DECODE_SIPS_PER_S, "SIPs/s"),
            Goal("decode vs the reference decoder", figures["decode_vs_reference"], ">=",
                 GOAL_DECODE_VS_REFERENCE, "x")]
