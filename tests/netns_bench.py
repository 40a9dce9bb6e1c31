"""The README's fleet figures on a network of namespaces (`tests/netns.py`): per network
condition (quiet; 5 % loss on every robot's link; the leader r1 and the follower r3 behind
100-200 ms), the e-stop's latency to the last robot's firmware (from ``p3dx fleet estop``
putting it on the bus; p50 and p99 of ``--repeat`` e-stops) and the robots it missed, and
the formation error of a watched mission (``p3dx fleet start``'s figures: the largest
steady-state error of any robot); and, on the quiet network, how long the robot cut off by a
partition takes to stand still (a follower, the leader).

    sudo python tests/netns_bench.py [--repeat N] [--json FILE]

Needs root (network namespaces, iptables); takes about a minute per 10 repetitions and
condition. Not a test: the figures are measured, the tests assert behaviour.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from netns import (
    Fleet,
    Lab,
    estop_verdict,
    mission_here,
    reset,
    start_mission,
    still,
)

from p3dx.control.mission import load_mission
from p3dx.paths import fixture

HOOKED_ESTOP = r"""
import json, sys, time
import p3dx.fleet.bus as B
first = []
publish = B.Bus.publish
def timed(self, key, payload):
    if key.endswith("/mission") and not first:
        first.append(time.time())
    return publish(self, key, payload)
B.Bus.publish = timed
from p3dx.tools.cli import main
code = main(["fleet", "--config", sys.argv[1], "estop"])
print(json.dumps({"t_publish": first[0] if first else None, "code": code}))
"""

CONDITIONS = ("quiet", "loss 5 %", "r1, r3 behind 100-200 ms")


def apply(f: Fleet, condition: str) -> None:
    if condition == "loss 5 %":
        for h in f.hosts.values():
            f.lab.loss(h, 0.05)
    elif condition.startswith("r1, r3 behind"):
        f.relays["r1"].set_delay(0.1, 0.2)
        f.relays["r3"].set_delay(0.1, 0.2)


def estop_once(f: Fleet, script: Path) -> dict[str, Any]:
    start_mission(f, 30.0)
    time.sleep(1.0)
    run = f.lab.run(f.operator, [sys.executable, str(script), str(f.fleet_file)], timeout=60)
    out = json.loads(run.stdout.strip().splitlines()[-1])
    _, missed = estop_verdict(run.stdout)
    t0 = out["t_publish"]
    time.sleep(1.0)
    got = {n: f.truth(n).first("E_STOP", t0) for n in f.names}
    reached = [t - t0 for t in got.values() if t is not None]
    return {"last_s": max(reached) if len(reached) == len(got) else None,
            "missed": sorted(missed), "not_stopped": sorted(n for n, t in got.items()
                                                            if t is None)}


def formation_error_mm(f: Fleet) -> float | None:
    run = f.cli("start", str(mission_here(f, 15.0, "bench")), "--in", "1", timeout=120)
    m = re.search(r"^\s+all\s+([0-9.]+)", run.stdout, re.M)
    return float(m.group(1)) if m else None


def stop_after_cut_s(f: Fleet, robot: str) -> float | None:
    start_mission(f, 30.0)
    time.sleep(3.0)
    t_cut = f.lab.cut(f.hosts[robot])
    ok = f.wait(lambda: still(f, robot, 1.0), 10.0)
    f.lab.heal(f.hosts[robot])
    tr = f.truth(robot)
    if not ok:
        return None
    after = (tr.t > t_cut) & (np.abs(tr.s[:, 3]) >= 0.02)
    last = float(tr.t[after][-1]) if after.any() else t_cut
    return last - t_cut


def percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=10)
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args()
    mission = load_mission(fixture("missions", "exp-line.yaml"))
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as d, Lab(Path(d)) as lab:
        f = Fleet(lab, mission)
        f.start_daemons()
        script = Path(d) / "estop.py"
        script.write_text(HOOKED_ESTOP)
        for condition in CONDITIONS:
            runs = []
            for _ in range(args.repeat):
                apply(f, condition)
                runs.append(estop_once(f, script))
                reset(f)
            apply(f, condition)
            error = formation_error_mm(f)
            reset(f)
            last = [r["last_s"] for r in runs if r["last_s"] is not None]
            results[condition] = {
                "estops": len(runs), "reached_all": len(last),
                "missed": sum(bool(r["missed"] or r["not_stopped"]) for r in runs),
                "latency_p50_ms": None if not last else round(percentile(last, 50) * 1000, 1),
                "latency_p99_ms": None if not last else round(percentile(last, 99) * 1000, 1),
                "formation_ss_max_mm": error}
            print(condition, results[condition], flush=True)
        for robot, role in (("r3", "follower"), ("r1", "leader")):
            t = stop_after_cut_s(f, robot)
            reset(f)
            results[f"cut of the {role} {robot}: still after s"] = \
                None if t is None else round(t, 2)
            print(robot, role, t, flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
