"""``p3dx bench control``: one control step for 3 to 10,000 robots.

A control step is what the mission runs every T0 for the whole formation: eq. (30) (law
"feedforward", per-robot gains) from desired positions (``formation_control_xy``), the
velocity map, eq. (23) and the saturation. Also timed: the same step with the desired state
given as formation states ``zd`` (``formation_control``, four more cos/sin per robot), the
desired positions from the reference pose and the shape, and one 10 ms step of the plant
model for the same robots (the emulator's cost). Each figure is the median over many runs.
Goal: <= 1 ms at 10,000 robots for the control step.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from collections.abc import Callable

import numpy as np

from p3dx.control import dynamic, formation, model
from p3dx.tools.bench_goals import Goal, goal_lines, goals_json

SIZES = (3, 100, 1000, 10000)
T0 = 0.1
GOAL_MS_AT_10000 = 1.0


def _median_ms(fn: Callable[[], object], runs: int) -> float:
    fn()  # warm up
    times = []
    for _ in range(runs):
        start = time.perf_counter_ns()
        fn()
        times.append(time.perf_counter_ns() - start)
    return statistics.median(times) / 1e6


def _case(n: int, rng: np.random.Generator) -> dict[str, object]:
    shape = formation.wedge(n, 1.0)
    zd = formation.desired_formation([0.0, 0.0], 0.1, shape)
    zdn = formation.desired_formation([0.03, 0.0], 0.105, shape)
    xid = formation.desired_positions([0.0, 0.0], 0.1, shape)
    xidn = formation.desired_positions([0.03, 0.0], 0.105, shape)
    xi = xid + rng.normal(0.0, 0.2, (n, 2))
    state = np.column_stack(
        [xi, rng.uniform(-math.pi, math.pi, n), rng.uniform(0, 0.5, n), rng.uniform(-1, 1, n)]
    )
    return {
        "shape": shape,
        "zd": zd,
        "zdn": zdn,
        "xid": xid,
        "xidn": xidn,
        "state": state,
        "kx": np.full(n, 0.35),
        "ky": np.full(n, 0.35),
        "theta": np.asarray(model.THETA_PAPER),
        "a": model.A_PAPER,
        "command": np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-2, 2, n)]),
    }


def control_step(c: dict[str, object]) -> tuple[np.ndarray, np.ndarray]:
    """The timed step: eq. (30) + velocity map + eq. (23) + saturation."""
    state = c["state"]
    eta = formation.formation_control_xy(
        state[:, :2], c["xid"], c["xidn"], T0, c["kx"], c["ky"]
    )
    return _rest(c, state, eta)


def control_step_zd(c: dict[str, object]) -> tuple[np.ndarray, np.ndarray]:
    """The same with the desired state as formation states (alpha, l)."""
    state = c["state"]
    eta = formation.formation_control(state[:, :2], c["zd"], c["zdn"], T0, c["kx"], c["ky"])
    return _rest(c, state, eta)


def _rest(c: dict[str, object], state: np.ndarray, eta: np.ndarray):
    ud, wd = formation.velocity_map(eta, state[:, 2], c["a"])
    uc, wc = dynamic.dynamic_control(state, ud, wd, c["theta"], T0, 0.8, 0.8)
    return dynamic.saturate(uc, wc, 1.2, math.radians(300))


def measure(quick: bool = False) -> list[dict[str, float]]:
    rng = np.random.default_rng(0)
    rows = []
    for n in SIZES:
        c = _case(n, rng)
        runs = max(20, (20000 if n <= 100 else 200000 // n))
        if quick:
            runs = max(5, runs // 100)
        rows.append(
            {
                "robots": n,
                "control_step_ms": _median_ms(lambda c=c: control_step(c), runs),
                "control_step_zd_ms": _median_ms(lambda c=c: control_step_zd(c), runs),
                "desired_positions_ms": _median_ms(
                    lambda c=c: formation.desired_positions([0.0, 0.0], 0.1, c["shape"]), runs
                ),
                "model_step_10ms_ms": _median_ms(
                    lambda c=c: model.step(c["state"], c["command"], c["theta"], c["a"], 0.01),
                    runs,
                ),
                "runs": runs,
            }
        )
    return rows


def run(args: argparse.Namespace) -> int:
    rows = measure(quick=getattr(args, "quick", False))
    met = goals(rows)
    if getattr(args, "json", False):
        at_max = rows[-1]["control_step_ms"]
        print(json.dumps({"rows": rows, "goal_ms_at_10000": GOAL_MS_AT_10000,
                          "goal_met": at_max <= GOAL_MS_AT_10000} | goals_json(met)))
        return 0
    print(f"{'robots':>7} {'control step':>13} {'same from zd':>13} {'desired xi':>11}"
          f" {'model step':>11} {'runs':>6}")
    print(f"{'':>7} {'(eq30+map+23)':>13} {'':>13} {'':>11} {'(10 ms)':>11}")
    for r in rows:
        print(
            f"{r['robots']:>7} {r['control_step_ms']:>10.4f} ms {r['control_step_zd_ms']:>10.4f} ms"
            f" {r['desired_positions_ms']:>8.4f} ms {r['model_step_10ms_ms']:>8.4f} ms"
            f" {r['runs']:>6}"
        )
    print("\n".join(goal_lines(met, indent="")))
    return 0


def goals(rows: list[dict]) -> list[Goal]:
    """Issue 5: one control step at most 1 ms at 10,000 robots."""
    last = rows[-1]
    return [Goal(f"control step at {last['robots']:,} robots", last["control_step_ms"], "<=",
                 GOAL_MS_AT_10000, "ms")]
