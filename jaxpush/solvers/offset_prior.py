"""The window's Gaussian prior on the pair (oldest pose, camera offset) when it carries the offset.

With the camera offset c (3,) among its unknowns (:mod:`jaxpush.solvers.bordered`), the
window never marginalises c: the pose that leaves is folded into a joint prior on the
next pose and c, ``½‖R (v − μ)‖²`` with ``v = (x, c)`` (6,), the pose part's angle
difference wrapped (the :class:`jaxpush.solvers.bordered.BorderedChain` with
``joint_slot``). This module builds that prior at the start of a window and after each
marginalisation; all three functions are pure and jit-able, the poses in m, m, rad.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpush.costs.prior import pose_prior_residual
from jaxpush.geometry import compose
from jaxpush.solvers import blocktri


def start_prior(pose0, pose_sqrt_info, offset_mean, offset_sqrt_info, from_tag):
    """The joint prior ``(mean (6,), R (6, 6))`` of a window that starts at ``pose0`` (3,)
    with square-root information ``pose_sqrt_info`` (3, 3) and c at ``offset_mean`` (3,)
    with ``offset_sqrt_info`` (3, 3).

    ``from_tag`` () bool: pose0 is a tag pose, seen through the camera, so the start pose
    moves with c: the pose rows become ``R_x (x − c∘z − J (c − μ_c))`` (z the tag, J =
    ∂(c∘z)/∂c at μ_c) and the mean pose ``μ_c ∘ z``. Otherwise pose0 is given in the robot's
    frame and the two are independent (a block-diagonal R)."""
    pose0, offset_mean = jnp.asarray(pose0, jnp.float64), jnp.asarray(offset_mean, jnp.float64)
    seen = compose(offset_mean, pose0)
    J = jax.jacfwd(lambda c: compose(c, pose0))(offset_mean)
    cross = jnp.where(from_tag, -pose_sqrt_info @ J, jnp.zeros((3, 3)))
    R = jnp.block([[pose_sqrt_info, cross], [jnp.zeros((3, 3)), offset_sqrt_info]])
    return jnp.concatenate([jnp.where(from_tag, seen, pose0), offset_mean]), R


def offset_marginal(mean, sqrt_info):
    """The marginal ``(mean (3,), R (3, 3))`` on c of a joint prior ``(mean (6,), R (6, 6))``:
    information ``Λ_cc − Λ_cx Λ_xx⁻¹ Λ_xc``."""
    information = sqrt_info.T @ sqrt_info
    schur = information[3:, 3:] - information[3:, :3] @ blocktri.inv_spd3(information[:3, :3]) @ information[:3, 3:]
    return mean[3:], blocktri.cholesky3(0.5 * (schur + schur.T)).T


def marginalise_oldest_with_offset(unary, border, link, prior, pose0, pose1, offset, valid):
    """The joint prior ``(mean (6,), R (6, 6))`` on (pose 1, c) that replaces pose 0, the
    factors touching it and the joint prior on (pose 0, c) (Schur complement).

    Args:
      unary: ``(H (3, 3), g (3,))``, pose 0's unary terms (with c applied, no pose prior).
      border: ``(E (3, 3), C (3, 3), h (3,))``, their blocks in c (pose 0's rows and c's
        columns, c's block and its gradient).
      link: ``(Haa, Hab, Hbb (3, 3), ga, gb (3,))``, the link from pose 0 to pose 1.
      prior: ``(mean (6,), R (6, 6))``, the joint prior on (pose 0, c).
      pose0, pose1, offset: the current estimates (3,) of pose 0, pose 1 and c.
      valid: () bool, slot 0 holds a tick; where False the result is a harmless
        identity prior (never NaN) the caller discards.

    With ``u = (pose 1, c)``, ``A`` the information on pose 0 and ``K`` (3, 6) its coupling
    to u, the new information is ``blkdiag(Hbb, C + Λ_cc) − Kᵀ A⁻¹ K`` and its gradient
    ``(gb, h + ∇_c) − Kᵀ A⁻¹ g₀``; the mean is ``u − H'⁻¹ g'``.
    """
    (Hu, gu), (E0, C0, h0), (Haa, Hab, Hbb, ga, gb) = unary, border, link
    mean, R = prior
    information = R.T @ R
    gradient = information @ jnp.concatenate([pose_prior_residual(pose0, mean[:3]), offset - mean[3:]])
    A_inv = blocktri.inv_spd3(Hu + Haa + information[:3, :3])
    K = jnp.concatenate([Hab, E0 + information[:3, 3:]], axis=1)  # (3, 6)
    own = jnp.block([[Hbb, jnp.zeros((3, 3))], [jnp.zeros((3, 3)), C0 + information[3:, 3:]]])
    new_information = own - K.T @ A_inv @ K
    new_information = jnp.where(valid, 0.5 * (new_information + new_information.T), jnp.eye(6))
    new_gradient = jnp.concatenate([gb, h0 + gradient[3:]]) - K.T @ (A_inv @ (gu + ga + gradient[:3]))
    R = sqrt_information6(new_information)
    R1_inv, R2_inv = blocktri.inv3(R[:3, :3]), blocktri.inv3(R[3:, 3:])
    # H'⁻¹g' = R⁻¹R⁻ᵀg' by block substitution (R upper triangular by 3 × 3 blocks)
    w1 = R1_inv.T @ new_gradient[:3]
    w2 = R2_inv.T @ (new_gradient[3:] - R[:3, 3:].T @ w1)
    u2 = R2_inv @ w2
    u1 = R1_inv @ (w1 - R[:3, 3:] @ u2)
    return jnp.concatenate([pose1, offset]) - jnp.concatenate([u1, u2]), R


def sqrt_information6(M):
    """The upper-triangular R (6, 6) with ``RᵀR = M`` for a symmetric positive definite M
    (6, 6), by 3 × 3 blocks in closed form (:func:`jaxpush.solvers.blocktri.cholesky3`: no
    LAPACK call inside the compiled step): ``R₁ᵀR₁ = M₁₁``, ``R₁₂ = R₁⁻ᵀM₁₂``,
    ``R₂ᵀR₂ = M₂₂ − R₁₂ᵀR₁₂``."""
    R1 = blocktri.cholesky3(M[:3, :3]).T
    R12 = blocktri.inv3(R1).T @ M[:3, 3:]
    R2 = blocktri.cholesky3(M[3:, 3:] - R12.T @ R12).T
    return jnp.block([[R1, R12], [jnp.zeros((3, 3), M.dtype), R2]])
