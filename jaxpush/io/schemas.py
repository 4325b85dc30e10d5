"""Message schemas of the jaxpush log format (``docs/log-format.md``), as JSON Schema, and
the functions that build and parse their JSON messages.

Two kinds of schema:

- **data** (ours, the source of every estimate): ``jaxpush.FingerSample``,
  ``jaxpush.PlanarPose`` (tag frames, ground truth) and ``jaxpush.PlanarEstimate``. They keep
  the planar yaw θ as a number, unwrapped, which a quaternion cannot (it forgets whole turns);
- **display** (Foxglove's well-known schemas, so that a log opens in Foxglove with no set-up):
  ``foxglove.PoseInFrame``, ``foxglove.FrameTransforms`` and ``foxglove.SceneUpdate``, and for
  camera frames ``foxglove.CompressedImage`` (the encoded image, base64 in JSON) with
  ``foxglove.CameraCalibration`` (OpenCV's pinhole and ``plumb_bob`` distortion), written
  beside the data and never read back.

Times in messages are Foxglove times ``{"sec", "nsec"}`` on the recording clock; lengths m,
angles rad, forces N. Schemas are built here from a few parts rather than stored, so that
each part (time, vector, quaternion, pose, colour) is written once.
"""

from __future__ import annotations

import json
import math

FORMAT_VERSION = "1"
WORLD = "world"  # the table frame: x, y on the table, z up

# -- JSON Schema parts ---------------------------------------------------------------------

_NUMBER = {"type": "number"}
_MAYBE_NUMBER = {"type": ["number", "null"]}  # null: a non-finite value (a sensor fault, kept as NaN)


def object_schema(title=None, description=None, required=True, **properties):
    schema = {"type": "object", "properties": properties}
    if title:
        schema["title"] = title
    if description:
        schema["description"] = description
    if required:
        schema["required"] = list(properties)
    return schema


def _numbers(title, *names):
    return object_schema(title, **{name: _NUMBER for name in names})


def _array(items, length=None):
    schema = {"type": "array", "items": items}
    if length is not None:
        schema["minItems"] = schema["maxItems"] = length
    return schema


TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                          "nsec": {"type": "integer", "minimum": 0,
                                                                   "maximum": 999_999_999}}}
DURATION = {"type": "object", "title": "duration", "properties": {"sec": {"type": "integer"},
                                                                  "nsec": {"type": "integer", "minimum": 0,
                                                                           "maximum": 999_999_999}}}
VECTOR3 = _numbers("foxglove.Vector3", "x", "y", "z")
QUATERNION = _numbers("foxglove.Quaternion", "x", "y", "z", "w")
POSE = object_schema("foxglove.Pose", position=VECTOR3, orientation=QUATERNION)
COLOR = _numbers("foxglove.Color", "r", "g", "b", "a")
_XY = {"oneOf": [_numbers(None, "x", "y"), {"type": "null"}]}

