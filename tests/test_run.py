"""`p3dx run`: the seven paper cases through the full protocol, the targets of the missions
issue as regression tests, and one real-time run over pseudo-terminals."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from p3dx.control.mission import mission_metrics
from p3dx.errors import InputError
from p3dx.paths import fixture
from p3dx.tools import run as run_tool

MISSIONS = ["sim-circle", "sim-eight", "sim-line", "exp-line", "exp-fixed-point",
            "exp-circle", "exp-right-angle"]
FIXED_POINTS = {"exp-fixed-point", "exp-right-angle"}


def args_for(mission: str, **extra) -> argparse.Namespace:
    ns = argparse.Namespace(mission=str(fixture("missions", f"{mission}.yaml")), robot=[],
                            realtime=False, log=None, plot=None, json=True, law=None,
                            robust=False, duration=None, params=None)
    for key, value in extra.items():
        setattr(ns, key, value)
    return ns


def metrics_of(args: argparse.Namespace) -> dict:
    mission = run_tool.resolve_mission(args)
    result, _ = run_tool.execute(mission, args, progress=False)
    return mission_metrics(mission, result.record, result.names)


@pytest.mark.parametrize("mission", MISSIONS)
def test_feedforward_law_within_5_mm(mission: str) -> None:
    m = metrics_of(args_for(mission))
    assert m["ss_max_mm"] < 5.0, m
    if mission in FIXED_POINTS:
        assert m["hold_max_mm"] < 15.0, m
        assert m["final_heading_error_deg"] < 2.0, m


@pytest.mark.parametrize("mission", MISSIONS)
def test_robust_within_40_mm(mission: str) -> None:
    m = metrics_of(args_for(mission, robust=True))
    assert m["ss_max_mm"] < 40.0, m
    if mission in FIXED_POINTS:
        assert m["hold_max_mm"] < 15.0, m
        assert m["final_heading_error_deg"] < 2.0, m


# The paper's own figures: 65 mm on the circle, 70 on the line, 85 on the eight. A faithful
# implementation of the printed laws lands at that level (the lag of NOTES.md).
@pytest.mark.parametrize(("mission", "low", "high"),
                         [("sim-circle", 50, 75), ("sim-line", 55, 80), ("sim-eight", 55, 95)])
def test_paper_law_lands_at_the_papers_error_level(mission: str, low: float, high: float) -> None:
    m = metrics_of(args_for(mission, law="paper"))
    assert low < m["ss_max_mm"] < high, m


def test_cli_json_end_to_end(tmp_path) -> None:
    log = tmp_path / "run.mcap"
    out = subprocess.run([sys.executable, "-m", "p3dx", "run", "exp-line", "--json",
                          "--duration", "20", "--log", str(log)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    for key in ("ss_max_mm", "rms_mm", "hold_max_mm", "final_heading_error_deg",
                "t_converge_s", "robots"):
        assert key in m
    assert set(m["robots"]) == {"r1", "r2", "r3"}
    assert m["ss_max_mm"] < 5.0
    from p3dx.log import read

    topics = {rec.topic for rec in read(log)}
    assert {"/r1/raw/rx", "/r1/raw/tx", "/r1/pose", "/mission/formation",
            "/r2/command"} <= topics


def test_bad_mission_is_one_line(tmp_path) -> None:
    bad = tmp_path / "m.yaml"
    bad.write_text("name: x\nduration_s: -1\n")
    out = subprocess.run([sys.executable, "-m", "p3dx", "run", str(bad)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode != 0
    assert "m.yaml" in out.stderr and "duration_s" in out.stderr
    assert "Traceback" not in out.stderr


def test_realtime_over_ptys_agrees_with_lockstep() -> None:
    lock = metrics_of(args_for("exp-line", duration=20.0))
    real = metrics_of(args_for("exp-line", duration=20.0, realtime=True))
    # Real time adds scheduling jitter; the controller must hold the same few-mm level.
    assert real["ss_max_mm"] < 10.0, real
    assert abs(real["ss_max_mm"] - lock["ss_max_mm"]) < 8.0
    for name in ("r2", "r3"):
        assert real["robots"][name]["t_converge_s"] == pytest.approx(
            lock["robots"][name]["t_converge_s"], abs=1.0)


def test_plot_from_run_and_from_log(tmp_path) -> None:
    log = tmp_path / "run.mcap"
    png = tmp_path / "run.png"
    out = subprocess.run([sys.executable, "-m", "p3dx", "run", "exp-line", "--duration", "16",
                          "--log", str(log), "--plot", str(png)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = tmp_path / "again.png"
    out = subprocess.run([sys.executable, "-m", "p3dx", "plot", str(log), "-o", str(again)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert again.stat().st_size > 10_000
    from p3dx.tools.plot import record_from_log

    record, names = record_from_log(str(log))
    assert names == ["r1", "r2", "r3"]
    assert record.xy.shape == (160, 3, 2)


def test_robot_urls_drive_robots_on_tcp() -> None:
    """--robot NAME=URL: the path of real robots, here emulated ones on TCP ports."""
    import threading

    from p3dx.emulator import RobotSpec, Server, World
    from p3dx.mission.runner import axle_start

    args = args_for("exp-line", duration=10.0, yes=True)  # placed as shown
    mission = run_tool.resolve_mission(args)
    world = World([RobotSpec(name=r.name, pose=axle_start(r.start, 0.2))
                   for r in mission.robots])
    with Server(world, tcp_base=0) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            args.robot = [f"{r.name}=socket://{ep.tcp[0]}:{ep.tcp[1]}"
                          for r, ep in zip(mission.robots, server.endpoints, strict=True)]
            result, kind = run_tool.execute(mission, args, progress=False)
        finally:
            server.stop()
            thread.join(2.0)
    assert kind == "real robots"
    m = mission_metrics(mission, result.record, result.names)
    # No truth for real robots: errors are of odometry, which the emulator keeps exact here.
    assert m["ss_max_mm"] < 10.0, m
    assert all(fw.state == "wait" for fw in world.firmwares)  # CLOSE at the end


def test_robot_url_errors_are_clear() -> None:
    args = args_for("exp-line", robot=["r9=socket://127.0.0.1:1"])
    with pytest.raises(InputError, match="no robot 'r9'"):
        run_tool.execute(run_tool.resolve_mission(args), args, progress=False)
    args = args_for("exp-line", robot=["r1=socket://127.0.0.1:1"])
    with pytest.raises(InputError, match="r2, r3"):
        run_tool.execute(run_tool.resolve_mission(args), args, progress=False)


def test_missions_with_calibrated_theta_meet_the_robust_target(tmp_path) -> None:
    """Issue 6: theta identified by p3dx calibrate on a robot whose true theta is off the
    paper's; the mission controller with that theta (plus latency and noise) meets 40 mm."""
    from p3dx.emulator import Faults
    from p3dx.mission.runner import LockstepFleet, run_mission
    from p3dx.params import load_params

    true_scale = (1.15, 0.85, 1.1, 0.9, 1.2, 0.8)
    out = tmp_path / "robot.yaml"
    cal = subprocess.run([sys.executable, "-m", "p3dx", "calibrate", "--emulated",
                          "--theta-scale", ",".join(map(str, true_scale)), "--noise", "0.005",
                          "--out", str(out), "--json"], capture_output=True, text=True,
                         timeout=300)
    assert cal.returncode == 0, cal.stderr
    identified = load_params(out)
    from p3dx.params import builtin_params

    nominal = builtin_params("p3dx-sh")
    true_theta = [t * s for t, s in zip(nominal.theta, true_scale, strict=True)]
    # The plant is the true robot: the identified params scaled back to the true theta.
    plant_scale = tuple(t / i for t, i in zip(true_theta, identified.theta, strict=True))
    for name in ("sim-line", "exp-circle"):
        mission = run_tool.resolve_mission(args_for(name))
        faults = Faults(theta_scale=plant_scale, latency_s=mission.t0_s / 2,
                        velocity_noise_mps=0.005)
        result = run_mission(mission, LockstepFleet(mission, identified, faults=faults))
        m = mission_metrics(mission, result.record, result.names)
        assert m["ss_max_mm"] < 40.0, (name, m)


