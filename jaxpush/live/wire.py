"""The wire schema of ``jaxpush serve`` (``docs/wire.md``): one JSON object per ZeroMQ
message, the fields of the log format's messages (:mod:`jaxpush.io.schemas`) plus the
schema ``version`` and the ``topic``.

Sensor messages (to the server's PULL socket)::

    {"version": 1, "topic": "/fingers", "timestamp": {"sec": 12, "nsec": 500000000},
     "finger": 0, "position": {"x": 0.10, "y": -0.02}, "force": {"x": 0.0, "y": 1.5}}
    {"version": 1, "topic": "/tag",   "timestamp": {...}, "frame_id": "world", "x": 0.1, "y": 0.0, "theta": 0.3}
    {"version": 1, "topic": "/truth", "timestamp": {...}, "frame_id": "world", "x": 0.1, "y": 0.0, "theta": 0.3}

``timestamp`` is when the sample was taken (a tag frame's *capture* time) on the sender's
clock; ``position``/``force`` may be null (the finger's last value is kept), numbers null
mean not finite. Estimates (from the server's PUB socket) are ``jaxpush.PlanarEstimate``
messages on topic ``/estimate/live`` with ``"health"``: the estimator's health record and
counters. Lengths m, angles rad, forces N.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from jaxpush.io import schemas as S
from jaxpush.io import topics

VERSION = 1
FINGERS, TAG, TRUTH, ESTIMATE = topics.FINGERS, topics.TAG, topics.TRUTH, topics.LIVE_ESTIMATE
SENSOR_TOPICS = topics.SENSORS
# why a message was refused: the counter each kind of refusal goes to
REASONS = ("wire_garbage", "wire_unknown_version", "wire_unknown_topic", "wire_bad_fields")


class WireError(ValueError):
    """A message that is not a sensor message of this schema version; ``reason`` is one of
    :data:`REASONS`."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclasses.dataclass(frozen=True)
class Message:
    """One decoded sensor message: ``topic``, ``t`` (s on the sender's clock), and the
    ``finger`` index with ``position``/``force`` ((2,) or None) for ``/fingers``, or the
    ``pose`` (3,) for ``/tag`` and ``/truth`` (non-finite values as NaN)."""

    topic: str
    t: float
    finger: int | None = None
    position: np.ndarray | None = None
    force: np.ndarray | None = None
    pose: np.ndarray | None = None


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


def _stamp(seconds: float) -> dict:
    return S.time(_ns(seconds))


def finger(t: float, index: int, position=None, force=None) -> bytes:
    """A ``/fingers`` message: finger ``index`` at ``t`` (s), ``position``/``force`` (2,) or None."""
    return _encode({"topic": FINGERS, "timestamp": _stamp(t), "finger": int(index), "position": S.xy(position),
                    "force": S.xy(force)})


def pose(topic: str, t: float, value) -> bytes:
    """A ``/tag`` (``t``: capture time, s) or ``/truth`` message with ``value`` (3,) (m, m, rad)."""
    return _encode({"topic": topic, **S.planar_pose(_ns(t), value)})


def estimate(t: float, value, covariance, fresh: bool, health: dict) -> bytes:
    """An ``/estimate/live`` message: pose (3,) and covariance (3, 3) at ``t`` (s), with health."""
    return _encode({"topic": ESTIMATE, **S.planar_estimate(_ns(t), value, np.asarray(covariance), fresh),
                    "health": health})


def _encode(fields: dict) -> bytes:
    return json.dumps({"version": VERSION, **fields}, allow_nan=False).encode()


def _number(fields, key) -> float:
    value = fields[key]
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WireError("wire_bad_fields", f"{key!r} is not a number")
    return float(value)


def _vector(fields, key):
    value = fields.get(key)
    if value is None:
        return None
    if not isinstance(value, dict):
        raise WireError("wire_bad_fields", f"{key!r} is not an object with x and y")
    return np.array([_number(value, "x"), _number(value, "y")])


def _time(fields) -> float:
    stamp = fields["timestamp"]
    if not isinstance(stamp, dict) or not all(isinstance(stamp.get(k), int) and not isinstance(stamp.get(k), bool)
                                              for k in ("sec", "nsec")):
        raise WireError("wire_bad_fields", "'timestamp' is not {sec, nsec} integers")
    return stamp["sec"] + stamp["nsec"] * 1e-9


def decode(data: bytes) -> Message:
    """The sensor :class:`Message` in ``data``; raises :class:`WireError` for anything else."""
    try:
        fields = json.loads(data)
    except (UnicodeDecodeError, ValueError, TypeError, RecursionError):
        raise WireError("wire_garbage", "not a JSON message") from None
    if not isinstance(fields, dict):
        raise WireError("wire_garbage", "not a JSON object")
    if fields.get("version") != VERSION:
        raise WireError("wire_unknown_version", f"schema version {fields.get('version')!r} (this server: {VERSION})")
    topic = fields.get("topic")
    if topic not in SENSOR_TOPICS:
        raise WireError("wire_unknown_topic", f"topic {topic!r}")
    try:
        t = _time(fields)
        if topic == FINGERS:
            index = fields["finger"]
            if isinstance(index, bool) or not isinstance(index, int):
                raise WireError("wire_bad_fields", "'finger' is not an integer")
            return Message(topic, t, finger=index, position=_vector(fields, "position"), force=_vector(fields, "force"))
        return Message(topic, t, pose=np.array([_number(fields, k) for k in ("x", "y", "theta")]))
    except KeyError as missing:
        raise WireError("wire_bad_fields", f"no field {missing}") from None
    except OverflowError:  # an integer too large for a float (hundreds of digits)
        raise WireError("wire_bad_fields", "a number too large for a float") from None
