"""The fused kernels the solvers run against the reference cost functions (the paper's equations).

For every cost, the fused kernel's residual against the reference residual, and its
closed-form Jacobian against ``jax.jacfwd`` of the reference and against central
differences, both to 1e-10 relative to the entries' scale. Each check runs ~50 random cases
(for contact: finger centres whose closest boundary point lies inside an edge and at a
vertex, inside and outside the object, on convex, curved and non-convex shapes) through one
jitted ``vmap`` to keep the number of compilations small.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.costs.contact import _contact_linearized, contact_residual
from jaxpush.costs.motion import _motion_linearized, motion_residual
from jaxpush.costs.prior import _stationary_linearized, stationary_residual
from jaxpush.costs.vision import _vision_linearized, vision_residual
from jaxpush.geometry import rotate

RADIUS = 3.125e-3
EPS = 1e-6  # central-difference step (m, rad)


def _central_difference(f, x):
    """Central-difference Jacobian (rows of f, columns of x (3,)) of f at x, inside jit."""
    cols = [(f(x + EPS * e) - f(x - EPS * e)) / (2 * EPS) for e in jnp.eye(3, dtype=x.dtype)]
    return jnp.stack(cols, -1)


def _derivatives(value, closed, args, pose_argnums):
    """One jitted vmap over the leading axis of every array in ``args``: the fused kernel's
    (``closed``) outputs, the reference (``value``) residual, and per pose argument the
    reference's jacfwd and central-difference Jacobians."""
    def one(*a):
        def at(k):
            return lambda x: value(*a[:k], x, *a[k + 1:])
        ad = [jax.jacfwd(value, k)(*a) for k in pose_argnums]
        fd = [_central_difference(at(k), a[k]) for k in pose_argnums]
        return closed(*a), value(*a), ad, fd
    return jax.jit(jax.vmap(one))(*args)


def _assert_jacobians(closed_out, r_value, ad, fd, fd_scale=1.0):
    r, *jacs = closed_out
    r_scale = max(float(np.abs(r_value).max()), 1e-300)
    np.testing.assert_allclose(r, r_value, rtol=1e-10, atol=1e-10 * r_scale)  # fused value = reference
    assert len(jacs) == len(ad)
    for J, J_ad, J_fd in zip(jacs, ad, fd):
        assert np.all(np.isfinite(J))
        scale = max(float(np.abs(J_ad).max()), 1e-300)
        np.testing.assert_allclose(J, J_ad, rtol=1e-10, atol=1e-10 * scale)
        np.testing.assert_allclose(J, J_fd, rtol=0, atol=1e-6 * max(scale, fd_scale))


# --------------------------------------------------------------------------- contact


def _random_poses(rng, n):
    return np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-4.0, 4.0, n)])


def _world_fingers(rng, poses, points_obj, zero_force=0):
    """World finger centres for object-frame points, and random world forces (N); the first
    ``zero_force`` forces are exactly zero."""
    fingers = poses[:, :2] + np.asarray(rotate(jnp.asarray(poses[:, 2]), jnp.asarray(points_obj)))
    forces = rng.normal(0.0, 2.0, points_obj.shape)
    forces[:zero_force] = 0.0
    return fingers, forces


def _turn(points, quarter_turns):
    """Rotate object-frame points (n, 2) by multiples of 90 degrees (exactly)."""
    out = points.copy()
    for _ in range(quarter_turns):
        out = np.column_stack([-out[:, 1], out[:, 0]])
    return out


def _rect1_points(rng, n=16):
    """rect1 (90 mm square) points: outside and inside with the projection interior to an edge,
    and outside in a corner region, where the closest point is clamped to the vertex."""
    h = 0.045
    outside = np.column_stack([h + rng.uniform(1e-3, 8e-3, n), rng.uniform(-0.04, 0.04, n)])
    inside = np.column_stack([h - rng.uniform(1e-3, 1e-2, n), rng.uniform(-0.03, 0.03, n)])
    corner = h + rng.uniform(1e-3, 8e-3, (n, 2))
    # a quarter of each kind on each side / at each corner
    return np.concatenate([_turn(p[k::4], k) for p in (outside, inside, corner) for k in range(4)])


