"""One entry point to every estimator: :func:`estimate` runs the window smoother, the batch
smoother, the EKF or the vision baseline over a log and returns a :class:`jaxpush.Solution`."""

from __future__ import annotations

import equinox as eqx

from jaxpush.measurements import Measurements
from jaxpush.params import Params
from jaxpush.solvers.arguments import check_log_arguments
from jaxpush.solvers.baseline import vision_baseline
from jaxpush.solvers.batch import smooth, smooth_with_covariance
from jaxpush.solvers.ekf import ekf
from jaxpush.solvers.solution import ESTIMATORS, Solution
from jaxpush.solvers.window import WindowEstimator

OPTIONS = {  # the keyword options each estimator takes, beyond (meas, shape, params)
    "window": ("size", "iterations", "recovery", "pose0"),
    "batch": ("init", "max_iterations", "throw"),
    "ekf": ("pose0",),
    "vision": ("camera_correction",),
}


def estimate(meas: Measurements, shape, params: Params, estimator: str = "window", covariance: bool = False,
             **options) -> Solution:
    """The poses of one estimator over the log ``meas`` (T ticks) of the object ``shape``.

    Args:
        meas: the log, a :class:`jaxpush.Measurements` of T ticks.
        shape: the object's :class:`jaxpush.Shape`.
        params: :class:`jaxpush.Params`.
        estimator: ``"window"`` (the fixed-window smoother, :class:`jaxpush.WindowEstimator`;
            options ``size`` = 200 poses, ``iterations`` = 2 per tick, ``recovery``, ``pose0``),
            ``"batch"`` (:func:`jaxpush.smooth`; options ``init``, ``max_iterations``,
            ``throw``), ``"ekf"`` (:func:`jaxpush.ekf`; option ``pose0``) or ``"vision"`` (the
            paper's baseline: the last tag pose held, as the camera gives it; option
            ``camera_correction`` (3,), e.g. ``params.camera_correction``, to correct it).
        covariance: also compute each pose's covariance (T, 3, 3); the vision baseline has
            none.

    Returns a :class:`jaxpush.Solution`: ``poses`` (T, 3), ``covariances`` when asked for,
    the window's ``health``, ``converged``, and for the batch smoother its ``cost``,
    ``iterations``, ``reason`` and ``masked``. The same numbers as the estimator's own
    function gives. ``ValueError`` for an unknown estimator or an option it does not take.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimate: unknown estimator {estimator!r}; estimators are {', '.join(ESTIMATORS)}")
    unknown = sorted(set(options) - set(OPTIONS[estimator]))
    if unknown:
        takes = ", ".join(OPTIONS[estimator]) or "no options"
        raise ValueError(f"estimate: the {estimator} estimator takes {takes}; got {', '.join(unknown)}")
    if estimator == "window":
        pose0 = options.pop("pose0", None)
        return WindowEstimator(shape, params, **options).run(meas, pose0, covariance=covariance)
    if estimator == "batch":
        if not covariance:
            return smooth(meas, shape, params, **options)
        if options.pop("throw", False):
            raise ValueError("estimate: the batch estimator takes throw=True only without covariance=True")
        result, covariances = smooth_with_covariance(meas, shape, params, **options)
        return eqx.tree_at(lambda r: r.covariances, result, covariances, is_leaf=lambda x: x is None)
    if estimator == "ekf":
        return ekf(meas, shape, params, covariance=covariance, **options)
    if covariance:
        raise ValueError("estimate: the vision baseline has no covariance; call it with covariance=False")
    check_log_arguments("estimate", meas, params)
    return vision_baseline(meas, options.get("camera_correction"))
