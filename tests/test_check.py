"""`p3dx check`: a mission's needs along its whole length against its robots' limits, and
`p3dx run` refusing what the robots cannot do (issue 10)."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import subprocess
import threading

import pytest
import yaml

from p3dx.control.feasibility import RobotLimits, check_mission
from p3dx.control.mission import load_mission, parse_mission
from p3dx.params import builtin_params
from p3dx.paths import fixture
from p3dx.tools import cli

BUNDLED = sorted(p.stem for p in fixture("missions").glob("*.yaml"))
P3DX = builtin_params("p3dx-sh")


def p3dx(*argv: str) -> subprocess.CompletedProcess[str]:
    """The ``p3dx`` command in this process (a new interpreter per call costs seconds)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def verdict(data: dict, params=P3DX):
    mission = parse_mission(data, "m.yaml")
    return check_mission(mission, [RobotLimits.of(mission, params)] * mission.n_robots)


def sim_line() -> dict:
    return yaml.safe_load(fixture("missions", "sim-line.yaml").read_text())


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_mission_is_feasible(name: str) -> None:
    mission = load_mission(fixture("missions", f"{name}.yaml"))
    result = check_mission(mission, [RobotLimits.of(mission, P3DX)] * mission.n_robots)
    assert result.ok, result.message(mission.source)


def test_needs_are_those_of_the_reference() -> None:
    # On a straight line at 0.3 m/s in a fixed triangle every place moves at 0.3 m/s, without
    # turning, once the shape changes are over; the leader's wheels turn at 0.3 m/s.
    data = sim_line()
    data["formation"] = data["formation"][:1]
    result = verdict(data)
    assert result.ok
    for name in ("r1", "r2", "r3"):
        speed, _, limit = result.peaks[name]["point_speed"]
        assert speed == pytest.approx(0.3, abs=1e-6)
        assert limit == pytest.approx(0.8 * P3DX.trans_vel_max_mps)
        assert result.peaks[name]["turn_rate"][0] < 1e-6
    # Followers 1.25 m from the leader, 60 deg apart: 1.25 m from each other too.
    assert result.peaks["r2"]["distance"][0] == pytest.approx(1.25, abs=1e-3)


def test_a_turn_in_place_moves_the_followers_round_the_leader() -> None:
    # A hold with a heading: the leader turns on the spot, the followers' places swing round
    # it at l times the formation's turn rate. Fast enough, that is infeasible.
    data = sim_line()
    data["formation"] = data["formation"][:1]
    data["reference"]["segments"] = [{"line": {"speed_mps": 0.3, "duration_s": 20}},
                                     {"turn": {"heading_deg": 180, "duration_s": 2.0}},
                                     {"hold": {"duration_s": 38}}]
    result = verdict(data)
    assert not result.ok
    what = {(v.robot, v.quantity) for v in result.violations}
    assert ("r2", "controlled point's speed") in what
    assert all(v.robot != "r1" for v in result.violations)  # the leader turns on its axle
    assert all(19.85 <= v.t_s <= 22.2 for v in result.violations)
    slow = sim_line()
    slow["formation"] = slow["formation"][:1]
    slow["reference"]["segments"] = [{"line": {"speed_mps": 0.3, "duration_s": 20}},
                                     {"turn": {"heading_deg": 180, "duration_s": 20.0}},
                                     {"hold": {"duration_s": 20}}]
    assert verdict(slow).ok


def test_too_fast_and_too_close_are_named_with_time_robot_and_limit() -> None:
    data = sim_line()
    data["reference"]["segments"] = [{"line": {"speed_mps": 0.5, "duration_s": 10}},
                                     {"line": {"speed_mps": 1.3, "duration_s": 50}}]
    result = verdict(data)
    first = next(v for v in result.violations if v.robot == "r1"
                 and v.quantity == "controlled point's speed")
    assert first.t_s == pytest.approx(10.0, abs=0.15)
    # The speed steps at 10 s: 8 m/s^2 over that control period, which no robot has.
    step = next(v for v in result.violations if v.robot == "r1"
                and v.quantity == "controlled point's acceleration")
    assert step.t_s == pytest.approx(10.0, abs=0.15)
    assert step.needed == pytest.approx(8.0, rel=0.01)
    assert first.limit == pytest.approx(0.96)
    assert "r1 at t = 10.0 s: needs a controlled point's speed of 1.3 m/s, the limit is at " \
           "most 0.96 m/s" in result.message("m.yaml")
    close = sim_line()
    close["formation"][2]["shape"] = {"triangle": {"l2_m": 0.75, "l3_m": 0.75,
                                                   "theta_f_deg": 30}}
    result = verdict(close)
    names = {(v.robot, v.quantity) for v in result.violations}
    assert names == {("r2", "distance to the nearest robot"),
                     ("r3", "distance to the nearest robot")}
    assert 40.0 < result.violations[0].t_s < 44.0  # while the last change blends


