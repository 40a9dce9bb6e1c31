"""Any mission `p3dx check` accepts meets the targets, not only the paper's seven (issue 10).

Hypothesis writes missions as a user would: random sequences of lines, arcs (both ways round),
figure eights, lemniscates, holds with a heading, turns and polylines with corners; 2 to 8
robots in random shapes with formation changes; robots starting up to 2.5 m off their places.
Each is read by the mission parser (the path of a file), kept only if the feasibility check
accepts it (the verdict `p3dx check` prints and `p3dx run` acts on), and run in lock-step
through the protocol exactly as `p3dx run` runs it. Targets: nominal ≤ 5 mm in steady state,
≤ 15 mm and 2° at holds, converged within 15 s; robust (θ ±20 %, one sample of latency,
5 mm/s noise) ≤ 40 mm.

CI runs a handful of derandomized examples (tests/conftest.py); ``P3DX_HYPOTHESIS_EXPLORE=1``
draws fresh ones, ``P3DX_GENERALISATION_EXAMPLES=N`` sets how many, and
``P3DX_GENERALISATION_LOG=FILE`` appends one JSON line per mission run (its figures) for a
report of the exploration. Every failing case found is kept below as an ``@example``, or as
a file in tests/cases/issue10 (run by :func:`test_the_cases_found_meet_the_targets`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, example, given, note, settings
from hypothesis import strategies as st

from p3dx import safe_yaml
from p3dx.control.mission import MissionController, mission_metrics, parse_mission
from p3dx.mission.check import feasibility
from p3dx.tools import run as run_tool

EXPLORE = os.environ.get("P3DX_HYPOTHESIS_EXPLORE") == "1"
EXAMPLES = int(os.environ.get("P3DX_GENERALISATION_EXAMPLES", "200" if EXPLORE else "3"))
LOG = os.environ.get("P3DX_GENERALISATION_LOG")
#: With a log, run the missions check refuses as well (as `p3dx run --force` would) and log
#: whether they would have met the targets: a refusal is right only if the run would miss.
FORCE = os.environ.get("P3DX_GENERALISATION_FORCE") == "1"

#: The first event comes no earlier than this (s), so that convergence from the start is
#: measured (t_converge_s looks before the first event) and the start-up has its 15 s.
FIRST_EVENT_S = 16.0

# ---------------------------------------------------------------------------------------------
# Missions as a user writes them


def _r(draw: Any, lo: float, hi: float, digits: int = 2) -> float:
    return round(draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False)), digits)


def _segment(draw: Any, end: tuple[float, float, float], speed: float,
             first: bool) -> dict[str, Any]:
    """One segment from the reference's current end pose ``end`` (x, y, heading)."""
    kinds = ["line", "circle", "lemniscate", "eight", "polyline"] if first else \
        ["line", "circle", "lemniscate", "eight", "polyline", "hold", "turn"]
    kind = draw(st.sampled_from(kinds))
    if kind == "line":
        return {"line": {"speed_mps": speed,
                         "duration_s": _r(draw, 16.0 if first else 3.0, 24.0, 1)}}
    if kind == "circle":
        radius = _r(draw, 1.5, 8.0)
        least = FIRST_EVENT_S * speed / (2 * math.pi * radius) if first else 0.1
        return {"circle": {"radius_m": radius, "speed_mps": speed,
                           "turns": round(max(least + 0.01, _r(draw, 0.1, 0.6)), 3),
                           "direction": draw(st.sampled_from(["ccw", "cw"]))}}
    if kind == "lemniscate":
        return {"lemniscate": {"half_width_m": _r(draw, 3.0, 8.0), "speed_mps": speed,
                               "laps": draw(st.sampled_from([0.5, 1.0])),
                               "kind": draw(st.sampled_from(["gerono", "bernoulli"]))}}
    if kind == "eight":
        return {"eight": {"radius_m": _r(draw, 2.5, 6.0), "speed_mps": speed,
                          "laps": draw(st.sampled_from([0.5, 1.0]))}}
    if kind == "hold":
        body: dict[str, Any] = {"duration_s": _r(draw, 4.0, 12.0, 1)}
        if draw(st.booleans()):
            body["heading_deg"] = _r(draw, -180.0, 180.0, 0)
        return {"hold": body}
    if kind == "turn":
        return {"turn": {"heading_deg": _r(draw, -180.0, 180.0, 0),
                         "duration_s": _r(draw, 4.0, 10.0, 1)}}
    # A polyline from where the reference is, along its heading first (no jump).
    x, y, heading = end
    points = [[round(x, 3), round(y, 3)]]
    h = heading
    for i in range(draw(st.integers(2, 4))):
        if i > 0:
            h += math.radians(draw(st.sampled_from([-135, -90, -60, -45, 45, 60, 90, 135])))
        length = _r(draw, 5.0 if first and i == 0 else 2.0, 6.0)
        x, y = x + length * math.cos(h), y + length * math.sin(h)
        points.append([round(x, 3), round(y, 3)])
    if first:  # the first leg lasts at least FIRST_EVENT_S
        x0, y0 = points[0]
        h0 = heading
        need = FIRST_EVENT_S * speed + 0.1
        dx, dy = points[1][0] - x0, points[1][1] - y0
        if math.hypot(dx, dy) < need:
            shift = need - math.hypot(dx, dy)
            for p in points[1:]:
                p[0] = round(p[0] + shift * math.cos(h0), 3)
                p[1] = round(p[1] + shift * math.sin(h0), 3)
    return {"polyline": {"points_m": points, "speed_mps": speed,
                         "pause_s": _r(draw, 0.0, 2.0, 1),
                         "turn_rate_dps": _r(draw, 10.0, 40.0, 0)}}


