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
