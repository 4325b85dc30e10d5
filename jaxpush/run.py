"""A pushing log with ground truth: simulated by :mod:`jaxpush.sim` or read by :mod:`jaxpush.io`."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from jaxpush.measurements import Measurements
from jaxpush.params import Params
from jaxpush.shapes import Shape


@dataclasses.dataclass(frozen=True)
class Run:
    """One log at the estimator's 100 Hz ticks.

    - ``measurements``: a :class:`jaxpush.Measurements` of T ticks and F fingers.
    - ``truth`` (T, 3): ground-truth object pose (x m, y m, theta rad, unwrapped), or None
      for a log without ground truth.
    - ``t`` (T,): tick times (s), strictly increasing.
    - ``shape``: the object's :class:`jaxpush.Shape`.
    - ``finger_radius`` (m): radius of the cylindrical fingers.
    - ``settings``: everything that produced the log (simulator settings and seed, or
      the file it was read from and what was masked), JSON-serialisable.
    - ``name``: a short label for tables and figures.
    - ``streams``: the sensor-level :class:`jaxpush.streams.Streams` the ticks were
      assembled from, or None (then a log writer derives tick-level streams).
    """

    measurements: Measurements
    truth: np.ndarray | None
    t: np.ndarray
    shape: Shape
    finger_radius: float
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    name: str = ""
    streams: Any = None

    def __post_init__(self):
        T = self.measurements.num_ticks
        if self.truth is not None and np.shape(self.truth) != (T, 3):
            raise ValueError(f"Run.truth must have shape ({T}, 3); got {np.shape(self.truth)}")
        if np.shape(self.t) != (T,):
            raise ValueError(f"Run.t must have shape ({T},); got {np.shape(self.t)}")
        if T > 1 and not np.all(np.diff(self.t) > 0):
            raise ValueError("Run.t must be strictly increasing")

    def __len__(self) -> int:
        return self.measurements.num_ticks

    def default_params(self, **kwargs) -> Params:
        """``Params.default(run.shape)`` with this run's finger radius (keyword arguments pass through)."""
        kwargs.setdefault("finger_radius", self.finger_radius)
        return Params.default(self.shape, **kwargs)
