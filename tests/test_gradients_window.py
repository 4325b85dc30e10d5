"""The window smoother's implicit gradient through a whole run against finite differences
(its own file: its compile is the suite's longest, and a file is the unit the test workers share)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxpush
from helpers import central_difference, short_log


def test_window_run_gradient_matches_finite_differences():
    shape, log = short_log(num_pushes=1, push_ticks=30, gap_ticks=5)
    params = jaxpush.Params.default(shape, motion_form="safe")
    params = params.replace(contact=params.contact.with_huber(3.0))
    meas = log.measurements[:40]
    weights = jnp.asarray(np.random.default_rng(1).normal(size=(60, 3)))[:40]
    pose0 = meas.vision_pose[0]

    def f(c):
        est = jaxpush.WindowEstimator(shape, eqx.tree_at(lambda p: p.pressure_constant, params, c),
                                      size=8, iterations=10)
        return jnp.sum(weights * est.run(meas, pose0).poses)

    # one compiled program gives both the gradient and the values the differences need (jit
    # of f beside grad of jit f compiled the forward pass a second time, ~11 s)
    value_and_grad = jax.jit(jax.value_and_grad(f))
    c0 = params.pressure_constant
    g = float(value_and_grad(c0)[1])
    fd = central_difference(lambda c: value_and_grad(c)[0], c0, 1e-6)
    np.testing.assert_allclose(g, fd, rtol=5e-3)