def _shape(draw: Any, n: int) -> dict[str, Any]:
    kinds = ["column", "line_abreast", "wedge", "custom"] + (["triangle"] if n == 3 else [])
    kind = draw(st.sampled_from(kinds))
    if kind in ("column", "line_abreast"):
        return {kind: {"spacing_m": _r(draw, 0.7, 1.5)}}
    if kind == "wedge":
        return {"wedge": {"spacing_m": _r(draw, 0.7, 1.5), "opening_deg": _r(draw, 40, 120, 0)}}
    if kind == "triangle":
        return {"triangle": {"l2_m": _r(draw, 0.7, 2.0), "l3_m": _r(draw, 0.7, 2.0),
                             "theta_f_deg": _r(draw, 30, 120, 0)}}
    return {"custom": {"followers": [{"l_m": _r(draw, 0.7, 3.0),
                                      "bearing_deg": _r(draw, -180, 180, 0)}
                                     for _ in range(n - 1)]}}


#: Robots heavier or lighter than the paper's: theta1 and theta2 (the inertias) scaled, each,
#: from a params file of their own (robots[i].params); a third of the missions.
THETA_SCALES = [0.5, 0.75, 1.0, 1.5, 2.0]
_PARAMS_DIR: list[Path] = []


def _theta_params(theta1: float, theta2: float) -> str:
    """A params file (kept for the session) of a P3-DX with theta1, theta2 scaled."""
    import tempfile

    from p3dx.paths import fixture

    if not _PARAMS_DIR:
        _PARAMS_DIR.append(Path(tempfile.mkdtemp(prefix="p3dx-theta-")))
    path = _PARAMS_DIR[0] / f"theta-{theta1:g}-{theta2:g}.yaml"
    if not path.exists():
        text = Path(fixture("params", "p3dx-sh.yaml")).read_text()
        text = text.replace("  - 0.24089  # theta1", f"  - {0.24089 * theta1:.6g}  # theta1")
        text = text.replace("  - 0.2424  # theta2", f"  - {0.2424 * theta2:.6g}  # theta2")
        path.write_text(text)
    return str(path)


