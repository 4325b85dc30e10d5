"""The bordered (camera-offset) solve and chain against dense linear algebra."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush.solvers import blocktri
from jaxpush.solvers.bordered import solve_bordered


def _random_system(N, seed):
    """A random symmetric positive definite bordered system: D, B, E, C and the dense matrix."""
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(4 * N, 3 * N + 3))  # rows touch poses k, k+1 and c only
    mask = np.zeros_like(J)
    for r in range(4 * N):
        k = min(r // 4, N - 2)
        mask[r, 3 * k:3 * k + 6] = 1.0
        mask[r, 3 * N:] = 1.0 if r % 2 == 0 else 0.0
    J = J * mask
    H = J.T @ J + 0.1 * np.eye(3 * N + 3)
    D = np.stack([H[3 * k:3 * k + 3, 3 * k:3 * k + 3] for k in range(N)])
    B = np.stack([H[3 * k:3 * k + 3, 3 * k + 3:3 * k + 6] for k in range(N - 1)])
    E = np.stack([H[3 * k:3 * k + 3, 3 * N:] for k in range(N)])
    return D, B, E, H[3 * N:, 3 * N:], H


@pytest.mark.parametrize("N", [2, 7, 50])
def test_the_bordered_solve_equals_the_dense_solve(N):
    D, B, E, C, H = _random_system(N, N)
    rhs = np.random.default_rng(1).normal(size=3 * N + 3)
    x, c, S = solve_bordered(jnp.asarray(D), jnp.asarray(B), jnp.asarray(E), jnp.asarray(C),
                             jnp.asarray(rhs[:3 * N].reshape(N, 3)), jnp.asarray(rhs[3 * N:]))
    dense = np.linalg.solve(H, rhs)
    np.testing.assert_allclose(np.asarray(x).ravel(), dense[:3 * N], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(c), dense[3 * N:], rtol=1e-9, atol=1e-12)
    # S⁻¹ is c's block of the dense inverse
    np.testing.assert_allclose(np.linalg.inv(np.asarray(S)), np.linalg.inv(H)[3 * N:, 3 * N:], rtol=1e-9)


def test_the_bordered_solve_with_no_border_is_the_chain_solve():
    D, B, E, C, H = _random_system(9, 3)
    g = np.random.default_rng(2).normal(size=(9, 3))
    x, c, _ = solve_bordered(jnp.asarray(D), jnp.asarray(B), jnp.zeros((9, 3, 3)), jnp.eye(3), jnp.asarray(g),
                             jnp.zeros(3))
    np.testing.assert_allclose(np.asarray(x), np.asarray(blocktri.solve(jnp.asarray(D), jnp.asarray(B), jnp.asarray(g))),
                               rtol=1e-12)
    assert np.all(np.asarray(c) == 0.0)


# ---------------------------------------------------------------- the batch smoother with the offset
import jaxpush  # noqa: E402
from helpers import short_log  # noqa: E402
from jaxpush.costs.factors import total_cost  # noqa: E402
from jaxpush.geometry import compose  # noqa: E402

MM, DEG = 1e-3, np.pi / 180
CAMERA = np.array([8 * MM, -5 * MM, 0.4 * DEG])  # the camera sees a tag at pose p at CAMERA ∘ p
OFFSET_PRIOR = jaxpush.NoiseModel.from_sigmas([20 * MM, 20 * MM, 2 * DEG])


def _inverse(E):
    c, s = np.cos(E[2]), np.sin(E[2])
    return np.array([-(c * E[0] + s * E[1]), s * E[0] - c * E[1], -E[2]])


@pytest.fixture(scope="module")
def offset_log():
    """A two-push rect1 log whose tags are the truth seen through CAMERA with white noise
    (2 mm, 1°; no other bias), its truth, and the parameters with the offset on; the batch
    smoother's solution with and without it."""
    shape, log = short_log(num_pushes=2, push_ticks=60, gap_ticks=10)
    m = log.measurements
    noise = np.random.default_rng(7).normal(0.0, [2 * MM, 2 * MM, 1 * DEG], np.shape(log.truth))
    tags = np.asarray(compose(jnp.asarray(CAMERA), jnp.asarray(log.truth))) + noise
    seen = np.where(np.asarray(m.vision_valid)[:, None], tags, 0.0)
    meas = jaxpush.Measurements(seen, m.vision_valid, m.finger_pos, m.finger_force, m.contact)
    params = jaxpush.Params.default(shape)
    on = params.replace(camera_offset_prior=OFFSET_PRIOR)
    return shape, meas, np.asarray(log.truth), params, on, jaxpush.smooth(meas, shape, on), jaxpush.smooth(meas, shape, params)


