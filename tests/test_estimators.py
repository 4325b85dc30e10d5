"""Window smoother, batch smoother, EKF and vision baseline against each other and closed forms."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.solvers.pushing_graph import GraphConstants, build_chain, prepare
from jaxpush.solvers.window import window_step_from_leaves
from helpers import linear_gaussian_log, short_log


@pytest.fixture(scope="module")
def pushing():
    shape, log = short_log(num_pushes=2, push_ticks=30, gap_ticks=5)
    params = jaxpush.Params.default(shape, motion_form="safe")
    return shape, log, params


def test_window_longer_than_log_equals_batch(pushing):
    shape, log, params = pushing
    meas = log.measurements[:50]  # 50 ticks: the batch solve's compile is the dense-inverse test's (T = 50)
    pose0 = log.measurements.vision_pose[0]
    est = jaxpush.WindowEstimator(shape, params, size=64, iterations=12)
    state = est.init(pose0)
    for t in range(len(meas)):
        state, pose = est.step(state, meas[t])
    batch = jaxpush.smooth(meas, shape, params, init=pose0)
    np.testing.assert_allclose(state.poses[-len(meas):], batch.poses, atol=1e-7)
    np.testing.assert_allclose(pose, batch.poses[-1], atol=1e-7)


@pytest.fixture(scope="module")
def linear():
    return linear_gaussian_log(T=40)


def test_marginalisation_is_exact_on_a_linear_gaussian_chain(linear):
    from jaxpush.solvers.batch import smooth_with_covariance

    meas, params = linear
    shape = jaxpush.shapes.get("rect1")
    pose0 = jnp.array([0.0, 0.0, 0.0])
    est = jaxpush.WindowEstimator(shape, params, size=8, iterations=3)
    online = np.asarray(est.run(meas, pose0))
    T = len(meas)  # the whole log (the batch solve and its marginals are the EKF covariance test's, T = 40)
    state = est.init(pose0)
    for t in range(T):
        state, _ = est.step(state, meas[t])
    # long after the window filled, and after the vision outage (ticks 13..19): the newest
    # pose equals the last pose of the batch solution over everything so far ...
    batch, marginals = smooth_with_covariance(meas[:T], shape, params, init=pose0)
    np.testing.assert_allclose(online[T - 1], batch.poses[-1], atol=1e-10)
    np.testing.assert_allclose(state.newest_pose, batch.poses[-1], atol=1e-10)
    # ... and its covariance the batch marginal at the last pose (the diagonal block of the
    # inverse Gauss-Newton matrix; smooth_with_covariance is checked against the dense
    # inverse in test_batch_covariances_are_the_dense_gauss_newton_inverse)
    np.testing.assert_allclose(state.newest_covariance, marginals[-1], rtol=1e-8, atol=1e-18)


def test_window_of_one_equals_ekf_on_linear_gaussian_chain(linear):
    meas, params = linear
    shape = jaxpush.shapes.get("rect1")
    pose0 = jnp.zeros(3)
    window = jaxpush.WindowEstimator(shape, params, size=1, iterations=3).run(meas, pose0)
    filtered = jaxpush.ekf(meas, shape, params, pose0=pose0)
    np.testing.assert_allclose(window, filtered, atol=1e-10)


def test_step_compiles_once(pushing):
    shape, log, params = pushing
    est = jaxpush.WindowEstimator(shape, params, size=16, iterations=2)
    state = est.init(log.measurements.vision_pose[0])
    state, _ = est.step(state, log.measurements[0])
    before = window_step_from_leaves._cache_size()
    for t in range(1, 40):
        state, pose = est.step(state, log.measurements[t])
    assert window_step_from_leaves._cache_size() == before
    assert np.all(np.isfinite(np.asarray(pose)))


def test_finger_count_comes_from_the_first_tick_and_is_then_fixed(pushing):
    shape, log, params = pushing
    est = jaxpush.WindowEstimator(shape, params, size=16)
    state = est.init(log.measurements.vision_pose[0])
    assert state.num_fingers is None
    state, _ = est.step(state, log.measurements[0])
    assert state.num_fingers == 2
    one_finger = jax.tree.map(lambda a: a[:1] if a.ndim >= 1 and a.shape[0] == 2 else a, log.measurements[1])
    assert one_finger.finger_pos.shape == (1, 2)
    with pytest.raises(ValueError, match="holds 2 finger"):
        est.step(state, one_finger)
    with pytest.raises(ValueError, match="holds 1 finger"):
        est.step(est.init(jnp.zeros(3), num_fingers=1), log.measurements[0])
    with pytest.raises(ValueError, match="one tick"):
        est.step(state, log.measurements[:2])
    with pytest.raises(ValueError, match="pose0"):
        est.init(jnp.zeros(2))


def test_window_started_without_a_pose_waits_for_the_first_tag(pushing):
    """``init()`` (no pose0): ticks before the first tag are not taken in, the state says it has
    not started, and from the first tag on the estimates are those of a window started there."""
    shape, log, params = pushing
    meas = log.measurements  # the whole log: run() shares its compile with the tests below
    k0 = 6
    blind = eqx.tree_at(lambda m: m.vision_valid, meas, meas.vision_valid.at[:k0].set(False))
    k0 = int(np.argmax(np.asarray(blind.vision_valid)))
    est = jaxpush.WindowEstimator(shape, params, size=16)
    state, live = est.init(), []
    for t in range(len(meas)):
        state, pose = est.step(state, blind[t])
        assert bool(state.started) == (t >= k0) and int(state.count) == max(0, t - k0 + 1)
        live.append(np.asarray(pose))
    assert np.all(np.array(live[:k0]) == 0.0)  # the placeholder until the first tag
    state, reference = est.init(blind.vision_pose[k0]), []
    for t in range(k0, len(meas)):
        state, pose = est.step(state, blind[t])
        reference.append(np.asarray(pose))
    np.testing.assert_allclose(np.array(live[k0:]), np.array(reference), atol=1e-12)
    # run() without pose0 starts at the log's first valid tag pose
    np.testing.assert_array_equal(est.run(blind), est.run(blind, blind.vision_pose[k0]))


def test_estimators_beat_vision_on_pushing_log(pushing):
    shape, log, params = pushing
    meas = log.measurements
    pose0 = meas.vision_pose[0]
    vision = jaxpush.metrics.rmse(jaxpush.vision_baseline(meas), log.truth)
    window = jaxpush.metrics.rmse(jaxpush.WindowEstimator(shape, params, size=16).run(meas, pose0), log.truth)
    batch = jaxpush.metrics.rmse(jaxpush.smooth(meas, shape, params).poses, log.truth)
    ekf = jaxpush.metrics.rmse(jaxpush.ekf(meas, shape, params), log.truth)
    for name, err in [("window", window), ("batch", batch), ("ekf", ekf)]:
        assert err.trans_rmse_mm < 0.8 * vision.trans_rmse_mm, (name, err, vision)


def test_vision_baseline_holds_last_tag():
    valid = np.array([False, True, False, False, True, False])
    poses = np.arange(18, dtype=float).reshape(6, 3)
    meas = jaxpush.Measurements(poses, valid, np.zeros((6, 1, 2)), np.zeros((6, 1, 2)))
    out = np.asarray(jaxpush.vision_baseline(meas))
    np.testing.assert_array_equal(out[:, 0], [3, 3, 3, 3, 12, 12])
    with pytest.raises(ValueError, match="no valid tag"):
        jaxpush.vision_baseline(jaxpush.Measurements(poses, np.zeros(6, bool), np.zeros((6, 1, 2)), np.zeros((6, 1, 2))))


def test_rmse_closed_form_and_wrapping():
    truth = np.zeros((4, 3))
    est = np.array([[3e-3, 4e-3, np.radians(359.0)], [0, 0, np.radians(1.0)], [0, 0, 0], [0, 0, 0]])
    err = jaxpush.metrics.rmse(est, truth)
    np.testing.assert_allclose(err.trans_rmse_mm, np.sqrt(25 / 4))
    np.testing.assert_allclose(err.rot_rmse_deg, np.sqrt(2 / 4))
    np.testing.assert_allclose(err.trans_std_mm, np.std([5, 0, 0, 0]))
    with pytest.raises(ValueError):
        jaxpush.metrics.rmse(np.full((4, 3), np.nan), truth)


def test_contact_gate_ignores_force_on_a_finger_far_from_the_object(pushing):
    """A burst of false contact on a finger 200 mm from the object leaves the smoother's
    estimate exactly unchanged with the default 30 mm gate, and drags it without the gate."""
    shape, log, params = pushing
    meas = log.measurements
    idle = np.linalg.norm(np.asarray(meas.finger_force)[:, 1], axis=-1) < float(params.contact_threshold)
    start = int(np.argmax(np.convolve(idle, np.ones(15), "valid") == 15))  # 15 idle ticks of finger 1
    burst = slice(start, start + 15)
    far = np.asarray(log.truth[burst, :2]) + np.array([0.2, 0.0])
    finger_pos = np.asarray(meas.finger_pos).copy()
    finger_force = np.asarray(meas.finger_force).copy()
    assert not np.any(np.linalg.norm(finger_force[burst, 1], axis=-1) >= float(params.contact_threshold))
    finger_pos[burst, 1], finger_force[burst, 1] = far, np.array([0.0, 3.0])
    noisy = jaxpush.Measurements(meas.vision_pose, meas.vision_valid, finger_pos, finger_force)
    clean = np.asarray(jaxpush.smooth(meas, shape, params).poses)
    gated = np.asarray(jaxpush.smooth(noisy, shape, params).poses)
    np.testing.assert_allclose(gated, clean, atol=1e-9)
    ungated = np.asarray(jaxpush.smooth(noisy, shape, params.replace(contact_gate=jnp.inf)).poses)
    assert np.abs(ungated[burst, :2] - clean[burst, :2]).max() > 0.02  # dragged by more than 20 mm


def test_ekf_covariance_is_the_batch_marginal_of_the_newest_pose_on_a_linear_gaussian_chain(linear):
    """Linear-Gaussian: the Kalman filter's posterior at tick t is the batch smoother's
    marginal of pose t over ticks 0..t (before, during and after the vision outage)."""
    from jaxpush.solvers.batch import smooth_with_covariance
    from jaxpush.solvers.ekf import ekf_with_covariance

    meas, params = linear
    shape = jaxpush.shapes.get("rect1")
    pose0 = jnp.zeros(3)
    means, covariances = ekf_with_covariance(meas, shape, params, pose0=pose0)
    np.testing.assert_array_equal(means, jaxpush.ekf(meas, shape, params, pose0=pose0))
    for t in (0, 9, 17, 39):  # the outage is ticks 13..19
        result, marginals = smooth_with_covariance(meas[:t + 1], shape, params, init=pose0)
        assert bool(result.converged)
        np.testing.assert_allclose(covariances[t], marginals[-1], rtol=1e-8, atol=1e-18)
    # the outage shows: the angle's variance grows while no tag comes, and shrinks after
    var = np.asarray(covariances)[:, 2, 2]
    assert np.all(np.diff(var[14:20]) > 0) and var[21] < var[19]


def test_batch_covariances_are_the_dense_gauss_newton_inverse(pushing):
    """On a pushing log (contact and motion factors, quadratic losses): the marginals are the
    diagonal blocks of (JᵀJ)⁻¹, J the autodiff Jacobian of every whitened residual stacked
    (not the solver's closed-form Jacobians, nor its block-tridiagonal algebra)."""
    from jaxpush.solvers.batch import smooth_with_covariance
    from jaxpush.solvers.pushing_graph import binary_residuals, unary_residuals

    shape, log, params = pushing
    params = params.replace(vision=jaxpush.NoiseModel(params.vision.sqrt_info, name="vision"))  # no Huber
    T = 50
    meas = log.measurements[10:10 + T]
    result, marginals = smooth_with_covariance(meas, shape, params)
    assert bool(result.converged)
    pose0 = jaxpush.vision_baseline(meas).poses[0]
    chain = build_chain(prepare(meas, params)[0], jnp.ones(T), jnp.arange(T) == 0, result.poses,
                        GraphConstants(params, shape, pose0, params.initial.sqrt_info))

    def residuals(flat):
        x = flat.reshape(T, 3)
        unary = jax.vmap(lambda p, d: unary_residuals(p, d, chain.shared)[0])(x, chain.unary_data)
        links = jax.vmap(lambda a, b, d: binary_residuals(a, b, d, chain.shared)[0])(x[:-1], x[1:], chain.binary_data)
        prior = params.initial.sqrt_info @ (x[0] - pose0)
        return jnp.concatenate([unary.ravel(), links.ravel(), prior])

    J = np.asarray(jax.jit(jax.jacfwd(residuals))(result.poses.ravel()))  # one compile, not op by op
    dense = np.linalg.inv(J.T @ J)
    blocks = np.stack([dense[3 * k:3 * k + 3, 3 * k:3 * k + 3] for k in range(T)])
    np.testing.assert_allclose(marginals, blocks, rtol=1e-6, atol=1e-16)
    assert np.all(np.linalg.eigvalsh(np.asarray(marginals)) > 0)


def test_the_camera_correction_undoes_a_camera_transform(pushing):
    """Tags seen through a camera off by a rigid transform E, with camera_correction = E⁻¹:
    every estimator gives what it gives on the original tags."""
    from jaxpush.geometry import compose

    shape, log, params = pushing
    meas = log.measurements  # the whole log: the estimators' compiles are those of the tests above
    E = jnp.array([0.012, -0.007, 0.05])
    E_inverse = jnp.concatenate([-jaxpush.geometry.unrotate(E[2], E[:2]), -E[2:]])
    seen = eqx.tree_at(lambda m: m.vision_pose, meas, compose(E, meas.vision_pose))
    corrected = params.replace(camera_correction=E_inverse)
    assert np.abs(np.asarray(seen.vision_pose - meas.vision_pose)).max() > 5e-3
    np.testing.assert_allclose(jaxpush.smooth(seen, shape, corrected).poses, jaxpush.smooth(meas, shape, params).poses,
                               atol=1e-9)
    np.testing.assert_allclose(jaxpush.ekf(seen, shape, corrected), jaxpush.ekf(meas, shape, params), atol=1e-9)
    est, corrected_est = (jaxpush.WindowEstimator(shape, p, size=16) for p in (params, corrected))
    # the window runs 2 LM iterations per tick, not to convergence, so the corrected tags'
    # rounding can show: on some CPUs one tick differs by 7e-7 and the next ticks agree to
    # 1e-9 again. The camera moves the tags by more than 5e-3
    np.testing.assert_allclose(corrected_est.run(seen), est.run(meas), atol=1e-5)
    np.testing.assert_allclose(jaxpush.vision_baseline(seen, E_inverse), jaxpush.vision_baseline(meas), atol=1e-12)