#: Control periods a lab may choose (the format takes any multiple of the 0.1 s SIP cycle);
#: half the missions keep the default.
PERIODS = [0.1, 0.1, 0.1, 0.2, 0.3, 0.4, 0.5]


@st.composite
def missions(draw: Any) -> dict[str, Any]:
    n = draw(st.integers(1, 8))
    t0 = draw(st.sampled_from(PERIODS))
    speed = _r(draw, 0.1, 0.45)
    heading = _r(draw, -180, 180, 0)
    start = {"x_m": 0.0, "y_m": 0.0, "heading_deg": heading}
    segments: list[dict[str, Any]] = []
    end = (0.0, 0.0, math.radians(heading))
    total = 0.0
    while total < 30.0 and len(segments) < 5:
        seg = _segment(draw, end, speed, first=not segments)
        segments.append(seg)
        ref = parse_mission(_skeleton(n, start, segments, 1.0)).reference
        end, total = ref.end_pose, ref.duration
    duration = round(min(total + _r(draw, 0.0, 6.0, 1), 60.0), 1)
    formation = [{"t_s": 0, "shape": _shape(draw, n)}] if n > 1 else []
    t = FIRST_EVENT_S
    while n > 1 and draw(st.booleans()) and len(formation) < 4:
        t = round(t + _r(draw, 0.0 if len(formation) == 1 else 8.0, 14.0, 1), 1)
        if t >= duration - 4:
            break
        formation.append({"t_s": t, "shape": _shape(draw, n),
                          "blend_s": _r(draw, 2.0, 6.0, 1)})
    data = _skeleton(n, start, segments, duration)
    if formation:
        data["formation"] = formation
    if t0 != 0.1:
        data["t0_s"] = t0
    # Robots start up to 2.5 m off their places at t = 0, facing anywhere.
    places = _places_at_start(data)
    heavy = draw(st.integers(0, 2)) == 0
    for i, robot in enumerate(data["robots"]):
        off = _r(draw, 0.5, 2.5)
        angle = math.radians(_r(draw, -180, 180, 0))
        robot["start"] = {"x_m": round(float(places[i, 0]) + off * math.cos(angle), 3),
                          "y_m": round(float(places[i, 1]) + off * math.sin(angle), 3),
                          "yaw_deg": _r(draw, -180, 180, 0)}
        if heavy:
            robot["params"] = _theta_params(draw(st.sampled_from(THETA_SCALES)),
                                            draw(st.sampled_from(THETA_SCALES)))
    return data


def _skeleton(n: int, start: dict[str, Any], segments: list[dict[str, Any]],
              duration: float) -> dict[str, Any]:
    data = {"name": "generated", "duration_s": max(duration, 1.0),
            "robots": [{"name": f"r{i + 1}", "start": {"x_m": 0.0, "y_m": float(i)}}
                       for i in range(n)],
            "reference": {"start": start, "segments": segments}}
    if n > 1:  # one robot has no formation
        data["formation"] = [{"t_s": 0, "shape": {"column": {"spacing_m": 1.0}}}]
    return data


def _places_at_start(data: dict[str, Any]) -> np.ndarray:
    mission = parse_mission(data)
    n = mission.n_robots
    ctl = MissionController(mission, np.zeros((n, 6)), np.full(n, 0.2), np.full(n, np.inf),
                            np.full(n, np.inf))
    return ctl.plan(np.array([0.0]))[0]


# ---------------------------------------------------------------------------------------------
# Run as `p3dx run` runs it


def _note(text: str) -> None:
    from hypothesis.control import currently_in_test_context

    if currently_in_test_context():
        note(text)


