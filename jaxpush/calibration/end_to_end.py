"""End-to-end refinement: the noise models, c and the camera correction tuned to the batch
smoother's error against ground truth, through its implicit gradients.

Maximum likelihood (:mod:`jaxpush.calibration.likelihood`) fits each cost on its own, as
if its residuals were independent from tick to tick; an estimator also pays for what that
misses (the stationary prior's residuals at the truth are tiny and heavy-tailed, so its
fitted σ is far below the slip the smoother must allow). Refinement starts from the
maximum-likelihood :class:`~jaxpush.calibration.Calibration` and minimises

    L(θ) = mean over logs of  mean over the log's ticks of  (‖Δxy‖ / 1 mm)² + (Δθ / 1°)²

between :func:`jaxpush.smooth` and the truth. The unknowns θ (:class:`Refinement`) are

- per cost and per residual axis a log multiplier s of that axis's information
  (``R ← R diag(exp s)``, so the covariance becomes ``diag(e⁻ˢ) Σ diag(e⁻ˢ)``: the fitted
  correlations kept, each axis's σ divided by ``exp s``), bounded to ``|s| ≤ log SCALE_RANGE``;
- one log multiplier of every shape's c (and of the shared multiplier), bounded the same;
- a small change of the camera correction, in mm, mm and 0.1° (added to it);
- with a motion model in the base (:mod:`jaxpush.costs.motion_models`), a change of its
  arrays (added to them).

The runs are grouped by shape and padded to a common length (:func:`jaxpush.evaluation.stack`;
padding adds only zero-residual stationary links and is masked out of L), one ``vmap``-ped
smoother per group. The gradient of each log's smoother is exact at its minimum
(:func:`jaxpush.solvers.implicit.solve_implicit`: no LM iteration is unrolled; the
Gauss–Newton one where LM stopped at a kink of the cost, with no positive definite
Hessian there); a log whose smoother did not converge keeps its loss in L but gives no
gradient (counted in the history). L is minimised with optimistix's BFGS (:func:`refine`), stepped one step at
a time so that the loss curve (and the held-out loss, when held-out runs are given) is
recorded; a model with many arrays (an MLP) is trained by Adam instead (:func:`refine_adam`,
optax), with early stopping on the held-out loss.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from jaxpush import evaluation
from jaxpush.calibration.residuals import check_labelled
from jaxpush.geometry import pose_difference
from jaxpush.noise import NoiseModel
from jaxpush.params import DEG, MM, Params
from jaxpush.solvers.batch import smooth

REFINED_COSTS = ("vision", "contact", "motion", "stationary")
SCALE_RANGE = 30.0  # each σ and c moves by at most this factor either way: s = log(30)·tanh(u / log 30)
CAMERA_UNITS = np.array([MM, MM, 0.1 * DEG])  # the camera unknowns are in mm, mm and 0.1°
LOSS_UNITS = (MM, DEG)
TOLERANCE = 1e-3  # BFGS stops when the relative change of L and of θ (max norm) fall below this
MAX_STEPS = 40


class Refinement(eqx.Module):
    """The unknowns of the refinement (all zeros: the starting calibration unchanged).

    - ``scales``: ``{cost: (3,)}`` unbounded; the log multiplier of each residual axis
      (a column of the cost's square-root information; its σ is divided by the multiplier)
      is ``log(SCALE_RANGE)·tanh(u / log(SCALE_RANGE))``.
    - ``pressure``: () the same for every c.
    - ``camera``: (3,) added to the camera correction, in units of :data:`CAMERA_UNITS`.
    - ``model``: None, or the change of the base's motion model's arrays (the model's own
      structure, None where it has no array), added to them.
    """

    scales: dict
    pressure: jax.Array
    camera: jax.Array
    model: eqx.Module | None = None

    @classmethod
    def zeros(cls, costs=REFINED_COSTS, model=None) -> "Refinement":
        """No change; with a motion ``model`` (the base's), its arrays are unknowns too."""
        delta = None if model is None else jax.tree.map(jnp.zeros_like, eqx.filter(model, eqx.is_array))
        return cls({c: jnp.zeros(3) for c in costs}, jnp.zeros(()), jnp.zeros(3), delta)

    def axis_scales(self) -> dict:
        """``{cost: (3,)}`` the multipliers ``exp(s)`` of each residual axis (σ divided by them)."""
        return {c: jnp.exp(_bounded(u)) for c, u in self.scales.items()}

    def pressure_multiplier(self) -> jax.Array:
        """() the factor applied to every c."""
        return jnp.exp(_bounded(self.pressure))

    def apply(self, params: Params, c) -> Params:
        """``params`` with each refined cost's axes scaled, pressure constant ``c`` () times
        :meth:`pressure_multiplier` and the camera correction moved."""
        models = {cost: NoiseModel(params.noise_model(cost).sqrt_info * s[None, :], params.noise_model(cost).huber,
                                   name=cost)
                  for cost, s in self.axis_scales().items()}
        fields = {} if self.model is None else {"motion_model": eqx.apply_updates(params.motion_model, self.model)}
        return params.replace(**models, **fields, pressure_constant=c * self.pressure_multiplier(),
                              camera_correction=params.camera_correction + self.camera * CAMERA_UNITS)


def _bounded(u):
    b = math.log(SCALE_RANGE)
    return b * jnp.tanh(u / b)


def log_loss(poses, truth, valid) -> jax.Array:
    """() mean over the ``valid`` (T,) ticks of ``(‖Δxy‖/1 mm)² + (Δθ/1°)²`` between ``poses``
    and ``truth`` (T, 3)."""
    err = pose_difference(poses, truth)
    per_tick = jnp.sum((err[:, :2] / LOSS_UNITS[0]) ** 2, -1) + (err[:, 2] / LOSS_UNITS[1]) ** 2
    w = jnp.asarray(valid, jnp.float64)
    return jnp.sum(w * per_tick) / jnp.maximum(jnp.sum(w), 1.0)


class Group(eqx.Module):
    """The runs of one shape, padded and stacked: ``meas`` (leading axes B, L), ``truth``
    (B, L, 3), ``valid`` (B, L) bool (False on padding), the ``shape`` and its starting
    ``c`` () (m)."""

    meas: object
    truth: jax.Array
    valid: jax.Array
    shape: object
    c: jax.Array


def groups_of(runs, calibration, bucket: int) -> list[Group]:
    """``runs`` grouped by shape (order of first appearance), padded to multiples of ``bucket``
    ticks (:func:`jaxpush.evaluation.stack`)."""
    by_shape = {}
    for run in runs:
        by_shape.setdefault(run.shape.name, []).append(run)
    threshold = calibration.base.contact_threshold
    out = []
    for group in by_shape.values():
        b = evaluation.stack(group, threshold, bucket)
        c = jnp.asarray(calibration.params(group[0].shape).pressure_constant, jnp.float64)
        out.append(Group(b.meas, jnp.asarray(b.truth), jnp.asarray(b.valid), group[0].shape, c))
    return out


@eqx.filter_jit
def per_log_losses(theta: Refinement, base: Params, group: Group):
    """Each log's :func:`log_loss` (B,) and whether its smoother converged (B,) bool, with the
    parameters ``theta.apply(base, group.c)``; a log that did not converge gives no gradient.
    Compiled once per shape and padded length (the group is an argument, so the training
    and the held-out groups of one shape and length share it)."""
    params = theta.apply(base, group.c)

    def one(meas, truth, valid):
        result = smooth(meas, group.shape, params)
        loss = log_loss(result.poses, truth, valid)
        return jnp.where(result.converged, loss, jax.lax.stop_gradient(loss)), result.converged

    return jax.vmap(one)(group.meas, group.truth, group.valid)


def mean_loss(theta: Refinement, base: Params, groups) -> tuple[jax.Array, jax.Array]:
    """L () over every log of ``groups``, and the number of logs whose smoother did not converge."""
    losses, converged = zip(*(per_log_losses(theta, base, g) for g in groups))
    losses, converged = jnp.concatenate(losses), jnp.concatenate(converged)
    return jnp.mean(losses), jnp.sum(~converged)


def _value_and_grad(z, a, loss0, base, groups):
    def relative(z):
        loss, not_converged = mean_loss(jax.tree.map(lambda v: a * v, z), base, groups)
        return loss / loss0, not_converged.astype(jnp.float64)

    return jax.value_and_grad(relative, has_aux=True)(z)


@jax.custom_jvp
def _relative_loss(z, a, loss0, base, groups):
    return _value_and_grad(z, a, loss0, base, groups)[0]


@_relative_loss.defjvp
def _relative_loss_jvp(primals, tangents):
    (value, aux), grad = _value_and_grad(*primals)
    slope = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(tangents[0])))
    return (value, aux), (slope, jnp.zeros_like(aux))


