"""Formation states, the formation controller of eq. (30) and the velocity map.

Representation (leader first, n robots, any leading batch dimensions ``...``):

- positions ``xi``: shape ``(..., n, 2)``, row i = ``(x_i, y_i)`` of robot i's offset point;
- formation state ``z``: shape ``(..., n, 2)``, row 0 = ``(x1, y1)`` (the leader), row i >= 1 =
  ``(alpha_i, l_i)``: the bearing of robot i seen from the leader, world frame, in (-pi, pi],
  and its distance. This is eq. (2)'s ``z = [x1 y1 alpha2 l2 ... alphan ln]`` reshaped to
  rows.
- a formation *shape* (:class:`Shape`): per follower ``(l, bearing)`` with the bearing
  measured from the leader's heading, so that ``alpha_i = psi_1 + bearing_i``. The paper's
  triangle ``{l2, l3, thetaF}`` is ``bearing = pi -+ thetaF/2`` (:func:`triangle`).

Every angle difference is wrapped to (-pi, pi]: alpha from atan2 lies in (-pi, pi], a
desired alpha = psi1 + pi - thetaF/2 does not, and no fixed branch survives a formation that
turns.

The Jacobian J = d Phi^-1 / dz of eqs. (32)-(33) is block lower-triangular: the leader rows are
the identity, follower i's rows are ``[I, J_i]`` with ``J_i = [[-l sin a, cos a], [l cos a,
sin a]]`` acting on ``(alpha_i, l_i)``. Eq. (30) solves ``T0 J^-1 eta = e`` for eta; in closed
form that is ``eta = J(z) e / T0`` blockwise, which is what the code does: no dense 2n x 2n
matrix, no solve, no 1/l term (the dense ``D = T0 J^-1`` has 1/l entries and blows up as a
follower nears the leader). Note det J = prod(-l_i) = (-1)^(n-1) prod(l_i) with this column
order; Remark 2's "prod(l_i)" holds up to sign.

Inside, the controller works from desired *positions* ``xi_d = Phi^-1(zd)``: the bearing
error ``wrap(alpha_d - alpha)`` is the angle between the measured and the desired offset
from the leader, and ``J_i`` uses ``l sin(alpha) = dy``, ``l cos(alpha) = dx``. That is the
same law with one arctan per follower and no other trigonometry, which keeps a step for
10,000 robots under a millisecond (``p3dx bench control``). :func:`formation_control` takes
``zd`` as the paper does; :func:`formation_control_xy` takes ``xi_d`` and is the fast path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .model import wrap_angle

FloatArray = NDArray[np.float64]
FormationLaw = Literal["paper", "feedforward"]

__all__ = [
    "FormationLaw",
    "Shape",
    "apply_jacobian",
    "blend_shape",
    "column",
    "desired_formation",
    "desired_positions",
    "follower_velocity",
    "formation_control",
    "formation_control_xy",
    "formation_error",
    "jacobian_blocks",
    "leader_velocity",
    "line_abreast",
    "offset_velocity",
    "phi",
    "phi_inv",
    "smoothstep",
    "triangle",
    "velocity_map",
    "wedge",
    "wrap_angle",
]


# --- The map Phi and its Jacobian -----------------------------------------------------------


def phi(xi: ArrayLike) -> FloatArray:
    """Formation state ``z`` from robot positions ``xi`` (eqs. 2-4), both ``(..., n, 2)``.

    alpha_i = atan2(y_i - y1, x_i - x1) in (-pi, pi]; a follower exactly on the leader gets
    alpha = 0, l = 0 (Phi is not invertible there).
    """
    p = np.asarray(xi, dtype=float)
    z = np.empty_like(p)
    z[..., 0, :] = p[..., 0, :]
    d = p[..., 1:, :] - p[..., :1, :]
    z[..., 1:, 0] = wrap_angle(np.arctan2(d[..., 1], d[..., 0]))
    z[..., 1:, 1] = np.hypot(d[..., 0], d[..., 1])
    return z


def phi_inv(z: ArrayLike) -> FloatArray:
    """Robot positions ``xi`` from the formation state ``z`` (eq. 12), both ``(..., n, 2)``."""
    zz = np.asarray(z, dtype=float)
    xi = np.empty_like(zz)
    lead = zz[..., 0, :]
    xi[..., 0, :] = lead
    alpha, dist = zz[..., 1:, 0], zz[..., 1:, 1]
    xi[..., 1:, 0] = lead[..., None, 0] + dist * np.cos(alpha)
    xi[..., 1:, 1] = lead[..., None, 1] + dist * np.sin(alpha)
    return xi


def jacobian_blocks(z: ArrayLike) -> FloatArray:
    """The follower blocks J_i of eq. (33), shape ``(..., n-1, 2, 2)``.

    ``J_i = [[-l_i sin alpha_i, cos alpha_i], [l_i cos alpha_i, sin alpha_i]]``; columns are
    ordered (alpha, l) like the rows of ``z``. The full J of eq. (32) has the identity in
    the leader's rows and in the first block column of every follower row.
    """
    zz = np.asarray(z, dtype=float)
    alpha, dist = zz[..., 1:, 0], zz[..., 1:, 1]
    c, s = np.cos(alpha), np.sin(alpha)
    out = np.empty(alpha.shape + (2, 2))
    out[..., 0, 0] = -dist * s
    out[..., 0, 1] = c
    out[..., 1, 0] = dist * c
    out[..., 1, 1] = s
    return out


def apply_jacobian(z: ArrayLike, dz: ArrayLike) -> FloatArray:
    """``J(z) @ dz`` blockwise, both ``(..., n, 2)``: a formation-state change to positions.

    Row 0 of ``dz`` is the leader's (dx1, dy1); row i its (dalpha_i, dl_i).
    """
    zz = np.asarray(z, dtype=float)
    d = np.asarray(dz, dtype=float)
    alpha, dist = zz[..., 1:, 0], zz[..., 1:, 1]
    c, s = np.cos(alpha), np.sin(alpha)
    out = np.empty(np.broadcast_shapes(zz.shape, d.shape))
    out[..., 0, :] = d[..., 0, :]
    da, dl = d[..., 1:, 0], d[..., 1:, 1]
    out[..., 1:, 0] = d[..., :1, 0] - dist * s * da + c * dl
    out[..., 1:, 1] = d[..., :1, 1] + dist * c * da + s * dl
    return out


def formation_error(z: ArrayLike, zd: ArrayLike) -> FloatArray:
    """``zd - z`` with the alpha rows wrapped to (-pi, pi], shape ``(..., n, 2)``."""
    e = np.asarray(zd, dtype=float) - np.asarray(z, dtype=float)
    e[..., 1:, 0] = wrap_angle(e[..., 1:, 0])
    return e


# --- The controller of eq. (30) -------------------------------------------------------------


def leader_velocity(
    leader_xy: ArrayLike,
    leader_d: ArrayLike | None,
    leader_d_next: ArrayLike,
    t0: float,
    kx: ArrayLike,
    ky: ArrayLike,
    *,
    law: FormationLaw = "feedforward",
    rho: ArrayLike | None = None,
) -> FloatArray:
    """Reference velocity ``(xdot, ydot)`` of the leader: the first block row of eq. (30).

    ``leader_xy``: measured position ``(..., 2)``; ``leader_d``, ``leader_d_next``: desired
    position at samples k and k+1 (``leader_d`` is unused by the paper law and may be None).
    See :func:`follower_velocity` for the two laws.
    """
    lead = np.asarray(leader_xy, dtype=float)
    d_next = np.asarray(leader_d_next, dtype=float)
    kxa = np.asarray(kx, dtype=float)
    kya = np.asarray(ky, dtype=float)
    inv_t0 = 1.0 / t0
    if law == "paper":
        fx = d_next[..., 0] - lead[..., 0]
        fy = d_next[..., 1] - lead[..., 1]
        ffx = ffy = 0.0
    elif law == "feedforward":
        d_now = _required(leader_d, "leader_d")
        fx = d_now[..., 0] - lead[..., 0]
        fy = d_now[..., 1] - lead[..., 1]
        ffx = d_next[..., 0] - d_now[..., 0]
        ffy = d_next[..., 1] - d_now[..., 1]
    else:
        raise ValueError(f"formation law must be 'paper' or 'feedforward', got {law!r}")
    return _finish(law, fx, fy, ffx, ffy, kxa, kya, inv_t0, rho)


def follower_velocity(
    leader_xy: ArrayLike,
    own_xy: ArrayLike,
    leader_d: ArrayLike | None,
    leader_d_next: ArrayLike,
    shape_d: ArrayLike | None,
    shape_d_next: ArrayLike,
    t0: float,
    kx: ArrayLike,
    ky: ArrayLike,
    *,
    law: FormationLaw = "feedforward",
    rho: ArrayLike | None = None,
) -> FloatArray:
    """Reference velocity ``(xdot, ydot)`` of a follower: one block row of eq. (30).

    Decentralised (Remark 6): it needs only the follower's own position ``own_xy``, the
    leader's measured position ``leader_xy``, the leader's desired position at k and k+1
    (``leader_d``, ``leader_d_next``: the reference, known to everyone) and the follower's
    own desired ``(alpha, l)`` at k and k+1 (``shape_d``, ``shape_d_next``). Shapes:
    ``own_xy`` and the ``shape_d`` arrays ``(..., 2)``, the leader arrays broadcastable against
    them (``(2,)`` for many followers of one leader). ``kx, ky`` broadcast against ``...``.
    ``rho`` is the disturbance estimate of eq. (30) (actual minus reference velocity).

    Laws, with ``e_i = (wrap(alpha_d - alpha_i), l_d - l_i)`` and ``e_1`` the leader's position
    error, ``K = diag(kx, ky)``:

    - ``"paper"``: eq. (30) as printed, ``eta = K (e_1(k+1) + J_i e_i(k+1)) / t0`` with errors
      against the desired state at k+1. K scales the desired increment as well, so on a
      moving reference a kinematic follower lags by ``v t0 (1/k - 1)`` (more with the
      dynamics: ``v t0 (1/(k rho) - 1)``, see :func:`p3dx.control.dynamic.velocity_ratio`).
    - ``"feedforward"``: ``eta = (xi_d(k+1) - xi_d(k)) / t0 + K (e_1(k) + J_i e_i(k)) / t0``.
      The desired increment passes in full and K acts only on the present error. The
      increment is taken exactly, ``Phi^-1(zd(k+1)) - Phi^-1(zd(k))`` (J at the desired state
      integrated over the sample), not as ``J(z) (zd(k+1) - zd(k))``: the tangent
      ``J dz`` misses the chord of a turning formation by ``l dalpha^2 / 2`` per sample,
      which the feedback would then hold as a small steady error, and J at the *current* state
      would scale the leader's turn by the follower's current, not desired, distance. With
      this law a kinematic formation has no steady lag on any reference. The present error is
      used because the k+1 error would bring the lag back: ``e = (1 - k) dzd / k``.

    J_i is evaluated at the measured ``(alpha_i, l_i)`` as in eq. (30).
    """
    d_next = np.asarray(leader_d_next, dtype=float)
    pos_next = d_next + _offsets(shape_d_next)
    if shape_d is None:
        pos_now = d_now = None
    else:
        d_now = _required(leader_d, "leader_d")
        pos_now = d_now + _offsets(shape_d)
    return _follower_eta(
        leader_xy, own_xy, d_now, d_next, pos_now, pos_next, t0, kx, ky, law, rho
    )


def formation_control(
    xi: ArrayLike,
    zd: ArrayLike | None,
    zd_next: ArrayLike,
    t0: float,
    kx: ArrayLike,
    ky: ArrayLike,
    *,
    law: FormationLaw = "feedforward",
    rho: ArrayLike | None = None,
) -> FloatArray:
    """Eq. (30) for the whole formation: reference velocities ``eta``, shape ``(..., n, 2)``.

    ``xi``: measured positions ``(..., n, 2)`` (z = Phi(xi) is formed inside);
    ``zd``, ``zd_next``: desired formation states at k and k+1 (``zd`` may be None for the
    paper law); ``kx, ky``: scalars or per-robot ``(n,)`` (broadcast against ``(..., n)``);
    ``rho``: optional ``(..., n, 2)``. The same code as :func:`leader_velocity` and
    :func:`follower_velocity`, vectorised over all robots. For large formations prefer
    :func:`formation_control_xy`, which takes the desired positions and needs no per-robot
    trigonometry beyond the error angle.
    """
    zdn = np.asarray(zd_next, dtype=float)
    zdk = None if zd is None else np.asarray(zd, dtype=float)
    return _control(
        xi,
        None if zdk is None else phi_inv(zdk),
        phi_inv(zdn),
        t0, kx, ky, law, rho,
    )


def formation_control_xy(
    xi: ArrayLike,
    xid: ArrayLike | None,
    xid_next: ArrayLike,
    t0: float,
    kx: ArrayLike,
    ky: ArrayLike,
    *,
    law: FormationLaw = "feedforward",
    rho: ArrayLike | None = None,
) -> FloatArray:
    """:func:`formation_control` with the desired state given as positions.

    ``xid = Phi^-1(zd)`` and ``xid_next = Phi^-1(zd_next)``, shape ``(..., n, 2)`` (e.g. from
    :func:`desired_positions`). The law is the same (the error is still taken in (alpha, l)
    and mapped through J); only the representation of the desired state differs, which saves
    four trigonometric evaluations per robot.
    """
    return _control(
        xi,
        None if xid is None else np.asarray(xid, dtype=float),
        np.asarray(xid_next, dtype=float),
        t0, kx, ky, law, rho,
    )


def _control(
    xi: ArrayLike,
    xid: FloatArray | None,
    xid_next: FloatArray,
    t0: float,
    kx: ArrayLike,
    ky: ArrayLike,
    law: str,
    rho: ArrayLike | None,
) -> FloatArray:
    """Eq. (30) for all robots from the desired positions at k and k+1."""
    p = np.asarray(xi, dtype=float)
    kxa = np.asarray(kx, dtype=float)
    kya = np.asarray(ky, dtype=float)
    r = None if rho is None else np.asarray(rho, dtype=float)
    eta = np.empty(np.broadcast_shapes(p.shape, xid_next.shape))
    lead = p[..., 0, :]
    eta[..., 0, :] = leader_velocity(
        lead,
        None if xid is None else xid[..., 0, :],
        xid_next[..., 0, :],
        t0,
        kxa[..., 0] if kxa.ndim else kxa,
        kya[..., 0] if kya.ndim else kya,
        law=law,  # type: ignore[arg-type]
        rho=None if r is None else r[..., 0, :],
    )
    _follower_eta(
        lead[..., None, :],
        p[..., 1:, :],
        None if xid is None else xid[..., :1, :],
        xid_next[..., :1, :],
        None if xid is None else xid[..., 1:, :],
        xid_next[..., 1:, :],
        t0,
        kxa[..., 1:] if kxa.ndim else kxa,
        kya[..., 1:] if kya.ndim else kya,
        law,
        None if r is None else r[..., 1:, :],
        out=eta[..., 1:, :],
    )
    return eta


def _offsets(shape_rows: ArrayLike) -> FloatArray:
    """``(alpha, l)`` rows -> the follower's offset ``l (cos alpha, sin alpha)`` from the leader."""
    s = np.asarray(shape_rows, dtype=float)
    out = np.empty(s.shape)
    out[..., 0] = s[..., 1] * np.cos(s[..., 0])
    out[..., 1] = s[..., 1] * np.sin(s[..., 0])
    return out


