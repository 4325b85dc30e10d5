"""Argument checks shared by the estimators' entry points, each error naming the argument.

They run on the Python side, before any tracing: types, shapes and (on concrete values)
the finiteness of given poses and the plausibility of the force units. Values that are
traced (the caller's own ``jit``/``vmap``) are masked inside the solvers instead
(:meth:`jaxpush.Measurements.without_faults`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._tracing import is_concrete
from jaxpush.measurements import Measurements
from jaxpush.params import Params


def check_log_arguments(where: str, meas, params) -> int:
    """T, after checking that ``meas`` is a :class:`Measurements` log of T ≥ 1 ticks and
    ``params`` a :class:`Params` (``TypeError`` / ``ValueError`` naming ``where`` and the
    argument); warns when the forces look off by orders of magnitude."""
    if not isinstance(meas, Measurements):
        raise TypeError(f"{where}: meas must be a jaxpush.Measurements; got {type(meas).__name__}")
    if not isinstance(params, Params):
        raise TypeError(f"{where}: params must be a jaxpush.Params; got {type(params).__name__}")
    T = meas.require_log(where)
    meas.warn_force_units(params.max_force, params.contact_threshold, where)
    return T


def as_pose(value, name: str, where: str) -> jax.Array:
    """``value`` as a float64 pose (3,) (m, m, rad); ``ValueError`` naming ``where`` and ``name``
    for another shape or, when concrete, a value that is not finite."""
    pose = jnp.asarray(value, jnp.float64)
    if pose.shape != (3,):
        raise ValueError(f"{where}: {name} must be a pose of shape (3,) (x m, y m, theta rad); got shape {pose.shape}")
    if is_concrete(pose) and not np.isfinite(np.asarray(pose)).all():
        raise ValueError(f"{where}: {name} must be finite; got {np.asarray(pose)}")
    return pose
