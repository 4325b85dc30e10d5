"""Vision cost V (paper eq. 4): the estimated pose minus the tag pose."""

import jax.numpy as jnp

from jaxpush.geometry import pose_difference


def vision_residual(pose, tag_pose):
    """V of eq. 4: ``wrap(x_t − w_t)``, pose (3,) and tag pose (3,) in the world frame -> (3,) (m, m, rad)."""
    return pose_difference(pose, tag_pose)


def _vision_linearized(pose, tag_pose):
    """:func:`vision_residual` (3,) and its Jacobian w.r.t. the pose (3, 3): the identity
    (the angle wrap has unit derivative almost everywhere)."""
    return vision_residual(pose, tag_pose), jnp.eye(3, dtype=jnp.result_type(pose, float))
