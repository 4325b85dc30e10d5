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
      the inverse is S⁻¹). One factorisation of A serves the four solves
      (:func:`jaxpush.solvers.blocktri.solve_many`).
    """
    y, Z, S = _eliminate(D, B, E, C, g)
    c = blocktri.inv_spd3(S) @ (h - jnp.einsum("kai,ka->i", E, y))
    if keep is not None:
        c = keep(S) @ c
    return y - jnp.einsum("jka,j->ka", Z, c), c, S


def _eliminate(D, B, E, C, g):
    """``(A⁻¹g (N, 3), Z (3, N, 3), S (3, 3))`` with ``Z[j] = A⁻¹E[:, :, j]`` and the Schur
    complement ``S = C − EᵀA⁻¹E``: one factorisation of A for the four right-hand sides."""
    rhs = jnp.concatenate([g[None], jnp.moveaxis(E, -1, 0)])  # (4, N, 3): g, then E's columns
    solved = blocktri.solve_many(D, B, rhs)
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


def observable_projector(S, reference_sqrt_info, min_ratio):
    """(3, 3) the projection that keeps c's directions observed by the data.

    The data's information on c is ``S − RᵀR`` (S: c's Schur complement; R =
    ``reference_sqrt_info``, the square root of what is not data, the prior's
    information). In the coordinates that whiten the reference (``u = Rc``), the data's
    information has eigenvalues μᵢ, each the data's information along a direction in units
    of the prior's; a direction with μᵢ < ``min_ratio`` is held fixed (its component of a
    step removed), the others pass unchanged. All directions observed: the identity; none:
    zero. Closed-form 3x3 algebra (:func:`jaxpush.solvers.blocktri.symmetric_eigen3`)."""
    R = reference_sqrt_info
    R_inv = blocktri.inv3(R)
    data = R_inv.T @ (S - R.T @ R) @ R_inv
    mu, V = blocktri.symmetric_eigen3(0.5 * (data + data.T))
    kept = (V * (mu >= min_ratio)) @ V.T
    return R_inv @ kept @ R  # c → u = Rc → kept u → R⁻¹(kept u)


def offset_tags(c, slot):
    """The slot data with its tag pose seen through the camera offset c (3,):
    ``compose(c, tag)`` (the tag poses are zero where none arrived, and masked there)."""
    return eqx.tree_at(lambda s: s.tick.vision_pose, slot, compose(c, slot.tick.vision_pose))


def prior_terms(poses, c, mean, sqrt_info, joint_slot=None):
    """A Gaussian prior ``½‖R(v − μ)‖²``: its information (3, 3) or (6, 6), gradient (3,) or
    (6,) and cost () at the variables. v is c (3,), or with ``joint_slot`` () the pair
    (``poses[joint_slot]``, c) (6,), the pose part's angle difference wrapped."""
    information = sqrt_info.T @ sqrt_info
    if joint_slot is None:
        d = c - mean
    else:
        d = jnp.concatenate([pose_prior_residual(poses[joint_slot], mean[:3]), c - mean[3:]])
    r = sqrt_info @ d
    return information, information @ d, 0.5 * jnp.sum(r**2)


