"""AprilTag (36h11) detection and the planar pose of a tag lying on the object's top face.

:func:`detect` finds the tags with OpenCV's ArUco module and turns each one's four corners
into the planar pose (x, y, θ) of the tag's centre in the world: the tag lies at a known
height on the object's top face, parallel to the table, so each corner's viewing ray (lens
distortion undone) is intersected with the plane z = ``tag_height`` and a 2-D rigid
transform is fitted, in closed form, from the tag's model corners (±tag_size/2) to the four
intersections. Unlike a free 6-DoF solve (``solvePnP``) this cannot flip (the planar pose
ambiguity of a small square) and uses what is known: the plane. θ is the direction of the
tag's x axis (OpenCV's convention: x to the right of the printed tag, y up, z out of it).

A detection is rejected (not returned) when a corner's ray misses the plane (parallel to
it, or meeting it behind the camera) or when the four intersections are not the tag's
square: their RMS distance from the fitted square exceeds ``max_residual`` · tag_size (a
misdetection, a tag at another height), and when the tag is not seen whole. A partly hidden
tag mostly breaks ArUco's quad or its bits; but a dark occluder lined up with the tag can
merge with its black border and still decode (after bit correction) with wrong corners, so
every detection must also show its black border and the white margin around it intact all
round (:func:`fully_visible`; tests/test_vision.py).

**Covariance.** The corners' pixel noise (σ = ``corner_sigma_px``, independent per
coordinate) is propagated to first order through the ray-plane intersection and the rigid
fit (Jacobian by central differences): ``Σ = σ² J Jᵀ`` (3, 3) in (m, m, rad). It holds the
geometry (distance, viewing angle, tag size in the image); a tag seen at a grazing angle
gets a larger covariance along the foreshortened direction.

**Corner refinement** (``cv2.aruco.CORNER_REFINE_*``), measured on 40 tags (40 mm, ids
and poses random) rendered at 640 x 480 with the default
:class:`~jaxpush.vision.render.RenderSettings`, cameras 0.4-0.9 m up, tilted 0-40°, lens
distortion k1 = -0.2; pose error
RMS over the 40, and the median detection time on one core:

=========  =============  ============  ==========  ==========================
method     position (mm)  angle (deg)   time (ms)   corner bias
=========  =============  ============  ==========  ==========================
none       0.31           0.79          1.0         0.67 px inward
subpix     0.18           0.82          1.0         0.37 px inward
contour    0.08           0.19          0.9         0.82 px inward (symmetric)
apriltag   0.11           0.21          85          (+0.44, +0.43) px shift
=========  =============  ============  ==========  ==========================

CONTOUR is the most accurate and as fast as no refinement, so it is the default. Its
corners sit inside the tag's edge (the contour runs through the centres of the dark
boundary pixels), the same on every side: that shrinks the fitted square (``scale`` < 1)
but moves neither its centre nor θ. SUBPIX's corner window drifts on small tags (θ errors
up to 1.9°). APRILTAG's quad search is slow on noisy images and its corners use the pixel-
corner origin (half a pixel off OpenCV's pixel-centre convention: subtract 0.5 to use them).

**Corner noise.** Over noise draws and small pose jitter (±5 mm, ±0.1 rad), the pose
scatter of CONTOUR matches the first-order covariance with an effective corner noise of
0.035-0.11 px per axis across five geometries (geometric mean 0.065 px): hence
:data:`CORNER_SIGMA_PX` = 0.07 px, which holds for the renderer's defaults (noise 2 DN,
blur 0.7 px). A real camera (motion blur, rolling shutter, worse optics) is noisier: set
``corner_sigma_px`` from its own pose scatter; the covariance scales with its square.

**Grazing angles.** With the camera 0.6 m from a 40 mm tag at 640 x 480 (60° field of
view), the tag is detected in every frame up to 70° from its normal (errors ≤ 0.3 mm,
0.5°); at 75° in 7 of 10 (the corner intersections stop being square: the detector's
half-pixel inward bias, stretched by the foreshortening, exceeds ``max_residual``, and a
few frames are dropped for it); from 80° ArUco finds no tag. The covariance grows along
the foreshortened direction (σ_y 0.27 mm at 0°, 0.83 mm at 70°, at σ = 0.5 px).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, NamedTuple

import cv2
import numpy as np

from jaxpush._checks import above, at_least, integer_at_least, plausible_length, real_number
from jaxpush.vision._image import grey_image
from jaxpush.vision.camera import Camera

__all__ = ["TagDetection", "detect", "planar_pose", "to_tag_samples", "REFINEMENTS", "DEFAULT_REFINEMENT",
           "CORNER_SIGMA_PX", "MAX_RESIDUAL",
           "MAX_SCALE_ERROR", "PlanarFit", "fully_visible"]

REFINEMENTS = {"none": cv2.aruco.CORNER_REFINE_NONE, "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
               "contour": cv2.aruco.CORNER_REFINE_CONTOUR, "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG}
DEFAULT_REFINEMENT = "contour"
CORNER_SIGMA_PX = 0.07  # px, per corner coordinate: measured on rendered frames, see the module docstring
MAX_RESIDUAL = 0.03  # RMS misfit of the corner intersections to a square, as a fraction of tag_size
MAX_SCALE_ERROR = 0.2  # the fitted square's side may differ from tag_size by this fraction
_FD_STEP_PX = 0.05
TAG_CELLS = 8  # a 36h11 tag's black square is 8 x 8 cells: 6 x 6 data cells in a one-cell black border


@dataclasses.dataclass(frozen=True)
class TagDetection:
    """One detected tag: ``id`` (36h11), ``corners`` (4, 2) px in the image as detected
    (the printed tag's top-left, top-right, bottom-right, bottom-left), ``pose`` (3,) the
    tag centre's planar pose in the world (x m, y m, θ rad, θ the direction of the tag's x
    axis, in (-π, π]), ``covariance`` (3, 3) of the pose (m², m·rad, rad²) and ``residual``
    (m) the RMS misfit of the corner intersections to the fitted square."""

    id: int
    corners: np.ndarray
    pose: np.ndarray
    covariance: np.ndarray
    residual: float


_DETECTORS: dict = {}


def _detector(refinement: str):
    if refinement not in REFINEMENTS:
        raise ValueError(f"refinement must be one of {', '.join(REFINEMENTS)}; got {refinement!r}")
    if refinement not in _DETECTORS:
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = REFINEMENTS[refinement]
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        _DETECTORS[refinement] = cv2.aruco.ArucoDetector(dictionary, params)
    return _DETECTORS[refinement]


_APRILTAG_OFFSET: list = []


def apriltag_offset() -> np.ndarray:
    """What to add (2,) px to CORNER_REFINE_APRILTAG's corners to put them on OpenCV's pixel
    grid (pixel centres at integers): measured once on a synthetic tag whose corners are
    known exactly, and rounded to half pixels. (OpenCV 5.1 gives them on the AprilTag
    library's grid, pixel centres at +0.5: the offset is -0.5 px.)"""
    if not _APRILTAG_OFFSET:
        cell, at = 12, 60
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        image = np.full((2 * at + TAG_CELLS * cell, 2 * at + TAG_CELLS * cell), 255, np.uint8)
        image[at:at + TAG_CELLS * cell, at:at + TAG_CELLS * cell] = cv2.aruco.generateImageMarker(
            dictionary, 0, TAG_CELLS * cell, borderBits=1)
        found, _, _ = _detector("apriltag").detectMarkers(image)
        lo, hi = at - 0.5, at + TAG_CELLS * cell - 0.5
        truth = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]])
        offset = (truth - found[0].reshape(4, 2)).mean(axis=0)
        _APRILTAG_OFFSET.append(np.round(offset * 2) / 2)
    return _APRILTAG_OFFSET[0]


