"""The pushing factor graph (:data:`jaxpush.costs.factors.FACTORS`, then the parameters' user
factors: :func:`jaxpush.costs.factors.kinds`) as a :class:`PoseChain`.

Per slot k (unary, 3 rows each): the factor kinds that connect one pose (vision, contact
for each finger, a user's unary kinds); and two quadratic factors given directly as normal-equation terms
(:func:`unary_quadratic`): the Gaussian pose prior (initial or from marginalisation; active
on one slot) and an anchor that holds empty window slots in place. Per link (k−1, k)
(binary): the kinds that connect two poses (the stationary prior, the motion cost, a user's
binary kinds). Each
kind's fused kernel gives its residuals and Jacobians, its mask and noise model whiten
them; masks are multiplied into the rows, so a log of any content has the same shapes.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxpush.costs.factors import FactorKind, kinds
from jaxpush.costs.prior import pose_prior_residual
from jaxpush.geometry import compose
from jaxpush.measurements import Measurements
from jaxpush.params import Params
from jaxpush.solvers.chain import PoseChain


# The unary factors that read the tag pose, which the camera offset moves
# (jaxpush.solvers.bordered.BorderedChain.border_factors): the vision kind's one row group,
# first in kinds("pose") order. A user's unary kind comes after them: one that reads the
# tag pose sees it through the offset, but its rows' dependence on the offset is left out
# of the offset's normal equations.
TAG_FACTORS = 1
assert kinds("pose")[0].name == "vision"


class SlotData(eqx.Module):
    """Per-slot data (leading axis N): the tick's measurements, ``filled`` (1 where the slot
    holds a tick, else 0), ``prior_weight`` (1 on the slot carrying the pose prior) and the
    ``anchor`` pose (N, 3) that empty slots are held at."""

    tick: Measurements
    filled: jax.Array
    prior_weight: jax.Array
    anchor: jax.Array


class LinkData(eqx.Module):
    """Per-link data (leading axis N−1): tick k's measurements and ``active`` (1 where both
    poses k−1 and k hold ticks)."""

    tick: Measurements
    active: jax.Array


class GraphConstants(eqx.Module):
    """Shared by all factors: parameters, the object's shape and the pose prior (mean (3,), R (3, 3))."""

    params: Params
    shape: eqx.Module
    prior_mean: jax.Array
    prior_sqrt_info: jax.Array


def prepare(meas: Measurements, params: Params) -> tuple[Measurements, jax.Array]:
    """Measurements ready for the graph, and the number of entries masked as faults.

    Contact flags are filled in from ``params.contact_threshold`` where absent; then tag
    poses that are not finite are marked missing, and fingers whose data are not finite or
    whose force exceeds ``params.max_force`` are taken out of their tick
    (:meth:`Measurements.without_faults`); masked values are zeroed, so no NaN can leak
    through a mask, concrete or traced. Last, the tag poses are corrected by the camera,
    ``compose(params.camera_correction, tag)``. ``masked`` has the shape of ``vision_valid``."""
    clean, masked = meas.with_contact(params.contact_threshold).without_faults(params.max_force)
    corrected = jnp.where(clean.vision_valid[..., None], compose(params.camera_correction, clean.vision_pose), 0.0)
    return eqx.tree_at(lambda m: m.vision_pose, clean, corrected), masked


def whitened_rows(kind: FactorKind, poses, tick: Measurements, const: GraphConstants, weight):
    """One factor kind at ``poses`` (a tuple of one or two poses (3,)): whitened residuals
    (G, 3), Huber thresholds (G,) and one whitened Jacobian (G, 3, 3) per pose, each row
    multiplied by ``weight`` () times the kind's mask (0 where the factor is absent)."""
    p = const.params
    r, jacobians = kind.linearize(poses, tick, const.shape, p)
    on = weight * kind.active(r, poses, tick, const.shape, p)
    noise = p.noise_model(kind.name)
    whiten = noise.sqrt_info[None] * on[:, None, None]
    rows = jnp.einsum("gij,gj->gi", whiten, r)
    return rows, jnp.broadcast_to(noise.huber, on.shape), tuple(jnp.einsum("gij,gjk->gik", whiten, J)
                                                                 for J in jacobians)


