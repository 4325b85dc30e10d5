"""Residual statistics at ground truth (the paper's Fig. 7): per cost, the mean, the full
covariance and how Gaussian the residuals are."""

from __future__ import annotations

import dataclasses

import numpy as np
from jax.scipy.special import ndtri

from jaxpush.calibration.residuals import params_of_shape, residuals_by_cost


@dataclasses.dataclass(frozen=True)
class ResidualStatistics:
    """One cost's residuals at the labelled poses, over a set of logs.

    - ``cost``: the cost's name; ``count``: n, the residuals.
    - ``raw`` (n, 3): the residuals, in the residual's units; ``whitened`` (n, 3) by the
      parameters' noise model (unit covariance if the model fits).
    - ``mean`` (3,), ``covariance`` (3, 3) (about the mean), ``sigmas`` (3,) and
      ``correlation`` (3, 3) (NaN on an axis that is identically zero) of ``raw``.
    - ``skewness`` (3,), ``excess_kurtosis`` (3,) and ``jarque_bera`` (3,) per axis: JB =
      n/6 (S² + K²/4), χ²(2)-distributed for Gaussian residuals (5.99 at the 5 % level);
      heavy tails show as a large K.
    """

    cost: str
    count: int
    raw: np.ndarray
    whitened: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    sigmas: np.ndarray
    correlation: np.ndarray
    skewness: np.ndarray
    excess_kurtosis: np.ndarray
    jarque_bera: np.ndarray

    @classmethod
    def of(cls, cost: str, raw, whitened) -> "ResidualStatistics":
        raw, whitened = np.asarray(raw, np.float64), np.asarray(whitened, np.float64)
        n = raw.shape[0]
        mean = raw.mean(0)
        centred = raw - mean
        cov = centred.T @ centred / max(n - 1, 1)
        sigmas = np.sqrt(np.diag(cov))
        with np.errstate(invalid="ignore", divide="ignore"):
            correlation = cov / np.outer(sigmas, sigmas)
            m2 = np.mean(centred**2, 0)
            skew = np.mean(centred**3, 0) / m2**1.5
            kurt = np.mean(centred**4, 0) / m2**2 - 3.0
        return cls(cost, n, raw, whitened, mean, cov, sigmas, correlation, skew, kurt, n / 6 * (skew**2 + kurt**2 / 4))

    def qq(self, axis: int, points: int = 200):
        """``(normal quantiles, whitened residual quantiles)`` (points,) each, of ``axis``:
        on a line of slope 1 through 0 when the model's σ fits and the residuals are Gaussian."""
        q = (np.arange(points) + 0.5) / points
        return np.asarray(ndtri(q)), np.quantile(self.whitened[:, axis], q)

    def summary(self) -> dict:
        """The figures as JSON-serialisable lists (residuals left out)."""
        keys = ("count", "mean", "covariance", "sigmas", "correlation", "skewness", "excess_kurtosis", "jarque_bera")
        return {k: np.asarray(getattr(self, k)).tolist() for k in keys}


def residual_statistics(runs, params) -> dict:
    """:class:`ResidualStatistics` per cost (``{name: ...}`` for each factor kind with residuals
    in the data) of ``runs`` (labelled :class:`jaxpush.Run` s, any mix of shapes) at their
    true poses, whitened by the noise models of ``params`` (a :class:`jaxpush.Params`, or a
    function ``shape -> Params`` such as ``Calibration.params``: each shape's c)."""
    runs = list(runs)
    models = params_of_shape(params)(runs[0].shape) if runs else None
    out = {}
    for cost, raw in residuals_by_cost(runs, params).items():
        if raw.shape[0]:
            out[cost] = ResidualStatistics.of(cost, raw, np.asarray(models.noise_model(cost).whiten(raw)))
    return out
