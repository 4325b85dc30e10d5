"""The one-step prediction of a motion model at the true poses: how well it predicts each
real push's twist, without any estimator.

At the labelled poses of every link (t − 1, t) in contact whose centroid moves more than
:data:`MOVING` per tick, the model's direction d (:mod:`jaxpush.costs.motion_models`) is
compared with the true twist V' = (v_x, v_y, ℓω) (ℓ the shape's c in the parameters):

- :func:`direction_loss`, the training objective: the mean of sin² of the angle between d
  and V' (0 when every prediction points the right way; the twist's size is not
  predicted). It trains a model directly (:func:`fit_directions`), as a warm start for the
  training through the smoother (:mod:`jaxpush.calibration.end_to_end`) and as its
  comparison;
- :func:`rotation_error`, the measure of ``docs/findings.md`` (section 3): the translation
  along d's force part, λ = V_xy·d_xy/|d_xy|², gives a predicted rotation per tick
  ω̂ = λ·d_ω/ℓ; per run the summed ω̂ is compared with the summed true ω; the RMS of those
  differences over runs (deg).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush import evaluation
from jaxpush.costs.factors import motion_contact
from jaxpush.costs.motion import centroid_displacement, model_inputs

MOVING = 1e-4  # m per tick: the links a prediction is scored on move more than this
LEARNING_RATE = 1e-2  # Adam's step on the model's arrays
STEPS = 300
PATIENCE = 30  # steps without a better validation loss before stopping


class Links(eqx.Module):
    """The scored links of the runs of one shape (leading axis N): the model's inputs
    ``wrench`` (N, 3) and ``push`` (a :class:`jaxpush.costs.Push` with leading axis N), the
    true twist ``twist`` (N, 3) = (v_x, v_y, ℓω) (m), the ``run`` index (N,) int (within the
    shape's runs) and the number of runs ``runs`` (static)."""

    wrench: jax.Array
    push: eqx.Module
    twist: jax.Array
    run: jax.Array
    runs: int = eqx.field(static=True)


@eqx.filter_jit
def _link_terms(truth, meas, valid, shape, params):
    """Per link of the stacked runs (B, L − 1): the model's wrench and push at the true pose
    t − 1 with tick t's fingers (contact flags filled in), the twist V', and whether the link
    counts (both ticks real, in contact, moving)."""
    length = params.pressure_constant

    def one(previous, current, tick):
        contact = motion_contact(current, tick, shape, params)
        wrench, push = model_inputs(previous, tick.finger_pos, tick.finger_force, contact, shape, length,
                                    params.finger_radius, params.contact_form)
        v = centroid_displacement(previous, current, shape.centroid)
        moving = jnp.sqrt(v[0] ** 2 + v[1] ** 2) > MOVING
        return wrench, push, v.at[2].multiply(length), jnp.any(contact) & moving

    def run(truth, meas, valid):
        wrench, push, twist, keep = jax.vmap(one)(truth[:-1], truth[1:], meas[1:])
        return wrench, push, twist, keep & valid[1:] & valid[:-1]

    return jax.vmap(run)(truth, meas, valid)


def links_of(runs, params_for, bucket: int = 500) -> list[Links]:
    """:class:`Links` per shape (order of first appearance) of labelled ``runs``;
    ``params_for(shape)`` gives each shape's :class:`jaxpush.Params` (its c is ℓ). The runs
    of a shape are padded to a multiple of ``bucket`` ticks and evaluated together."""
    by_shape = {}
    for run in runs:
        by_shape.setdefault(run.shape.name, []).append(run)
    out = []
    for group in by_shape.values():
        params = params_for(group[0].shape)
        batch = evaluation.stack(group, params.contact_threshold, bucket)
        wrench, push, twist, keep = _link_terms(jnp.asarray(batch.truth), batch.meas, jnp.asarray(batch.valid),
                                                group[0].shape, params)
        keep = np.asarray(keep)
        run_index = np.broadcast_to(np.arange(len(group))[:, None], keep.shape)[keep]
        wrench, push, twist = jax.tree.map(lambda a: a[keep], (wrench, push, twist))
        out.append(Links(wrench, push, twist, jnp.asarray(run_index), len(group)))
    return out


def _directions(model, links: Links):
    return jax.vmap(model)(links.wrench, links.push)


def direction_loss(model, links) -> jax.Array:
    """() the mean over the links of every :class:`Links` in ``links`` of sin² of the angle
    between ``model``'s direction and the true twist V'."""
    total, count = 0.0, 0
    for group in links:
        d = _directions(model, group)
        d_hat = d / jnp.sqrt(jnp.sum(d * d, -1, keepdims=True) + 1e-300)
        v_hat = group.twist / jnp.sqrt(jnp.sum(group.twist**2, -1, keepdims=True))
        total = total + jnp.sum(1.0 - jnp.sum(d_hat * v_hat, -1) ** 2)
        count += group.twist.shape[0]
    return total / max(count, 1)


def rotation_error(model, links) -> float:
    """The RMS over runs (deg) of the summed predicted rotation minus the summed true one,
    ω̂ = λ·d_ω/ℓ with λ = V_xy·d_xy/|d_xy|² (see the module docstring)."""
    errors = []
    for group in links:
        d = np.asarray(_directions(model, group))
        twist = np.asarray(group.twist)
        length = np.asarray(group.push.length)
        lam = np.sum(twist[:, :2] * d[:, :2], -1) / np.maximum(np.sum(d[:, :2] ** 2, -1), 1e-300)
        predicted, true = lam * d[:, 2] / length, twist[:, 2] / length
        run = np.asarray(group.run)
        for i in range(group.runs):
            if np.any(run == i):
                errors.append(np.degrees(predicted[run == i].sum() - true[run == i].sum()))
    return float(np.sqrt(np.mean(np.square(errors)))) if errors else math.nan


class DirectionFit(NamedTuple):
    """``model`` at the lowest validation loss; ``history`` a list of ``{"step", "loss",
    "validation"}`` (validation None without validation links); ``steps`` taken."""

    model: eqx.Module
    history: list
    steps: int


def fit_directions(model, links, *, validation=(), steps: int = STEPS, learning_rate: float = LEARNING_RATE,
                   patience: int = PATIENCE) -> DirectionFit:
    """Train ``model``'s arrays on :func:`direction_loss` over ``links`` with Adam (optax),
    keeping the model with the lowest loss on ``validation`` links (the training loss
    without them) and stopping after ``patience`` steps without a better one."""
    import optax

    arrays, static = eqx.partition(model, eqx.is_array)
    optimiser = optax.adam(learning_rate)

    def loss(a, links):
        return direction_loss(eqx.combine(a, static), links)

    @eqx.filter_jit
    def step(a, state, links):
        value, grad = jax.value_and_grad(loss)(a, links)
        updates, state = optimiser.update(grad, state, a)
        return optax.apply_updates(a, updates), state, value

    validate = eqx.filter_jit(loss)
    state, best, best_loss, since, history, k = optimiser.init(arrays), arrays, np.inf, 0, [], 0
    for k in range(steps + 1):
        score = float(validate(arrays, list(validation))) if len(validation) else None
        new, new_state, value = step(arrays, state, list(links))
        history.append({"step": k, "loss": float(value), "validation": score})
        judged = score if score is not None else float(value)
        if judged < best_loss:
            best, best_loss, since = arrays, judged, 0
        else:
            since += 1
            if since >= patience:
                break
        arrays, state = new, new_state
    return DirectionFit(eqx.combine(best, static), history, k)
