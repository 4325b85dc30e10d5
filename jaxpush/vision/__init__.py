"""The camera front end: AprilTag (36h11) detection in images, the planar pose of a tagged
object on the table, camera calibration, and a renderer of the tagged object for the simulator.

- :class:`Camera` (:mod:`jaxpush.vision.camera`): intrinsics, distortion, pose in the world;
- :func:`detect`, :class:`TagDetection` (:mod:`jaxpush.vision.tags`): tag detections with
  the planar pose and its covariance;
- :func:`render_tag_scene`, :class:`RenderSettings` (:mod:`jaxpush.vision.render`);
- :func:`calibrate_intrinsics`, :func:`extrinsics_from_table_tag`, :class:`CharucoBoard`
  (:mod:`jaxpush.vision.calibrate`).

Needs OpenCV with its contrib modules (``pip install 'jaxpush[vision]'``); ``import jaxpush``
alone does not import it.
"""

try:
    import cv2  # noqa: F401
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError("jaxpush.vision needs OpenCV with the aruco module: pip install 'jaxpush[vision]' "
                      "(opencv-contrib-python-headless)") from error

from jaxpush.vision.board import CharucoBoard  # noqa: E402
from jaxpush.vision.calibrate import IntrinsicsResult, calibrate_intrinsics, extrinsics_from_table_tag  # noqa: E402
from jaxpush.vision.camera import Camera  # noqa: E402
from jaxpush.vision.render import Occluder, RenderSettings, render_board, render_tag_scene  # noqa: E402
from jaxpush.vision.tags import TagDetection, detect, planar_pose, to_tag_samples  # noqa: E402

__all__ = ["Camera", "CharucoBoard", "IntrinsicsResult", "Occluder", "RenderSettings", "TagDetection",
           "calibrate_intrinsics", "detect", "extrinsics_from_table_tag", "planar_pose", "render_board",
           "render_tag_scene", "to_tag_samples"]
