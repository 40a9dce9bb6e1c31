"""Mission files: loading, validation messages, schedule, events, metrics and the control step."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from p3dx.control import model as M
from p3dx.control.mission import (
    MissionController,
    MissionError,
    load_mission,
    parse_mission,
    steady_mask,
    steady_windows,
)
from p3dx.paths import fixture

MISSIONS = sorted(fixture("missions").glob("*.yaml"))


def base() -> dict:
    return yaml.safe_load(fixture("missions", "sim-line.yaml").read_text())


def test_the_seven_paper_cases_load() -> None:
    names = {load_mission(p).name for p in MISSIONS}
    assert names == {"sim-circle", "sim-eight", "sim-line", "exp-line", "exp-fixed-point",
                     "exp-circle", "exp-right-angle"}


def test_circle_keeps_geometry_and_speed() -> None:
    m = load_mission(fixture("missions", "sim-circle.yaml"))
    ref = m.reference.sample(np.linspace(0, 100, 11))
    speed = np.hypot(ref.vx, ref.vy)
    assert np.allclose(speed, 0.2625)
    # 262.5 mm/s on a 5 m circle turns at 3.0 deg/s (the paper prints 25.1).
    assert np.allclose(np.degrees(ref.w), 3.0, atol=0.01)
    assert np.allclose(np.hypot(ref.x, ref.y - 5.0), 5.0)
    assert m.robots[1].start == (-1.5, 0.0, 0.0)


def test_schedule_blends_between_shapes() -> None:
    m = load_mission(fixture("missions", "sim-line.yaml"))
    assert np.allclose(m.shape_at(10.0).l, [1.25, 1.25])
    assert np.allclose(m.shape_at(30.0).l, [0.6, 1.2])
    mid = m.shape_at(22.0)  # half-way through the 4 s blend
    assert 0.6 < mid.l[0] < 1.25
    assert np.allclose(m.shape_at(45.0).bearing, [math.pi - math.pi / 3, -(math.pi - math.pi / 3)])


def test_events_and_steady_state_window() -> None:
    m = load_mission(fixture("missions", "exp-fixed-point.yaml"))
    events = m.events()
    assert events[0] == pytest.approx(16.7, abs=0.05)  # the reference stops at (5, 0)
    t = np.arange(0, 45, 0.1)
    moving = np.asarray(m.reference.sample(t).moving)
    mask = steady_mask(m, t, moving)
    # From the start-up's 15 s until the stop.
    assert not mask[t < 14.95].any()
    assert mask[(t > 14.95) & (t < 16.6)].all()
    assert not mask[t > 16.8].any()


def test_steady_windows_run_between_transitions() -> None:
    # A blend of 4 s at 20 s, a stop at 30 s, a start again at 35 s.
    data = base()
    data["duration_s"] = 60
    data["reference"]["segments"] = [{"line": {"speed_mps": 0.3, "duration_s": 30}},
                                     {"hold": {"duration_s": 5}},
                                     {"line": {"speed_mps": 0.3, "duration_s": 25}}]
    data["formation"] = data["formation"][:2]
    m = parse_mission(data)
    t = np.round(np.arange(0, 60, 0.1), 6)
    windows, mask, fallback = steady_windows(m, t, np.asarray(m.reference.sample(t).moving))
    assert not fallback
    spans = [(w.t_start_s, w.t_end_s) for w in windows]
    # start-up to the change; 3 s after the blend's end to the stop; 5 s after the start on
    assert spans == [(15.0, pytest.approx(19.9)), (27.0, pytest.approx(29.9)),
                     (40.0, pytest.approx(59.9))]
    assert mask.sum() == sum(w.last - w.first + 1 for w in windows)
    # A run too short for any interval: the moving samples of its second half.
    short = t[t < 10]
    windows, _, fallback = steady_windows(m, short, np.ones(len(short), bool))
    assert fallback and windows[0].t_start_s == pytest.approx(5.0)


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda d: d.pop("duration_s"), ["duration_s", "required"]),
        (lambda d: d.__setitem__("duration_s", "long"), ["duration_s", "number"]),
        (lambda d: d["robots"][1]["start"].__setitem__("x_m", None), ["robots[1].start.x_m"]),
        (lambda d: d["robots"][0].__setitem__("nmae", "x"), ["robots[0].nmae", "name"]),
        (lambda d: d.__setitem__("t0", 0.1), ["t0", "unknown", "t0_s"]),
        (lambda d: d["formation"][0]["shape"].__setitem__("triangle", {"l2_m": 1}),
         ["formation[0].shape.triangle.l3_m", "missing"]),
        (lambda d: d["formation"][1].__setitem__("t_s", 0), ["formation", "increasing"]),
        (lambda d: d["reference"]["segments"].append({"spiral": {}}), ["segments[1]", "spiral"]),
        (lambda d: d["reference"]["segments"][0]["line"].__setitem__("speed_mps", -1),
         ["segments[0].line.speed_mps", ">= 0"]),
        (lambda d: d["controller"].__setitem__("law", "magic"), ["controller.law", "feedforward"]),
        (lambda d: d["controller"]["gains"].__setitem__("kx", 2), ["gains.kx", "<= 1"]),
        (lambda d: d.__setitem__("robots", d["robots"][:1]),
         ["formation", "one robot has no formation"]),
        (lambda d: d.__setitem__("emulator", {"theta_scale": [[1, 1]]}),
         ["emulator.theta_scale[0]", "6 finite factors"]),
        # Issue 20: a first polyline's first point silently replaced reference.start.
        (lambda d: d["reference"].__setitem__("segments", [{"polyline": {
            "points_m": [[2.0, 1.0], [6.0, 1.0]], "speed_mps": 0.3}}]),
         ["segments[0].polyline.points_m[0]", "reference's start", "[2.0, 1.0]"]),
    ],
)
def test_each_mistake_gets_one_clear_message(edit, words) -> None:
    data = base()
    edit(data)
    with pytest.raises(MissionError) as info:
        parse_mission(data, "m.yaml")
    message = str(info.value)
    assert message.startswith("m.yaml: ")
    for word in words:
        assert word in message


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nrobots: [\n")
    with pytest.raises(MissionError, match=r"bad.yaml:\d+: not valid YAML"):
        load_mission(bad)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(MissionError, match="expected a mapping"):
        load_mission(bad)


def simulate(mission, plant_theta=None, steps=None):
    """The controller on the plant model alone (no protocol): the control law's own error."""
    n = mission.n_robots
    theta = np.tile(M.THETA_PAPER, (n, 1))
    a = np.full(n, M.A_PAPER)
    ctl = MissionController(mission, theta, a, np.full(n, 1.2), np.full(n, math.radians(300)))
    x = np.zeros((n, 5))
    for i, r in enumerate(mission.robots):
        x[i, :3] = r.start
    errs = []
    for k in range(steps or int(mission.duration_s / mission.t0_s)):
        res = ctl.step(k, x)
        errs.append(np.hypot(*(x[:, :2] - res.xi_d).T))
        x = M.step(x, np.stack([res.uc, res.wc], -1),
                   theta if plant_theta is None else plant_theta, a, mission.t0_s)
    return np.array(errs)