# Guards the division by the measured distance (a follower exactly on its leader).
_TINY = 1e-300


def _follower_eta(
    leader_xy: ArrayLike,
    own_xy: ArrayLike,
    leader_d: ArrayLike | None,
    leader_d_next: ArrayLike,
    pos_d: ArrayLike | None,
    pos_d_next: ArrayLike,
    t0: float,
    kx: ArrayLike,
    ky: ArrayLike,
    law: str,
    rho: ArrayLike | None,
    out: FloatArray | None = None,
) -> FloatArray:
    """Block row i of eq. (30), with the follower's desired state given as its desired
    position ``pos_d`` (= leader_d + l_d (cos alpha_d, sin alpha_d)) at k and k+1.

    This is the whole cost at 10,000 robots, hence the style: one arctan and no other
    per-robot trigonometry, and in-place arithmetic on five work arrays (every fresh
    temporary of that size costs page faults, more than the arithmetic).
    """
    lead = np.asarray(leader_xy, dtype=float)
    own = np.asarray(own_xy, dtype=float)
    d_next = np.asarray(leader_d_next, dtype=float)
    p_next = np.asarray(pos_d_next, dtype=float)
    if law == "paper":
        tgt_lead, tgt_pos = d_next, p_next
    elif law == "feedforward":
        tgt_lead = _required(leader_d, "leader_d")
        tgt_pos = _required(pos_d, "shape_d")
    else:
        raise ValueError(f"formation law must be 'paper' or 'feedforward', got {law!r}")
    lx, ly = lead[..., 0], lead[..., 1]
    tlx, tly = tgt_lead[..., 0], tgt_lead[..., 1]
    # Desired (ox, oy) and measured (dx, dy) offsets from the leader, as full-size arrays.
    ox = tgt_pos[..., 0] - tlx
    oy = tgt_pos[..., 1] - tly
    dx = own[..., 0] - lx
    dy = own[..., 1] - ly
    full = np.broadcast_shapes(np.shape(ox), np.shape(dx))
    if not full:
        # One follower: work on shape (1,) (numpy turns 0-d results into scalars, which
        # the in-place arithmetic cannot use) and hand back shape (2,).
        one = _follower_eta(
            lead, own[None, :], leader_d, d_next, pos_d, p_next[None, :], t0, kx, ky, law,
            None if rho is None else np.asarray(rho, dtype=float)[None, :],
        )[0]
        if out is not None:
            out[...] = one
        return one
    if ox.shape != full:
        ox, oy = np.broadcast_to(ox, full).copy(), np.broadcast_to(oy, full).copy()
    if dx.shape != full:
        dx, dy = np.broadcast_to(dx, full).copy(), np.broadcast_to(dy, full).copy()

    # e_alpha = wrap(alpha_d - alpha), the angle from the measured offset to the desired
    # one: atan2(cross, dot) -> ea.
    ea = dx * oy
    tmp = dy * ox
    ea -= tmp
    dot = np.multiply(dx, ox, out=tmp)
    scratch = dy * oy
    dot += scratch
    _angle_into(ea, dot, scratch)
    # l_d -> ox, l -> oy (floored: on the leader itself the J_i term vanishes, alpha being
    # undefined there), then ox = l_d / l - 1.
    ox *= ox
    oy *= oy
    ox += oy
    np.sqrt(ox, out=ox)
    np.multiply(dx, dx, out=oy)
    np.multiply(dy, dy, out=tmp)
    oy += tmp
    np.sqrt(oy, out=oy)
    np.maximum(oy, _TINY, out=oy)
    ox /= oy
    ox -= 1.0
    # e_1 + J_i e_i with l sin(alpha) = dy, l cos(alpha) = dx, hence
    # cos(alpha) (l_d - l) = dx (l_d / l - 1):
    fx = np.multiply(dx, ox, out=oy)
    fx -= np.multiply(dy, ea, out=tmp)
    fx += tlx - lx
    fy = np.multiply(dy, ox, out=scratch)
    fy += np.multiply(dx, ea, out=tmp)
    fy += tly - ly
    if law == "paper":
        ffx = ffy = 0.0
    else:
        ffx = np.subtract(p_next[..., 0], tgt_pos[..., 0], out=dx)
        ffy = np.subtract(p_next[..., 1], tgt_pos[..., 1], out=dy)
    return _finish(law, fx, fy, ffx, ffy, np.asarray(kx, float), np.asarray(ky, float),
                   1.0 / t0, rho, out)


