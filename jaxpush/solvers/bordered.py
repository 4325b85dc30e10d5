"""A pose chain bordered by one global unknown: the camera's offset, shared by every tag.

The unknowns are the poses x (N, 3) and a planar transform c (3,) (m, m, rad) that every
slot's unary factors see through ``border(c, slot data)`` (the camera offset: the tag
poses composed with c, :func:`offset_tags`). A Gaussian prior ``½‖R(c − μ)‖²`` keeps c
where the data say nothing. The Gauss–Newton normal equations are block tridiagonal with
a 3-wide border::

    [ A   E ] [δx]   [g]
    [ Eᵀ  C ] [δc] = [h]

A (from the chain's terms) is block tridiagonal; E (N, 3, 3), ``E[k] = J_kᵀ J_c``, couples
each pose with c; C (3, 3) is c's own information (the factors' and the prior's). They are
solved with c ordered last (:func:`solve_bordered`): A is factored once for four
right-hand sides (g and E's three columns), then a 3 × 3 Schur complement
``S = C − EᵀA⁻¹E`` gives δc, and δx follows. O(N), like the chain alone. S⁻¹ is c's
covariance block at the solution, and S minus the prior's information is what the data
tell about c (:meth:`BorderedTerms.offset_information`).

A :class:`BorderedChain` has the methods Levenberg–Marquardt uses
(:mod:`jaxpush.solvers.lm`), with the variables the pair ``(poses, c)``.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxpush.geometry import compose
from jaxpush.solvers import blocktri
from jaxpush.solvers.chain import ChainTerms, PoseChain, _gram, _project, _reweighted, damp


def solve_bordered(D, B, E, C, g, h):
    """Solve ``[[A, E], [Eᵀ, C]] [x; c] = [g; h]``, A block tridiagonal.

    Args:
      D: ``(N, 3, 3)`` A's diagonal blocks; B: ``(N − 1, 3, 3)`` its upper off-diagonal
        blocks (``B[k] = A[k, k+1]``), as :func:`jaxpush.solvers.blocktri.solve` takes them.
      E: ``(N, 3, 3)`` the border, ``E[k]`` the block of pose k's rows and c's columns.
      C: ``(3, 3)`` c's block. g: ``(N, 3)``, h: ``(3,)`` the right-hand side.

    Returns:
      ``(x (N, 3), c (3,), S (3, 3))``, S = C − EᵀA⁻¹E the Schur complement (c's block of
      the inverse is S⁻¹). One factorisation of A serves the four solves: under ``vmap``
      over the right-hand sides, D and B are not batched.
    """
    rhs = jnp.concatenate([g[None], jnp.moveaxis(E, -1, 0)])  # (4, N, 3): g, then E's columns
    solved = jax.vmap(lambda r: blocktri.solve(D, B, r))(rhs)
    y, Z = solved[0], solved[1:]  # y = A⁻¹g, Z[j] = A⁻¹E[:, :, j]
    S = C - jnp.einsum("kai,jka->ij", E, Z)
    S = 0.5 * (S + S.T)
    c = jnp.linalg.solve(S, h - jnp.einsum("kai,ka->i", E, y))
    return y - jnp.einsum("jka,j->ka", Z, c), c, S


def offset_tags(c, slot):
    """The slot data with its tag pose seen through the camera offset c (3,):
    ``compose(c, tag)`` (the tag poses are zero where none arrived, and masked there)."""
    return eqx.tree_at(lambda s: s.tick.vision_pose, slot, compose(c, slot.tick.vision_pose))


class BorderedTerms(eqx.Module):
    """The normal-equation terms of a :class:`BorderedChain` at ``(poses, c)``: the chain's
    own ``chain`` (:class:`jaxpush.solvers.chain.ChainTerms`, with c's effect on the slots),
    the border ``E`` (N, 3, 3), c's block ``C`` (3, 3) and gradient ``h`` (3,) (factors and
    prior), the prior's information ``prior_information`` (3, 3) and cost ``prior_cost`` ()."""

    chain: ChainTerms
    E: jax.Array
    C: jax.Array
    h: jax.Array
    prior_information: jax.Array
    prior_cost: jax.Array

    def total_cost(self):
        """The robust cost () at these terms' variables, the prior on c included."""
        return self.chain.total_cost() + self.prior_cost

    def damped_step(self, damping):
        """The Levenberg–Marquardt step ``(δx (N, 3), δc (3,))`` of the Marquardt-damped
        bordered system (A's and C's diagonals both scaled by 1 + λ)."""
        D, B, g, _ = self.chain.assemble()
        dx, dc, _ = solve_bordered(damp(D, damping), B, self.E, damp(self.C[None], damping)[0], g, self.h)
        return dx, dc

    def offset_covariance(self):
        """(3, 3) c's marginal covariance, S⁻¹ of the undamped system (rad and m)."""
        D, B, g, _ = self.chain.assemble()
        return jnp.linalg.inv(solve_bordered(D, B, self.E, self.C, g, self.h)[2])

    def offset_information(self):
        """(3, 3) the information on c from the data alone: the Schur complement S less the
        prior's information (zero along a direction the data do not observe)."""
        D, B, g, _ = self.chain.assemble()
        return solve_bordered(D, B, self.E, self.C, g, self.h)[2] - self.prior_information


