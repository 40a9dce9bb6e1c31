"""``p3dx bench mission``: the mission controller's step as a lock-step mission runs it.

``p3dx run sim-eight`` in lock-step (three emulated robots through the protocol), with every
``MissionController.step`` timed by this thread's CPU clock (the machine is shared; the step is
one busy thread): eq. (30), the velocity map, the feedforward law, eq. (23), the latency
estimator with its ramp model and the stop test, for the whole formation. Goal (issue 23): no
slower than at commit ae07af9, before the ramp model and the feedforward law: 1.18 ms.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import statistics
import time

from p3dx.tools.bench_goals import Goal, goal_lines, goals_json

GOAL_STEP_MS = 1.18
MISSION = "sim-eight"


def measure(duration_s: float) -> list[float]:
    """Each step's thread CPU time (s) over ``p3dx run MISSION --duration duration_s``."""
    from p3dx.control import mission_control
    from p3dx.tools.cli import main

    cls = mission_control.MissionController
    original = cls.step
    times: list[float] = []

    def timed(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        t0 = time.thread_time()
        try:
            return original(self, *args, **kwargs)
        finally:
            times.append(time.thread_time() - t0)

    cls.step = timed  # type: ignore[method-assign]
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", MISSION, "--json", "--duration", f"{duration_s:g}"])
    finally:
        cls.step = original  # type: ignore[method-assign]
    if code != 0 or not times:
        raise RuntimeError(f"p3dx run {MISSION} failed (exit {code})")
    return times


def run(args: argparse.Namespace) -> int:
    duration = 60.0 if args.quick else 300.0
    times = measure(duration)
    ms = [1000.0 * t for t in times]
    figures = {"mission": MISSION, "steps": len(ms), "step_mean_ms": round(statistics.fmean(ms), 3),
               "step_median_ms": round(statistics.median(ms), 3),
               "goal_step_ms": GOAL_STEP_MS}
    met = goals(figures)
    if args.json:
        print(json.dumps(figures | goals_json(met)))
    else:
        print(f"mission: MissionController.step over p3dx run {MISSION} "
              f"({figures['steps']} steps, 3 robots, lock-step), by thread CPU time")
        print(f"  step  mean {figures['step_mean_ms']:.3f} ms   median "
              f"{figures['step_median_ms']:.3f} ms")
        print("\n".join(goal_lines(met)))
    return 0


def goals(figures: dict) -> list[Goal]:
    """Issue 23: the step no slower than at ae07af9 (1.18 ms)."""
    return [Goal("mission step", figures["step_mean_ms"], "<=", GOAL_STEP_MS, "ms")]
