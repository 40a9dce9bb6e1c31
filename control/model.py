"""The plant of eq. (1): the theta-parameter dynamic model of a unicycle robot.

State, per robot, is ``(x, y, psi, u, w)``: the position of the point ``a`` metres ahead of
the wheel axle (the *offset point*), the heading, the forward speed and the turn rate. The
inputs are the velocity commands ``(uc, wc)`` sent to the robot's own velocity loops. The
optional disturbance is ``delta = (dx, dy, du, dw)``, the rows of eq. (1)'s delta that are not
identically zero.

Shapes. Every function works on one robot (``state`` of shape ``(5,)``) or on many
(``(N, 5)``; any leading dimensions broadcast). ``theta`` is ``(6,)`` or ``(N, 6)`` (per-robot
values), ``a`` a float or an ``(N,)`` array. Nothing loops over robots in Python.

Units: SI (m, s, rad). theta is identified for u in m/s and w in rad/s.

The functions in the control loop do not validate their arguments (they run every 10 ms for
many robots); validate once at the boundary with :func:`as_theta`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: The identified parameters of the paper: theta1..theta6 (theta4 is printed as "theta4 bar 0").
THETA_PAPER: FloatArray = np.array([0.24089, 0.2424, -0.00093603, 0.99629, -0.0037256, 1.0915])
THETA_PAPER.setflags(write=False)
#: Distance of the controlled point ahead of the wheel axle in the paper, metres.
A_PAPER: float = 0.2

#: Column indices of the state vector.
X, Y, PSI, U, W = range(5)


def as_theta(theta: ArrayLike, name: str = "theta") -> FloatArray:
    """Validate ``theta`` (shape ``(6,)`` or ``(N, 6)``) and return it as a float array.

    theta1, theta2 (inertias) and theta4, theta6 (damping) must be positive: otherwise the
    model has no stable steady state and the controllers divide by zero.
    """
    arr = np.asarray(theta, dtype=float)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 6:
        raise ValueError(f"{name}: expected 6 values (or N rows of 6), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: values must be finite, got {arr.tolist()}")
    for i in (0, 1, 3, 5):
        if np.any(arr[..., i] <= 0):
            raise ValueError(f"{name}: theta{i + 1} must be > 0, got {arr[..., i].tolist()}")
    return arr


def derivative(
    state: ArrayLike,
    command: ArrayLike,
    theta: ArrayLike,
    a: ArrayLike,
    delta: ArrayLike | None = None,
) -> FloatArray:
    """Right-hand side of eq. (1): d/dt of ``(x, y, psi, u, w)``, same shape as ``state``."""
    s = np.asarray(state, dtype=float)
    c = np.asarray(command, dtype=float)
    th = np.asarray(theta, dtype=float)
    psi, u, w = s[..., PSI], s[..., U], s[..., W]
    cp, sp = np.cos(psi), np.sin(psi)
    aw = np.asarray(a, dtype=float) * w
    t1, t2, t3, t4, t5, t6 = (th[..., i] for i in range(6))
    out = np.empty(np.broadcast_shapes(s.shape, c.shape[:-1] + (5,)))
    out[..., X] = u * cp - aw * sp
    out[..., Y] = u * sp + aw * cp
    out[..., PSI] = w
    out[..., U] = (t3 * w * w - t4 * u + c[..., 0]) / t1
    out[..., W] = (-t5 * u * w - t6 * w + c[..., 1]) / t2
    if delta is not None:
        d = np.asarray(delta, dtype=float)
        out[..., X] += d[..., 0]
        out[..., Y] += d[..., 1]
        out[..., U] += d[..., 2]
        out[..., W] += d[..., 3]
    return out


def step(
    state: ArrayLike,
    command: ArrayLike,
    theta: ArrayLike,
    a: ArrayLike,
    dt: float,
    delta: ArrayLike | None = None,
    *,
    max_substep: float = 0.01,
) -> FloatArray:
    """Advance eq. (1) by ``dt`` seconds with the command (and delta) held constant (ZOH).

    Classical RK4 with ``ceil(dt / max_substep)`` equal substeps (the same count for every
    robot, so the arithmetic stays vectorised). With the default 10 ms substep and theta
    within +-20 % of the paper's, the position error is ~1e-8 m per 0.1 s step and ~2e-7 m
    after 60 s of 10 ms calls at full speed and turn rate (tests/test_model.py checks both
    against looser bounds); time constants down to ~0.05 s stay accurate. Returns a new
    array; ``state`` is not modified.
    """
    s = np.asarray(state, dtype=float)
    c = np.asarray(command, dtype=float)
    th = np.asarray(theta, dtype=float)
    a_arr = np.asarray(a, dtype=float)
    n_sub = max(1, math.ceil(dt / max_substep - 1e-9))
    h = dt / n_sub

    # Coefficients of the (u, w) rows, computed once per call: du = c3*w^2 - c4*u + bu.
    inv1 = 1.0 / th[..., 0]
    inv2 = 1.0 / th[..., 1]
    c3, c4 = th[..., 2] * inv1, th[..., 3] * inv1
    c5, c6 = th[..., 4] * inv2, th[..., 5] * inv2
    bu = c[..., 0] * inv1
    bw = c[..., 1] * inv2
    dx = dy = 0.0
    if delta is not None:
        d = np.asarray(delta, dtype=float)
        dx, dy = d[..., 0], d[..., 1]
        bu = bu + d[..., 2]
        bw = bw + d[..., 3]

    x, y, psi, u, w = s[..., X], s[..., Y], s[..., PSI], s[..., U], s[..., W]
    h2, h6 = 0.5 * h, h / 6.0
    for _ in range(n_sub):
        # Stage 1..4 of RK4. Only (psi, u, w) feed back; x and y are accumulated.
        ku1 = c3 * w * w - c4 * u + bu
        kw1 = bw - (c5 * u + c6) * w
        cp, sp = np.cos(psi), np.sin(psi)
        aw = a_arr * w
        kx1, ky1 = u * cp - aw * sp, u * sp + aw * cp

        u2, w2, p2 = u + h2 * ku1, w + h2 * kw1, psi + h2 * w
        ku2 = c3 * w2 * w2 - c4 * u2 + bu
        kw2 = bw - (c5 * u2 + c6) * w2
        cp, sp = np.cos(p2), np.sin(p2)
        aw = a_arr * w2
        kx2, ky2 = u2 * cp - aw * sp, u2 * sp + aw * cp

        u3, w3, p3 = u + h2 * ku2, w + h2 * kw2, psi + h2 * w2
        ku3 = c3 * w3 * w3 - c4 * u3 + bu
        kw3 = bw - (c5 * u3 + c6) * w3
        cp, sp = np.cos(p3), np.sin(p3)
        aw = a_arr * w3
        kx3, ky3 = u3 * cp - aw * sp, u3 * sp + aw * cp

        u4, w4, p4 = u + h * ku3, w + h * kw3, psi + h * w3
        ku4 = c3 * w4 * w4 - c4 * u4 + bu
        kw4 = bw - (c5 * u4 + c6) * w4
        cp, sp = np.cos(p4), np.sin(p4)
        aw = a_arr * w4
        kx4, ky4 = u4 * cp - aw * sp, u4 * sp + aw * cp

        x = x + h6 * (kx1 + 2.0 * (kx2 + kx3) + kx4)
        y = y + h6 * (ky1 + 2.0 * (ky2 + ky3) + ky4)
        psi = psi + h6 * (w + 2.0 * (w2 + w3) + w4)
        u = u + h6 * (ku1 + 2.0 * (ku2 + ku3) + ku4)
        w = w + h6 * (kw1 + 2.0 * (kw2 + kw3) + kw4)

    out = np.empty(np.broadcast_shapes(s.shape, np.shape(x) + (5,)))
    out[..., X] = x + dt * dx
    out[..., Y] = y + dt * dy
    out[..., PSI] = psi
    out[..., U] = u
    out[..., W] = w
    return out


_TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / _TWO_PI


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles to (-pi, pi] (a float array, 0-d for a scalar)."""
    x = np.asarray(angle, dtype=float)
    # Round to the nearest turn (cheaper than np.mod), then fix the two ends, which
    # rounding can leave one ulp outside.
    r = x - _TWO_PI * np.rint(x * _INV_TWO_PI)
    return r + _TWO_PI * ((r <= -math.pi).astype(float) - (r > math.pi))