def test_the_offset_off_gives_no_offset_fields(offset_log):
    *_, without = offset_log
    assert without.camera_offset is None and without.camera_offset_covariance is None


def test_the_batch_smoother_with_the_offset_reaches_the_joint_minimum(offset_log):
    """The reference cost (jaxpush.costs.total_cost on the tags seen through the offset, plus
    the offset's prior) has no gradient left at the solution, in the poses or the offset:
    under 1e-6 of its size at the plain smoother's solution with no offset."""
    shape, meas, _, params, on, result, without = offset_log
    assert result.status == "converged"
    meas = meas.with_contact(params.contact_threshold)
    pose0 = result.poses[0]
    R = OFFSET_PRIOR.sqrt_info

    def objective(poses, delta):
        tags = jnp.where(meas.vision_valid[:, None], compose(delta, meas.vision_pose), 0.0)
        seen = jaxpush.Measurements(tags, meas.vision_valid, meas.finger_pos, meas.finger_force, meas.contact)
        return total_cost(poses, seen, shape, params, pose0) + 0.5 * jnp.sum((R @ delta) ** 2)

    grad = jax.grad(objective, argnums=(0, 1))
    at_solution = grad(result.poses, jnp.asarray(result.camera_offset))  # camera_correction is zero: δ = offset
    at_start = grad(without.poses, jnp.zeros(3))
    for g, g0 in zip(at_solution, at_start):
        assert float(jnp.max(jnp.abs(g))) < 1e-6 * float(jnp.max(jnp.abs(g0)))


def test_the_batch_smoother_recovers_the_camera_offset(offset_log):
    """The learnt offset undoes CAMERA (its inverse): in translation to within a third of its
    size, in all three within its reported covariance; the poses come closer to the truth
    than without it, and the covariance is below the prior's."""
    shape, meas, truth, params, on, result, without = offset_log
    error = np.asarray(result.camera_offset) - _inverse(CAMERA)
    assert np.linalg.norm(error[:2]) < np.linalg.norm(CAMERA[:2]) / 3
    # the error is consistent with the reported covariance: its NEES is below the 99.9 %
    # point of a chi-square with 3 degrees of freedom (two short pushes leave the rotation
    # to within about 0.6°, more than CAMERA's 0.4°)
    covariance = np.asarray(result.camera_offset_covariance)
    assert float(error @ np.linalg.solve(covariance, error)) < 16.27

    def rmse(poses):
        return float(np.sqrt(np.mean(np.sum((np.asarray(poses)[:, :2] - truth[:, :2]) ** 2, 1))))

    assert rmse(result.poses) < 0.5 * rmse(without.poses)
    assert np.all(np.linalg.eigvalsh(covariance) > 0) and np.all(np.diag(covariance) < OFFSET_PRIOR.covariance.diagonal())


def test_without_contact_the_log_holds_no_information_on_the_offset(offset_log):
    """Tags alone see the object through the camera: the offset's translation is not
    observable, the log's information on it is zero and it stays at the prior's mean (the
    camera correction). Its rotation gets only the little that the stationary prior's
    anisotropy (σ_y = 1.12 σ_x in the world frame) tells about the direction of motion."""
    shape, meas, _, params, on, *_ = offset_log
    blind = jaxpush.Measurements(meas.vision_pose, meas.vision_valid, meas.finger_pos,
                                 jnp.zeros_like(meas.finger_force), np.zeros(np.shape(meas.finger_force)[:-1], bool))
    correction = np.array([1 * MM, 2 * MM, 0.1 * DEG])
    result = jaxpush.smooth(blind, shape, on.replace(camera_correction=correction))
    information, prior = np.asarray(result.camera_offset_information), np.asarray(OFFSET_PRIOR.information)
    assert np.max(np.abs(information[:2])) < 1e-6 * prior[0, 0]
    assert 0.0 <= information[2, 2] < 0.05 * prior[2, 2]
    # the correction's translation turns with the offset's small rotation only (under 1 µm)
    np.testing.assert_allclose(np.asarray(result.camera_offset)[:2], correction[:2], atol=1e-6)


