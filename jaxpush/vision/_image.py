"""Reading camera frames: a NumPy array (grey or BGR/BGRA, uint8), an image file, or the
frames of a video file."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np


def grey_image(image, where: str = "image") -> np.ndarray:
    """``image`` as a grey (H, W) uint8 array. ``image`` is a (H, W), (H, W, 3) BGR or
    (H, W, 4) BGRA uint8 array, or the path of an image file (any format OpenCV reads).
    ``ValueError`` naming the file for a missing or unreadable file, naming ``where`` for an
    array of the wrong shape or type."""
    if isinstance(image, (str, os.PathLike)):
        path = Path(image)
        if not path.is_file():
            raise ValueError(f"{path}: no such image file")
        data = np.fromfile(path, np.uint8)  # imread says nothing about why it failed; imdecode neither, but is quiet
        grey = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
        if grey is None:
            raise ValueError(f"{path}: not a readable image (corrupt, empty or an unknown format)")
        return grey
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"{where} must be a uint8 array (grey or BGR) or an image file path; got dtype {a.dtype}")
    if a.ndim == 2:
        return a
    if a.ndim == 3 and a.shape[2] == 3:
        return cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    if a.ndim == 3 and a.shape[2] == 4:
        return cv2.cvtColor(a, cv2.COLOR_BGRA2GRAY)
    if a.ndim == 3 and a.shape[2] == 1:
        return a[:, :, 0]
    raise ValueError(f"{where} must have shape (H, W), (H, W, 3) or (H, W, 4); got {a.shape}")


VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".webm")


def is_video(path) -> bool:
    """Whether ``path`` names a video file (by its suffix, one of :data:`VIDEO_SUFFIXES`)."""
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def frame_sources(paths):
    """The frames of ``paths`` in order: ``(name, frame)`` pairs, an image file giving itself
    (``frame`` its path, read later by :func:`grey_image`) and a video file (see
    :func:`is_video`) each of its frames in turn (``name`` ``"VIDEO#i"``, ``frame`` a BGR
    (H, W, 3) uint8 array). A generator: a video is decoded as its frames are used.
    ``ValueError`` naming a video that OpenCV cannot open or that holds no frame."""
    for path in paths:
        if not is_video(path):
            yield str(path), path
            continue
        if not Path(path).is_file():
            raise ValueError(f"{path}: no such video file")
        capture = cv2.VideoCapture(str(path))
        try:
            if not capture.isOpened():
                raise ValueError(f"{path}: not a readable video (corrupt, or a codec OpenCV lacks)")
            i = 0
            while True:
                ok, frame = capture.read()
                if not ok:
                    break
                yield f"{path}#{i}", frame
                i += 1
            if i == 0:
                raise ValueError(f"{path}: not a readable video (no frame decoded)")
        finally:
            capture.release()
