"""A pinhole renderer of the tagged object (and of a calibration board) seen by a
:class:`~jaxpush.vision.camera.Camera` above the table, for the simulator and the tests.

The scene is painted in an ideal (undistorted) pinhole image, ``RenderSettings.supersample``
times finer than the sensor and averaged down (anti-aliasing): the table, the object's sides
and top face at ``tag_height``, the tag's 36h11 marker with its white quiet border (warped
from the tag plane by its homography, ``cv2.warpPerspective``) and the occluders (fingers,
gripper) drawn last, on top. The lens distortion is then applied by resampling (``cv2.remap``
through the inverse of the distortion), followed by Gaussian blur, a lighting change (gain,
offset and a linear illumination gradient across the image) and Gaussian sensor noise, all
drawn from the caller's ``numpy.random.Generator``; the result is quantised to uint8.

Occluders are convex prisms (:class:`Occluder`, e.g. a finger's cylinder or the gripper's
box), painted as the convex hull of their projected vertices (exact for a convex solid in
front of the camera); they are drawn over the object whatever their depth, which holds for
fingers and a gripper that reach above the object's top face.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from jaxpush._checks import above, at_least
from jaxpush.vision.board import CharucoBoard
from jaxpush.vision.camera import Camera

__all__ = ["RenderSettings", "Occluder", "render_tag_scene", "render_board", "TAG_DICTIONARY", "tag_texture"]

TAG_DICTIONARY = cv2.aruco.DICT_APRILTAG_36h11
TAG_CELLS = 8  # a 36h11 tag's black square: 6 x 6 data cells inside a one-cell black border
_SHIFT = 4  # fillPoly's fractional bits (1/16 px)


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """How a frame is rendered. Grey levels are sensor digital numbers (DN, 0-255).

    - ``table_grey``, ``side_grey``, ``face_grey``, ``occluder_grey``: the table, the
      object's sides and top face, the fingers and gripper.
    - ``tag_black``, ``tag_white``: the printed tag's ink and paper.
    - ``quiet_border_cells``: white margin printed around the tag's black square, in tag
      cells (``tag_size / 8``).
    - ``supersample``: the ideal image is painted this many times finer and averaged down.
    - ``blur_px``: Gaussian blur σ (px) after the lens distortion (optics, focus, motion);
      0 for none.
    - ``gain_range``, ``offset_range`` (DN), ``gradient``: the lighting change drawn per
      frame: grey ``g · (1 + a·s) · I + o`` with gain ``g``, offset ``o`` uniform in their
      ranges and ``s`` in [-1, 1] across the image in a random direction, ``a`` uniform in
      [0, gradient].
    - ``noise_grey``: Gaussian sensor noise σ (DN) added last, before quantisation.
    """

    table_grey: float = 100.0
    side_grey: float = 140.0
    face_grey: float = 170.0
    occluder_grey: float = 45.0
    tag_black: float = 25.0
    tag_white: float = 230.0
    quiet_border_cells: float = 1.0
    supersample: int = 3
    blur_px: float = 0.7
    gain_range: tuple[float, float] = (0.85, 1.1)
    offset_range: tuple[float, float] = (-10.0, 10.0)
    gradient: float = 0.15
    noise_grey: float = 2.0

    def __post_init__(self):
        if isinstance(self.supersample, bool) or not isinstance(self.supersample, int) or self.supersample < 1:
            raise ValueError(f"RenderSettings.supersample must be an integer >= 1; got {self.supersample!r}")
        for name in ("blur_px", "noise_grey", "gradient", "quiet_border_cells"):
            at_least(getattr(self, name), 0, f"RenderSettings.{name}")
        for name in ("gain_range", "offset_range"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"RenderSettings.{name} must be (low, high) with low <= high; got {(low, high)}")

    @classmethod
    def clean(cls, **changes) -> "RenderSettings":
        """No blur, lighting change or noise (the geometry only)."""
        base = dict(blur_px=0.0, gain_range=(1.0, 1.0), offset_range=(0.0, 0.0), gradient=0.0, noise_grey=0.0)
        return cls(**{**base, **changes})


@dataclasses.dataclass(frozen=True)
class Occluder:
    """A convex prism between heights ``z_low`` and ``z_high`` (m) over the convex polygon
    ``polygon`` (P, 2) (world xy, m): a finger, the gripper."""

    polygon: np.ndarray
    z_low: float
    z_high: float

    def __post_init__(self):
        p = np.asarray(self.polygon, np.float64)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3 or not np.all(np.isfinite(p)):
            raise ValueError(f"Occluder.polygon must be a finite (P, 2) array, P >= 3; got shape {p.shape}")
        if not (math.isfinite(self.z_low) and math.isfinite(self.z_high) and self.z_low <= self.z_high):
            raise ValueError(f"Occluder: need finite z_low <= z_high (m); got {self.z_low!r}, {self.z_high!r}")
        object.__setattr__(self, "polygon", p)

    @classmethod
    def disc(cls, centre_xy, radius: float, z_high: float, z_low: float = 0.0, sides: int = 32) -> "Occluder":
        """A vertical cylinder (a finger) of ``radius`` (m) at ``centre_xy`` (m)."""
        above(radius, 0, "Occluder.disc: radius", unit="m")
        a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
        return cls(np.asarray(centre_xy, np.float64) + radius * np.c_[np.cos(a), np.sin(a)], z_low, z_high)

    @classmethod
    def box(cls, centre_xy, size_xy, yaw: float, z_low: float, z_high: float) -> "Occluder":
        """A box (the gripper's body) of ``size_xy`` (m) turned ``yaw`` (rad) about z."""
        half = np.asarray(size_xy, np.float64) / 2
        c, s = math.cos(yaw), math.sin(yaw)
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
        return cls(np.asarray(centre_xy, np.float64) + corners @ np.array([[c, s], [-s, c]]), z_low, z_high)

    def vertices(self) -> np.ndarray:
        """The prism's vertices (2P, 3) (m)."""
        P = len(self.polygon)
        return np.r_[np.c_[self.polygon, np.full(P, self.z_low)], np.c_[self.polygon, np.full(P, self.z_high)]]


def tag_texture(tag_id: int, pixels_per_cell: int, settings: RenderSettings) -> tuple[np.ndarray, float]:
    """The printed tag ``tag_id`` (36h11) with its quiet border, float32 grey, and its side in
    tag cells (8 + 2 · quiet border). Row 0 is the printed tag's top (its +y side)."""
    dictionary = cv2.aruco.getPredefinedDictionary(TAG_DICTIONARY)
    if not 0 <= tag_id < dictionary.bytesList.shape[0]:
        raise ValueError(f"tag_id must be in [0, {dictionary.bytesList.shape[0]}) for 36h11; got {tag_id!r}")
    p = int(pixels_per_cell)
    marker = cv2.aruco.generateImageMarker(dictionary, int(tag_id), TAG_CELLS * p, borderBits=1)
    grey = np.where(marker > 127, settings.tag_white, settings.tag_black).astype(np.float32)
    q = int(round(settings.quiet_border_cells * p))
    grey = cv2.copyMakeBorder(grey, q, q, q, q, cv2.BORDER_CONSTANT, value=settings.tag_white)
    return grey, TAG_CELLS + 2 * q / p


class _Canvas:
    """The supersampled ideal pinhole image that covers what the distorted sensor sees."""

    def __init__(self, camera: Camera, settings: RenderSettings, background: float):
        self.camera, self.settings = camera, settings
        s = settings.supersample
        self.maps = _distortion_maps(camera)
        if self.maps is None:
            self.u0, self.v0, w, h = 0, 0, camera.width, camera.height
        else:
            map_u, map_v = self.maps
            self.u0, self.v0 = math.floor(map_u.min()) - 2, math.floor(map_v.min()) - 2
            w, h = math.ceil(map_u.max()) + 3 - self.u0, math.ceil(map_v.max()) + 3 - self.v0
        self.size = (w, h)  # sensor pixels, ideal image
        K = camera.K.copy()
        K[0, 2], K[1, 2] = K[0, 2] - self.u0, K[1, 2] - self.v0
        Ks = K.copy()
        Ks[:2] *= s
        Ks[0, 2], Ks[1, 2] = s * (K[0, 2] + 0.5) - 0.5, s * (K[1, 2] + 0.5) - 0.5
        self.ideal = Camera(Ks, np.zeros(5), camera.T_world_camera, w * s, h * s)
        self.image = np.full((h * s, w * s), background, np.float32)

    def pixels(self, points_world) -> np.ndarray | None:
        uv = self.ideal.project(np.asarray(points_world, np.float64))
        return None if not np.all(np.isfinite(uv)) else uv

    def fill(self, points_world, grey: float, convex: bool = False):
        """Fill the polygon (N, 3) (world, m) with ``grey``; ``convex``: its projection's hull."""
        uv = self.pixels(points_world)
        if uv is None:
            return
        if convex:
            uv = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
        pts = np.round(uv * (1 << _SHIFT)).astype(np.int32)
        cv2.fillPoly(self.image, [pts], float(grey), lineType=cv2.LINE_AA, shift=_SHIFT)

    def texture(self, texture: np.ndarray, corners_world):
        """Paint ``texture`` (h, w) whose outer corners (top-left, top-right, bottom-right,
        bottom-left) lie at ``corners_world`` (4, 3) (m) on a plane."""
        uv = self.pixels(corners_world)
        if uv is None:
            return
        h, w = texture.shape
        H_img, W_img = self.image.shape
        lo = np.maximum(np.floor(uv.min(0)).astype(int) - 1, 0)
        hi = np.minimum(np.ceil(uv.max(0)).astype(int) + 2, [W_img, H_img])
        if np.any(hi <= lo):
            return
        src = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]], np.float32)
        H = cv2.getPerspectiveTransform(src, (uv - lo).astype(np.float32))
        size = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))
        # pad by one texel so the bilinear mask fades over the true edge, not half a texel inside it
        padded = cv2.copyMakeBorder(texture, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0.0)
        coverage = cv2.copyMakeBorder(np.ones_like(texture), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0.0)
        shift = np.array([[1, 0, -1], [0, 1, -1], [0, 0, 1]], np.float64)  # padded -> texture coordinates
        Hp = H @ shift
        warped = cv2.warpPerspective(padded, Hp, size, flags=cv2.INTER_LINEAR, borderValue=0.0)
        mask = cv2.warpPerspective(coverage, Hp, size, flags=cv2.INTER_LINEAR, borderValue=0.0)
        region = self.image[lo[1]:hi[1], lo[0]:hi[0]]
        region *= 1.0 - mask
        region += warped

    def texels_per_metre(self, corners_world) -> float:
        """Canvas pixels per metre, the most along any side of the polygon ``corners_world`` (N, 3)."""
        uv = self.pixels(corners_world)
        if uv is None:
            return 1.0
        X = np.asarray(corners_world, np.float64)
        return float(np.max(np.linalg.norm(uv - np.roll(uv, 1, axis=0), axis=1)
                            / np.linalg.norm(X - np.roll(X, 1, axis=0), axis=1)))

    def finish(self, rng: np.random.Generator | None) -> np.ndarray:
        """The sensor image (height, width) uint8: averaged down, distorted, blurred, lit, noisy."""
        s, st, cam = self.settings.supersample, self.settings, self.camera
        img = self.image
        if s > 1:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        if self.maps is not None:
            map_u, map_v = self.maps
            img = cv2.remap(img, map_u - self.u0, map_v - self.v0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if st.blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), st.blur_px)
        noisy = st.noise_grey > 0 or st.gradient > 0 or st.gain_range[0] != st.gain_range[1] \
            or st.offset_range[0] != st.offset_range[1]
        if noisy and rng is None:
            raise ValueError("render: these RenderSettings draw lighting and noise; pass rng=numpy.random.default_rng(seed)")
        img = img.astype(np.float64)
        if noisy:
            gain, offset = rng.uniform(*st.gain_range), rng.uniform(*st.offset_range)
            a, phi = rng.uniform(0, st.gradient), rng.uniform(0, 2 * np.pi)
            u = (np.arange(cam.width) - (cam.width - 1) / 2) * math.cos(phi)
            v = (np.arange(cam.height) - (cam.height - 1) / 2) * math.sin(phi)
            ramp = (u[None, :] + v[:, None]) / (0.5 * math.hypot(cam.width, cam.height))
            img = gain * (1 + a * ramp) * img + offset
            if st.noise_grey > 0:
                img = img + rng.normal(0.0, st.noise_grey, img.shape)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)


