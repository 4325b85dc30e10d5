"""Learning the noise models and the pressure constant from logs with ground truth.

- :func:`fit`: ``method="mle"``, maximum likelihood of each cost's residuals at the true
  poses, c per shape and a multiplier shared by all shapes; ``method="e2e"``, that fit
  refined end to end (each cost's σ per axis, c and the camera correction tuned to the
  batch smoother's error against the truth through its implicit gradients,
  :mod:`jaxpush.calibration.end_to_end`). Returns a :class:`Calibration`
  (``calibration.params(shape)``, ``save``/``load``).
- :func:`residual_statistics`: per cost, the residuals' mean, covariance and normality
  (the paper's Fig. 7); :func:`residuals_at_truth` one run's residuals.
"""

from jaxpush.calibration.calibrate import Calibration, fit
from jaxpush.calibration.end_to_end import Refinement, refine
from jaxpush.calibration.residuals import residuals_at_truth
from jaxpush.calibration.statistics import ResidualStatistics, residual_statistics

__all__ = ["Calibration", "Refinement", "ResidualStatistics", "fit", "refine", "residual_statistics",
           "residuals_at_truth"]