def _near_boundary_points(rng, vertices, n):
    """``n`` points 0.5–5 mm from the boundary of ``vertices`` (V, 2): half off random edge points
    along the edge normal, either side (projection interior to the edge), half off random vertices
    along the vertex's bisector, outward at a convex and inward at a reflex vertex (projection
    clamped to the vertex; the other side of such a vertex is the medial axis, avoided)."""
    v = np.asarray(vertices)
    e = np.roll(v, -1, axis=0) - v
    normal = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]  # outward, edge i
    m = n // 2
    i = rng.integers(0, len(v), m)
    offset = rng.uniform(5e-4, 5e-3, m) * rng.choice([-1.0, 1.0], m)
    on_edges = v[i] + rng.uniform(0.02, 0.98, m)[:, None] * e[i] + offset[:, None] * normal[i]
    j = rng.integers(0, len(v), n - m)
    bisector = normal[j - 1] + normal[j]
    bisector /= np.linalg.norm(bisector, axis=1)[:, None]
    convex = e[j - 1, 0] * e[j, 1] - e[j - 1, 1] * e[j, 0] > 0
    offset = rng.uniform(5e-4, 5e-3, n - m) * np.where(convex, 1.0, -1.0)
    return np.concatenate([on_edges, v[j] + offset[:, None] * bisector])


def _projection_trace(closed_out, poses):
    """trace(∂A/∂p) per case from the closed-form Jacobian, ∂(B − A)/∂t = −(I − ∂A/∂p)Rᵀ:
    1 where p projects inside an edge (∂A/∂p = êêᵀ), 0 where A is clamped to a vertex."""
    theta = np.asarray(poses)[:, 2]
    c, s = np.cos(theta), np.sin(theta)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], 1)  # R, so that −J_t R = I − ∂A/∂p
    d = np.eye(2) + np.asarray(closed_out[1])[:, :2, :2] @ rot
    return np.trace(d, axis1=1, axis2=2)


def _contact_check(shape, points, form="paper"):
    rng = np.random.default_rng(len(points))
    poses = _random_poses(rng, len(points))
    fingers, forces = _world_fingers(rng, poses, points, zero_force=2)
    n = len(points)
    args = (jnp.asarray(poses), jnp.asarray(fingers), jnp.asarray(forces), jnp.full(n, RADIUS))
    if form == "paper":
        value = lambda pose, p, f, r: contact_residual(pose, p, f, shape, r)  # noqa: E731
        closed = lambda pose, p, f, r: _contact_linearized(pose, p, f, shape, r)  # noqa: E731
    else:  # μ = 1: about half of the random force directions lie inside the cone
        value = lambda pose, p, f, r: contact_residual(pose, p, f, shape, r, form, 1.0)  # noqa: E731
        closed = lambda pose, p, f, r: _contact_linearized(pose, p, f, shape, r, form, 1.0)  # noqa: E731
    return _derivatives(value, closed, args, (0,)), poses


def test_contact_jacobian_rect1_interior_clamped_inside_outside():
    points = _rect1_points(np.random.default_rng(0))
    (closed_out, r_value, ad, fd), poses = _contact_check(jaxpush.shapes.get("rect1"), points)
    _assert_jacobians(closed_out, r_value, ad, fd)
    # the cases do what they say: outside / inside an edge, outside at a corner (A at the vertex)
    sd = np.asarray(closed_out[0][:, 2]) + RADIUS
    kinds = np.repeat(np.arange(3), 16)
    np.testing.assert_array_equal(sd < 0, kinds == 1)
    np.testing.assert_allclose(_projection_trace(closed_out, poses), np.where(kinds == 2, 0.0, 1.0), atol=1e-12)