def _mission_file(tmp_path, name: str, **top) -> str:
    import yaml

    data = yaml.safe_load(fixture("missions", f"{name}.yaml").read_text())
    data.update(top)
    path = tmp_path / f"{name}-edited.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_a_longer_control_period_steps_on_every_kth_sip(tmp_path) -> None:
    # t0_s 0.2 once stepped on every 0.1 s SIP: the mission ran in half its time. Now the
    # controller steps on every second SIP and holds its command in between.
    args = args_for("exp-line", duration=30.0)
    args.mission = _mission_file(tmp_path, "exp-line", t0_s=0.2)
    mission = run_tool.resolve_mission(args)
    seen: list[float] = []
    from p3dx.mission import runner as R

    fleet = R.LockstepFleet(mission)
    original = fleet.wait_cycle
    fleet.wait_cycle = lambda: seen.append(fleet.now) or original()  # type: ignore[method-assign]
    run = R.run_mission(mission, fleet)
    assert len(run.record.t) == 150
    assert run.record.t[-1] == pytest.approx(29.8)
    # 299 SIPs for 150 steps, the last step at 29.8 s of mission time on the robots' clock.
    assert len(seen) == 299
    assert seen[-1] - seen[0] == pytest.approx(29.8, abs=0.01)
    m = mission_metrics(mission, run.record, run.names)
    assert m["ss_max_mm"] < 15.0, m