def relative_objective(z, args):
    """``(L(a·z) / loss0, logs without a gradient)`` for ``args = (a, loss0, base, groups)``:
    the loss of the unknowns ``θ = a·z`` (``a`` () a preconditioning scale) with the
    parameters ``base`` over the :class:`Group` s ``groups``, relative to ``loss0`` (), as
    optimistix calls it. Everything is an argument, so the compiled BFGS step serves every
    refinement with the same shapes and lengths.

    optimistix linearises its objective (forward mode), which the smoother's reverse-only
    implicit gradient does not allow; so the loss is a ``custom_jvp`` whose derivative in
    ``z`` is ``∇_z · dz`` with the gradient by reverse mode. The other arguments are
    constants of the solve: their derivative is not defined (zero)."""
    return _relative_loss(z, *args)


_SOLVER = optx.BFGS(rtol=TOLERANCE, atol=TOLERANCE)
_SCALAR = jax.ShapeDtypeStruct((), jnp.float64)


@eqx.filter_jit
def _init(z, args):
    return _SOLVER.init(relative_objective, z, args, {}, _SCALAR, _SCALAR, frozenset())


@eqx.filter_jit
def _step(z, state, args):
    return _SOLVER.step(relative_objective, z, args, {}, state, frozenset())


@eqx.filter_jit
def _terminate(z, state, args):
    return _SOLVER.terminate(relative_objective, z, args, {}, state, frozenset())


