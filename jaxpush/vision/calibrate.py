"""Camera calibration: intrinsics and lens distortion from views of a ChArUco board, and the
camera's pose over the table from one tag lying flat on it.

ChArUco rather than a plain chessboard: every corner is identified by its neighbouring
markers, so a view in which the board is partly out of the image or partly hidden still
counts, and the board may be seen turned any way in its plane (a chessboard's corner order
is ambiguous under a half turn when its sides have the same parity, and the board must be
seen whole).

**Mirrored boards.** A board printed mirror-wise shows mirrored markers, which ArUco does not
decode. A view in which the board is not found is therefore searched again flipped left to
right: the board found there is mapped back (pixel u → width − 1 − u) and paired with the
mirrored board's points (x → −x), which is the object the camera saw, so the view calibrates
the same camera. Views from a webcam in "mirror" mode go the same way and calibrate the
camera that made those images: its principal point mirrored (cx → width − 1 − cx), which
is what a detector on such images needs.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from jaxpush.vision._image import grey_image
from jaxpush.vision.board import CharucoBoard
from jaxpush._checks import plausible_length
from jaxpush.vision.tags import MAX_TAG_SIZE, _detector, _model_corners, apriltag_offset, fully_visible

__all__ = ["IntrinsicsResult", "calibrate_intrinsics", "extrinsics_from_table_tag", "MIN_CORNERS", "MIN_VIEWS"]

MIN_CORNERS = 8  # ChArUco corners a view needs to count (non-collinear)
MIN_VIEWS = 4


@dataclasses.dataclass(frozen=True)
class IntrinsicsResult:
    """:func:`calibrate_intrinsics`' result: ``K`` (3, 3) px, ``distortion`` (5,) (k1, k2,
    p1, p2, k3), ``rms_px`` the RMS reprojection error over all corners (px), ``width`` and
    ``height`` (px), ``used`` the indices of the views that showed the board, ``per_view_rms_px``
    (one per used view) and ``skipped`` {index: reason} of the others."""

    K: np.ndarray
    distortion: np.ndarray
    rms_px: float
    width: int
    height: int
    used: tuple[int, ...]
    per_view_rms_px: tuple[float, ...]
    skipped: dict


def _name(image, index: int) -> str:
    return str(image) if isinstance(image, (str, Path)) else f"image {index}"


def board_corners(grey: np.ndarray, board: CharucoBoard) -> tuple[np.ndarray, np.ndarray] | None:
    """The ChArUco corners seen in ``grey``: ``(object points (N, 3) m in the board frame,
    image points (N, 2) px)``, or None with fewer than :data:`MIN_CORNERS` or all on a line.
    A board seen mirrored is found in the flipped image (module docstring); its object
    points are then the mirrored board's (x → −x)."""
    found = _unmirrored_corners(grey, board)
    if found is not None:
        return found
    found = _unmirrored_corners(cv2.flip(grey, 1), board)
    if found is None:
        return None
    obj, img = found
    return obj * [-1.0, 1.0, 1.0], np.c_[grey.shape[1] - 1 - img[:, 0], img[:, 1]]


def _unmirrored_corners(grey: np.ndarray, board: CharucoBoard) -> tuple[np.ndarray, np.ndarray] | None:
    cv_board = board.cv()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(cv_board).detectBoard(grey)
    if ids is None or len(ids) < MIN_CORNERS:
        return None
    if cv_board.checkCharucoCornersCollinear(ids):
        return None
    obj, img = cv_board.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float64), img.reshape(-1, 2).astype(np.float64)