def steady_state(command: ArrayLike, theta: ArrayLike) -> FloatArray:
    """Steady ``(u, w)`` reached under a constant command ``(uc, wc)``, shape ``(..., 2)``.

    Solves rows 4-5 of eq. (1) with du/dt = dw/dt = 0 by fixed-point iteration on the weak
    couplings theta3*w^2 and theta5*u*w (both are ~1e-3 of the main terms).
    """
    c = np.asarray(command, dtype=float)
    th = np.asarray(theta, dtype=float)
    uc, wc = c[..., 0], c[..., 1]
    u, w = uc / th[..., 3], wc / th[..., 5]
    for _ in range(50):
        u = (uc + th[..., 2] * w * w) / th[..., 3]
        w = wc / (th[..., 5] + th[..., 4] * u)
    return np.stack([u, w], axis=-1)


def time_constants(theta: ArrayLike) -> FloatArray:
    """Time constants ``(theta1/theta4, theta2/theta6)`` of the u and w rows (at u = w = 0)."""
    th = np.asarray(theta, dtype=float)
    return np.stack([th[..., 0] / th[..., 3], th[..., 1] / th[..., 5]], axis=-1)


# --- Geometry: offset point <-> axle centre, wheels --------------------------------------------


def axle_pose(state: ArrayLike, a: ArrayLike) -> FloatArray:
    """Pose ``(x, y, psi)`` of the axle centre from the offset-point state, shape ``(..., 3)``.

    ``state`` needs at least the columns ``(x, y, psi)``; extra columns are ignored.
    """
    s = np.asarray(state, dtype=float)
    a_arr = np.asarray(a, dtype=float)
    psi = s[..., PSI]
    return np.stack(
        [s[..., X] - a_arr * np.cos(psi), s[..., Y] - a_arr * np.sin(psi), psi], axis=-1
    )