# ---------------------------------------------------------------- the window smoother with the offset
from jaxpush.solvers.bordered import last_covariance, observable_projector  # noqa: E402
from jaxpush.solvers.offset_prior import marginalise_oldest_with_offset, start_prior  # noqa: E402
from jaxpush.solvers.window import WindowEstimator, insert_tag, TAG_PLACED  # noqa: E402


def test_the_last_covariance_of_the_bordered_system_is_the_dense_inverses_block():
    D, B, E, C, H = _random_system(8, 5)
    covariance, S = last_covariance(jnp.asarray(D), jnp.asarray(B), jnp.asarray(E), jnp.asarray(C))
    inverse = np.linalg.inv(H)
    np.testing.assert_allclose(np.asarray(covariance), inverse[21:24, 21:24], rtol=1e-9)
    np.testing.assert_allclose(np.linalg.inv(np.asarray(S)), inverse[24:, 24:], rtol=1e-9)


def test_the_observability_projector_keeps_observed_directions_and_drops_the_others():
    """Data information of 4, 0.1 and 2 times the prior's along three directions (in the
    prior's whitened coordinates, a non-diagonal prior): a step along the two observed ones
    passes unchanged, along the weakly observed one (0.1 < 0.25) it is removed."""
    rng = np.random.default_rng(3)
    L = np.linalg.cholesky(np.array([[3.0, 0.4, 0.1], [0.4, 2.0, -0.3], [0.1, -0.3, 1.5]]))
    V = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    data = L @ V @ np.diag([4.0, 0.1, 2.0]) @ V.T @ L.T
    P = np.asarray(observable_projector(jnp.asarray(L @ L.T + data), jnp.asarray(L.T), 0.25))
    directions = np.linalg.solve(L.T, V)  # c = L⁻ᵀ v: the three directions in c's coordinates
    np.testing.assert_allclose(P @ directions[:, 0], directions[:, 0], atol=1e-12)
    np.testing.assert_allclose(P @ directions[:, 2], directions[:, 2], atol=1e-12)
    np.testing.assert_allclose(P @ directions[:, 1], 0.0, atol=1e-12)


def test_marginalising_the_oldest_pose_with_the_offset_equals_the_dense_schur_complement():
    """A random quadratic in (x0, x1, c): unary rows on (x0, c), link rows on (x0, x1) and a
    joint prior on (x0, c). The prior that replaces x0 has the dense Schur complement of x0
    as its information and the joint minimiser's (x1, c) as its mean."""
    rng = np.random.default_rng(11)
    Ju, Jl = rng.normal(size=(5, 6)), rng.normal(size=(4, 6))  # columns (x0, c) and (x0, x1)
    bu, bl = rng.normal(size=5), rng.normal(size=4)
    R, mu = np.triu(rng.normal(size=(6, 6))) + 3 * np.eye(6), 0.1 * rng.normal(size=6)
    x0, x1, c = 0.1 * rng.normal(size=3), 0.1 * rng.normal(size=3), 0.1 * rng.normal(size=3)
    ru, rl = Ju @ np.r_[x0, c] - bu, Jl @ np.r_[x0, x1] - bl  # residuals at the current estimate
    A0, Ac, La, Lb = Ju[:, :3], Ju[:, 3:], Jl[:, :3], Jl[:, 3:]
    mean, sqrt_info = marginalise_oldest_with_offset(
        (A0.T @ A0, A0.T @ ru), (A0.T @ Ac, Ac.T @ Ac, Ac.T @ ru), (La.T @ La, La.T @ Lb, Lb.T @ Lb, La.T @ rl, Lb.T @ rl),
        (jnp.asarray(mu), jnp.asarray(R)), jnp.asarray(x0), jnp.asarray(x1), jnp.asarray(c), jnp.asarray(True))
    # the dense problem in v = (x0, x1, c): rows of the unary, the link and the prior
    J = np.zeros((15, 9))
    J[:5, 0:3], J[:5, 6:9] = A0, Ac
    J[5:9, 0:3], J[5:9, 3:6] = La, Lb
    J[9:, 0:3], J[9:, 6:9] = R[:, :3], R[:, 3:]
    b = np.r_[bu, bl, R @ mu]
    H = J.T @ J
    schur = H[3:, 3:] - H[3:, :3] @ np.linalg.solve(H[:3, :3], H[:3, 3:])
    np.testing.assert_allclose(np.asarray(sqrt_info.T @ sqrt_info), schur, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(mean), np.linalg.lstsq(J, b, rcond=None)[0][3:], rtol=1e-9, atol=1e-12)