def test_feedforward_converges_on_the_line_and_paper_law_lags() -> None:
    m = load_mission(fixture("missions", "exp-line.yaml"))
    errs = simulate(m)
    assert errs[0].max() > 0.5  # the followers start far from their places
    assert errs[200:].max() < 0.002
    import dataclasses

    paper = dataclasses.replace(m, controller=dataclasses.replace(
        m.controller, law="paper", kx=0.35, ky=0.35))
    lag = simulate(paper)[200:].max()
    # NOTES.md: about 57 mm at 0.26 m/s, so ~65 mm at 0.3 m/s.
    assert 0.04 < lag < 0.09


def test_fixed_point_reaches_position_and_heading() -> None:
    m = load_mission(fixture("missions", "exp-fixed-point.yaml"))
    n = m.n_robots
    theta = np.tile(M.THETA_PAPER, (n, 1))
    a = np.full(n, M.A_PAPER)
    ctl = MissionController(m, theta, a, np.full(n, 1.2), np.full(n, math.radians(300)))
    x = np.zeros((n, 5))
    for i, r in enumerate(m.robots):
        x[i, :3] = r.start
    for k in range(int(m.duration_s / m.t0_s)):
        res = ctl.step(k, x)
        x = M.step(x, np.stack([res.uc, res.wc], -1), theta, a, m.t0_s)
    assert res.mode == "posture"
    assert np.hypot(x[0, 0] - 5.0, x[0, 1]) < 0.015
    assert abs(math.degrees(x[0, 2]) - 45.0) < 2.0
    assert np.max(np.hypot(*(x[:, :2] - res.xi_d).T)) < 0.015