def _concatenated(kinds_, poses, tick, const, weight):
    """:func:`whitened_rows` of several kinds, stacked: rows, thresholds and per-pose Jacobians."""
    parts = [whitened_rows(kind, poses, tick, const, weight) for kind in kinds_]
    rows = jnp.concatenate([r for r, _, _ in parts])
    thresholds = jnp.concatenate([k for _, k, _ in parts])
    jacobians = tuple(jnp.concatenate([J[i] for _, _, J in parts]) for i in range(len(poses)))
    return rows, thresholds, jacobians


def unary_linearized(pose, slot: SlotData, const: GraphConstants):
    """Whitened unary residuals (G, 3), Huber thresholds (G,) and closed-form Jacobians
    (G, 3, 3) w.r.t. the pose, at one slot: every kind that connects one pose, in
    :func:`jaxpush.costs.factors.kinds` order (vision, contact per finger, then the user's)."""
    rows, thresholds, (J,) = _concatenated(kinds("pose", params=const.params), (pose,), slot.tick, const,
                                           slot.filled)
    return rows, thresholds, J


def unary_quadratic(pose, slot: SlotData, const: GraphConstants):
    """Normal-equation terms ``(JᵀJ (3, 3), Jᵀr (3,), cost ())`` at one slot of the pose prior
    ``w·R·wrap(x − μ)`` (R = ``const.prior_sqrt_info``, w = ``slot.prior_weight``) and the
    anchor ``a·(x − anchor)`` (a = 1 − ``slot.filled``): ``JᵀJ = w²RᵀR + a²I``,
    ``Jᵀr = w²RᵀR·wrap(x − μ) + a²(x − anchor)``, cost ½‖residuals‖²."""
    R = const.prior_sqrt_info
    information = R.T @ R  # shared by every slot: one product, not one per slot
    prior_r = pose_prior_residual(pose, const.prior_mean)
    anchor_r = pose - slot.anchor
    w2, a2 = slot.prior_weight**2, (1.0 - slot.filled) ** 2
    whitened = R @ prior_r
    H = w2 * information + a2 * jnp.eye(3)
    g = w2 * (information @ prior_r) + a2 * anchor_r
    cost = 0.5 * (w2 * jnp.sum(whitened**2) + a2 * jnp.sum(anchor_r**2))
    return H, g, cost


def binary_linearized(previous, current, link: LinkData, const: GraphConstants):
    """Whitened binary residuals (G, 3) (the stationary prior, motion, then the user's), Huber
    thresholds (G,) and Jacobians (G, 3, 3) w.r.t. the previous and the current pose."""
    rows, thresholds, (J_prev, J_cur) = _concatenated(kinds("link", params=const.params), (previous, current),
                                                      link.tick, const, link.active)
    return rows, thresholds, J_prev, J_cur


def unary_residuals(pose, slot: SlotData, const: GraphConstants):
    """Whitened unary residuals (G, 3) and Huber thresholds (G,) at one slot (the quadratic
    factors are in :func:`unary_quadratic`)."""
    return unary_linearized(pose, slot, const)[:2]


def binary_residuals(previous, current, link: LinkData, const: GraphConstants):
    """Whitened binary residuals (G, 3) and Huber thresholds (G,) of one link."""
    return binary_linearized(previous, current, link, const)[:2]


def build_chain(ticks: Measurements, filled, prior_weight, anchor, const: GraphConstants) -> PoseChain:
    """The pushing graph over N slots: ``ticks`` (N ticks, prepared), ``filled`` and
    ``prior_weight`` (N,) 0/1 masks, ``anchor`` (N, 3)."""
    filled = jnp.asarray(filled, jnp.float64)
    slots = SlotData(ticks, filled, jnp.asarray(prior_weight, jnp.float64), anchor)
    links = LinkData(ticks[1:], filled[1:] * filled[:-1])
    return PoseChain(unary_residuals, binary_residuals, slots, links, const, unary_linearized, binary_linearized,
                     unary_quadratic)
