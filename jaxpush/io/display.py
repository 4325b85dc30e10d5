"""Foxglove display messages of one tick, shared by the MCAP logs (:mod:`jaxpush.io.mcap`)
and the live view (:mod:`jaxpush.live.view`), so that both draw the same scene.

A tick is drawn as ``foxglove.SceneEntity`` dicts (schemas in :mod:`jaxpush.io.schemas`):
the object's contour at a pose with its 2σ x–y covariance ellipse (:func:`object_entity`),
the fingers as cylinders with their forces as red arrows, ``FORCE_ARROW_M_PER_N`` long per
newton (:func:`fingers_entity`); :func:`tick_entities` puts them together with the contour at
the tag pose. :func:`pose_in_frame` and :func:`frame_transforms` give the pose as a
``foxglove.PoseInFrame`` and the ``world`` → object frame as ``foxglove.FrameTransforms``.

Stamps are integer nanoseconds, poses (3,) (x m, y m, θ rad) in the ``world`` frame,
covariances (3, 3) (m², m·rad, rad²), finger positions (F, 2) m and forces (F, 2) N.
"""

from __future__ import annotations

import math

import numpy as np

from jaxpush.io import schemas as S

FORCE_ARROW_M_PER_N = 0.02  # a 1 N force is drawn 2 cm long
GREEN, BLUE, GREY, RED, ORANGE = ({"r": r, "g": g, "b": b, "a": 1.0} for r, g, b in
                                  ((0.2, 0.7, 0.3), (0.2, 0.4, 0.9), (0.5, 0.5, 0.5), (0.9, 0.2, 0.2),
                                   (1.0, 0.6, 0.1)))
TAG_ID = "tag"  # the entity of the contour at the tag pose (tick_entities)
_FOREVER = {"sec": 0, "nsec": 0}


def outline(shape, pose, colour, thickness=0.002) -> dict:
    """The contour of ``shape`` at ``pose`` (3,): a line loop of its vertices in the object frame."""
    return {"type": 1, "pose": S.pose3(*pose), "thickness": thickness, "scale_invariant": False,
            "points": [{"x": x, "y": y, "z": 0.0} for x, y in np.asarray(shape.vertices, np.float64).tolist()],
            "color": colour, "colors": [], "indices": []}


def ellipse(pose, covariance, colour, sigmas=2.0, n=32) -> dict:
    """The ``sigmas``-σ ellipse of the x, y covariance about the pose (a line loop, world frame)."""
    values, vectors = np.linalg.eigh(0.5 * (covariance[:2, :2] + covariance[:2, :2].T))
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    points = pose[:2] + sigmas * (np.stack([np.cos(a), np.sin(a)], -1) * np.sqrt(np.maximum(values, 0))) @ vectors.T
    return {"type": 1, "pose": S.pose3(0, 0, 0), "thickness": 0.001, "scale_invariant": False,
            "points": [{"x": x, "y": y, "z": 0.0} for x, y in points.tolist()], "color": colour,
            "colors": [], "indices": []}


def object_entity(shape, stamp_ns: int, pose, covariance, colour, entity_id: str) -> dict | None:
    """The entity ``entity_id``: the contour of ``shape`` at ``pose`` (3,) and, for a finite
    ``covariance`` (3, 3) (None: none), its 2σ ellipse; None where the pose is not finite."""
    pose = np.asarray(pose, np.float64)
    if not np.all(np.isfinite(pose)):
        return None
    lines = [outline(shape, pose, colour)]
    if covariance is not None and np.all(np.isfinite(covariance)):
        lines.append(ellipse(pose, np.asarray(covariance, np.float64), colour))
    return {"timestamp": S.time(stamp_ns), "frame_id": S.WORLD, "id": entity_id, "lifetime": _FOREVER,
            "frame_locked": False, "lines": lines}


def fingers_entity(stamp_ns: int, finger_pos, finger_force, finger_radius: float) -> dict:
    """The entity ``fingers``: a grey cylinder (radius ``finger_radius`` m, 2 cm tall) at each
    finite finger position (F, 2) m and a red arrow along each nonzero finite force (F, 2) N there."""
    entity = {"timestamp": S.time(stamp_ns), "frame_id": S.WORLD, "id": "fingers", "lifetime": _FOREVER,
              "frame_locked": False, "arrows": [], "cylinders": [
                  {"pose": S.pose3(x, y, 0.0, z=0.01), "size": {"x": 2 * finger_radius, "y": 2 * finger_radius,
                                                               "z": 0.02},
                   "bottom_scale": 1.0, "top_scale": 1.0, "color": GREY}
                  for x, y in finger_pos if math.isfinite(x) and math.isfinite(y)]}
    for (x, y), (fx, fy) in zip(finger_pos, finger_force):
        size = math.hypot(fx, fy)
        if math.isfinite(size) and size > 0 and math.isfinite(x) and math.isfinite(y):
            entity["arrows"].append({"pose": S.pose3(x, y, math.atan2(fy, fx), z=0.02),
                                     "shaft_length": FORCE_ARROW_M_PER_N * size, "shaft_diameter": 0.002,
                                     "head_length": 0.006, "head_diameter": 0.005, "color": RED})
    return entity


def tick_entities(shape, finger_radius: float, stamp_ns: int, pose, covariance, finger_pos, finger_force,
                  tag_pose=None, name: str = "live") -> list[dict]:
    """One tick's scene: the object ``object_<name>`` at the estimated ``pose`` (3,) with the
    ellipse of its ``covariance`` (3, 3) (blue; left out where the pose is not finite), the
    contour at ``tag_pose`` (3,) when a tag frame is on this tick (orange, entity
    ``TAG_ID``; None: none) and the fingers (:func:`fingers_entity`)."""
    entities = [object_entity(shape, stamp_ns, pose, covariance, BLUE, f"object_{name}")]
    if tag_pose is not None:
        entities.append(object_entity(shape, stamp_ns, tag_pose, None, ORANGE, TAG_ID))
    entities.append(fingers_entity(stamp_ns, finger_pos, finger_force, finger_radius))
    return [e for e in entities if e is not None]


def scene_update(entities, deletions=()) -> dict:
    """A ``foxglove.SceneUpdate`` of ``entities`` and ``deletions``."""
    return {"deletions": list(deletions), "entities": list(entities)}


def pose_in_frame(stamp_ns: int, pose) -> dict:
    """``pose`` (3,) as a ``foxglove.PoseInFrame`` in the ``world`` frame."""
    return {"timestamp": S.time(stamp_ns), "frame_id": S.WORLD, "pose": S.pose3(*pose)}


def frame_transforms(stamp_ns: int, pose, child_frame_id: str) -> dict:
    """The ``world`` → ``child_frame_id`` transform of ``pose`` (3,) as a ``foxglove.FrameTransforms``."""
    return {"transforms": [
        {"timestamp": S.time(stamp_ns), "parent_frame_id": S.WORLD, "child_frame_id": child_frame_id,
         "translation": {"x": float(pose[0]), "y": float(pose[1]), "z": 0.0},
         "rotation": S.quaternion(float(pose[2]))}]}