_MAPS: dict = {}


def _distortion_maps(camera: Camera):
    """For each sensor pixel, where it lies in the ideal pinhole image (map_u, map_v) (H, W)
    float32 (sensor pixels); None without distortion. Cached per camera intrinsics."""
    if not np.any(camera.distortion):
        return None
    key = (camera.K.tobytes(), camera.distortion.tobytes(), camera.width, camera.height)
    if key not in _MAPS:
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        xy = camera.normalized(np.c_[u.ravel(), v.ravel()])
        K = camera.K
        map_u = (K[0, 0] * xy[:, 0] + K[0, 2]).reshape(u.shape).astype(np.float32)
        map_v = (K[1, 1] * xy[:, 1] + K[1, 2]).reshape(u.shape).astype(np.float32)
        if len(_MAPS) > 8:
            _MAPS.clear()
        _MAPS[key] = (map_u, map_v)
    return _MAPS[key]


def _planar(pose) -> tuple[np.ndarray, np.ndarray]:
    """``(R (2, 2), t (2,))`` of a planar pose (x m, y m, θ rad)."""
    x, y, th = np.asarray(pose, np.float64)
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]]), np.array([x, y])


def render_tag_scene(camera: Camera, pose, polygon, *, tag_id: int, tag_size: float, tag_height: float,
                     occluders=(), settings: RenderSettings = RenderSettings(),
                     rng: np.random.Generator | None = None) -> np.ndarray:
    """A grey frame (camera.height, camera.width) uint8 of the object at planar ``pose``
    (x m, y m, θ rad) on the table, seen by ``camera``.

    The object is the prism over ``polygon`` (V, 2) (object frame, m; e.g. a
    :class:`jaxpush.Shape`'s vertices) up to its top face at ``tag_height`` (m); the 36h11 tag
    ``tag_id`` (black square of side ``tag_size``, m) lies centred on the object's origin with
    its x axis along the object's, so that :func:`jaxpush.vision.detect` reports ``pose``.
    ``occluders``: :class:`Occluder` s drawn on top. ``rng`` draws the lighting and noise
    (needed unless ``settings`` has none, see :meth:`RenderSettings.clean`)."""
    poly = np.asarray(getattr(polygon, "vertices", polygon), np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.all(np.isfinite(poly)):
        raise ValueError(f"render_tag_scene: polygon must be a finite (V, 2) array, V >= 3; got {poly.shape}")
    above(tag_size, 0, "render_tag_scene: tag_size", unit="m", finite=True)
    at_least(tag_height, 0, "render_tag_scene: tag_height", unit="m", finite=True)
    R, t = _planar(pose)
    canvas = _Canvas(camera, settings, settings.table_grey)
    ring = poly @ R.T + t
    if tag_height > 0:
        for a, b in zip(ring, np.roll(ring, -1, axis=0)):
            canvas.fill([[*a, 0.0], [*b, 0.0], [*b, tag_height], [*a, tag_height]], settings.side_grey)
    canvas.fill(np.c_[ring, np.full(len(ring), tag_height)], settings.face_grey)

    half = tag_size / 2 * (1 + 2 * settings.quiet_border_cells / TAG_CELLS)
    square = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])  # TL, TR, BR, BL (tag y up)
    corners = np.c_[square @ R.T + t, np.full(4, tag_height)]
    per_cell = canvas.texels_per_metre(corners) * tag_size / TAG_CELLS
    texture, _ = tag_texture(tag_id, int(np.clip(math.ceil(per_cell), 4, 64)), settings)
    canvas.texture(texture, corners)
    for occluder in occluders:
        canvas.fill(occluder.vertices(), settings.occluder_grey, convex=True)
    return canvas.finish(rng)


