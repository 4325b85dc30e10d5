"""The pushing factor graph: the four costs of DESIGN.md section 2 as a :class:`PoseChain`.

Per slot k (unary, 3 rows each): vision and contact for each finger; and two quadratic
factors given directly as normal-equation terms (:func:`unary_quadratic`): the Gaussian pose
prior (initial or from marginalisation; active on one slot) and an anchor that holds empty
window slots in place. Per link (k−1, k) (binary): the stationary prior and the motion
cost (active when a finger touches at tick k). Masks are multiplied into the residuals,
so a log of any content has the same shapes.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxpush.costs.contact import contact_residual_and_jacobian
from jaxpush.costs.motion import motion_residual_and_jacobians
from jaxpush.costs.prior import pose_prior_residual, stationary_residual_and_jacobians
from jaxpush.costs.vision import vision_residual_and_jacobian
from jaxpush.measurements import Measurements
from jaxpush.params import Params
from jaxpush.solvers.chain import PoseChain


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


def prepare(meas: Measurements, params: Params) -> Measurements:
    """Measurements ready for the graph: contact flags filled in from ``params.contact_threshold``
    where absent, and masked-out tag poses zeroed (so no NaN can leak through a mask)."""
    meas = meas.with_contact(params.contact_threshold)
    valid = meas.vision_valid[..., None]
    return eqx.tree_at(lambda m: m.vision_pose, meas, jnp.where(valid, meas.vision_pose, 0.0))


def unary_linearized(pose, slot: SlotData, const: GraphConstants):
    """Whitened unary residuals (F + 1, 3), Huber thresholds (F + 1,) and closed-form
    Jacobians (F + 1, 3, 3) w.r.t. the pose, at one slot: vision, contact per finger."""
    p, tick = const.params, slot.tick
    F = tick.finger_pos.shape[0]
    vision_on = slot.filled * tick.vision_valid
    vision_r, vision_J = vision_residual_and_jacobian(pose, tick.vision_pose)
    contact_r, contact_J = jax.vmap(contact_residual_and_jacobian, (None, 0, 0, None, None))(
        pose, tick.finger_pos, tick.finger_force, const.shape, p.finger_radius)
    near = jnp.abs(jax.lax.stop_gradient(contact_r[:, 2])) <= p.contact_gate  # the gate (Params.contact_gate)
    contact_on = (slot.filled * tick.contact * near)[:, None]
    whiten = [p.vision_sqrt_info * vision_on, p.contact_sqrt_info[None] * contact_on[..., None]]
    residuals = jnp.concatenate([(whiten[0] @ vision_r)[None], jnp.einsum("fij,fj->fi", whiten[1], contact_r)])
    jacobians = jnp.concatenate([(whiten[0] @ vision_J)[None], jnp.einsum("fij,fjk->fik", whiten[1], contact_J)])
    thresholds = jnp.concatenate([p.vision_huber[None], jnp.broadcast_to(p.contact_huber, (F,))])
    return residuals, thresholds, jacobians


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
    """Whitened binary residuals (2, 3) (stationary prior, motion), Huber thresholds (2,) and
    closed-form Jacobians (2, 3, 3) w.r.t. the previous and the current pose."""
    p, tick = const.params, link.tick
    stationary = stationary_residual_and_jacobians(previous, current)
    contact = tick.contact & _near_circumcircle(current, tick.finger_pos, const.shape, p)
    motion = motion_residual_and_jacobians(previous, current, tick.finger_pos, tick.finger_force, contact,
                                           const.shape.centroid, p.pressure_constant, p.finger_radius,
                                           p.motion_form)
    ws = p.stationary_sqrt_info * link.active
    wm = p.motion_sqrt_info * (link.active * jnp.any(contact))
    residuals, J_prev, J_cur = (jnp.stack([ws @ a, wm @ b]) for a, b in zip(stationary, motion))
    return residuals, jnp.stack([jnp.inf, p.motion_huber]), J_prev, J_cur


def _near_circumcircle(pose, finger_pos, shape, params):
    """(F,) bool: fingers within ``contact_gate`` of the object's circumscribed circle about its
    centroid at ``pose`` (no gradient) — the motion cost's cheap version of the contact gate."""
    pose, finger_pos = jax.lax.stop_gradient(pose), jax.lax.stop_gradient(finger_pos)
    vertices = jax.lax.stop_gradient(shape.vertices)
    centroid = jax.lax.stop_gradient(shape.centroid)
    radius = jnp.sqrt(jnp.max(jnp.sum((vertices - centroid) ** 2, axis=-1)))
    cos, sin = jnp.cos(pose[2]), jnp.sin(pose[2])
    centre = pose[:2] + jnp.stack([cos * centroid[0] - sin * centroid[1], sin * centroid[0] + cos * centroid[1]])
    distance = jnp.sqrt(jnp.sum((finger_pos - centre) ** 2, axis=-1))
    return distance <= radius + params.finger_radius + params.contact_gate


def unary_residuals(pose, slot: SlotData, const: GraphConstants):
    """Whitened unary residuals (F + 1, 3) and Huber thresholds (F + 1,) at one slot (the
    quadratic factors are in :func:`unary_quadratic`)."""
    return unary_linearized(pose, slot, const)[:2]


def binary_residuals(previous, current, link: LinkData, const: GraphConstants):
    """Whitened binary residuals (2, 3) and Huber thresholds (2,) of one link."""
    return binary_linearized(previous, current, link, const)[:2]


def build_chain(ticks: Measurements, filled, prior_weight, anchor, const: GraphConstants) -> PoseChain:
    """The pushing graph over N slots: ``ticks`` (N ticks, prepared), ``filled`` and
    ``prior_weight`` (N,) 0/1 masks, ``anchor`` (N, 3)."""
    filled = jnp.asarray(filled, jnp.float64)
    slots = SlotData(ticks, filled, jnp.asarray(prior_weight, jnp.float64), anchor)
    links = LinkData(ticks[1:], filled[1:] * filled[:-1])
    return PoseChain(unary_residuals, binary_residuals, slots, links, const, unary_linearized, binary_linearized,
                     unary_quadratic)
