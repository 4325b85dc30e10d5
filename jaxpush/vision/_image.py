"""Reading camera frames: a NumPy array (grey or BGR/BGRA, uint8), an image file, or the
frames of a video file."""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np


def grey_image(image, where: str = "image") -> np.ndarray:
    """``image`` as a grey (H, W) uint8 array. ``image`` is a (H, W), (H, W, 3) BGR or
    (H, W, 4) BGRA uint8 array, or the path of an image file (any format OpenCV reads).
    ``ValueError`` naming the file for a missing or unreadable file, naming ``where`` for an
    array of the wrong shape or type."""
    if isinstance(image, (str, os.PathLike)):
        path = Path(image)
        if path.is_dir():
            raise ValueError(f"{path}: is a folder, not an image file")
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


class Frame(NamedTuple):
    """One frame of :func:`frame_sources`: its ``name`` (the image file, or ``"VIDEO#i"``), the
    ``image`` (an image file's path, or a decoded BGR (H, W, 3) uint8 array), the ``video``
    it came from (None for an image file) and ``t_video`` (s), the container's timestamp of
    the frame (``cv2.CAP_PROP_POS_MSEC`` after it was read; None for an image file)."""

    name: str
    image: object
    video: str | None = None
    t_video: float | None = None


class VideoSummary(NamedTuple):
    """What a video gave: ``decoded`` frames of the ``listed`` ones its container counts
    (``CAP_PROP_FRAME_COUNT``; 0 when unknown) and its frame rate ``fps`` (0 when unknown)."""

    path: str
    decoded: int
    listed: int
    fps: float


def frame_sources(paths, summaries: list | None = None, open_video=None):
    """The frames of ``paths`` in order, as :class:`Frame` s: an image file gives itself (its
    path, read later by :func:`grey_image`), a video file (see :func:`is_video`) each frame
    it decodes, with the container's timestamp (a frame the decoder drops leaves a gap in the
    timestamps, not a shift of the later frames). A generator: a video is decoded as its
    frames are used; each video's :class:`VideoSummary` is appended to ``summaries`` when
    it ends. ``open_video(path)`` opens a video (default ``cv2.VideoCapture``; another must
    have its ``isOpened``, ``read``, ``get`` and ``release``).
    ``ValueError`` naming a video that OpenCV cannot open or that holds no frame."""
    for path in paths:
        if not is_video(path):
            yield Frame(str(path), path)
            continue
        if not Path(path).is_file():
            raise ValueError(f"{path}: no such video file")
        capture = (open_video or cv2.VideoCapture)(str(path))
        try:
            if not capture.isOpened():
                raise ValueError(f"{path}: not a readable video (corrupt, or a codec OpenCV lacks)")
            i = 0
            while True:
                ok, frame = capture.read()
                if not ok:
                    break
                yield Frame(f"{path}#{i}", frame, str(path), float(capture.get(cv2.CAP_PROP_POS_MSEC)) / 1000)
                i += 1
            if i == 0:
                raise ValueError(f"{path}: not a readable video (no frame decoded)")
            if summaries is not None:
                summaries.append(VideoSummary(str(path), i, max(int(capture.get(cv2.CAP_PROP_FRAME_COUNT)), 0),
                                              max(float(capture.get(cv2.CAP_PROP_FPS)), 0.0)))
        finally:
            capture.release()


def _increasing(times: list) -> bool:
    """Whether ``times`` are finite and strictly increasing."""
    t = np.asarray(times, np.float64)
    return bool(np.all(np.isfinite(t)) and np.all(np.diff(t) > 0))


def capture_times(frames: list, t0: float, rate_hz: float, fps: dict | None = None) -> tuple[np.ndarray, list]:
    """The capture time (s) of each of ``frames`` (:class:`Frame` s, in order) and the videos
    whose own timestamps could not be used: ``(times (N,), [video path, ...])``.

    The frames follow one another from ``t0``: an image file is captured ``1 / rate_hz`` s
    after the frame before it; a video's frames at the video's start plus the container's
    timestamps (so a frame the decoder dropped leaves a gap), and the next frame one frame
    interval (``1 / fps[video]``, or ``1 / rate_hz`` when the rate is unknown) after its
    last. A video whose timestamps are not finite and strictly increasing (some backends
    report 0 for some frames) is stamped by its frame index at that rate instead, and listed."""
    fps = fps or {}
    times, untimed, clock, i = np.zeros(len(frames)), [], float(t0), 0
    while i < len(frames):
        video = frames[i].video
        if video is None:
            times[i], clock, i = clock, clock + 1 / rate_hz, i + 1
            continue
        j = i
        while j < len(frames) and frames[j].video == video:
            j += 1
        step = 1 / fps[video] if fps.get(video, 0) > 0 else 1 / rate_hz
        offsets = [f.t_video for f in frames[i:j]]
        if not _increasing(offsets):
            untimed.append(video)
            offsets = list(np.arange(j - i) * step)
        times[i:j] = clock + np.asarray(offsets)
        clock, i = times[j - 1] + step, j
    return times, untimed
