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

from jaxpush.costs.prior import pose_prior_residual
from jaxpush.geometry import compose
from jaxpush.solvers import blocktri
from jaxpush.solvers.chain import ChainTerms, PoseChain, _gram, _project, _reweighted, damp


def solve_bordered(D, B, E, C, g, h, keep=None):
    """Solve ``[[A, E], [Eᵀ, C]] [x; c] = [g; h]``, A block tridiagonal.

    Args:
      D: ``(N, 3, 3)`` A's diagonal blocks; B: ``(N − 1, 3, 3)`` its upper off-diagonal
        blocks (``B[k] = A[k, k+1]``), as :func:`jaxpush.solvers.blocktri.solve` takes them.
      E: ``(N, 3, 3)`` the border, ``E[k]`` the block of pose k's rows and c's columns.
      C: ``(3, 3)`` c's block. g: ``(N, 3)``, h: ``(3,)`` the right-hand side.
      keep: None, or ``keep(S) -> P (3, 3)``: c is replaced by ``P c`` (a projection onto the
        directions c may move in, :func:`observable_projector`) and x solved for that c.

    Returns:
      ``(x (N, 3), c (3,), S (3, 3))``, S = C − EᵀA⁻¹E the Schur complement (c's block of
      the inverse is S⁻¹). One factorisation of A serves the four solves: under ``vmap``
      over the right-hand sides, D and B are not batched.
    """
    y, Z, S = _eliminate(D, B, E, C, g)
    c = jnp.linalg.solve(S, h - jnp.einsum("kai,ka->i", E, y))
    if keep is not None:
        c = keep(S) @ c
    return y - jnp.einsum("jka,j->ka", Z, c), c, S


def _eliminate(D, B, E, C, g):
    """``(A⁻¹g (N, 3), Z (3, N, 3), S (3, 3))`` with ``Z[j] = A⁻¹E[:, :, j]`` and the Schur
    complement ``S = C − EᵀA⁻¹E``: one factorisation of A for the four right-hand sides."""
    rhs = jnp.concatenate([g[None], jnp.moveaxis(E, -1, 0)])  # (4, N, 3): g, then E's columns
    solved = jax.vmap(lambda r: blocktri.solve(D, B, r))(rhs)
    y, Z = solved[0], solved[1:]
    S = C - jnp.einsum("kai,jka->ij", E, Z)
    return y, Z, 0.5 * (S + S.T)


def last_covariance(D, B, E, C):
    """``(Σ_last (3, 3), S (3, 3))``: the marginal covariance of the last pose of the
    bordered system ``[[A, E], [Eᵀ, C]]`` (A block tridiagonal as in :func:`solve_bordered`)
    and c's Schur complement S. The pose block of the inverse is ``A⁻¹ + A⁻¹E S⁻¹ EᵀA⁻¹``:
    the chain's own marginal widened by what the uncertain c adds."""
    zero = jnp.zeros(D.shape[:1] + (3,), D.dtype)
    _, chain_last = blocktri.solve_with_last_covariance(D, B, zero)
    _, Z, S = _eliminate(D, B, E, C, zero)
    M = Z[:, -1, :].T  # (A⁻¹E) of the last pose, (3, 3)
    covariance = chain_last + M @ jnp.linalg.solve(S, M.T)
    return 0.5 * (covariance + covariance.T), S


def observable_projector(S, reference_information, min_ratio):
    """(3, 3) the projection that keeps c's directions observed by the data.

    The data's information on c is ``S − reference_information`` (S: c's Schur complement;
    the reference: what is not data, the prior). In the coordinates that whiten the
    reference (``u = Lᵀc``, ``LLᵀ`` the reference), the data's information has eigenvalues
    μᵢ, each the data's information along a direction in units of the prior's; a direction
    with μᵢ < ``min_ratio`` is held fixed (its component of a step removed), the others
    pass unchanged. All directions observed: the identity; none: zero."""
    L = jnp.linalg.cholesky(reference_information)
    whiten = lambda M: jax.scipy.linalg.solve_triangular(L, M, lower=True)  # noqa: E731  L⁻¹M
    data = whiten(whiten(S - reference_information).T)  # L⁻¹ (S − ref) L⁻ᵀ, symmetric
    mu, V = jnp.linalg.eigh(0.5 * (data + data.T))
    kept = (V * (mu >= min_ratio)) @ V.T
    return jax.scipy.linalg.solve_triangular(L.T, kept @ L.T, lower=False)  # L⁻ᵀ kept Lᵀ


def offset_tags(c, slot):
    """The slot data with its tag pose seen through the camera offset c (3,):
    ``compose(c, tag)`` (the tag poses are zero where none arrived, and masked there)."""
    return eqx.tree_at(lambda s: s.tick.vision_pose, slot, compose(c, slot.tick.vision_pose))


