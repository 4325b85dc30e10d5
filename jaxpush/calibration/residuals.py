"""Each cost's residuals at ground-truth poses: the paper's way of identifying noise models."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpush.costs import factors
from jaxpush.solvers.pushing_graph import prepare


@jax.jit
def _evaluate(truth, meas, shape, params):
    return factors.evaluate(truth, prepare(meas, params)[0], shape, params)


def residuals_at_truth(run, params) -> dict:
    """Every factor kind's residuals at the true poses of ``run`` (a :class:`jaxpush.Run`), where
    the factor is present (its mask at the truth: a tag arrived, a finger touches, ...).

    Returns ``{name: (raw (n, 3), whitened (n, 3))}`` for each kind of
    :data:`jaxpush.costs.factors.FACTORS`, ``raw`` in the residual's units and ``whitened`` by
    ``params``' noise model of that cost (unit covariance when the model fits).
    """
    out = {}
    for name, (residuals, active) in _evaluate(jnp.asarray(run.truth), run.measurements, run.shape,
                                               params).items():
        raw = np.asarray(residuals)[np.asarray(active)]
        out[name] = (raw, np.asarray(params.noise_model(name).whiten(raw)))
    return out
