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

The ``"friction"`` form (``Params.contact_form``; ``"paper"`` is the default) lets the
pusher's friction tilt the force: the finger touches the object at A (not at B), stays on
the surface, and the force on the object may point anywhere inside the friction cone of
coefficient μ (``Params.friction_coefficient``) about the inward normal. With n the outward
normal at A (:meth:`jaxpush.Shape.outward_normal`) and φ ∈ (−π, π] the angle from n to f̂
(a push along the inward normal gives f̂ = n, φ = 0; zero force gives φ = 0), the residual is

    [r·h(|φ| − atan μ), 0, sd(p) − r]   (m, always 0, m)

with h the smooth hinge of :func:`_smooth_hinge` (0 inside the cone, C¹, slope 1 beyond
:data:`CONE_SMOOTHING` rad past its edge). The first row is the arc length, on the finger's
circle, from the cone's edge to the force's direction, in metres like the paper's B − A
(whose length is about r·sin φ for a tilt φ), so the contact noise model's first σ keeps its
meaning: with r = 3.125 mm and σ = 0.707 mm, one σ is 13° outside the cone. The second row
is always 0 (its σ is irrelevant); the third is the paper form's. ``|φ|`` has a kink at
φ = ±π (a force pulling the finger into the object), where the row is largest.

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

from jaxpush.costs._safe import computed_once, safe_atan2, safe_unit2
from jaxpush.geometry import safe_unit, to_object, unrotate
from jaxpush.shapes import point_in_polygon

CONTACT_FORMS = ("paper", "friction")  # the forms of the residual, see the module docstring
# Width w (rad) of the smooth hinge on the friction cone's angle: quadratic over the first w
# past the cone's edge, linear beyond
CONE_SMOOTHING = 0.02

# Within this distance (m) of the boundary, ∂sd/∂p is the chosen edge's outward normal
# (as in :meth:`jaxpush.Shape.outward_normal`) rather than the ill-conditioned radial direction.
_ON_BOUNDARY = 1e-12


def _smooth_hinge(x):
    """``(h(x), h'(x))`` for scalars ``x`` (rad): 0 for x ≤ 0, x²/(2w) for 0 < x < w, x − w/2
    beyond, with w = :data:`CONE_SMOOTHING`: exactly zero inside the cone, C¹, finite everywhere."""
    value = jnp.where(x <= 0.0, 0.0, jnp.where(x < CONE_SMOOTHING, x * x / (2.0 * CONE_SMOOTHING),
                                               x - 0.5 * CONE_SMOOTHING))
    return value, jnp.clip(x / CONE_SMOOTHING, 0.0, 1.0)


def contact_residual(pose, finger_pos, finger_force, shape, finger_radius, form="paper", friction_coefficient=0.0):
    """C for one finger (3,) in metres, in the object frame; see the module docstring.

    ``"paper"`` form (eq. 3): ``[B − A, sd(p) − r]``. ``"friction"`` form:
    ``[r·h(|φ| − atan μ), 0, sd(p) − r]``.

    Args:
        pose: object pose x_t (3,) (m, m, rad), world frame.
        finger_pos: finger centre (2,) (m), world frame.
        finger_force: force the object exerts on the finger (2,) (N), world frame.
        shape: the object's :class:`jaxpush.Shape`.
        finger_radius: finger radius r (m).
        form: ``"paper"`` or ``"friction"`` (static).
        friction_coefficient: μ () (dimensionless), read by the friction form only.
    """
    p = to_object(pose, finger_pos)  # finger centre, object frame
    f_hat = safe_unit(unrotate(pose[2], finger_force))  # unit force on the finger, object frame
    if form == "friction":
        n = shape.outward_normal(p)  # outward normal at A (−n points into the object)
        phi = safe_atan2(n[0] * f_hat[1] - n[1] * f_hat[0], jnp.dot(n, f_hat))  # angle from n to f̂
        cone = finger_radius * _smooth_hinge(jnp.abs(phi) - jnp.arctan(friction_coefficient))[0]
        return jnp.stack([cone, jnp.zeros_like(cone), shape.signed_distance(p) - finger_radius])
    if form != "paper":
        raise ValueError(f"contact form must be one of {CONTACT_FORMS}; got {form!r}")
    b = p - finger_radius * f_hat  # B, the sensed contact point
    a = shape.closest_point(p)  # A, the closest boundary point
    return jnp.concatenate([b - a, (shape.signed_distance(p) - finger_radius)[None]])


