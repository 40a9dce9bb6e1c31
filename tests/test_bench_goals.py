"""Every benchmark states its goals and whether they were met the same way, in text and in
--json (the issue: `bench control` said "met"/"NOT met", `bench emulator` nothing at all)."""

from __future__ import annotations

import json
import math

import pytest

from p3dx.tools import bench_driver, bench_fleet, cli
from p3dx.tools.bench_goals import Goal, goal_lines, goals_json


def test_a_goal_says_what_against_what_and_whether_met() -> None:
    g = Goal("100 robots", 9.5, ">=", 10.0, "x real time")
    assert not g.met
    assert g.text() == "goal: 100 robots >= 10 x real time: NOT met (9.5 x real time)"
    assert Goal("decode", 221_434, ">=", 200_000, "SIPs/s").text() == \
        "goal: decode >= 200,000 SIPs/s: met (221,434 SIPs/s)"
    assert Goal("p99", 2.0, "<=", 2.0, "ms").met and not Goal("cpu", 5.0, "<", 5.0, "%").met
    assert not Goal("p99", math.nan, "<=", 2.0, "ms").met  # nothing measured is not a pass
    both = [g, Goal("accuracy", 0.001, "<=", 0.1, "mm")]
    assert goal_lines(both)[-1] == "  goals: NOT met: 100 robots"
    assert goals_json(both)["goals_met"] is False
    assert goals_json(both)["goals"][0] == {"what": "100 robots", "value": 9.5, "op": ">=",
                                            "target": 10.0, "unit": "x real time",
                                            "met": False}
    assert goals_json([]) == {"goals": [], "goals_met": None}
    assert goal_lines([]) == ["  goal: none set (the figures are reported, not judged)"]


def _verdicts(d: dict) -> list[tuple[str, bool]]:
    return [(g["what"], g["met"]) for g in d["goals"]]


@pytest.mark.parametrize("bench", ["codec", "emulator"])
def test_json_carries_the_goals(bench: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", bench, "--quick", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["goals"] and d["goals_met"] == all(met for _, met in _verdicts(d))
    if bench == "emulator":  # both robot counts and the accuracy are judged
        assert [w for w, _ in _verdicts(d)] == ["3 robots", "100 robots",
                                                "accuracy, 3 robots over 20 s"]


def test_text_states_the_goals(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "control", "--quick"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-1].startswith("goal: control step at 10,000 robots <= 1 ms: ")
    assert out[-1].split(": ")[2].split(" (")[0] in ("met", "NOT met")


def test_driver_and_fleet_goals_from_their_figures() -> None:
    figures = {"robots": 3, "latency_p99_ms": 2.4, "cpu_percent_of_one_core": 2.1,
               "goal_latency_p99_ms": 2.0, "goal_cpu_percent": 5.0}
    assert [(g.what, g.met) for g in bench_driver.goals(figures)] == [
        ("SIP -> command latency p99", False), ("CPU for 3 robots", True)]
    assert bench_fleet.goals({}) == []
