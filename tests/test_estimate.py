"""jaxpush.estimate: one entry point, one result type, the same numbers as each estimator's own function."""

import jax
import numpy as np
import pytest

import jaxpush
from helpers import short_log
from jaxpush.solvers.batch import smooth_with_covariance
from jaxpush.solvers.ekf import ekf_with_covariance
from jaxpush.solvers.health import STATUSES

SIZE = 12  # a small window: one compile, and a log longer than the window


@pytest.fixture(scope="module")
def log():
    shape, log = short_log(num_pushes=1, push_ticks=20, gap_ticks=4)
    return shape, log.measurements, jaxpush.Params.default(shape)


def test_window_solution_equals_the_window_estimator(log):
    shape, meas, params = log
    est = jaxpush.WindowEstimator(shape, params, size=SIZE)
    poses, health, covariances = est.run_with_covariance(meas)
    solution = jaxpush.estimate(meas, shape, params, "window", covariance=True, size=SIZE)
    assert isinstance(solution, jaxpush.Solution) and solution.estimator == "window"
    np.testing.assert_array_equal(solution.poses, poses)
    np.testing.assert_array_equal(solution.covariances, covariances)
    np.testing.assert_array_equal(solution.health.fresh, health.fresh)
    np.testing.assert_array_equal(np.asarray(solution), np.asarray(poses))  # np.asarray gives the poses
    kinds, counts = np.unique(np.asarray(health.status), return_counts=True)
    expected = ", ".join(f"{STATUSES[k]}: {n}" for k, n in zip(kinds, counts)) if len(kinds) > 1 else STATUSES[kinds[0]]
    assert bool(solution.converged) and solution.status == expected
    plain = jaxpush.estimate(meas, shape, params, size=SIZE)  # the window is the default, no covariance
    np.testing.assert_array_equal(plain.poses, est.run(meas))
    assert plain.covariances is None


def test_batch_ekf_and_vision_solutions_equal_their_functions(log):
    shape, meas, params = log
    result, covariances = smooth_with_covariance(meas, shape, params)
    batch = jaxpush.estimate(meas, shape, params, "batch", covariance=True)
    np.testing.assert_array_equal(batch.poses, result.poses)
    np.testing.assert_array_equal(batch.covariances, covariances)
    assert batch.status == result.status == "converged" and int(batch.iterations) == int(result.iterations)
    assert isinstance(jaxpush.smooth(meas, shape, params), jaxpush.Solution)

    poses, posterior = ekf_with_covariance(meas, shape, params)
    ekf = jaxpush.estimate(meas, shape, params, "ekf", covariance=True)
    np.testing.assert_array_equal(ekf.poses, poses)
    np.testing.assert_array_equal(ekf.covariances, posterior)
    assert ekf.status == "ok" and ekf.health is None

    vision = jaxpush.estimate(meas, shape, params, "vision")
    np.testing.assert_array_equal(vision.poses, jaxpush.vision_baseline(meas))
    shifted = jaxpush.estimate(meas, shape, params, "vision", camera_correction=np.array([0.01, 0.0, 0.0]))
    np.testing.assert_allclose(np.asarray(shifted.poses)[:, 0] - np.asarray(vision.poses)[:, 0], 0.01, atol=1e-12)


def test_unknown_estimator_and_options_say_what_is_taken(log):
    shape, meas, params = log
    with pytest.raises(ValueError, match="unknown estimator 'ukf'; estimators are window, batch, ekf, vision"):
        jaxpush.estimate(meas, shape, params, "ukf")
    with pytest.raises(ValueError, match="the batch estimator takes init, max_iterations, throw; got size"):
        jaxpush.estimate(meas, shape, params, "batch", size=10)
    with pytest.raises(ValueError, match="vision baseline has no covariance"):
        jaxpush.estimate(meas, shape, params, "vision", covariance=True)


def test_a_solution_is_a_pytree_through_jit_and_vmap(log):
    shape, meas, params = log
    stacked = jax.tree.map(lambda a: np.stack([a, a]), meas)
    solutions = jax.jit(jax.vmap(lambda m: jaxpush.estimate(m, shape, params, "ekf")))(stacked)
    assert solutions.estimator == "ekf" and solutions.poses.shape == (2, len(meas), 3)
    np.testing.assert_allclose(solutions.poses[1], jaxpush.ekf(meas, shape, params), rtol=0, atol=1e-12)
