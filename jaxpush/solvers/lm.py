"""Levenberg–Marquardt over a :class:`PoseChain`, with the block-tridiagonal solve.

The same loop serves any problem with the chain's two methods: ``problem.terms(variables)``
gives the normal-equation terms at the variables (a pytree: the poses (N, 3), or the poses
and a camera offset for :class:`jaxpush.solvers.bordered.BorderedChain`), and those terms
give ``total_cost()`` and ``damped_step(damping)``, the damped Gauss–Newton step in the
variables' structure.

Marquardt damping (``D + λ·diag(D)``) keeps the step well scaled when information weights
span many orders of magnitude. Each iteration solves the damped system, linearises at the
candidate (which also yields its cost) and keeps the candidate, with its linearisation,
only if it does not raise the robust cost; λ shrinks tenfold after a kept step and grows
tenfold after a rejected one. One linearisation and one solve per iteration; a caller that
already holds the terms at the starting poses (the window smoother, from its last tick)
passes them in and saves one more.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxpush.solvers.chain import ChainTerms, PoseChain

MIN_DAMPING = 1e-12
MAX_DAMPING = 1e8
XTOL = 1e-10  # m or rad: a kept step that moves no coordinate more than this has converged

# Why a run stopped (``LMResult.reason``, an int32 index into REASONS)
CONVERGED, ITERATION_CAP, DAMPING_SATURATED, NON_FINITE = range(4)
REASONS = ("converged", "iteration cap", "damping saturated", "non-finite")


class LMResult(eqx.Module):
    """Outcome of a Levenberg–Marquardt run: ``poses`` (N, 3) (the variables: the problem's
    pytree), final ``cost`` (), ``damping``
    λ (), ``iterations`` () performed, the :class:`ChainTerms` at the returned poses, and the
    status: ``converged`` () bool and ``reason`` () int32, an index into :data:`REASONS`:

    - ``converged``: the last step was kept and moved no coordinate more than ``xtol``;
    - ``iteration cap``: the iterations ran out first (always the case for a fixed number
      of iterations that has not reached ``xtol``);
    - ``damping saturated``: λ reached its maximum, no step lowered the cost any more;
    - ``non-finite``: the cost or the poses are not finite (NaN or inf in the inputs).
    """

    poses: jax.Array
    cost: jax.Array
    damping: jax.Array
    iterations: jax.Array
    terms: ChainTerms
    converged: jax.Array
    reason: jax.Array


class _Carry(eqx.Module):
    poses: jax.Array
    terms: ChainTerms
    cost: jax.Array  # terms.total_cost(), carried rather than summed again
    damping: jax.Array
    step: jax.Array  # largest |entry| of the last proposed update (m or rad)
    kept: jax.Array


def _iteration(chain: PoseChain, carry: _Carry) -> _Carry:
    delta = carry.terms.damped_step(carry.damping)
    candidate = jax.tree.map(jnp.subtract, carry.poses, delta)
    terms = chain.terms(candidate)
    cost = terms.total_cost()
    keep = cost <= carry.cost  # False for NaN: a non-finite step is never taken
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, old)  # noqa: E731
    damping = jnp.clip(jnp.where(keep, carry.damping * 0.1, carry.damping * 10.0), MIN_DAMPING, MAX_DAMPING)
    return _Carry(pick(candidate, carry.poses), pick(terms, carry.terms), pick(cost, carry.cost), damping,
                  _largest(delta), keep)


def _largest(tree) -> jax.Array:
    """() the largest |entry| of a pytree of arrays."""
    leaves = jax.tree.leaves(tree)
    return jnp.max(jnp.abs(leaves[0])) if len(leaves) == 1 else jnp.max(jnp.stack([jnp.max(jnp.abs(a)) for a in leaves]))


def _start(chain, poses, damping, terms):
    terms = chain.terms(poses) if terms is None else terms
    return _Carry(poses, terms, terms.total_cost(), jnp.asarray(damping, jnp.float64), jnp.asarray(jnp.inf),
                  jnp.asarray(True))


def _converged(carry: _Carry, xtol) -> jax.Array:
    return carry.kept & (carry.step <= xtol)


def _result(carry: _Carry, iterations, xtol) -> LMResult:
    cost = carry.cost
    finite = jnp.isfinite(cost) & jnp.all(jnp.isfinite(_largest(carry.poses)))
    converged = finite & _converged(carry, xtol)
    reason = jnp.where(~finite, NON_FINITE, jnp.where(
        converged, CONVERGED, jnp.where(carry.damping >= MAX_DAMPING, DAMPING_SATURATED, ITERATION_CAP)))
    return LMResult(carry.poses, cost, carry.damping, jnp.asarray(iterations), carry.terms, converged,
                    reason.astype(jnp.int32))


def fixed_iterations(chain: PoseChain, poses, damping, iterations: int, terms: ChainTerms | None = None,
                     xtol: float = XTOL) -> LMResult:
    """Exactly ``iterations`` LM iterations (for real time: a fixed cost per call).

    ``terms``, if given, must be ``chain.terms(poses)`` (it saves one linearisation).
    """
    carry = _start(chain, poses, damping, terms)
    carry = jax.lax.fori_loop(0, iterations, lambda _, c: _iteration(chain, c), carry, unroll=iterations <= 4)
    return _result(carry, iterations, xtol)


def to_convergence(chain: PoseChain, poses, damping=1e-4, max_iterations=100,
                   xtol: float = XTOL) -> LMResult:
    """Iterate until a kept step moves no coordinate by more than ``xtol`` (m or rad), no step
    lowers the cost any more (λ saturates), the cost is not finite, or ``max_iterations`` is
    reached (batch smoothing). ``LMResult.reason`` says which."""

    def cond(state):
        carry, it = state
        stuck = carry.damping >= MAX_DAMPING
        finite = jnp.isfinite(carry.cost)
        return (it < max_iterations) & ~_converged(carry, xtol) & ~stuck & finite

    def body(state):
        carry, it = state
        return _iteration(chain, carry), it + 1

    carry, it = jax.lax.while_loop(cond, body, (_start(chain, poses, damping, None), jnp.asarray(0)))
    return _result(carry, it, xtol)


class FixedIterations(eqx.Module):
    """Solver callable: ``iterations`` LM iterations from damping ``damping`` (warm-started),
    optionally from known ``terms`` at the starting poses."""

    iterations: int = eqx.field(static=True)
    damping: jax.Array
    terms: ChainTerms | None = None

    def __call__(self, chain: PoseChain, poses) -> LMResult:
        return fixed_iterations(chain, poses, self.damping, self.iterations, self.terms)


class ToConvergence(eqx.Module):
    """Solver callable: LM to convergence (see :func:`to_convergence`). ``max_iterations`` is
    an array, not static: one compilation serves every limit."""

    max_iterations: jax.Array = eqx.field(default_factory=lambda: jnp.asarray(100), converter=jnp.asarray)
    xtol: float = eqx.field(static=True, default=XTOL)

    def __call__(self, chain: PoseChain, poses) -> LMResult:
        return to_convergence(chain, poses, max_iterations=self.max_iterations, xtol=self.xtol)
