"""Time alignment of sampled streams (NumPy): zero-order hold and pose interpolation.

Shared by the simulator's sensor models and the log readers, which both turn streams
sampled at their own times into values at the estimator's ticks. Times are seconds.
"""

from __future__ import annotations

import numpy as np


def zero_order_hold_index(t_ticks, t_samples) -> np.ndarray:
    """Index (T,) of the newest sample with ``t_samples <= t_ticks``, or -1 before the first sample.

    ``t_samples`` (M,) must be non-decreasing.
    """
    return np.searchsorted(np.asarray(t_samples), np.asarray(t_ticks), side="right") - 1


def interpolate_poses(t_query, t, poses) -> np.ndarray:
    """Poses (Q, 3) at times ``t_query`` (Q,) by linear interpolation of ``poses`` (M, 3) at ``t`` (M,).

    The yaw must be unwrapped (continuous); queries outside ``t`` clamp to the ends.
    """
    t_query = np.asarray(t_query, np.float64)
    poses = np.asarray(poses, np.float64)
    return np.stack([np.interp(t_query, t, poses[:, k]) for k in range(3)], axis=-1)