def test_pair_mission_gives_the_followers_row_of_the_whole_formation() -> None:
    from p3dx.control.mission import pair_mission

    m = load_mission(fixture("missions", "sim-line.yaml"))
    n = m.n_robots
    theta = np.tile(M.THETA_PAPER, (n, 1))
    a = np.full(n, M.A_PAPER)
    full = MissionController(m, theta, a, np.full(n, 1.2), np.full(n, 5.0))
    pairs = [MissionController(pair_mission(m, i), theta[:2], a[:2], np.full(2, 1.2),
                               np.full(2, 5.0)) for i in range(1, n)]
    rng = np.random.default_rng(3)
    x = np.zeros((n, 5))
    for i, r in enumerate(m.robots):
        x[i, :3] = r.start
    for k in range(300):  # across the formation change at 20 s
        res = full.step(k, x)
        for i, ctl in enumerate(pairs, start=1):
            one = ctl.step(k, x[[0, i]])
            assert one.uc[1] == pytest.approx(res.uc[i], abs=1e-9)
            assert one.wc[1] == pytest.approx(res.wc[i], abs=1e-9)
            assert one.uc[0] == pytest.approx(res.uc[0], abs=1e-9)
        x = M.step(x, np.stack([res.uc, res.wc], -1), theta, a, m.t0_s)
        x[:, 3:] += rng.normal(0, 0.002, (n, 2))


@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-math.pi, math.pi),
       st.floats(0.05, 0.5))
def test_axle_start_and_offset_point_are_inverse(x: float, y: float, yaw: float, a: float) -> None:
    from types import SimpleNamespace

    from p3dx.mission.runner import axle_start, offset_state

    ax, ay, ayaw = axle_start((x, y, yaw), a)
    state = SimpleNamespace(x=ax, y=ay, yaw=ayaw, v=0.3, w=-0.2)  # what a RobotState offers
    assert offset_state(state, a) == pytest.approx((x, y, yaw, 0.3, -0.2), abs=1e-9)


# ---------------------------------------------------------------------------------------------
# Bounds: nothing a file or a message sets can exhaust the computer (issue 9, item 2)


