"""Pushing procedures: finger paths, physics, sensors, assembled into a :class:`jaxpush.run.Run`.

:func:`standard_procedure` is the paper's standard test (Yu & Rodriguez 2018, Fig. 6):
eight strokes of a two-finger gripper at 60 mm/s, each starting ``start_distance``
(120 mm) from the centroid along the stroke axis in the object's *initial* frame (the
procedure is open loop, so later strokes meet the displaced object wherever it is):

(a)-(d) straight two-finger pushes on the four sides (from −x, +x, −y, +y),
(e)(f)  two-finger pushes on the (−x, −y) and (+x, +y) corners,
(g)(h)  one-finger pushes from −x and +x, off the centre line and tilted by
        ``one_finger_tilt_deg`` so that the finger slides and the object turns.

The first stroke of each pair pushes ``push_distance`` past the point where the fingers
first touch the object in its initial pose, the second ends where it would first touch
it, which brings the object back near its start. After each stroke the gripper retreats
``retreat_distance``, lifts (``lift_time``), moves over to the next start at
``reposition_speed`` and lowers (``lift_time``). A one-finger push keeps the idle finger
``finger_spacing`` behind the pushing one, along the push. The camera sits on the +x side
(:class:`jaxpush.sim.sensors.OcclusionSettings`), so the pushes from the +x side and the
(+x, +y) corner hide the tag for most of the push. With the defaults the procedure lasts
about 50 s and produces sticking and sliding, one- and two-finger contact, contact and
separation.

:func:`random_pushes` pushes the object ``num_pushes`` times from random directions with
one or two fingers, aimed (by the generator, which knows the truth) at the object's
current pose.

**Settings.** Every keyword is a field of one of the settings dataclasses:
:class:`jaxpush.sim.objects.ModelSettings` (true physics: ``c_scale``, ``friction_scale``,
``mass``, ``mu_pusher``, ``finger_radius``, ``dt``), :class:`ProcedureSettings` (paths),
:class:`jaxpush.sim.sensors.FingerSensorSettings` (finger sensors, field names as they
are), :class:`jaxpush.sim.sensors.TagSettings` (prefixed ``tag_``, e.g. ``tag_latency_s``),
:class:`jaxpush.sim.sensors.OcclusionSettings` (prefixed ``occlusion_``, e.g.
``occlusion_enabled=False``) and, with ``vision="images"`` only,
:class:`jaxpush.sim.images.ImageSettings` (prefixed ``image_``, e.g. ``image_width``).
Unknown names raise ``TypeError``; bad values raise ``ValueError``. ``run.settings``
records all of them, the seed, ``"vision"`` (what made the tag channel: ``"model"``, the
parametric tag model, or ``"images"``, detections in rendered frames) and what was drawn
(the tag bias, the force biases, gains, mounting yaws and position offsets), plus the
number of physics steps spent in each contact mode.

**Vision baseline tuning** (``jaxpush.vision_baseline`` on rect1/plywood, seeds 0–4,
default settings): 16.0 mm / 3.53° on average (paper: 15.7 mm / 3.4°); ``BASELINE_TUNING``
below gives the per-seed table and how the defaults were chosen.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxpush import shapes as _shapes
from jaxpush._json import jsonable
from jaxpush.measurements import Measurements
from jaxpush.params import MM
from jaxpush.run import Run
from jaxpush.sim import physics
from jaxpush.sim.images import VISION_SOURCES, ImageSettings
from jaxpush.sim.objects import ModelSettings, object_mass, surface_friction
from jaxpush.resample import interpolate_poses
from jaxpush.sim.sensors import (FingerSensorSettings, OcclusionSettings, TagSettings, camera_error,
                                 delivered_at_ticks, fingers_at_ticks, occluded_by_gripper, tag_at_ticks)

TICK = 0.01  # s, the estimator's 100 Hz

BASELINE_TUNING = """Vision-only baseline on the standard procedure, rect1 / plywood, default settings.

