"""Scoring parameter sets on labelled logs: the window smoother's error against ground truth
with each set, beside the tag's (the before/after tables of calibration)."""

from __future__ import annotations

import numpy as np

from jaxpush import evaluation
from jaxpush.calibration.residuals import check_labelled


def window_errors(runs, parameter_sets: dict, *, size: int = 200, iterations: int = 2,
                  bucket: int = evaluation.BUCKET) -> dict:
    """Per-run RMSE of the vision baseline and of the window smoother with each parameter set.

    ``parameter_sets``: ``{label: params_of}``, ``params_of(shape) -> Params``. Runs are
    grouped by shape and padded (one compile per shape and length bucket, shared by the
    sets). Returns ``{"tag": (B, 2), label: (B, 2), ...}``: translation RMSE (mm) and
    rotation RMSE (deg) per run, in the order of ``runs``.
    """
    runs = check_labelled(runs, "window_errors")
    out = {name: np.zeros((len(runs), 2)) for name in ("tag", *parameter_sets)}
    by_shape = {}
    for i, run in enumerate(runs):
        by_shape.setdefault(run.shape.name, []).append(i)
    for indices in by_shape.values():
        group = [runs[i] for i in indices]
        shape = group[0].shape
        (window,) = [f for name, f in evaluation.batched_estimators(shape, size=size, iterations=iterations).items()
                     if name.startswith("window")]
        for label, params_of in parameter_sets.items():
            params = params_of(shape)
            batch = evaluation.stack(group, params.contact_threshold, bucket)
            errors = evaluation.batch_errors(group, batch.meas, {label: window}, params)
            out["tag"][indices] = errors["vision"]
            out[label][indices] = errors[label]
    return out
