"""What an estimator returns: one :class:`Solution` for the window and batch smoothers, the
EKF and the vision baseline, in the style of optimistix's ``Solution``."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from jaxpush.solvers.health import STATUSES, Health
from jaxpush.solvers.lm import REASONS

ESTIMATORS = ("window", "batch", "ekf", "vision")


class Solution(eqx.Module):
    """The estimates of one estimator over a log of T ticks.

    - ``poses`` (T, 3): the pose at every tick (x m, y m, theta rad, unwrapped).
    - ``covariances`` (T, 3, 3) or None: each pose's covariance (m², m·rad, rad²), when
      asked for: the window's newest-pose marginal at each tick, the batch smoother's
      marginals at the solution, the EKF's posterior.
    - ``health``: the window smoother's health record after every tick (a
      :class:`jaxpush.solvers.health.Health` of (T,) fields); None for the others.
    - ``converged`` () bool: whether the estimator met its stopping rule: the batch
      smoother's Levenberg–Marquardt converged; the filters (window, EKF, vision baseline)
      run a fixed amount of work per tick and report whether every pose is finite.
    - ``reason`` () int32 or None: the batch smoother's stopping reason, an index into
      ``jaxpush.solvers.lm.REASONS``.
    - ``cost`` (), ``iterations`` (), ``masked`` () or None: the batch smoother's final
      robust cost, its LM iterations, and the measurement entries it left out as sensor
      faults.
    - ``camera_offset`` (3,), ``camera_offset_covariance`` (3, 3) and
      ``camera_offset_information`` (3, 3), or None: with ``Params.camera_offset_prior``
      set, the batch or the window smoother's estimate of the camera's offset (m, m, rad;
      the convention of ``Params.camera_correction``, ready to be saved as one; the
      window's at the end of the log), its marginal covariance, and the information the
      log itself holds on it (without the prior; zero along a direction the log does not
      observe, in the coordinates of the correction applied on top of
      ``camera_correction``). ``camera_offset_track`` (T, 3) or None: the window's offset
      after every tick.
    - ``estimator`` (static): ``"window"``, ``"batch"``, ``"ekf"`` or ``"vision"``.

    A pytree: it passes through ``jit``, ``vmap`` and ``grad`` (``estimator`` is static).
    ``np.asarray(solution)`` gives the poses.
    """

    poses: jax.Array
    covariances: jax.Array | None = None
    health: Health | None = None
    converged: jax.Array | None = None
    reason: jax.Array | None = None
    cost: jax.Array | None = None
    iterations: jax.Array | None = None
    masked: jax.Array | None = None
    camera_offset: jax.Array | None = None
    camera_offset_covariance: jax.Array | None = None
    camera_offset_information: jax.Array | None = None
    camera_offset_track: jax.Array | None = None
    estimator: str = eqx.field(static=True, default="batch")

    @property
    def status(self) -> str:
        """The outcome in words (needs concrete values: not inside ``jit``): the batch
        smoother's stopping reason; the window's tick outcomes with their counts (``"ok"``
        when every tick was); ``"ok"`` for the EKF and the baseline with finite poses."""
        if self.reason is not None:
            return _counted(np.asarray(self.reason), REASONS)
        if self.health is not None:
            return _counted(np.asarray(self.health.status), STATUSES)
        return "ok" if bool(np.all(np.asarray(self.converged))) else "non-finite"

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self.poses, dtype=dtype)

    def __getitem__(self, index):
        raise TypeError(f"a jaxpush.Solution ({self.estimator}) is not an array: its poses are solution.poses "
                        "(T, 3), and np.asarray(solution) gives them too")


def _counted(codes: np.ndarray, names) -> str:
    """``names[code]`` for one code, or ``"name: count, ..."`` over many (a single name alone
    when they are all the same)."""
    if codes.ndim == 0:
        return names[int(codes)]
    kinds, counts = np.unique(codes, return_counts=True)
    if len(kinds) == 1:
        return names[int(kinds[0])]
    return ", ".join(f"{names[k]}: {n}" for k, n in zip(kinds, counts))