How the defaults were chosen. The held tag pose errs by the per-run calibration bias, the
per-frame noise (the authors' covariance, kept as measured: 4.80 / 2.69 mm, 2.95 deg),
latency (50 ms, about 3 mm at 60 mm/s) and, above all, the object's motion while the
gripper hides the tag. With the tag never occluded the baseline gave 11.3 mm / 3.6 deg
(mean of seeds 0-4, bias sigmas 5 mm and 1 deg), so occlusion had to supply the rest. The
camera was placed on the +x side (0.50, 0, 0.60 m; lower cameras saw past the 115 mm
rods of a two-finger gripper and never lost the tag), the gripper body modelled as a
cylinder of radius 40 mm above the rods; then the pushes from +x, the (+x, +y) corner and
the last one-finger push lose the tag for most of the push, and the lifted gripper hides
it while it hovers on the camera side: 19 % of the physics steps are occluded. Gripper
radius 35 / 37.5 / 40 / 50 mm gave 15.4 / 17.2 / 16.5 / 18.3 mm (bias 5 mm; not monotonic:
the occlusions start and end at different moments of the pushes). The bias sigmas were
then set to 4.5 mm per axis (magnitude about 6 mm) and 0.5 deg (1 deg gave 3.8 deg, the
noise alone is 2.95 deg). Result, trans RMSE (mm) / rot RMSE (deg) [drawn tag bias]:

    seed 0   17.3 / 3.55   [ 3.6, -8.6 mm, -1.75 deg]
    seed 1   20.7 / 4.03   [11.2,  5.0 mm, -0.63 deg]
    seed 2   15.2 / 3.28   [ 1.3, -7.3 mm,  0.44 deg]
    seed 3   13.0 / 3.65   [-5.8,  0.3 mm,  0.13 deg]
    seed 4   14.0 / 3.16   [-3.1,  5.2 mm,  0.36 deg]
    mean     16.0 / 3.53   (paper: 15.7 +- 11.7 mm / 3.4 +- 3.0 deg)

The spread between seeds comes mostly from the bias draw. Physics: c x 1.15, plywood 0.28.
"""


@dataclasses.dataclass(frozen=True)
class ProcedureSettings:
    """Finger paths (SI units).

    - ``speed`` (m/s): gripper speed during strokes and retreats (the paper's 60 mm/s).
    - ``start_distance`` (m): stroke start, from the initial centroid along the stroke axis.
    - ``push_distance`` (m): how far the first stroke of a pair pushes past first contact.
    - ``retreat_distance`` (m): straight back-off after a stroke, fingers down.
    - ``reposition_speed`` (m/s): lifted moves between strokes; ``lift_time`` (s) per lift or lower.
    - ``dwell_start``, ``dwell_end`` (s): still at the start and end of the log.
    - ``finger_spacing`` (m): distance between the two fingers.
    - ``one_finger_offset`` (m): lateral offset of one-finger strokes from the centre line.
    - ``one_finger_tilt_deg``: tilt of one-finger strokes from the stroke axis.
    - ``park_distance`` (m): the standard procedure ends with the gripper parked this far
      from the initial centroid on the −x side (away from the camera).
    - ``pose0``: initial object pose (x, y, θ) in the world.
    """

    speed: float = 0.06
    start_distance: float = 0.120
    push_distance: float = 0.05
    retreat_distance: float = 0.03
    reposition_speed: float = 0.07
    lift_time: float = 0.5
    dwell_start: float = 1.0
    dwell_end: float = 1.0
    finger_spacing: float = 0.04
    one_finger_offset: float = 0.025
    one_finger_tilt_deg: float = 25.0
    park_distance: float = 0.25
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def validate(self):
        for name in ("speed", "start_distance", "reposition_speed", "finger_spacing"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive; got {getattr(self, name)}")
        for name in ("push_distance", "retreat_distance", "park_distance", "lift_time", "dwell_start", "dwell_end"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0; got {getattr(self, name)}")
        if len(self.pose0) != 3 or not all(math.isfinite(v) for v in self.pose0):
            raise ValueError(f"pose0 must be 3 finite numbers; got {self.pose0}")


_GROUPS = {"model": (ModelSettings, ""), "procedure": (ProcedureSettings, ""),
           "fingers": (FingerSensorSettings, ""), "tag": (TagSettings, "tag_"),
           "occlusion": (OcclusionSettings, "occlusion_"), "image": (ImageSettings, "image_")}


def setting_names() -> tuple[str, ...]:
    """Every keyword the procedures accept (besides ``shape``, ``surface``, ``seed`` and, for
    :func:`random_pushes`, ``num_pushes``)."""
    return tuple(prefix + f.name for cls, prefix in _GROUPS.values() for f in dataclasses.fields(cls))


def _parse_settings(settings: dict, vision: str = "model") -> dict:
    if vision not in VISION_SOURCES:
        raise ValueError(f"vision must be one of {', '.join(map(repr, VISION_SOURCES))}; got {vision!r}")
    lookup = {prefix + f.name: (group, f.name) for group, (cls, prefix) in _GROUPS.items()
              for f in dataclasses.fields(cls)}
    chosen = {group: {} for group in _GROUPS}
    for key, value in settings.items():
        if key not in lookup:
            raise TypeError(f"unknown simulator setting {key!r}; valid settings: {', '.join(sorted(lookup))}")
        group, field = lookup[key]
        if group == "image" and vision != "images":
            raise TypeError(f"simulator setting {key!r} sets the rendered camera; it needs vision='images'")
        if isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        chosen[group][field] = value
    out = {}
    for group, (cls, _) in _GROUPS.items():
        try:
            obj = cls(**chosen[group])
        except TypeError as e:  # pragma: no cover - names were checked above
            raise TypeError(str(e)) from None
        if hasattr(obj, "validate"):
            obj.validate()
        out[group] = obj
    tag = out["tag"]
    if not tag.rate_hz > 0 or not tag.latency_s >= 0 or not 0 <= tag.dropout <= 1 or not 0 <= tag.outlier_rate <= 1:
        raise ValueError("tag settings out of range: need rate_hz > 0, latency_s >= 0, 0 <= dropout, outlier_rate <= 1")
    return out


# ---------------------------------------------------------------------- finger paths
class _Path:
    """Finger positions (F=2) sampled every ``dt``, built leg by leg."""

    def __init__(self, start, dt):
        self.dt = dt
        self.points = [np.asarray(start, np.float64)]
        self.active = []  # per step (between consecutive points)

    @property
    def last(self):
        return self.points[-1]

    def move(self, target, speed=None, duration=None, active=True):
        target = np.asarray(target, np.float64)
        if duration is None:
            dist = float(np.max(np.linalg.norm(target - self.last, axis=1)))
            duration = dist / speed
        n = max(1, int(round(duration / self.dt)))
        start = self.last
        for k in range(1, n + 1):
            self.points.append(start + (target - start) * (k / n))
            self.active.append(active)

    def wait(self, duration, active=True):
        self.move(self.last, duration=duration, active=active)


def _unit(angle):
    return np.array([math.cos(angle), math.sin(angle)])


def _contact_travel(poly, pose, starts, direction, radius, limit=0.5):
    """Smallest travel along ``direction`` (world) at which any finger starting at ``starts``
    (F, 2) would touch the object at ``pose`` (none: ``limit``)."""
    s = np.arange(0.0, limit, 0.2 * MM)
    best = limit
    for p0 in starts:
        pts = p0 + s[:, None] * direction
        _, sd, _ = poly.query(physics.to_object(pose, pts))
        hit = np.nonzero(sd <= radius)[0]
        if len(hit):
            best = min(best, float(s[hit[0]]))
    return best


def _stroke_fingers(centre, direction, two, spacing):
    """Finger positions (2, 2): two fingers side by side across ``direction``, or the
    pushing finger at ``centre`` with the idle one ``spacing`` behind it."""
    if two:
        e = np.array([-direction[1], direction[0]])
        return np.stack([centre + 0.5 * spacing * e, centre - 0.5 * spacing * e])
    return np.stack([centre, centre - spacing * direction])


def _add_stroke(path, poly, pose_ref, axis_angle, two, offset, tilt, push, p: ProcedureSettings, radius):
    """One stroke aimed at the object as it is at ``pose_ref``: approach from ``start_distance``
    along the axis, push ``push`` past first contact, retreat, lift. Returns nothing."""
    R = physics.rot(pose_ref[2])
    centroid = pose_ref[:2] + R @ poly.centroid
    axis = R @ _unit(axis_angle)  # finger motion direction
    lateral = np.array([-axis[1], axis[0]])
    centre0 = centroid - p.start_distance * axis + offset * lateral
    direction = physics.rot(tilt) @ axis
    fingers0 = _stroke_fingers(centre0, direction, two, p.finger_spacing)
    lead = fingers0 if two else fingers0[:1]
    travel = _contact_travel(poly, pose_ref, lead, direction, radius) + push
    # lower onto the start (the caller moved there lifted)
    path.move(fingers0, speed=p.reposition_speed, active=False)
    path.wait(p.lift_time, active=False)
    path.move(fingers0 + travel * direction, speed=p.speed)
    path.move(path.last - p.retreat_distance * direction, speed=p.speed)
    path.wait(p.lift_time, active=False)


STANDARD_STROKES = (
    # (axis angle of the finger motion, two fingers?, lateral offset sign, tilt sign, pushes past contact?)
    (0.0, True, 0, 0, True),             # (a) from -x
    (math.pi, True, 0, 0, False),        # (b) from +x (camera side)
    (0.5 * math.pi, True, 0, 0, True),   # (c) from -y
    (-0.5 * math.pi, True, 0, 0, False),  # (d) from +y
    (0.25 * math.pi, True, 0, 0, True),  # (e) (-x, -y) corner
    (-0.75 * math.pi, True, 0, 0, False),  # (f) (+x, +y) corner (camera side)
    (0.0, False, 1, -1, True),           # (g) one finger from -x, above the centre line
    (math.pi, False, -1, 1, False),      # (h) one finger from +x, above the centre line
)


def _finish(name, shape, surface, seed, groups, traj: physics.Trajectory, extra, camera_seed, vision) -> Run:
    model, tag, fingers_s, occl = groups["model"], groups["tag"], groups["fingers"], groups["occlusion"]
    seq = np.random.SeedSequence(seed)
    rng_tag, rng_fingers = (np.random.default_rng(s) for s in seq.spawn(3)[1:])
    t_end = traj.t[-1]
    t_ticks = np.arange(0.0, t_end + 1e-9, TICK)
    truth = interpolate_poses(t_ticks, traj.t, traj.pose)
    R = np.stack([np.cos(traj.pose[:, 2]), -np.sin(traj.pose[:, 2]),
                  np.sin(traj.pose[:, 2]), np.cos(traj.pose[:, 2])], -1).reshape(-1, 2, 2)
    centroid = np.asarray(shape.centroid)
    tag_xy = traj.pose[:, :2] + R @ centroid
    lifted = ~traj.active.any(axis=1)
    occluded = occluded_by_gripper(tag_xy, traj.fingers, lifted, occl)
    camera = camera_error(camera_seed, tag)
    if vision == "images":  # OpenCV is imported here only
        from jaxpush.sim.images import image_tag_frames

        tags, tag_info = image_tag_frames(traj.t, traj.pose, traj.fingers, lifted, shape, rng_tag, tag,
                                          groups["image"], occl, float(model.finger_radius), camera)
        vision_pose, vision_valid = delivered_at_ticks(tags, t_ticks)
        tag_info["frames_delivered"] = int(vision_valid.sum())
    else:
        vision_pose, vision_valid, tag_info = tag_at_ticks(t_ticks, traj.t, traj.pose, rng_tag, tag, occluded,
                                                           camera)
    touching = traj.mode != physics.SEPARATE
    finger_pos, finger_force, finger_info = fingers_at_ticks(t_ticks, traj.t, traj.fingers, traj.force,
                                                            touching, rng_fingers, fingers_s)
    meas = Measurements(vision_pose, vision_valid, finger_pos, finger_force)
    mode_steps = {m: int(np.sum(traj.mode == k)) for k, m in enumerate(physics.MODES)}
    settings = {
        "procedure_name": name, "shape": shape.name, "surface": surface, "seed": int(seed),
        "camera_seed": int(camera_seed), "vision": vision,
        **{group: jsonable(obj) for group, obj in groups.items() if group != "image" or vision == "images"},
        **extra,
        "drawn": {"tag": tag_info, "camera": tag_info["camera"], "tag_bias": tag_info["bias"], "fingers": finger_info},
        "summary": {"duration_s": float(t_end), "mode_steps": mode_steps,
                    "two_finger_contact_steps": int(np.sum(touching.sum(1) == 2)),
                    "occluded_fraction": float(occluded.mean()), "fallback_steps": int(traj.fallbacks)},
    }
    return Run(meas, truth, t_ticks, shape, float(model.finger_radius), jsonable(settings), name)


def _setup(shape, surface, settings, vision):
    if isinstance(shape, str):
        shape = _shapes.get(shape)
    groups = _parse_settings(settings, vision)
    model = groups["model"]
    mass = model.mass if model.mass is not None else object_mass(shape)
    mu_table = model.friction_scale * surface_friction(surface)
    c_true = model.c_scale * float(shape.pressure_constant)
    phys = dict(dt=model.dt, c=c_true, f_max=mu_table * mass * physics.GRAVITY, mu_pusher=model.mu_pusher,
                radius=model.finger_radius)
    extra = {"true_physics": {"mass": mass, "table_friction": mu_table, "pressure_constant": c_true,
                              "estimator_pressure_constant": float(shape.pressure_constant), "f_max": phys["f_max"]}}
    return shape, groups, phys, extra


def _simulate_path(poly, pose, path: _Path, phys):
    pts = np.stack(path.points)
    act = np.array(path.active + [path.active[-1] if path.active else True])
    active = np.repeat(act[:, None], pts.shape[1], axis=1)
    return physics.simulate(poly, pose, pts, active=active, **phys)


def _concat(parts):
    t0, out = 0.0, []
    for k, tr in enumerate(parts):
        out.append(tr._replace(t=tr.t + t0))
        t0 += tr.t[-1]
    fields = {f: np.concatenate([getattr(tr, f)[0 if k == 0 else 1:] for k, tr in enumerate(out)])
              for f in physics.Trajectory._fields if f != "fallbacks"}
    return physics.Trajectory(**fields, fallbacks=sum(tr.fallbacks for tr in parts))


def standard_trajectory(shape="rect1", surface="plywood", seed=0, camera_seed=0, vision="model",
                        **settings) -> tuple[Run, physics.Trajectory]:
    """:func:`standard_procedure` that also returns the physics-rate :class:`physics.Trajectory`
    (contact modes, true forces, contact points) for inspection and tests."""
    shape, groups, phys, extra = _setup(shape, surface, settings, vision)
    p: ProcedureSettings = groups["procedure"]
    poly = physics.Polygon.from_shape(shape)
    pose0 = np.asarray(p.pose0, np.float64)
    radius = phys["radius"]
    path = None
    for axis_angle, two, off_sign, tilt_sign, pushes in STANDARD_STROKES:
        offset = off_sign * p.one_finger_offset
        tilt = tilt_sign * math.radians(p.one_finger_tilt_deg)
        if path is None:  # start at the first stroke's start, fingers down, still
            R = physics.rot(pose0[2])
            axis = R @ _unit(axis_angle)
            c0 = pose0[:2] + R @ poly.centroid - p.start_distance * axis
            path = _Path(_stroke_fingers(c0, axis, two, p.finger_spacing), phys["dt"])
            path.wait(p.dwell_start)
        _add_stroke(path, poly, pose0, axis_angle, two, offset, tilt, p.push_distance if pushes else 0.0, p, radius)
    # park the gripper away from the camera (-x side of the initial pose), then stay still
    R = physics.rot(pose0[2])
    park = pose0[:2] + R @ (poly.centroid + np.array([-p.park_distance, 0.0]))
    path.move(_stroke_fingers(park, R @ _unit(0.0), True, p.finger_spacing), speed=p.reposition_speed, active=False)
    path.wait(p.dwell_end, active=False)
    traj = _simulate_path(poly, pose0, path, phys)
    run = _finish("standard", shape, surface, seed, groups, traj, extra, camera_seed, vision)
    return run, traj


def standard_procedure(shape="rect1", surface="plywood", seed=0, camera_seed=0, vision="model", **settings) -> Run:
    """The paper's standard pushing procedure (about 50 s) as a :class:`jaxpush.run.Run`.

    ``shape`` a built-in name or a :class:`jaxpush.Shape`; ``surface`` one of abs, delrin,
    plywood, pu; ``seed`` seeds every sensor draw of the run (the physics is deterministic);
    ``camera_seed`` the camera's extrinsic error (:func:`jaxpush.sim.sensors.camera_error`),
    shared by every run recorded with that camera; ``vision`` what makes the tag channel:
    ``"model"`` (the parametric tag model, :func:`jaxpush.sim.sensors.tag_frames`) or
    ``"images"`` (tags detected in rendered frames, :mod:`jaxpush.sim.images`; needs OpenCV,
    ``jaxpush[vision]``); keyword settings as described in the module docstring.
    """
    return standard_trajectory(shape, surface, seed, camera_seed, vision, **settings)[0]


def random_trajectory(shape="rect1", surface="plywood", seed=0, num_pushes=6, camera_seed=0, vision="model",
                      **settings):
    """:func:`random_pushes` that also returns the physics-rate trajectory."""
    if not (isinstance(num_pushes, (int, np.integer)) and num_pushes >= 1):
        raise ValueError(f"num_pushes must be a positive integer; got {num_pushes!r}")
    shape, groups, phys, extra = _setup(shape, surface, settings, vision)
    p: ProcedureSettings = groups["procedure"]
    poly = physics.Polygon.from_shape(shape)
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[0])
    radius = phys["radius"]
    pose = np.asarray(p.pose0, np.float64)
    half = float(np.max(np.linalg.norm(poly.vertices - poly.centroid, axis=1)))
    parts, strokes, fingers_now = [], [], None
    for k in range(num_pushes):
        axis_angle = float(rng.uniform(-math.pi, math.pi))
        two = bool(rng.random() < 0.5)
        offset = float(rng.uniform(-0.4, 0.4) * half) if not two else float(rng.uniform(-0.15, 0.15) * half)
        tilt = float(np.radians(rng.uniform(-30.0, 30.0))) if not two else 0.0
        push = float(rng.uniform(0.02, 0.06))
        strokes.append({"axis_angle": axis_angle, "two_fingers": two, "offset": offset, "tilt": tilt, "push": push})
        R = physics.rot(pose[2])
        axis = R @ _unit(axis_angle)
        c0 = pose[:2] + R @ poly.centroid - p.start_distance * axis + offset * np.array([-axis[1], axis[0]])
        start = _stroke_fingers(c0, physics.rot(tilt) @ axis, two, p.finger_spacing)
        if fingers_now is None:
            path = _Path(start, phys["dt"])
            path.wait(p.dwell_start)
        else:
            path = _Path(fingers_now, phys["dt"])
        _add_stroke(path, poly, pose, axis_angle, two, offset, tilt, push, p, radius)
        if k == num_pushes - 1:
            path.wait(p.dwell_end, active=False)
        tr = _simulate_path(poly, pose, path, phys)
        parts.append(tr)
        pose, fingers_now = tr.pose[-1], tr.fingers[-1]
    traj = _concat(parts)
    extra["strokes"] = strokes
    extra["num_pushes"] = int(num_pushes)
    run = _finish("random", shape, surface, seed, groups, traj, extra, camera_seed, vision)
    return run, traj


def random_pushes(shape="rect1", surface="plywood", seed=0, num_pushes=6, camera_seed=0, vision="model",
                  **settings) -> Run:
    """``num_pushes`` random one- and two-finger pushes as a :class:`jaxpush.run.Run`.

    Each push comes from a random direction at the object's current pose, with a random
    lateral offset, tilt (one finger) and push length (20–60 mm); ``seed`` seeds the pushes
    and the sensors, ``camera_seed`` the camera; ``vision`` and the settings as for
    :func:`standard_procedure`.
    """
    return random_trajectory(shape, surface, seed, num_pushes, camera_seed, vision, **settings)[0]
