"""Scoring parameter sets on labelled logs: the window (and batch) smoother's error against
ground truth with each set, beside the tag's (the before/after tables of calibration)."""

from __future__ import annotations

import numpy as np

from jaxpush import evaluation
from jaxpush.calibration.residuals import check_labelled


def window_errors(runs, parameter_sets: dict, *, size: int = 200, iterations: int = 2,
                  bucket: int = evaluation.BUCKET, batch: bool = False) -> dict:
    """Per-run RMSE of the vision baseline and of the window smoother with each parameter set
    (and of the batch smoother, with ``batch``).

    ``parameter_sets``: ``{label: params_of}``, ``params_of(shape) -> Params``. Runs are
    grouped by shape and padded (one compile per shape and length bucket, shared by the
    sets). Returns ``{"tag": (B, 2), label: (B, 2), ...}`` (with ``batch`` also
    ``f"{label}, batch"``): translation RMSE (mm) and rotation RMSE (deg) per run, in the
    order of ``runs``.
    """
    runs = check_labelled(runs, "window_errors")
    kinds = ("window", "batch") if batch else ("window",)
    out = {name: np.zeros((len(runs), 2)) for name in ("tag", *parameter_sets)}
    if batch:
        out.update({f"{name}, batch": np.zeros((len(runs), 2)) for name in parameter_sets})
    by_shape = {}
    for i, run in enumerate(runs):
        by_shape.setdefault(run.shape.name, []).append(i)
    for indices in by_shape.values():
        group = [runs[i] for i in indices]
        shape = group[0].shape
        compiled = evaluation.batched_estimators(shape, size=size, iterations=iterations)
        estimators = {kind: compiled[f"window{size}" if kind == "window" else kind] for kind in kinds}
        for label, params_of in parameter_sets.items():
            params = params_of(shape)
            stacked = evaluation.stack(group, params.contact_threshold, bucket)
            names = {"window": label, "batch": f"{label}, batch"}
            errors = evaluation.batch_errors(group, stacked.meas, {names[k]: f for k, f in estimators.items()}, params)
            out["tag"][indices] = errors["vision"]
            for name in names.values():
                if name in errors:
                    out[name][indices] = errors[name]
    return out