def test_a_window_that_starts_at_a_tag_moves_its_start_pose_with_the_offset():
    """The start prior from a tag z: its residual is zero at (c∘z, c) for any small c (to
    first order), so the offset does not fight the start pose."""
    z = jnp.array([0.3, -0.2, 0.4])
    mean, R = start_prior(z, 100.0 * jnp.eye(3), jnp.zeros(3), 10.0 * jnp.eye(3), True)
    c = jnp.array([1 * MM, -2 * MM, 0.2 * DEG])
    residual = R @ (jnp.concatenate([compose(c, z), c]) - mean)
    assert float(jnp.max(jnp.abs(residual[:3]))) < 1e-3 * float(jnp.max(jnp.abs(R[:3, :3] @ (compose(c, z) - z))))


@pytest.fixture(scope="module")
def offset_window(offset_log):
    """The window (30 slots, 2 iterations) over the offset log with the offset on: stepped
    tick by tick from the true first pose (the final state) and run from the first tag."""
    shape, meas, truth, params, on, *_ = offset_log
    estimator = WindowEstimator(shape, on, size=30, iterations=2)
    state = estimator.init(truth[0], num_fingers=meas.num_fingers)
    for k in range(truth.shape[0]):
        state, _ = estimator.step(state, meas[k])
    return estimator, state, estimator.run(meas)


def test_the_window_learns_the_camera_offset_as_the_batch_smoother_does(offset_log, offset_window):
    """Stepped over the log, the window's offset ends within 0.05 mm / 0.01° of the batch
    smoother's (the same data: the window's marginalisation keeps what the poses that left
    told), within its reported covariance of the truth, and its poses are closer to the
    truth than the window's without the offset (over the whole run, the first ticks before
    the offset is learnt included)."""
    shape, meas, truth, params, on, batch, _ = offset_log
    estimator, state, run = offset_window
    offset = np.asarray(state.camera_offset)
    np.testing.assert_allclose(offset, np.asarray(batch.camera_offset), atol=0.05 * MM)
    error = offset - _inverse(CAMERA)
    covariance = np.asarray(state.camera_offset_covariance)
    assert float(error @ np.linalg.solve(covariance, error)) < 16.27
    assert np.all(np.linalg.eigvalsh(covariance) > 0)
    without = WindowEstimator(shape, params, size=30, iterations=2).run(meas)

    def rmse(poses):
        return float(np.sqrt(np.mean(np.sum((np.asarray(poses)[:, :2] - truth[:, :2]) ** 2, 1))))

    assert rmse(run.poses) < 0.6 * rmse(without.poses)
    assert bool(np.all(np.asarray(run.health.status) == 0))


def test_the_offset_windows_newest_covariance_is_wider_than_with_the_offset_known(offset_window):
    """The newest pose's covariance adds the offset's uncertainty (A⁻¹ + A⁻¹E S⁻¹EᵀA⁻¹): it
    exceeds the chain's own marginal by a positive semi-definite matrix."""
    _, state, _ = offset_window
    D, B, _, _, g, _ = state.bordered_terms.system()
    chain_only = np.asarray(blocktri.solve_with_last_covariance(D, B, g)[1])
    extra = np.asarray(state.newest_covariance) - chain_only
    assert np.min(np.linalg.eigvalsh(0.5 * (extra + extra.T))) > -1e-15
    assert np.max(np.linalg.eigvalsh(extra)) > 0.0