def _run(data: dict[str, Any], robust: bool) -> dict[str, Any]:
    mission = parse_mission(data, "generated.yaml")
    verdict = feasibility(mission, None)
    _note(verdict.message("generated.yaml") if not verdict.ok else "feasible")
    if LOG:
        with open(LOG, "a") as f:
            f.write(json.dumps({"feasible": verdict.ok, "robust": robust,
                                "n": mission.n_robots}) + "\n")
    from hypothesis.control import currently_in_test_context

    if not verdict.ok and LOG and FORCE:
        forced = _metrics(mission, robust)
        with open(LOG, "a") as f:
            f.write(json.dumps({"refused": True, "robust": robust, "n": mission.n_robots,
                                "t0_s": mission.t0_s, "forced_failures": _failures(forced, robust),
                                "why": sorted({v.quantity for v in verdict.violations}),
                                "mission": data}) + "\n")
    if currently_in_test_context():
        assume(verdict.ok)
    else:
        assert verdict.ok, verdict.message("generated.yaml")
    m = _metrics(mission, robust)
    if LOG:
        with open(LOG, "a") as f:
            f.write(json.dumps({"ran": True, "robust": robust, "n": mission.n_robots,
                                "t0_s": mission.t0_s,
                                "ss_max_mm": m["ss_max_mm"], "hold_max_mm": m["hold_max_mm"],
                                "hold_heading_max_deg": m["hold_heading_max_deg"],
                                "t_converge_s": m["t_converge_s"],
                                "mission": data if _fails(m, robust) else None}) + "\n")
    _note(json.dumps({k: m[k] for k in ("ss_max_mm", "hold_max_mm", "hold_heading_max_deg",
                                       "t_converge_s", "worst_interval")}))
    return m


def _metrics(mission: Any, robust: bool, params: str | None = None) -> dict[str, Any]:
    args = argparse.Namespace(mission=None, robot=[], realtime=False, log=None, plot=None,
                              json=True, law=None, robust=robust, duration=None, params=params)
    result, _ = run_tool.execute(mission, args, progress=False)
    return mission_metrics(mission, result.record, result.names)


def _fails(m: dict[str, Any], robust: bool) -> bool:
    return bool(_failures(m, robust))


def _failures(m: dict[str, Any], robust: bool) -> list[str]:
    out = []
    ss, hold, heading = m["ss_max_mm"], m["hold_max_mm"], m["hold_heading_max_deg"]
    if robust:
        if ss is not None and not ss <= 40.0:
            out.append(f"steady state {ss:.1f} mm > 40")
        if hold is not None and not hold <= 40.0:
            out.append(f"hold {hold:.1f} mm > 40")
        return out
    if ss is not None and not ss <= 5.0:
        out.append(f"steady state {ss:.1f} mm > 5")
    if hold is not None and not hold <= 15.0:
        out.append(f"hold {hold:.1f} mm > 15")
    if heading is not None and not heading <= 2.0:
        out.append(f"hold heading {heading:.2f} deg > 2")
    conv = m["t_converge_s"]
    if conv is None or not conv <= 15.0:
        out.append(f"converged at {conv} s, not within 15 s")
    return out


# No shrinking: a run takes seconds, and a failing mission is kept whole (in the log, and
# printed by note()) to become an @example.
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None,
                    phases=[Phase.explicit, Phase.reuse, Phase.generate],
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                           HealthCheck.data_too_large])


@pytest.mark.timeout(3600 if EXPLORE else 600)
@SETTINGS
@given(missions())
def test_generated_missions_meet_the_nominal_targets(data: dict[str, Any]) -> None:
    m = _run(data, robust=False)
    assert not _failures(m, robust=False), (_failures(m, robust=False), m)


