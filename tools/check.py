"""``p3dx check MISSION``: is the mission feasible for its robots?

Along the whole mission, per robot: the controlled point's needed speed and acceleration,
the forward speed, turn rate and wheel speeds, their rates of change, and the distance to the
nearest robot, against the robots' limits (``--params`` or the built-in P3-DX params; with
``--robot NAME=URL`` the limits in force on the live robot, from its CONFIG packet). Exit 0
feasible, 1 infeasible (each exceeded limit named with its time and robot), 2 bad input.
``p3dx run`` refuses an infeasible mission with the same message unless ``--force``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from p3dx.control.feasibility import Feasibility
from p3dx.control.mission import Mission
from p3dx.mission.check import feasibility
from p3dx.tools.cli import ToolError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", help="mission YAML, or the name of a bundled one")
    p.add_argument("--params", metavar="FILE",
                   help="robot parameters (YAML or ARIA .p) for every robot of the mission")
    p.add_argument("--robot", action="append", default=[], metavar="NAME=URL",
                   help="read robot NAME's limits from the live robot at URL (its CONFIG "
                        "packet); repeat for more robots, the others use the params")
    p.add_argument("--json", action="store_true", help="print the verdict as one JSON object")


def print_report(mission: Mission, result: Feasibility, out: Any) -> None:
    print(f"mission {mission.name}: {'feasible' if result.ok else 'INFEASIBLE'} for its "
          f"robots ({mission.n_robots}, {mission.duration_s:g} s)", file=out)
    head = (f"  {'robot':<8}{'point':>7}{'point':>8}{'speed':>7}{'turn':>7}{'wheel':>7}"
            f"{'accel':>7}{'turn acc':>9}{'nearest':>9}")
    print(head, file=out)
    print(f"  {'':<8}{'m/s':>7}{'m/s2':>8}{'m/s':>7}{'rad/s':>7}{'m/s':>7}{'m/s2':>7}"
          f"{'rad/s2':>9}{'m':>9}", file=out)
    keys = ("point_speed", "point_accel", "speed", "turn_rate", "wheel", "accel", "rot_accel",
            "distance")
    widths = (7, 8, 7, 7, 7, 7, 9, 9)
    for name in result.names:
        peaks = result.peaks[name]
        print(f"  {name:<8}" + "".join(f"{peaks[k][0]:>{w}.2f}" for k, w in
                                       zip(keys, widths, strict=True)), file=out)
    first = result.peaks[result.names[0]]
    print(f"  {'limit':<8}" + "".join(f"{first[k][1 + 1]:>{w}.2f}" for k, w in
                                      zip(keys, widths, strict=True)), file=out)
    # What the columns are, under the table (it fits 80 columns): a straight line at one
    # speed needs no acceleration, and the steps at starts and stops are not counted
    # (control.feasibility), so 0.00 there is the truth, not a gap.
    print("  (each robot's largest need over the mission; nearest: its smallest distance\n"
          "  to another robot; accelerations while the reference moves: 0.00 is a constant\n"
          "  speed and turn rate; its starts and stops are steps the firmware ramps at its\n"
          "  ceiling)", file=out)
    if not result.ok:
        print(result.message(mission.source), file=out)


def run(args: argparse.Namespace) -> int:
    from p3dx.tools.run import load_robot_params, resolve_mission

    mission = resolve_mission(argparse.Namespace(mission=args.mission, law=None, duration=None))
    try:
        params = load_robot_params(args)
    except (OSError, ValueError) as exc:
        raise ToolError(f"--params {args.params}: {exc}") from None
    result = feasibility(mission, params, args.robot)
    if args.json:
        print(json.dumps(result.as_dict()))
    else:
        print_report(mission, result, sys.stdout)
    return 0 if result.ok else 1
