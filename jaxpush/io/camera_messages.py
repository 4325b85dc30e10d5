"""Camera frames in a log, for Foxglove's image panel: :class:`jaxpush.CameraFrames` given to
:func:`jaxpush.io.mcap.write` become, per frame, a ``foxglove.CompressedImage`` on
``<topic>/image`` and a ``foxglove.CameraCalibration`` on ``<topic>/calibration`` (both
stamped at the capture time), and the camera's pose in the world on
``/foxglove/tf/<frame_id>`` (``foxglove.FrameTransforms``), so that Foxglove shows the camera
view beside the 3-D scene and can draw the scene into it. Display only: :func:`read`
ignores these topics (they are counted in ``run.settings["other_channels"]``).

The images are encoded with OpenCV (``jaxpush[vision]``), imported only when frames are
written.
"""

from __future__ import annotations

import base64

import numpy as np

from jaxpush.camera_frames import CameraFrames
from jaxpush.io import schemas as S
from jaxpush.io import topics

__all__ = ["add_camera_messages", "calibration"]


def _encode(image, frames: CameraFrames, k: int) -> bytes:
    import cv2

    a = np.asarray(image)
    size = (frames.camera.height, frames.camera.width)
    if a.dtype != np.uint8 or a.shape[:2] != size or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"CameraFrames: image {k} must be a grey (H, W) or BGR (H, W, 3) uint8 array of the camera's "
                         f"size {size[1]} x {size[0]} px; got {a.dtype} {a.shape}")
    params = [cv2.IMWRITE_JPEG_QUALITY, frames.quality] if frames.format == "jpeg" else []
    ok, data = cv2.imencode(".jpg" if frames.format == "jpeg" else ".png", a, params)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise ValueError(f"CameraFrames: image {k} could not be encoded as {frames.format}")
    return data.tobytes()


def calibration(camera, stamp: dict, frame_id: str) -> dict:
    """The ``foxglove.CameraCalibration`` message of ``camera`` (``plumb_bob`` distortion: OpenCV's
    k1, k2, p1, p2, k3; no rectification, so R is the identity and P is K beside a zero column)."""
    K = np.asarray(camera.K, np.float64)
    P = np.c_[K, np.zeros(3)]
    return {"timestamp": stamp, "frame_id": frame_id, "width": int(camera.width), "height": int(camera.height),
            "distortion_model": "plumb_bob", "D": [float(v) for v in np.asarray(camera.distortion)],
            "K": K.ravel().tolist(), "R": np.eye(3).ravel().tolist(), "P": P.ravel().tolist()}


def add_camera_messages(add, frames: CameraFrames, epoch_ns: int) -> int:
    """Add the messages of ``frames`` through ``add(topic, schema, log_ns, message)``; returns
    the number of frames. ``ValueError`` when the images are not as many as the times, or
    not uint8 images of the camera's size."""
    T = np.asarray(frames.camera.T_world_camera, np.float64)
    count = 0
    for k, image in enumerate(frames.images):
        if k >= len(frames.t):
            raise ValueError(f"CameraFrames: more images than capture times ({len(frames.t)})")
        t_ns = epoch_ns + int(round(float(frames.t[k]) * 1e9))
        stamp = S.time(t_ns)
        data = _encode(image, frames, k)
        add(f"{frames.topic}/image", "foxglove.CompressedImage", t_ns,
            {"timestamp": stamp, "frame_id": frames.frame_id, "data": base64.b64encode(data).decode("ascii"),
             "format": frames.format})
        add(f"{frames.topic}/calibration", "foxglove.CameraCalibration", t_ns,
            calibration(frames.camera, stamp, frames.frame_id))
        add(topics.foxglove(f"tf/{frames.frame_id}"), "foxglove.FrameTransforms", t_ns, {"transforms": [
            {"timestamp": stamp, "parent_frame_id": S.WORLD, "child_frame_id": frames.frame_id,
             "translation": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
             "rotation": S.rotation_quaternion(T[:3, :3])}]})
        count += 1
    if count != len(frames.t):
        raise ValueError(f"CameraFrames: {count} images for {len(frames.t)} capture times")
    return count
