"""The dynamic-model controller of eq. (23) and the saturation of its commands.

Given the desired velocities ``(ud, wd)`` for the next sample (from the formation
controller), eq. (23) computes the commands ``(uc, wc)`` that drive the model of eq. (1)
towards them in one sample of length ``t0``, scaled by ``ku, kw`` in (0, 1).

Shapes: ``state`` is ``(5,)`` or ``(N, 5)`` (``x, y, psi, u, w``; only u and w are used),
``ud_next, wd_next`` scalars or ``(N,)``, ``theta`` ``(6,)`` or ``(N, 6)``, gains scalars or
``(N,)``. No validation in the loop functions (see :func:`p3dx.control.model.as_theta`).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

DynamicLaw = Literal["paper", "feedforward"]


def dynamic_control(
    state: ArrayLike,
    ud_next: ArrayLike,
    wd_next: ArrayLike,
    theta: ArrayLike,
    t0: float,
    ku: ArrayLike,
    kw: ArrayLike,
    delta_u: ArrayLike = 0.0,
    delta_w: ArrayLike = 0.0,
    *,
    law: DynamicLaw = "paper",
) -> tuple[FloatArray, FloatArray]:
    """Commands ``(uc, wc)`` of eq. (23).

    ``law="paper"`` (default) is eq. (23) as printed: ``ku`` multiplies the whole command,
    the part that holds the present speed against the damping (theta4*u) included. In steady
    state it therefore reaches only ``u = rho*ud`` with rho given by :func:`velocity_ratio`
    (about 0.91 at ku = 0.8 with the paper's theta), the source of part of the formation lag.

    ``law="feedforward"``: ``ku`` (``kw``) multiplies only the change of speed; the terms
    that hold the present speed pass in full, so the steady state is ``u = ud`` exactly
    (rho = 1) while the step response has the same ``ku`` smoothing. It is the minimiser of
    eq. (20) with the k5 (k6) penalty put on the change of command rather than on the
    command. The change is sized on the model held over the sample as the robot holds it
    (a command stays until the next), not on its Euler step: ``theta1/t0`` becomes
    ``theta4 / (1 - exp(-theta4 t0 / theta1))`` (and ``theta2/t0`` its rotational twin, pole
    ``theta6 + theta5 u``), so that ``ku`` is the fraction of the way the robot really goes
    in one sample. On the Euler step it goes 82 % of what eq. (23) asks with the paper's
    theta (:func:`p3dx.control.model.step`), and a formation accelerating at A then lags by
    an extra ``A t0^2 (1/0.82 - 1) / (ku k)``.

    ``delta_u, delta_w`` are the model-disturbance estimates of eq. (1) (acceleration units).
    """
    s = np.asarray(state, dtype=float)
    th = np.asarray(theta, dtype=float)
    u, w = s[..., 3], s[..., 4]
    if law not in ("paper", "feedforward"):
        raise ValueError(f"dynamic_control: law must be 'paper' or 'feedforward', got {law!r}")
    ku_a: FloatArray | float
    kw_a: FloatArray | float
    if th.ndim == 1 and np.ndim(ku) == 0 and np.ndim(kw) == 0:
        # Shared theta and gains: fold the coefficients in Python floats (cheaper than 0-d
        # numpy arithmetic, which dominates for a handful of robots).
        t1, t2, t3, t4, t5, t6 = th.tolist()
        ku_a, kw_a = float(ku), float(kw)
    else:
        t1, t2, t3, t4, t5, t6 = (th[..., i] for i in range(6))
        ku_a, kw_a = np.asarray(ku, dtype=float), np.asarray(kw, dtype=float)
    # Both laws are affine in (ud, u, w^2) and (wd, w, u*w); fold the coefficients first
    # (scalars for shared theta and gains), so that the per-robot work is a few products:
    # uc = cu_d*ud + cu_u*u + cu_ww*w^2,  wc = cw_d*wd + cw_w*w + cw_uw*u*w.
    gu, gw = t1 / t0, t2 / t0
    if law == "feedforward":
        gu = gu * _hold_factor(t4 * t0 / t1)
        gw = gw * _hold_factor((t6 + t5 * u) * t0 / t2)
    if law == "paper":
        cu_d, cu_u, cu_ww = ku_a * gu, ku_a * (t4 - gu), -ku_a * t3
        cw_d, cw_w, cw_uw = kw_a * gw, kw_a * (t6 - gw), kw_a * t5
        du_gain, dw_gain = -ku_a * t1, -kw_a * t2
    else:
        cu_d = ku_a * gu
        cu_u, cu_ww = t4 - cu_d, -t3
        cw_d = kw_a * gw
        cw_w, cw_uw = t6 - cw_d, t5
        du_gain, dw_gain = -t1, -t2
    ud_a, wd_a = np.asarray(ud_next, dtype=float), np.asarray(wd_next, dtype=float)
    uc = cu_d * ud_a + cu_u * u + cu_ww * (w * w)
    wc = cw_d * wd_a + cw_w * w + cw_uw * (u * w)
    if _nonzero(delta_u):
        uc = uc + du_gain * np.asarray(delta_u, dtype=float)
    if _nonzero(delta_w):
        wc = wc + dw_gain * np.asarray(delta_w, dtype=float)
    return uc, wc


def _hold_factor(x: ArrayLike) -> FloatArray | float:
    """``x / (1 - exp(-x))``: a first-order lag of pole ``x`` (per sample) driven by a held
    input covers ``(1 - exp(-x))`` of the way where its Euler step says ``x``. 1 at x = 0."""
    if isinstance(x, float | int):
        # One pole (theta shared by the robots): plain float math, the same function.
        xf = float(x)
        return 1.0 + xf / 2 if abs(xf) < 1e-9 else xf / -math.expm1(-xf)
    xa = np.asarray(x, dtype=float)
    tiny = np.abs(xa) < 1e-9
    safe = np.where(tiny, 1.0, xa)
    out = np.where(tiny, 1.0 + xa / 2, safe / -np.expm1(-safe))
    return float(out) if out.ndim == 0 else out


def _nonzero(value: ArrayLike) -> bool:
    if isinstance(value, (int, float)):
        return value != 0
    return bool(np.any(value))


def gains_from_k(
    k3: ArrayLike, k4: ArrayLike, k5: ArrayLike, k6: ArrayLike, theta: ArrayLike, t0: float
) -> tuple[FloatArray, FloatArray]:
    """``(ku, kw)`` from the weights of the cost (20), as eq. (23) defines them.

    ku = k3^2 / (k3^2 + theta1^2 k5^2 / t0^2),  kw = k4^2 / (k4^2 + theta2^2 k6^2 / t0^2).
    """
    th = np.asarray(theta, dtype=float)
    k3a, k4a = np.square(np.asarray(k3, dtype=float)), np.square(np.asarray(k4, dtype=float))
    k5a, k6a = np.square(np.asarray(k5, dtype=float)), np.square(np.asarray(k6, dtype=float))
    ku = k3a / (k3a + (th[..., 0] / t0) ** 2 * k5a)
    kw = k4a / (k4a + (th[..., 1] / t0) ** 2 * k6a)
    return ku, kw


def velocity_ratio(theta: ArrayLike, t0: float, ku: ArrayLike) -> FloatArray:
    """Steady ``u/ud`` under eq. (23) as printed, at w = 0 (docs/paper-NOTES.md's rho).

    rho = (ku*theta1/t0) / (ku*theta1/t0 + (1 - ku)*theta4). The formation law "paper" then
    lags by v*t0*(1/(k*rho) - 1); the law "feedforward" by v*t0*(1 - rho)/(k*rho).
    """
    th = np.asarray(theta, dtype=float)
    ku_a = np.asarray(ku, dtype=float)
    g = ku_a * th[..., 0] / t0
    return g / (g + (1.0 - ku_a) * th[..., 3])


SaturationMode = Literal["clip", "scale"]


def saturate(
    uc: ArrayLike,
    wc: ArrayLike,
    v_max: ArrayLike,
    w_max: ArrayLike,
    *,
    mode: SaturationMode = "clip",
) -> tuple[FloatArray, FloatArray]:
    """Limit commands to ``|uc| <= v_max`` and ``|wc| <= w_max``.

    ``mode="clip"`` clips each command on its own, as the robot's firmware does.
    ``mode="scale"`` divides both by the same factor, so that the ratio wc/uc (the curvature
    of the commanded path) is kept.
    """
    u = np.asarray(uc, dtype=float)
    w = np.asarray(wc, dtype=float)
    vm = np.asarray(v_max, dtype=float)
    wm = np.asarray(w_max, dtype=float)
    if mode == "clip":
        return np.clip(u, -vm, vm), np.clip(w, -wm, wm)
    if mode == "scale":
        # Largest excess over the limits; 1 where within them.
        excess = np.maximum(np.maximum(np.abs(u) / vm, np.abs(w) / wm), 1.0)
        return u / excess, w / excess
    raise ValueError(f"saturate: mode must be 'clip' or 'scale', got {mode!r}")
