"""The paper's vision-only baseline: hold the last tag pose."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._tracing import is_concrete
from jaxpush.measurements import Measurements


def vision_baseline(meas: Measurements) -> jax.Array:
    """Pose estimate (T, 3): the most recent valid tag pose at every tick.

    Ticks before the first valid tag take the first valid one (documented degradation).
    Raises ``ValueError`` if the log has no valid tag pose at all (when concrete).
    """
    valid = meas.vision_valid
    if is_concrete(valid) and not bool(np.any(np.asarray(valid))):
        raise ValueError("vision_baseline: the log has no valid tag pose")
    T = valid.shape[0]
    latest = jax.lax.cummax(jnp.where(valid, jnp.arange(T), -1))
    first = jnp.argmax(valid)
    return meas.vision_pose[jnp.where(latest < 0, first, latest)]