# Found by this test: two arcs, the leader starting 0.72 m ahead of the reference and 81 deg
# off it, at 0.42 m/s. Its heading went into a limit cycle (143 mm; 3 noise seeds of 4) at the
# turn-rate bound of 100 deg/s; the feedforward law's bound is now 70 deg/s (control/
# mission_spec.py, FEEDFORWARD_W_MAX_DPS).
S_CURVE = {
    "name": "generated", "duration_s": 57.2,
    "robots": [{"name": "r1", "start": {"x_m": 0.72, "y_m": -0.0, "yaw_deg": 74.0}},
               {"name": "r2", "start": {"x_m": -0.108, "y_m": 0.83, "yaw_deg": -166.0}}],
    "reference": {"start": {"heading_deg": -7.0, "x_m": 0.0, "y_m": 0.0}, "segments": [
        {"circle": {"direction": "ccw", "radius_m": 3.46, "speed_mps": 0.42, "turns": 0.319}},
        {"circle": {"direction": "cw", "radius_m": 5.89, "speed_mps": 0.42, "turns": 0.46}}]},
    "formation": [{"shape": {"line_abreast": {"spacing_m": 0.84}}, "t_s": 0}],
}


@pytest.mark.timeout(3600 if EXPLORE else 600)
@SETTINGS
@given(missions())
@example(S_CURVE)
def test_generated_missions_meet_the_robust_target(data: dict[str, Any]) -> None:
    m = _run(data, robust=True)
    assert not _failures(m, robust=True), (_failures(m, robust=True), m)


# ---------------------------------------------------------------------------------------------
# The kinds of the issue's introduction, written as a user of a lab of their own would


def _robots(starts: list[tuple[float, float, float]]) -> list[dict[str, Any]]:
    return [{"name": f"r{i + 1}", "start": {"x_m": x, "y_m": y, "yaw_deg": yaw}}
            for i, (x, y, yaw) in enumerate(starts)]


KINDS: dict[str, dict[str, Any]] = {
    # Issue 10.1: five robots in a wedge on a Gerono lemniscate at 0.4 m/s; the outer
    # followers' places move at up to 0.77 m/s (once capped at 0.6 m/s: 14.4 mm).
    "five-robot wedge on a lemniscate": {
        "name": "wedge-lemniscate", "duration_s": 45,
        "robots": _robots([(0.0, 0.0, 0), (-1.0, 0.8, 0), (-1.0, -0.8, 0), (-2.0, 1.5, 0),
                           (-2.0, -1.5, 0)]),
        "reference": {"start": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0},
                      "segments": [{"lemniscate": {"half_width_m": 7.0, "speed_mps": 0.4,
                                                   "laps": 0.5, "kind": "gerono"}}]},
        "formation": [{"t_s": 0, "shape": {"wedge": {"spacing_m": 1.0, "opening_deg": 60}}}],
    },
    # Issue 10.2: a line at 0.45 m/s, then a 25 s hold with heading 135 deg (once 860 mm).
    "a hold with a heading": {
        "name": "hold-heading", "duration_s": 45,
        "robots": _robots([(0.0, 0.0, 0), (-1.0, 0.0, 0), (-2.0, 0.0, 0)]),
        "reference": {"start": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0},
                      "segments": [{"line": {"speed_mps": 0.45, "duration_s": 20}},
                                   {"hold": {"duration_s": 25, "heading_deg": 135}}]},
        "formation": [{"t_s": 0, "shape": {"column": {"spacing_m": 1.0}}}],
    },
    # Eight robots, a wedge blending into a line abreast; the leader 2.5 m off at the start.
    "eight robots changing shape": {
        "name": "eight-robots", "duration_s": 50,
        "robots": _robots([(0.0, 2.5, -90)] + [(-0.74 * ((i + 1) // 2) - 0.5,
                                                 (0.52 if i % 2 else -0.52) * ((i + 1) // 2), 0)
                                                for i in range(1, 8)]),
        "reference": {"start": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0},
                      "segments": [{"line": {"speed_mps": 0.3, "duration_s": 50}}]},
        "formation": [{"t_s": 0, "shape": {"wedge": {"spacing_m": 0.9, "opening_deg": 70}}},
                      {"t_s": 18, "blend_s": 8,
                       "shape": {"line_abreast": {"spacing_m": 0.8}}}],
    },
    # A clockwise circle, the robots starting 2.5 m from their places, facing away.
    "a clockwise circle from far off": {
        "name": "cw-circle", "duration_s": 45,
        "robots": _robots([(-2.5, 0.0, 180), (-1.0, 3.0, 90), (-2.0, -2.5, 180)]),
        "reference": {"start": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0},
                      "segments": [{"circle": {"radius_m": 4.0, "speed_mps": 0.3,
                                               "turns": 0.6, "direction": "cw"}}]},
        "formation": [{"t_s": 0, "shape": {"triangle": {"l2_m": 1.0, "l3_m": 1.0,
                                                        "theta_f_deg": 60}}}],
    },
}


