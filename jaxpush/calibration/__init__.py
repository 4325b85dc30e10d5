"""Fitting noise models and the pressure constant to logs with ground truth (``jax.grad``), and
the residual statistics that fitting starts from."""

from jaxpush.calibration.fit import FITTED_COSTS, NoiseScales, fit_noise_scales, tracking_loss
from jaxpush.calibration.residuals import residuals_at_truth

__all__ = ["FITTED_COSTS", "NoiseScales", "fit_noise_scales", "residuals_at_truth", "tracking_loss"]