class BorderedChain(eqx.Module):
    """A :class:`jaxpush.solvers.chain.PoseChain` whose unary factors also see a global c (3,):

    - ``chain``: the chain, its ``unary_data`` as stored (c = 0 applied to nothing);
    - ``border`` (static): ``border(c, slot) -> slot``, the slot data as the unary factors
      see them with c (:func:`offset_tags`);
    - ``prior_mean`` (3,) and ``prior_sqrt_info`` (3, 3): the Gaussian prior on c.

    Variables are ``(poses (N, 3), c (3,))``. c enters the unary factors only.
    """

    chain: PoseChain
    prior_mean: jax.Array
    prior_sqrt_info: jax.Array
    border: Callable = eqx.field(static=True, default=offset_tags)

    def at(self, c) -> PoseChain:
        """The plain chain with c applied to every slot."""
        data = jax.vmap(self.border, in_axes=(None, 0))(c, self.chain.unary_data)
        return eqx.tree_at(lambda ch: ch.unary_data, self.chain, data)

    def _prior(self, c):
        R = self.prior_sqrt_info
        information = R.T @ R
        r = R @ (c - self.prior_mean)
        return information, information @ (c - self.prior_mean), 0.5 * jnp.sum(r**2)

    def _border_terms(self, x, slot, c):
        """One slot's ``(E (3, 3), C (3, 3), h (3,))`` from its unary residual rows, with the
        same IRLS weights as the chain's own terms."""
        chain = self.chain

        def rows(x, c):
            r, k = chain.unary(x, self.border(c, slot), chain.shared)
            return r, (r, k)

        (J_x, J_c), (r, k) = jax.jacfwd(rows, argnums=(0, 1), has_aux=True)(x, c)
        r, J_x, J_c, _ = _reweighted(r, k, J_x, J_c)
        return _gram(J_x, J_c), _gram(J_c, J_c), _project(J_c, r)

    def terms(self, variables) -> BorderedTerms:
        """:class:`BorderedTerms` at ``variables = (poses (N, 3), c (3,))``."""
        poses, c = variables
        chain_terms = self.at(c).terms(poses)
        E, C, h = jax.vmap(self._border_terms, in_axes=(0, 0, None))(poses, self.chain.unary_data, c)
        information, prior_gradient, prior_cost = self._prior(c)
        return BorderedTerms(chain_terms, E, jnp.sum(C, 0) + information, jnp.sum(h, 0) + prior_gradient,
                             information, prior_cost)

    def cost(self, variables) -> jax.Array:
        """Total robust cost () at ``(poses, c)``, the prior on c included."""
        poses, c = variables
        return self.at(c).cost(poses) + self._prior(c)[2]

