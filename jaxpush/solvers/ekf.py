"""Extended Kalman filter baseline (DESIGN.md section 3).

Random-walk prediction (the covariance grows by the stationary-prior covariance, rotated
into the world frame), then one update with the same whitened residuals as the smoother:
vision, contact per finger, and motion against the previous estimate. Huber factors are
reweighted at the predicted mean. Joseph-form covariance update.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpush.geometry import rotation
from jaxpush.measurements import Measurements
from jaxpush.params import Params
from jaxpush.solvers.baseline import vision_baseline
from jaxpush.solvers.pushing_graph import GraphConstants, LinkData, SlotData, binary_linearized, prepare, unary_linearized
from jaxpush.solvers.robust import huber_sqrt_weight


def _measurement(pose, previous, tick, has_previous, const):
    """Whitened update residuals (F + 2, 3), Huber thresholds and closed-form Jacobians
    (F + 2, 3, 3) at ``pose``: the unary factors and, when there is a previous tick, the
    motion factor (the stationary prior is the prediction step instead)."""
    ru, ku, Ju = unary_linearized(pose, SlotData(tick, jnp.asarray(1.0), jnp.asarray(0.0), pose), const)
    rb, kb, _, Jb = binary_linearized(previous, pose, LinkData(tick, has_previous), const)
    return jnp.concatenate([ru, rb[1:]]), jnp.concatenate([ku, kb[1:]]), jnp.concatenate([Ju, Jb[1:]])


def _ekf_tick(carry, tick, const, Q):
    """Update with tick t (``carry`` holds the prediction for it), then predict tick t + 1
    with the stationary-prior covariance ``Q`` (3, 3) (object frame)."""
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
    rot = jnp.eye(3).at[:2, :2].set(rotation(mean[2]))
    cov = cov + rot @ Q @ rot.T
    return (mean, 0.5 * (cov + cov.T), jnp.asarray(1.0)), mean


@jax.jit
def _ekf(meas, shape, params, pose0):
    meas = prepare(meas, params)
    const = GraphConstants(params, shape, pose0, params.initial_sqrt_info)
    cov0 = jnp.linalg.inv(params.initial_sqrt_info.T @ params.initial_sqrt_info)
    Q = jnp.linalg.inv(params.stationary_sqrt_info.T @ params.stationary_sqrt_info)
    return jax.lax.scan(lambda c, t: _ekf_tick(c, t, const, Q), (pose0, cov0, jnp.asarray(0.0)), meas)[1]


def ekf(meas: Measurements, shape, params: Params, pose0=None) -> jax.Array:
    """EKF estimates (T, 3). ``pose0`` (3,) defaults to the first valid tag pose."""
    if pose0 is None:
        pose0 = vision_baseline(meas)[0]
    return _ekf(meas, shape, params, jnp.asarray(pose0, jnp.float64))