def test_the_missions_own_command_limit_counts() -> None:
    data = sim_line()
    data["controller"]["v_max_mps"] = 0.3
    result = verdict(data)
    assert not result.ok
    assert all(v.limit == pytest.approx(0.24) for v in result.violations
               if v.quantity == "forward speed")


def test_cli_exit_codes_and_json(tmp_path) -> None:
    ok = p3dx("check", "exp-right-angle", "--json")
    assert ok.returncode == 0, ok.stderr
    body = json.loads(ok.stdout)
    assert body["feasible"] is True and set(body["robots"]) == {"r1", "r2", "r3"}
    fast = sim_line()
    fast["reference"]["segments"][0]["line"]["speed_mps"] = 1.3
    path = tmp_path / "fast.yaml"
    path.write_text(yaml.safe_dump(fast))
    bad = p3dx("check", str(path))
    assert bad.returncode == 1
    assert "INFEASIBLE" in bad.stdout and "fast.yaml: infeasible" in bad.stdout
    assert "r1 at t = 0.0 s: needs a controlled point's speed of 1.3 m/s" in bad.stdout
    missing = p3dx("check", str(tmp_path / "none.yaml"))
    assert missing.returncode == 2 and "none.yaml" in missing.stderr
    period = dict(fast, t0_s=0.15)
    path.write_text(yaml.safe_dump(period))
    wrong = p3dx("check", str(path))
    assert wrong.returncode == 2 and "0.1, 0.2, 0.3" in wrong.stderr


def test_run_refuses_an_infeasible_mission_unless_forced(tmp_path) -> None:
    fast = sim_line()
    fast["reference"]["segments"][0]["line"]["speed_mps"] = 1.3
    path = tmp_path / "fast.yaml"
    path.write_text(yaml.safe_dump(fast))
    refused = p3dx("run", str(path), "--duration", "2")
    assert refused.returncode == 1
    assert "fast.yaml: infeasible" in refused.stderr and "--force" in refused.stderr
    assert "needs a controlled point's speed of 1.3 m/s" in refused.stderr
    assert refused.stdout == ""  # nothing ran
    forced = p3dx("run", str(path), "--duration", "2", "--force", "--json")
    assert forced.returncode == 0, forced.stderr
    assert json.loads(forced.stdout)["mission"] == "sim-line"


def test_limits_from_the_live_robots_config_packet() -> None:
    # A robot whose FLASH says TransVelMax 250 mm/s: sim-line's 300 mm/s is too fast for it
    # (read from its CONFIG packet over TCP), while the params' 1.2 m/s would allow it.
    from p3dx.emulator import RobotSpec, Server, World
    from p3dx.mission.check import feasibility

    mission = load_mission(fixture("missions", "sim-line.yaml"))
    slow = dataclasses.replace(P3DX, trans_vel_max_mps=0.25)
    world = World([RobotSpec(name="r1", params=slow)])
    with Server(world, tcp_base=0) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            host, port = server.endpoints[0].tcp
            result = feasibility(mission, None, [f"r1=socket://{host}:{port}"])
        finally:
            server.stop()
            thread.join(2.0)
    assert not result.ok
    assert {v.robot for v in result.violations} == {"r1"}
    assert result.peaks["r1"]["speed"][2] == pytest.approx(0.8 * 0.25)
    assert result.peaks["r2"]["speed"][2] == pytest.approx(0.8 * 1.2)


def _arc_then_stop(duration_s: float) -> dict:
    # A quarter of a 2.5 m circle at 0.33 m/s (11.9 s), then the reference stands: on the arc
    # the leader's body heads a/R = 4.6 deg inside the path, so reaching the stop's heading
    # takes its manoeuvre (drive on by a, turn, back off).
    data = sim_line()
    data["duration_s"] = duration_s
    data["reference"]["segments"] = [{"circle": {"radius_m": 2.5, "speed_mps": 0.33,
                                                 "turns": 0.25, "direction": "cw"}}]
    data["formation"] = data["formation"][:1]
    return data


