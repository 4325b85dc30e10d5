"""Implicit gradients of the batch smoother against finite differences of the solution (the
window's: test_gradients_window.py; vmap against loops: test_vmap.py)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from helpers import central_difference, short_log

T = 60


@pytest.fixture(scope="module")
def setup():
    shape, log = short_log(num_pushes=1, push_ticks=30, gap_ticks=5)
    params = jaxpush.Params.default(shape, motion_form="safe")
    params = params.replace(contact=params.contact.with_huber(3.0))
    meas = log.measurements[:T]
    weights = jnp.asarray(np.random.default_rng(1).normal(size=(T, 3)))
    return shape, meas, params, weights


def _value_and_grad_of_smooth(shape, weights):
    """``(params, meas) -> (value, (grad_params, grad_meas))`` of a weighted sum of the
    smoother's poses, as one compiled program: the finite differences read its values, so
    the forward pass is not compiled a second time on its own (bool masks are not
    differentiated)."""
    def f(pm):
        params, meas = pm
        return jnp.sum(weights * jaxpush.smooth(meas, shape, params, init=meas.vision_pose[0]).poses)
    value_and_grad = eqx.filter_jit(eqx.filter_value_and_grad(f))
    return lambda params, meas: value_and_grad((params, meas))


def _fd(f, x, eps):
    return central_difference(f, x, eps)


def _entry_gradient_and_fd(f, tree, grad_tree, field, index, eps):
    """Autodiff and central-difference derivative of ``f`` w.r.t. ``field(tree)[index]``."""
    array = field(tree)
    g = float(field(grad_tree)[index])

    def at(v):
        return f(eqx.tree_at(field, tree, array.at[index].set(v)))

    return g, _fd(at, array[index], eps)


def test_smooth_gradient_matches_finite_differences(setup):
    shape, meas, params, weights = setup
    value_and_grad = _value_and_grad_of_smooth(shape, weights)
    _, (grad_p, grad_m) = value_and_grad(params, meas)

    def f(params, meas):
        return value_and_grad(params, meas)[0]

    t = int(np.argmax(np.asarray(meas.vision_valid)[10:])) + 10
    checks = [
        ("pressure_constant", lambda p: p.pressure_constant, ()),
        ("stationary.sqrt_info", lambda p: p.stationary.sqrt_info, (0, 0)),
        ("vision.sqrt_info", lambda p: p.vision.sqrt_info, (2, 0)),
        ("contact.sqrt_info", lambda p: p.contact.sqrt_info, (0, 0)),
    ]
    for name, field, index in checks:
        eps = 1e-3 * abs(float(field(params)[index]))  # large enough to rise above the solver tolerance
        g, fd = _entry_gradient_and_fd(lambda p: f(p, meas), params, grad_p, field, index, eps)
        np.testing.assert_allclose(g, fd, rtol=2e-3, atol=1e-9, err_msg=name)
    for name, field, index in [("vision_pose", lambda m: m.vision_pose, (t, 0)),
                               ("finger_force", lambda m: m.finger_force, (t + 5, 0, 1))]:
        g, fd = _entry_gradient_and_fd(lambda m: f(params, m), meas, grad_m, field, index, 1e-5)
        np.testing.assert_allclose(g, fd, rtol=2e-3, atol=1e-8, err_msg=name)


def test_a_held_out_solve_gives_a_zero_gradient_even_where_the_hessian_is_singular():
    """A loss held out by ``stop_gradient`` (calibration's unconverged logs) sends a zero
    cotangent into the implicit solve: its gradient is 0, not 0·NaN, also where the Hessian
    cannot be factored (no cost but the initial prior: singular); the same loss not held out
    gives the non-finite gradient of that singular problem."""
    shape, log = short_log(num_pushes=1, push_ticks=20, gap_ticks=5)
    meas = log.measurements[:30]
    params = jaxpush.Params.default(shape).without("vision", "stationary", "motion", "contact")

    def loss(p, held):
        total = jnp.sum(jaxpush.smooth(meas, shape, p, init=meas.vision_pose[0]).poses ** 2)
        return jnp.where(held, jax.lax.stop_gradient(total), total)

    held = jax.tree.leaves(jax.grad(loss)(params, True))
    assert all(np.array_equal(np.asarray(g), np.zeros_like(g)) for g in held)
    assert not all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(jax.grad(loss)(params, False)))


def test_where_the_hessian_is_not_positive_definite_the_gradient_is_the_gauss_newton_one():
    """At a saddle the implicit function theorem has no minimum to differentiate: the exact
    Hessian's block solve is not finite, so the implicit gradient falls back to the
    Gauss–Newton matrix. One pose, residuals (a − x², s·x + b, y, θ) at x = 0: the gradient
    vanishes there for b = 0 and LM stays put, the exact Hessian in x is s² − 2a < 0 and
    JᵀJ is s². For the pose's x, ∂x/∂b is −Hₓₓ⁻¹·∂_b(∂cost/∂x) = −s/Hₓₓ: −1/s with JᵀJ
    (the closed form asserted), s/(2a − s²) with the exact H; for a > s²/2 the exact H is
    positive definite again and the gradient is its own (central differences)."""
    from jaxpush.solvers.chain import PoseChain
    from jaxpush.solvers.implicit import solve_implicit
    from jaxpush.solvers.lm import ToConvergence

    s = 1.0

    def unary(pose, data, shared):
        x = pose[0]
        rows = jnp.stack([jnp.stack([shared["a"] - x**2, s * x + shared["b"], 0.0]),
                          jnp.stack([pose[1], pose[2], 0.0])])
        return rows, jnp.full(2, jnp.inf)

    def binary(previous, current, data, shared):
        return jnp.zeros((1, 3)), jnp.full(1, jnp.inf)

    def x_of(a, b, start):
        chain = PoseChain(unary, binary, jnp.zeros((1, 1)), jnp.zeros((0, 1)), {"a": a, "b": b})
        result = solve_implicit(chain, jnp.array([[start, 0.0, 0.0]]), ToConvergence(100))
        return result.poses[0, 0]

    saddle = jax.grad(x_of, argnums=1)(jnp.asarray(1.0), jnp.asarray(0.0), 0.0)  # s² − 2a = −1
    assert float(x_of(1.0, 0.0, 0.0)) == 0.0
    assert np.isfinite(float(saddle)) and float(saddle) == pytest.approx(-1.0 / s, rel=1e-12)

    # a = −1: the minimum x = 0 has H = s² − 2a = 3 > 0, the exact gradient −s/3
    exact = jax.grad(x_of, argnums=1)(jnp.asarray(-1.0), jnp.asarray(0.0), 0.3)
    fd = (float(x_of(-1.0, 1e-3, 0.3)) - float(x_of(-1.0, -1e-3, 0.3))) / 2e-3
    assert float(exact) == pytest.approx(-s / 3.0, rel=1e-8)
    assert float(exact) == pytest.approx(fd, rel=1e-5)
