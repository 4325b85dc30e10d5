"""Each cost's residuals at ground-truth poses: the paper's way of identifying noise models.

Runs are grouped by shape and padded to a common length (:func:`jaxpush.evaluation.stack`),
so that the residuals of many logs of different lengths come from one compiled, ``vmap``-ped
evaluation per shape and length bucket; padding is masked out.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpush import evaluation
from jaxpush.costs import factors
from jaxpush.solvers.pushing_graph import prepare

BUCKET = 1000  # ticks: runs of one shape are padded to a multiple of this


def check_labelled(runs, where: str) -> list:
    """``runs`` as a list, each a :class:`jaxpush.Run` with ground truth; ``ValueError``
    naming ``where`` and the run otherwise."""
    runs = list(runs)
    if not runs:
        raise ValueError(f"{where}: no runs given")
    for i, run in enumerate(runs):
        if not hasattr(run, "measurements") or not hasattr(run, "truth"):
            raise ValueError(f"{where}: runs[{i}] is not a jaxpush.Run; got {type(run).__name__}")
        if run.truth is None:
            raise ValueError(f"{where}: run {run.name or i!r} has no ground truth (calibration needs labelled logs)")
        if not np.all(np.isfinite(run.truth)):
            raise ValueError(f"{where}: run {run.name or i!r} has non-finite ground-truth poses")
    return runs


class ShapeGroup(NamedTuple):
    """The runs of one shape, padded and stacked: ``batch`` (:class:`jaxpush.evaluation.Batch`,
    contact flags filled in) and the runs' ``names``."""

    shape: object
    batch: evaluation.Batch
    names: tuple


def group_by_shape(runs, contact_threshold, bucket: int = BUCKET) -> list[ShapeGroup]:
    """:class:`ShapeGroup` per shape name, in order of first appearance."""
    order = {}
    for run in runs:
        order.setdefault(run.shape.name, []).append(run)
    return [ShapeGroup(group[0].shape, evaluation.stack(group, contact_threshold, bucket),
                       tuple(r.name for r in group)) for group in order.values()]


@partial(jax.jit, static_argnames="names")
def _evaluate_batch(truth, meas, shape, params, names):
    return jax.vmap(lambda x, m: factors.evaluate(x, prepare(m, params)[0], shape, params, names))(truth, meas)


def evaluate_batch(truth, meas, shape, params, names=None) -> dict:
    """Every factor kind's (or the kinds ``names``') residuals and masks at ``truth`` (B, L, 3)
    over stacked ticks ``meas`` (B, L): ``{name: (residuals (B, L or L−1, G, 3), active (B, L
    or L−1, G))}`` (as :func:`jaxpush.costs.factors.evaluate`, one log per row)."""
    return _evaluate_batch(truth, meas, shape, params, None if names is None else tuple(names))


def present(kind: factors.FactorKind, active, valid):
    """``active`` (B, L or L−1, G) with the padding masked out, from the runs' ``valid`` (B, L)
    ticks (a link's entry t − 1 belongs to tick t)."""
    real = valid if kind.connects == "pose" else valid[:, 1:]
    return np.asarray(active) & np.asarray(real)[:, :, None]


def params_of_shape(params):
    """``params`` as a function of the shape: a :class:`jaxpush.Params` (the same for every
    shape) or already a function ``shape -> Params`` (such as ``Calibration.params``)."""
    return params if callable(params) else (lambda shape: params)


def residuals_by_cost(runs, params, bucket: int = BUCKET) -> dict:
    """Every factor kind's raw residuals at the true poses of ``runs`` (labelled
    :class:`jaxpush.Run` s, any mix of shapes and lengths), where the factor is present at
    the truth (a tag arrived, a finger touches, ...): ``{name: (n, 3)}`` in the residual's
    units, the runs grouped by shape. ``params``: a :class:`jaxpush.Params`, or a function
    ``shape -> Params`` (the motion residual depends on each shape's c)."""
    runs = check_labelled(runs, "residuals_by_cost")
    params_of = params_of_shape(params)
    pieces = {kind.name: [] for kind in factors.FACTORS}
    for group in group_by_shape(runs, params_of(runs[0].shape).contact_threshold, bucket):
        b = group.batch
        out = evaluate_batch(jnp.asarray(b.truth), b.meas, group.shape, params_of(group.shape))
        for kind in factors.FACTORS:
            residuals, active = out[kind.name]
            pieces[kind.name].append(np.asarray(residuals)[present(kind, active, b.valid)])
    return {name: np.concatenate(p) for name, p in pieces.items()}


def residuals_at_truth(run, params) -> dict:
    """Every factor kind's residuals at the true poses of ``run`` (a :class:`jaxpush.Run`), where
    the factor is present (its mask at the truth: a tag arrived, a finger touches, ...).

    Returns ``{name: (raw (n, 3), whitened (n, 3))}`` for each kind of
    :data:`jaxpush.costs.factors.FACTORS`, ``raw`` in the residual's units and ``whitened`` by
    ``params``' noise model of that cost (unit covariance when the model fits).
    """
    return {name: (raw, np.asarray(params.noise_model(name).whiten(raw)))
            for name, raw in residuals_by_cost([run], params).items()}