def _angle_into(cross: FloatArray, dot: FloatArray, scratch: FloatArray) -> None:
    """``cross <- atan2(cross, dot)`` in (-pi, pi], 0 for a zero vector; clobbers scratch.

    arctan of the ratio plus the half-turn where dot < 0: cheaper than np.arctan2.
    """
    half = np.copysign(np.pi, cross, out=scratch)
    half *= dot < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        cross /= dot
    np.arctan(cross, out=cross)
    cross += half
    cross[cross == -np.pi] = np.pi  # atan2's -pi for cross = -0.0
    cross[np.isnan(cross)] = 0.0  # 0/0: a zero vector


def _finish(
    law: str,
    fx: FloatArray,
    fy: FloatArray,
    ffx: FloatArray | float,
    ffy: FloatArray | float,
    kx: FloatArray,
    ky: FloatArray,
    inv_t0: float,
    rho: ArrayLike | None,
    out: FloatArray | None = None,
) -> FloatArray:
    """eta = (ff + K f) / t0 - (K if paper else 1) rho, stacked to ``(..., 2)``.

    Works in place on fx and fy when they are arrays of the full shape.
    """
    shape = np.broadcast_shapes(np.shape(fx), kx.shape, ky.shape)
    if out is None:
        out = np.empty(shape + (2,))
    if np.shape(fx) == shape and isinstance(fx, np.ndarray) and fx.base is None:
        fx *= kx
        fy *= ky
    else:
        fx = kx * fx
        fy = ky * fy
    fx += ffx
    fy += ffy
    fx *= inv_t0
    fy *= inv_t0
    if rho is not None:
        r = np.asarray(rho, dtype=float)
        if law == "paper":
            fx -= kx * r[..., 0]
            fy -= ky * r[..., 1]
        else:
            fx -= r[..., 0]
            fy -= r[..., 1]
    out[..., 0] = fx
    out[..., 1] = fy
    return out


