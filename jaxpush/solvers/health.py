"""The window smoother's health record: is the newest pose fresh, and what went wrong.

A live estimator must never hand out a stale or broken pose as if it were current. Each
window step therefore checks its own solution inside the jitted step and records the
outcome of the tick (:data:`STATUSES`):

- ``ok``: the window took the tick in and its newest pose is the estimate at this tick;
- ``waiting for a tag pose``: the window has no pose yet (``init(pose0=None)``, or after a
  reset) and waits for the first valid tag pose; the pose returned is a placeholder;
- ``rejected: non-finite solution`` / ``rejected: diverged``: the solve gave a NaN or inf
  anywhere in the window (bad parameters, a traced NaN that slipped past the masks), or
  moved a pose further in one tick than an object can move (:class:`Recovery`). The tick
  is dropped and the last good state kept: the pose returned is the last good one, stale;
- ``reset``: after :attr:`Recovery.reset_after` rejected ticks in a row the window
  starts again from the next valid tag pose (this tick's, if it has one);
- ``relocalised``: :attr:`Recovery.relocalise_frames` consecutive tag frames disagreed
  with the estimate by more than :attr:`Recovery.relocalise_sigma` while agreeing with
  each other (a wrong start, an object moved by hand): the window started again from the
  newest of them. A frame that disagrees is held out of the vision cost (gated) until
  then, so one to ``relocalise_frames − 1`` outlier frames have no effect at all.

The counters run from ``init``: ticks rejected (in total and in a row), resets,
relocalisations, measurement entries masked as sensor faults (tag poses or fingers not
finite, forces beyond ``Params.max_force``: masked, counted, and the tick still used), and
tag frames gated.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

STATUSES = ("ok", "waiting for a tag pose", "rejected: non-finite solution", "rejected: diverged", "reset",
            "relocalised")
OK, WAITING, NON_FINITE, DIVERGED, RESET, RELOCALISED = range(len(STATUSES))


@dataclasses.dataclass(frozen=True)
class Recovery:
    """How the window smoother detects a broken solve and recovers (static settings).

    - ``reset_after``: rejected ticks in a row after which the window starts again from the
      next valid tag pose (10 = 0.1 s at 100 Hz).
    - ``max_jump_m``, ``max_jump_rad``: the most one tick's solve may move any pose of the
      window (m, rad) before it counts as diverged; an object pushed at 1 m/s moves 10 mm
      per tick.
    - ``relocalise_frames``: consecutive disagreeing tag frames that start the window again
      at the newest of them (5 frames: about 0.17 s of a 30 Hz camera).
    - ``relocalise_sigma``: a tag frame disagrees when its whitened residual against the
      current estimate, ``‖R_vision · (tag − pose)‖``, exceeds this (σ units; 8σ is about
      38 mm, 22 mm or 24° alone with the reference tag noise).
    - ``consistency_sigma``: consecutive disagreeing frames belong together when the
      whitened difference between them, divided by √2, is at most this (σ units), so that
      scattered outliers never add up to a relocalisation.
    """

    reset_after: int = 10
    max_jump_m: float = 0.1
    max_jump_rad: float = 1.0
    relocalise_frames: int = 5
    relocalise_sigma: float = 8.0
    consistency_sigma: float = 4.0

    def __post_init__(self):
        for name in ("reset_after", "relocalise_frames"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value >= 1):
                raise ValueError(f"Recovery.{name} must be an integer >= 1; got {value!r}")
        for name in ("max_jump_m", "max_jump_rad", "relocalise_sigma", "consistency_sigma"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and value > 0):
                raise ValueError(f"Recovery.{name} must be a number > 0; got {value!r}")


class Health(eqx.Module):
    """The health record of a window smoother (fields are () arrays, or (T,) from
    :meth:`jaxpush.WindowEstimator.run_with_health`):

    - ``status`` int32: this tick's outcome, an index into :data:`STATUSES`;
    - ``fresh`` bool: the newest pose is the estimate at this tick (the window took the
      tick in and has a pose); False while waiting, and for a rejected tick's stale pose;
    - ``last_fault`` int32: the last status other than ``ok`` and ``waiting`` (0 if none);
    - ``rejected``, ``in_a_row``: ticks rejected in total and in a row;
    - ``resets``, ``relocalisations``: the window's restarts of each kind;
    - ``masked``: measurement entries masked as sensor faults so far;
    - ``gated``: tag frames held out of the vision cost because they disagreed with the
      estimate (outliers, or the first frames of a relocalisation).
    """

    status: jax.Array
    fresh: jax.Array
    last_fault: jax.Array
    rejected: jax.Array
    in_a_row: jax.Array
    resets: jax.Array
    relocalisations: jax.Array
    masked: jax.Array
    gated: jax.Array

    @classmethod
    def from_counts(cls, status, fresh, last_fault, rejected, in_a_row, resets, relocalisations, masked, gated
                    ) -> "Health":
        """The record from its values as stored (floats or ints of any shape)."""
        as_int = lambda x: jnp.asarray(x).astype(jnp.int32)  # noqa: E731
        return cls(as_int(status), jnp.asarray(fresh) > 0.5, as_int(last_fault), as_int(rejected), as_int(in_a_row),
                   as_int(resets), as_int(relocalisations), as_int(masked), as_int(gated))

    def describe(self) -> str:
        """One line, e.g. ``"ok (fresh); rejected 0, resets 0, relocalisations 0, masked 3"``
        (needs concrete values of one tick)."""
        last = int(self.last_fault)
        return (f"{STATUSES[int(self.status)]} ({'fresh' if bool(self.fresh) else 'stale'}); rejected "
                f"{int(self.rejected)} ({int(self.in_a_row)} in a row), resets {int(self.resets)}, relocalisations "
                f"{int(self.relocalisations)}, masked {int(self.masked)}, tag frames gated {int(self.gated)}"
                + (f"; last fault: {STATUSES[last]}" if last else ""))
