"""Sensor models that turn a ground-truth trajectory into what the estimator sees.

Every model draws from a ``numpy.random.Generator`` the caller seeds, so a run is
reproducible. Times are seconds, poses (x m, y m, theta rad).

The camera (:class:`TagSettings`, :func:`tag_at_ticks`) captures a tag pose every
``1/rate_hz`` s. Each frame is the true pose at the capture time seen through the camera's
extrinsic error (a planar rigid transform of the world, :func:`camera_error`, drawn from a
camera seed shared by every log recorded with that camera), plus a smaller per-run bias,
Gaussian noise with the reference covariance (``docs/design.md``, "Reference values")
and, rarely, an outlier jump; it is lost when the tag is occluded at capture time or by
a random dropout, and it reaches the estimator ``latency_s`` later. At each 100 Hz tick
the newest frame that has arrived since the previous tick is delivered (zero-order hold;
a frame is delivered once), so ``vision_valid`` marks the ticks with a new frame.

That is the parametric tag model (the simulator's ``vision="model"``, the default); with
``vision="images"`` the frames are detected in rendered camera images instead
(:mod:`jaxpush.sim.images`) and delivered the same way (:func:`delivered_at_ticks`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxpush._checks import integer_at_least
from jaxpush.noise import covariance_from_sigmas
from jaxpush.params import DEG, MM
from jaxpush.resample import interpolate_poses, zero_order_hold_index
from jaxpush.streams import TagSamples, TickSettings, tags_on_ticks


@dataclasses.dataclass(frozen=True)
class TagSettings:
    """AprilTag pose sensor.

    - ``rate_hz``: frame rate.
    - ``sigmas`` (m, m, rad) and ``correlations`` {(i, j): rho}: per-frame noise, the
      authors' measured tag covariance by default.
    - ``camera_sigmas`` (m, m, rad): standard deviation of the camera's extrinsic error,
      a rigid transform (x, y, θ) of the world drawn once per camera seed
      (:func:`camera_error`), the same for every run with that camera.
    - ``bias_sigmas`` (m, m, rad): standard deviation of the per-run part of the tag's
      bias (drawn once per run, constant during it): what moves between runs (the tag's
      placement on the object, the camera settling).
    - ``latency_s``: delay from capture to arrival.
    - ``dropout``: probability that a visible frame is lost anyway.
    - ``outlier_rate``: probability that a delivered frame is a jump, offset by a draw of
      ``outlier_sigmas`` (m, m, rad) on top of the usual noise.
    """

    rate_hz: float = 30.0
    sigmas: tuple[float, float, float] = (4.80 * MM, 2.69 * MM, 2.95 * DEG)
    correlations: tuple[tuple[int, int, float], ...] = ((0, 2, 0.30), (1, 2, 0.21))
    camera_sigmas: tuple[float, float, float] = (4.5 * MM, 4.5 * MM, 0.5 * DEG)
    bias_sigmas: tuple[float, float, float] = (1.0 * MM, 1.0 * MM, 0.1 * DEG)
    latency_s: float = 0.05
    dropout: float = 0.02
    outlier_rate: float = 0.005
    outlier_sigmas: tuple[float, float, float] = (30.0 * MM, 30.0 * MM, 15.0 * DEG)

    def covariance(self) -> np.ndarray:
        """Per-frame noise covariance (3, 3)."""
        return covariance_from_sigmas(self.sigmas, {(i, j): rho for i, j, rho in self.correlations})


CAMERA_STREAM = 0x5CA3  # the camera's draws: a stream of their own, apart from every run's seed


def camera_error(camera_seed: int, settings: TagSettings = TagSettings()) -> np.ndarray:
    """The camera's extrinsic error (3,) (x m, y m, θ rad) for ``camera_seed``: the planar
    rigid transform E through which it sees the world (a tag at pose p is seen at E ∘ p).
    ``Params.camera_correction`` = E⁻¹ undoes it."""
    camera_seed = integer_at_least(camera_seed, 0, "camera_seed")
    rng = np.random.default_rng(np.random.SeedSequence([camera_seed, CAMERA_STREAM]))
    return rng.normal(0.0, settings.camera_sigmas)


def seen_through(camera, poses) -> np.ndarray:
    """``camera ∘ poses``: poses (..., 3) in the world, as a camera with extrinsic error
    ``camera`` (3,) reports them."""
    c, s = np.cos(camera[2]), np.sin(camera[2])
    poses = np.asarray(poses, np.float64)
    x = camera[0] + c * poses[..., 0] - s * poses[..., 1]
    y = camera[1] + s * poses[..., 0] + c * poses[..., 1]
    return np.stack([x, y, poses[..., 2] + camera[2]], -1)


def tag_frames(t_true, pose_true, rng: np.random.Generator, settings: TagSettings = TagSettings(),
               occluded=None, camera=(0.0, 0.0, 0.0)) -> tuple[TagSamples, dict]:
    """The camera's frames over the span of the ground truth.

    ``t_true`` (M,) and ``pose_true`` (M, 3) the ground truth (unwrapped yaw) at any rate;
    ``occluded`` (M,) bool, the tag hidden at that truth sample (None: never); ``camera`` (3,)
    the camera's extrinsic error (:func:`camera_error`). Returns the frames seen
    (:class:`jaxpush.streams.TagSamples`: capture and arrival times, poses) and a dict of
    what was drawn (``camera``, the per-run ``bias``, frame counts).
    """
    t_true = np.asarray(t_true, np.float64)
    pose_true = np.asarray(pose_true, np.float64)
    t_capture = np.arange(t_true[0], t_true[-1], 1.0 / settings.rate_hz)
    n = len(t_capture)
    bias = rng.normal(0.0, settings.bias_sigmas)
    noise = rng.multivariate_normal(np.zeros(3), settings.covariance(), n)
    jump = rng.random(n) < settings.outlier_rate
    camera = np.asarray(camera, np.float64)
    frames = seen_through(camera, interpolate_poses(t_capture, t_true, pose_true)) + bias + noise
    frames[jump] += rng.normal(0.0, settings.outlier_sigmas, (int(jump.sum()), 3))
    seen = rng.random(n) >= settings.dropout
    if occluded is not None:
        hidden = np.asarray(occluded, bool)[np.clip(zero_order_hold_index(t_capture, t_true), 0, None)]
        seen &= ~hidden
    tags = TagSamples(t_capture[seen], t_capture[seen] + settings.latency_s, frames[seen])
    info = {"camera": camera.tolist(), "bias": bias.tolist(), "frames_captured": n, "frames_occluded_or_dropped": int(n - seen.sum()),
            "outlier_frames": int(jump[seen].sum())}
    return tags, info


def tag_at_ticks(t_ticks, t_true, pose_true, rng: np.random.Generator, settings: TagSettings = TagSettings(),
                 occluded=None, camera=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, dict]:
    """Simulated tag poses at the estimator ticks ``t_ticks`` (T,), as delivered: the
    frames of :func:`tag_frames`, each tick holding the newest frame that arrived since the
    previous tick (``jaxpush.streams`` placement ``"arrival"``). Returns ``vision_pose`` (T, 3)
    (zeros where no new frame), ``vision_valid`` (T,) bool, and the dict of what was drawn
    (with ``frames_delivered``).
    """
    tags, info = tag_frames(t_true, pose_true, rng, settings, occluded, camera)
    vision_pose, valid = delivered_at_ticks(tags, t_ticks)
    info["frames_delivered"] = int(valid.sum())
    return vision_pose, valid, info


def delivered_at_ticks(tags: TagSamples, t_ticks) -> tuple[np.ndarray, np.ndarray]:
    """``vision_pose`` (T, 3) (zeros where no new frame) and ``vision_valid`` (T,) bool: the
    frames ``tags`` as delivered at the ticks ``t_ticks`` (T,), each tick holding the newest
    frame that arrived since the previous tick (placement ``"arrival"``, no frame too late)."""
    t_ticks = np.asarray(t_ticks, np.float64)
    rate = 1.0 / float(t_ticks[1] - t_ticks[0]) if len(t_ticks) > 1 else 100.0
    vision_pose, valid, _ = tags_on_ticks(tags, t_ticks, TickSettings(rate_hz=rate, tags="arrival",
                                                                      max_tag_delay_s=math.inf))
    return vision_pose, valid


@dataclasses.dataclass(frozen=True)
class FingerSensorSettings:
    """Finger kinematics and force/torque sensors (one per finger), sampled at ``finger_rate_hz``.

    Per run and finger, drawn once: a force bias ``N(0, force_bias_sigma)`` per axis (N), a
    gain ``1 + U(-force_gain_error, force_gain_error)``, a mounting yaw of
    ``U(force_yaw_deg_min, force_yaw_deg_max)`` degrees with a random sign (the sensor frame
    is rotated against the gripper), and a position offset of length
    ``U(position_offset_mm_min, position_offset_mm_max)`` mm in a random direction
    (calibration error of the finger centre). Per sample: white force noise
    ``force_noise`` (N, per axis) and position noise ``position_noise_mm`` (mm, per axis).
    So the sensed force is ``R(yaw) · gain · f_true + bias + noise``.

    False contact (off by default): bursts start at rate ``false_contact_rate_hz`` per finger
    while the finger does not touch the object, last ``U(0.5, 1.5) · false_contact_duration_s``
    and add a constant force of magnitude ``false_contact_force`` (N) in a random direction.

    The 100 Hz ticks take the newest sample taken at or before the tick (zero-order hold).
    """

    finger_rate_hz: float = 250.0
    force_noise: float = 0.03
    force_bias_sigma: float = 0.05
    force_gain_error: float = 0.04
    force_yaw_deg_min: float = 1.0
    force_yaw_deg_max: float = 3.0
    position_offset_mm_min: float = 0.3
    position_offset_mm_max: float = 1.0
    position_noise_mm: float = 0.05
    false_contact_rate_hz: float = 0.0
    false_contact_duration_s: float = 0.1
    false_contact_force: float = 1.0

    def validate(self):
        if not self.finger_rate_hz > 0:
            raise ValueError(f"finger_rate_hz must be positive; got {self.finger_rate_hz}")
        if not 0 <= self.force_yaw_deg_min <= self.force_yaw_deg_max:
            raise ValueError("need 0 <= force_yaw_deg_min <= force_yaw_deg_max")
        if not 0 <= self.position_offset_mm_min <= self.position_offset_mm_max:
            raise ValueError("need 0 <= position_offset_mm_min <= position_offset_mm_max")
        for name in ("force_noise", "force_bias_sigma", "force_gain_error", "position_noise_mm",
                     "false_contact_rate_hz", "false_contact_duration_s", "false_contact_force"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0; got {getattr(self, name)}")


def fingers_at_ticks(t_ticks, t_true, finger_true, force_true, touching, rng: np.random.Generator,
                     settings: FingerSensorSettings = FingerSensorSettings()) -> tuple[np.ndarray, np.ndarray, dict]:
    """Sensed finger positions and forces at the estimator ticks.

    ``t_true`` (M,) physics times; ``finger_true`` (M, F, 2) finger centres, ``force_true``
    (M, F, 2) force the object exerts on each finger (world), ``touching`` (M, F) bool.
    The sensors sample every ``1/finger_rate_hz`` s (the physics sample at or before each
    sample time); each tick holds the newest sample. Returns ``finger_pos`` (T, F, 2),
    ``finger_force`` (T, F, 2) and a dict of what was drawn (JSON-serialisable).
    """
    t_true = np.asarray(t_true, np.float64)
    finger_true = np.asarray(finger_true, np.float64)
    force_true = np.asarray(force_true, np.float64)
    touching = np.asarray(touching, bool)
    F = finger_true.shape[1]
    s = settings
    bias = rng.normal(0.0, s.force_bias_sigma, (F, 2))
    gain = 1.0 + rng.uniform(-s.force_gain_error, s.force_gain_error, F)
    yaw = np.radians(rng.uniform(s.force_yaw_deg_min, s.force_yaw_deg_max, F)) * rng.choice([-1.0, 1.0], F)
    off_len = MM * rng.uniform(s.position_offset_mm_min, s.position_offset_mm_max, F)
    off_dir = rng.uniform(0.0, 2 * np.pi, F)
    offset = off_len[:, None] * np.stack([np.cos(off_dir), np.sin(off_dir)], -1)

    t_samp = np.arange(t_true[0], t_true[-1] + 1e-12, 1.0 / s.finger_rate_hz)
    n = len(t_samp)
    src = np.clip(zero_order_hold_index(t_samp + 1e-9, t_true), 0, len(t_true) - 1)
    pos = finger_true[src] + offset + rng.normal(0.0, s.position_noise_mm * MM, (n, F, 2))
    c, sn = np.cos(yaw), np.sin(yaw)
    Rm = np.stack([np.stack([c, -sn], -1), np.stack([sn, c], -1)], -2)  # (F, 2, 2)
    f = np.einsum("fij,nfj->nfi", Rm, gain[None, :, None] * force_true[src])
    f = f + bias + rng.normal(0.0, s.force_noise, (n, F, 2))

    bursts = 0
    if s.false_contact_rate_hz > 0:
        dt_s = 1.0 / s.finger_rate_hz
        for i in range(F):
            k = 0
            while k < n:
                if not touching[src[k], i] and rng.random() < s.false_contact_rate_hz * dt_s:
                    length = max(1, int(round(rng.uniform(0.5, 1.5) * s.false_contact_duration_s / dt_s)))
                    ang = rng.uniform(0, 2 * np.pi)
                    seg = slice(k, min(n, k + length))
                    free = ~touching[src[seg], i]
                    f[seg, i][free] += s.false_contact_force * np.array([np.cos(ang), np.sin(ang)])
                    bursts += 1
                    k += length
                else:
                    k += 1

    idx = np.clip(zero_order_hold_index(np.asarray(t_ticks) + 1e-9, t_samp), 0, n - 1)
    info = {"force_bias": bias.tolist(), "force_gain": gain.tolist(), "force_yaw_deg": np.degrees(yaw).tolist(),
            "position_offset_mm": (offset / MM).tolist(), "false_contact_bursts": bursts}
    return pos[idx], f[idx], info


@dataclasses.dataclass(frozen=True)
class OcclusionSettings:
    """Geometric occlusion of the tag by the gripper (decided per physics step).

    The webcam sits at ``camera_position`` (x, y, z in m, world = the object's initial frame;
    by default to the right of the object, looking left, as in the paper's Fig. 6). The tag
    (a square of half-size ``tag_half_size``) lies on the object's top face at height
    ``tag_height``, centred on the centroid. The gripper is modelled as vertical cylinders:
    each finger rod (radius ``rod_radius``, from the table up to ``rod_length``) and the
    gripper body and wrist above them (radius ``gripper_radius`` about the fingers'
    midpoint, from ``rod_length`` up to ``rod_length + gripper_height``). A lifted gripper
    is raised by ``lift_height``. The tag counts as occluded when the line of sight from the
    tag centre to the camera passes within ``radius + tag_half_size`` of any cylinder's axis
    inside that cylinder's height range (AprilTag fails on partial occlusion).
    ``enabled=False`` never occludes.
    """

    enabled: bool = True
    camera_position: tuple[float, float, float] = (0.50, 0.0, 0.60)
    tag_height: float = 0.013
    tag_half_size: float = 0.015
    rod_radius: float = 3.125 * MM
    rod_length: float = 0.115
    gripper_radius: float = 0.04
    gripper_height: float = 0.30
    lift_height: float = 0.05


def _segment_hits_cylinder(a, b, axis_xy, radius, z_lo, z_hi):
    """(M,) bool: does the segment a→b (M, 3) pass within ``radius`` of the vertical axis at
    ``axis_xy`` (M, 2) while its height is in [z_lo, z_hi] (M,)?"""
    dz = b[:, 2] - a[:, 2]
    dz = np.where(np.abs(dz) < 1e-12, 1e-12, dz)
    s0 = np.clip((z_lo - a[:, 2]) / dz, 0.0, 1.0)
    s1 = np.clip((z_hi - a[:, 2]) / dz, 0.0, 1.0)
    lo, hi = np.minimum(s0, s1), np.maximum(s0, s1)
    d = b[:, :2] - a[:, :2]
    w = axis_xy - a[:, :2]
    dd = np.maximum(np.sum(d * d, -1), 1e-300)
    s = np.clip(np.sum(w * d, -1) / dd, lo, hi)
    closest = a[:, :2] + s[:, None] * d
    return (np.linalg.norm(closest - axis_xy, axis=-1) < radius) & (hi > lo)


def occluded_by_gripper(tag_xy, fingers, lifted, settings: OcclusionSettings = OcclusionSettings()) -> np.ndarray:
    """(M,) bool: the tag at ``tag_xy`` (M, 2) is hidden by the gripper with fingers at
    ``fingers`` (M, F, 2), ``lifted`` (M,) bool; see :class:`OcclusionSettings`."""
    s = settings
    M = len(tag_xy)
    if not s.enabled:
        return np.zeros(M, bool)
    a = np.concatenate([np.asarray(tag_xy), np.full((M, 1), s.tag_height)], -1)
    b = np.broadcast_to(np.asarray(s.camera_position, np.float64), (M, 3))
    lift = np.where(np.asarray(lifted, bool), s.lift_height, 0.0)
    hidden = np.zeros(M, bool)
    for i in range(fingers.shape[1]):
        hidden |= _segment_hits_cylinder(a, b, fingers[:, i], s.rod_radius + s.tag_half_size,
                                         lift, lift + s.rod_length)
    hidden |= _segment_hits_cylinder(a, b, fingers.mean(1), s.gripper_radius + s.tag_half_size,
                                     lift + s.rod_length, lift + s.rod_length + s.gripper_height)
    return hidden