class BorderedTerms(eqx.Module):
    """The normal-equation terms of a :class:`BorderedChain` at ``(poses, c)``: the chain's
    own ``chain`` (:class:`jaxpush.solvers.chain.ChainTerms`, with c's effect on the slots
    and a joint prior's pose block), the border ``E`` (N, 3, 3), c's block ``C`` (3, 3) and
    gradient ``h`` (3,) (factors and prior), the prior's cost ``prior_cost`` (), the
    ``reference_information`` (3, 3) on c that is not the data's (the prior's own), and
    ``min_ratio`` (static): None, or the observability guard of :meth:`damped_step`."""

    chain: ChainTerms
    E: jax.Array
    C: jax.Array
    h: jax.Array
    reference_information: jax.Array
    prior_cost: jax.Array
    min_ratio: float | None = eqx.field(static=True, default=None)

    def total_cost(self):
        """The robust cost () at these terms' variables, the prior on c included."""
        return self.chain.total_cost() + self.prior_cost

    def damped_step(self, damping):
        """The Levenberg–Marquardt step ``(δx (N, 3), δc (3,))`` of the Marquardt-damped
        bordered system (A's and C's diagonals both scaled by 1 + λ). With ``min_ratio``, δc
        has no component along a direction the data observe less than ``min_ratio`` times
        the reference (:func:`observable_projector`, on the damped Schur complement), so an
        unobserved direction of c stays where it is."""
        D, B, g, _ = self.chain.assemble()
        keep = None if self.min_ratio is None else (
            lambda S: observable_projector(S, self.reference_information, self.min_ratio))
        dx, dc, _ = solve_bordered(damp(D, damping), B, self.E, damp(self.C[None], damping)[0], g, self.h, keep)
        return dx, dc

    def schur(self):
        """(3, 3) c's Schur complement S of the undamped system: S⁻¹ is c's marginal
        covariance (m² and rad²), ``S − reference_information`` the data's information."""
        D, B, g, _ = self.chain.assemble()
        return solve_bordered(D, B, self.E, self.C, g, self.h)[2]

    def offset_covariance(self):
        """(3, 3) c's marginal covariance, S⁻¹ of the undamped system (m² and rad²)."""
        return jnp.linalg.inv(self.schur())

    def offset_information(self):
        """(3, 3) the information on c from the data alone: the Schur complement S less the
        reference information (zero along a direction the data do not observe)."""
        return self.schur() - self.reference_information


class BorderedChain(eqx.Module):
    """A :class:`jaxpush.solvers.chain.PoseChain` whose unary factors also see a global c (3,):

    - ``chain``: the chain, its ``unary_data`` as stored (c = 0 applied to nothing);
    - ``border`` (static): ``border(c, slot) -> slot``, the slot data as the unary factors
      see them with c (:func:`offset_tags`);
    - ``prior_mean`` and ``prior_sqrt_info``: a Gaussian prior ``½‖R(v − μ)‖²``, on c alone
      ((3,), (3, 3)), or with ``joint_slot`` () on the pair v = (pose of that slot, c) ((6,),
      (6, 6); the pose part's angle difference wrapped): the window's marginalisation prior,
      which couples its oldest pose with c;
    - ``reference_sqrt_info`` (3, 3): the square root of the information on c that is not
      the data's, the guard's and :meth:`BorderedTerms.offset_information`'s reference (None:
      the prior's, which holds for a prior on c alone);
    - ``min_ratio`` (static): None, or the observability guard (:meth:`BorderedTerms.damped_step`).

    Variables are ``(poses (N, 3), c (3,))``. c enters the unary factors and the prior only.
    """

    chain: PoseChain
    prior_mean: jax.Array
    prior_sqrt_info: jax.Array
    border: Callable = eqx.field(static=True, default=offset_tags)
    joint_slot: jax.Array | None = None
    reference_sqrt_info: jax.Array | None = None
    min_ratio: float | None = eqx.field(static=True, default=None)

    def at(self, c) -> PoseChain:
        """The plain chain with c applied to every slot."""
        data = jax.vmap(self.border, in_axes=(None, 0))(c, self.chain.unary_data)
        return eqx.tree_at(lambda ch: ch.unary_data, self.chain, data)

    def _prior(self, poses, c):
        """The prior's information (3, 3) or (6, 6), gradient (3,) or (6,) and cost () at
        the variables (with ``joint_slot``, in the pair (pose of that slot, c))."""
        R = self.prior_sqrt_info
        information = R.T @ R
        if self.joint_slot is None:
            d = c - self.prior_mean
        else:
            d = jnp.concatenate([pose_prior_residual(poses[self.joint_slot], self.prior_mean[:3]),
                                 c - self.prior_mean[3:]])
        r = R @ d
        return information, information @ d, 0.5 * jnp.sum(r**2)

    def border_terms(self, x, slot, c):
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
        E, C, h = jax.vmap(self.border_terms, in_axes=(0, 0, None))(poses, self.chain.unary_data, c)
        information, gradient, prior_cost = self._prior(poses, c)
        if self.joint_slot is None:
            C_prior, h_prior, reference = information, gradient, information
        else:  # the pose block on the joint slot's terms, the cross block on its border
            at_slot = (jnp.arange(poses.shape[0]) == self.joint_slot).astype(poses.dtype)
            chain_terms = eqx.tree_at(lambda t: (t.H, t.g), chain_terms,
                                      (chain_terms.H + at_slot[:, None, None] * information[:3, :3],
                                       chain_terms.g + at_slot[:, None] * gradient[:3]))
            E = E + at_slot[:, None, None] * information[:3, 3:]
            C_prior, h_prior = information[3:, 3:], gradient[3:]
            reference = None
        if self.reference_sqrt_info is not None:
            reference = self.reference_sqrt_info.T @ self.reference_sqrt_info
        if reference is None:
            raise ValueError("BorderedChain: a joint prior needs reference_sqrt_info")
        return BorderedTerms(chain_terms, E, jnp.sum(C, 0) + C_prior, jnp.sum(h, 0) + h_prior, reference,
                             prior_cost, self.min_ratio)

    def cost(self, variables) -> jax.Array:
        """Total robust cost () at ``(poses, c)``, the prior on c included."""
        poses, c = variables
        return self.at(c).cost(poses) + self._prior(poses, c)[2]