# Robust runs of the two the issue measured robust (CI time: the generated missions run robust
# as well).
CASES = [(kind, False) for kind in sorted(KINDS)] + [
    ("five-robot wedge on a lemniscate", True), ("a hold with a heading", True)]


@pytest.mark.parametrize(("kind", "robust"), CASES)
def test_the_issues_kinds_of_mission_meet_the_targets(kind: str, robust: bool) -> None:
    data = KINDS[kind]
    assert feasibility(parse_mission(data, f"{kind}.yaml"), None).ok, kind
    m = _run(data, robust=robust)
    assert not _failures(m, robust), (kind, _failures(m, robust), m)


# ---------------------------------------------------------------------------------------------
# The cases the exploration found (and missions written outside the project), kept as files:
# tests/cases/issue10/*.yaml. Each once missed a target that `p3dx check` promised; every one
# now meets them, nominal. Robust runs for those that failed robust (limit cycles of the
# headings on tight arcs, 70-540 mm), and for all of them with P3DX_HYPOTHESIS_EXPLORE=1 (CI
# time: about 3.5 s a run). The three `refused-*` files once passed the check and must not.

CASE_DIR = Path(__file__).parent / "cases" / "issue10"
CASES_FOUND = sorted(p.name for p in CASE_DIR.glob("*.yaml") if not p.name.startswith("refused-"))
ROBUST_FOUND = {"final-394.yaml", "final-426.yaml", "final-572.yaml", "x279.yaml", "x679.yaml"}


def _case(name: str) -> dict[str, Any]:
    return safe_yaml.load((CASE_DIR / name).read_text(), str(CASE_DIR / name))


RUNS_FOUND = [(name, False) for name in CASES_FOUND] + [
    (name, True) for name in CASES_FOUND if EXPLORE or name in ROBUST_FOUND]


@pytest.mark.parametrize(("name", "robust"), RUNS_FOUND)
def test_the_cases_found_meet_the_targets(name: str, robust: bool) -> None:
    m = _run(_case(name), robust=robust)
    assert not _failures(m, robust), (name, _failures(m, robust), m)


@pytest.mark.parametrize("name", sorted(p.name for p in CASE_DIR.glob("refused-*.yaml")))
def test_the_cases_found_infeasible_are_refused(name: str) -> None:
    verdict = feasibility(parse_mission(_case(name), name), None)
    assert not verdict.ok, name


# ---------------------------------------------------------------------------------------------
# Issue 20: missions a lab writes, round 3


def _bundled(name: str) -> dict[str, Any]:
    from p3dx.paths import fixture

    path = fixture("missions", f"{name}.yaml")
    return safe_yaml.load(Path(path).read_text(), str(path))


def test_a_longer_control_period_meets_the_targets() -> None:
    # Issue 20: sim-eight at t0_s 0.3 was accepted and missed (16.3 mm nominal, 30 robust; the
    # heading loop's bound, then per sample, held the headings back into a limit cycle).
    data = {**_bundled("sim-eight"), "t0_s": 0.3}
    for robust in (False, True):
        m = _run(data, robust=robust)
        assert not _failures(m, robust), (robust, _failures(m, robust), m)


