"""Gauss–Newton assembly and Levenberg–Marquardt against dense references."""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import pytest

import jaxpush
from jaxpush.geometry import pose_difference
from jaxpush.solvers import blocktri, lm
from jaxpush.solvers.chain import PoseChain
from jaxpush.solvers.pushing_graph import GraphConstants, build_chain, prepare
from jaxpush.noise import huber_sqrt_weight
from helpers import replace, short_log

T = 30


@pytest.fixture(scope="module")
def problem():
    shape, log = short_log(num_pushes=1, push_ticks=14, gap_ticks=2)
    params = jaxpush.Params.default(shape, motion_form="safe")
    params = params.replace(contact=params.contact.with_huber(3.0))
    meas = prepare(log.measurements[:T], params)[0]
    truth = jnp.asarray(log.truth[:T])
    const = GraphConstants(params, shape, truth[0], params.initial.sqrt_info)
    chain = build_chain(meas, jnp.ones(T), jnp.arange(T) == 0, truth, const)
    rng = np.random.default_rng(0)
    poses = truth + jnp.asarray(rng.normal(0, [2e-3, 2e-3, 0.02], (T, 3)))
    return chain, poses, truth


def _quadratic_rows(chain, poses):
    """The pose prior and the anchor as whitened rows (N, 2, 3), written out independently of
    ``unary_quadratic`` (which hands the solver their normal-equation terms instead)."""
    slots, const = chain.unary_data, chain.shared
    prior = (slots.prior_weight[:, None]
             * (pose_difference(poses, const.prior_mean[None]) @ const.prior_sqrt_info.T))
    anchor = (1.0 - slots.filled)[:, None] * (poses - slots.anchor)
    return jnp.stack([prior, anchor], 1), jnp.full((poses.shape[0], 2), jnp.inf)


def _flat_residuals(chain, poses):
    ru, ku = jax.vmap(chain.unary, (0, 0, None))(poses, chain.unary_data, chain.shared)
    rq, kq = _quadratic_rows(chain, poses)
    ru, ku = jnp.concatenate([ru, rq], 1), jnp.concatenate([ku, kq], 1)
    rb, kb = jax.vmap(chain.binary, (0, 0, 0, None))(poses[:-1], poses[1:], chain.binary_data, chain.shared)
    return ru, ku, rb, kb


_cost = jax.jit(lambda c, x: c.cost(x))
_cost_gradient = jax.jit(lambda c, x: jax.grad(c.cost)(x))
_linearize = jax.jit(lambda c, x: c.linearize(x))
# LM to convergence with the iteration cap traced: the tests on chains of one structure
# share this one compilation (a fresh jax.jit(lambda ...) per test compiled it each time)
_to_convergence = jax.jit(lambda c, x, n: lm.to_convergence(c, x, max_iterations=n))
MAX_ITERATIONS = 100  # lm.to_convergence's default


def test_linearize_matches_dense_jacobian(problem):
    chain, poses, _ = problem
    ru, ku, rb, kb = jax.jit(_flat_residuals)(chain, poses)
    wu = huber_sqrt_weight(jnp.sum(ru**2, -1), ku)
    wb = huber_sqrt_weight(jnp.sum(rb**2, -1), kb)
    assert float(jnp.min(wu)) < 1.0, "the test should exercise a Huber-downweighted factor"

    def weighted(x):
        ru, _, rb, _ = _flat_residuals(chain, x)
        return jnp.concatenate([(wu[..., None] * ru).ravel(), (wb[..., None] * rb).ravel()])

    J = np.asarray(jax.jit(jax.jacfwd(weighted))(poses)).reshape(-1, 3 * T)
    H = J.T @ J
    D, B, g, cost = _linearize(chain, poses)
    np.testing.assert_allclose(blocktri.to_dense(D, B), H, rtol=1e-9, atol=1e-9 * np.abs(H).max())
    np.testing.assert_allclose(g.ravel(), _cost_gradient(chain, poses).ravel(), rtol=1e-8, atol=1e-8 * np.abs(g).max())
    np.testing.assert_allclose(cost, _cost(chain, poses), rtol=1e-12)


def test_lm_matches_optimistix_dense_reference(problem):
    chain, poses, _ = problem
    chain = jax.tree.map(lambda x: x, chain)
    p = chain.shared.params
    quadratic = replace(chain, shared=replace(chain.shared, params=p.replace(
        contact=p.contact.with_huber(jnp.inf), vision=p.vision.with_huber(jnp.inf))))

    def residuals(x, _):
        ru, _, rb, _ = _flat_residuals(quadratic, x)
        return jnp.concatenate([ru.ravel(), rb.ravel()])

    reference = optx.least_squares(residuals, optx.LevenbergMarquardt(rtol=1e-12, atol=1e-14, linear_solver=lx.SVD()),
                                   poses, max_steps=500)
    ours = _to_convergence(quadratic, poses, MAX_ITERATIONS)
    np.testing.assert_allclose(ours.poses, reference.value, atol=1e-9)
    np.testing.assert_allclose(ours.cost, _cost(quadratic, reference.value), rtol=1e-10)


