"""The paper's vision-only baseline: hold the last tag pose."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._tracing import is_concrete
from jaxpush.geometry import compose
from jaxpush.measurements import Measurements
from jaxpush.solvers.solution import Solution


def vision_baseline(meas: Measurements, camera_correction=None) -> Solution:
    """The paper's baseline as a :class:`jaxpush.Solution` (``estimator="vision"``): ``poses``
    (T, 3) from :func:`held_tag_poses`, ``converged`` whether they are all finite."""
    poses = held_tag_poses(meas, camera_correction)
    return Solution(poses, converged=jnp.all(jnp.isfinite(poses)), estimator="vision")


def held_tag_poses(meas: Measurements, camera_correction=None) -> jax.Array:
    """Pose estimate (T, 3): the most recent valid tag pose at every tick.

    Ticks before the first valid tag take the first valid one (documented degradation).
    Tag poses that are not finite count as missing (so a traced NaN cannot propagate).
    ``camera_correction`` (3,) (``Params.camera_correction``) is applied to the tag poses
    when given. Raises ``ValueError`` for an empty log or, when concrete, one with no
    valid tag pose.
    """
    T = meas.require_log("vision_baseline")
    valid = meas.vision_valid & jnp.all(jnp.isfinite(meas.vision_pose), axis=-1)
    if is_concrete(valid) and not bool(np.any(np.asarray(valid))):
        raise ValueError("vision_baseline: the log has no valid tag pose")
    latest = jax.lax.cummax(jnp.where(valid, jnp.arange(T), -1))
    first = jnp.argmax(valid)
    held = meas.vision_pose[jnp.where(latest < 0, first, latest)]
    return held if camera_correction is None else compose(jnp.asarray(camera_correction, jnp.float64), held)
