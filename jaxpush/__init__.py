"""jaxpush: real-time planar pose estimation of pushed objects from touch and vision.

Importing jaxpush enables float64 in JAX (information weights span ten orders of
magnitude; float32 would lose them silently).
"""

import jax

jax.config.update("jax_enable_x64", True)

from jaxpush import geometry, metrics, realtime, shapes  # noqa: E402
from jaxpush.measurements import Measurements  # noqa: E402
from jaxpush.noise import NoiseModel  # noqa: E402
from jaxpush.params import Params  # noqa: E402
from jaxpush.shapes import Shape  # noqa: E402
from jaxpush.solvers.baseline import vision_baseline  # noqa: E402
from jaxpush.solvers.batch import SmoothResult, smooth  # noqa: E402
from jaxpush.solvers.solution import Solution  # noqa: E402
from jaxpush.solvers.ekf import ekf  # noqa: E402
from jaxpush.solvers.window import WindowEstimator, WindowState  # noqa: E402
from jaxpush.run import Run  # noqa: E402
from jaxpush.camera_frames import CameraFrames  # noqa: E402
from jaxpush.estimators import estimate  # noqa: E402
from jaxpush.io.health import SensorFault  # noqa: E402
from jaxpush import calibration, costs, evaluation, io, sim  # noqa: E402

__all__ = [
    "CameraFrames", "Measurements", "NoiseModel", "Params", "Run", "SensorFault", "Shape", "SmoothResult", "Solution", "WindowEstimator",
    "WindowState", "calibration", "costs", "ekf", "estimate", "evaluation", "geometry", "io", "metrics", "realtime", "shapes", "sim", "smooth",
    "vision_baseline",
]
