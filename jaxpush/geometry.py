"""SE(2) helpers on poses ``(x, y, theta)`` in metres and radians.

All functions are pure JAX, broadcast over leading axes and are differentiable.
Angles stored in poses are not wrapped; angles produced as *differences* are
wrapped to ``[-pi, pi)``.
"""

from __future__ import annotations

import jax.numpy as jnp


def wrap(angle):
    """Wrap angles (rad, any shape) to ``[-pi, pi)``; derivative 1 almost everywhere."""
    return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def rotation(theta):
    """Rotation matrices ``(..., 2, 2)`` for angles ``(...)`` in rad."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


def rotate(theta, v):
    """Rotate vectors ``v (..., 2)`` by ``theta (...)`` (object to world for a pose angle)."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def unrotate(theta, v):
    """Rotate vectors ``v (..., 2)`` by ``-theta`` (world to object for a pose angle)."""
    return rotate(-theta, v)


def compose(a, b):
    """Pose ``a ∘ b``: ``b (..., 3)`` given in the frame of ``a (..., 3)``, returned in a's parent frame."""
    xy = a[..., :2] + rotate(a[..., 2], b[..., :2])
    return jnp.concatenate([xy, (a[..., 2] + b[..., 2])[..., None]], -1)


def relative(a, b):
    """Pose of ``b`` expressed in the frame of ``a`` (``a⁻¹ ∘ b``), angle wrapped; shapes ``(..., 3)``."""
    xy = unrotate(a[..., 2], b[..., :2] - a[..., :2])
    return jnp.concatenate([xy, wrap(b[..., 2] - a[..., 2])[..., None]], -1)


def to_object(pose, points):
    """World points ``(..., 2)`` expressed in the object frame of ``pose (3,)``."""
    if points.ndim > pose.ndim:
        return unrotate(pose[..., None, 2], points - pose[..., None, :2])
    return unrotate(pose[..., 2], points - pose[..., :2])


def safe_norm(v, axis=-1):
    """Euclidean norm over ``axis``, with a gradient of 0 (not NaN) at the zero vector."""
    sq = jnp.sum(v * v, axis=axis)
    nonzero = sq > 0.0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def safe_unit(v, axis=-1):
    """``v / ‖v‖`` over ``axis``; the zero vector maps to zero (finite derivatives)."""
    n = safe_norm(v, axis)
    return v / jnp.expand_dims(jnp.where(n > 0.0, n, 1.0), axis)


def pose_difference(a, b):
    """World-frame difference ``a − b`` with the angle wrapped; shapes ``(..., 3)``."""
    return jnp.concatenate([a[..., :2] - b[..., :2], wrap(a[..., 2] - b[..., 2])[..., None]], -1)