def offset_point(
    x_axle: ArrayLike, y_axle: ArrayLike, psi: ArrayLike, a: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Position ``(x, y)`` of the offset point ``a`` ahead of the axle centre (inverse of
    :func:`axle_pose`)."""
    p = np.asarray(psi, dtype=float)
    a_arr = np.asarray(a, dtype=float)
    return (
        np.asarray(x_axle, dtype=float) + a_arr * np.cos(p),
        np.asarray(y_axle, dtype=float) + a_arr * np.sin(p),
    )


def wheel_speeds(
    u: ArrayLike, w: ArrayLike, track: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Left and right wheel ground speeds (m/s) for body speeds ``(u, w)``.

    ``track`` is the distance between the wheel contact points, metres.
    """
    half = 0.5 * np.asarray(track, dtype=float) * np.asarray(w, dtype=float)
    u_arr = np.asarray(u, dtype=float)
    return u_arr - half, u_arr + half


def body_speeds(
    v_left: ArrayLike, v_right: ArrayLike, track: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Body speeds ``(u, w)`` from the wheel ground speeds (inverse of :func:`wheel_speeds`)."""
    vl = np.asarray(v_left, dtype=float)
    vr = np.asarray(v_right, dtype=float)
    return 0.5 * (vl + vr), (vr - vl) / np.asarray(track, dtype=float)


# --- Identification ------------------------------------------------------------------------------


def regressor(
    u: ArrayLike, w: ArrayLike, du_dt: ArrayLike, dw_dt: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Linear-in-theta form of rows 4 and 5 of eq. (1).

    Rows 4-5 rearranged read ``uc = theta1*du/dt - theta3*w^2 + theta4*u`` and
    ``wc = theta2*dw/dt + theta5*u*w + theta6*w``. Returns ``(Yu, Yw)``, each of shape
    ``(..., 3)``, such that::

        Yu @ [theta1, theta3, theta4] == uc      Yu columns: [du/dt, -w**2, u]
        Yw @ [theta2, theta5, theta6] == wc      Yw columns: [dw/dt, u*w,  w]
    """
    u_a, w_a = np.asarray(u, dtype=float), np.asarray(w, dtype=float)
    du, dw = np.asarray(du_dt, dtype=float), np.asarray(dw_dt, dtype=float)
    u_a, w_a, du, dw = np.broadcast_arrays(u_a, w_a, du, dw)
    yu = np.stack([du, -w_a * w_a, u_a], axis=-1)
    yw = np.stack([dw, u_a * w_a, w_a], axis=-1)
    return yu, yw


class ThetaFit(NamedTuple):
    """Result of :func:`fit_theta`."""

    theta: FloatArray  #: (6,) estimate of theta1..theta6
    stderr: FloatArray  #: (6,) standard errors (white-measurement-noise assumption)
    rms_u: float  #: RMS of the u output-error residual, m/s
    rms_w: float  #: RMS of the w output-error residual, rad/s
    samples: int  #: number of samples used


class _ChannelFit(NamedTuple):
    params: FloatArray  # (pole, gain, coupling gain, initial value)
    cov: FloatArray  # (4, 4) covariance of params
    rms: float


def fit_theta(
    uc: ArrayLike,
    wc: ArrayLike,
    u: ArrayLike,
    w: ArrayLike,
    dt: float,
    *,
    delay: int = 0,
    iterations: int = 30,
) -> ThetaFit:
    """Least-squares estimate of theta from a sampled experiment.

    Inputs are 1-D series of equal length K sampled every ``dt`` seconds: ``u[k], w[k]`` the
    measured velocities at t_k and ``uc[k], wc[k]`` the command *applied* (after any
    saturation) and held over [t_k, t_k+1). ``delay`` shifts the commands by that many samples
    for a link with command latency (the command sent at k acts from k + delay).

    Method, and why not finite differences. Differencing 10 Hz velocity puts the measurement
    noise, amplified by 1/dt, into the regressor column of theta1 (theta2), which biases them
    towards zero; the regressor of eq. (1) (see :func:`regressor`) is therefore not used on
    raw data. Instead each row is fitted through its exact zero-order-hold response. Treating
    the weak couplings theta3*w^2 and theta5*u*w (about 1e-3 of the main terms) as known
    inputs averaged over the sample (trapezoid of the measured values), row 4 is exactly::

        u[k+1] = p*u[k] + b*uc[k] + g*mean(w^2)[k],   p = exp(-theta4*dt/theta1),
        b = (1 - p)/theta4,  g = b*theta3

    and likewise row 5 with (q, b', g') and ``-theta5*mean(u*w)``. (p, b, g) are found first
    by linear least squares on that one-step relation (equation error), then refined by
    Gauss-Newton on the *output error*: the response simulated from the commands alone
    (initial value as a fourth parameter) against the measured series. The output error is
    unbiased under white measurement noise, which the equation error is not. theta follows
    from (p, b, g) in closed form; standard errors come from the Gauss-Newton covariance by
    the delta method (they assume white residuals and are optimistic if the robot has
    process noise). The experiment must excite both rows: steps of uc and wc of varied sizes
    and signs, turning while driving for theta3 and theta5.
    """
    arrs = [np.asarray(v, dtype=float).ravel() for v in (uc, wc, u, w)]
    k_len = {len(v) for v in arrs}
    if len(k_len) != 1:
        raise ValueError(f"fit_theta: uc, wc, u, w must have equal length, got {sorted(k_len)}")
    if dt <= 0 or not math.isfinite(dt):
        raise ValueError(f"fit_theta: dt must be > 0, got {dt}")
    if delay < 0:
        raise ValueError(f"fit_theta: delay must be >= 0 samples, got {delay}")
    uc_a, wc_a, u_a, w_a = arrs
    if delay:
        uc_a, wc_a = uc_a[: len(uc_a) - delay], wc_a[: len(wc_a) - delay]
        u_a, w_a = u_a[delay:], w_a[delay:]
    n = len(u_a)
    if n < 20:
        raise ValueError(f"fit_theta: need at least 20 samples after the delay, got {n}")
    for name, v in zip(("uc", "wc", "u", "w"), (uc_a, wc_a, u_a, w_a), strict=True):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"fit_theta: {name} contains non-finite values")

    # Coupling inputs averaged over each sample interval (length n - 1).
    w2 = w_a * w_a
    uw = u_a * w_a
    m_u = 0.5 * (w2[:-1] + w2[1:])
    m_w = 0.5 * (uw[:-1] + uw[1:])
    fu = _fit_channel(u_a, uc_a[:-1], m_u, iterations, "u")
    fw = _fit_channel(w_a, wc_a[:-1], m_w, iterations, "w")

    th_u, jac_u = _channel_theta(fu.params[:3], dt, coupling_sign=1.0)
    th_w, jac_w = _channel_theta(fw.params[:3], dt, coupling_sign=-1.0)
    cov_u = jac_u @ fu.cov[:3, :3] @ jac_u.T
    cov_w = jac_w @ fw.cov[:3, :3] @ jac_w.T
    # _channel_theta returns (inertia, coupling, damping) = (th1, th3, th4) / (th2, th5, th6).
    theta = np.array([th_u[0], th_w[0], th_u[1], th_u[2], th_w[1], th_w[2]])
    var = np.array(
        [cov_u[0, 0], cov_w[0, 0], cov_u[1, 1], cov_u[2, 2], cov_w[1, 1], cov_w[2, 2]]
    )
    return ThetaFit(theta, np.sqrt(np.maximum(var, 0.0)), fu.rms, fw.rms, n)


def _channel_theta(
    params: FloatArray, dt: float, coupling_sign: float
) -> tuple[FloatArray, FloatArray]:
    """(pole, gain, coupling gain) -> (inertia, coupling, damping) and its Jacobian."""

    def convert(p_b_g: FloatArray) -> FloatArray:
        p, b, g = p_b_g
        damping = (1.0 - p) / b
        inertia = damping * dt / -math.log(p)
        return np.array([inertia, coupling_sign * g / b, damping])

    value = convert(params)
    jac = np.empty((3, 3))
    for j in range(3):
        h = 1e-7 * max(abs(params[j]), 1e-3)
        hi, lo = params.copy(), params.copy()
        hi[j] += h
        lo[j] -= h
        jac[:, j] = (convert(hi) - convert(lo)) / (2 * h)
    return value, jac


def _fit_channel(
    y: FloatArray, command: FloatArray, coupling: FloatArray, iterations: int, name: str
) -> _ChannelFit:
    """Fit y[k+1] = p*y[k] + b*command[k] + g*coupling[k]: equation error, then output error."""
    reg = np.column_stack([y[:-1], command, coupling])
    sol, *_ = np.linalg.lstsq(reg, y[1:], rcond=None)
    p, b, g = (float(v) for v in sol)
    if not (0.0 < p < 1.0) or b <= 0.0:
        raise ValueError(
            f"fit_theta: the {name} series does not look like a stable first-order response "
            f"to its command (pole {p:.3g}, gain {b:.3g}); check the data and the delay"
        )
    params = np.array([p, b, g, y[0]])
    n = len(y)
    cmd = command.tolist()
    cpl = coupling.tolist()
    resid = np.zeros(n)
    for _ in range(iterations):
        sim, sens = _simulate_channel(params, cmd, cpl, n)
        resid = y - sim
        delta, *_ = np.linalg.lstsq(sens, resid, rcond=None)
        new = params + delta
        # Keep the pole inside (0, 1): halve the step until it is.
        while not (0.0 < new[0] < 1.0 and new[1] > 0.0):
            delta *= 0.5
            new = params + delta
        params = new
        if np.all(np.abs(delta[:3]) <= 1e-10 * (1.0 + np.abs(params[:3]))):
            break
    sim, sens = _simulate_channel(params, cmd, cpl, n)
    resid = y - sim
    dof = max(n - 4, 1)
    sigma2 = float(resid @ resid) / dof
    cov = sigma2 * np.linalg.pinv(sens.T @ sens)
    return _ChannelFit(params, cov, math.sqrt(float(resid @ resid) / n))


def _simulate_channel(
    params: FloatArray, cmd: list[float], cpl: list[float], n: int
) -> tuple[FloatArray, FloatArray]:
    """Simulated response and its sensitivities to (p, b, g, y0).

    A scalar recursion: numpy cannot vectorise it and the Python loop costs ~1 us/sample.
    """
    p, b, g, y0 = (float(v) for v in params)
    sim = [0.0] * n
    sp = [0.0] * n
    sb = [0.0] * n
    sg = [0.0] * n
    s0 = [0.0] * n
    yk, dp, db, dg, d0 = y0, 0.0, 0.0, 0.0, 1.0
    sim[0], s0[0] = yk, 1.0
    for k in range(n - 1):
        c, m = cmd[k], cpl[k]
        dp = yk + p * dp
        db = c + p * db
        dg = m + p * dg
        d0 = p * d0
        yk = p * yk + b * c + g * m
        sim[k + 1], sp[k + 1], sb[k + 1], sg[k + 1], s0[k + 1] = yk, dp, db, dg, d0
    return np.array(sim), np.column_stack([sp, sb, sg, s0])
