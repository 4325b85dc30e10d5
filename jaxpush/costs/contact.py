"""Contact cost C (paper eq. 3), with a signed-distance row.

:func:`contact_residual` is the reference: eq. 3 written from :mod:`jaxpush.geometry` and
:class:`jaxpush.Shape` primitives, a few lines. In the object frame of ``x_t``: A is the
boundary point closest to the finger centre p, B = p − r·f̂ the sensed contact point (r the
finger radius, f̂ the unit force the object exerts on the finger, so −f̂ points into the
object). Residual ``[B − A, sd(p) − r]`` (m). Departures from the paper:

- the sign, B − A rather than the paper's A − B (as the GTSAM twin writes it too); the
  squared cost, so every estimate, does not depend on it;
- the third row, the signed distance of the finger centre minus its radius: negative when
  the finger penetrates the object and positive when it is separated, which B − A alone
  cannot tell apart.

:func:`_contact_linearized` is the fused kernel the solvers run: the same residual and its
closed-form Jacobian with respect to the pose, for one finger (callers ``jax.vmap`` it).
``tests/test_cost_jacobians.py`` checks its value and Jacobian against the reference and
its autodiff Jacobian.

Implementation notes (speed under ``vmap`` on the CPU): the per-finger quantities are
scalars rather than ``(2,)`` vectors, so that under ``vmap`` they are ``(N,)`` arrays that
XLA fuses into a few loops (a ``(N, 2)`` layout costs reductions and transposes), and the
values that several outputs read go through :func:`jaxpush.costs._safe.computed_once`. The boundary query
follows the nearest-edge rule of :mod:`jaxpush.shapes` (what
:meth:`jaxpush.Shape.closest_point` uses): every edge's clamped projection on stop-gradient
values, the nearest edge (``argmin``: lowest index on ties) picked with a one-hot mask rather
than a gather, then the projection onto that edge recomputed differentiably, so autodiff
w.r.t. the pose, the finger and the vertices flows through the chosen edge. The
values agree with the ``Shape`` methods to rounding (an exact tie between two edges, e.g.
both ends of a vertex, may be broken the other way, giving the same point to the last bit
or so). The sign of the distance is :func:`jaxpush.shapes.point_in_polygon`'s crossing parity.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxpush.costs._safe import computed_once, safe_unit2
from jaxpush.geometry import safe_unit, to_object, unrotate
from jaxpush.shapes import point_in_polygon

# Within this distance (m) of the boundary, ∂sd/∂p is the chosen edge's outward normal
# (as in :meth:`jaxpush.Shape.outward_normal`) rather than the ill-conditioned radial direction.
_ON_BOUNDARY = 1e-12


def contact_residual(pose, finger_pos, finger_force, shape, finger_radius):
    """C of eq. 3 for one finger: ``[B − A, sd(p) − r]`` (3,) in metres, in the object frame.

    Args:
        pose: object pose x_t (3,) (m, m, rad), world frame.
        finger_pos: finger centre (2,) (m), world frame.
        finger_force: force the object exerts on the finger (2,) (N), world frame.
        shape: the object's :class:`jaxpush.Shape`.
        finger_radius: finger radius r (m).
    """
    p = to_object(pose, finger_pos)  # finger centre, object frame
    f_hat = safe_unit(unrotate(pose[2], finger_force))  # unit force on the finger, object frame
    b = p - finger_radius * f_hat  # B, the sensed contact point
    a = shape.closest_point(p)  # A, the closest boundary point
    return jnp.concatenate([b - a, (shape.signed_distance(p) - finger_radius)[None]])


class _ContactTerms(NamedTuple):
    """Everything the residual and its Jacobian share, for one finger; scalars ``()`` (m) unless noted."""

    residual: jax.Array  # (3,) [B − A, sd − r]
    cos: jax.Array  # cos θ, sin θ of the pose angle (dimensionless)
    sin: jax.Array
    p_x: jax.Array  # finger centre p, object frame
    p_y: jax.Array
    b_x: jax.Array  # sensed contact point B = p − r f̂, object frame
    b_y: jax.Array
    d_x: jax.Array  # p − A
    d_y: jax.Array
    dist: jax.Array  # ‖p − A‖
    sign: jax.Array  # −1 inside, +1 outside (dimensionless)
    edge_x: jax.Array  # chosen edge vector, from its start vertex to its end vertex
    edge_y: jax.Array
    length2: jax.Array  # its squared length (m²)
    t_raw: jax.Array  # unclamped projection parameter of p on the chosen edge (dimensionless)


def _chosen_edge(vertices, p_x, p_y):
    """Start vertex and edge vector (scalars, m) of the edge of ``vertices (E, 2)`` nearest to (p_x, p_y).

    The edge is chosen on stop-gradient values (``argmin``: the lowest index on ties), then
    selected by a one-hot product, so derivatives flow to the chosen edge's vertices only.
    """
    vs = jax.lax.stop_gradient(vertices)
    p_x, p_y = jax.lax.stop_gradient(p_x), jax.lax.stop_gradient(p_y)
    vx, vy = vs[:, 0], vs[:, 1]
    ex, ey = jnp.roll(vx, -1) - vx, jnp.roll(vy, -1) - vy  # edge i runs from vertex i to i + 1
    ee = ex * ex + ey * ey
    ee_ok = ee > 0.0  # a repeated vertex gives a zero-length edge: project onto its start
    rx, ry = p_x - vx, p_y - vy
    t = jnp.clip((rx * ex + ry * ey) / jnp.where(ee_ok, ee, 1.0), 0.0, 1.0) * ee_ok
    dx, dy = rx - t * ex, ry - t * ey
    d2 = dx * dx + dy * dy
    index = jnp.arange(vertices.shape[0])
    # argmin's rule (the lowest index among the nearest) from two plain min-reductions, which
    # XLA fuses; argmin is a reduction over (value, index) pairs that it does not
    nearest = jnp.min(jnp.where(d2 == jnp.min(d2), index, vertices.shape[0]))
    chosen = (index == nearest).astype(vertices.dtype)
    # one-hot times (start, edge) rows: exact (one product by 1, the rest by 0), no gather, and
    # a matrix product is cheaper on the CPU than four masked sums over the edges
    wx, wy = vertices[:, 0], vertices[:, 1]
    rows = jnp.stack([wx, wy, jnp.roll(wx, -1) - wx, jnp.roll(wy, -1) - wy], -1)  # (E, 4)
    start_x, start_y, edge_x, edge_y = jnp.dot(chosen, rows)
    return start_x, start_y, edge_x, edge_y


def _contact_terms(pose, finger_pos, finger_force, shape, finger_radius):
    """The contact residual of one finger and the intermediate values its Jacobian needs."""
    cos, sin = computed_once(jnp.cos(pose[2]), jnp.sin(pose[2]))
    # world to object frame: p = Rᵀ(finger − t), f = Rᵀ finger_force, Rᵀ = [[cos, sin], [−sin, cos]]
    rel_x, rel_y = finger_pos[0] - pose[0], finger_pos[1] - pose[1]
    p_x, p_y = cos * rel_x + sin * rel_y, cos * rel_y - sin * rel_x
    f_x, f_y = cos * finger_force[0] + sin * finger_force[1], cos * finger_force[1] - sin * finger_force[0]
    f_hat_x, f_hat_y = safe_unit2(f_x, f_y)
    b_x, b_y = p_x - finger_radius * f_hat_x, p_y - finger_radius * f_hat_y
    # computed once, in the same way whatever else the caller needs (residual bits included)
    p_x, p_y, b_x, b_y = computed_once(p_x, p_y, b_x, b_y)
    # closest boundary point A on the nearest edge, recomputed differentiably
    vertices = shape.vertices
    start_x, start_y, edge_x, edge_y = _chosen_edge(vertices, p_x, p_y)
    length2 = edge_x * edge_x + edge_y * edge_y
    e_ok = length2 > 0.0
    t_raw = ((p_x - start_x) * edge_x + (p_y - start_y) * edge_y) / jnp.where(e_ok, length2, 1.0)
    t = jnp.clip(t_raw, 0.0, 1.0) * e_ok
    a_x, a_y = start_x + t * edge_x, start_y + t * edge_y
    # signed distance: safe norm of p − A (zero gradient on the boundary), sign from crossing parity
    d_x, d_y = p_x - a_x, p_y - a_y
    d2 = d_x * d_x + d_y * d_y
    d_ok = d2 > 0.0
    dist = jnp.where(d_ok, jnp.sqrt(jnp.where(d_ok, d2, 1.0)), 0.0)
    sign = jnp.where(point_in_polygon(vertices, jnp.stack([p_x, p_y])), -1.0, 1.0)
    residual = jnp.stack([b_x - a_x, b_y - a_y, sign * dist - finger_radius])
    return _ContactTerms(residual, cos, sin, p_x, p_y, b_x, b_y, d_x, d_y, dist, sign, edge_x, edge_y,
                         length2, t_raw)


def _contact_linearized(pose, finger_pos, finger_force, shape, finger_radius):
    """:func:`contact_residual` and its closed-form Jacobian with respect to the pose (fused).

    Args: as :func:`contact_residual`: ``pose`` (3,) (m, m, rad), ``finger_pos`` (2,) (m) and
    ``finger_force`` (2,) (N) in the world frame, ``shape``, ``finger_radius`` (m).

    Returns:
        ``(r, J)``: ``r`` (3,) (m), the residual of :func:`contact_residual`; ``J``
        (3, 3) = ∂r/∂pose, columns (x, y, θ) in m/m, m/m and m/rad.

    With Rᵀ the world-to-object rotation and Jrot = [[0, −1], [1, 0]]: ∂p/∂t = −Rᵀ,
    ∂p/∂θ = −Jrot p; B = p − r f̂ turns with the frame, ∂B/∂t = −Rᵀ, ∂B/∂θ = −Jrot B. The
    closest point moves with p along the chosen edge, ∂A/∂p = D = êêᵀ, when p projects inside
    the edge, and D = 0 when the projection is clamped to a vertex. ∂sd/∂p = n, the outward
    normal ±(p − A)/‖p − A‖, or the chosen edge's outward normal within 1e-12 m of the
    boundary (where autodiff of the residual gives 0 or an ill-conditioned direction; the
    distance is not differentiable exactly on the boundary).
    """
    k = _contact_terms(pose, finger_pos, finger_force, shape, finger_radius)
    cos, sin, p_x, p_y = k.cos, k.sin, k.p_x, k.p_y
    e_ok = k.length2 > 0.0
    interior = e_ok & (k.t_raw > 0.0) & (k.t_raw < 1.0)
    inv_length2 = jnp.where(interior, 1.0 / jnp.where(e_ok, k.length2, 1.0), 0.0)
    d_xx = k.edge_x * k.edge_x * inv_length2
    d_xy = k.edge_x * k.edge_y * inv_length2
    d_yy = k.edge_y * k.edge_y * inv_length2
    # rows 0, 1: ∂(B − A)/∂t = −(I − D)Rᵀ and ∂(B − A)/∂θ = −Jrot B + D Jrot p, with −Jrot w = (w_y, −w_x)
    m_xx, m_yy = 1.0 - d_xx, 1.0 - d_yy
    j00, j01 = -(m_xx * cos + d_xy * sin), d_xy * cos - m_xx * sin
    j10, j11 = m_yy * sin + d_xy * cos, d_xy * sin - m_yy * cos
    j02 = k.b_y - (d_xx * p_y - d_xy * p_x)
    j12 = -k.b_x - (d_xy * p_y - d_yy * p_x)
    # row 2: ∂sd/∂t = −nᵀRᵀ and ∂sd/∂θ = −n·Jrot p
    far = k.dist > _ON_BOUNDARY
    radial_scale = k.sign / jnp.where(far, k.dist, 1.0)
    edge_scale = 1.0 / jnp.sqrt(jnp.where(e_ok, k.length2, 1.0))
    n_x = jnp.where(far, k.d_x * radial_scale, k.edge_y * edge_scale)
    n_y = jnp.where(far, k.d_y * radial_scale, -k.edge_x * edge_scale)
    j20, j21 = n_y * sin - n_x * cos, -(n_x * sin + n_y * cos)
    j22 = n_x * p_y - n_y * p_x
    jac = jnp.stack([jnp.stack([j00, j01, j02]), jnp.stack([j10, j11, j12]), jnp.stack([j20, j21, j22])])
    return k.residual, jac