def contact_points(pose, finger_pos, finger_force, shape, finger_radius, form="paper"):
    """The points (F, 2) (m, object frame of ``pose`` (3,)) at which the fingers push, for the
    motion cost's moment: B = p − r·f̂ (``"paper"``) or A, the boundary point closest to the
    finger centre (``"friction"``). ``finger_pos`` (m), ``finger_force`` (N) (F, 2), world frame."""
    p = to_object(pose, finger_pos)
    if form == "friction":
        return shape.closest_point(p)
    if form != "paper":
        raise ValueError(f"contact form must be one of {CONTACT_FORMS}; got {form!r}")
    return to_object(pose, finger_pos - finger_radius * safe_unit(finger_force))


class _ContactTerms(NamedTuple):
    """Everything the residual and its Jacobian share, for one finger; scalars ``()`` (m) unless noted."""

    residual: jax.Array  # (3,) [B − A, sd − r]
    cos: jax.Array  # cos θ, sin θ of the pose angle (dimensionless)
    sin: jax.Array
    p_x: jax.Array  # finger centre p, object frame
    p_y: jax.Array
    b_x: jax.Array  # sensed contact point B = p − r f̂, object frame
    b_y: jax.Array
    f_hat_x: jax.Array  # unit force on the finger f̂, object frame (dimensionless)
    f_hat_y: jax.Array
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


def _closest_on_edge(vertices, p_x, p_y):
    """Closest boundary point A of ``vertices (E, 2)`` to (p_x, p_y), recomputed differentiably on
    the nearest edge: ``(a_x, a_y, edge_x, edge_y, length2, t_raw)``, scalars: A (m), the chosen
    edge vector (m), its squared length (m²) and the unclamped projection parameter of p on it."""
    start_x, start_y, edge_x, edge_y = _chosen_edge(vertices, p_x, p_y)
    length2 = edge_x * edge_x + edge_y * edge_y
    e_ok = length2 > 0.0
    t_raw = ((p_x - start_x) * edge_x + (p_y - start_y) * edge_y) / jnp.where(e_ok, length2, 1.0)
    t = jnp.clip(t_raw, 0.0, 1.0) * e_ok
    return start_x + t * edge_x, start_y + t * edge_y, edge_x, edge_y, length2, t_raw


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
    vertices = shape.vertices
    a_x, a_y, edge_x, edge_y, length2, t_raw = _closest_on_edge(vertices, p_x, p_y)
    # signed distance: safe norm of p − A (zero gradient on the boundary), sign from crossing parity
    d_x, d_y = p_x - a_x, p_y - a_y
    d2 = d_x * d_x + d_y * d_y
    d_ok = d2 > 0.0
    dist = jnp.where(d_ok, jnp.sqrt(jnp.where(d_ok, d2, 1.0)), 0.0)
    sign = jnp.where(point_in_polygon(vertices, jnp.stack([p_x, p_y])), -1.0, 1.0)
    residual = jnp.stack([b_x - a_x, b_y - a_y, sign * dist - finger_radius])
    return _ContactTerms(residual, cos, sin, p_x, p_y, b_x, b_y, f_hat_x, f_hat_y, d_x, d_y, dist, sign,
                         edge_x, edge_y, length2, t_raw)