def test_a_period_the_sip_cycle_cannot_give_is_refused(tmp_path) -> None:
    path = _mission_file(tmp_path, "exp-line", t0_s=0.15)
    out = subprocess.run([sys.executable, "-m", "p3dx", "run", path, "--duration", "2"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out
    assert "t0_s" in out.stderr and "0.1, 0.2, 0.3" in out.stderr and "0.15" in out.stderr
    assert "Traceback" not in out.stderr


ZIGZAG = """
name: zigzag
description: "zigzag with 90 deg corners: 1.5 s pause and a 6.75 s turn at 20 deg/s at each"
duration_s: 90
robots:
  - {name: r1, start: {x_m: 0.0, y_m: 0.0, yaw_deg: 45}}
  - {name: r2, start: {x_m: -1.0, y_m: 0.0, yaw_deg: 45}}
  - {name: r3, start: {x_m: 0.0, y_m: -1.0, yaw_deg: 45}}
reference:
  start: {x_m: 0.0, y_m: 0.0, heading_deg: 45}
  segments:
    - polyline: {points_m: [[0, 0], [3, 3], [6, 0], [9, 3], [12, 0]], speed_mps: 0.3,
                 pause_s: 1.5, turn_rate_dps: 20}
    - hold: {duration_s: 8}
formation:
  - t_s: 0
    shape: {triangle: {l2_m: 1.0, l3_m: 1.0, theta_f_deg: 60}}
"""


def _run_text(tmp_path, text: str, **extra) -> tuple[dict, object, object]:
    path = tmp_path / "mission.yaml"
    path.write_text(text)
    args = args_for("exp-line", **extra)
    args.mission = str(path)
    mission = run_tool.resolve_mission(args)
    result, _ = run_tool.execute(mission, args, progress=False)
    return mission_metrics(mission, result.record, result.names), mission, result.record


@pytest.mark.parametrize("robust", [False, True])
def test_zigzag_corners_turn_the_short_way_and_are_reached_in_the_stop(tmp_path,
                                                                       robust: bool) -> None:
    # Issue 10.3: the leader's turn-drive-turn once took ~8 s per corner and first turned the
    # long way round (180 deg for a 90 deg corner): robust hold error 127 mm. Now it drives on
    # to the corner, turns there by the corner's angle and backs off by a.
    import numpy as np

    from p3dx.control.metrics import _hold_blocks

    m, _, rec = _run_text(tmp_path, ZIGZAG, robust=robust)
    assert m["hold_max_mm"] < 15.0, m
    assert m["hold_heading_max_deg"] < 2.0, m
    assert m["ss_max_mm"] < (40.0 if robust else 5.0), m
    corners = [(a, b) for a, b in _hold_blocks(rec.moving) if a > 0 and b < len(rec.t)]
    assert len(corners) == 3
    for a, b in corners:
        turned = np.sum(np.abs(np.diff(np.unwrap(rec.psi[a:b + 1, 0]))))
        assert turned < np.radians(90) * 1.25, (rec.t[a], np.degrees(turned))


SHAPE_EVERY_8_S = """
name: shapes-every-8-s
description: "line at 0.3 m/s, a formation change every 8 s"
duration_s: 56
robots:
  - {name: r1, start: {x_m: 0.0, y_m: 0.0, yaw_deg: 0}}
  - {name: r2, start: {x_m: -1.0, y_m: 0.0, yaw_deg: 0}}
  - {name: r3, start: {x_m: -2.0, y_m: 0.0, yaw_deg: 0}}
reference:
  start: {x_m: 0.0, y_m: 0.0, heading_deg: 0}
  segments:
    - line: {speed_mps: 0.3, duration_s: 56}
formation:
  - {t_s: 0, shape: {column: {spacing_m: 1.0}}}
  - {t_s: 8, shape: {line_abreast: {spacing_m: 1.0}}}
  - {t_s: 16, shape: {wedge: {spacing_m: 1.0, opening_deg: 90}}}
  - {t_s: 24, shape: {column: {spacing_m: 0.8}}}
  - {t_s: 32, shape: {line_abreast: {spacing_m: 1.2}}}
  - {t_s: 40, shape: {wedge: {spacing_m: 1.0, opening_deg: 60}}}
  - {t_s: 48, shape: {column: {spacing_m: 1.0}}}
"""


def test_a_shape_change_every_8_s_is_measured_between_the_blends(tmp_path) -> None:
    # Issue 10.5: the steady window once began at min(15 s, first event - 7 s) = 1 s: the
    # figure was start-up and no interval after a blend was ever measured.
    m, mission, _ = _run_text(tmp_path, SHAPE_EVERY_8_S)
    starts = [round(w["t_start_s"], 1) for w in m["steady_intervals"]]
    # Each blend is 4 s, then 3 s to settle: from t_s + 7 s to the next change.
    assert starts == [15.0, 23.0, 31.0, 39.0, 47.0, 55.0]
    assert all(w["t_end_s"] < w["t_start_s"] + 1.0 for w in m["steady_intervals"])
    assert not m["steady_fallback"]
    assert m["ss_max_mm"] < 5.0, m
    assert m["worst_interval"]["ss_max_mm"] == m["ss_max_mm"]
