"""Learning the noise models and the pressure constant from logs with ground truth.

- :func:`fit` (``method="mle"``): maximum likelihood of each cost's residuals at the true
  poses, c per shape and a multiplier shared by all shapes; returns a :class:`Calibration`
  (``calibration.params(shape)``, ``save``/``load``).
- :func:`residual_statistics`: per cost, the residuals' mean, covariance and normality
  (the paper's Fig. 7); :func:`residuals_at_truth` one run's residuals.
- :func:`fit_noise_scales`, :func:`tracking_loss`: scale multipliers fitted to the batch
  smoother's error through its implicit gradients.
"""

from jaxpush.calibration.calibrate import Calibration, fit
from jaxpush.calibration.scales import FITTED_COSTS, NoiseScales, fit_noise_scales, tracking_loss
from jaxpush.calibration.residuals import residuals_at_truth
from jaxpush.calibration.statistics import ResidualStatistics, residual_statistics

__all__ = ["Calibration", "FITTED_COSTS", "NoiseScales", "ResidualStatistics", "fit", "fit_noise_scales",
           "residual_statistics", "residuals_at_truth", "tracking_loss"]
