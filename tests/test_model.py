"""The plant of eq. (1): integration accuracy, steady states, geometry, identification."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.control import model
from p3dx.control.model import A_PAPER, THETA_PAPER


def rhs_eq1(s: np.ndarray, c: np.ndarray, th: np.ndarray, a, d: np.ndarray) -> np.ndarray:
    """Eq. (1) written out again, independently of p3dx.control.model."""
    x, y, psi, u, w = s.T
    t1, t2, t3, t4, t5, t6 = th.T
    return np.stack(
        [
            u * np.cos(psi) - a * w * np.sin(psi) + d[:, 0],
            u * np.sin(psi) + a * w * np.cos(psi) + d[:, 1],
            w,
            t3 / t1 * w**2 - t4 / t1 * u + c[:, 0] / t1 + d[:, 2],
            -t5 / t2 * u * w - t6 / t2 * w + c[:, 1] / t2 + d[:, 3],
        ],
        axis=1,
    )


def midpoint(s, c, th, a, d, duration, h):
    """Fine explicit-midpoint integration (second order) for reference solutions."""
    n = round(duration / h)
    for _ in range(n):
        k1 = rhs_eq1(s, c, th, a, d)
        s = s + h * rhs_eq1(s + 0.5 * h * k1, c, th, a, d)
    return s


def random_case(rng: np.random.Generator, n: int):
    state = np.column_stack(
        [
            rng.uniform(-5, 5, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-math.pi, math.pi, n),
            rng.uniform(-1.2, 1.2, n),
            rng.uniform(-3, 3, n),
        ]
    )
    command = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-5, 5, n)])
    theta = THETA_PAPER * rng.uniform(0.8, 1.2, (n, 6))
    a = rng.uniform(0.1, 0.3, n)
    delta = rng.normal(0, 0.05, (n, 4))
    return state, command, theta, a, delta


def test_derivative_is_eq1():
    rng = np.random.default_rng(1)
    s, c, th, a, d = random_case(rng, 50)
    np.testing.assert_allclose(model.derivative(s, c, th, a, d), rhs_eq1(s, c, th, a, d))
    no_delta = rhs_eq1(s, c, th, a, np.zeros((50, 4)))
    np.testing.assert_allclose(model.derivative(s, c, th, a), no_delta)


def test_step_matches_fine_integration_over_a_sample():
    rng = np.random.default_rng(2)
    s, c, th, a, d = random_case(rng, 16)
    ref = midpoint(s, c, th, a, d, 0.1, 2e-5)
    got = model.step(s, c, th, a, 0.1, d)
    pos_err = np.hypot(*(got[:, :2] - ref[:, :2]).T)
    assert pos_err.max() < 1e-6
    np.testing.assert_allclose(got[:, 2:], ref[:, 2:], atol=1e-6)


def test_long_run_at_emulator_rate_stays_within_a_tenth_of_a_millimetre():
    # 60 s of 10 ms calls with the command changing every 0.1 s, against the same run with
    # half-size substeps: RK4 converges at h^4, so the difference is 15/16 of the error.
    rng = np.random.default_rng(3)
    s, _, th, a, _ = random_case(rng, 4)
    s[:, 3:] = 0.0
    coarse, fine = s.copy(), s.copy()
    for k in range(6000):
        if k % 10 == 0:
            c = np.column_stack([rng.uniform(-1.0, 1.0, 4), rng.uniform(-3, 3, 4)])
        coarse = model.step(coarse, c, th, a, 0.01)
        fine = model.step(fine, c, th, a, 0.01, max_substep=0.005)
    travelled = np.abs(coarse[:, :2]).max()
    assert travelled > 1.0  # the robots did drive
    assert np.hypot(*(coarse[:, :2] - fine[:, :2]).T).max() < 1e-4


def test_step_does_not_modify_its_input_and_keeps_shape():
    s = np.array([1.0, 2.0, 0.3, 0.2, 0.1])
    before = s.copy()
    out = model.step(s, [0.4, 0.2], THETA_PAPER, A_PAPER, 0.1)
    assert out.shape == (5,)
    np.testing.assert_array_equal(s, before)


def test_vectorised_step_equals_per_robot_steps():
    rng = np.random.default_rng(4)
    s, c, th, a, d = random_case(rng, 7)
    batch = model.step(s, c, th, a, 0.1, d)
    for i in range(7):
        single = model.step(s[i], c[i], th[i], a[i], 0.1, d[i])
        np.testing.assert_allclose(batch[i], single, rtol=0, atol=1e-15)


def test_steady_forward_speed_is_uc_over_theta4():
    s = np.zeros((3, 5))
    uc = np.array([0.3, -0.6, 1.0])
    c = np.column_stack([uc, np.zeros(3)])
    for _ in range(100):  # 10 s, ~40 time constants
        s = model.step(s, c, THETA_PAPER, A_PAPER, 0.1)
    np.testing.assert_allclose(s[:, 3], uc / THETA_PAPER[3], rtol=1e-12)
    np.testing.assert_allclose(s[:, 4], 0.0, atol=1e-15)


def test_steady_turn_rate_is_wc_over_theta6_when_u_is_held_at_zero():
    wc = np.array([0.5, -1.5])
    w_ss = wc / THETA_PAPER[5]
    # uc cancels theta3*w^2 so that u stays at 0 (otherwise the coupling moves it).
    c = np.column_stack([-THETA_PAPER[2] * w_ss**2, wc])
    s = np.zeros((2, 5))
    s[:, 4] = w_ss  # start on the steady turn rate: u must stay 0, w must stay w_ss
    s = model.step(s, c, THETA_PAPER, A_PAPER, 5.0)
    np.testing.assert_allclose(s[:, 3], 0.0, atol=1e-14)
    np.testing.assert_allclose(s[:, 4], w_ss, rtol=1e-12)
    s = np.zeros((2, 5))
    for _ in range(100):
        s = model.step(s, c, THETA_PAPER, A_PAPER, 0.1)
    np.testing.assert_allclose(s[:, 4], w_ss, rtol=1e-6)
    np.testing.assert_allclose(model.steady_state(c, THETA_PAPER)[:, 1], w_ss, rtol=1e-12)


def test_time_constants():
    tau_u, tau_w = model.time_constants(THETA_PAPER)
    assert tau_u == pytest.approx(0.24089 / 0.99629)
    assert tau_w == pytest.approx(0.2424 / 1.0915)
    # u after one time constant from rest: 1 - 1/e of the way (w = 0, so no coupling).
    s = model.step(np.zeros(5), [0.5, 0.0], THETA_PAPER, A_PAPER, tau_u)
    assert s[3] / (0.5 / THETA_PAPER[3]) == pytest.approx(1 - math.exp(-1), abs=1e-7)
    # w likewise, with uc cancelling the theta3*w^2 pull on u so that u stays ~0.
    s = np.zeros(5)
    w_ss = 1.0 / THETA_PAPER[5]
    for _ in range(100):
        w_now = s[4]
        s = model.step(s, [-THETA_PAPER[2] * w_now**2, 1.0], THETA_PAPER, A_PAPER, tau_w / 100)
    assert s[4] / w_ss == pytest.approx(1 - math.exp(-1), abs=1e-5)


def test_disturbance_on_position_rows_is_a_drift():
    s = model.step(np.zeros(5), [0.0, 0.0], THETA_PAPER, A_PAPER, 0.5, [0.1, -0.2, 0, 0])
    np.testing.assert_allclose(s, [0.05, -0.1, 0, 0, 0], atol=1e-15)


def test_offset_point_moves_sideways_when_turning_on_the_spot():
    # Pure rotation: the axle centre stays, the offset point moves on a circle of radius a.
    s0 = np.array([A_PAPER, 0.0, 0.0, 0.0, 1.0])
    c = [-THETA_PAPER[2] * 1.0, THETA_PAPER[5] * 1.0]  # hold u = 0, w = 1
    s1 = model.step(s0, c, THETA_PAPER, A_PAPER, math.pi / 2)
    np.testing.assert_allclose(model.axle_pose(s1, A_PAPER)[:2], [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(s1[:3], [0.0, A_PAPER, math.pi / 2], atol=1e-9)


finite = st.floats(-50, 50, allow_nan=False)


@given(finite, finite, st.floats(-10, 10), st.floats(0.0, 1.0))
def test_axle_pose_and_offset_point_are_inverse(x, y, psi, a):
    axle = model.axle_pose(np.array([x, y, psi, 0.0, 0.0]), a)
    assert axle[2] == psi
    back = model.offset_point(axle[0], axle[1], axle[2], a)
    np.testing.assert_allclose(back, [x, y], atol=1e-12)
    assert math.hypot(axle[0] - x, axle[1] - y) == pytest.approx(a, abs=1e-12)


@given(st.floats(-2, 2), st.floats(-6, 6), st.floats(0.2, 0.6))
def test_wheel_speeds_and_body_speeds_are_inverse(u, w, track):
    vl, vr = model.wheel_speeds(u, w, track)
    assert vr - vl == pytest.approx(w * track)
    u2, w2 = model.body_speeds(vl, vr, track)
    assert u2 == pytest.approx(u, abs=1e-12)
    assert w2 == pytest.approx(w, abs=1e-12)


@given(st.floats(-1e3, 1e3))
def test_wrap_angle_range_and_equivalence(x):
    wr = float(model.wrap_angle(x))
    assert -math.pi < wr <= math.pi
    assert math.cos(wr) == pytest.approx(math.cos(x), abs=1e-9)
    assert math.sin(wr) == pytest.approx(math.sin(x), abs=1e-9)


def test_wrap_angle_maps_minus_pi_to_pi():
    assert model.wrap_angle(-math.pi) == math.pi
    assert model.wrap_angle(math.pi) == math.pi


def test_regressor_reconstructs_the_commands():
    rng = np.random.default_rng(5)
    s, c, th, a, _ = random_case(rng, 30)
    th = np.broadcast_to(THETA_PAPER, th.shape)
    d = model.derivative(s, c, th, a)
    yu, yw = model.regressor(s[:, 3], s[:, 4], d[:, 3], d[:, 4])
    assert yu.shape == yw.shape == (30, 3)
    np.testing.assert_allclose(yu @ THETA_PAPER[[0, 2, 3]], c[:, 0], atol=1e-12)
    np.testing.assert_allclose(yw @ THETA_PAPER[[1, 4, 5]], c[:, 1], atol=1e-12)


def simulate_experiment(theta, rng, seconds=60.0, dt=0.1, noise=0.003):
    """A calibration run: random steps of uc and wc (turning while driving), noisy velocities."""
    k = round(seconds / dt)
    uc = np.repeat(rng.uniform(-0.7, 0.7, k // 15 + 1), 15)[:k]
    wc = np.repeat(rng.uniform(-1.5, 1.5, k // 11 + 1), 11)[:k]
    s = np.zeros(5)
    u, w = np.empty(k), np.empty(k)
    for i in range(k):
        u[i], w[i] = s[3], s[4]
        s = model.step(s, (uc[i], wc[i]), theta, A_PAPER, dt)
    return uc, wc, u + rng.normal(0, noise, k), w + rng.normal(0, noise, k)


@settings(max_examples=12, deadline=None)
@given(
    st.lists(st.floats(0.8, 1.2), min_size=6, max_size=6),
    st.integers(0, 2**32 - 1),
)
def test_fit_theta_recovers_theta_from_noisy_data(scale, seed):
    theta = THETA_PAPER * np.array(scale)
    rng = np.random.default_rng(seed)
    uc, wc, u, w = simulate_experiment(theta, rng)
    fit = model.fit_theta(uc, wc, u, w, 0.1)
    assert fit.samples == len(u)
    # The dominant parameters to 2 %, all within 5 standard errors.
    for i in (0, 1, 3, 5):
        assert fit.theta[i] == pytest.approx(theta[i], rel=0.02)
    assert np.all(np.abs(fit.theta - theta) <= 5 * fit.stderr + 1e-9)
    assert np.all(fit.stderr > 0)
    assert fit.rms_u == pytest.approx(0.003, rel=0.2)
    assert fit.rms_w == pytest.approx(0.003, rel=0.2)


def test_fit_theta_with_command_delay():
    rng = np.random.default_rng(7)
    uc, wc, u, w = simulate_experiment(THETA_PAPER, rng, noise=0.002)
    # Pretend the log recorded commands two samples before they acted.
    uc_logged = np.concatenate([uc[2:], [0.0, 0.0]])
    wc_logged = np.concatenate([wc[2:], [0.0, 0.0]])
    fit = model.fit_theta(uc_logged, wc_logged, u, w, 0.1, delay=2)
    np.testing.assert_allclose(fit.theta[[0, 1, 3, 5]], THETA_PAPER[[0, 1, 3, 5]], rtol=0.02)


def test_fit_theta_rejects_bad_input():
    z = np.zeros(100)
    with pytest.raises(ValueError, match="equal length"):
        model.fit_theta(z, z, z, z[:50], 0.1)
    with pytest.raises(ValueError, match="at least 20"):
        model.fit_theta(z[:10], z[:10], z[:10], z[:10], 0.1)
    with pytest.raises(ValueError, match="dt"):
        model.fit_theta(z, z, z, z, 0.0)
    bad = z.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        model.fit_theta(z, z, bad, z, 0.1)


def test_as_theta_validates():
    np.testing.assert_array_equal(model.as_theta(list(THETA_PAPER)), THETA_PAPER)
    assert model.as_theta(np.tile(THETA_PAPER, (4, 1))).shape == (4, 6)
    with pytest.raises(ValueError, match="6 values"):
        model.as_theta([1, 2, 3])
    with pytest.raises(ValueError, match="theta4 must be > 0"):
        model.as_theta([0.2, 0.2, 0.0, -1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        model.as_theta([0.2, 0.2, 0.0, np.inf, 0.0, 1.0])