def test_a_tiny_control_period_is_refused_at_once() -> None:
    # t0_s 1e-9 once asked for 149 GiB of tables; it must fail in the parser, quickly, saying
    # which values work.
    import time

    data = base()
    data["t0_s"] = 1e-9
    started = time.perf_counter()
    with pytest.raises(MissionError) as info:
        parse_mission(data, "m.yaml")
    assert time.perf_counter() - started < 0.5
    message = str(info.value)
    assert "m.yaml: t0_s" in message and "SIP" in message and "0.1" in message


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda d: d.__setitem__("duration_s", 1e7), ["duration_s", "<= 3600"]),
        (lambda d: d.__setitem__("robots", [dict(d["robots"][0], name=f"r{i}")
                                            for i in range(40)]), ["robots", "at most"]),
        (lambda d: d["reference"].__setitem__("segments", [{"hold": {"duration_s": 1}}] * 5000),
         ["reference.segments", "at most"]),
        (lambda d: d.__setitem__("description", "x" * 100_000), ["description", "at most"]),
        (lambda d: d["robots"][0].__setitem__("name", "r" * 1000), ["robots[0].name", "at most"]),
        (lambda d: d.__setitem__("formation", [dict(d["formation"][0], t_s=float(i))
                                               for i in range(5000)]), ["formation", "at most"]),
    ],
)
def test_every_size_a_file_sets_is_bounded(edit, words) -> None:
    data = base()
    edit(data)
    with pytest.raises(MissionError) as info:
        parse_mission(data, "m.yaml")
    for word in words:
        assert word in str(info.value)


def test_a_one_hour_missions_controller_memory_is_bounded() -> None:
    # The controller used to tabulate the whole mission when built (a daemon built it twice):
    # memory grew with duration / t0. Now the tables are built lazily, a block at a time.
    import tracemalloc

    data = base()
    data["duration_s"] = 3600
    data["reference"]["segments"] = [{"circle": {"radius_m": 5.0, "speed_mps": 0.3,
                                                 "turns": 40}},
                                     {"hold": {"duration_s": 1800, "heading_deg": 90}}]
    data["formation"] = data["formation"][:1]
    mission = parse_mission(data, "m.yaml")
    n = mission.n_robots
    states = np.zeros((n, 5))

    def controller() -> MissionController:
        return MissionController(mission, np.tile(M.THETA_PAPER, (n, 1)), np.full(n, M.A_PAPER),
                                 np.full(n, 1.2), np.full(n, math.radians(300)))

    controller().step(0, states)  # the modules numpy imports on first use are not the mission's
    tracemalloc.start()
    try:
        ctl = controller()
        for k in (0, 1, 2, 18_000, 18_001, 20_000, 35_999):
            ctl.step(k, states)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    print(f"controller peak {peak} bytes")
    assert peak < CONTROLLER_MEMORY_BOUND_BYTES, peak


# The bound the README states for one mission's controller, whatever its duration.
CONTROLLER_MEMORY_BOUND_BYTES = 1_000_000


def test_the_formation_heading_bends_no_sharper_where_its_window_meets_a_stop() -> None:
    # A lemniscate into a hold: the averaged heading's rate must change near the stop no more
    # sharply than along the path (a window cut off where it met the stop bent it: final-511,
    # a follower 3 m out, 5.4 mm two seconds before the stop).
    data = {"name": "window", "duration_s": 40.0,
            "robots": [{"name": "r1", "start": {"x_m": 0.0, "y_m": 0.0}},
                       {"name": "r2", "start": {"x_m": -3.0, "y_m": 0.0}}],
            "reference": {"start": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0}, "segments": [
                {"lemniscate": {"half_width_m": 4.0, "speed_mps": 0.35, "laps": 0.5,
                                "kind": "bernoulli"}},
                {"hold": {"duration_s": 8.0}}]},
            "formation": [{"t_s": 0, "shape": {"column": {"spacing_m": 3.0}}}]}
    mission = parse_mission(data)
    ctl = MissionController(mission, np.zeros((2, 6)), np.full(2, 0.2), np.ones(2), np.ones(2))
    stop = float(mission.reference.phase_changes[1])
    t = np.arange(0.0, stop, mission.t0_s)
    heading = np.unwrap([ctl.formation_heading(float(tk)) for tk in t])
    bend = np.abs(np.diff(heading, 2))
    near = t[1:-1] > stop - 4.5
    assert bend[near].max() <= 1.5 * bend[(~near) & (t[1:-1] > 4.5)].max()
