"""``p3dx bench emulator``: lock-step emulator speed for 3 and 100 robots, bytes included.

Each robot is driven like a formation controller drives it: after every SIP (decoded from its
bytes) the client sends a new VEL and RVEL (encoded), so the setpoint ramps change every cycle
and every byte of the protocol is made and parsed. The figure is simulated seconds per wall
second. The accuracy is the largest distance, after the run, between each robot's true pose and
the same run integrated with 1 ms steps: the error the integration step costs.
Goals: >= 300x for 3 robots, >= 10x for 100, accuracy <= 0.1 mm over 60 s.
"""

from __future__ import annotations

import argparse
import json
import math
import time

from p3dx import protocol as P
from p3dx.tools.bench_goals import Goal, goal_lines, goals_json

GOAL_X_REALTIME = {3: 300.0, 100: 10.0}
GOAL_ACCURACY_MM = 0.1


def _drive(n: int, sim_s: float, max_step_s: float | None = None
           ) -> tuple[float, float, list[tuple[float, ...]], int]:
    """Run ``n`` robots for ``sim_s`` simulated seconds; returns (wall s, CPU s, poses, bytes)."""
    from p3dx.emulator import World

    world = World(n) if max_step_s is None else World(n, max_step_s=max_step_s)
    decoders = [P.Decoder("robot") for _ in range(n)]
    counts = [0] * n
    nbytes = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    for i in range(n):
        # Handshake as a client would: SYNC0..2, OPEN, ENABLE; robots open 7 ms apart.
        t = 0.007 * i
        for cmd in (P.Sync(0), P.Sync(1), P.Sync(2), P.Open(1), P.Enable(1)):
            out = world.feed(i, cmd.encode(), t)
            nbytes += len(out)
            decoders[i].feed(out)
    while True:
        t = world.next_deadline()
        if t > sim_s:
            break
        for i, data in world.advance_due(t):
            nbytes += len(data)
            for pkt in decoders[i].feed(data):
                if isinstance(pkt, P.Sip):
                    k = counts[i] = counts[i] + 1
                    phase = 0.3 * i
                    vel = round(300.0 + 200.0 * math.sin(0.03 * k + phase))
                    rvel = round(30.0 * math.sin(0.05 * k + 1.0 + phase))
                    cmd = P.Vel(vel).encode() + P.RVel(rvel).encode()
                    nbytes += len(cmd)
                    world.feed(i, cmd, t)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return wall, cpu, [tuple(p) for p in world.true_poses(sim_s)], nbytes


def _case(n: int, sim_s: float, accuracy: bool, repeats: int) -> dict[str, float]:
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu, poses, nbytes = _drive(n, sim_s)
        walls.append(wall)
        cpus.append(cpu)
    best = min(walls)
    # Wall time is the figure asked for; CPU time says how much of it a busy machine took.
    result = {"robots": n, "sim_s": sim_s, "wall_s": round(best, 4),
              "x_realtime": round(sim_s / best, 1),
              "x_realtime_cpu": round(sim_s / max(min(cpus), 1e-9), 1), "bytes": nbytes,
              "bytes_per_wall_s": round(nbytes / best)}
    if accuracy:
        _, _, ref, _ = _drive(n, sim_s, 0.001)
        err = max(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(poses, ref, strict=True))
        result["accuracy_mm"] = err * 1000.0
    return result


def run(args: argparse.Namespace) -> int:
    quick = getattr(args, "quick", False)
    cases = [
        _case(3, 20.0 if quick else 60.0, accuracy=True, repeats=1 if quick else 3),
        _case(100, 5.0 if quick else 20.0, accuracy=not quick, repeats=1),
    ]
    for c in cases:
        c["goal_x_realtime"] = GOAL_X_REALTIME[c["robots"]]
    met = goals(cases)
    if getattr(args, "json", False):
        print(json.dumps({"bench": "emulator", "cases": cases} | goals_json(met)))
        return 0
    print("lock-step emulator: VEL+RVEL after every SIP, every SIP encoded and decoded")
    for c in cases:
        acc = f", accuracy {c['accuracy_mm']:.2g} mm" if "accuracy_mm" in c else ""
        print(f"  {c['robots']:4d} robots: {c['x_realtime']:8.1f}x real time "
              f"({c['x_realtime_cpu']:.1f}x by CPU time; "
              f"{c['sim_s']:g} s simulated in "
              f"{c['wall_s']:.3f} s, {c['bytes_per_wall_s'] / 1e6:.2f} MB/s){acc}")
    print("\n".join(goal_lines(met)))
    return 0


def goals(cases: list[dict]) -> list[Goal]:
    """Issue 3: at least 300x real time for 3 robots and 10x for 100 (wall time, protocol
    bytes included), at an integration accuracy of 0.1 mm (60 s; the quick run is shorter)."""
    out = [Goal(f"{c['robots']} robots", c["x_realtime"], ">=", GOAL_X_REALTIME[c["robots"]],
                "x real time") for c in cases]
    out += [Goal(f"accuracy, {c['robots']} robots over {c['sim_s']:g} s", c["accuracy_mm"],
                 "<=", GOAL_ACCURACY_MM, "mm") for c in cases if "accuracy_mm" in c]
    return out
