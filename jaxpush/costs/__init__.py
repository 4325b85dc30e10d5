"""The paper's costs as pure JAX functions, one module each, and the factor graph they form.

- :mod:`jaxpush.costs.motion`: M, eq. 2 (the limit-surface pushing model);
- :mod:`jaxpush.costs.motion_models`: the limit surfaces it can use (Ellipsoid, Quartic, Residual);
- :mod:`jaxpush.costs.contact`: C, eq. 3 (sensed contact point against the closest boundary point);
- :mod:`jaxpush.costs.vision`: V, eq. 4 (the tag pose);
- :mod:`jaxpush.costs.prior`: S, eq. 4 (the stationary prior), and the Gaussian pose prior;
- :mod:`jaxpush.costs.factors`: the factor kinds of eq. 1 declared as data, and the total cost.
"""

from jaxpush.costs.contact import contact_residual
from jaxpush.costs.factors import FACTORS, FactorKind, total_cost
from jaxpush.costs.motion import model_residual, motion_residual
from jaxpush.costs.motion_models import Ellipsoid, MotionModel, Push, Quartic, Residual
from jaxpush.costs.prior import pose_prior_residual, stationary_residual
from jaxpush.costs.vision import vision_residual

__all__ = ["FACTORS", "Ellipsoid", "FactorKind", "MotionModel", "Push", "Quartic", "Residual", "contact_residual", "model_residual",
           "motion_residual", "pose_prior_residual",
           "stationary_residual", "total_cost", "vision_residual"]
