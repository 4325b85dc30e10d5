"""Numerically safe helpers shared by the costs (finite values and gradients at zero)."""

import jax.numpy as jnp


def safe_unit2(x, y):
    """``(x, y) / ‖(x, y)‖`` for scalars, as :func:`jaxpush.geometry.safe_unit`: zero maps
    to zero, with finite derivatives."""
    sq = x * x + y * y
    nonzero = sq > 0.0
    norm = jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)
    div = jnp.where(norm > 0.0, norm, 1.0)
    return x / div, y / div


def computed_once(*values):
    """``values`` (scalars) unchanged, but computed once: a speed device, no maths.

    XLA on the CPU re-derives cheap elementwise values, trigonometry included, inside every
    fusion that reads them (it drops ``optimization_barrier`` before fusing), so a value
    read by several outputs (a residual and its Jacobian) is computed several times, and,
    with FMA contraction decided per fusion, not always to the same last bit. A matrix
    product is not fused: the values come out of ``stack(values) @ I`` materialised, each
    exactly (times 1 plus the others times 0, for finite values). The identity must be
    built by ``jnp.eye``: with a NumPy constant XLA sees it and simplifies the product away.
    Measured with jax 0.10.2 on the CPU; the results do not depend on it.
    """
    out = jnp.dot(jnp.stack(values), jnp.eye(len(values), dtype=values[0].dtype))
    return tuple(out[i] for i in range(len(values)))


def safe_atan2(y, x):
    """``atan2(y, x)`` (rad), but 0 with zero derivatives at ``x = y = 0`` (where ``atan2``'s
    derivative is 0/0)."""
    ok = x * x + y * y > 0.0
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)