SCHEMAS = {
    "jaxpush.FingerSample": object_schema(
        "jaxpush.FingerSample",
        "One finger sample: the finger centre (m) and/or the force the object exerts on the finger (N), world "
        "frame; null where the sample does not carry it. Non-finite values are written as null inside the vector.",
        required=False, timestamp=TIME, finger={"type": "integer", "minimum": 0}, position=_XY, force=_XY),
    "jaxpush.PlanarPose": object_schema(
        "jaxpush.PlanarPose", "A planar pose (x m, y m, theta rad about z, unwrapped) in frame_id at timestamp; "
        "null for a non-finite value", timestamp=TIME, frame_id={"type": "string"}, x=_MAYBE_NUMBER, y=_MAYBE_NUMBER,
        theta=_MAYBE_NUMBER),
    "jaxpush.PlanarEstimate": object_schema(
        "jaxpush.PlanarEstimate", "An estimated planar pose, its 3x3 covariance (row-major; m², m·rad, rad²) and "
        "whether it is fresh (false: the estimator kept a stale pose, see its health record)",
        timestamp=TIME, frame_id={"type": "string"}, x=_NUMBER, y=_NUMBER, theta=_NUMBER,
        covariance=_array(_NUMBER), fresh={"type": "boolean"}),
    "foxglove.PoseInFrame": object_schema("foxglove.PoseInFrame", timestamp=TIME, frame_id={"type": "string"}, pose=POSE),
    "foxglove.CompressedImage": object_schema(
        "foxglove.CompressedImage", "A compressed image", timestamp=TIME, frame_id={"type": "string"},
        data={"type": "string", "contentEncoding": "base64"}, format={"type": "string"}),
    "foxglove.CameraCalibration": object_schema(
        "foxglove.CameraCalibration", "Camera calibration parameters", timestamp=TIME, frame_id={"type": "string"},
        width={"type": "integer", "minimum": 0}, height={"type": "integer", "minimum": 0},
        distortion_model={"type": "string"}, D=_array(_NUMBER), K=_array(_NUMBER, 9), R=_array(_NUMBER, 9),
        P=_array(_NUMBER, 12)),
    "foxglove.FrameTransforms": object_schema("foxglove.FrameTransforms", transforms=_array(object_schema(
        "foxglove.FrameTransform", timestamp=TIME, parent_frame_id={"type": "string"},
        child_frame_id={"type": "string"}, translation=VECTOR3, rotation=QUATERNION))),
    "foxglove.SceneUpdate": object_schema("foxglove.SceneUpdate", deletions=_array(object_schema(
        "foxglove.SceneEntityDeletion", timestamp=TIME, type={"type": "integer"}, id={"type": "string"})),
        entities=_array(object_schema(
            "foxglove.SceneEntity", required=False, timestamp=TIME, frame_id={"type": "string"},
            id={"type": "string"}, lifetime=DURATION, frame_locked={"type": "boolean"},
            arrows=_array(object_schema("foxglove.ArrowPrimitive", pose=POSE, shaft_length=_NUMBER,
                                  shaft_diameter=_NUMBER, head_length=_NUMBER, head_diameter=_NUMBER,
                                  color=COLOR)),
            cylinders=_array(object_schema("foxglove.CylinderPrimitive", pose=POSE, size=VECTOR3, bottom_scale=_NUMBER,
                                     top_scale=_NUMBER, color=COLOR)),
            lines=_array(object_schema("foxglove.LinePrimitive", required=False, type={"type": "integer"}, pose=POSE,
                                 thickness=_NUMBER, scale_invariant={"type": "boolean"},
                                 points=_array(_numbers("foxglove.Point3", "x", "y", "z")), color=COLOR,
                                 colors=_array(COLOR), indices=_array({"type": "integer"})))))),
}


def schema_bytes(name: str) -> bytes:
    """The JSON Schema of message type ``name``, as the bytes an MCAP schema record holds."""
    return json.dumps(SCHEMAS[name], sort_keys=True).encode()


# -- messages ------------------------------------------------------------------------------

def time(ns: int) -> dict:
    """A Foxglove time from integer nanoseconds."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def ns(stamp: dict) -> int:
    """Integer nanoseconds from a Foxglove time (raises ``KeyError``/``TypeError`` when
    malformed, ``ValueError`` for ``nsec`` outside 0 to 999 999 999)."""
    sec, nsec = stamp["sec"], stamp["nsec"]
    if not (isinstance(sec, int) and isinstance(nsec, int)) or isinstance(sec, bool) or isinstance(nsec, bool):
        raise TypeError(f"a time needs integer sec and nsec; got {stamp!r}")
    if not 0 <= nsec < 1_000_000_000:
        raise ValueError(f"a time's nsec must be 0 to 999999999; got {stamp!r}")
    return sec * 1_000_000_000 + nsec


def finite_or_none(value):
    """``value`` as a float, or None where it is not finite (JSON has no NaN)."""
    value = float(value)
    return value if math.isfinite(value) else None


def float_or_nan(value) -> float:
    """The inverse of :func:`finite_or_none`: a JSON number as a float, null as NaN
    (``TypeError`` for anything else: a string, a bool)."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"expected a number or null; got {value!r}")
    return float(value)


def xy(vector) -> dict | None:
    """``{"x", "y"}`` of a 2-vector (non-finite entries as null), or None."""
    return None if vector is None else {"x": finite_or_none(vector[0]), "y": finite_or_none(vector[1])}