class BorderedTerms(eqx.Module):
    """The normal-equation terms of a :class:`BorderedChain` at ``(poses, c)``, kept per
    slot so that a window can shift them by one:

    - ``chain`` (:class:`jaxpush.solvers.chain.ChainTerms`): the chain's own, with c applied
      to the slots, without the prior;
    - ``E`` (N, 3, 3), ``C`` (N, 3, 3), ``h`` (N, 3): each slot's blocks in c (its pose's
      coupling with c, c's own information and gradient from its rows);
    - ``prior_information``, ``prior_gradient`` and ``prior_cost`` (:func:`prior_terms`), on
      c or, with ``joint_slot`` (), on (pose of that slot, c);
    - ``reference_sqrt_info`` (3, 3): the square root of the information on c that is not
      the data's (the offset's prior), and ``min_ratio`` (static): None, or the
      observability guard of :meth:`damped_step`.

    :meth:`system` folds the prior in: the bordered normal equations.
    """

    chain: ChainTerms
    E: jax.Array
    C: jax.Array
    h: jax.Array
    prior_information: jax.Array
    prior_gradient: jax.Array
    prior_cost: jax.Array
    reference_sqrt_info: jax.Array
    joint_slot: jax.Array | None = None
    min_ratio: float | None = eqx.field(static=True, default=None)

    @property
    def reference_information(self):
        """(3, 3) the information on c that is not the data's, ``RᵀR``."""
        return self.reference_sqrt_info.T @ self.reference_sqrt_info

    def system(self):
        """``(D (N, 3, 3), B (N − 1, 3, 3), E (N, 3, 3), C (3, 3), g (N, 3), h (3,))``: the
        bordered normal equations of :func:`solve_bordered`, the prior included."""
        D, B, g, _ = self.chain.assemble()
        E, C, h = self.E, jnp.sum(self.C, 0), jnp.sum(self.h, 0)
        information, gradient = self.prior_information, self.prior_gradient
        if self.joint_slot is None:
            return D, B, E, C + information, g, h + gradient
        at_slot = (jnp.arange(D.shape[0]) == self.joint_slot).astype(D.dtype)
        return (D + at_slot[:, None, None] * information[:3, :3], B, E + at_slot[:, None, None] * information[:3, 3:],
                C + information[3:, 3:], g + at_slot[:, None] * gradient[:3], h + gradient[3:])

    def total_cost(self):
        """The robust cost () at these terms' variables, the prior included."""
        return self.chain.total_cost() + self.prior_cost

    def damped_step(self, damping):
        """The Levenberg–Marquardt step ``(δx (N, 3), δc (3,))`` of the Marquardt-damped
        bordered system (A's and C's diagonals both scaled by 1 + λ). With ``min_ratio``, δc
        has no component along a direction the data observe less than ``min_ratio`` times
        the reference (:func:`observable_projector`, on the damped Schur complement), so an
        unobserved direction of c stays where it is."""
        D, B, E, C, g, h = self.system()
        keep = None if self.min_ratio is None else (
            lambda S: observable_projector(S, self.reference_sqrt_info, self.min_ratio))
        dx, dc, _ = solve_bordered(damp(D, damping), B, E, damp(C[None], damping)[0], g, h, keep)
        return dx, dc

    def schur(self):
        """(3, 3) c's Schur complement S of the undamped system: S⁻¹ is c's marginal
        covariance (m² and rad²), ``S − reference_information`` the data's information."""
        D, B, E, C, g, h = self.system()
        return solve_bordered(D, B, E, C, g, h)[2]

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
    - ``min_ratio`` (static): None, or the observability guard (:meth:`BorderedTerms.damped_step`);
    - ``border_factors`` (static): None, or how many leading factors of a slot's unary rows
      the border changes (the others' blocks in c are zero and not computed: for the
      pushing graph, :data:`jaxpush.solvers.pushing_graph.TAG_FACTORS`).

    Variables are ``(poses (N, 3), c (3,))``. c enters the unary factors and the prior only.
    """

    chain: PoseChain
    prior_mean: jax.Array
    prior_sqrt_info: jax.Array
    border: Callable = eqx.field(static=True, default=offset_tags)
    joint_slot: jax.Array | None = None
    reference_sqrt_info: jax.Array | None = None
    min_ratio: float | None = eqx.field(static=True, default=None)
    border_factors: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.joint_slot is not None and self.reference_sqrt_info is None:
            raise ValueError("BorderedChain: a joint prior needs reference_sqrt_info")

    def at(self, c) -> PoseChain:
        """The plain chain with c applied to every slot."""
        data = jax.vmap(self.border, in_axes=(None, 0))(c, self.chain.unary_data)
        return eqx.tree_at(lambda ch: ch.unary_data, self.chain, data)

    def slot_terms(self, x, slot, c):
        """One slot's unary terms with c applied, ``(H (3, 3), g (3,), cost ())`` as
        :meth:`jaxpush.solvers.chain.PoseChain.unary_terms` gives them, and their blocks in c,
        ``(E (3, 3), C (3, 3), h (3,))``: one evaluation of the residual rows, their
        Jacobian in the pose (the chain's, closed form where it has one) and in c (forward
        mode, three directions), one IRLS reweighting for both."""
        chain = self.chain
        seen = self.border(c, slot)
        if chain.unary_linearized is not None:
            r, k, J_x = chain.unary_linearized(x, seen, chain.shared)
        else:
            J_x = jax.jacfwd(lambda x: chain.unary(x, seen, chain.shared)[0])(x)
            r, k = chain.unary(x, seen, chain.shared)
        rows = slice(None) if self.border_factors is None else slice(0, self.border_factors)
        J_c = jax.jacfwd(lambda c: chain.unary(x, self.border(c, slot), chain.shared)[0][rows])(c)
        r_c, J_xc, J_c, _ = _reweighted(r[rows], k[rows], J_x[rows], J_c)
        r, J_x, cost = _reweighted(r, k, J_x)
        Hq, gq, cq = chain.quadratic_unary_terms(x, seen)
        return (_gram(J_x, J_x) + Hq, _project(J_x, r) + gq, cost + cq), (_gram(J_xc, J_c), _gram(J_c, J_c),
                                                                           _project(J_c, r_c))

    def terms(self, variables) -> BorderedTerms:
        """:class:`BorderedTerms` at ``variables = (poses (N, 3), c (3,))``."""
        poses, c = variables
        chain = self.chain
        (H, g, cost), (E, C, h) = jax.vmap(self.slot_terms, in_axes=(0, 0, None))(poses, chain.unary_data, c)
        links = jax.vmap(chain.binary_terms)(poses[:-1], poses[1:], chain.binary_data)
        return self.with_prior(variables, ChainTerms(H, g, cost, *links), E, C, h)

    def with_prior(self, variables, chain_terms: ChainTerms, E, C, h) -> BorderedTerms:
        """:class:`BorderedTerms` at ``variables`` from the per-slot terms computed there
        (as :meth:`terms` computes them: a window passes its last tick's, shifted)."""
        poses, c = variables
        information, gradient, cost = prior_terms(poses, c, self.prior_mean, self.prior_sqrt_info, self.joint_slot)
        R = self.prior_sqrt_info if self.reference_sqrt_info is None else self.reference_sqrt_info
        return BorderedTerms(chain_terms, E, C, h, information, gradient, cost, R, self.joint_slot, self.min_ratio)

    def cost(self, variables) -> jax.Array:
        """Total robust cost () at ``(poses, c)``, the prior included."""
        poses, c = variables
        return self.at(c).cost(poses) + prior_terms(poses, c, self.prior_mean, self.prior_sqrt_info,
                                                    self.joint_slot)[2]
