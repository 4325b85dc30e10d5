"""The four costs: closed-form zeros, invariances and Jacobians against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.costs.contact import contact_residual
from jaxpush.costs.motion import motion_residual
from jaxpush.costs.prior import pose_prior_residual, stationary_residual
from jaxpush.costs.vision import vision_residual
from jaxpush.geometry import compose, rotate
from jaxpush.sim.sticking import limit_surface_wrench, sticking_twist
from helpers import finite_difference

RECT = jaxpush.shapes.get("rect1")
RADIUS = 3.125e-3


def test_vision_residual_wraps_angle():
    r = vision_residual(jnp.array([0.1, 0.2, np.pi - 0.01]), jnp.array([0.0, 0.0, -np.pi + 0.01]))
    np.testing.assert_allclose(r, [0.1, 0.2, -0.02], atol=1e-12)


def test_stationary_residual_is_relative_pose():
    prev = jnp.array([0.3, -0.1, 2.0])
    delta = jnp.array([1e-3, -2e-3, 0.05])
    np.testing.assert_allclose(stationary_residual(prev, compose(prev, delta)), delta, atol=1e-12)
    # independent of where the object is: same relative motion elsewhere, same residual
    other = jnp.array([-1.0, 4.0, -0.7])
    np.testing.assert_allclose(stationary_residual(other, compose(other, delta)), delta, atol=1e-12)


def _touching_finger(pose, side_point, normal, tangential=0.0):
    """World finger centre touching ``RECT`` at ``side_point`` and the force the object exerts on it."""
    p_obj = side_point + RADIUS * normal
    force_obj = 2.0 * normal + tangential * np.array([-normal[1], normal[0]])
    return pose[:2] + rotate(pose[2], jnp.asarray(p_obj)), rotate(pose[2], jnp.asarray(force_obj))


def test_contact_residual_zero_for_consistent_touch():
    pose = jnp.array([0.2, -0.1, 0.4])
    finger, force = _touching_finger(pose, np.array([0.045, 0.01]), np.array([1.0, 0.0]))
    np.testing.assert_allclose(contact_residual(pose, finger, force, RECT, RADIUS), 0.0, atol=1e-12)


def test_contact_distance_row_tells_penetration_from_separation():
    pose = jnp.zeros(3)
    force = jnp.array([1.0, 0.0])
    inside = contact_residual(pose, jnp.array([0.045 + RADIUS - 1e-3, 0.0]), force, RECT, RADIUS)
    outside = contact_residual(pose, jnp.array([0.045 + RADIUS + 1e-3, 0.0]), force, RECT, RADIUS)
    np.testing.assert_allclose(inside[2], -1e-3, atol=1e-12)
    np.testing.assert_allclose(outside[2], 1e-3, atol=1e-12)
    np.testing.assert_allclose(inside[:2], [-1e-3, 0.0], atol=1e-12)  # B − A also moves


@pytest.mark.parametrize("form", ["paper", "safe"])
def test_motion_residual_zero_for_sticking_push(form):
    c = float(RECT.pressure_constant)
    contact_point = np.array([-0.045, 0.012])  # left side, off centre
    u = np.array([0.06, 0.01])
    twist = sticking_twist(contact_point, u, c)
    wrench = limit_surface_wrench(twist, c, 2.3)
    # the closed form must be consistent: moment of the contact force about the centroid
    np.testing.assert_allclose(contact_point[0] * wrench[1] - contact_point[1] * wrench[0], wrench[2], rtol=1e-12)
    prev = jnp.array([0.1, 0.2, 0.3])
    cur = compose(prev, jnp.asarray(twist * 0.01))
    # the force the object exerts on the finger is minus the push force
    force = -rotate(prev[2], jnp.asarray(wrench[:2]))
    # the motion cost uses B = p − r f̂; place the finger so that B is the contact point
    finger = prev[:2] + rotate(prev[2], jnp.asarray(contact_point)) + RADIUS * force / jnp.linalg.norm(force)
    fp, ff = jnp.stack([finger, finger]), jnp.stack([force, force])
    on = jnp.array([True, False])
    r = motion_residual(prev, cur, fp, ff, on, RECT, c, RADIUS, form)
    np.testing.assert_allclose(r, 0.0, atol=1e-13)
    wrong = compose(prev, jnp.asarray(twist * np.array([0.01, -0.01, 0.01])))
    assert np.linalg.norm(motion_residual(prev, wrong, fp, ff, on, RECT, c, RADIUS, form)) > 1e-7
    # homogeneous in the force: sign and gain errors cancel (paper form scales, safe form is invariant)
    r2 = motion_residual(prev, wrong, fp, -3.0 * ff, on, RECT, c, RADIUS, form)
    r1 = motion_residual(prev, wrong, fp, ff, on, RECT, c, RADIUS, form)
    expected = -3.0 * r1 if form == "paper" else r1
    np.testing.assert_allclose(r2, expected, rtol=1e-9, atol=1e-15)


def test_safe_form_constrains_direction_of_a_centred_push():
    """A push through the centre (m = 0): the paper form only asks ω = 0, the safe form also the direction."""
    c = float(RECT.pressure_constant)
    prev = jnp.zeros(3)
    sideways = jnp.array([0.0, 6e-4, 0.0])  # moving sideways while pushed along +x
    fp = jnp.array([[-0.045 - RADIUS, 0.0], [-0.045 - RADIUS, 0.0]])
    ff = jnp.array([[-2.0, 0.0], [0.0, 0.0]])
    on = jnp.array([True, False])
    paper = motion_residual(prev, sideways, fp, ff, on, RECT, c, RADIUS, "paper")
    safe = motion_residual(prev, sideways, fp, ff, on, RECT, c, RADIUS, "safe")
    np.testing.assert_allclose(paper, 0.0, atol=1e-15)
    np.testing.assert_allclose(safe, [0.0, 6e-4, 0.0], atol=1e-12)


@pytest.fixture(scope="module")
def random_inputs():
    rng = np.random.default_rng(3)
    pose = np.array([0.05, -0.02, 0.3])
    prev = pose - np.array([4e-4, 1e-4, 0.004])
    fingers = np.array([[-0.051, 0.01], [-0.049, -0.02]]) + pose[:2]
    forces = rng.normal(0, 1.0, (2, 2)) + np.array([-2.0, 0.0])
    return pose, prev, fingers, forces


def test_cost_jacobians_match_finite_differences(random_inputs):
    pose, prev, fingers, forces = random_inputs
    c = float(RECT.pressure_constant)
    tag = pose + np.array([3e-3, -2e-3, 0.05])
    cases = {
        "vision": (lambda x: vision_residual(x, jnp.asarray(tag)), pose),
        "prior": (lambda x: pose_prior_residual(x, jnp.asarray(tag)), pose),
        "stationary_cur": (lambda x: stationary_residual(jnp.asarray(prev), x), pose),
        "stationary_prev": (lambda x: stationary_residual(x, jnp.asarray(pose)), prev),
        "contact": (lambda x: contact_residual(x, jnp.asarray(fingers[0]), jnp.asarray(forces[0]), RECT, RADIUS), pose),
    }
    for form in ("paper", "safe"):
        args = (jnp.asarray(fingers), jnp.asarray(forces), jnp.array([True, True]), RECT, c, RADIUS, form)
        cases[f"motion_{form}_cur"] = (lambda x, a=args: motion_residual(jnp.asarray(prev), x, *a), pose)
        cases[f"motion_{form}_prev"] = (lambda x, a=args: motion_residual(x, jnp.asarray(pose), *a), prev)
    for name, (f, x) in cases.items():
        J = np.asarray(jax.jacfwd(f)(jnp.asarray(x)))
        J_fd = finite_difference(f, x, eps=1e-7)
        scale = np.abs(J_fd).max()
        np.testing.assert_allclose(J, J_fd, atol=1e-6 * scale, err_msg=name)


@pytest.mark.parametrize("contact_form", ["paper", "friction"])
def test_total_cost_reference_equals_the_solvers_graph(contact_form, form="paper"):
    """Eq. 1 from the reference residuals (jaxpush.costs.total_cost) equals the cost of the graph
    the smoothers solve (fused kernels, masks, noise models) at perturbed poses of a pushing
    log with contact, Huber-downweighted tags and a gated false contact (the friction form
    with a narrow cone, so that its cone rows are not all zero)."""
    from jaxpush.solvers.pushing_graph import GraphConstants, build_chain, prepare
    from helpers import short_log

    shape, log = short_log(num_pushes=1, push_ticks=14, gap_ticks=2)
    T = 30
    params = jaxpush.Params.default(shape, motion_form=form, contact_form=contact_form, friction_coefficient=0.02)
    meas = prepare(log.measurements[:T], params)[0]
    force = np.asarray(meas.finger_force).copy()
    pos = np.asarray(meas.finger_pos).copy()
    pos[5, 1] += 0.2  # a finger far from the object, pressed: the contact gate removes it
    force[5, 1] = [0.0, 3.0]
    meas = jaxpush.Measurements(meas.vision_pose, meas.vision_valid, pos, force).with_contact(
        params.contact_threshold)
    rng = np.random.default_rng(0)
    poses = jnp.asarray(log.truth[:T]) + jnp.asarray(rng.normal(0, [3e-3, 3e-3, 0.03], (T, 3)))
    prior_mean = jnp.asarray(log.truth[0])
    chain = build_chain(meas, jnp.ones(T), jnp.arange(T) == 0, poses,
                        GraphConstants(params, shape, prior_mean, params.initial.sqrt_info))
    graph = float(jax.jit(lambda c, x: c.cost(x))(chain, poses))
    reference = float(jax.jit(jaxpush.costs.total_cost)(poses, meas, shape, params, prior_mean))
    assert np.isfinite(graph) and graph > 0
    np.testing.assert_allclose(reference, graph, rtol=1e-10)
    evaluated = jaxpush.costs.factors.evaluate(poses, meas, shape, params)
    assert np.asarray(evaluated["contact"][1]).sum() >= 1 and not np.asarray(evaluated["contact"][1])[5, 1]
    assert np.asarray(evaluated["motion"][1]).any() and np.asarray(evaluated["vision"][1]).any()
    if contact_form == "friction":
        residuals, active = (np.asarray(a) for a in evaluated["contact"])
        assert np.any(residuals[..., 0][active] > 0)


# --------------------------------------------------------------------------- friction contact form
SQUARE = jaxpush.shapes.rectangle(0.1, 0.1)  # 100 mm square about its centre
MU = 0.25


def _square_touch(pose, tilt, distance=RADIUS, magnitude=2.0):
    """Finger on the +x edge of ``SQUARE`` at (0.05 + distance, 0.01) in the object frame, and the
    force the object exerts on it, ``magnitude`` N tilted by ``tilt`` (rad) from the outward normal."""
    p_obj = np.array([0.05 + distance, 0.01])
    f_obj = magnitude * np.array([np.cos(tilt), np.sin(tilt)])
    return pose[:2] + rotate(pose[2], jnp.asarray(p_obj)), rotate(pose[2], jnp.asarray(f_obj))


def _friction(pose, finger, force, mu=MU):
    return np.asarray(contact_residual(pose, finger, force, SQUARE, RADIUS, "friction", mu))


def test_friction_form_rows_by_hand():
    from jaxpush.costs.contact import CONE_SMOOTHING as w

    pose = jnp.array([0.2, -0.1, 0.4])
    alpha = np.arctan(MU)  # 14.04°
    along = _friction(pose, *_square_touch(pose, 0.0))
    np.testing.assert_allclose(along, 0.0, atol=1e-15)  # on the surface, force along the normal
    inside = _friction(pose, *_square_touch(pose, np.radians(10.0)))
    np.testing.assert_allclose(inside, 0.0, atol=1e-15)  # inside the cone: zero, not just small
    smoothing = _friction(pose, *_square_touch(pose, alpha + 0.01))  # in the hinge's quadratic part
    np.testing.assert_allclose(smoothing[0], RADIUS * 0.01**2 / (2 * w), rtol=1e-9)
    tilts = np.radians([20.0, 30.0, 45.0, 80.0])
    rows = np.array([_friction(pose, *_square_touch(pose, t)) for t in tilts])
    np.testing.assert_allclose(rows[:, 0], RADIUS * (tilts - alpha - w / 2), rtol=1e-9)  # arc length past the cone
    np.testing.assert_allclose(rows[:, 1:], 0.0, atol=1e-15)
    assert np.all(np.diff(rows[:, 0]) > 0)
    mirrored = _friction(pose, *_square_touch(pose, -tilts[1]))  # the cone is symmetric
    np.testing.assert_allclose(mirrored, rows[1], rtol=1e-12)
    # the signed-distance row is the paper form's; a wider cone admits the 30° force
    away = _square_touch(pose, 0.0, distance=RADIUS + 1e-3)
    np.testing.assert_allclose(_friction(pose, *away)[2], 1e-3, atol=1e-12)
    np.testing.assert_allclose(_friction(pose, *_square_touch(pose, tilts[1]), mu=0.6), 0.0, atol=1e-15)
    # a force pulling the finger in is far outside the cone: the largest value, π − α past its edge
    np.testing.assert_allclose(_friction(pose, *_square_touch(pose, np.pi))[0], RADIUS * (np.pi - alpha - w / 2),
                               rtol=1e-9)


def test_friction_form_is_finite_at_zero_force():
    pose = jnp.array([0.2, -0.1, 0.4])
    finger, _ = _square_touch(pose, 0.0)
    zero = jnp.zeros(2)
    np.testing.assert_allclose(_friction(pose, finger, zero), 0.0, atol=1e-15)
    grads = jax.jacfwd(lambda x, f, mu: contact_residual(x, finger, f, SQUARE, RADIUS, "friction", mu),
                       (0, 1, 2))(pose, zero, jnp.asarray(MU))
    assert all(np.all(np.isfinite(g)) for g in grads)


def test_contact_form_unknown_raises():
    with pytest.raises(ValueError, match="contact form must be one of"):
        contact_residual(jnp.zeros(3), jnp.array([0.06, 0.0]), jnp.array([1.0, 0.0]), SQUARE, RADIUS, "cone")


def test_friction_motion_moment_uses_the_boundary_point():
    """The friction form's moment is A × F_object about the centroid, the paper's B × F_object."""
    from jaxpush.costs.contact import contact_points
    from jaxpush.costs.motion import object_wrench

    pose = jnp.zeros(3)
    finger = jnp.array([[0.05 + RADIUS, 0.01], [0.0, 0.0]])
    force = jnp.array([[2.0, 1.0], [0.0, 0.0]])  # on the finger; (−2, −1) on the object at A = (0.05, 0.01)
    on = jnp.array([True, False])
    a = contact_points(pose, finger, force, SQUARE, RADIUS, "friction")
    np.testing.assert_allclose(a[0], [0.05, 0.01], atol=1e-15)
    f_on, m_on = object_wrench(pose, finger, force, on, SQUARE.centroid, RADIUS, a)
    np.testing.assert_allclose(f_on, [-2.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(m_on, 0.05 * -1.0 - 0.01 * -2.0, atol=1e-15)  # −0.03 N·m
    b = np.array([0.05 + RADIUS, 0.01]) - RADIUS * np.array([2.0, 1.0]) / np.sqrt(5.0)
    _, m_paper = object_wrench(pose, finger, force, on, SQUARE.centroid, RADIUS)
    np.testing.assert_allclose(m_paper, b[0] * -1.0 - b[1] * -2.0, rtol=1e-12)
    # the motion residual (paper motion form) with that moment, by hand
    c = 0.04
    cur = jnp.array([1e-3, -2e-4, 0.02])
    r = motion_residual(pose, cur, finger, force, on, SQUARE, c, RADIUS, "paper", "friction")
    v_x, v_y = 1e-3, -2e-4  # the centroid is the origin, previous pose zero
    np.testing.assert_allclose(r, [v_x * -0.03 - c**2 * -2.0 * 0.02, v_y * -0.03 - c**2 * -1.0 * 0.02, 0.0],
                               rtol=1e-12, atol=1e-18)


def test_friction_coefficient_gradient_of_the_smoothers_cost():
    """``jax.grad`` of eq. 1 (the smoothers' cost) w.r.t. μ with the friction form: finite,
    nonzero, and equal to central differences."""
    import equinox as eqx
    from jaxpush.costs.factors import total_cost
    from helpers import central_difference, short_log

    shape, log = short_log(num_pushes=1, push_ticks=14, gap_ticks=2)
    meas = log.measurements[:30]
    params = jaxpush.Params.default(shape, contact_form="friction", friction_coefficient=0.05)
    meas = meas.with_contact(params.contact_threshold)
    rng = np.random.default_rng(0)
    poses = jnp.asarray(np.asarray(log.truth[:30]) + rng.normal(0, [1e-3, 1e-3, 0.02], (30, 3)))
    # tilt the forces by 20° so that some lie outside the 3° cone
    forces = rotate(jnp.radians(20.0), meas.finger_force)
    meas = eqx.tree_at(lambda m: m.finger_force, meas, forces)

    def cost(mu):
        return total_cost(poses, meas, shape, params.replace(friction_coefficient=mu), poses[0])

    g = float(jax.jit(jax.grad(cost))(jnp.asarray(0.05)))
    fd = central_difference(jax.jit(cost), 0.05, 1e-6)
    assert np.isfinite(g) and abs(g) > 0
    np.testing.assert_allclose(g, fd, rtol=1e-4)


def test_the_numpy_twin_refuses_the_friction_form():
    from jaxpush.peers.numpy_factors import Weights

    Weights.from_params(jaxpush.Params.default())
    with pytest.raises(ValueError, match="paper contact form only"):
        Weights.from_params(jaxpush.Params.default(contact_form="friction"))