def test_robust_lm_reaches_a_stationary_point(problem):
    chain, poses, truth = problem
    result = _to_convergence(chain, poses, MAX_ITERATIONS)
    grad = np.asarray(_cost_gradient(chain, result.poses))
    D, _, _, _ = _linearize(chain, result.poses)
    scale = np.sqrt(np.asarray(jnp.diagonal(D, axis1=1, axis2=2)))  # gradient relative to curvature
    assert np.max(np.abs(grad) / scale) < 1e-5
    assert float(result.cost) < float(_cost(chain, poses))
    assert int(result.iterations) < 100


def test_fixed_iterations_never_increase_cost(problem):
    chain, poses, _ = problem
    before = float(_cost(chain, poses))
    after = jax.jit(lambda c, x: lm.fixed_iterations(c, x, 1e-4, 2))(chain, poses)
    assert float(after.cost) <= before
    np.testing.assert_allclose(after.cost, _cost(chain, after.poses), rtol=1e-12)


def test_status_converged_and_iteration_cap(problem):
    chain, poses, _ = problem
    done = _to_convergence(chain, poses, MAX_ITERATIONS)  # n traced: one compilation for both
    assert bool(done.converged) and lm.REASONS[int(done.reason)] == "converged"
    capped = _to_convergence(chain, poses, 1)
    assert not bool(capped.converged) and lm.REASONS[int(capped.reason)] == "iteration cap"
    assert int(capped.iterations) == 1


def test_status_non_finite(problem):
    chain, poses, _ = problem
    result = _to_convergence(chain, poses.at[3, 0].set(jnp.nan), MAX_ITERATIONS)
    assert not bool(result.converged) and lm.REASONS[int(result.reason)] == "non-finite"
    assert int(result.iterations) == 0  # it stops at once instead of inflating the damping


def test_status_damping_saturated_when_no_step_lowers_the_cost(problem):
    """Jacobians of the wrong sign make every Gauss–Newton step go uphill: LM rejects them all,
    raises λ until it saturates, and says so (the poses stay where they were)."""
    chain, poses, _ = problem

    def wrong_unary(x, data, shared):
        r, k, J = chain.unary_linearized(x, data, shared)
        return r, k, -J

    def wrong_binary(xa, xb, data, shared):
        r, k, Ja, Jb = chain.binary_linearized(xa, xb, data, shared)
        return r, k, -Ja, -Jb

    uphill = PoseChain(chain.unary, chain.binary, chain.unary_data, chain.binary_data, chain.shared, wrong_unary,
                       wrong_binary, chain.unary_quadratic)
    result = _to_convergence(uphill, poses, MAX_ITERATIONS)
    assert lm.REASONS[int(result.reason)] == "damping saturated" and not bool(result.converged)
    assert float(result.damping) >= lm.MAX_DAMPING
    np.testing.assert_array_equal(result.poses, poses)


def test_smooth_reports_and_throws_on_its_status(problem):
    """smooth's status, and throw=True raising (also inside jit) unless it converged."""
    shape, log = short_log(num_pushes=1, push_ticks=14, gap_ticks=2)
    params = jaxpush.Params.default(shape, motion_form="safe")
    meas = log.measurements[:T]
    ok = jaxpush.smooth(meas, shape, params)
    assert bool(ok.converged) and ok.status == "converged"
    capped = jaxpush.smooth(meas, shape, params, max_iterations=1)
    assert not bool(capped.converged) and capped.status == "iteration cap"
    with pytest.raises(Exception, match="did not converge: iteration cap"):
        jax.block_until_ready(jaxpush.smooth(meas, shape, params, max_iterations=1, throw=True).poses)
    jitted = jax.jit(lambda m: jaxpush.smooth(m, shape, params, max_iterations=1, throw=True).poses)
    with pytest.raises(Exception, match="did not converge: iteration cap"):
        jax.block_until_ready(jitted(meas))
    nan_init = jnp.asarray(log.truth[:T]).at[4, 1].set(jnp.nan)
    with pytest.raises(ValueError, match="init must be finite"):  # caught before the solve when concrete
        jaxpush.smooth(meas, shape, params, init=nan_init)
    # traced, it reaches the solver, which reports it
    bad = jax.jit(lambda x: jaxpush.smooth(meas, shape, params, init=x))(nan_init)
    assert bad.status == "non-finite"
    np.testing.assert_array_equal(jaxpush.smooth(meas, shape, params, throw=True).poses, ok.poses)