class RefinementResult(NamedTuple):
    """``theta`` (:class:`Refinement`) at the lowest training loss; ``history`` a list of dicts,
    the start and each accepted BFGS step: ``step``, ``loss`` (L relative to the start),
    ``loss_mm_deg`` (L itself, mm² + deg²), ``not_converged`` (logs without a gradient
    there), ``held_out`` (L on the held-out runs there, or None), ``seconds`` since the
    start; ``steps`` (BFGS steps taken, accepted or not), ``converged`` (BFGS's termination
    test met), ``compile_s`` (the first evaluation: compiling the objective and its
    gradient, and running it)."""

    theta: Refinement
    history: list
    steps: int
    converged: bool
    compile_s: float


FIRST_STEP = 0.5  # the first BFGS step moves the largest unknown by this much (log units: a factor 1.65)


def refine(runs, calibration, *, held_out=(), max_steps: int = MAX_STEPS, bucket: int = evaluation.BUCKET,
           callback=None, learn_model: bool = True) -> RefinementResult:
    """Minimise L over ``runs`` (labelled :class:`jaxpush.Run` s, any mix of shapes and
    lengths) starting from ``calibration`` (a :class:`~jaxpush.calibration.Calibration`);
    ``held_out`` runs are scored at every accepted step, not fitted. ``callback(entry)``
    receives each history entry. Stops after ``max_steps`` BFGS steps or when L and θ
    change by less than :data:`TOLERANCE` (relative). With ``learn_model`` and a motion
    model in the calibration's base, the model's arrays are unknowns too.

    BFGS starts with the identity as its inverse Hessian, so its first trial step is the
    gradient; the unknowns are therefore preconditioned, θ = a·z with one scale a chosen
    from the gradient at the start so that that step moves the largest unknown by
    :data:`FIRST_STEP`."""
    runs = check_labelled(runs, "refine")
    held_out = check_labelled(held_out, "refine") if len(held_out) else []
    base = calibration.base
    train, test = groups_of(runs, calibration, bucket), groups_of(held_out, calibration, bucket) if held_out else []
    z0 = Refinement.zeros(model=base.motion_model if learn_model else None)
    start = time.perf_counter()
    unit = (jnp.ones(()), jnp.ones(()), base, train)
    _, first, _ = _step(z0, _init(z0, unit), unit)  # evaluates the loss and its gradient at the start
    compile_s = time.perf_counter() - start
    loss0 = float(first.f_info.f)
    largest = max(float(jnp.max(jnp.abs(g))) for g in jax.tree.leaves(first.f_info.grad))
    if not (np.isfinite(loss0) and loss0 > 0 and np.isfinite(largest)):
        raise FloatingPointError(f"refine: the loss at the start is {loss0} with a gradient of max norm {largest}; "
                                 f"the batch smoother fails on these logs")
    args = (jnp.asarray(np.sqrt(FIRST_STEP * loss0 / max(largest, 1e-12))), jnp.asarray(loss0), base, train)
    state, z, theta = _init(z0, args), z0, z0
    history, best, best_loss, done, k = [], z0, np.inf, False, 0
    for k in range(max_steps + 1):  # step 0 evaluates the start
        z_before = z
        z, state, _ = _step(z, state, args)
        moved = any(bool(jnp.any(a != b)) for a, b in zip(jax.tree.leaves(z), jax.tree.leaves(z_before)))
        if moved or k == 0:
            theta = jax.tree.map(lambda v: args[0] * v, z)
            loss = float(state.f_info.f)
            entry = {"step": k, "loss": loss, "loss_mm_deg": loss * loss0, "not_converged": int(state.aux),
                     "seconds": time.perf_counter() - start,
                     "held_out": float(mean_loss(theta, base, test)[0]) if test else None}
            history.append(entry)
            if callback is not None:
                callback(entry)
            if loss < best_loss:
                best, best_loss = theta, loss
        done = k > 0 and bool(_terminate(z, state, args)[0])
        if done:
            break
    return RefinementResult(best, history, k, done, compile_s)


