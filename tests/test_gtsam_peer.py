"""The GTSAM twin (jaxpush.peers) is the same problem as jaxpush's: every factor kind's NumPy
residual against jaxpush's, the Jacobians in GTSAM's coordinates, and the same batch optimum."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.costs.contact import contact_residual
from jaxpush.costs.factors import FACTORS
from jaxpush.costs.motion import motion_residual
from jaxpush.costs.prior import stationary_residual
from jaxpush.peers import gtsam_graph as G
from jaxpush.peers import numpy_factors as N
from jaxpush.solvers.batch import initial_trajectory
from helpers import short_log


def _random_case(rng):
    a = rng.normal(0, [0.02, 0.02, 2.0])
    b = a + rng.normal(0, [0.003, 0.003, 0.05])
    fingers = a[:2] + rng.normal(0, 0.05, (2, 2))
    forces = rng.normal(0, 3, (2, 2))
    return a, b, fingers, forces, rng.random(2) < 0.7


@functools.partial(jax.jit, static_argnames="form")
def _jaxpush_side(shape, a, b, fingers, forces, on, c, form):
    """jaxpush's reference residuals and their jacfwd w.r.t. each pose: contact (finger 0) at
    a, the stationary prior and the motion cost between a and b."""
    def contact(x):
        return contact_residual(x, fingers[0], forces[0], shape, 0.005)

    def motion(p, q):
        return motion_residual(p, q, fingers, forces, on, shape, c, 0.005, form)

    return ((contact(a), jax.jacfwd(contact)(a)),
            (stationary_residual(a, b), *jax.jacfwd(stationary_residual, (0, 1))(a, b)),
            (motion(a, b), *jax.jacfwd(motion, (0, 1))(a, b)))


@pytest.mark.parametrize("shape_name", ["hex", "butter"])
def test_numpy_residuals_and_jacobians_match_jaxpush(shape_name):
    shape = jaxpush.shapes.get(shape_name)
    vertices, centroid, c = np.asarray(shape.vertices), np.asarray(shape.centroid), float(shape.pressure_constant)
    rng = np.random.default_rng(1)
    for _ in range(30):
        a, b, fingers, forces, on = _random_case(rng)
        for form in ("paper", "safe"):
            contact, stationary, motion = _jaxpush_side(shape, a, b, fingers, forces, on, c, form)
            for x, y in zip(contact, N.contact(a, fingers[0], forces[0], vertices, 0.005)):
                np.testing.assert_allclose(y, x, atol=1e-12)
            for x, y in zip(stationary, N.stationary(a, b)):
                np.testing.assert_allclose(y, x, atol=1e-12)
            for x, y in zip(motion, N.motion(a, b, fingers, forces, on, centroid, c, 0.005, form)):
                np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-12 * max(1.0, float(np.abs(x).max())))


def test_every_factor_kind_has_a_twin():
    assert {kind.name for kind in FACTORS} <= set(N.TWINS)
    with pytest.raises(KeyError, match="no factor kind 'tag'"):
        N.twin("tag")


def test_factor_jacobians_are_in_gtsam_local_coordinates():
    """H from a CustomFactor equals the finite difference of its error along Pose2.retract."""
    shape = jaxpush.shapes.get("rect1")
    w = N.Weights.from_params(jaxpush.Params.default(shape))
    a, b = np.array([0.01, -0.02, 0.7]), np.array([0.012, -0.019, 0.73])
    fingers, forces, on = np.array([[0.06, 0.0], [0.0, 0.07]]), np.array([[1.0, 0.2], [0.1, 1.5]]), np.array([True, True])
    factor = G.factor((0, 1), w.sqrt_info["motion"], math.inf, lambda p, q: N.motion(
        p, q, fingers, forces, on, np.asarray(shape.centroid), w.pressure_constant, w.finger_radius, "safe"))
    values = G.values_from([a, b])
    linear = factor.linearize(values)
    A, _ = linear.jacobian()  # whitened [H_a H_b] (3, 6)
    eps = 1e-7
    numeric = np.zeros((3, 6))
    base = factor.unwhitenedError(values)
    for j in range(6):
        xi = np.zeros(3)
        xi[j % 3] = eps
        moved = G.values_from([a, b])
        key = j // 3
        moved.update(key, values.atPose2(key).retract(xi))
        numeric[:, j] = (factor.unwhitenedError(moved) - base) / eps
    np.testing.assert_allclose(A, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())


@pytest.mark.parametrize("form", ["paper", "safe"])
def test_gtsam_batch_lm_reaches_the_jaxpush_optimum(form):
    shape, log = short_log("rect1", seed=3, num_pushes=2, push_ticks=30, gap_ticks=5)  # the size test_estimators compiles
    meas = log.measurements
    params = jaxpush.Params.default(shape, motion_form=form)
    ours = jaxpush.smooth(meas, shape, params)
    init, prior_mean = initial_trajectory(meas, shape, params)
    data = N.LogArrays.from_measurements(meas, shape, params.contact_threshold)
    graph = G.batch_graph(data, N.Weights.from_params(params), np.asarray(prior_mean))
    assert np.any(data.contact) and np.any(data.vision_valid)
    solution = G.batch_lm(graph, G.values_from(init))
    theirs = G.poses_from(solution, len(meas))
    poses = np.asarray(ours.poses)
    # the same cost function: GTSAM's error at our poses is our cost
    assert graph.error(G.values_from(poses)) == pytest.approx(float(ours.cost), rel=1e-10)
    assert graph.error(solution) == pytest.approx(float(ours.cost), rel=1e-6)
    np.testing.assert_allclose(theirs[:, :2], poses[:, :2], atol=1e-6)
    np.testing.assert_allclose((theirs[:, 2] - poses[:, 2] + np.pi) % (2 * np.pi) - np.pi, 0.0, atol=1e-6)
