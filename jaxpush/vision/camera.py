"""A calibrated camera: pinhole intrinsics, OpenCV's 5-coefficient lens distortion and its
pose in the world.

Frames: the world has z up and the table at z = 0 (metres); the camera frame is OpenCV's
(x to the right of the image, y down, z along the optical axis, metres). Pixels are OpenCV's:
(u, v) with u to the right and v down, the centre of the top-left pixel at (0, 0).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import cv2
import numpy as np

from jaxpush._checks import above, integer_at_least
from jaxpush._json import loads

__all__ = ["Camera"]

FORMAT = "jaxpush.camera"
FORMAT_VERSION = 1
MAX_DISTANCE = 10.0  # m: a camera over a table farther than this from the world origin is a translation in mm
RIGID_TOLERANCE = 1e-6  # |R^T R - I| and |det R - 1| allowed in T_world_camera
_UNDISTORT_CRITERIA = (3, 100, 1e-12)  # cv2.TERM_CRITERIA_COUNT | EPS; the default (5 steps) leaves pixel errors


def _array(name, value, shape) -> np.ndarray:
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"Camera.{name} must be a {shape} array of numbers; got {type(value).__name__}") from None
    if a.shape != shape:
        raise ValueError(f"Camera.{name} must have shape {shape}; got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"Camera.{name} must be finite; got {a.tolist()}")
    a.setflags(write=False)
    return a


def _points(where, value, width) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{where} must have shape (N, {width}); got {a.shape}")
    return a


def _check_principal_point(K: np.ndarray, width: int, height: int) -> None:
    """``ValueError`` when the principal point (K[0, 2], K[1, 2]) px lies farther outside the
    image than its own size (intrinsics of another image size, or a typing slip)."""
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (-width <= cx <= 2 * width and -height <= cy <= 2 * height):
        raise ValueError(f"Camera.K: the principal point ({cx!r}, {cy!r}) px lies far outside the {width} x {height} "
                         f"px image (more than its size beyond an edge)")


@dataclasses.dataclass(frozen=True, eq=False)
class Camera:
    """A camera: ``K`` (3, 3) intrinsics in pixels (``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``,
    no skew: OpenCV's projection ignores it), ``distortion`` (5,) OpenCV's ``(k1, k2, p1, p2,
    k3)`` (dimensionless), ``T_world_camera`` (4, 4) the camera's pose in the world (a rigid
    transform taking camera-frame points, m, to world points, m), and the image ``width`` and
    ``height`` in pixels. Arrays are float64 and read-only. Invalid values raise
    ``ValueError`` naming the field, also for a camera farther than
    :data:`MAX_DISTANCE` (10 m) from the world origin (a translation in mm) or a principal
    point farther outside the image than its size."""

    K: np.ndarray
    distortion: np.ndarray
    T_world_camera: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        K = _array("K", self.K, (3, 3))
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise ValueError(f"Camera.K must be upper-triangular with K[2, 2] = 1; got {K.tolist()}")
        if K[0, 1] != 0:
            raise ValueError(f"Camera.K must have no skew (K[0, 1] = 0; OpenCV ignores it); got {K[0, 1]!r}")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError(f"Camera.K must have positive focal lengths (px); got fx={K[0, 0]!r}, fy={K[1, 1]!r}")
        distortion = _array("distortion", self.distortion, (5,))
        T = _array("T_world_camera", self.T_world_camera, (4, 4))
        R = T[:3, :3]
        if (not np.array_equal(T[3], [0, 0, 0, 1]) or np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOLERANCE
                or abs(np.linalg.det(R) - 1) > RIGID_TOLERANCE):
            raise ValueError("Camera.T_world_camera must be a rigid transform (a rotation with det +1 and a "
                             f"translation, last row 0 0 0 1); got {T.tolist()}")
        distance = float(np.linalg.norm(T[:3, 3]))
        if distance > MAX_DISTANCE:
            raise ValueError(f"Camera.T_world_camera: the camera is {distance:.4g} m from the world origin, more than "
                             f"{MAX_DISTANCE} m (m; a translation in mm?); got translation {T[:3, 3].tolist()}")
        for name in ("width", "height"):
            object.__setattr__(self, name, integer_at_least(getattr(self, name), 1, f"Camera.{name}", "pixels"))
        _check_principal_point(K, self.width, self.height)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "distortion", distortion)
        object.__setattr__(self, "T_world_camera", T)

    # --- geometry -------------------------------------------------------------------------

    @property
    def position(self) -> np.ndarray:
        """The camera centre in the world (3,) (m)."""
        return self.T_world_camera[:3, 3].copy()

    def to_camera(self, points_world) -> np.ndarray:
        """World points (N, 3) (m) in the camera frame (N, 3) (m)."""
        p = _points("Camera.to_camera: points_world", points_world, 3)
        R, t = self.T_world_camera[:3, :3], self.T_world_camera[:3, 3]
        return (p - t) @ R

    def project(self, points_world, *, distort: bool = True) -> np.ndarray:
        """Pixels (N, 2) of world points (N, 3) (m), through the lens distortion unless
        ``distort`` is False (the ideal pinhole). Points at or behind the camera's plane
        (camera z <= 0) give NaN."""
        pc = self.to_camera(points_world)
        out = np.full((len(pc), 2), np.nan)
        front = pc[:, 2] > 0
        if front.any():
            dist = self.distortion if distort else np.zeros(5)
            uv, _ = cv2.projectPoints(pc[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, dist)
            out[front] = uv.reshape(-1, 2)
        return out

    def normalized(self, pixels) -> np.ndarray:
        """Undistorted normalised image coordinates (N, 2) (x/z, y/z in the camera frame) of
        pixels (N, 2)."""
        uv = _points("Camera.rays: pixels", pixels, 2)
        if not len(uv):
            return np.zeros((0, 2))
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4: the iterative solve's criteria are its own function's
            xy = cv2.undistortPointsIter(uv.reshape(-1, 1, 2), self.K, self.distortion, None, None,
                                         _UNDISTORT_CRITERIA)
        else:  # OpenCV 5: an argument of undistortPoints
            xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.distortion, None, None, None,
                                     _UNDISTORT_CRITERIA)
        return xy.reshape(-1, 2).astype(np.float64)

    def rays(self, pixels) -> tuple[np.ndarray, np.ndarray]:
        """The viewing rays of pixels (N, 2): ``(origins (N, 3), directions (N, 3))`` in the
        world (m; unit directions), the lens distortion undone."""
        xy = self.normalized(pixels)
        d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        R, t = self.T_world_camera[:3, :3], self.T_world_camera[:3, 3]
        return np.tile(t, (len(d), 1)), d @ R.T

    # --- constructors, files ---------------------------------------------------------------

    @classmethod
    def looking_down(cls, width: int, height: int, fov_deg: float, height_m: float, tilt_deg: float = 0.0, *,
                     target_xy=(0.0, 0.0), yaw_deg: float = 0.0, distortion=(0.0, 0.0, 0.0, 0.0, 0.0)) -> "Camera":
        """A camera ``height_m`` (m) above the table whose optical axis meets the table at
        ``target_xy`` (m), tilted ``tilt_deg`` from the vertical (the camera sits on the -y
        side of the target and looks towards +y; ``yaw_deg`` turns that about the world z
        axis). Untilted and unturned, the image shows the table as a map: world +x to the
        right, +y up. ``fov_deg`` is the horizontal field of view of the ideal pinhole; square
        pixels, principal point at the image centre."""
        if not (0 < fov_deg < 180):
            raise ValueError(f"Camera.looking_down: fov_deg must be in (0, 180); got {fov_deg!r}")
        above(height_m, 0, "Camera.looking_down: height_m", unit="m")
        if not (-90 < tilt_deg < 90):
            raise ValueError(f"Camera.looking_down: tilt_deg must be in (-90, 90); got {tilt_deg!r}")
        f = (width / 2) / math.tan(math.radians(fov_deg) / 2)
        K = [[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]]
        a, b = math.radians(tilt_deg), math.radians(yaw_deg)
        tilt = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        yaw = np.array([[math.cos(b), -math.sin(b), 0], [math.sin(b), math.cos(b), 0], [0, 0, 1]])
        R = yaw @ tilt @ np.diag([1.0, -1.0, -1.0])  # columns: the camera's x, y, z axes in the world
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.array([target_xy[0], target_xy[1], 0.0]) - R[:, 2] * (height_m / math.cos(a))
        return cls(np.array(K), distortion, T, width, height)

    def to_dict(self) -> dict:
        """The camera as JSON-ready data, with its units."""
        return {"format": FORMAT, "format_version": FORMAT_VERSION,
                "units": {"K": "px", "distortion": "OpenCV (k1, k2, p1, p2, k3), dimensionless",
                          "T_world_camera": "camera pose in the world (z up, table at z = 0), m",
                          "width": "px", "height": "px"},
                "width": self.width, "height": self.height, "K": self.K.tolist(),
                "distortion": self.distortion.tolist(), "T_world_camera": self.T_world_camera.tolist()}

    def save(self, path, **notes) -> Path:
        """Write the camera to ``path`` (JSON); ``notes`` (JSON-serialisable, e.g. the
        calibration's reprojection error) are stored under ``"notes"``. Returns the path."""
        data = self.to_dict()
        if notes:
            data["notes"] = notes
        path = Path(path)
        path.write_text(json.dumps(data, indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path) -> "Camera":
        """The camera saved at ``path``; ``ValueError`` naming the file when it is not one."""
        path = Path(path)
        try:
            data = loads(path.read_text(), str(path))
        except FileNotFoundError:
            raise ValueError(f"{path}: no such camera file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path}: not a camera file ({error})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{path}: not a camera file (no \"format\": \"{FORMAT}\")")
        if data.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path}: camera file format_version {data.get('format_version')!r}; this jaxpush "
                             f"reads {FORMAT_VERSION}")
        missing = [k for k in ("K", "distortion", "T_world_camera", "width", "height") if k not in data]
        if missing:
            raise ValueError(f"{path}: camera file lacks {', '.join(missing)}")
        try:
            return cls(data["K"], data["distortion"], data["T_world_camera"], data["width"], data["height"])
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    def with_pose(self, T_world_camera) -> "Camera":
        """The same intrinsics at another pose ``T_world_camera`` (4, 4)."""
        return Camera(self.K, self.distortion, T_world_camera, self.width, self.height)