def _model_corners(tag_size: float) -> np.ndarray:
    """The tag's corners (4, 2) in its own frame (m), in ArUco's order: TL, TR, BR, BL (y up)."""
    a = tag_size / 2
    return np.array([[-a, a], [a, a], [a, -a], [-a, -a]])


def _on_plane(camera: Camera, pixels: np.ndarray, height: float) -> np.ndarray:
    """Where the rays of ``pixels`` (..., 2) meet the plane z = ``height``: (..., 2) world xy
    (m), NaN where a ray is parallel to the plane or meets it behind the camera."""
    shape = pixels.shape[:-1]
    origins, directions = camera.rays(pixels.reshape(-1, 2))
    dz = directions[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (height - origins[:, 2]) / dz
    s = np.where((np.abs(dz) > 1e-9) & (s > 0), s, np.nan)
    return (origins[:, :2] + s[:, None] * directions[:, :2]).reshape(*shape, 2)


def _rigid_fit(model: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares 2-D rigid fits (closed-form Procrustes) of ``model`` (4, 2), centred at 0,
    to ``points`` (..., 4, 2): ``(poses (..., 3), shape residuals (...) m, scales (...))``.

    The rigid fit's rotation and translation are those of the best similarity fit, whose
    scale and RMS misfit are returned too: the misfit measures how far the points are from a
    square (whatever its size), the scale how far its size is from the tag's. The corner
    detector's symmetric inward bias (ArUco's contour runs through the centres of the dark
    boundary pixels, half a pixel inside the edge) shrinks the scale but moves neither the
    centre nor θ."""
    centre = points.mean(axis=-2)
    q = points - centre[..., None, :]
    cross = np.sum(model[:, 0] * q[..., 1] - model[:, 1] * q[..., 0], axis=-1)
    dot = np.sum(model[:, 0] * q[..., 0] + model[:, 1] * q[..., 1], axis=-1)
    theta = np.arctan2(cross, dot)
    scale = np.hypot(cross, dot) / np.sum(model ** 2)
    c, s = scale * np.cos(theta), scale * np.sin(theta)
    fitted = np.stack([c[..., None] * model[:, 0] - s[..., None] * model[:, 1],
                       s[..., None] * model[:, 0] + c[..., None] * model[:, 1]], axis=-1)
    residual = np.sqrt(np.mean(np.sum((q - fitted) ** 2, axis=-1), axis=-1))
    return np.concatenate([centre, theta[..., None]], axis=-1), residual, scale


class PlanarFit(NamedTuple):
    """:func:`planar_pose`'s result: ``pose`` (3,) (m, m, rad), ``covariance`` (3, 3),
    ``residual`` (m, the corner intersections' RMS misfit to the best-fitting square of any
    size) and ``scale`` (that square's side over ``tag_size``)."""

    pose: np.ndarray
    covariance: np.ndarray
    residual: float
    scale: float


def _ring(half: float, per_side: int) -> np.ndarray:
    """Points (4 per_side, 2) along the square of half-side ``half`` (tag cells, x right, y down)."""
    t = np.linspace(-half, half, per_side, endpoint=False)
    return np.concatenate([np.c_[t, np.full_like(t, -half)], np.c_[np.full_like(t, half), t],
                           np.c_[-t, np.full_like(t, half)], np.c_[np.full_like(t, -half), -t]])


def fully_visible(grey: np.ndarray, corners, quiet_cells: float = 1.0, min_contrast: float = 20.0) -> bool:
    """Whether the tag whose ``corners`` (4, 2) px were detected in ``grey`` is seen whole: its
    black border ring dark all round and the white quiet zone around it (``quiet_cells`` > 0
    wide, in tag cells) bright all round and in the image, by ``min_contrast`` (DN) at least.

    The ArUco decoder corrects a few wrong bits and fits the quad to whatever dark blob
    holds the tag, so an occluder that covers an edge and merges with the black border can
    still give a detection, with wrong corners; the occluder then darkens the quiet zone (or
    brightens the border) and this check drops it. Samples: bilinear, at the middle of the
    border cells and of the quiet zone's first cell (at most), 4 per cell along each side."""
    model = np.array([[-4, -4], [4, -4], [4, 4], [-4, 4]], np.float32)  # TL, TR, BR, BL in cells, y down
    H = cv2.getPerspectiveTransform(model, np.asarray(corners, np.float32).reshape(4, 2))
    border = _ring(TAG_CELLS / 2 - 0.5, 4 * TAG_CELLS)
    quiet = _ring(TAG_CELLS / 2 + min(quiet_cells, 1.0) / 2, 4 * TAG_CELLS + 4)
    pts = cv2.perspectiveTransform(np.r_[border, quiet].reshape(1, -1, 2).astype(np.float32), H).reshape(-1, 2)
    h, w = grey.shape
    if not np.all((pts >= 0) & (pts <= [w - 1, h - 1])):
        return False
    values = cv2.remap(grey.astype(np.float32), pts[:, :1].reshape(1, -1), pts[:, 1:].reshape(1, -1),
                       cv2.INTER_LINEAR).ravel()
    dark, bright = values[:len(border)], values[len(border):]
    black, white = np.median(dark), np.median(bright)
    middle = (black + white) / 2
    return bool(white - black >= min_contrast and dark.max() < middle and bright.min() > middle)


def planar_pose(camera: Camera, corners, tag_size: float, tag_height: float,
                corner_sigma_px: float = CORNER_SIGMA_PX) -> PlanarFit | None:
    """The planar pose of a tag from its detected ``corners`` (4, 2) px (TL, TR, BR, BL) by
    intersecting their rays with the plane z = ``tag_height`` (m) and a rigid fit of the
    tag's square (side ``tag_size``, m); None when a corner's ray misses the plane in front
    of the camera. The covariance is ``corner_sigma_px² J Jᵀ``, J (3, 8) the pose's Jacobian
    in the corner pixels (central differences)."""
    corners = np.asarray(corners, np.float64).reshape(4, 2)
    model = _model_corners(tag_size)
    # the detection and its 16 central-difference perturbations, in one batch of rays
    steps = np.zeros((17, 4, 2))
    for k in range(8):
        steps[1 + 2 * k].reshape(8)[k] = _FD_STEP_PX
        steps[2 + 2 * k].reshape(8)[k] = -_FD_STEP_PX
    points = _on_plane(camera, corners[None] + steps, tag_height)
    if not np.all(np.isfinite(points)):
        return None
    poses, residuals, scales = _rigid_fit(model, points)
    diff = poses[1::2] - poses[2::2]
    diff[:, 2] = (diff[:, 2] + np.pi) % (2 * np.pi) - np.pi
    J = diff.T / (2 * _FD_STEP_PX)  # (3, 8): d pose / d corner pixel
    return PlanarFit(poses[0], corner_sigma_px ** 2 * (J @ J.T), float(residuals[0]), float(scales[0]))


MAX_TAG_SIZE = 1.0  # m: a tag's side, or its plane's height over the table, beyond this is a length in mm


def _detect_settings(camera, tag_size, tag_height, tag_id, corner_sigma_px, max_residual, max_scale_error,
                     quiet_cells) -> tuple[float, ...]:
    """:func:`detect`'s settings checked, as floats ``(tag_size, tag_height, corner_sigma_px,
    max_residual, max_scale_error, quiet_cells)``; ``ValueError`` naming the argument."""
    if not isinstance(camera, Camera):
        raise ValueError(f"detect: camera must be a jaxpush.vision.Camera; got {type(camera).__name__}")
    tag_size = plausible_length(tag_size, "detect: tag_size", MAX_TAG_SIZE)
    tag_height = plausible_length(tag_height, "detect: tag_height", MAX_TAG_SIZE, signed=True)
    if tag_height >= camera.position[2]:
        raise ValueError(f"detect: tag_height {tag_height!r} m is at or above the camera ({camera.position[2]:.3f} m "
                         f"over the table): no viewing ray meets that plane")
    if tag_id is not None:
        integer_at_least(tag_id, 0, "detect: tag_id", "a 36h11 id, or None for every tag")
    checked = [real_number(value, f"detect: {name}") for name, value in (
        ("corner_sigma_px", corner_sigma_px), ("max_residual", max_residual), ("max_scale_error", max_scale_error),
        ("quiet_cells", quiet_cells))]
    for name, value in zip(("corner_sigma_px", "max_residual", "max_scale_error"), checked):
        above(value, 0, f"detect: {name}", finite=True)
    at_least(checked[3], 0, "detect: quiet_cells", unit="tag cells; 0 skips the visibility check", finite=True)
    return (tag_size, tag_height, *checked)


def detect(image, camera: Camera, *, tag_size: float, tag_height: float, tag_id: int | None = None,
           corner_sigma_px: float = CORNER_SIGMA_PX, max_residual: float = MAX_RESIDUAL,
           max_scale_error: float = MAX_SCALE_ERROR, quiet_cells: float = 1.0,
           refinement: str = DEFAULT_REFINEMENT) -> list[TagDetection]:
    """The 36h11 tags in ``image`` (a grey or BGR uint8 array, or an image file's path) seen
    by ``camera``, sorted by id; only ``tag_id`` if given. ``tag_size`` (m) is the side of the
    tag's black square, ``tag_height`` (m) the height of the tag's plane above the table.
    ``corner_sigma_px`` (px) is the corner noise behind the covariance; a detection is
    dropped when its corners' misfit to a square exceeds ``max_residual`` · tag_size or the
    square's size is off ``tag_size`` by more than the fraction ``max_scale_error``, or,
    with ``quiet_cells`` > 0 (the width of the printed white margin around the black square,
    in tag cells, ``tag_size / 8``), when the tag is not seen whole (:func:`fully_visible`);
    ``quiet_cells=0`` (a tag printed without a white margin) skips that check;
    ``refinement`` the ArUco corner refinement
    (one of :data:`REFINEMENTS`). ``ValueError`` for a file that is not a readable image
    (naming it), an image whose size is not the camera's, and naming the argument for a
    setting that is not a number (``"0.04"`` is refused), a ``tag_size`` or ``tag_height``
    beyond :data:`MAX_TAG_SIZE` (1 m: a length in mm), a ``tag_height`` at or above the
    camera, a ``tag_id`` that is not an integer >= 0, a ``camera`` that is not a
    :class:`Camera`."""
    tag_size, tag_height, corner_sigma_px, max_residual, max_scale_error, quiet_cells = _detect_settings(
        camera, tag_size, tag_height, tag_id, corner_sigma_px, max_residual, max_scale_error, quiet_cells)
    grey = grey_image(image)
    if grey.shape != (camera.height, camera.width):
        where = f"{image}: " if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__") else ""
        raise ValueError(f"{where}the image is {grey.shape[1]} x {grey.shape[0]} px but the camera was calibrated at "
                         f"{camera.width} x {camera.height} px")
    found, ids, _ = _detector(refinement).detectMarkers(grey)
    if ids is None:
        return []
    out = []
    for quad, i in zip(found, ids.ravel()):
        if tag_id is not None and int(i) != tag_id:
            continue
        corners = quad.reshape(4, 2).astype(np.float64)
        if quiet_cells > 0 and not fully_visible(grey, corners, quiet_cells):
            continue
        fit = planar_pose(camera, corners, tag_size, tag_height, corner_sigma_px)
        if fit is None or fit.residual > max_residual * tag_size or abs(fit.scale - 1) > max_scale_error:
            continue
        out.append(TagDetection(int(i), corners, fit.pose, fit.covariance, fit.residual))
    return sorted(out, key=lambda d: d.id)


def to_tag_samples(frames: Iterable[tuple[float, list[TagDetection]]], tag_id: int, latency_s: float = 0.0):
    """The :class:`jaxpush.streams.TagSamples` of tag ``tag_id`` from ``frames``, pairs
    ``(t_capture s, detections)`` in capture order: one sample per frame that saw the tag,
    arriving ``latency_s`` after capture."""
    from jaxpush.streams import TagSamples

    t, poses = [], []
    for t_capture, detections in frames:
        mine = [d for d in detections if d.id == tag_id]
        if mine:
            t.append(float(t_capture))
            poses.append(mine[0].pose)
    t = np.array(t, np.float64)
    return TagSamples(t, t + latency_s, np.array(poses, np.float64).reshape(-1, 3))
