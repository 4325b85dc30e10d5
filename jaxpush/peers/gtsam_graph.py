"""The pushing factor graph in GTSAM (the twin): the same factor kinds as jaxpush, in NumPy.

Needs ``gtsam`` (the ``bench`` and ``test`` extras). For every factor kind of
:data:`jaxpush.costs.factors.FACTORS`, :mod:`jaxpush.peers.numpy_factors` supplies an
independent NumPy residual (not a call into jaxpush, so that an agreement of the two optima
checks both); each becomes a ``gtsam.CustomFactor`` on ``Pose2`` keys, whitened by the same
square-root information matrices, with the same Huber thresholds (``noiseModel.Robust``
with ``mEstimator.Huber`` on a unit noise model: GTSAM's Huber loss ``½s²`` / ``k·s − ½k²``
on the whitened norm is jaxpush's). A factor kind without a twin raises ``KeyError``;
parameters with user factors (:meth:`jaxpush.Params.with_factor`) are refused with a
``ValueError`` by :meth:`Weights.from_params <jaxpush.peers.numpy_factors.Weights.from_params>`.

Parameterisation: jaxpush optimises (x, y, θ) additively; GTSAM retracts a ``Pose2`` by a
body-frame increment ξ, ``(t + R(θ)ξ_xy, θ + ξ_θ)`` to first order. The cost functions are
the same functions of the pose, so the optima coincide; the Jacobians GTSAM wants are
``J · M`` with ``M = diag(R(θ), 1)`` = ∂(x, y, θ)/∂ξ at ξ = 0.

Factors per tick k (those jaxpush masks off are simply not added): vision when a tag
arrived; contact for each finger in contact (gated like jaxpush's: zero while the finger
is farther than ``contact_gate`` from the boundary at the pose evaluated); the stationary prior between k−1 and k; the
motion cost between k−1 and k when a finger touches at k; a Gaussian prior on pose 0.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from jaxpush.costs.factors import FACTORS
from jaxpush.peers.numpy_factors import LogArrays, Weights, local_jacobian, pose_difference, twin


def _noise(threshold: float):
    unit = gtsam.noiseModel.Unit.Create(3)
    if math.isinf(threshold):
        return unit
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(threshold), unit)


def _pose(values, key) -> np.ndarray:
    p = values.atPose2(key)
    return np.array([p.x(), p.y(), p.theta()])


def factor(keys, sqrt_info, threshold, residual_fn):
    """CustomFactor on the Pose2 ``keys`` (one or two): whitened ``sqrt_info @ r`` of
    ``residual_fn(*poses) -> (r, J per pose)``, the Jacobians in GTSAM's local coordinates."""
    keys = list(keys)

    def error(this, values, H):
        poses = [_pose(values, key) for key in keys]
        r, *jacobians = residual_fn(*poses)
        if H is not None:
            for i, (pose, J) in enumerate(zip(poses, jacobians)):
                H[i] = sqrt_info @ J @ local_jacobian(pose[2])
        return sqrt_info @ r
    return gtsam.CustomFactor(_noise(threshold), keys, error)


def tick_factors(k: int, log: LogArrays, w: Weights) -> list:
    """The factors that tick k adds: for every factor kind of
    :data:`jaxpush.costs.factors.FACTORS`, its NumPy twin's factors (links from k − 1 to k
    for k > 0)."""
    factors = []
    for kind in FACTORS:
        if kind.connects == "link" and k == 0:
            continue
        for keys, residual in twin(kind.name)(k, log, w):
            factors.append(factor(keys, w.sqrt_info[kind.name], w.huber[kind.name], residual))
    return factors


def prior_factor(key, mean, w: Weights):
    """The Gaussian prior on the first pose (``params.initial``)."""
    mean = np.asarray(mean, np.float64)
    return factor((key,), w.sqrt_info["initial"], w.huber["initial"], lambda x: pose_difference(x, mean))


def batch_graph(log: LogArrays, w: Weights, prior_mean) -> gtsam.NonlinearFactorGraph:
    """The whole log's factor graph (keys 0..T−1), as ``jaxpush.smooth`` builds it."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(prior_factor(0, prior_mean, w))
    for k in range(len(log.vision_valid)):
        for f in tick_factors(k, log, w):
            graph.add(f)
    return graph


def values_from(poses) -> gtsam.Values:
    """``gtsam.Values`` with Pose2 keys 0..T−1 from poses (T, 3)."""
    values = gtsam.Values()
    for k, p in enumerate(np.asarray(poses)):
        values.insert(k, gtsam.Pose2(float(p[0]), float(p[1]), float(p[2])))
    return values


def poses_from(values, count: int) -> np.ndarray:
    """Poses (count, 3) from Pose2 keys 0..count−1 (angles in [−π, π))."""
    return np.array([_pose(values, k) for k in range(count)])


def batch_lm(graph, initial: gtsam.Values, max_iterations: int = 200) -> gtsam.Values:
    """GTSAM Levenberg–Marquardt to tight convergence (relative and absolute error tolerances 1e-15)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-15)
    params.setAbsoluteErrorTol(1e-15)
    return gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
