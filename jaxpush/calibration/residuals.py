"""Each cost's residuals at ground-truth poses: the paper's way of identifying noise models.

Runs are grouped by shape and padded to a common length (:func:`jaxpush.evaluation.stack`),
so that the residuals of many logs of different lengths come from one compiled, ``vmap``-ped
evaluation per shape and length bucket; padding is masked out.

The statistics cover the built-in factor kinds (:data:`jaxpush.costs.factors.FACTORS`)
only: a user factor (:meth:`jaxpush.Params.with_factor`) keeps the noise model it was given.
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


MAX_TRUTH_DISTANCE = 10.0  # m: a true position farther than this from the origin is in mm (no table is that big)
TOUCH_REACH = 10.0  # fingers in contact farther than this many object radii from the true position: truth in mm


def check_labelled(runs, where: str) -> list:
    """``runs`` as a list, each a :class:`jaxpush.Run` with ground truth in metres and, among
    the runs of one shape, the same number of fingers (they are stacked); ``ValueError``
    naming ``where`` and the run otherwise."""
    if hasattr(runs, "measurements") or isinstance(runs, (str, bytes)):
        raise ValueError(f"{where}: runs must be a list of jaxpush.Run s; got one {type(runs).__name__} "
                         f"(pass [run])")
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
        problem = truth_unit_problem(run)
        if problem:
            raise ValueError(f"{where}: runs[{i}] ({run.name or 'unnamed'!r}).truth: {problem}; the truth must be "
                             f"(x m, y m, theta rad): positions in mm?")
    _check_finger_counts(runs, where)
    return runs


def truth_unit_problem(run) -> str | None:
    """Why ``run``'s ground-truth positions cannot be metres, or None: they reach farther than
    :data:`MAX_TRUTH_DISTANCE` from the origin, or the fingers in contact (force at least the
    run's default contact threshold) are a median of more than :data:`TOUCH_REACH` object
    radii (plus the finger's) from the true position."""
    xy = np.asarray(run.truth, np.float64)[:, :2]
    reach = float(np.abs(xy).max()) if len(xy) else 0.0
    if reach > MAX_TRUTH_DISTANCE:
        return f"its positions reach {reach:.4g} m from the origin, more than {MAX_TRUTH_DISTANCE} m"
    m = run.measurements
    touching = np.linalg.norm(np.asarray(m.finger_force), axis=-1) >= float(run.default_params().contact_threshold)
    if not touching.any():
        return None
    gap = float(np.median(np.linalg.norm(np.asarray(m.finger_pos) - xy[:, None, :], axis=-1)[touching]))
    radius = float(np.linalg.norm(np.asarray(run.shape.vertices), axis=-1).max()) + float(run.finger_radius)
    if gap > TOUCH_REACH * radius:
        return (f"the fingers touch the object a median {gap:.4g} m from its true position, but the object reaches "
                f"only {radius:.3g} m from its centre")
    return None


def _check_finger_counts(runs, where: str) -> None:
    """``ValueError`` naming the runs when runs of one shape differ in their number of fingers."""
    by_shape = {}
    for i, run in enumerate(runs):
        by_shape.setdefault(run.shape.name, []).append((run.name or f"runs[{i}]", run.measurements.num_fingers))
    for shape, named in by_shape.items():
        if len({f for _, f in named}) > 1:
            listed = ", ".join(f"{name!r} {f}" for name, f in named)
            raise ValueError(f"{where}: the {shape} runs differ in finger count ({listed}); runs of one shape are "
                             f"stacked, so they need the same fingers: calibrate them apart")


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


def touching(kind: factors.FactorKind, contact):
    """(B, L or L−1) ticks (a link: either end) where some finger touches, from ``contact``
    (B, L, F) flags."""
    any_finger = np.asarray(contact).any(axis=-1)
    return any_finger if kind.connects == "pose" else any_finger[:, 1:] | any_finger[:, :-1]


def residuals_by_cost(runs, params, bucket: int = BUCKET, *, while_touching=()) -> dict:
    """Every factor kind's raw residuals at the true poses of ``runs`` (labelled
    :class:`jaxpush.Run` s, any mix of shapes and lengths), where the factor is present at
    the truth (a tag arrived, a finger touches, ...): ``{name: (n, 3)}`` in the residual's
    units, the runs grouped by shape. ``params``: a :class:`jaxpush.Params`, or a function
    ``shape -> Params`` (the motion residual depends on each shape's c). The kinds named in
    ``while_touching`` keep only the ticks (links) where some finger touches (:func:`touching`)."""
    runs = check_labelled(runs, "residuals_by_cost")
    params_of = params_of_shape(params)
    pieces = {kind.name: [] for kind in factors.FACTORS}
    for group in group_by_shape(runs, params_of(runs[0].shape).contact_threshold, bucket):
        b = group.batch
        out = evaluate_batch(jnp.asarray(b.truth), b.meas, group.shape, params_of(group.shape))
        for kind in factors.FACTORS:
            residuals, active = out[kind.name]
            keep = present(kind, active, b.valid)
            if kind.name in while_touching:
                keep = keep & touching(kind, b.meas.contact)[:, :, None]
            pieces[kind.name].append(np.asarray(residuals)[keep])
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