def test_a_control_period_too_long_for_the_mission_is_refused_with_the_reason() -> None:
    # Issue 20: sim-circle at t0_s 0.5 was accepted (74 mm nominal).
    mission = parse_mission({**_bundled("sim-circle"), "t0_s": 0.5}, "circle.yaml")
    verdict = feasibility(mission, None)
    assert not verdict.ok
    text = verdict.message("circle.yaml")
    assert "control period of 0.5 s" in text and "shorten t0_s" in text, text


def test_a_stop_needing_the_manoeuvre_at_a_long_period_is_refused() -> None:
    mission = parse_mission({**_bundled("exp-fixed-point"), "t0_s": 0.5}, "fp.yaml")
    text = feasibility(mission, None).message("fp.yaml")
    assert "does not settle" in text, text


@pytest.mark.parametrize(("mission", "theta1", "theta2"), [
    ("exp-line", 1.0, 2.0), ("exp-fixed-point", 2.0, 0.5)])
def test_heavier_robots_meet_the_robust_target(mission: str, theta1: float,
                                               theta2: float) -> None:
    # Issue 20: theta from the robots' own params, 0.5x-2x the paper's theta1, theta2, with
    # --robust's 20 % on top. exp-line with theta2 2x: 45 mm (the turn rates ringing at
    # kw 0.8); exp-fixed-point with theta1 2x, theta2 0.5x: its hold 224 mm (ku 0.8). eq. (23)'s
    # gains now follow the loops' poles per sample (control/mission_control.py, loop_gains).
    from p3dx.params import load_params

    path = _theta_params(theta1, theta2)
    m_spec = parse_mission(_bundled(mission), f"{mission}.yaml")
    assert feasibility(m_spec, load_params(path)).ok
    m = _metrics(m_spec, robust=True, params=path)
    assert not _failures(m, robust=True), (_failures(m, robust=True), m)


#: Issue 20: a line into an arc, the mission ending 2.5 s after the arc: the leader arrives
#: atan(a / R) = 1.9 deg off the final heading, within the hold's 2 deg. It started the
#: turn-drive-turn manoeuvre and ended 171-199 mm off; and check asked for a 5 s tail.
ARC_TAIL = {
    "name": "arc-tail", "duration_s": 35.0,
    "robots": _robots([(0.0, 0.0, 0), (-1.0, 0.0, 0)]),
    "reference": {"start": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0},
                  "segments": [{"line": {"speed_mps": 0.3, "duration_s": 16}},
                               {"circle": {"radius_m": 6.0, "speed_mps": 0.3, "turns": 0.13,
                                           "direction": "ccw"}}]},
    "formation": [{"t_s": 0, "shape": {"column": {"spacing_m": 1.0}}}],
}


#: Issue 20: a lab with one robot could not run any mission (at least 2 were required).
ONE_ROBOT = {
    "name": "one-robot", "duration_s": 60,
    "robots": _robots([(-0.5, 0.5, 30)]),
    "reference": {"start": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0},
                  "segments": [{"line": {"speed_mps": 0.3, "duration_s": 20}},
                               {"circle": {"radius_m": 3.0, "speed_mps": 0.3, "turns": 0.5}},
                               {"hold": {"duration_s": 10, "heading_deg": 90}}]},
}


@pytest.mark.parametrize("robust", [False, True])
def test_one_robot_tracks_the_reference(robust: bool) -> None:
    m = _run(ONE_ROBOT, robust=robust)
    assert m["ss_max_mm"] is not None and m["hold_max_mm"] is not None
    assert not _failures(m, robust), (_failures(m, robust), m)


def test_an_arrival_after_an_arc_within_the_hold_target_only_stops() -> None:
    m = _run(ARC_TAIL, robust=False)
    assert m["hold_max_mm"] is not None
    assert not _failures(m, robust=False), (_failures(m, robust=False), m)
