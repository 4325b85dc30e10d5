"""Reading a camera frame: a NumPy array (grey or BGR/BGRA, uint8) or an image file."""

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
