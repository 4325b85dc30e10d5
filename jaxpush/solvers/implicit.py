"""Differentiating through a least-squares solution by the implicit function theorem.

At a minimiser x* of ``cost(x, θ)`` the gradient vanishes, so for a cotangent x̄ the
vector-Jacobian product is ``θ̄ = −∂_θ[∇ₓcost(x*, θ) · u]`` with ``H u = x̄`` and H the
Hessian of the cost at x*. H is block tridiagonal (every factor touches one pose or two
neighbours); its blocks come from 9 Hessian-vector products with poses coloured mod 3,
and u from the same block solve as the forward pass. No iteration is unrolled.

Where H is not positive definite at the returned poses (its block solve is not finite),
the solver stopped at no strict minimum: at a kink of the cost (the closest boundary point
of a polygon moves at a different rate on an edge than at a vertex, so the contact rows'
derivative jumps there and Levenberg–Marquardt stalls with its damping high) or at a
saddle. The implicit function theorem then has nothing to differentiate, and u is solved
with the Gauss–Newton matrix JᵀJ at those poses instead (positive semi-definite; the
matrix Levenberg–Marquardt itself stepped with), the usual Gauss–Newton approximation of
the implicit gradient. Where both are singular the gradient is not finite.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxpush.solvers import blocktri
from jaxpush.solvers.chain import PoseChain


def hessian_blocks(f: Callable, x):
    """Block-tridiagonal Hessian of a scalar ``f(x)`` at ``x`` (N, 3): ``D`` (N, 3, 3), ``B`` (N−1, 3, 3).

    Valid when f couples only neighbouring poses; uses 9 forward-over-reverse products.
    """
    N = x.shape[0]
    colour = jnp.arange(N) % 3
    probes = jnp.stack([(colour == c)[:, None] * jnp.eye(3)[j] for c in range(3) for j in range(3)])
    grad_f = jax.grad(f)
    hv = jax.vmap(lambda v: jax.jvp(grad_f, (x,), (v,))[1])(probes).reshape(3, 3, N, 3)  # [c, j, k, a]
    k = jnp.arange(N)
    D = jnp.transpose(hv[colour[k], :, k, :], (0, 2, 1))  # D[k, a, j] = hv[c(k), j, k, a]
    B = jnp.transpose(hv[colour[k[1:]], :, k[:-1], :], (0, 2, 1))  # B[k, a, j] = hv[c(k+1), j, k, a]
    D = 0.5 * (D + jnp.swapaxes(D, -1, -2))
    return D, B


def solve_implicit(chain: PoseChain, poses0, solver):
    """``solver(chain, poses0) -> LMResult``, with gradients w.r.t. ``chain``'s float leaves
    by the implicit function theorem at the returned poses.

    The initial guess and the solver settings get no gradient: a minimiser does not depend
    on where the iterations started. Differentiate ``result.poses`` only; recompute the
    cost from them (``chain.cost(result.poses)``) to differentiate it.
    """
    return _solve(chain, jax.lax.stop_gradient(poses0), jax.lax.stop_gradient(solver))


@eqx.filter_custom_vjp
def _solve(chain: PoseChain, poses0, solver):
    return solver(chain, poses0)


@_solve.def_fwd
def _fwd(perturbed, chain, poses0, solver):
    result = solver(chain, poses0)
    return result, (result.poses, result.terms)


@_solve.def_bwd
def _bwd(residuals, grad_result, perturbed, chain, poses0, solver):
    poses, terms = residuals
    poses_bar = grad_result.poses
    diff, static = eqx.partition(chain, eqx.is_inexact_array)
    if poses_bar is None:
        return jax.tree.map(lambda _: None, diff)
    D, B = hessian_blocks(chain.cost, poses)
    u = blocktri.solve(D, B, poses_bar)

    def gauss_newton(_):  # JᵀJ at the returned poses, where H is not positive definite
        D_gn, B_gn, _, _ = terms.assemble()
        return blocktri.solve(D_gn, B_gn, poses_bar)

    u = jax.lax.cond(jnp.all(jnp.isfinite(u)), lambda _: u, gauss_newton, None)
    # a zero cotangent has a zero product, also where H cannot be factored (a solve that did
    # not converge, its loss held out of a gradient by stop_gradient): no 0·NaN
    u = jnp.where(jnp.any(poses_bar != 0), u, 0.0)

    def directional_gradient(diff):
        return jax.jvp(eqx.combine(diff, static).cost, (poses,), (u,))[1]

    return jax.tree.map(jnp.negative, jax.grad(directional_gradient)(diff))
