"""A chain of planar poses with unary and binary factors, and its Gauss–Newton linearisation.

A :class:`PoseChain` is defined by two residual functions, evaluated for every slot:

- ``unary(x_k, data_k, shared) -> (residuals (Gu, 3), huber (Gu,))``, for ``k = 0..N−1``;
- ``binary(x_{k−1}, x_k, data_k, shared) -> (residuals (Gb, 3), huber (Gb,))``, ``k = 1..N−1``.

Residuals are whitened (unit covariance) and already multiplied by their masks; each row of
3 is one factor with its own Huber threshold. Quadratic unary factors whose Jacobian is a
shared matrix (a Gaussian pose prior) may instead come from an optional
``unary_quadratic(x_k, data_k, shared) -> (JᵀJ (3, 3), Jᵀr (3,), cost ())``, added to each
slot's terms as they are: cheaper than rows, which pay for reweighting and products per slot. Optionally ``unary_linearized`` and
``binary_linearized`` return the same residuals together with closed-form Jacobians
(``(r, k, J)`` and ``(r, k, J_prev, J_cur)``, each J (G, 3, 3)); without them the Jacobians
come from ``jax.jacfwd``. Because every factor touches one pose or two neighbours, the
normal equations are block tridiagonal with 3x3 blocks, built in O(N) from per-slot
:class:`ChainTerms`.

The cost is ``Σ ρ(‖r‖)`` over all factors (½‖r‖² for a quadratic factor, as in GTSAM).
"""

from __future__ import annotations

from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxpush.noise import huber_loss, huber_sqrt_weight
from jaxpush.solvers import blocktri


def damp(D, damping):
    """Marquardt-damped diagonal blocks ``D + λ·diag(D)`` (N, 3, 3), with a tiny floor on diag(D)."""
    diag = jnp.diagonal(D, axis1=-2, axis2=-1)
    return D + damping * jax.vmap(jnp.diag)(jnp.maximum(diag, 1e-12))



def _reweighted(residuals, thresholds, *jacobians):
    """IRLS: scale each factor's residual (G, 3) and Jacobians (G, 3, 3) by √w; also its cost."""
    sq = jnp.sum(residuals**2, axis=-1)
    w = huber_sqrt_weight(sq, thresholds)
    cost = jnp.sum(huber_loss(sq, thresholds))
    return (w[:, None] * residuals, *(w[:, None, None] * J for J in jacobians), cost)


# The two products below are written out entry by entry: under ``vmap`` over the window the
# sums are elementwise over (N,) arrays that XLA fuses with the reweighting, where an einsum
# is a batch of N tiny matrix products (measurably slower on the CPU, benchmarks/latency.py).
def _gram(P, Q):
    """``Σ_g P_gᵀ Q_g`` for P, Q (G, 3, 3)."""
    G = P.shape[0]
    return jnp.stack([jnp.stack([sum(P[g, i, a] * Q[g, i, b] for g in range(G) for i in range(3))
                                 for b in range(3)]) for a in range(3)])


def _project(P, r):
    """``Σ_g P_gᵀ r_g`` for P (G, 3, 3), r (G, 3)."""
    G = P.shape[0]
    return jnp.stack([sum(P[g, i, a] * r[g, i] for g in range(G) for i in range(3)) for a in range(3)])


class ChainTerms(eqx.Module):
    """Normal-equation contributions per slot and per link, at some poses.

    Unary (leading N): ``H`` (N, 3, 3) = JᵀJ, ``g`` (N, 3) = Jᵀr, ``cost`` (N,).
    Links (leading N−1, between poses k and k+1): ``Haa``, ``Hab``, ``Hbb`` (N−1, 3, 3),
    ``ga``, ``gb`` (N−1, 3), ``link_cost`` (N−1,).
    """

    H: jax.Array
    g: jax.Array
    cost: jax.Array
    Haa: jax.Array
    Hab: jax.Array
    Hbb: jax.Array
    ga: jax.Array
    gb: jax.Array
    link_cost: jax.Array

    def assemble(self):
        """Block-tridiagonal system ``(D (N,3,3), B (N−1,3,3), g (N,3), cost ())``, ``B[k] = H[k, k+1]``."""
        zero = jnp.zeros((1, 3, 3))
        D = self.H + jnp.concatenate([self.Haa, zero]) + jnp.concatenate([zero, self.Hbb])
        g = self.g + jnp.concatenate([self.ga, zero[:, 0]]) + jnp.concatenate([zero[:, 0], self.gb])
        return D, self.Hab, g, jnp.sum(self.cost) + jnp.sum(self.link_cost)

    def total_cost(self):
        """The robust cost () these terms were computed at."""
        return jnp.sum(self.cost) + jnp.sum(self.link_cost)

    def damped_step(self, damping):
        """The Levenberg–Marquardt step (N, 3): the solution of the Marquardt-damped system
        ``(D + λ·diag(D)) δ = g`` (:func:`damp`) for damping λ ()."""
        D, B, g, _ = self.assemble()
        return blocktri.solve(damp(D, damping), B, g)


