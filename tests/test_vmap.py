"""vmap over logs equals a Python loop, for the batch smoother and the window."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxpush
from helpers import short_log


def test_vmap_equals_loop():
    shape = jaxpush.shapes.get("rect1")
    logs = [short_log(seed=s, num_pushes=1, push_ticks=8, gap_ticks=2)[1] for s in range(3)]
    params = jaxpush.Params.default(shape, motion_form="safe")
    batch = jax.tree.map(lambda *a: jnp.stack(a), *[log.measurements for log in logs])
    smooth_batched = jax.vmap(lambda m: jaxpush.smooth(m, shape, params).poses)(batch)
    est = jaxpush.WindowEstimator(shape, params, size=10)
    run_batched = jax.vmap(lambda m: est.run(m, m.vision_pose[0]).poses)(batch)
    for i, log in enumerate(logs):
        # batched reductions round differently, and LM's keep-or-reject decisions at round-off
        # level amplify that: agree to 1 µm and 1 µrad (a wrong batching would be off by mm)
        np.testing.assert_allclose(smooth_batched[i], jaxpush.smooth(log.measurements, shape, params).poses, atol=1e-6)
        np.testing.assert_allclose(run_batched[i], est.run(log.measurements, log.measurements.vision_pose[0]), atol=1e-6)