LEARNING_RATE = 1e-2  # Adam's step (log units for the σs and c, the model's own units for its arrays)
PATIENCE = 8  # Adam steps without a better held-out (or training) loss before stopping


@eqx.filter_jit
def _loss_and_gradient(theta, base, groups):
    return jax.value_and_grad(mean_loss, has_aux=True)(theta, base, groups)


def refine_adam(runs, calibration, *, held_out=(), max_steps: int = MAX_STEPS, bucket: int = evaluation.BUCKET,
                learning_rate: float = LEARNING_RATE, patience: int = PATIENCE, callback=None) -> RefinementResult:
    """As :func:`refine` with Adam (optax) instead of BFGS, for models with many arrays (an
    MLP): θ starts at zero (the calibration unchanged), each step uses the gradient of L over
    every training log; the result is θ at the lowest held-out loss (the training loss
    without held-out runs), and the run stops after ``patience`` steps without a better one
    (``converged`` True then) or after ``max_steps``. A step after which the loss is not
    finite (the batch smoother fails on some log with the new θ) ends the run at the best θ
    so far, with a ``UserWarning``; a non-finite loss at the start is a
    ``FloatingPointError``."""
    import optax

    runs = check_labelled(runs, "refine")
    held_out = check_labelled(held_out, "refine") if len(held_out) else []
    base = calibration.base
    train, test = groups_of(runs, calibration, bucket), groups_of(held_out, calibration, bucket) if held_out else []
    theta = Refinement.zeros(model=base.motion_model)
    optimiser = optax.adam(learning_rate)
    state = optimiser.init(eqx.filter(theta, eqx.is_array))
    start, compile_s = time.perf_counter(), None
    history, best, best_score, since, done, k = [], theta, np.inf, 0, False, 0
    loss0 = None
    for k in range(max_steps + 1):
        (loss, not_converged), grad = _loss_and_gradient(theta, base, train)
        compile_s = time.perf_counter() - start if compile_s is None else compile_s
        loss = float(loss)
        if not np.isfinite(loss):
            if k == 0:
                raise FloatingPointError(f"refine: the loss is {loss} at step 0; the batch smoother fails on these logs")
            warnings.warn(f"refine_adam: the loss is {loss} after step {k} (the batch smoother fails on some "
                          f"log); keeping the best step so far", UserWarning, stacklevel=2)
            break
        loss0 = loss if loss0 is None else loss0
        score = float(mean_loss(theta, base, test)[0]) if test else None
        entry = {"step": k, "loss": loss / loss0, "loss_mm_deg": loss, "not_converged": int(not_converged),
                 "seconds": time.perf_counter() - start, "held_out": score}
        history.append(entry)
        if callback is not None:
            callback(entry)
        judged = score if score is not None else loss
        if judged < best_score:
            best, best_score, since = theta, judged, 0
        else:
            since += 1
            if since >= patience:
                done = True
                break
        if k == max_steps:
            break
        updates, state = optimiser.update(eqx.filter(grad, eqx.is_array), state)
        theta = eqx.apply_updates(theta, updates)
    return RefinementResult(best, history, k, done, compile_s)