def render_board(camera: Camera, board: CharucoBoard, T_world_board, *, margin: float = 0.5,
                 settings: RenderSettings = RenderSettings(), rng: np.random.Generator | None = None,
                 mirrored: bool = False) -> np.ndarray:
    """A grey frame (camera.height, camera.width) uint8 of the ChArUco ``board`` at pose
    ``T_world_board`` (4, 4) (board frame of :class:`CharucoBoard`: origin at its top-left
    corner, x right, y down, z into the board; m), printed on white paper with a ``margin``
    (in squares) around it, in front of the table; ``mirrored``: printed mirror-wise (left
    to right)."""
    T = np.asarray(T_world_board, np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"render_board: T_world_board must be a finite (4, 4) transform; got shape {T.shape}")
    canvas = _Canvas(camera, settings, settings.table_grey)
    W, H = board.size_m
    m = margin * board.square_size
    outer = np.array([[-m, -m, 0], [W + m, -m, 0], [W + m, H + m, 0], [-m, H + m, 0]])
    world = outer @ T[:3, :3].T + T[:3, 3]
    per_square = canvas.texels_per_metre(world) * board.square_size
    p = int(np.clip(math.ceil(per_square), 8, 160))
    printed = board.image(p)[:, ::-1] if mirrored else board.image(p)
    image = np.where(printed > 127, settings.tag_white, settings.tag_black).astype(np.float32)
    q = int(round(margin * p))
    image = cv2.copyMakeBorder(image, q, q, q, q, cv2.BORDER_CONSTANT, value=settings.tag_white)
    canvas.texture(image, world)
    return canvas.finish(rng)
