"""Extended Kalman filter baseline (``docs/design.md``, "Estimators").

Random-walk prediction: the covariance grows by the covariance of the factor kind whose
role is ``"process"`` (the stationary prior), rotated into the world frame. Then one update
with the same whitened residuals as the smoother, from every kind whose role is
``"measurement"`` (:func:`jaxpush.costs.factors.kinds`: vision, contact per finger, motion
against the previous estimate, and the parameters' user factors of that role). The
prediction is the built-in process kind's alone: parameters with a user factor of role
``"process"`` are refused. Huber factors are reweighted at the predicted mean.
Joseph-form covariance update.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpush.costs.factors import kinds
from jaxpush.geometry import rotation
from jaxpush.measurements import Measurements
from jaxpush.noise import huber_sqrt_weight
from jaxpush.params import Params
from jaxpush.solvers.arguments import as_pose, check_log_arguments
from jaxpush.solvers.baseline import held_tag_poses
from jaxpush.solvers.solution import Solution
from jaxpush.solvers.pushing_graph import GraphConstants, prepare, whitened_rows


def _measurement(pose, previous, tick, has_previous, const):
    """Whitened update residuals (G, 3), Huber thresholds (G,) and closed-form Jacobians
    (G, 3, 3) w.r.t. ``pose``, from every measurement kind: those on one pose at ``pose``,
    those on a link between ``previous`` and ``pose`` (weighted by ``has_previous``)."""
    parts = []
    for kind in kinds(role="measurement", params=const.params):
        if kind.connects == "pose":
            r, k, (J,) = whitened_rows(kind, (pose,), tick, const, jnp.asarray(1.0))
        else:
            r, k, (_, J) = whitened_rows(kind, (previous, pose), tick, const, has_previous)
        parts.append((r, k, J))
    return tuple(jnp.concatenate(a) for a in zip(*parts))


def _ekf_tick(carry, tick, const, Q):
    """Update with tick t (``carry`` holds the prediction for it), then predict tick t + 1
    with the process covariance ``Q`` (3, 3) (object frame)."""
    mean, cov, has_previous = carry
    previous = mean  # random walk: the prediction is the previous posterior mean
    r, k, J = _measurement(mean, previous, tick, has_previous, const)
    w = huber_sqrt_weight(jnp.sum(r**2, -1), k)
    r = (w[:, None] * r).reshape(-1)
    J = (w[:, None, None] * J).reshape(-1, 3)
    S = J @ cov @ J.T + jnp.eye(r.shape[0])
    K = jnp.linalg.solve(S, J @ cov).T
    mean = mean - K @ r
    IKJ = jnp.eye(3) - K @ J
    cov = IKJ @ cov @ IKJ.T + K @ K.T
    posterior = 0.5 * (cov + cov.T)
    rot = jnp.eye(3).at[:2, :2].set(rotation(mean[2]))
    cov = cov + rot @ Q @ rot.T
    return (mean, 0.5 * (cov + cov.T), jnp.asarray(1.0)), (mean, posterior)


@jax.jit
def _ekf(meas, shape, params, pose0):
    """Posterior means (T, 3) and covariances (T, 3, 3) after each tick's update."""
    meas, _ = prepare(meas, params)  # faults masked (documented in ekf)
    const = GraphConstants(params, shape, pose0, params.initial.sqrt_info)
    cov0 = params.initial.covariance
    (process,) = kinds(role="process")  # the built-in one: ekf_with_covariance refuses the user's
    Q = params.noise_model(process.name).covariance
    return jax.lax.scan(lambda c, t: _ekf_tick(c, t, const, Q), (pose0, cov0, jnp.asarray(0.0)), meas)[1]


def ekf(meas: Measurements, shape, params: Params, *, pose0=None, covariance: bool = False) -> Solution:
    """EKF estimates as a :class:`jaxpush.Solution` (``estimator="ekf"``): ``poses`` (T, 3),
    with ``covariance`` each tick's posterior ``covariances`` (T, 3, 3) (as
    :func:`ekf_with_covariance`), ``converged`` whether every pose is finite. ``pose0`` (3,)
    defaults to the first valid tag pose.

    Sensor faults (tag poses or finger data not finite, forces beyond ``params.max_force``)
    are masked, as in :func:`jaxpush.smooth`, whose result counts them."""
    poses, covariances = ekf_with_covariance(meas, shape, params, pose0=pose0)
    return Solution(poses, covariances if covariance else None, converged=jnp.all(jnp.isfinite(poses)),
                    estimator="ekf")


def ekf_with_covariance(meas: Measurements, shape, params: Params, *, pose0=None) -> tuple[jax.Array, jax.Array]:
    """The EKF's poses (T, 3) and each tick's posterior covariance (T, 3, 3) (after
    the update, before the prediction; m², m·rad, rad²), linearised at the estimate."""
    check_log_arguments("ekf", meas, params)
    process = [kind.name for kind in params.user_factors if kind.role == "process"]
    if process:
        raise ValueError(f"ekf: the EKF predicts with the built-in stationary prior only; the user factor(s) "
                         f"{process} have role 'process' (give them role 'measurement', or use a smoother)")
    if params.camera_offset_prior is not None:
        raise ValueError("ekf: the EKF does not learn the camera offset (params.camera_offset_prior is set); it takes "
                         "params.camera_correction as given: set camera_offset_prior=None, or use a smoother")
    pose0 = held_tag_poses(meas, params.camera_correction)[0] if pose0 is None else as_pose(pose0, "pose0", "ekf")
    return _ekf(meas, shape, params, pose0)
