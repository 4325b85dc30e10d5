"""Estimator parameters: noise models, robust thresholds and the pushing model's constants.

Every numeric field is a differentiable leaf, so ``jax.grad`` can calibrate any of them.
Square-root information matrices ``R`` whiten a residual ``r`` as ``R @ r`` (``RᵀR`` is
the information, the inverse covariance).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush.costs.motion import MOTION_FORMS

MM = 1e-3
DEG = np.pi / 180.0

PAPER_STATIONARY_SIGMAS = (0.114 * MM, 0.128 * MM, 1.29 * DEG)  # per tick, the authors' values
PUSHING_STATIONARY_SIGMAS = (1.0 * MM, 1.12 * MM, 0.5 * DEG)  # per tick, jaxpush's default


def sqrt_information(covariance) -> jax.Array:
    """Lower-triangular square-root information ``R = L⁻¹`` (``RᵀR = Σ⁻¹``, ``Σ = LLᵀ``) of a covariance (n, n)."""
    cov = jnp.asarray(covariance, dtype=jnp.float64)
    chol = jnp.linalg.cholesky(cov)  # Σ = L Lᵀ  =>  Σ⁻¹ = L⁻ᵀ L⁻¹, so R = L⁻¹
    return jax.scipy.linalg.solve_triangular(chol, jnp.eye(cov.shape[0]), lower=True)


def diagonal_sqrt_information(sigmas) -> jax.Array:
    """``diag(1/σ)`` for independent standard deviations ``sigmas`` (n,)."""
    return jnp.diag(1.0 / jnp.asarray(sigmas, dtype=jnp.float64))


def covariance_from_sigmas(sigmas, correlations) -> np.ndarray:
    """Covariance (n, n) from standard deviations (n,) and a correlation dict {(i, j): rho}."""
    s = np.asarray(sigmas, dtype=np.float64)
    corr = np.eye(len(s))
    for (i, j), rho in correlations.items():
        corr[i, j] = corr[j, i] = rho
    return corr * np.outer(s, s)


class Params(eqx.Module):
    """All parameters of the four costs and the estimators.

    - ``vision_sqrt_info`` (3, 3): whitens vision residuals (m, m, rad).
    - ``stationary_sqrt_info`` (3, 3): whitens the per-tick stationary prior (m, m, rad).
    - ``contact_sqrt_info`` (3, 3): whitens the contact residual (B − A in m, 2 rows; signed
      distance minus finger radius in m, 1 row).
    - ``motion_sqrt_info`` (3, 3): whitens the motion residual; the paper form has two
      rows (units N·m², third row identically zero), the safe form three (m).
    - ``initial_sqrt_info`` (3, 3): prior on the first pose (m, m, rad).
    - ``vision_huber``, ``contact_huber``, ``motion_huber``: Huber thresholds on the
      whitened residual norm of each factor (dimensionless; ``inf`` = quadratic).
    - ``pressure_constant``: limit-surface constant ``c = m_max / f_max`` (m).
    - ``finger_radius`` (m); ``contact_threshold`` (N): contact when ``‖f‖ >= τ``.
    - ``contact_gate`` (m): a finger's contact counts only while the finger is near the
      object at the pose being evaluated, so force on a finger far from the object (a false
      contact, a bumped sensor) is ignored instead of dragging the estimate: in the contact
      cost while ``|sd(p) − r| ≤ gate``, in the motion cost while the finger is within
      ``gate`` of the circle that circumscribes the polygon (``inf``: no gate; the gate
      itself has no gradient).
    - ``motion_form`` (static): ``"paper"`` or ``"safe"`` (DESIGN.md section 2).
    """

    vision_sqrt_info: jax.Array
    stationary_sqrt_info: jax.Array
    contact_sqrt_info: jax.Array
    motion_sqrt_info: jax.Array
    initial_sqrt_info: jax.Array
    vision_huber: jax.Array
    contact_huber: jax.Array
    motion_huber: jax.Array
    pressure_constant: jax.Array
    finger_radius: jax.Array
    contact_threshold: jax.Array
    contact_gate: jax.Array
    motion_form: str = eqx.field(static=True, default="paper")

    def __check_init__(self):
        if self.motion_form not in MOTION_FORMS:
            raise ValueError(f"Params.motion_form must be one of {MOTION_FORMS}; got {self.motion_form!r}")
        for name in ("vision_sqrt_info", "stationary_sqrt_info", "contact_sqrt_info",
                     "motion_sqrt_info", "initial_sqrt_info"):
            value = getattr(self, name)
            if jnp.shape(value) != (3, 3):
                raise ValueError(f"Params.{name} must have shape (3, 3); got {jnp.shape(value)}")

    @classmethod
    def default(cls, shape=None, *, motion_form: str = "paper", finger_radius: float = 3.125 * MM,
                contact_threshold: float = 0.4, contact_gate: float = 30 * MM,
                stationary_sigmas=PUSHING_STATIONARY_SIGMAS) -> "Params":
        """The authors' reference values (DESIGN.md section 4), except the stationary prior.

        The paper's stationary prior, σ = (0.114 mm, 0.128 mm, 1.29°) per tick, says the object
        moves about 0.1 mm per tick, but a push at 60 mm/s moves it 0.6 mm per 10 ms tick, and
        with it (or with 0.5 mm) the window smoother lags pushes and, on a one-finger push
        without the tag, lets the object slide along the finger instead of moving with it.
        The default is therefore (1.0 mm, 1.12 mm, 0.5°) per tick: on the simulated standard
        procedure (rect1/plywood, 5 seeds) the window-200 RMSE is 7.9 mm / 1.7° with it
        against 10.3 mm / 3.9° with (0.5 mm, 1.29°) (``benchmarks/accuracy.py``, parameter
        study). Pass ``stationary_sigmas=PAPER_STATIONARY_SIGMAS`` (or use :meth:`paper`) for
        the original.

        ``shape`` (a :class:`jaxpush.Shape`) supplies the pressure constant ``c``; without
        one, the authors' ``c = 0.0383 m`` is used. The safe motion form has no published
        σ; it uses 0.06 mm per tick (10 % of a 0.6 mm step at 60 mm/s and 100 Hz).
        """
        vision_cov = covariance_from_sigmas([4.80 * MM, 2.69 * MM, 2.95 * DEG], {(0, 2): 0.30, (1, 2): 0.21})
        motion_sigma = 4.47e-6 if motion_form == "paper" else 0.06 * MM
        c = 0.0383 if shape is None else shape.pressure_constant
        f64 = lambda v: jnp.asarray(v, dtype=jnp.float64)  # noqa: E731
        return cls(
            vision_sqrt_info=sqrt_information(vision_cov),
            stationary_sqrt_info=diagonal_sqrt_information(stationary_sigmas),
            contact_sqrt_info=diagonal_sqrt_information([0.707 * MM, 0.707 * MM, 2.0 * MM]),
            motion_sqrt_info=diagonal_sqrt_information([motion_sigma] * 3),
            initial_sqrt_info=diagonal_sqrt_information([10 * MM, 10 * MM, 0.38]),
            vision_huber=f64(2.0),
            contact_huber=f64(jnp.inf),
            motion_huber=f64(jnp.inf),
            pressure_constant=f64(c),
            finger_radius=f64(finger_radius),
            contact_threshold=f64(contact_threshold),
            contact_gate=f64(contact_gate),
            motion_form=motion_form,
        )

    @classmethod
    def paper(cls, shape=None, **kwargs) -> "Params":
        """Exactly the authors' reference values, including their stationary prior."""
        return cls.default(shape, stationary_sigmas=PAPER_STATIONARY_SIGMAS, **kwargs)