def from_xy(value) -> tuple[float, float] | None:
    """The inverse of :func:`xy` (null entries as NaN)."""
    if value is None:
        return None
    return tuple(float_or_nan(value[k]) for k in ("x", "y"))


def quaternion(theta: float) -> dict:
    """The rotation by ``theta`` (rad) about z."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * theta), "w": math.cos(0.5 * theta)}


def pose3(x, y, theta, z=0.0) -> dict:
    """A Foxglove pose at (x, y, z) turned by ``theta`` about z."""
    return {"position": {"x": float(x), "y": float(y), "z": float(z)}, "orientation": quaternion(theta)}


def planar_pose(stamp_ns: int, pose, frame: str = WORLD) -> dict:
    """A ``jaxpush.PlanarPose`` of ``pose`` (3,) (x m, y m, θ rad) in ``frame`` (non-finite values as null)."""
    return {"timestamp": time(stamp_ns), "frame_id": frame, "x": finite_or_none(pose[0]),
            "y": finite_or_none(pose[1]), "theta": finite_or_none(pose[2])}


def planar_estimate(stamp_ns: int, pose, covariance=None, fresh=True) -> dict:
    """A ``jaxpush.PlanarEstimate`` of ``pose`` (3,) (x m, y m, θ rad), its ``covariance`` (3, 3)
    (m², m·rad, rad²; None: empty) and ``fresh``, in the ``world`` frame."""
    message = planar_pose(stamp_ns, pose)
    message["covariance"] = [] if covariance is None else [finite_or_none(v) for row in covariance for v in row]
    message["fresh"] = bool(fresh)
    return message


def rotation_quaternion(R) -> dict:
    """The quaternion ``{"x", "y", "z", "w"}`` (w >= 0) of a rotation matrix ``R`` (3, 3)."""
    (a, b, c), (d, e, f), (g, h, i) = ((float(v) for v in row) for row in R)
    trace = a + e + i
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((h - f) / s, (c - g) / s, (d - b) / s, 0.25 * s)
    elif a >= e and a >= i:
        s = 2.0 * math.sqrt(1.0 + a - e - i)
        q = (0.25 * s, (b + d) / s, (c + g) / s, (h - f) / s)
    elif e >= i:
        s = 2.0 * math.sqrt(1.0 + e - a - i)
        q = ((b + d) / s, 0.25 * s, (f + h) / s, (c - g) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + i - a - e)
        q = ((c + g) / s, (f + h) / s, 0.25 * s, (d - b) / s)
    sign = -1.0 if q[3] < 0 else 1.0
    return dict(zip("xyzw", (sign * v for v in q)))


YAW_TOLERANCE = 1e-3  # rad: the tilt, and the departure from unit length, :func:`yaw` lets pass


def yaw(orientation: dict) -> float:
    """The rotation about z (rad, in (−π, π]) of a Foxglove quaternion that turns about z only.

    NaN for a quaternion with a non-finite (or null) component. ``ValueError`` for one that
    is not a rotation about z within ``YAW_TOLERANCE``:
    its length not 1, or tilted (turning about x or y too) by more than that angle (rad). A
    tilt that small changes the yaw by less than its square."""
    x, y, z, w = (float_or_nan(orientation[k]) for k in "xyzw")
    if not all(math.isfinite(v) for v in (x, y, z, w)):
        return math.nan  # a non-finite value: a sensor fault, as in a PlanarPose
    length = math.sqrt(x * x + y * y + z * z + w * w)
    if not abs(length - 1.0) <= YAW_TOLERANCE:
        raise ValueError(f"orientation {orientation!r} is not a unit quaternion (length {length!r})")
    tilt = 2.0 * math.atan2(math.hypot(x, y), math.hypot(z, w))
    if tilt > YAW_TOLERANCE:
        raise ValueError(f"orientation {orientation!r} is not a rotation about z (tilted by {tilt:.3g} rad; "
                         f"at most {YAW_TOLERANCE} rad)")
    return 2.0 * math.atan2(z, w)


def encode(message: dict) -> bytes:
    """The JSON bytes of a message (float64 round-trips exactly; no NaN: see :func:`xy`)."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
