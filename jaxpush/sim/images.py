"""The tag channel from rendered camera frames: the simulator's ``vision="images"``.

At every capture time (``TagSettings.rate_hz``, the frames of the parametric model,
:func:`jaxpush.sim.sensors.tag_frames`) the tagged object is rendered
(:func:`jaxpush.vision.render_tag_scene`) at its true pose, with the gripper drawn over it
at its true position, from the camera of :class:`ImageSettings`; the frame goes to
:func:`jaxpush.vision.detect` with a camera whose pose is off by the camera's extrinsic
error E (:func:`jaxpush.sim.sensors.camera_error`: the detector's camera is E ∘ the true
one, so a tag at pose p is reported at E ∘ p, as in the parametric model, and
``Params.camera_correction`` = E⁻¹ still undoes it). A detected frame becomes a tag sample
arriving ``TagSettings.latency_s`` after capture. Everything else of the channel comes
from the images: pose noise from the render noise and the corner detector, lost frames
from occlusion (the detector drops a tag it does not see whole), grazing angles and the
edge of the view. The parametric model's per-frame noise, per-run bias, dropout and
outliers are *not* added (``TagSettings.sigmas``, ``bias_sigmas``, ``dropout``,
``outlier_rate`` are unused in this mode). ``run.settings["drawn"]["tag"]`` counts the
frames captured, detected and delivered; ``run.settings["summary"]["occluded_fraction"]``
stays the parametric occlusion model's ray-cast figure, for comparison.

**The scene.** The object is the prism over the run's shape up to ``tag_height``; the tag
(36h11 ``tag_id``, black square ``tag_size``) lies on its top face centred at the object's
origin, its x axis along the object's, so the tag's pose is the object's pose. The gripper
is the parametric occlusion model's (:class:`jaxpush.sim.sensors.OcclusionSettings`):
each finger a rod of the model's ``finger_radius`` from the table (or ``lift_height`` when
lifted) up ``rod_length``, and above them the gripper body, a cylinder of
``gripper_radius`` about the fingers' midpoint, ``gripper_height`` tall;
``occlusion_enabled=False`` draws no gripper. The renderer paints the gripper over the
object whatever its depth; a rod behind the object could wrongly cover it only where the
rod stands within ``tag_height · tan(tilt)`` (11 mm with the defaults) of the tag's edge
on the far side, closer than any finger gets to a tag centred on the built-in shapes.

**Defaults** (:class:`ImageSettings`): a 640 x 480 camera with a 45° horizontal field of
view and a mild barrel distortion (k1 = -0.1, k2 = 0.03, known to the detector), 0.6 m
above the table on the +x side, its optical axis meeting the table at the origin (the
parametric occlusion model's camera at (0.5, 0, 0.6) m, so both modes lose the tag behind
the same gripper); a 30 mm tag 13 mm up (the occlusion model's ``tag_half_size`` and
``tag_height``). The tag is then 0.77 m away, seen 40° from its normal, 30 px across and
23 px along the foreshortened direction; the view covers the table from x = -0.42 to
+0.26 m (0.9 m wide at its far edge, 0.5 m at its near one).

:func:`log_frames` renders a simulated run's camera view again, at a display rate, for
:func:`jaxpush.io.mcap.write` (``camera_frames=``), so that Foxglove shows it beside the scene.

This module imports OpenCV (through :mod:`jaxpush.vision`) only when a frame is rendered:
``import jaxpush.sim`` stays free of it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxpush._checks import above, at_least, integer_at_least
from jaxpush.resample import interpolate_poses, zero_order_hold_index
from jaxpush.streams import TagSamples

__all__ = ["ImageSettings", "VISION_SOURCES", "image_tag_frames", "occluders_at", "detector_camera", "log_frames"]

VISION_SOURCES = ("model", "images")  # what makes the tag channel: the parametric model or rendered frames
DEFAULT_TILT_DEG = math.degrees(math.atan2(0.5, 0.6))  # 39.8°: the occlusion model's camera (0.5, 0, 0.6) m


@dataclasses.dataclass(frozen=True)
class ImageSettings:
    """The rendered camera and tag of ``vision="images"`` (simulator keywords prefixed
    ``image_``, e.g. ``image_width=1280``). Lengths m, angles degrees, pixels px.

    - ``width``, ``height`` (px), ``fov_deg`` (horizontal field of view), ``distortion``
      (OpenCV's k1, k2, p1, p2, k3; the detector knows it);
    - the camera's pose, as :meth:`jaxpush.vision.Camera.looking_down`: ``camera_height``
      (m) above the table, ``tilt_deg`` from the vertical, ``yaw_deg`` (90: on the +x side
      looking towards -x), its optical axis meeting the table at ``target_xy`` (m);
    - ``tag_id`` (36h11), ``tag_size`` (m, the black square's side), ``tag_height`` (m, the
      object's top face);
    - ``blur_px`` (px) and ``noise_grey`` (DN): the renderer's blur and sensor noise
      (:class:`jaxpush.vision.RenderSettings`; its lighting changes as there).
    """

    width: int = 640
    height: int = 480
    fov_deg: float = 45.0
    distortion: tuple[float, float, float, float, float] = (-0.1, 0.03, 0.0, 0.0, 0.0)
    camera_height: float = 0.6
    tilt_deg: float = DEFAULT_TILT_DEG
    yaw_deg: float = 90.0
    target_xy: tuple[float, float] = (0.0, 0.0)
    tag_id: int = 0
    tag_size: float = 0.030
    tag_height: float = 0.013
    blur_px: float = 0.7
    noise_grey: float = 2.0

    def validate(self):
        for name in ("width", "height", "tag_id"):
            integer_at_least(getattr(self, name), 0 if name == "tag_id" else 1, f"image_{name}")
        for name in ("tag_size", "camera_height"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"image_{name} must be a length > 0 (m); got {getattr(self, name)!r}")
        if not (math.isfinite(self.tag_height) and 0 <= self.tag_height < self.camera_height):
            raise ValueError(f"image_tag_height must be >= 0 (m) and below the camera; got {self.tag_height!r}")
        if not 0 < self.fov_deg < 180:
            raise ValueError(f"image_fov_deg must be in (0, 180); got {self.fov_deg!r}")
        if not -90 < self.tilt_deg < 90:
            raise ValueError(f"image_tilt_deg must be in (-90, 90); got {self.tilt_deg!r}")
        if len(self.distortion) != 5 or len(self.target_xy) != 2:
            raise ValueError("image_distortion must be 5 numbers (k1, k2, p1, p2, k3) and image_target_xy 2 (m)")
        for name in ("blur_px", "noise_grey"):
            at_least(getattr(self, name), 0, f"image_{name}")

    def camera(self):
        """The true camera (:class:`jaxpush.vision.Camera`)."""
        from jaxpush.vision import Camera

        return Camera.looking_down(self.width, self.height, self.fov_deg, self.camera_height, self.tilt_deg,
                                   target_xy=self.target_xy, yaw_deg=self.yaw_deg, distortion=self.distortion)

    def render_settings(self):
        """The renderer's settings (:class:`jaxpush.vision.RenderSettings`)."""
        from jaxpush.vision import RenderSettings

        return RenderSettings(blur_px=self.blur_px, noise_grey=self.noise_grey)


def detector_camera(camera, error):
    """The camera the detector believes in: ``camera`` (the true one) moved by the planar
    extrinsic error ``error`` (3,) (x m, y m, θ rad; :func:`jaxpush.sim.sensors.camera_error`),
    so that a tag at world pose p is detected at error ∘ p."""
    x, y, th = (float(v) for v in error)
    E = np.eye(4)
    E[:2, :2] = [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]
    E[:2, 3] = x, y
    return camera.with_pose(E @ camera.T_world_camera)


def occluders_at(fingers, lifted: bool, finger_radius: float, occlusion):
    """The gripper as :class:`jaxpush.vision.Occluder` s: a rod per finger at ``fingers``
    (F, 2) (m) of ``finger_radius`` (m) and the gripper body above them, raised when
    ``lifted`` (see the module docstring); none when ``occlusion.enabled`` is False."""
    from jaxpush.vision import Occluder

    if not occlusion.enabled:
        return []
    low = occlusion.lift_height if lifted else 0.0
    top = low + occlusion.rod_length
    rods = [Occluder.disc(f, finger_radius, z_high=top, z_low=low, sides=12) for f in np.asarray(fingers)]
    body = Occluder.disc(np.asarray(fingers).mean(axis=0), occlusion.gripper_radius,
                         z_high=top + occlusion.gripper_height, z_low=top, sides=24)
    return rods + [body]


def image_tag_frames(t_true, pose_true, fingers, lifted, shape, rng: np.random.Generator, tag, images: ImageSettings,
                     occlusion, finger_radius: float, camera=(0.0, 0.0, 0.0)) -> tuple[TagSamples, dict]:
    """The camera's frames over the span of the ground truth, detected in rendered images.

    ``t_true`` (M,) s, ``pose_true`` (M, 3) (unwrapped yaw), ``fingers`` (M, F, 2) finger
    centres (m) and ``lifted`` (M,) bool, at the physics rate; ``shape`` the object's
    :class:`jaxpush.Shape`; ``rng`` draws the render noise; ``tag`` the
    :class:`jaxpush.sim.sensors.TagSettings` (``rate_hz``, ``latency_s``); ``images`` the
    camera and tag; ``occlusion`` the gripper's geometry; ``camera`` (3,) the extrinsic
    error. Returns the detected frames (:class:`jaxpush.streams.TagSamples`, yaw unwrapped
    along the frames) and a dict of counts (JSON-serialisable)."""
    from jaxpush.vision import detect, render_tag_scene

    t_true = np.asarray(t_true, np.float64)
    t_capture = np.arange(t_true[0], t_true[-1], 1.0 / tag.rate_hz)
    poses = interpolate_poses(t_capture, t_true, np.asarray(pose_true, np.float64))
    at = np.clip(zero_order_hold_index(t_capture, t_true), 0, None)
    fingers, lifted = np.asarray(fingers, np.float64)[at], np.asarray(lifted, bool)[at]
    true_camera = images.camera()
    seen_by = detector_camera(true_camera, camera)
    render = images.render_settings()
    seen, detected = np.zeros(len(t_capture), bool), np.zeros((len(t_capture), 3))
    for k, pose in enumerate(poses):
        frame = render_tag_scene(true_camera, pose, shape, tag_id=images.tag_id, tag_size=images.tag_size,
                                 tag_height=images.tag_height, settings=render, rng=rng,
                                 occluders=occluders_at(fingers[k], lifted[k], finger_radius, occlusion))
        found = detect(frame, seen_by, tag_size=images.tag_size, tag_height=images.tag_height, tag_id=images.tag_id)
        if found:
            seen[k], detected[k] = True, found[0].pose
    detected = detected[seen]
    detected[:, 2] = np.unwrap(detected[:, 2])
    tags = TagSamples(t_capture[seen], t_capture[seen] + tag.latency_s, detected)
    info = {"source": "images", "camera": np.asarray(camera, np.float64).tolist(), "bias": [0.0, 0.0, 0.0],
            "frames_captured": len(t_capture), "frames_occluded_or_dropped": int(len(t_capture) - seen.sum()),
            "outlier_frames": 0, "frames_detected": int(seen.sum())}
    return tags, info


def _settings_of(run, name, cls):
    values = run.settings.get(name, {})
    return cls(**{f.name: tuple(values[f.name]) if isinstance(values.get(f.name), list) else values[f.name]
                  for f in dataclasses.fields(cls) if f.name in values})


def log_frames(run, traj, rate_hz: float = 10.0, *, seed: int = 0, format: str = "jpeg"):
    """The camera view of a simulated run (:func:`jaxpush.sim.standard_trajectory` or
    :func:`jaxpush.sim.random_trajectory`: its ``run`` and ``traj``) every ``1 / rate_hz`` s,
    rendered as :func:`image_tag_frames` renders the tag channel's frames (the run's
    ``ImageSettings``, or the defaults for a ``vision="model"`` run; render noise from
    ``seed``), as :class:`jaxpush.CameraFrames` for
    :func:`jaxpush.io.mcap.write`. The frames carry the camera as the detector knows it (its
    pose off by the run's camera error), so the scene drawn into the image is off as the tag
    poses are. The images are rendered as the log is written."""
    from jaxpush.camera_frames import CameraFrames
    from jaxpush.sim.sensors import OcclusionSettings
    from jaxpush.vision import render_tag_scene

    above(rate_hz, 0, "log_frames: rate_hz", finite=True)
    images = _settings_of(run, "image", ImageSettings)
    occlusion = _settings_of(run, "occlusion", OcclusionSettings)
    t = np.arange(traj.t[0], traj.t[-1], 1.0 / rate_hz)
    poses = interpolate_poses(t, traj.t, traj.pose)
    at = np.clip(zero_order_hold_index(t, traj.t), 0, None)
    lifted = ~np.asarray(traj.active)[at].any(axis=1)
    camera, render = images.camera(), images.render_settings()
    rng = np.random.default_rng(seed)

    def frames():
        for k, pose in enumerate(poses):
            yield render_tag_scene(camera, pose, run.shape, tag_id=images.tag_id, tag_size=images.tag_size,
                                   tag_height=images.tag_height, settings=render, rng=rng,
                                   occluders=occluders_at(traj.fingers[at[k]], lifted[k], run.finger_radius,
                                                          occlusion))

    believed = detector_camera(camera, run.settings["drawn"]["camera"])
    return CameraFrames(believed, t, frames(), format=format)
