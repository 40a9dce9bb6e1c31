"""The dynamic-model controller of eq. (23), its gains and the command saturation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from p3dx.control import dynamic, model
from p3dx.control.model import A_PAPER, THETA_PAPER

T0 = 0.1


def euler_step(s, c, th, t0, du=0.0, dw=0.0):
    """Rows 4-5 of eq. (14), the Euler model eq. (23) is designed on."""
    t1, t2, t3, t4, t5, t6 = th
    u, w = s[..., 3], s[..., 4]
    u1 = u + t0 * (t3 / t1 * w**2 - t4 / t1 * u + c[0] / t1 + du)
    w1 = w + t0 * (-t5 / t2 * u * w - t6 / t2 * w + c[1] / t2 + dw)
    return u1, w1


def closed_loop(ud, wd, ku, kw, law, seconds=6.0, theta_plant=THETA_PAPER):
    s = np.zeros((len(ud), 5))
    for _ in range(round(seconds / T0)):
        uc, wc = dynamic.dynamic_control(s, ud, wd, THETA_PAPER, T0, ku, kw, law=law)
        s = model.step(s, np.column_stack([uc, wc]), theta_plant, A_PAPER, T0)
    return s


@given(
    st.floats(-1.2, 1.2), st.floats(-3, 3), st.floats(-1.2, 1.2), st.floats(-3, 3),
    st.floats(-0.5, 0.5), st.floats(-0.5, 0.5),
)
def test_with_unit_gains_the_euler_model_reaches_the_desired_speeds_in_one_sample(
    u, w, ud, wd, du, dw
):
    s = np.array([0.0, 0.0, 0.0, u, w])
    uc, wc = dynamic.dynamic_control(s, ud, wd, THETA_PAPER, T0, 1.0, 1.0, du, dw)
    u1, w1 = euler_step(s, (uc, wc), THETA_PAPER, T0, du, dw)
    assert u1 == pytest.approx(ud, abs=1e-12)
    assert w1 == pytest.approx(wd, abs=1e-12)


def test_true_response_from_rest_gets_82_percent_of_the_way_in_one_sample():
    uc, wc = dynamic.dynamic_control(np.zeros(5), 0.3, 0.0, THETA_PAPER, T0, 1.0, 1.0)
    s = model.step(np.zeros(5), [uc, wc], THETA_PAPER, A_PAPER, T0)
    x = T0 * THETA_PAPER[3] / THETA_PAPER[0]
    assert s[3] / 0.3 == pytest.approx((1 - math.exp(-x)) / x, rel=1e-7)
    assert s[3] / 0.3 == pytest.approx(0.82, abs=0.005)


@given(st.floats(0.1, 10), st.floats(0.0, 10), st.floats(0.1, 10), st.floats(0.0, 10))
def test_gains_from_k_minimise_the_cost_of_eq_20(k3, k5, k4, k6):
    # Gamma restricted to uc: k3^2 (ud - u_{k+1})^2 + k5^2 uc^2 with u_{k+1} from eq. (14);
    # it is quadratic in uc, so its minimiser follows from three evaluations.
    s = np.array([0.0, 0.0, 0.0, 0.2, 0.4])
    ud, wd = 0.5, -0.3
    ku, kw = dynamic.gains_from_k(k3, k4, k5, k6, THETA_PAPER, T0)
    uc, wc = dynamic.dynamic_control(s, ud, wd, THETA_PAPER, T0, ku, kw)

    def argmin(cost):
        c0, c1, c2 = cost(-1.0), cost(0.0), cost(1.0)
        return -(c2 - c0) / (2 * (c2 - 2 * c1 + c0))

    def cost_u(v):
        return k3**2 * (ud - euler_step(s, (v, 0.0), THETA_PAPER, T0)[0]) ** 2 + k5**2 * v**2

    def cost_w(v):
        return k4**2 * (wd - euler_step(s, (0.0, v), THETA_PAPER, T0)[1]) ** 2 + k6**2 * v**2

    assert uc == pytest.approx(argmin(cost_u), rel=1e-6, abs=1e-9)
    assert wc == pytest.approx(argmin(cost_w), rel=1e-6, abs=1e-9)
    assert 0 < ku <= 1 and 0 < kw <= 1


def test_gains_without_command_penalty_are_one():
    ku, kw = dynamic.gains_from_k(1.0, 1.0, 0.0, 0.0, THETA_PAPER, T0)
    assert ku == kw == 1.0


def test_unit_gains_drive_the_model_to_the_desired_speeds():
    ud = np.array([0.3, -0.5, 0.0, 1.0])
    wd = np.array([0.0, 0.5, -2.0, 1.0])
    s = closed_loop(ud, wd, 1.0, 1.0, "paper")
    np.testing.assert_allclose(s[:, 3], ud, atol=1e-9)
    np.testing.assert_allclose(s[:, 4], wd, atol=1e-9)


def test_paper_law_with_gains_below_one_settles_at_rho_times_the_desired_speed():
    ud = np.array([0.3, -0.5, 1.0])
    s = closed_loop(ud, np.zeros(3), 0.8, 0.8, "paper")
    rho = dynamic.velocity_ratio(THETA_PAPER, T0, 0.8)
    assert 0.85 < rho < 0.95
    np.testing.assert_allclose(s[:, 3], rho * ud, rtol=1e-9)


def test_feedforward_law_with_gains_below_one_reaches_the_desired_speeds():
    ud = np.array([0.3, -0.5, 0.0, 1.0])
    wd = np.array([0.0, 0.5, -2.0, 1.0])
    s = closed_loop(ud, wd, 0.6, 0.6, "feedforward")
    np.testing.assert_allclose(s[:, 3], ud, atol=1e-9)
    np.testing.assert_allclose(s[:, 4], wd, atol=1e-9)


def test_feedforward_law_with_a_plant_twenty_percent_off_settles_where_predicted():
    plant = THETA_PAPER * np.array([1.2, 0.8, 1.2, 0.8, 1.2, 0.8])
    ud, wd, k = 0.4, 0.6, 0.8
    s = closed_loop(np.array([ud]), np.array([wd]), k, k, "feedforward",
                    seconds=10, theta_plant=plant)
    # Steady state: the plant's damping equals the controller's hold term plus k*theta/t0
    # times the speed error, for each row (coupled through theta3, theta5).
    m1, m2, m3, m4, m5, m6 = THETA_PAPER
    p1, p2, p3, p4, p5, p6 = plant
    # The change of speed is sized on the model held over the sample (x / (1 - e^-x)).
    def held(x):
        return x / -math.expm1(-x)

    gu = k * m1 / T0 * held(m4 * T0 / m1)
    u, w = ud, wd
    for _ in range(100):
        gw = k * m2 / T0 * held((m6 + m5 * u) * T0 / m2)
        u = (gu * ud + (p3 - m3) * w * w) / (gu + p4 - m4)
        w = gw * wd / (gw + p6 - m6 + (p5 - m5) * u)
    assert s[0, 3] == pytest.approx(u, rel=1e-6)
    assert s[0, 4] == pytest.approx(w, rel=1e-6)
    assert abs(u - ud) < 0.15 * ud and abs(w - wd) < 0.15 * wd


@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(-3, 3), st.floats(-3, 3),
       st.floats(0.3, 1.0))
def test_feedforward_law_moves_the_held_model_ku_of_the_way_in_one_sample(u, ud, w, wd, k):
    # One row at a time (the other speed at zero, so that theta3 and theta5 do not couple
    # them): the true response to the command held over the sample, not its Euler step.
    for s, row in ((np.array([0, 0, 0, u, 0.0]), 3), (np.array([0, 0, 0, 0.0, w]), 4)):
        target = ud if row == 3 else wd
        uc, wc = dynamic.dynamic_control(s, ud if row == 3 else 0.0, wd if row == 4 else 0.0,
                                         THETA_PAPER, T0, k, k, law="feedforward")
        cmd = [uc, 0.0] if row == 3 else [0.0, wc]
        s1 = model.step(s, cmd, THETA_PAPER, A_PAPER, T0, max_substep=T0 / 50)
        assert s1[row] == pytest.approx(s[row] + k * (target - s[row]), rel=1e-5, abs=1e-6)


def test_per_robot_theta_and_gains_broadcast():
    rng = np.random.default_rng(0)
    s = np.column_stack([np.zeros((5, 3)), rng.uniform(-1, 1, (5, 2))])
    th = THETA_PAPER * rng.uniform(0.8, 1.2, (5, 6))
    ku, kw = rng.uniform(0.3, 1, 5), rng.uniform(0.3, 1, 5)
    ud, wd = rng.uniform(-1, 1, 5), rng.uniform(-1, 1, 5)
    uc, wc = dynamic.dynamic_control(s, ud, wd, th, T0, ku, kw)
    for i in range(5):
        ui, wi = dynamic.dynamic_control(s[i], ud[i], wd[i], th[i], T0, ku[i], kw[i])
        assert uc[i] == ui and wc[i] == wi


def test_unknown_law_is_an_error():
    with pytest.raises(ValueError, match="law"):
        dynamic.dynamic_control(np.zeros(5), 0, 0, THETA_PAPER, T0, 1, 1, law="nope")
    with pytest.raises(ValueError, match="mode"):
        dynamic.saturate(1, 1, 1, 1, mode="nope")


speeds = st.floats(-50, 50, allow_nan=False)


@given(speeds, speeds, st.floats(0.1, 2), st.floats(0.1, 6))
def test_clip_saturation_respects_limits_and_keeps_small_commands(uc, wc, vmax, wmax):
    u, w = dynamic.saturate(uc, wc, vmax, wmax)
    assert abs(u) <= vmax and abs(w) <= wmax
    if abs(uc) <= vmax:
        assert u == uc
    if abs(wc) <= wmax:
        assert w == wc
    assert u * uc >= 0 and w * wc >= 0


@given(speeds, speeds, st.floats(0.1, 2), st.floats(0.1, 6))
def test_scale_saturation_respects_limits_and_keeps_the_curvature(uc, wc, vmax, wmax):
    u, w = dynamic.saturate(uc, wc, vmax, wmax, mode="scale")
    assert abs(u) <= vmax * (1 + 1e-12) and abs(w) <= wmax * (1 + 1e-12)
    assert u * wc == pytest.approx(w * uc, rel=1e-9, abs=1e-12)
    if abs(uc) <= vmax and abs(wc) <= wmax:
        assert (u, w) == (uc, wc)


def test_saturated_loop_never_commands_beyond_the_limits():
    # Far-off desired speeds, as right after a start metres away from the formation.
    s = np.zeros((2, 5))
    vmax, wmax = 1.2, math.radians(300)
    for k in range(60):
        ud = np.array([30.0, -30.0]) * (1 if k < 30 else 0)
        wd = np.array([-40.0, 40.0]) * (1 if k < 30 else 0)
        uc, wc = dynamic.dynamic_control(s, ud, wd, THETA_PAPER, T0, 0.8, 0.8)
        uc, wc = dynamic.saturate(uc, wc, vmax, wmax)
        assert np.all(np.abs(uc) <= vmax) and np.all(np.abs(wc) <= wmax)
        s = model.step(s, np.column_stack([uc, wc]), THETA_PAPER, A_PAPER, T0)
        # Steady speed under the limits, the theta3*w^2 coupling included.
        bound = (vmax + abs(THETA_PAPER[2]) * wmax**2) / THETA_PAPER[3]
        assert np.all(np.abs(s[:, 3]) <= bound)
        assert np.all(np.abs(s[:, 4]) <= wmax / (THETA_PAPER[5] - abs(THETA_PAPER[4]) * bound))
    np.testing.assert_allclose(s[:, 3:], 0.0, atol=1e-3)  # and it settles once released
