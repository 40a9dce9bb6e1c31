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
    k = _gain_pair(kx, ky)
    inv_t0 = 1.0 / t0
    if law == "paper":
        eta = k * (d_next - lead) * inv_t0
        return eta if rho is None else eta - k * np.asarray(rho, dtype=float)
    if law == "feedforward":
        d_now = _required(leader_d, "leader_d")
        eta = (d_next - d_now + k * (d_now - lead)) * inv_t0
        return eta if rho is None else eta - np.asarray(rho, dtype=float)
    raise ValueError(f"formation law must be 'paper' or 'feedforward', got {law!r}")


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
    lead = np.asarray(leader_xy, dtype=float)
    own = np.asarray(own_xy, dtype=float)
    d_next = np.asarray(leader_d_next, dtype=float)
    sd_next = np.asarray(shape_d_next, dtype=float)
    kxa = np.asarray(kx, dtype=float)
    kya = np.asarray(ky, dtype=float)
    inv_t0 = 1.0 / t0

    dx = own[..., 0] - lead[..., 0]
    dy = own[..., 1] - lead[..., 1]
    dist = np.hypot(dx, dy)
    alpha = np.arctan2(dy, dx)
    # cos/sin of the measured alpha; (1, 0) on the leader itself, as atan2(0, 0) = 0.
    pos = dist > 0.0
    ca = np.divide(dx, dist, out=np.ones_like(dist), where=pos)
    sa = np.divide(dy, dist, out=np.zeros_like(dist), where=pos)

    if law == "paper":
        ref_lead, ref_shape = d_next, sd_next
    elif law == "feedforward":
        ref_lead = _required(leader_d, "leader_d")
        ref_shape = _required(shape_d, "shape_d")
    else:
        raise ValueError(f"formation law must be 'paper' or 'feedforward', got {law!r}")

    e_alpha = wrap_angle(ref_shape[..., 0] - alpha)
    e_dist = ref_shape[..., 1] - dist
    # e_1 + J_i e_i, written with l*sin(alpha) = dy and l*cos(alpha) = dx.
    fx = ref_lead[..., 0] - lead[..., 0] - dy * e_alpha + ca * e_dist
    fy = ref_lead[..., 1] - lead[..., 1] + dx * e_alpha + sa * e_dist

    out = np.empty(np.broadcast_shapes(fx.shape, kxa.shape, kya.shape) + (2,))
    if law == "paper":
        out[..., 0] = kxa * fx * inv_t0
        out[..., 1] = kya * fy * inv_t0
        if rho is not None:
            r = np.asarray(rho, dtype=float)
            out[..., 0] -= kxa * r[..., 0]
            out[..., 1] -= kya * r[..., 1]
        return out

    # Exact desired displacement of the follower over the sample.
    al_n, l_n = sd_next[..., 0], sd_next[..., 1]
    al_k, l_k = ref_shape[..., 0], ref_shape[..., 1]
    ffx = d_next[..., 0] - ref_lead[..., 0] + l_n * np.cos(al_n) - l_k * np.cos(al_k)
    ffy = d_next[..., 1] - ref_lead[..., 1] + l_n * np.sin(al_n) - l_k * np.sin(al_k)
    out[..., 0] = (ffx + kxa * fx) * inv_t0
    out[..., 1] = (ffy + kya * fy) * inv_t0
    if rho is not None:
        out -= np.asarray(rho, dtype=float)
    return out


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
    :func:`follower_velocity`, vectorised over all robots.
    """
    p = np.asarray(xi, dtype=float)
    zdn = np.asarray(zd_next, dtype=float)
    zdk = None if zd is None else np.asarray(zd, dtype=float)
    kxa = np.asarray(kx, dtype=float)
    kya = np.asarray(ky, dtype=float)
    r = None if rho is None else np.asarray(rho, dtype=float)
    eta = np.empty(np.broadcast_shapes(p.shape, zdn.shape))
    lead = p[..., 0, :]
    eta[..., 0, :] = leader_velocity(
        lead,
        None if zdk is None else zdk[..., 0, :],
        zdn[..., 0, :],
        t0,
        kxa[..., 0] if kxa.ndim else kxa,
        kya[..., 0] if kya.ndim else kya,
        law=law,
        rho=None if r is None else r[..., 0, :],
    )
    eta[..., 1:, :] = follower_velocity(
        lead[..., None, :],
        p[..., 1:, :],
        None if zdk is None else zdk[..., :1, :],
        zdn[..., :1, :],
        None if zdk is None else zdk[..., 1:, :],
        zdn[..., 1:, :],
        t0,
        kxa[..., 1:] if kxa.ndim else kxa,
        kya[..., 1:] if kya.ndim else kya,
        law=law,
        rho=None if r is None else r[..., 1:, :],
    )
    return eta


def _gain_pair(kx: ArrayLike, ky: ArrayLike) -> FloatArray:
    return np.stack(np.broadcast_arrays(np.asarray(kx, float), np.asarray(ky, float)), axis=-1)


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
    p = np.asarray(psi, dtype=float)
    c, s = np.cos(p), np.sin(p)
    ex, ey = e[..., 0], e[..., 1]
    return ex * c + ey * s, (ey * c - ex * s) / np.asarray(a, dtype=float)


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

    @property
    def n_robots(self) -> int:
        """Robots in the formation, leader included."""
        return len(self.l) + 1

    def offsets(self) -> FloatArray:
        """Follower positions in the leader's frame (x forward, y left), shape ``(n-1, 2)``."""
        return np.stack([self.l * np.cos(self.bearing), self.l * np.sin(self.bearing)], axis=-1)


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
    """Desired positions ``xi_d = Phi^-1(zd)`` of every robot, ``(..., n, 2)``."""
    return phi_inv(desired_formation(leader_xy, heading, shape))