def _required(value: ArrayLike | None, name: str) -> FloatArray:
    if value is None:
        raise ValueError(f"the feedforward law needs {name} (the desired state at sample k)")
    return np.asarray(value, dtype=float)


# --- Velocity map (replaces eq. 31) ---------------------------------------------------------


def velocity_map(
    eta: ArrayLike, psi: ArrayLike, a: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Desired body velocities ``(ud, wd)`` that move the offset point at ``eta = (xdot, ydot)``.

    ``ud = xdot cos psi + ydot sin psi``, ``wd = (-xdot sin psi + ydot cos psi) / a``.
    This is the exact inverse of rows 1-2 of eq. (1) (see :func:`offset_velocity`): the point
    ``a`` ahead of the axle is fully actuated, so any planar velocity is reachable and the map
    has no singularity for a > 0. Eq. (31) as printed sets ``wd = atan2(ydot, xdot)``, a
    heading used as a turn rate; taken literally the loop diverges. ``eta``: ``(..., 2)``,
    ``psi``: ``(...)`` measured headings, ``a``: float or per-robot.
    """
    e = np.asarray(eta, dtype=float)
    c, s = _cos_sin(psi)
    ex, ey = e[..., 0], e[..., 1]
    ud = ex * c
    ud += ey * s
    wd = ey * c
    wd -= ex * s
    wd /= a
    return ud, wd


def _cos_sin(angle: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """cos and sin from one tan of the half angle, in place.

    Half the cost of np.cos plus np.sin, and as accurate: tan is correctly rounded and the
    rest is rational (at +-pi, tan(pi/2) is 1.6e16 in floating point, and the formulas give
    -1 and 1.2e-16). Always at least 1-d inside, so that one robot gets the same bits as
    the same robot among many.
    """
    p = np.asarray(angle, dtype=float)
    s = np.multiply(p.reshape(-1) if p.ndim == 0 else p, 0.5)
    np.tan(s, out=s)
    c = s * s
    d = c + 1.0
    np.reciprocal(d, out=d)
    np.subtract(1.0, c, out=c)
    c *= d
    s *= d
    s *= 2.0
    if p.ndim == 0:
        return c[0], s[0]
    return c, s


def offset_velocity(u: ArrayLike, w: ArrayLike, psi: ArrayLike, a: ArrayLike) -> FloatArray:
    """Velocity ``(xdot, ydot)`` of the offset point, rows 1-2 of eq. (1); shape ``(..., 2)``."""
    p = np.asarray(psi, dtype=float)
    c, s = np.cos(p), np.sin(p)
    ua = np.asarray(u, dtype=float)
    aw = np.asarray(a, dtype=float) * np.asarray(w, dtype=float)
    return np.stack([ua * c - aw * s, ua * s + aw * c], axis=-1)


# --- Shapes -------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Shape:
    """A formation shape: per follower its distance ``l`` (m, > 0) from the leader and its
    ``bearing`` (rad) from the leader's heading. Arrays of shape ``(n - 1,)``, follower 2
    first."""

    l: FloatArray
    bearing: FloatArray

    def __post_init__(self) -> None:
        dist = np.atleast_1d(np.asarray(self.l, dtype=float))
        bearing = np.atleast_1d(np.asarray(self.bearing, dtype=float))
        if dist.ndim != 1 or dist.shape != bearing.shape:
            raise ValueError(
                f"Shape: l and bearing must be 1-D of equal length, got {dist.shape} and "
                f"{bearing.shape}"
            )
        if not (np.all(np.isfinite(dist)) and np.all(np.isfinite(bearing))):
            raise ValueError("Shape: l and bearing must be finite")
        if np.any(dist <= 0):
            raise ValueError(f"Shape: every distance l must be > 0 m, got {dist.tolist()}")
        object.__setattr__(self, "l", dist)
        object.__setattr__(self, "bearing", wrap_angle(bearing))
        offsets = np.stack([dist * np.cos(self.bearing), dist * np.sin(self.bearing)], axis=-1)
        offsets.setflags(write=False)
        object.__setattr__(self, "_offsets", offsets)

    @property
    def n_robots(self) -> int:
        """Robots in the formation, leader included."""
        return len(self.l) + 1

    def offsets(self) -> FloatArray:
        """Follower positions in the leader's frame (x forward, y left), shape ``(n-1, 2)``."""
        return self._offsets.copy()  # type: ignore[attr-defined]


def triangle(l2: float, l3: float, theta_f: float) -> Shape:
    """The paper's triangle ``{l2, l3, thetaF}``: alpha2 = psi1 + pi - thetaF/2,
    alpha3 = psi1 + pi + thetaF/2 (follower 2 behind-left, follower 3 behind-right for
    0 < thetaF < pi). thetaF = 0 is a column of two at distances l2, l3."""
    return Shape(np.array([l2, l3], float), np.array([np.pi - theta_f / 2, np.pi + theta_f / 2]))


def _count(n: int, spacing: float) -> int:
    if int(n) != n or n < 2:
        raise ValueError(f"a formation needs n >= 2 robots, got {n}")
    if not spacing > 0:
        raise ValueError(f"formation spacing must be > 0 m, got {spacing}")
    return int(n) - 1


def column(n: int, spacing: float) -> Shape:
    """Followers in file behind the leader, follower i at (i - 1) * spacing."""
    m = _count(n, spacing)
    return Shape(spacing * np.arange(1, m + 1), np.full(m, np.pi))


def line_abreast(n: int, spacing: float) -> Shape:
    """Side by side with the leader in the middle: followers alternate left, right, at
    spacing, spacing, 2 spacing, 2 spacing, ..."""
    m = _count(n, spacing)
    rank = (np.arange(m) // 2 + 1).astype(float)
    side = np.where(np.arange(m) % 2 == 0, 0.5 * np.pi, -0.5 * np.pi)
    return Shape(spacing * rank, side)


def wedge(n: int, spacing: float, opening: float = np.pi / 3) -> Shape:
    """A V behind the leader with the given opening angle (the paper's thetaF): followers
    alternate left arm, right arm, at spacing, spacing, 2 spacing, ... along the arms.
    ``wedge(3, l, thetaF)`` is ``triangle(l, l, thetaF)``."""
    m = _count(n, spacing)
    if not 0.0 <= opening <= 2.0 * np.pi:
        raise ValueError(f"wedge opening must be in [0, 2 pi] rad, got {opening}")
    rank = (np.arange(m) // 2 + 1).astype(float)
    bearing = np.where(np.arange(m) % 2 == 0, np.pi - opening / 2, np.pi + opening / 2)
    return Shape(spacing * rank, bearing)


def smoothstep(s: ArrayLike) -> FloatArray:
    """3 s^2 - 2 s^3 on s clipped to [0, 1]: zero slope at both ends."""
    c = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return c * c * (3.0 - 2.0 * c)


def blend_shape(shape_a: Shape, shape_b: Shape, s: float) -> Shape:
    """Shape between ``shape_a`` (s = 0) and ``shape_b`` (s = 1) with a smoothstep in s.

    Distances and bearings are interpolated separately (the bearing along the shorter way
    round), so a follower moves on a spiral about the leader rather than through it.
    """
    if len(shape_a.l) != len(shape_b.l):
        raise ValueError(
            f"blend_shape: shapes have {shape_a.n_robots} and {shape_b.n_robots} robots"
        )
    g = float(smoothstep(s))
    dist = shape_a.l + g * (shape_b.l - shape_a.l)
    bearing = shape_a.bearing + g * wrap_angle(shape_b.bearing - shape_a.bearing)
    return Shape(dist, bearing)


def desired_formation(leader_xy: ArrayLike, heading: ArrayLike, shape: Shape) -> FloatArray:
    """Desired formation state ``zd``, ``(..., n, 2)``: the leader at ``leader_xy``
    ``(..., 2)``, follower i at alpha_i = wrap(heading + bearing_i), l_i."""
    lead = np.asarray(leader_xy, dtype=float)
    hd = np.asarray(heading, dtype=float)
    m = len(shape.l)
    batch = np.broadcast_shapes(lead.shape[:-1], hd.shape)
    zd = np.empty(batch + (m + 1, 2))
    zd[..., 0, :] = lead
    zd[..., 1:, 0] = wrap_angle(hd[..., None] + shape.bearing)
    zd[..., 1:, 1] = shape.l
    return zd


def desired_positions(leader_xy: ArrayLike, heading: ArrayLike, shape: Shape) -> FloatArray:
    """Desired positions ``xi_d = Phi^-1(zd)`` of every robot, ``(..., n, 2)``.

    The shape's offsets in the leader frame, rotated by the heading: one cos/sin per
    formation, not per robot.
    """
    lead = np.asarray(leader_xy, dtype=float)
    hd = np.asarray(heading, dtype=float)
    off = shape._offsets  # type: ignore[attr-defined]
    batch = np.broadcast_shapes(lead.shape[:-1], hd.shape)
    out = np.empty(batch + (len(off) + 1, 2))
    c, s = np.cos(hd)[..., None], np.sin(hd)[..., None]
    out[..., 0, :] = lead
    out[..., 1:, 0] = lead[..., None, 0] + c * off[:, 0] - s * off[:, 1]
    out[..., 1:, 1] = lead[..., None, 1] + s * off[:, 0] + c * off[:, 1]
    return out
