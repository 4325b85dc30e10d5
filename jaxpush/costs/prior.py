"""Stationary prior S (paper eq. 4) and the Gaussian pose prior used for initialisation and marginalisation.

:func:`stationary_residual` and :func:`pose_prior_residual` are the references; the
``_*_linearized`` kernels the solvers run return the same residual with its closed-form
Jacobians with respect to the poses (columns x, y, θ), for one factor (callers
``jax.vmap`` them).
"""

import jax.numpy as jnp

from jaxpush.geometry import pose_difference, relative


def stationary_residual(previous, current):
    """S of eq. 4: the pose ``x_t`` in the frame of ``x_{t−1}`` (poses (3,)) -> (3,) (m, m, rad).

    Departure from the paper's world-frame ``x_t − x_{t−1}``: expressed in the previous
    object frame, so that it does not depend on where the object is or which way it faces
    (its σ are along and across the object's own axes). Zero when the object did not move.
    """
    return relative(previous, current)


def _stationary_linearized(previous, current):
    """:func:`stationary_residual` and its Jacobians, for poses ``previous``, ``current`` (3,) (m, m, rad).

    Returns ``(r, J_prev, J_cur)``: ``r`` (3,) (m, m, rad); ``J_prev`` = ∂r/∂previous and
    ``J_cur`` = ∂r/∂current (3, 3). With r_xy = R_aᵀ(t_b − t_a) and r_θ = wrap(θ_b − θ_a):
    ∂r_xy/∂t_b = R_aᵀ, ∂r_xy/∂t_a = −R_aᵀ, ∂r_xy/∂θ_a = −Jrot r_xy = (r_y, −r_x),
    ∂r_θ/∂θ_b = 1 = −∂r_θ/∂θ_a.
    """
    r = stationary_residual(previous, current)
    cos, sin = jnp.cos(previous[2]), jnp.sin(previous[2])
    zero, one = jnp.zeros_like(cos), jnp.ones_like(cos)
    j_cur = jnp.stack([jnp.stack([cos, sin, zero]), jnp.stack([-sin, cos, zero]), jnp.stack([zero, zero, one])])
    j_prev = jnp.stack([jnp.stack([-cos, -sin, r[1]]), jnp.stack([sin, -cos, -r[0]]),
                        jnp.stack([zero, zero, -one])])
    return r, j_prev, j_cur


def pose_prior_residual(pose, mean):
    """Residual ``wrap(x − μ)`` (3,) of a Gaussian prior with mean ``mean`` (3,) (not a paper
    equation: the prior on the first pose, and the window's marginalisation prior)."""
    return pose_difference(pose, mean)
