"""Batch smoother: the pushing graph over a whole log, Levenberg–Marquardt to convergence."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._tracing import is_concrete
from jaxpush.geometry import compose
from jaxpush.measurements import Measurements
from jaxpush.params import Params
from jaxpush.solvers.arguments import as_pose, check_log_arguments
from jaxpush.solvers.baseline import held_tag_poses
from jaxpush.solvers import blocktri
from jaxpush.solvers.bordered import BorderedChain
from jaxpush.solvers.ekf import _ekf
from jaxpush.solvers.implicit import solve_implicit
from jaxpush.solvers.lm import CONVERGED, REASONS, ToConvergence
from jaxpush.solvers.pushing_graph import TAG_FACTORS, GraphConstants, build_chain, prepare
from jaxpush.solvers.solution import Solution


SmoothResult = Solution  # the batch smoother's result: a Solution with cost, iterations, reason and masked


def initial_trajectory(meas: Measurements, shape, params: Params, init=None):
    """Initial guess (T, 3) and prior mean (3,) of the first pose.

    ``init`` (T, 3) is used as given, a pose (3,) is held constant; for None the guess is
    the EKF's estimate from the first tag pose (the held tag poses of the vision baseline
    jump, and LM started there can settle in a worse local minimum) and the prior mean is
    that first tag pose."""
    T = meas.vision_pose.shape[-2]
    if init is None:
        pose0 = held_tag_poses(meas, params.camera_correction)[0]
        return _ekf(meas, shape, params, pose0)[0], pose0
    init = jnp.asarray(init, jnp.float64)
    if init.shape == (3,):
        init = as_pose(init, "init", "smooth")
        return jnp.tile(init, (T, 1)), init
    if init.shape != (T, 3):
        raise ValueError(f"smooth: init must have shape (3,) or ({T}, 3); got {init.shape}")
    if is_concrete(init) and not np.isfinite(np.asarray(init)).all():
        raise ValueError("smooth: init must be finite")
    return init, init[0]


@jax.jit
def _smooth(meas, shape, params, init, pose0, solver):
    meas, masked = prepare(meas, params)
    T = init.shape[0]
    const = GraphConstants(params, shape, pose0, params.initial.sqrt_info)
    if params.camera_offset_prior is not None:  # the prior on pose 0 is centred on a tag the offset moves: left out
        chain = build_chain(meas, jnp.ones(T), jnp.zeros(T), init, const)
        return _smooth_with_offset(chain, params, init, solver, jnp.sum(masked))
    chain = build_chain(meas, jnp.ones(T), jnp.arange(T) == 0, init, const)
    result = solve_implicit(chain, init, solver)
    return Solution(result.poses, converged=result.converged, reason=result.reason, cost=chain.cost(result.poses),
                    iterations=result.iterations, masked=jnp.sum(masked), estimator="batch")


def smooth(meas: Measurements, shape, params: Params, *, init=None, max_iterations: int = 100,
           throw: bool = False) -> Solution:
    """Batch smoother over a log of T ticks.

    Args:
        meas: the log (T ticks).
        shape: the object's :class:`jaxpush.Shape`.
        params: :class:`jaxpush.Params`.
        init: initial trajectory (T, 3), a single pose (3,), or None for the EKF estimate
            from the first valid tag pose. Its first pose is also the mean of the initial
            prior on pose 0 (for None: the first valid tag pose).
        max_iterations: LM iteration limit.
        throw: raise unless the solver converged (also under ``jit``, through
            ``equinox``'s runtime errors: an ``EqxRuntimeError`` naming the reason).

    Returns a :class:`jaxpush.Solution` (``estimator="batch"``): ``poses`` (T, 3), the final
    robust ``cost``, LM ``iterations``, ``converged`` and ``reason`` (an index into
    ``jaxpush.solvers.lm.REASONS``: "converged", "iteration cap", "damping saturated",
    "non-finite"; ``status`` in words) and ``masked``, the measurement entries (tag poses,
    fingers at a tick) left out as sensor faults. Read ``converged``/``status`` rather than
    looking for NaN. Differentiable w.r.t. ``params``, ``shape`` and ``meas`` (implicit function
    theorem at the solution) and ``vmap``-able over a batch of logs of equal length.
    """
    check_log_arguments("smooth", meas, params)
    init, pose0 = initial_trajectory(meas, shape, params, init)
    result = _smooth(meas, shape, params, init, pose0, ToConvergence(max_iterations))
    if throw:
        messages = tuple(f"jaxpush.smooth did not converge: {reason}"
                         + (f" (max_iterations={max_iterations})" if reason == "iteration cap" else "")
                         for reason in REASONS)
        poses = eqx.branched_error_if(result.poses, result.reason != CONVERGED, result.reason, messages)
        result = eqx.tree_at(lambda r: r.poses, result, poses)
    return result


def _smooth_with_offset(chain, params, init, solver, masked):
    """The batch smoother with the camera's offset among the unknowns
    (``params.camera_offset_prior`` set): LM on the :class:`BorderedChain` of ``chain``, the
    correction δ starting at zero on top of ``params.camera_correction``. The prior on the
    first pose is left out: its mean is the first tag pose, which δ moves too, and on a
    whole log the tags place pose 0 themselves. No implicit rule
    covers the border, so this path has no gradient (reverse mode through its LM loop is
    refused by JAX)."""
    bordered = BorderedChain(chain, jnp.zeros(3), params.camera_offset_prior.sqrt_info, border_factors=TAG_FACTORS)
    result = solver(bordered, (init, jnp.zeros(3)))
    poses, delta = result.poses
    offset = compose(delta, params.camera_correction)
    to_offset = jax.jacfwd(lambda d: compose(d, params.camera_correction))(delta)  # (3, 3) ∂offset/∂δ
    S = result.terms.schur()
    covariance = to_offset @ jnp.linalg.inv(S) @ to_offset.T
    return Solution(poses, converged=result.converged, reason=result.reason, cost=bordered.cost(result.poses),
                    iterations=result.iterations, masked=masked, estimator="batch", camera_offset=offset,
                    camera_offset_covariance=covariance,
                    camera_offset_information=S - result.terms.reference_information)


@jax.jit
def _marginals(meas, shape, params, poses, pose0):
    meas, _ = prepare(meas, params)
    T = poses.shape[0]
    const = GraphConstants(params, shape, pose0, params.initial.sqrt_info)
    D, B, _, _ = build_chain(meas, jnp.ones(T), jnp.arange(T) == 0, poses, const).linearize(poses)
    return blocktri.marginal_covariances(D, B)


def smooth_with_covariance(meas: Measurements, shape, params: Params, *, init=None,
                           max_iterations: int = 100) -> tuple[Solution, jax.Array]:
    """:func:`smooth`, also returning each pose's marginal covariance (T, 3, 3) (m², m·rad,
    rad²): the diagonal blocks of the inverse Gauss–Newton matrix (Huber factors at their
    IRLS weights) at the solution, in O(T) (:func:`jaxpush.solvers.blocktri.marginal_covariances`).
    Meaningful where ``result.converged``."""
    check_log_arguments("smooth", meas, params)
    init, pose0 = initial_trajectory(meas, shape, params, init)
    result = _smooth(meas, shape, params, init, pose0, ToConvergence(max_iterations))
    return result, _marginals(meas, shape, params, result.poses, pose0)