def test_a_stop_too_short_for_the_leaders_pose_is_infeasible(tmp_path) -> None:
    # Found by tests/test_generalisation.py: half an eight, then 2.9 s until the mission ends;
    # the leader was still on its manoeuvre at the end, 4 deg off the stop's heading.
    short = verdict(_arc_then_stop(14.9))
    assert not short.ok
    (v,) = short.violations
    assert v.robot == "r1" and v.quantity.startswith("stop") and v.t_s == pytest.approx(11.9)
    assert v.limit == pytest.approx(3.0, abs=0.15) and 5.0 < v.needed < 5.5
    assert "the reference stops for 3" in v.message() and "make the stop longer" in v.message()
    # Long enough, it passes, and the run meets the hold targets there.
    data = _arc_then_stop(19.9)
    assert verdict(data).ok
    from p3dx.control.mission import mission_metrics
    from p3dx.tools import run as run_tool

    path = tmp_path / "arc.yaml"
    path.write_text(yaml.safe_dump(data))
    import argparse

    args = argparse.Namespace(mission=str(path), robot=[], realtime=False, log=None, plot=None,
                              json=True, law=None, robust=False, duration=None, params=None)
    mission = run_tool.resolve_mission(args)
    result, _ = run_tool.execute(mission, args, progress=False)
    m = mission_metrics(mission, result.record, result.names)
    assert m["hold_max_mm"] < 15.0 and m["hold_heading_max_deg"] < 2.0, m


def test_a_stop_shorter_than_the_robots_stopping_is_infeasible() -> None:
    # Found by tests/test_generalisation.py: a line, then 0.9 s to the end of the mission;
    # the followers were still 21 mm past their places (65 mm 0.3 s after the stop).
    data = sim_line()
    data["formation"] = data["formation"][:1]
    data["reference"]["segments"] = [{"line": {"speed_mps": 0.3, "duration_s": 20}}]
    data["duration_s"] = 20.9
    short = verdict(data)
    assert [v.quantity for v in short.violations] == ["stop to reach its pose in"]
    assert short.violations[0].limit == pytest.approx(0.9)
    data["duration_s"] = 21.6
    assert verdict(data).ok


# Issue 20: a heterogeneous fleet: each robot's own params file in the mission
# (robots[i].params, relative to the mission file), used by check and by run.


def _fleet_mission(tmp_path, r2_params: str | None) -> str:
    data = yaml.safe_load(fixture("missions", "sim-line.yaml").read_text())
    if r2_params is not None:
        data["robots"][1]["params"] = r2_params
    path = tmp_path / "fleet.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def _slow_params(tmp_path) -> str:
    text = fixture("params", "p3dx-sh.yaml").read_text()
    text = text.replace("trans_vel_max_mps: 1.2", "trans_vel_max_mps: 0.25")
    text = text.replace("  - 0.2424  # theta2", "  - 0.4848  # theta2")
    (tmp_path / "params").mkdir()
    (tmp_path / "params" / "r2.yaml").write_text(text)
    return "params/r2.yaml"


def test_a_robots_own_params_are_its_limits_in_check(tmp_path) -> None:
    assert p3dx("check", _fleet_mission(tmp_path, None)).returncode == 0
    out = p3dx("check", _fleet_mission(tmp_path, _slow_params(tmp_path)))
    assert out.returncode == 1
    assert "r2 at t =" in out.stdout and "forward speed" in out.stdout, out.stdout
    assert "r1 at t =" not in out.stdout and "r3 at t =" not in out.stdout, out.stdout


def test_a_robots_own_params_build_its_emulated_robot_and_its_model(tmp_path) -> None:
    from p3dx.mission.runner import LockstepFleet
    from p3dx.mission.session import mission_params

    mission = load_mission(_fleet_mission(tmp_path, _slow_params(tmp_path)))
    fleet = LockstepFleet(mission, mission_params(mission, None))
    fleet.connect()
    try:
        assert [p.theta[1] for p in fleet.params] == [0.2424, 0.4848, 0.2424]
        # the emulated robot's firmware reports the robot's own limit in its CONFIG packet
        assert [round(lim[0], 3) for lim in fleet.limits] == [1.2, 0.25, 1.2]
    finally:
        fleet.close()


def test_a_robots_params_file_that_cannot_be_read_names_the_field(tmp_path) -> None:
    out = p3dx("check", _fleet_mission(tmp_path, "missing.yaml"))
    assert out.returncode == 2
    assert "robots[1].params" in out.stderr, out.stderr