@pytest.mark.parametrize("name", ["ellip2", "butter"])
def test_contact_jacobian_curved_and_nonconvex(name):
    shape = jaxpush.shapes.get(name)
    points = _near_boundary_points(np.random.default_rng(1), shape.vertices, 50)
    (closed_out, r_value, ad, fd), poses = _contact_check(shape, points)
    _assert_jacobians(closed_out, r_value, ad, fd)
    inside = np.asarray(closed_out[0][:, 2]) + RADIUS < 0
    clamped = _projection_trace(closed_out, poses) < 0.5
    assert np.any(inside & ~clamped) and np.any(~inside & ~clamped) and np.any(~inside & clamped)
    if name == "butter":  # non-convex: also inside, clamped at a reflex vertex
        assert np.any(inside & clamped)


def test_contact_jacobian_on_the_boundary_uses_the_edge_normal():
    """Exactly on an edge the distance has no gradient; the closed form uses the edge's normal."""
    rect = jaxpush.shapes.get("rect1")
    pose = jnp.array([0.1, -0.2, 0.7])
    finger = pose[:2] + rotate(pose[2], jnp.array([0.045, 0.01]))
    r, J = jax.jit(lambda p, f: _contact_linearized(pose, p, f, rect, RADIUS))(finger, jnp.array([1.0, 0.3]))
    assert abs(float(r[2]) + RADIUS) < 1e-12
    c, s = np.cos(0.7), np.sin(0.7)
    np.testing.assert_allclose(J[2], [-c, -s, 0.01], atol=1e-12)  # n = (1, 0): −nᵀRᵀ and n_x p_y − n_y p_x
    assert np.all(np.isfinite(J))


@pytest.mark.parametrize("name", ["rect1", "ellip2", "butter"])
def test_contact_jacobian_friction_form(name):
    """The friction form's cone row and its Jacobian: through edges' interiors (n fixed in the
    object frame) and vertices (n turns with p), inside and outside the cone, zero forces."""
    shape = jaxpush.shapes.get(name)
    rng = np.random.default_rng(4)
    points = _rect1_points(rng) if name == "rect1" else _near_boundary_points(rng, shape.vertices, 50)
    (closed_out, r_value, ad, fd), poses = _contact_check(shape, points, "friction")
    _assert_jacobians(closed_out, r_value, ad, fd)
    cone = np.asarray(closed_out[0][:, 0])
    np.testing.assert_array_equal(np.asarray(closed_out[0][:, 1]), 0.0)
    np.testing.assert_array_equal(cone[:2], 0.0)  # zero force
    assert np.any(cone[2:] == 0.0) and np.any(cone > 0.0)
    j_cone = np.asarray(closed_out[1][:, 0])
    assert np.any(np.abs(j_cone[:, :2]).max(1) > 1e-3)  # the translation terms, at vertices, are exercised


# --------------------------------------------------------------------------- motion


def _motion_cases(rng, n_per):
    """Links on tri1 (centroid off the origin): contact (both, one, the other, none) × n_per."""
    patterns = np.array([[True, True], [True, False], [False, True], [False, False]])
    on = np.repeat(patterns, n_per, axis=0)
    n = len(on)
    prev = _random_poses(rng, n)
    cur = prev + np.column_stack([rng.normal(0, 2e-3, (n, 2)), rng.normal(0, 0.05, n)])
    points = rng.uniform(-0.09, 0.09, (n, 2, 2))
    fingers = prev[:, None, :2] + np.asarray(rotate(jnp.asarray(prev[:, None, 2]), jnp.asarray(points)))
    forces = rng.normal(0.0, 2.0, (n, 2, 2))
    return prev, cur, fingers, forces, on


@pytest.mark.parametrize("form, contact_form", [("paper", "paper"), ("safe", "paper"), ("paper", "friction"),
                                                ("safe", "friction")])