def calibrate_intrinsics(images: Sequence, board: CharucoBoard = CharucoBoard(), *, fix_k3: bool = True,
                         fix_tangential: bool = False) -> IntrinsicsResult:
    """Intrinsics and distortion (``cv2.calibrateCamera``) from views of ``board``: ``images``
    are grey/BGR uint8 arrays or image file paths, all of one size, showing the board from
    several directions (tilted 20-50° towards different sides, across the whole image).
    ``fix_k3`` keeps the sixth-order radial term at 0 (it is poorly determined by a few
    views and trades off against k1 and k2), ``fix_tangential`` p1 = p2 = 0.

    ``ValueError`` naming the file for an unreadable image or one of another size, and when
    fewer than :data:`MIN_VIEWS` views show the board (listing why each was skipped)."""
    obj_points, img_points, used, skipped, size = [], [], [], {}, None
    for i, image in enumerate(images):
        grey = grey_image(image, _name(image, i))
        if size is None:
            size = grey.shape
        elif grey.shape != size:
            raise ValueError(f"{_name(image, i)}: {grey.shape[1]} x {grey.shape[0]} px, but the first image is "
                             f"{size[1]} x {size[0]} px")
        found = board_corners(grey, board)
        if found is None:
            skipped[i] = f"{_name(image, i)}: fewer than {MIN_CORNERS} board corners found"
            continue
        obj_points.append(found[0].astype(np.float32))
        img_points.append(found[1].astype(np.float32))
        used.append(i)
    if len(used) < MIN_VIEWS:
        why = "; ".join(skipped.values()) or "no images"
        raise ValueError(f"calibrate_intrinsics: the board ({board.squares[0]} x {board.squares[1]} squares, "
                         f"{board.dictionary}) was found in {len(used)} view(s), need {MIN_VIEWS} ({why})")
    flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | (cv2.CALIB_ZERO_TANGENT_DIST if fix_tangential else 0)
    h, w = size
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj_points, img_points, (w, h), None, None, flags=flags)
    per_view = []
    for obj, img, r, t in zip(obj_points, img_points, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, r, t, K, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1)))))
    K = np.asarray(K, np.float64)
    K[0, 1] = 0.0
    return IntrinsicsResult(K, np.asarray(dist, np.float64).ravel()[:5], float(rms), w, h, tuple(used),
                            tuple(per_view), skipped)


def extrinsics_from_table_tag(image, K, distortion, tag_size: float, tag_pose_world=(0.0, 0.0, 0.0), *,
                              tag_id: int | None = None) -> np.ndarray:
    """The camera's pose in the world ``T_world_camera`` (4, 4) from a 36h11 tag (black square
    of side ``tag_size``, m) lying flat on the table at the planar pose ``tag_pose_world``
    (x m, y m, θ rad of its x axis; its z axis is the world's, up), seen in ``image`` by a
    camera with intrinsics ``K`` (3, 3) and ``distortion`` (5,). The tag's pose in the camera
    comes from ``cv2.solvePnP`` with ``SOLVEPNP_IPPE_SQUARE``.

    One tag fixes the camera well near it; the error grows with the distance from it (a
    rotation error of δ rad moves a point at distance d from the tag by about d·δ), so lay
    the tag where the objects will be, and as large as the view allows. ``ValueError`` when
    the image holds no whole tag (or, without ``tag_id``, several), and naming ``tag_size``
    when it is not a length in metres (> 1 m: in mm)."""
    tag_size = plausible_length(tag_size, "extrinsics_from_table_tag: tag_size", MAX_TAG_SIZE)
    grey = grey_image(image)
    # APRILTAG refinement: slow, but its corners are unbiased, where CONTOUR's sit ~0.7 px
    # inside the edge; that does not move a planar fit, but shrinks the tag for solvePnP (the
    # camera would come out ~2 % too far)
    found, ids, _ = _detector("apriltag").detectMarkers(grey)
    found = [q.reshape(4, 2).astype(np.float64) + apriltag_offset() for q in found]
    where = f"{image}: " if isinstance(image, (str, Path)) else ""
    quads = [(int(i), q) for q, i in zip(found, np.ravel(ids))
             if (tag_id is None or int(i) == tag_id) and fully_visible(grey, q)]
    if not quads:
        raise ValueError(f"{where}no whole 36h11 tag{'' if tag_id is None else f' with id {tag_id}'} found")
    if len(quads) > 1:
        raise ValueError(f"{where}several tags ({', '.join(str(i) for i, _ in quads)}); pass tag_id")
    corners = quads[0][1]
    model = np.c_[_model_corners(tag_size), np.zeros(4)]
    ok, rvec, tvec = cv2.solvePnP(model, corners, np.asarray(K, np.float64), np.asarray(distortion, np.float64),
                                  flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise ValueError(f"{where}solvePnP failed on the tag's corners")
    T_camera_tag = np.eye(4)
    T_camera_tag[:3, :3] = cv2.Rodrigues(rvec)[0]
    T_camera_tag[:3, 3] = tvec.ravel()
    x, y, th = (float(v) for v in tag_pose_world)
    T_world_tag = np.eye(4)
    T_world_tag[:2, :2] = [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]
    T_world_tag[:2, 3] = [x, y]
    R, t = T_camera_tag[:3, :3], T_camera_tag[:3, 3]
    T_tag_camera = np.eye(4)
    T_tag_camera[:3, :3] = R.T
    T_tag_camera[:3, 3] = -R.T @ t
    T = T_world_tag @ T_tag_camera
    U, _, Vt = np.linalg.svd(T[:3, :3])  # re-orthonormalise the float rounding away
    T[:3, :3] = U @ Vt
    return T
