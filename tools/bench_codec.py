"""``p3dx bench codec``: SIP decode and encode throughput on a realistic stream."""

from __future__ import annotations

import argparse
import json
import random
import statistics
import time

from p3dx import protocol as P
from p3dx.tools.bench_goals import Goal, goal_lines, goals_json

GOAL_DECODE_SIPS_PER_S = 200_000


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


def _median_rate(fn, items: int, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        rates.append(items / (time.perf_counter() - t0))
    return statistics.median(rates)


def run(args: argparse.Namespace) -> int:
    count = 20_000 if args.quick else 100_000
    repeats = 3 if args.quick else 7
    sips = realistic_sips(count)
    stream = b"".join(s.encode() for s in sips)
    chunk = 4096  # what a serial read loop hands over at a time

    def decode() -> None:
        decoder = P.Decoder()
        n = 0
        for i in range(0, len(stream), chunk):
            n += len(decoder.feed(stream[i : i + chunk]))
        assert n == count

    def encode() -> None:
        for s in sips:
            s.encode()

    figures = {
        "sips": count,
        "bytes_per_sip": round(len(stream) / count, 1),
        "decode_sips_per_s": round(_median_rate(decode, count, repeats)),
        "encode_sips_per_s": round(_median_rate(encode, count, repeats)),
        "goal_decode_sips_per_s": GOAL_DECODE_SIPS_PER_S,
    }
    met = goals(figures)
    if args.json:
        print(json.dumps(figures | goals_json(met)))
    else:
        print(f"codec: {count} SIPs ({figures['bytes_per_sip']} bytes each), median of {repeats}")
        print(f"  decode  {figures['decode_sips_per_s']:>10,} SIPs/s")
        print(f"  encode  {figures['encode_sips_per_s']:>10,} SIPs/s")
        print("\n".join(goal_lines(met)))
    return 0


def goals(figures: dict) -> list[Goal]:
    """Issue 2: at least 200,000 SIPs decoded per second on one core."""
    return [Goal("decode", figures["decode_sips_per_s"], ">=", GOAL_DECODE_SIPS_PER_S,
                 "SIPs/s")]
