"""Reference trajectories: derivatives, continuity, the paper's geometries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.control import trajectory as tr
from p3dx.control.model import wrap_angle


def reference_cases() -> dict[str, tr.Reference]:
    return {
        "line": tr.Reference([tr.Line(0.3, duration=10.0, heading=0.4)], start=(1.0, -2.0)),
        "circle": tr.Reference([tr.Circle(5.0, 0.2625, turns=1.0)], heading=0.3),
        "circle_cw": tr.Reference(
            [tr.Circle(2.0, 0.5, duration=30.0, direction=-1, centre=(1.0, 1.0),
                       start_angle=2.0)]
        ),
        "eight": tr.Reference([tr.Eight(7.0, 0.3, laps=1.0)], start=(4.0, 0.0),
                              heading=math.pi / 2),
        "gerono": tr.Reference([tr.Lemniscate(3.0, 0.4, laps=1.0)], heading=-1.0),
        "bernoulli": tr.Reference([tr.Lemniscate(4.0, 0.5, kind="bernoulli", laps=1.5)]),
        "mixed": tr.Reference(
            [
                tr.Line(0.3, length=2.0),
                tr.Circle(1.5, 0.3, turns=0.25),
                tr.Hold(2.0),
                tr.Turn(-2.0, 3.0),
                tr.Line(0.25, duration=4.0),
                tr.Eight(1.0, 0.2, laps=0.5),
                tr.Lemniscate(1.0, 0.2, laps=0.3),
                tr.Circle(1.0, 0.3, duration=5.0, start_angle=0.0),
            ],
            start=(-1.0, 0.5),
            heading=0.2,
        ),
        "right_angle": tr.Reference(
            tr.polyline([(-1.0, 0.0), (8.0, 0.0), (8.0, -5.0)], 0.245, pause=1.0,
                        turn_rate=0.3)
        ),
    }


CASES = reference_cases()


def interior_times(ref: tr.Reference, count: int, margin: float = 1e-3) -> np.ndarray:
    """Times strictly inside segments (derivatives may jump at the boundaries)."""
    starts = ref.segment_starts
    out = []
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        if b - a > 4 * margin:
            out.append(np.linspace(a + margin, b - margin, count))
    return np.concatenate(out)


@pytest.mark.parametrize("name", sorted(CASES))
def test_velocity_and_turn_rate_are_the_derivatives(name):
    ref = CASES[name]
    t = interior_times(ref, 97)
    h = 1e-4
    if name == "eight":  # the curvature changes sign where the two circles touch
        half = 2 * math.pi * 7.0 / 0.3
        t = t[np.abs(t - half) > 2 * h]
    p, lo, hi = ref.sample(t), ref.sample(t - h), ref.sample(t + h)
    np.testing.assert_allclose(p.vx, (hi.x - lo.x) / (2 * h), atol=2e-6)
    np.testing.assert_allclose(p.vy, (hi.y - lo.y) / (2 * h), atol=2e-6)
    np.testing.assert_allclose(p.w, wrap_angle(hi.psi - lo.psi) / (2 * h), atol=2e-5)


@pytest.mark.parametrize("name", sorted(CASES))
def test_heading_is_the_direction_of_travel_while_moving(name):
    ref = CASES[name]
    p = ref.sample(interior_times(ref, 51))
    speed = np.hypot(p.vx, p.vy)
    assert np.all(speed[~p.moving] == 0.0)
    travel = np.arctan2(p.vy, p.vx)
    moving = p.moving & (speed > 0)
    np.testing.assert_allclose(wrap_angle(p.psi[moving] - travel[moving]), 0.0, atol=1e-9)
    assert np.all((p.psi > -math.pi) & (p.psi <= math.pi))


@pytest.mark.parametrize("name", sorted(CASES))
def test_positions_are_continuous_between_segments(name):
    ref = CASES[name]
    eps = 1e-7
    for tb in ref.segment_starts:
        a, b = ref.sample(tb - eps), ref.sample(tb + eps)
        assert math.hypot(b.x - a.x, b.y - a.y) < 1e-6


def test_mixed_headings_carry_over_between_segments():
    ref = CASES["mixed"]
    eps = 1e-7
    # Line -> circle -> hold -> turn -> line: the heading is continuous at each junction
    # (the turn starts from the held heading and the line leaves along the turned one).
    for tb in ref.segment_starts[1:6]:
        a, b = ref.sample(tb - eps), ref.sample(tb + eps)
        assert abs(wrap_angle(b.psi - a.psi)) < 1e-5


def test_paper_circle_turns_at_3_deg_per_second():
    ref = CASES["circle"]
    p = ref.sample(np.linspace(0, ref.duration, 200, endpoint=False))
    np.testing.assert_allclose(np.hypot(p.vx, p.vy), 0.2625)
    np.testing.assert_allclose(np.degrees(p.w), 3.0, atol=0.01)
    # A circle of radius 5 tangent to the start heading, ending where it started.
    centre = (-5.0 * math.sin(0.3), 5.0 * math.cos(0.3))
    np.testing.assert_allclose(np.hypot(p.x - centre[0], p.y - centre[1]), 5.0)
    assert ref.duration == pytest.approx(2 * math.pi * 5.0 / 0.2625)
    np.testing.assert_allclose(ref.end_pose[:2], (0.0, 0.0), atol=1e-9)


def test_clockwise_circle_about_a_given_centre():
    p = CASES["circle_cw"].sample(np.linspace(0, 30, 50, endpoint=False))
    np.testing.assert_allclose(np.hypot(p.x - 1.0, p.y - 1.0), 2.0)
    np.testing.assert_allclose(p.w, -0.25)
    first = CASES["circle_cw"].sample(0.0)
    assert (first.x, first.y) == pytest.approx((1 + 2 * math.cos(2), 1 + 2 * math.sin(2)))


def test_eight_is_two_tangent_circles():
    ref = CASES["eight"]
    half = 2 * math.pi * 7.0 / 0.3
    t = np.linspace(0, 2 * half, 400, endpoint=False)
    p = ref.sample(t)
    first = t < half
    # The paper's eight: 7 m circles at 0.3 m/s, +-2.456 deg/s.
    np.testing.assert_allclose(np.degrees(p.w[first]), 2.456, atol=1e-3)
    np.testing.assert_allclose(np.degrees(p.w[~first]), -2.456, atol=1e-3)
    # Left circle centred at (-3, 0), right at (11, 0), touching at the start (4, 0).
    np.testing.assert_allclose(np.hypot(p.x[first] + 3.0, p.y[first]), 7.0)
    np.testing.assert_allclose(np.hypot(p.x[~first] - 11.0, p.y[~first]), 7.0)
    mid_a, mid_b = ref.sample(half - 1e-6), ref.sample(half + 1e-6)
    assert (mid_a.x, mid_a.y) == pytest.approx((4.0, 0.0), abs=1e-5)
    assert abs(wrap_angle(mid_a.psi - mid_b.psi)) < 1e-6
    np.testing.assert_allclose(ref.end_pose, (4.0, 0.0, math.pi / 2), atol=1e-9)


@pytest.mark.parametrize("kind,amp", [("gerono", 3.0), ("bernoulli", 4.0)])
def test_lemniscate_constant_speed_size_and_closure(kind, amp):
    speed = 0.4
    ref = tr.Reference([tr.Lemniscate(amp, speed, kind=kind)], start=(1.0, 2.0), heading=0.0)
    p = ref.sample(np.linspace(0, ref.duration, 2001, endpoint=False))
    np.testing.assert_allclose(np.hypot(p.vx, p.vy), speed, rtol=1e-12)
    # Rotated so that the start heading is 0: the lobes lie along the 45 deg diagonals.
    u = ((p.x - 1.0) + (p.y - 2.0)) / math.sqrt(2)
    v = (-(p.x - 1.0) + (p.y - 2.0)) / math.sqrt(2)
    assert np.abs(u).max() == pytest.approx(amp, rel=1e-5)
    height = 0.5 if kind == "gerono" else 1 / (2 * math.sqrt(2))
    assert np.abs(v).max() == pytest.approx(amp * height, rel=1e-4)
    np.testing.assert_allclose(ref.end_pose[:2], (1.0, 2.0), atol=1e-8)
    assert p.psi[0] == pytest.approx(0.0, abs=1e-9)
    assert p.w[1] > 0  # the first lobe is on the left


def test_right_angle_experiment():
    ref = CASES["right_angle"]
    leg1 = 9.0 / 0.245
    turn = 1.5 * (math.pi / 2) / 0.3
    np.testing.assert_allclose(ref.segment_starts, [0, leg1, leg1 + 1, leg1 + 1 + turn,
                                                    leg1 + 1 + turn + 5 / 0.245])
    before = ref.sample(-1.0)  # the first line's own start, not the default (0, 0)
    assert (before.x, before.y, before.moving) == (-1.0, 0.0, False)
    a = ref.sample(leg1 / 2)
    assert a.moving and a.psi == 0.0 and (a.x, a.y) == pytest.approx((3.5, 0.0))
    stop = ref.sample(leg1 + 0.5)
    assert not stop.moving and (stop.x, stop.y, stop.psi) == pytest.approx((8.0, 0.0, 0.0))
    turning = ref.sample(leg1 + 1 + turn / 2)
    assert not turning.moving
    assert (turning.x, turning.y) == (8.0, 0.0)
    assert turning.psi == pytest.approx(-math.pi / 4)
    assert turning.w == pytest.approx(-1.5 * (math.pi / 2) / turn)  # peak rate
    assert abs(turning.w) == pytest.approx(0.3)
    b = ref.sample(leg1 + 1 + turn + 1.0)
    assert b.moving and b.psi == pytest.approx(-math.pi / 2)
    assert (b.x, b.y) == pytest.approx((8.0, -0.245))
    end = ref.sample(ref.duration + 100)
    assert not end.moving and (end.x, end.y) == pytest.approx((8.0, -5.0))
    assert end.psi == pytest.approx(-math.pi / 2) and end.vx == end.vy == end.w == 0.0


def test_polyline_options():
    pts = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    through = tr.polyline(pts, 0.5)
    assert [type(s).__name__ for s in through] == ["Line", "Line"]
    stops = tr.polyline(pts, 0.5, pause=2.0, final_heading=math.pi)
    assert [type(s).__name__ for s in stops] == ["Line", "Hold", "Line", "Hold", "Turn"]
    ref = tr.Reference(stops)
    assert ref.end_pose == pytest.approx((1.0, 1.0, math.pi))
    with pytest.raises(ValueError, match="consecutive points"):
        tr.polyline([(0, 0), (0, 0)], 0.5)
    with pytest.raises(ValueError, match="points"):
        tr.polyline([(0, 0)], 0.5)


def test_hold_and_own_starts():
    ref = tr.Reference(
        [tr.Line(1.0, duration=1.0), tr.Hold(2.0, heading=1.0), tr.Hold(1.0, position=(5, 5)),
         tr.Line(0.5, duration=1.0, start=(-1.0, -1.0))],
        heading=0.0,
    )
    h = ref.sample(2.0)
    assert (h.x, h.y, h.psi, h.moving) == (1.0, 0.0, 1.0, False)
    j = ref.sample(3.5)
    assert (j.x, j.y, j.psi) == (5.0, 5.0, 1.0)  # jumps to its own position, keeps heading
    k = ref.sample(4.0)
    assert (k.x, k.y) == (-1.0, -1.0) and k.moving
    assert k.vx == pytest.approx(0.5 * math.cos(1.0))


def test_before_start_and_after_end_hold_the_end_poses():
    ref = tr.Reference([tr.Line(1.0, duration=2.0)], start=(3.0, 4.0), heading=math.pi / 2)
    before = ref.sample(-5.0)
    assert (before.x, before.y, before.psi, before.moving) == (3.0, 4.0, math.pi / 2, False)
    assert before.vx == before.vy == 0.0
    after = ref.sample(10.0)
    assert (after.x, after.y) == pytest.approx((3.0, 6.0))
    assert not after.moving


def test_sample_shapes_and_types():
    ref = CASES["mixed"]
    p = ref.sample(1.0)
    assert isinstance(p.x, float) and isinstance(p.moving, bool)
    grid = ref.sample(np.linspace(0, 30, 12).reshape(3, 4))
    assert grid.x.shape == (3, 4) and grid.moving.shape == (3, 4) and grid.moving.dtype == bool


@settings(max_examples=30)
@given(st.floats(-5, CASES["mixed"].duration + 5))
def test_scalar_sample_equals_array_sample(t):
    ref = CASES["mixed"]
    one = ref.sample(t)
    arr = ref.sample(np.array([t, 0.0]))
    for a, b in zip(one, arr, strict=True):
        assert a == b[0]


def test_bad_segments_are_errors():
    with pytest.raises(ValueError, match="exactly one of duration and length"):
        tr.Reference([tr.Line(1.0)])
    with pytest.raises(ValueError, match="radius"):
        tr.Reference([tr.Circle(-1.0, 1.0, turns=1)])
    with pytest.raises(ValueError, match="direction"):
        tr.Reference([tr.Circle(1.0, 1.0, turns=1, direction=2)])
    with pytest.raises(ValueError, match="kind"):
        tr.Reference([tr.Lemniscate(1.0, 1.0, kind="other")])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="not a segment"):
        tr.Reference(["circle"])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="start"):
        tr.Reference([], start=(1.0,))  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["exp-right-angle", "exp-fixed-point", "sim-eight"])
@given(st.floats(-2.0, 80.0), st.integers(0, 12))
@settings(max_examples=60, deadline=None)
def test_moving_at_is_the_samples_moving(name: str, t: float, boundary: int) -> None:
    """`Reference.moving_at` (the controller's cheap question each sample) answers what
    `sample(t).moving` does, at any time and at the segments' edges on either side."""
    from p3dx.control.mission import load_mission
    from p3dx.paths import mission_file

    ref = load_mission(mission_file(name)).reference
    starts = ref._starts
    edge = float(starts[boundary % len(starts)])
    for when in (t, edge, math.nextafter(edge, -math.inf), math.nextafter(edge, math.inf)):
        assert ref.moving_at(when) == ref.sample(when).moving
