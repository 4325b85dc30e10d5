"""Calibrate the touch noise models and the pressure constant on logs with ground truth.

The parameters are scaled, not replaced: :class:`NoiseScales` holds the natural logarithm
of a multiplier for each square-root information matrix (a whole cost's weight, its shape
kept) and for the pressure constant ``c``. :func:`tracking_loss` is the mean squared
error of :func:`jaxpush.smooth` against the truth, in units of 1 mm and 1°; its gradient
with respect to the scales comes from the smoother's implicit differentiation (no LM
iteration is unrolled). :func:`fit_noise_scales` minimises it with Adam over a batch of
logs of equal length (``vmap``).

The batch smoother is fitted, not the window: one solve per log instead of one per tick,
and a converged solution, where the implicit gradient is exact. (Through the window's
two-iteration solutions the gradient was tried and is not finite on most real logs: the
exact Hessian at a solution that is not yet a minimum can be indefinite.)
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush.costs import factors
from jaxpush.geometry import pose_difference
from jaxpush.measurements import Measurements
from jaxpush.params import DEG, MM, Params
from jaxpush.solvers.batch import smooth

FITTED_COSTS = ("contact", "motion", "stationary")  # the costs whose weights are fitted by default


class NoiseScales(eqx.Module):
    """Log multipliers (each ``()``): ``weights[cost]`` scales that cost's square-root
    information (``+log 2`` halves its σ; the costs are factor kinds of
    :data:`jaxpush.costs.factors.FACTORS`), ``pressure_constant`` scales ``c``. All zeros
    leave the parameters unchanged."""

    weights: dict
    pressure_constant: jax.Array

    def __init__(self, weights, pressure_constant=0.0):
        unknown = set(weights) - set(factors.names())
        if unknown:
            raise ValueError(f"NoiseScales: {sorted(unknown)} are not factor kinds; kinds are {factors.names()}")
        self.weights = {name: jnp.asarray(v, jnp.float64) for name, v in weights.items()}
        self.pressure_constant = jnp.asarray(pressure_constant, jnp.float64)

    @classmethod
    def zeros(cls, costs=FITTED_COSTS) -> "NoiseScales":
        return cls({name: 0.0 for name in costs}, 0.0)

    def apply(self, params: Params) -> Params:
        """``params`` with the scaled weights and pressure constant."""
        scaled = {name: params.noise_model(name).scaled(jnp.exp(s)) for name, s in self.weights.items()}
        return params.replace(**scaled, pressure_constant=params.pressure_constant * jnp.exp(self.pressure_constant))

    def as_dict(self) -> dict:
        """The multipliers ``exp(scale)`` by cost (and ``pressure_constant``), as floats."""
        out = {name: float(jnp.exp(s)) for name, s in self.weights.items()}
        out["pressure_constant"] = float(jnp.exp(self.pressure_constant))
        return out


def _check_axes(where, meas, truth, valid, *, batched: bool):
    """``ValueError`` naming the argument unless ``meas`` (B, T ticks; or T if not
    ``batched``), ``truth`` (B, T, 3) and ``valid`` (B, T) share their batch and time axes."""
    lead = "(B, T" if batched else "(T"
    if not isinstance(meas, Measurements):
        raise TypeError(f"{where}: meas must be a jaxpush.Measurements; got {type(meas).__name__}")
    axes = meas.vision_pose.shape[:-1]
    if len(axes) != (2 if batched else 1):
        raise ValueError(f"{where}: meas must have axes {lead}) (vision_pose {lead}, 3)); got vision_pose "
                         f"{meas.vision_pose.shape}")
    if truth.shape != axes + (3,):
        raise ValueError(f"{where}: truth must have shape {axes + (3,)} to match meas {lead}); got {truth.shape}")
    if valid.shape != axes:
        raise ValueError(f"{where}: valid must have shape {axes} to match meas {lead}); got {valid.shape}")
    if valid.dtype != jnp.bool_:
        raise ValueError(f"{where}: valid must be booleans (False on padding); got dtype {valid.dtype}")


def tracking_loss_and_status(params: Params, meas: Measurements, truth, valid, shape, *,
                             units=(1.0 * MM, 1.0 * DEG)):
    """:func:`tracking_loss` () and whether the smoother converged () bool: only then is the
    implicit gradient the gradient of the loss."""
    _check_axes("tracking_loss", meas, jnp.asarray(truth), jnp.asarray(valid), batched=False)
    result = smooth(meas, shape, params)
    err = pose_difference(result.poses, truth)
    per_tick = jnp.sum((err[:, :2] / units[0]) ** 2, axis=-1) + (err[:, 2] / units[1]) ** 2
    w = jnp.asarray(valid, jnp.float64)
    return jnp.sum(w * per_tick) / jnp.maximum(jnp.sum(w), 1.0), result.converged


def tracking_loss(params: Params, meas: Measurements, truth, valid, shape, *, units=(1.0 * MM, 1.0 * DEG)):
    """Mean over the ``valid`` ticks of ``(‖Δxy‖/units[0])² + (Δθ/units[1])²`` () between
    :func:`jaxpush.smooth` on ``meas`` (T ticks) and ``truth`` (T, 3); ``valid`` (T,) bool
    masks padding."""
    return tracking_loss_and_status(params, meas, truth, valid, shape, units=units)[0]


def fit_noise_scales(meas: Measurements, truth, valid, shape, params: Params, *, steps: int = 60,
                     learning_rate: float = 0.1, bound: float = 3.0, scales: NoiseScales | None = None,
                     callback=None):
    """Fit :class:`NoiseScales` to a batch of B logs of T ticks.

    Args:
        meas: stacked logs (leading axes B, T), contact flags filled in.
        truth: (B, T, 3) ground-truth poses; ``valid`` (B, T) bool, False on padding.
        shape, params: the object and the parameters to scale.
        steps, learning_rate: Adam iterations and step size (in log units).
        bound: the scales are clipped to ``[-bound, bound]`` (a factor e³ ≈ 20 either way).
        scales: starting point (default zeros); ``callback(step, loss, scales, skipped)`` is
            called after every step.

    Returns:
        ``(scales, history)``: the scales with the lowest loss seen and the loss () of every
        step (a list of floats), the first at the starting point.

    A log whose smoother did not converge at a step (its status, ``SmoothResult.converged``:
    the implicit gradient is exact only at a minimum), or whose gradient is not finite, is left
    out of that step's mean gradient (the loss is the mean over the logs with a finite loss);
    ``callback`` receives how many were left out (``skipped``), and when every log is,
    ``FloatingPointError`` is raised.
    """
    truth, valid = jnp.asarray(truth, jnp.float64), jnp.asarray(valid)
    _check_axes("fit_noise_scales", meas, truth, valid, batched=True)

    per_log = jax.jit(jax.vmap(jax.value_and_grad(
        lambda s, m, x, v: tracking_loss_and_status(s.apply(params), m, x, v, shape), has_aux=True),
        in_axes=(None, 0, 0, 0)))
    s = NoiseScales.zeros() if scales is None else scales
    first = jax.tree.map(jnp.zeros_like, s)
    second = jax.tree.map(jnp.zeros_like, s)
    best, best_loss, history = s, np.inf, []
    b1, b2, eps = 0.9, 0.999, 1e-8
    for k in range(steps + 1):
        (values, converged), grads = per_log(s, meas, truth, valid)
        finite = np.isfinite(np.asarray(values))
        ok = finite & np.asarray(converged)
        for leaf in jax.tree.leaves(grads):
            ok &= np.isfinite(np.asarray(leaf))
        if not ok.any():
            raise FloatingPointError(f"fit_noise_scales: no log has a converged smoother and a finite gradient "
                                     f"at step {k} (scales {s.as_dict()})")
        value = float(np.mean(np.asarray(values)[finite]))
        grad = jax.tree.map(lambda g: jnp.mean(g[ok]), grads)
        history.append(value)
        if value < best_loss:
            best, best_loss = s, value
        if callback is not None:
            callback(k, value, s, int((~ok).sum()))
        if k == steps:
            break
        first = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, first, grad)
        second = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, second, grad)
        t = k + 1
        def update(x, m, v):
            step = learning_rate * (m / (1 - b1**t)) / (jnp.sqrt(v / (1 - b2**t)) + eps)
            return jnp.clip(x - step, -bound, bound)

        s = jax.tree.map(update, s, first, second)
    return best, history