def _contact_linearized(pose, finger_pos, finger_force, shape, finger_radius, form="paper",
                        friction_coefficient=0.0):
    """:func:`contact_residual` and its closed-form Jacobian with respect to the pose (fused).

    Args: as :func:`contact_residual`: ``pose`` (3,) (m, m, rad), ``finger_pos`` (2,) (m) and
    ``finger_force`` (2,) (N) in the world frame, ``shape``, ``finger_radius`` (m), ``form``
    (static), ``friction_coefficient`` μ () (friction form only).

    Returns:
        ``(r, J)``: ``r`` (3,) (m), the residual of :func:`contact_residual`; ``J``
        (3, 3) = ∂r/∂pose, columns (x, y, θ) in m/m, m/m and m/rad.

    With Rᵀ the world-to-object rotation and Jrot = [[0, −1], [1, 0]]: ∂p/∂t = −Rᵀ,
    ∂p/∂θ = −Jrot p; B = p − r f̂ turns with the frame, ∂B/∂t = −Rᵀ, ∂B/∂θ = −Jrot B. The
    closest point moves with p along the chosen edge, ∂A/∂p = D = êêᵀ, when p projects inside
    the edge, and D = 0 when the projection is clamped to a vertex. ∂sd/∂p = n, the outward
    normal ±(p − A)/‖p − A‖, or the chosen edge's outward normal within 1e-12 m of the
    boundary (where autodiff of the residual gives 0 or an ill-conditioned direction; the
    distance is not differentiable exactly on the boundary). The friction form's cone row:
    :func:`_cone_row`.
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
    if form == "friction":
        row0, jac0 = _cone_row(k, n_x, n_y, interior, far, finger_radius, friction_coefficient)
        zero = jnp.zeros_like(row0)
        residual = jnp.stack([row0, zero, k.residual[2]])
        return residual, jnp.stack([jac0, jnp.stack([zero, zero, zero]), jnp.stack([j20, j21, j22])])
    if form != "paper":
        raise ValueError(f"contact form must be one of {CONTACT_FORMS}; got {form!r}")
    jac = jnp.stack([jnp.stack([j00, j01, j02]), jnp.stack([j10, j11, j12]), jnp.stack([j20, j21, j22])])
    return k.residual, jac


def _cone_row(k, n_x, n_y, interior, far, finger_radius, friction_coefficient):
    """The friction form's cone row (m) and its pose Jacobian (3,) (m/m, m/m, m/rad), from the
    terms ``k`` of :func:`_contact_terms` and the outward normal (n_x, n_y) at A.

    φ = angle from n to f̂; ∂φ/∂pose = ∂∠f̂/∂pose − ∂∠n/∂pose, with ∂∠f̂/∂θ = −1 (f̂ turns
    against the frame), ∂∠f̂/∂t = 0, and ∂∠n/∂p = (−d_y, d_x)/‖d‖² (d = p − A) when p projects
    onto a vertex (A fixed), 0 when it projects inside an edge (n is the edge's normal) or
    within 1e-12 m of the boundary; ∂p/∂t = −Rᵀ, ∂p/∂θ = (p_y, −p_x).
    """
    phi = safe_atan2(n_x * k.f_hat_y - n_y * k.f_hat_x, n_x * k.f_hat_x + n_y * k.f_hat_y)
    value, slope = _smooth_hinge(jnp.abs(phi) - jnp.arctan(friction_coefficient))
    vertex = far & ~interior
    d2 = k.d_x * k.d_x + k.d_y * k.d_y
    inv_d2 = jnp.where(vertex, 1.0 / jnp.where(vertex, d2, 1.0), 0.0)
    g_x, g_y = -k.d_y * inv_d2, k.d_x * inv_d2  # ∂∠n/∂p
    dphi = jnp.stack([g_x * k.cos - g_y * k.sin, g_x * k.sin + g_y * k.cos,
                      -1.0 - (g_x * k.p_y - g_y * k.p_x)])
    return finger_radius * value, finger_radius * slope * jnp.sign(phi) * dphi
