"""Formation states, eq. (30) in closed form, the velocity map and the shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from p3dx.control import formation as fm

T0 = 0.1

coords = st.floats(-100, 100, allow_nan=False)
angles = st.floats(-math.pi, math.pi, allow_nan=False)
dists = st.floats(0.05, 20, allow_nan=False)


@st.composite
def formation_states(draw, max_n=7):
    n = draw(st.integers(2, max_n))
    lead = draw(st.tuples(coords, coords))
    rows = draw(st.lists(st.tuples(angles, dists), min_size=n - 1, max_size=n - 1))
    return np.array([lead, *rows], dtype=float)


def dense_jacobian(z: np.ndarray) -> np.ndarray:
    """Eq. (32) assembled as a 2n x 2n matrix from the blocks (tests only)."""
    n = len(z)
    jac = np.zeros((2 * n, 2 * n))
    blocks = fm.jacobian_blocks(z)
    for i in range(n):
        jac[2 * i : 2 * i + 2, 0:2] = np.eye(2)
        if i:
            jac[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = blocks[i - 1]
    return jac


@given(formation_states())
def test_phi_of_phi_inv_is_identity(z):
    z[1:, 0] = fm.wrap_angle(z[1:, 0])
    back = fm.phi(fm.phi_inv(z))
    np.testing.assert_allclose(back[0], z[0])
    np.testing.assert_allclose(back[1:, 1], z[1:, 1], rtol=1e-9, atol=1e-9)
    # Angles agree modulo 2 pi, and both lie in (-pi, pi].
    np.testing.assert_allclose(fm.wrap_angle(back[1:, 0] - z[1:, 0]), 0.0, atol=1e-7)
    assert np.all((back[1:, 0] > -math.pi) & (back[1:, 0] <= math.pi))


@given(hnp.arrays(float, st.tuples(st.integers(2, 7), st.just(2)), elements=coords))
def test_phi_inv_of_phi_is_identity(xi):
    d = xi[1:] - xi[0]
    assume(np.all(np.hypot(d[:, 0], d[:, 1]) > 1e-3))
    np.testing.assert_allclose(fm.phi_inv(fm.phi(xi)), xi, rtol=1e-12, atol=1e-9)


@given(formation_states())
def test_jacobian_matches_numerical_derivative_of_phi_inv(z):
    jac = dense_jacobian(z)
    n = len(z)
    num = np.zeros((2 * n, 2 * n))
    h = 1e-6
    for j in range(2 * n):
        dz = np.zeros(2 * n)
        dz[j] = h
        hi = fm.phi_inv(z + dz.reshape(n, 2)).ravel()
        lo = fm.phi_inv(z - dz.reshape(n, 2)).ravel()
        num[:, j] = (hi - lo) / (2 * h)
    np.testing.assert_allclose(jac, num, atol=1e-6 * max(1.0, z[1:, 1].max()))


@given(formation_states())
def test_det_j_is_the_product_of_the_distances_up_to_sign(z):
    jac = dense_jacobian(z)
    n = len(z)
    expected = (-1) ** (n - 1) * np.prod(z[1:, 1])
    assert np.linalg.det(jac) == pytest.approx(expected, rel=1e-8)


@given(formation_states(), st.integers(0, 2**32 - 1))
def test_apply_jacobian_equals_the_dense_product(z, seed):
    dz = np.random.default_rng(seed).normal(size=z.shape)
    np.testing.assert_allclose(
        fm.apply_jacobian(z, dz).ravel(), dense_jacobian(z) @ dz.ravel(), atol=1e-9
    )


def test_phi_wraps_bearings_including_minus_pi():
    xi = np.array([[0.0, 0.0], [-1.0, -0.0], [0.0, -2.0]])
    z = fm.phi(xi)
    assert z[1, 0] == math.pi
    assert z[2, 0] == pytest.approx(-math.pi / 2)
    np.testing.assert_allclose(z[1:, 1], [1.0, 2.0])


def test_batch_of_formations():
    rng = np.random.default_rng(0)
    xi = rng.normal(size=(4, 5, 2))
    z = fm.phi(xi)
    for b in range(4):
        np.testing.assert_array_equal(z[b], fm.phi(xi[b]))
    np.testing.assert_allclose(fm.phi_inv(z), xi, atol=1e-12)


# --- shapes --------------------------------------------------------------------------------


def test_triangle_is_the_papers_definition():
    psi1 = 0.7
    tf = math.radians(60)
    zd = fm.desired_formation([1.0, 2.0], psi1, fm.triangle(0.8, 0.9, tf))
    np.testing.assert_allclose(zd[0], [1.0, 2.0])
    np.testing.assert_allclose(zd[1], [fm.wrap_angle(psi1 + math.pi - tf / 2), 0.8])
    np.testing.assert_allclose(zd[2], [fm.wrap_angle(psi1 + math.pi + tf / 2), 0.9])
    xi = fm.desired_positions([0.0, 0.0], 0.0, fm.triangle(1.0, 1.0, tf))
    assert xi[1, 0] < 0 and xi[1, 1] > 0  # behind left
    assert xi[2, 0] < 0 and xi[2, 1] < 0  # behind right
    np.testing.assert_allclose(np.hypot(*(xi[1] - xi[2])), 1.0)  # equilateral at 60 deg


def test_wedge_of_three_is_the_triangle():
    a, b = fm.wedge(3, 0.75, math.radians(90)), fm.triangle(0.75, 0.75, math.radians(90))
    np.testing.assert_allclose(a.l, b.l)
    np.testing.assert_allclose(a.bearing, b.bearing)


def test_presets_in_the_leader_frame():
    col = fm.column(4, 0.6).offsets()
    np.testing.assert_allclose(col, [[-0.6, 0], [-1.2, 0], [-1.8, 0]], atol=1e-12)
    row = fm.line_abreast(5, 0.5).offsets()
    np.testing.assert_allclose(row, [[0, 0.5], [0, -0.5], [0, 1.0], [0, -1.0]], atol=1e-12)
    v = fm.wedge(5, 1.0, math.radians(90)).offsets()
    s = math.sqrt(0.5)
    np.testing.assert_allclose(v, [[-s, s], [-s, -s], [-2 * s, 2 * s], [-2 * s, -2 * s]])


@given(st.integers(2, 40), st.floats(0.3, 3))
def test_presets_keep_robots_apart(n, spacing):
    for shape in (fm.column(n, spacing), fm.line_abreast(n, spacing), fm.wedge(n, spacing)):
        assert shape.n_robots == n
        pts = np.vstack([[0.0, 0.0], shape.offsets()])
        gaps = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
        gaps[np.diag_indices(n)] = np.inf
        assert gaps.min() >= spacing * 0.99


def test_shape_validation():
    with pytest.raises(ValueError, match="> 0"):
        fm.Shape(np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="equal length"):
        fm.Shape(np.array([1.0, 1.0]), np.array([0.0]))
    with pytest.raises(ValueError, match="n >= 2"):
        fm.column(1, 1.0)
    with pytest.raises(ValueError, match="spacing"):
        fm.wedge(3, -1.0)


@given(angles, angles, st.floats(0, 2 * math.pi))
def test_formation_turns_with_its_leader(psi, turn, tf):
    shape = fm.triangle(1.1, 0.7, tf)
    lead = np.array([3.0, -2.0])
    before = fm.desired_positions(lead, psi, shape) - lead
    after = fm.desired_positions(lead, psi + turn, shape) - lead
    c, s = math.cos(turn), math.sin(turn)
    rotated = before @ np.array([[c, s], [-s, c]])
    np.testing.assert_allclose(after, rotated, atol=1e-9)


def test_blend_shape_ends_midpoint_and_short_way_round():
    a = fm.Shape(np.array([1.0, 2.0]), np.radians([170.0, 0.0]))
    b = fm.Shape(np.array([3.0, 2.0]), np.radians([-170.0, 90.0]))
    for s, shape in ((0.0, a), (1.0, b), (-1.0, a), (2.0, b)):
        m = fm.blend_shape(a, b, s)
        np.testing.assert_allclose(m.l, shape.l)
        np.testing.assert_allclose(fm.wrap_angle(m.bearing - shape.bearing), 0, atol=1e-12)
    mid = fm.blend_shape(a, b, 0.5)
    np.testing.assert_allclose(mid.l, [2.0, 2.0])
    # 170 deg to -170 deg passes through 180, not through 0.
    np.testing.assert_allclose(abs(mid.bearing[0]), math.pi)
    np.testing.assert_allclose(mid.bearing[1], math.radians(45))
    # Smoothstep: slow at the ends.
    early = fm.blend_shape(a, b, 0.1).l[0] - 1.0
    assert early == pytest.approx(2.0 * (3 * 0.01 - 2 * 0.001))
    with pytest.raises(ValueError, match="robots"):
        fm.blend_shape(a, fm.column(4, 1.0), 0.5)


# --- the controller -------------------------------------------------------------------------


def run_kinematic(ref, shape, law, k, steps, xi0, heading_of=None):
    """xi(k+1) = xi(k) + T0 * eta(k): the formation as a pure kinematic integrator."""
    xi = np.array(xi0, dtype=float)
    for i in range(steps):
        (p0, h0), (p1, h1) = ref(i), ref(i + 1)
        zd = fm.desired_formation(p0, h0, shape)
        zdn = fm.desired_formation(p1, h1, shape)
        xi = xi + T0 * fm.formation_control(xi, zd, zdn, T0, k, k, law=law)
    p, h = ref(steps)
    return xi, fm.desired_positions(p, h, shape)


def circle_ref(radius, speed):
    rate = speed / radius

    def ref(i):
        ang = rate * i * T0
        return np.array([radius * math.sin(ang), radius * (1 - math.cos(ang))]), ang

    return ref


def line_ref(speed, heading):
    def ref(i):
        d = speed * i * T0
        return np.array([d * math.cos(heading), d * math.sin(heading)]), heading

    return ref


START = [[0.5, 0.0], [-1.5, 0.0], [-0.5, 0.0]]  # the paper's circle case


@pytest.mark.parametrize("k", [0.2, 0.35, 0.8])
def test_feedforward_law_has_no_steady_lag_on_a_turning_formation(k):
    xi, xd = run_kinematic(circle_ref(5.0, 0.2625), fm.triangle(1, 1, math.radians(60)),
                           "feedforward", k, 600, START)
    assert np.abs(xi - xd).max() < 1e-9


def test_feedforward_law_converges_like_one_minus_k():
    ref = line_ref(0.3, 0.4)
    shape = fm.triangle(1, 1, 1.0)
    p, h = ref(0)
    start = fm.desired_positions(p, h, shape) + np.array([[0.0, 0.01], [0.01, 0], [0, -0.01]])
    for steps in (5, 10):
        xi, xd = run_kinematic(ref, shape, "feedforward", 0.3, steps, start)
        err = np.abs(xi[0] - xd[0]).max()
        assert err == pytest.approx(0.01 * 0.7**steps, rel=1e-9)


@pytest.mark.parametrize("k", [0.35, 0.6])
def test_paper_law_lags_by_v_t0_times_one_over_k_minus_one(k):
    v, heading = 0.3, 0.5
    shape = fm.triangle(1, 1, math.radians(60))
    xi, xd = run_kinematic(line_ref(v, heading), shape, "paper", k, 400, START)
    lag = (xd - xi) @ np.array([math.cos(heading), math.sin(heading)])
    np.testing.assert_allclose(lag, v * T0 * (1 / k - 1), rtol=1e-6)
    side = (xd - xi) @ np.array([-math.sin(heading), math.cos(heading)])
    np.testing.assert_allclose(side, 0.0, atol=1e-9)


def test_paper_law_lag_on_the_papers_circle():
    # NOTES.md: at kx = 0.35 the lag is ~56 mm at 0.26 m/s with rho = 1.
    xi, xd = run_kinematic(circle_ref(5.0, 0.2625), fm.triangle(1, 1, math.radians(60)),
                           "paper", 0.35, 1500, START)
    err = np.hypot(*(xd - xi).T)
    assert err[0] == pytest.approx(0.2625 * T0 * (1 / 0.35 - 1), rel=1e-3)
    assert np.all(err > 0.04)


def test_large_bearing_errors_take_the_short_way_round():
    # Desired alpha just below +pi, measured just above -pi: a 0.02 rad error, not 2 pi.
    lead = np.array([0.0, 0.0])
    zd = np.array([[0.0, 0.0], [math.pi - 0.01, 1.0]])
    own = fm.phi_inv(np.array([[0.0, 0.0], [-math.pi + 0.01, 1.0]]))[1]
    for law in ("paper", "feedforward"):
        eta = fm.follower_velocity(lead, own, lead, lead, zd[1], zd[1], T0, 0.5, 0.5, law=law)
        # Moves about 0.5 * 0.02 m along the circle, towards +y (the shorter way).
        assert np.hypot(*eta) * T0 == pytest.approx(0.5 * 0.02, rel=1e-3)
        assert eta[1] > 0


def test_centralised_step_equals_the_decentralised_followers():
    rng = np.random.default_rng(3)
    n = 6
    xi = rng.uniform(-3, 3, (n, 2))
    zd = fm.desired_formation([0.2, 0.1], 0.4, fm.wedge(n, 0.9))
    zdn = fm.desired_formation([0.23, 0.11], 0.42, fm.wedge(n, 0.9))
    kx, ky = rng.uniform(0.2, 0.9, n), rng.uniform(0.2, 0.9, n)
    for law in ("paper", "feedforward"):
        eta = fm.formation_control(xi, zd, zdn, T0, kx, ky, law=law)
        lead = fm.leader_velocity(xi[0], zd[0], zdn[0], T0, kx[0], ky[0], law=law)
        np.testing.assert_allclose(eta[0], lead, rtol=1e-14)
        for i in range(1, n):
            one = fm.follower_velocity(xi[0], xi[i], zd[0], zdn[0], zd[i], zdn[i], T0,
                                       kx[i], ky[i], law=law)
            np.testing.assert_allclose(eta[i], one, rtol=1e-12, atol=1e-14)


def test_batch_control_equals_per_formation():
    rng = np.random.default_rng(4)
    xi = rng.uniform(-3, 3, (5, 4, 2))
    zd = fm.desired_formation(rng.normal(size=(5, 2)), rng.normal(size=5), fm.column(4, 1))
    zdn = fm.desired_formation(rng.normal(size=(5, 2)), rng.normal(size=5), fm.column(4, 1))
    eta = fm.formation_control(xi, zd, zdn, T0, 0.4, 0.5)
    for b in range(5):
        np.testing.assert_allclose(eta[b], fm.formation_control(xi[b], zd[b], zdn[b], T0,
                                                                0.4, 0.5), rtol=1e-13)


def test_paper_law_is_j_times_the_error_over_t0():
    rng = np.random.default_rng(5)
    xi = rng.uniform(-3, 3, (4, 2))
    z = fm.phi(xi)
    zdn = fm.desired_formation([0.0, 1.0], 2.0, fm.column(4, 1))
    eta = fm.formation_control(xi, None, zdn, T0, 1.0, 1.0, law="paper")
    e = fm.formation_error(z, zdn)
    np.testing.assert_allclose(eta, fm.apply_jacobian(z, e) / T0, rtol=1e-12)


def test_disturbance_estimate_is_compensated():
    # A known drift rho on every robot: xi' = eta + rho. The feedforward law with the same
    # rho keeps the formation exactly on the reference.
    rho = np.array([[0.05, -0.02], [0.01, 0.03], [-0.04, 0.0]])
    ref = circle_ref(3.0, 0.3)
    shape = fm.triangle(1, 1, 1)
    p, h = ref(0)
    xi = fm.desired_positions(p, h, shape)
    for i in range(200):
        (p0, h0), (p1, h1) = ref(i), ref(i + 1)
        zd, zdn = fm.desired_formation(p0, h0, shape), fm.desired_formation(p1, h1, shape)
        xi = xi + T0 * (fm.formation_control(xi, zd, zdn, T0, 0.5, 0.5, rho=rho) + rho)
    p, h = ref(200)
    np.testing.assert_allclose(xi, fm.desired_positions(p, h, shape), atol=1e-9)


def test_follower_on_top_of_the_leader_gives_finite_velocity():
    eta = fm.formation_control(np.zeros((2, 2)), np.array([[0, 0], [math.pi, 1.0]]),
                               np.array([[0, 0], [math.pi, 1.0]]), T0, 0.5, 0.5)
    assert np.all(np.isfinite(eta))


def test_feedforward_needs_the_present_desired_state():
    with pytest.raises(ValueError, match="desired state at sample k"):
        fm.formation_control(np.zeros((3, 2)), None, np.ones((3, 2)), T0, 0.5, 0.5)
    with pytest.raises(ValueError, match="law"):
        fm.formation_control(np.zeros((3, 2)), None, np.ones((3, 2)), T0, 0.5, 0.5, law="x")


# --- velocity map ---------------------------------------------------------------------------


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-10, 10), st.floats(0.05, 1.0))
def test_velocity_map_inverts_the_first_two_rows_of_eq1(xdot, ydot, psi, a):
    ud, wd = fm.velocity_map(np.array([xdot, ydot]), psi, a)
    back = fm.offset_velocity(ud, wd, psi, a)
    np.testing.assert_allclose(back, [xdot, ydot], atol=1e-9)


@given(st.floats(-2, 2), st.floats(-5, 5), st.floats(-10, 10), st.floats(0.05, 1.0))
def test_offset_velocity_then_velocity_map_gives_back_u_w(u, w, psi, a):
    ud, wd = fm.velocity_map(fm.offset_velocity(u, w, psi, a), psi, a)
    assert ud == pytest.approx(u, abs=1e-9)
    assert wd == pytest.approx(w, abs=1e-9)


@settings(max_examples=25)
@given(hnp.arrays(float, (6, 2), elements=st.floats(-3, 3)), hnp.arrays(float, 6,
       elements=angles))
def test_velocity_map_vectorised(eta, psi):
    a = np.linspace(0.1, 0.3, 6)
    ud, wd = fm.velocity_map(eta, psi, a)
    for i in range(6):
        u1, w1 = fm.velocity_map(eta[i], psi[i], a[i])
        assert (ud[i], wd[i]) == (u1, w1)


# --- the desired-position form and the fast paths -------------------------------------------


@settings(max_examples=30)
@given(st.integers(2, 8), st.integers(0, 2**32 - 1), st.sampled_from(["paper", "feedforward"]))
def test_control_from_positions_equals_control_from_formation_states(n, seed, law):
    rng = np.random.default_rng(seed)
    xi = rng.uniform(-5, 5, (3, n, 2))  # a batch of three formations
    shape = fm.wedge(n, rng.uniform(0.3, 2.0), rng.uniform(0, 2 * math.pi))
    lead, heading = rng.uniform(-5, 5, (3, 2)), rng.uniform(-4, 4, 3)
    zd = fm.desired_formation(lead, heading, shape)
    zdn = fm.desired_formation(lead + 0.03, heading + 0.01, shape)
    kx, ky = rng.uniform(0.1, 0.9, n), rng.uniform(0.1, 0.9, n)
    a = fm.formation_control(xi, zd, zdn, T0, kx, ky, law=law)
    b = fm.formation_control_xy(xi, fm.phi_inv(zd), fm.phi_inv(zdn), T0, kx, ky, law=law)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


@given(st.tuples(coords, coords), st.floats(-20, 20), st.integers(2, 12), st.floats(0.2, 3))
def test_desired_positions_is_phi_inv_of_the_desired_formation(lead, heading, n, spacing):
    shape = fm.wedge(n, spacing, 1.1)
    np.testing.assert_allclose(
        fm.desired_positions(lead, heading, shape),
        fm.phi_inv(fm.desired_formation(lead, heading, shape)),
        rtol=1e-12, atol=1e-9,
    )


def test_exactly_opposite_bearing_error_is_plus_pi():
    # Follower straight ahead of the leader, wanted straight behind: e_alpha = +pi, so it
    # goes round counter-clockwise (the J_i row (-l sin a, l cos a) e_alpha at a = 0).
    lead = np.array([0.0, 0.0])
    eta = fm.follower_velocity(lead, np.array([1.0, 0.0]), lead, lead,
                               np.array([math.pi, 1.0]), np.array([math.pi, 1.0]), T0, 1.0, 1.0)
    np.testing.assert_allclose(eta * T0, [0.0, math.pi], atol=1e-12)


def test_velocity_map_at_half_turn_headings():
    for psi in (math.pi, -math.pi, np.array([math.pi, -math.pi, 0.0, 1e-12])):
        ud, wd = fm.velocity_map(np.array([1.0, 2.0]) * np.ones(np.shape(psi) + (2,)), psi, 0.2)
        c, s = np.cos(psi), np.sin(psi)
        np.testing.assert_allclose(ud, c + 2 * s, atol=1e-15)
        np.testing.assert_allclose(wd, (2 * c - s) / 0.2, atol=1e-14)


def test_tangent_feedforward_would_leave_a_steady_error():
    # Why the feedforward uses the exact increment Phi^-1(zd(k+1)) - Phi^-1(zd(k)): the
    # tangent J(zd(k)) (zd(k+1) - zd(k)) misses the chord of a turning formation, and the
    # feedback then holds a steady error (here about a millimetre).
    ref = circle_ref(2.0, 0.5)  # 14 deg/s
    shape = fm.triangle(1.5, 1.5, math.radians(60))
    k = 0.35
    p, h = ref(0)
    tangent = exact = fm.desired_positions(p, h, shape)
    for i in range(400):
        (p0, h0), (p1, h1) = ref(i), ref(i + 1)
        zd, zdn = fm.desired_formation(p0, h0, shape), fm.desired_formation(p1, h1, shape)
        exact = exact + T0 * fm.formation_control(exact, zd, zdn, T0, k, k)
        fb = fm.formation_control(tangent, zd, zd, T0, k, k)  # feedback only
        ff = fm.apply_jacobian(zd, fm.formation_error(zd, zdn)) / T0
        tangent = tangent + T0 * (fb + ff)
    p, h = ref(400)
    xd = fm.desired_positions(p, h, shape)
    assert np.abs(exact - xd).max() < 1e-9
    assert np.abs(tangent - xd).max() > 1e-5


def test_bench_control_measures_every_size():
    from p3dx.tools import bench_control

    rows = bench_control.measure(quick=True)
    assert [r["robots"] for r in rows] == [3, 100, 1000, 10000]
    for r in rows:
        assert r["control_step_ms"] > 0 and r["model_step_10ms_ms"] > 0


def full_loop(formation_law, dynamic_law, seconds=30.0, k=0.35, ku=0.8):
    """The paper's circle case through eq. (30), the velocity map, eq. (23), saturation and
    the plant of eq. (1); returns per-robot position errors from 20 s on."""
    from p3dx.control import dynamic, model, trajectory

    ref = trajectory.Reference([trajectory.Circle(5.0, 0.2625, turns=1.0)])
    shape = fm.triangle(1.0, 1.0, math.radians(60))
    s = np.array([[0.5, 0, 0, 0, 0], [-1.5, 0, 0, 0, 0], [-0.5, 0, 0, 0, 0]], float)
    errors = []
    for i in range(round(seconds / T0)):
        r0, r1 = ref.sample(i * T0), ref.sample((i + 1) * T0)
        xd = fm.desired_positions((r0.x, r0.y), r0.psi, shape)
        xdn = fm.desired_positions((r1.x, r1.y), r1.psi, shape)
        eta = fm.formation_control_xy(s[:, :2], xd, xdn, T0, k, k, law=formation_law)
        ud, wd = fm.velocity_map(eta, s[:, 2], model.A_PAPER)
        uc, wc = dynamic.dynamic_control(s, ud, wd, model.THETA_PAPER, T0, ku, ku,
                                         law=dynamic_law)
        uc, wc = dynamic.saturate(uc, wc, 1.2, math.radians(300))
        s = model.step(s, np.column_stack([uc, wc]), model.THETA_PAPER, model.A_PAPER, T0)
        if (i + 1) * T0 >= 20.0:
            errors.append(np.hypot(*(xdn - s[:, :2]).T))
    return np.array(errors).max(axis=0)


def test_full_loop_lags_as_notes_predict():
    from p3dx.control import dynamic, model

    rho = dynamic.velocity_ratio(model.THETA_PAPER, T0, 0.8)
    # Paper laws: v t0 (1/(k rho) - 1), ~57 mm, the level of the paper's reported errors.
    paper = full_loop("paper", "paper")
    assert paper[0] == pytest.approx(0.2625 * T0 * (1 / (0.35 * rho) - 1), rel=0.01)
    # Feedforward formation law with eq. (23) as printed: v t0 (1 - rho)/(k rho), ~8 mm.
    mixed = full_loop("feedforward", "paper")
    assert mixed[0] == pytest.approx(0.2625 * T0 * (1 - rho) / (0.35 * rho), rel=0.01)
    # Both feedforward: what is left is the heading turning within a sample, < 1 mm.
    assert full_loop("feedforward", "feedforward").max() < 1e-3