class PoseChain(eqx.Module):
    """N poses (N, 3) linked by unary and binary factors (see the module docstring).

    ``unary_data`` has a leading axis of N, ``binary_data`` of N−1 (entry ``k−1`` belongs to
    the factor between poses ``k−1`` and ``k``); ``shared`` is passed to every factor.
    All three are pytrees whose float leaves may be differentiated.
    """

    unary: Callable = eqx.field(static=True)
    binary: Callable = eqx.field(static=True)
    unary_data: Any
    binary_data: Any
    shared: Any
    unary_linearized: Callable | None = eqx.field(static=True, default=None)
    binary_linearized: Callable | None = eqx.field(static=True, default=None)
    unary_quadratic: Callable | None = eqx.field(static=True, default=None)

    def unary_terms(self, x, data):
        """Normal-equation terms of one slot's unary factors at pose x (3,): ``(JᵀJ (3,3), Jᵀr (3,), cost)``."""
        H, g, cost = self.robust_unary_terms(x, data)
        if self.unary_quadratic is None:
            return H, g, cost
        Hq, gq, cq = self.quadratic_unary_terms(x, data)
        return H + Hq, g + gq, cost + cq

    def robust_unary_terms(self, x, data):
        """The part of :meth:`unary_terms` that comes from the residual rows (reweighted),
        without ``unary_quadratic``."""
        if self.unary_linearized is not None:
            r, k, J = self.unary_linearized(x, data, self.shared)
        else:
            def f(x):
                r, k = self.unary(x, data, self.shared)
                return r, (r, k)
            J, (r, k) = jax.jacfwd(f, has_aux=True)(x)
        r, J, cost = _reweighted(r, k, J)
        return _gram(J, J), _project(J, r), cost

    def quadratic_unary_terms(self, x, data):
        """The ``unary_quadratic`` part of :meth:`unary_terms` (zeros without one)."""
        if self.unary_quadratic is None:
            return jnp.zeros((3, 3), x.dtype), jnp.zeros((3,), x.dtype), jnp.zeros((), x.dtype)
        return self.unary_quadratic(x, data, self.shared)

    def binary_terms(self, xa, xb, data):
        """Terms of one link: ``(Haa, Hab, Hbb, ga, gb, cost)`` with ``Hab = J_aᵀ J_b``."""
        if self.binary_linearized is not None:
            r, k, Ja, Jb = self.binary_linearized(xa, xb, data, self.shared)
        else:
            def f(xa, xb):
                r, k = self.binary(xa, xb, data, self.shared)
                return r, (r, k)
            (Ja, Jb), (r, k) = jax.jacfwd(f, argnums=(0, 1), has_aux=True)(xa, xb)
        r, Ja, Jb, cost = _reweighted(r, k, Ja, Jb)
        return _gram(Ja, Ja), _gram(Ja, Jb), _gram(Jb, Jb), _project(Ja, r), _project(Jb, r), cost

    def terms(self, poses) -> ChainTerms:
        """Per-slot and per-link terms at ``poses`` (N, 3)."""
        H, g, c = jax.vmap(self.unary_terms)(poses, self.unary_data)
        Haa, Hab, Hbb, ga, gb, cb = jax.vmap(self.binary_terms)(poses[:-1], poses[1:], self.binary_data)
        return ChainTerms(H, g, c, Haa, Hab, Hbb, ga, gb, cb)

    def linearize(self, poses):
        """Gauss–Newton system at ``poses`` (N, 3): ``D`` (N, 3, 3), ``B`` (N−1, 3, 3) with
        ``B[k] = H[k, k+1]``, ``g`` (N, 3) the gradient of the cost, and the cost ()."""
        return self.terms(poses).assemble()

    def cost(self, poses):
        """Total robust cost () at ``poses`` (N, 3)."""
        def unary_cost(x, d):
            r, k = self.unary(x, d, self.shared)
            cost = jnp.sum(huber_loss(jnp.sum(r**2, -1), k))
            return cost if self.unary_quadratic is None else cost + self.quadratic_unary_terms(x, d)[2]

        def binary_cost(xa, xb, d):
            r, k = self.binary(xa, xb, d, self.shared)
            return jnp.sum(huber_loss(jnp.sum(r**2, -1), k))

        return (jnp.sum(jax.vmap(unary_cost)(poses, self.unary_data))
                + jnp.sum(jax.vmap(binary_cost)(poses[:-1], poses[1:], self.binary_data)))