def test_motion_jacobians(form, contact_form):
    tri = jaxpush.shapes.get("tri1")
    assert float(np.abs(tri.centroid).min()) > 1e-3  # the centroid terms are exercised
    centroid, c = tri.centroid, tri.pressure_constant
    prev, cur, fingers, forces, on = _motion_cases(np.random.default_rng(2), 12)
    args = tuple(jnp.asarray(a) for a in (prev, cur, fingers, forces, on))

    def value(a, b, p, f, o):
        return motion_residual(a, b, p, f, o, tri, c, RADIUS, form, contact_form)

    def closed(a, b, p, f, o):
        return _motion_linearized(a, b, p, f, o, centroid, c, RADIUS, form, contact_form, tri.vertices)

    closed_out, r_value, ad, fd = _derivatives(value, closed, args, (0, 1))
    # FD of the paper form's N·m² rows: compare on the scale of its typical Jacobian entry
    _assert_jacobians(closed_out, r_value, ad, fd, fd_scale=0.0)
    none = ~np.asarray(on).any(1)
    r, j_prev, j_cur = (np.asarray(x)[none] for x in closed_out)
    if form == "paper":  # no finger in contact: no wrench, zero residual and Jacobians
        np.testing.assert_array_equal(r, 0.0)
        np.testing.assert_array_equal(j_prev, 0.0)
        np.testing.assert_array_equal(j_cur, 0.0)
    else:  # ĝ = 0: the residual is V' itself, finite (the graph masks it out)
        assert np.all(np.isfinite(r)) and np.all(np.isfinite(j_prev)) and np.all(np.isfinite(j_cur))
        assert np.all(np.abs(r).max(1) > 0)
    assert np.all(np.abs(np.asarray(closed_out[0])[~none]).max(1) > 0)


@pytest.mark.parametrize("form", ["paper", "safe"])
def test_motion_value_autodiff_finite_without_contact(form):
    tri = jaxpush.shapes.get("tri1")
    prev, cur = jnp.array([0.1, 0.2, 0.3]), jnp.array([0.101, 0.199, 0.31])
    fingers = jnp.array([[0.15, 0.2], [0.05, 0.2]])
    forces = jnp.array([[1.5, -0.5], [0.0, 0.0]])  # one zero force (its unit vector is 0)
    off = jnp.array([False, False])

    def cost(a, b, f):
        return jnp.sum(motion_residual(a, b, fingers, f, off, tri, tri.pressure_constant, RADIUS, form) ** 2)

    grads = jax.jit(jax.grad(cost, (0, 1, 2)))(prev, cur, forces)
    hess = jax.jit(jax.hessian(cost, 0))(prev, cur, forces)
    assert all(np.all(np.isfinite(g)) for g in grads) and np.all(np.isfinite(hess))


# --------------------------------------------------------------------------- priors


def test_stationary_jacobians():
    rng = np.random.default_rng(3)
    prev = _random_poses(rng, 50)
    cur = prev + np.column_stack([rng.normal(0, 0.01, (50, 2)), rng.normal(0, 0.3, 50)])
    closed_out, r_value, ad, fd = _derivatives(stationary_residual, _stationary_linearized,
                                               (jnp.asarray(prev), jnp.asarray(cur)), (0, 1))
    _assert_jacobians(closed_out, r_value, ad, fd)


def test_vision_jacobian():
    rng = np.random.default_rng(4)
    pose = _random_poses(rng, 50)
    tag = pose + rng.normal(0, [0.01, 0.01, 1.0], (50, 3))
    closed_out, r_value, ad, fd = _derivatives(vision_residual, _vision_linearized,
                                               (jnp.asarray(pose), jnp.asarray(tag)), (0,))
    _assert_jacobians(closed_out, r_value, ad, fd)
    np.testing.assert_array_equal(closed_out[1], np.broadcast_to(np.eye(3), (50, 3, 3)))