def test_without_contact_the_window_holds_the_offset_at_its_prior(offset_log):
    """No contact: no direction of the offset is observed (the data's information below the
    guard's quarter of the prior's), so the guard holds it exactly at the camera correction
    on every tick, while the poses follow the tags. The window starts at the first tag
    (``init()`` with no pose): a start pose given in the robot's frame would itself tell the
    offset, to its prior's σ."""
    shape, meas, truth, params, on, *_ = offset_log
    blind = jaxpush.Measurements(meas.vision_pose, meas.vision_valid, meas.finger_pos,
                                 jnp.zeros_like(meas.finger_force), np.zeros(np.shape(meas.finger_force)[:-1], bool))
    correction = np.array([1 * MM, 2 * MM, 0.1 * DEG])
    estimator = WindowEstimator(shape, on.replace(camera_correction=correction), size=30, iterations=2)
    state = estimator.init(num_fingers=meas.num_fingers)
    for k in range(60):
        state, pose = estimator.step(state, blind[k])
        np.testing.assert_array_equal(np.asarray(state.camera_offset), correction)
    assert bool(state.health.fresh)
    information = np.asarray(state.camera_offset_information)
    assert np.max(np.linalg.eigvalsh(information)) < 0.25 * float(OFFSET_PRIOR.information[2, 2])


def test_a_restarted_window_keeps_its_offset_and_a_late_tag_keeps_it_too(offset_log, offset_window):
    """restart() empties the window but keeps the offset learnt so far (with the information
    the marginalised poses gave); insert_tag places a late frame without touching it."""
    shape, meas, truth, params, on, *_ = offset_log
    estimator, state, _ = offset_window
    k = int(np.flatnonzero(np.asarray(meas.vision_valid))[-2])  # the last tag frame but one
    placed, outcome = insert_tag(on, shape, state, truth.shape[0] - 1 - k, meas.vision_pose[k], estimator.recovery)
    assert int(outcome) == TAG_PLACED
    np.testing.assert_array_equal(np.asarray(placed.camera_offset), np.asarray(state.camera_offset))
    restarted = estimator.restart(state)
    assert not bool(restarted.started)
    np.testing.assert_array_equal(np.asarray(restarted.camera_offset), np.asarray(state.camera_offset))
    sigmas = np.sqrt(np.diag(np.asarray(restarted.camera_offset_covariance)))
    assert np.all(sigmas < np.sqrt(np.diag(np.asarray(OFFSET_PRIOR.covariance))))


def test_a_state_and_params_that_disagree_on_the_offset_are_refused(offset_log):
    shape, meas, truth, params, on, *_ = offset_log
    with pytest.raises(ValueError, match="EKF does not learn the camera offset"):
        jaxpush.ekf(meas, shape, on)
    with pytest.raises(ValueError, match="camera offset"):
        WindowEstimator(shape, on).step(WindowEstimator(shape, params).init(truth[0]), meas[0])
    with pytest.raises(ValueError, match="does not carry the camera offset"):
        _ = WindowEstimator(shape, params).init(truth[0]).camera_offset


def test_the_tag_factors_alone_carry_the_offset(offset_log):
    """BorderedChain.border_factors = TAG_FACTORS (the offset's blocks from the vision rows
    only) gives the terms of differentiating every unary row in the offset, on the pushing
    graph of the offset log with contact."""
    from jaxpush.solvers.bordered import BorderedChain
    from jaxpush.solvers.pushing_graph import TAG_FACTORS, GraphConstants, build_chain, prepare

    shape, meas, truth, params, on, *_ = offset_log
    prepared, _ = prepare(meas, on)
    T = truth.shape[0]
    chain = build_chain(prepared, jnp.ones(T), jnp.zeros(T), jnp.asarray(truth),
                        GraphConstants(on, shape, jnp.zeros(3), jnp.zeros((3, 3))))
    variables = (jnp.asarray(truth) + 1e-3, jnp.array([2 * MM, -1 * MM, 0.3 * DEG]))
    every = BorderedChain(chain, jnp.zeros(3), OFFSET_PRIOR.sqrt_info).terms(variables)
    tags = BorderedChain(chain, jnp.zeros(3), OFFSET_PRIOR.sqrt_info, border_factors=TAG_FACTORS).terms(variables)
    assert float(jnp.max(jnp.abs(every.C))) > 0
    for a, b in zip(jax.tree.leaves(every), jax.tree.leaves(tags)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(a))))
