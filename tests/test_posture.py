"""Turn-drive-turn to a final pose, simulated with the plant of eq. (1) at T0 = 0.1 s."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.control import dynamic, model
from p3dx.control.model import A_PAPER, THETA_PAPER
from p3dx.control.posture import Phase, PostureController

T0 = 0.1


def drive_to(start, goal, theta_plant, seconds=60.0, ku=0.8, kw=0.8):
    """Simulate; return the final state and the step at which the controller said done."""
    pc = PostureController(goal, A_PAPER)
    s = np.asarray(start, dtype=float)
    done_at = None
    for k in range(round(seconds / T0)):
        cmd = pc.step(s)
        if np.all(cmd.done) and done_at is None:
            done_at = k
        uc, wc = dynamic.dynamic_control(s, cmd.ud, cmd.wd, THETA_PAPER, T0, ku, kw)
        uc, wc = dynamic.saturate(uc, wc, 1.2, math.radians(300))
        s = model.step(s, np.stack([uc, wc], axis=-1), theta_plant, A_PAPER, T0)
        if done_at is not None and k > done_at + 20:  # and it stays there for 2 s
            break
    return s, done_at


def pose_error(s, goal):
    return math.hypot(s[0] - goal[0], s[1] - goal[1]), abs(model.wrap_angle(s[2] - goal[2]))


def test_paper_experiment_1_stop_at_5_0_with_heading_45_deg():
    start = [4.8, 0.05, 0.0, 0.3, 0.0]  # arriving along the line at the reference speed
    goal = np.array([5.0, 0.0, math.radians(45)])
    s, done_at = drive_to(start, goal, THETA_PAPER)
    assert done_at is not None
    pos, ang = pose_error(s, goal)
    assert pos <= 0.015 and ang <= math.radians(2)


@settings(max_examples=15, deadline=None)
@given(
    st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi)),
    st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi)),
    st.lists(st.floats(0.8, 1.2), min_size=6, max_size=6),
)
def test_reaches_any_pose_with_the_plant_twenty_percent_off(start, goal, scale):
    plant = THETA_PAPER * np.array(scale)
    s, done_at = drive_to([*start, 0.0, 0.0], np.array(goal), plant)
    assert done_at is not None
    pos, ang = pose_error(s, goal)
    assert pos <= 0.015
    assert ang <= math.radians(2)


def test_turning_in_place_alone_would_miss_the_position():
    # Why the manoeuvre is needed: the offset point moves a*sin(dpsi) ~ 0.14 m by turning
    # 45 deg on the spot, so a goal reached before the turn is lost by the turn.
    s = np.array([5.0, 0.0, 0.0, 0.0, 0.0])
    axle = model.axle_pose(s, A_PAPER)
    after = model.offset_point(axle[0], axle[1], math.radians(45), A_PAPER)
    assert math.hypot(after[0] - 5.0, after[1]) == pytest.approx(
        2 * A_PAPER * math.sin(math.radians(22.5)), rel=1e-12
    )
    s_end, _ = drive_to(s, np.array([5.0, 0.0, math.radians(45)]), THETA_PAPER)
    assert pose_error(s_end, (5.0, 0.0, math.radians(45)))[0] < 0.015


def test_vectorised_over_robots_with_phases():
    # Robot 2's axle is already on its goal (the axle goal is the offset goal minus a
    # along the final heading); only the final turn is left.
    final = -1.0
    goals = np.array(
        [[1.0, 0.0, 0.0], [0.0, 2.0, math.pi],
         [A_PAPER * math.cos(final), A_PAPER * math.sin(final), final]]
    )
    starts = np.zeros((3, 5))
    starts[:, 0] = A_PAPER  # every axle at the origin, heading 0
    pc = PostureController(goals, A_PAPER)
    cmd = pc.step(starts)
    assert cmd.ud.shape == (3,) and cmd.phase.shape == (3,)
    assert cmd.phase[2] == Phase.ALIGN
    assert cmd.ud[2] == 0.0 and cmd.wd[2] < 0
    s = starts
    for _ in range(400):
        cmd = pc.step(s)
        uc, wc = dynamic.dynamic_control(s, cmd.ud, cmd.wd, THETA_PAPER, T0, 0.8, 0.8)
        s = model.step(s, np.column_stack([uc, wc]), THETA_PAPER, A_PAPER, T0)
    assert np.all(cmd.done)
    for i in range(3):
        pos, ang = pose_error(s[i], goals[i])
        assert pos <= 0.015 and ang <= math.radians(2)


def test_limits_are_respected():
    pc = PostureController([10.0, 10.0, 0.0], A_PAPER, v_max=0.25, w_max=0.5)
    for psi in np.linspace(-3, 3, 13):
        for phase in Phase:
            pc.phase[:] = phase
            cmd = pc.step([0.0, 0.0, psi, 0.0, 0.0])
            assert abs(cmd.ud) <= 0.25 and abs(cmd.wd) <= 0.5


def test_bad_goal_is_an_error():
    with pytest.raises(ValueError, match="goal"):
        PostureController([1.0, 2.0], A_PAPER)
    with pytest.raises(ValueError, match="v_max"):
        PostureController([1.0, 2.0, 0.0], A_PAPER, v_max=0.0)


@pytest.mark.parametrize("corner_deg", [45.0, 90.0, -90.0, 135.0])
def test_a_corner_turns_by_its_angle_only(corner_deg):
    # On its goal with a new heading (a polyline's corner): the direct plan would turn to the
    # chord between the two axle goals first, 180 deg in all whatever the corner. Via the
    # goal the axle drives on to the corner, turns by the corner's angle there, backs off a.
    goal = np.array([3.0, 3.0, math.radians(45.0 + corner_deg)])
    s = np.array([3.0, 3.0, math.radians(45.0), 0.3, 0.0])  # arriving at 0.3 m/s
    pc = PostureController(goal, A_PAPER, w_max=math.radians(100))  # MissionController's
    headings = [s[2]]
    done_at = None
    for k in range(200):
        cmd = pc.step(s)
        if cmd.done and done_at is None:
            done_at = k
        uc, wc = dynamic.dynamic_control(s, cmd.ud, cmd.wd, THETA_PAPER, T0, 0.8, 0.8)
        s = model.step(s, np.array([uc, wc]), THETA_PAPER * 1.2, A_PAPER, T0)
        headings.append(s[2])
    assert bool(pc.via[0])
    turned = np.sum(np.abs(np.diff(np.unwrap(headings))))
    assert turned < math.radians(abs(corner_deg)) * 1.15 + math.radians(3)
    # well within the 1.5 s pause and 6.75 s turn at 20 deg/s
    assert done_at is not None and done_at * T0 < 6.5, done_at * T0
    pos, ang = pose_error(s, goal)
    assert pos <= 0.01 and ang <= math.radians(1)
