"""References that are finite and reachable, or refused (issue 18): a circle of radius 1e20 m
put the reference 6 km away (float cancellation) and NaN at 1e308, `p3dx check` said feasible
(NaN exceeds no limit), and the fleet drove straight at 0.6 m/s for the whole mission. Every
number of a mission is checked for range where it is read, the reference over the whole
mission, `check` refuses a need it cannot compute and a reference that starts far from the
robots, and a daemon refuses such a network mission before anything moves."""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from pathlib import Path

import pytest
import yaml
from fleet_helpers import MISSION, TEXT, control, make_daemon, sip

from p3dx import fleet as FL
from p3dx.control.feasibility import MAX_START_GAP_M, RobotLimits, check_mission
from p3dx.control.mission import MissionError, parse_mission
from p3dx.params import builtin_params
from p3dx.tools.cli import main

BASE = yaml.safe_load(TEXT)


def _with(segment: dict | None = None, **changes) -> dict:
    data = copy.deepcopy(BASE)
    if segment is not None:
        data["reference"]["segments"] = [segment]
    data.update(changes)
    return data


@pytest.mark.parametrize("segment, field", [
    ({"circle": {"radius_m": 1e20, "speed_mps": 0.3}}, "radius_m"),
    ({"circle": {"radius_m": 1e308, "speed_mps": 0.3}}, "radius_m"),
    ({"line": {"speed_mps": 0.3, "duration_s": 10, "heading_deg": 1e30}}, "heading_deg"),
    ({"eight": {"radius_m": 1.0, "speed_mps": 0.3, "laps": 1e12}}, "laps"),
    ({"polyline": {"points_m": [[0, 0], [float("nan"), 1]], "speed_mps": 0.3}}, "points_m"),
    ({"polyline": {"points_m": [[0, 0], [1e9, 1]], "speed_mps": 0.3}}, "points_m"),
])
def test_numbers_out_of_range_are_refused_where_they_are_read(segment: dict,
                                                              field: str) -> None:
    with pytest.raises(MissionError, match=field):
        parse_mission(_with(segment), "m.yaml")


def test_a_reference_whose_numbers_combine_out_of_range_is_refused() -> None:
    # each number within range (a speed within MAX_SPEED_MPS), the path ending 1.26e5 m out
    data = _with({"line": {"speed_mps": 10.0, "duration_s": 3600,
                           "start": {"x_m": 9e4, "y_m": 0.0}}}, duration_s=3600)
    with pytest.raises(MissionError, match="not a finite place within"):
        parse_mission(data, "m.yaml")


def test_check_never_counts_a_need_it_cannot_compute_as_within_limits() -> None:
    params = builtin_params("p3dx-sh")
    lim = RobotLimits.of(MISSION, params)
    assert check_mission(MISSION, [lim] * 3).ok
    nan = dataclasses.replace(lim, v_max=math.nan, accel=math.inf)
    result = check_mission(MISSION, [nan, lim, lim])
    assert not result.ok
    assert {v.quantity for v in result.violations if v.robot == "r1"} >= {"forward speed"}


def test_check_refuses_a_reference_that_starts_far_from_the_robots(tmp_path: Path,
                                                                   capsys) -> None:
    data = copy.deepcopy(BASE)
    data["reference"]["start"] = {"x_m": 50.0, "y_m": 0.0, "heading_deg": 0.0}
    path = tmp_path / "far.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "gap from its start to its place at t = 0 of 50 m" in out, out
    assert f"limit is at most {MAX_START_GAP_M:g} m" in out


def test_a_daemon_refuses_a_network_mission_that_is_not_finite_or_far(tmp_path) -> None:
    d, fake, bus = make_daemon("r1")
    try:
        now = time.time()
        sip(d, now - 0.05, *MISSION.robots[0].start)
        huge = _with({"circle": {"radius_m": 1e20, "speed_mps": 0.3}})
        control(d, FL.StartMsg("cli", now, 1, "m-huge", now + 0.5, yaml.safe_dump(huge)))
        assert "radius_m" in bus.events()[-1].text and bus.events()[-1].level == "error"
        far = copy.deepcopy(BASE)
        far["reference"]["start"] = {"x_m": 50.0, "y_m": 0.0, "heading_deg": 0.0}
        control(d, FL.StartMsg("cli", now, 2, "m-far", now + 0.5, yaml.safe_dump(far)))
        assert "the reference starts far from the robots" in bus.events()[-1].text
        assert d.role is None and not fake.commands()
        # the same mission with its robots' starts moved with it: refused too, this daemon's
        # robot stands where its config's pose says (the fleet's frame), 50 m off
        for r in far["robots"]:
            r["start"]["x_m"] += 50.0
        control(d, FL.StartMsg("cli", now, 3, "m-moved", now + 0.5, yaml.safe_dump(far)))
        assert "from where it stands" in bus.events()[-1].text
        assert d.role is None and not fake.commands()
        control(d, FL.StartMsg("cli", now, 4, "m-ok", now + 0.5, TEXT))
        assert d.role is not None
    finally:
        d.close()
