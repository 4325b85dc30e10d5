"""Camera frames as log data: :class:`CameraFrames`, one camera's images, capture times and
calibration, which a simulated run carries (:func:`jaxpush.sim.images.log_frames`) and
:func:`jaxpush.io.mcap.write` writes for Foxglove's image panel
(:mod:`jaxpush.io.camera_messages`)."""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable

import numpy as np

__all__ = ["CameraFrames", "FORMATS"]

FORMATS = ("jpeg", "png")


@dataclasses.dataclass(frozen=True)
class CameraFrames:
    """Frames of one camera: ``camera`` (a :class:`jaxpush.vision.Camera`, or anything with
    its ``K`` (3, 3) px, ``distortion`` (5,), ``T_world_camera`` (4, 4) and ``width``,
    ``height`` px), ``t`` (N,) capture times (s, on the log's clock: that of its streams, as
    a tag frame's ``t_capture``), ``images`` N grey (H, W) or BGR (H, W, 3) uint8 arrays of
    the camera's size (any iterable, consumed as the log is written), ``format`` (``"jpeg"``
    or ``"png"``), ``quality`` (JPEG, 1-100), ``topic`` and ``frame_id`` (the camera's frame in
    the scene, OpenCV's axes: x right, y down, z forward)."""

    camera: Any
    t: np.ndarray
    images: Iterable
    format: str = "jpeg"
    quality: int = 90
    topic: str = "/camera"
    frame_id: str = "camera"

    def __post_init__(self):
        t = np.asarray(self.t, np.float64)
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise ValueError(f"CameraFrames.t must be finite capture times (N,) (s); got shape {t.shape}")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise ValueError("CameraFrames.t must be strictly increasing")
        if self.format not in FORMATS:
            raise ValueError(f"CameraFrames.format must be one of {', '.join(FORMATS)}; got {self.format!r}")
        if isinstance(self.quality, bool) or not isinstance(self.quality, int) or not 1 <= self.quality <= 100:
            raise ValueError(f"CameraFrames.quality must be an integer in [1, 100]; got {self.quality!r}")
        if not (isinstance(self.topic, str) and self.topic.startswith("/") and len(self.topic) > 1):
            raise ValueError(f"CameraFrames.topic must be a topic name such as '/camera'; got {self.topic!r}")
        for name in ("K", "distortion", "T_world_camera", "width", "height"):
            if not hasattr(self.camera, name):
                raise ValueError(f"CameraFrames.camera must be a jaxpush.vision.Camera (it has no {name!r})")
        object.__setattr__(self, "t", t)
