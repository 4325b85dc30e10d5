"""A live view of the running estimate in the Foxglove app, over the Foxglove SDK's WebSocket
server (``pip install "jaxpush[view]"``: the ``foxglove-sdk`` package, Foxglove's maintained
SDK for live views; open the app on ``ws://127.0.0.1:8765`` to look).

:class:`LiveView` publishes, from the estimator's thread, one tick of a live estimator
(:class:`jaxpush.live.Estimate`) at most ``display_hz`` times a second, as JSON messages with
the JSON Schemas of :mod:`jaxpush.io.schemas` and the same drawing as the MCAP logs'
display topics (:mod:`jaxpush.io.display`):

========================  ===========================  ==============================================
topic                     schema                       what
========================  ===========================  ==============================================
``/foxglove/scene``       ``foxglove.SceneUpdate``     the object's contour at the estimate with its
                                                       2σ x–y covariance ellipse (blue, entity
                                                       ``object_live``), the contour at the newest
                                                       tag frame (orange, entity ``tag``; deleted
                                                       when no frame came for ``TAG_HOLD_S``), the
                                                       fingers as cylinders with their forces as red
                                                       arrows, 2 cm per N (entity ``fingers``)
``/estimate/live``        ``jaxpush.PlanarEstimate``   the pose (x m, y m, θ rad, unwrapped), its
                                                       covariance (m², m·rad, rad²) and ``fresh``
``/foxglove/estimate``    ``foxglove.PoseInFrame``     the pose (a quaternion about z)
``/foxglove/tf``          ``foxglove.FrameTransforms`` ``world`` → ``object_live``
========================  ===========================  ==============================================

Frames: ``world`` (the table: x, y on it, z up). Message timestamps are the estimate's ``t``
(s, the estimator's clock) in integer nanoseconds; log times are the wall clock (the SDK's).
The pose topics are left out on a tick whose pose is not finite.
"""

from __future__ import annotations

import collections
import logging
import math
import socket
import threading
import time

import numpy as np

try:
    import foxglove
except ImportError as error:  # an optional dependency
    raise ImportError('jaxpush.live.view needs the Foxglove SDK (foxglove-sdk 0.30): pip install "jaxpush[view]" '
                      '(or pip install "foxglove-sdk>=0.30,<0.31")') from error

from jaxpush.io import display as D
from jaxpush.io import schemas as S
from jaxpush.io import topics

__all__ = ["LiveView", "SCENE", "ESTIMATE", "POSE", "TF", "TOPICS", "OBJECT_FRAME", "TAG_HOLD_S", "CLOSE_TIMEOUT_S"]

SCENE, ESTIMATE, POSE, TF = topics.foxglove("scene"), topics.LIVE_ESTIMATE, topics.foxglove("estimate"), topics.foxglove("tf")
TOPICS = {SCENE: "foxglove.SceneUpdate", ESTIMATE: "jaxpush.PlanarEstimate", POSE: "foxglove.PoseInFrame",
          TF: "foxglove.FrameTransforms"}  # topic -> schema name
OBJECT_FRAME = "object_live"  # the frame of the estimated object (/foxglove/tf)
TAG_HOLD_S = 0.25  # the tag's contour stays this long (s, estimate time) after its newest frame
CLOSE_TIMEOUT_S = 2.0  # close() waits this long (s) for the server to stop
_SKIPPED_KEPT = 64  # skipped ticks looked back on for a tag frame when publishing
_log = logging.getLogger(__name__)


def _freed(host: str, port: int, deadline: float) -> bool:
    """Whether ``host``:``port`` can be bound again (its listener gone) before the monotonic
    ``deadline``: the SDK's stop returns before its listener is dropped (about a millisecond)."""
    family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    while True:
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # the closed connections' TIME_WAIT
            try:
                probe.bind(address)
                return True
            except OSError:
                if time.monotonic() > deadline:
                    return False
        time.sleep(1e-3)


class LiveView:
    """Foxglove WebSocket view of a live estimator: the estimate with its covariance ellipse,
    the newest tag frame, the fingers and their forces (topics, schemas and units: the
    module docstring).

    ``shape`` (:class:`jaxpush.Shape`, vertices (V, 2) m in the object frame) is the object
    drawn; ``finger_radius`` (m) the fingers'. The server listens on ``host``:``port``
    (``port=0``: a free port; :attr:`port` is the one bound) under ``name``; it starts here and
    runs on the SDK's own threads. :meth:`show` publishes at most ``display_hz`` ticks a second
    (wall clock; ``math.inf``: every tick); :meth:`close` (or leaving the ``with`` block) stops
    it. Raises ``ValueError`` for a bad ``finger_radius`` or ``display_hz`` and the SDK's
    ``RuntimeError`` when the port cannot be bound.

    Counters: :attr:`shown` (calls of :meth:`show`), :attr:`published` (ticks published),
    :attr:`errors` (ticks that failed to publish: logged, never raised).
    """

    def __init__(self, shape, *, finger_radius: float, host: str = "127.0.0.1", port: int = 8765,
                 name: str = "jaxpush", display_hz: float = 20.0):
        finger_radius, display_hz = float(finger_radius), float(display_hz)
        if not (math.isfinite(finger_radius) and finger_radius >= 0):
            raise ValueError(f"LiveView: finger_radius must be a finite length >= 0 (m); got {finger_radius}")
        if not display_hz > 0:
            raise ValueError(f"LiveView: display_hz must be > 0 (math.inf: every tick); got {display_hz}")
        self.shape, self.finger_radius, self.display_hz = shape, finger_radius, display_hz
        self._interval = 1.0 / display_hz
        self._context = foxglove.Context()  # our own: the channels are this server's alone
        self._channels = {topic: foxglove.Channel(
            topic, schema=foxglove.Schema(name=schema, encoding="jsonschema", data=S.schema_bytes(schema)),
            message_encoding="json", context=self._context) for topic, schema in TOPICS.items()}
        self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        self.port: int = self._server.port
        self._host, self.url = host, f"ws://{host}:{self.port}"
        self._lock = threading.Lock()  # a publish against close()
        self._closed = False
        self._next = -math.inf  # the wall clock of the next publish
        self._skipped = collections.deque(maxlen=_SKIPPED_KEPT)
        self._tag = None  # (t s, pose (3,)) of the newest tag frame seen
        self._tag_drawn = False
        self.shown = self.published = self.errors = 0

    def show(self, estimate) -> None:
        """Show one tick's ``estimate`` (a :class:`jaxpush.live.Estimate`: ``t`` s, ``pose`` (3,)
        (m, m, rad), ``covariance`` (3, 3), ``health`` (its ``fresh``), ``measurements`` of one
        tick: ``finger_pos`` (F, 2) m, ``finger_force`` (F, 2) N, ``vision_pose`` (3,),
        ``vision_valid``). Call it once per tick from one thread: a tick within
        ``1 / display_hz`` of the last published one is only kept (for its tag frame) and
        returns at once; a tick that fails to publish is counted in :attr:`errors` and logged,
        never raised; after :meth:`close` it does nothing."""
        self.shown += 1
        now = time.monotonic()
        if now < self._next:
            self._skipped.append(estimate)
            return
        self._next = max(self._next + self._interval, now)
        with self._lock:
            if self._closed:
                return
            try:
                self._publish(estimate)
                self.published += 1
            except Exception:  # the view must never stop the estimator
                self.errors += 1
                if self.errors == 1:
                    _log.warning("LiveView: a tick could not be shown (later failures are only counted in "
                                 "LiveView.errors)", exc_info=True)
            finally:
                self._skipped.clear()

    def _newest_tag(self, estimate):
        """The newest tag frame ``(t, pose)`` on ``estimate``'s tick or the ticks skipped before it."""
        for e in (estimate, *reversed(self._skipped)):
            m = e.measurements
            if bool(np.asarray(m.vision_valid)):
                return float(e.t), np.asarray(m.vision_pose, np.float64)
        return None

    def _publish(self, estimate):
        t = float(estimate.t)
        stamp = int(round(t * 1e9))
        pose = np.asarray(estimate.pose, np.float64)
        cov = None if estimate.covariance is None else np.asarray(estimate.covariance, np.float64)
        tag = self._newest_tag(estimate)
        if tag is not None and np.all(np.isfinite(tag[1])):
            self._tag = tag
        scene = self._channels[SCENE]
        if scene.has_sinks():  # build the scene only for someone looking
            m = estimate.measurements
            tag_pose = self._tag[1] if self._tag is not None and abs(t - self._tag[0]) <= TAG_HOLD_S else None
            entities = D.tick_entities(self.shape, self.finger_radius, stamp, pose, cov,
                                       np.asarray(m.finger_pos, np.float64), np.asarray(m.finger_force, np.float64),
                                       tag_pose)
            deletions = [] if tag_pose is not None or not self._tag_drawn else [
                {"timestamp": S.time(stamp), "type": 0, "id": D.TAG_ID}]  # type 0: the entity of that id
            scene.log(S.encode(D.scene_update(entities, deletions)))
            self._tag_drawn = tag_pose is not None
        if not np.all(np.isfinite(pose)):
            return
        health = estimate.health or {}
        for topic, message in ((ESTIMATE, lambda: S.planar_estimate(stamp, pose, cov, health.get("fresh", True))),
                               (POSE, lambda: D.pose_in_frame(stamp, pose)),
                               (TF, lambda: D.frame_transforms(stamp, pose, OBJECT_FRAME))):
            channel = self._channels[topic]
            if channel.has_sinks():
                channel.log(S.encode(message()))

    def close(self) -> None:
        """Close the channels and stop the server: clients are disconnected and, when it
        returns, the port is free. Idempotent. Waits at most ``CLOSE_TIMEOUT_S``: the SDK's stop
        waits until each client took its close frame, which a client that stopped reading (a
        frozen app) never does; then the stop is left to finish, and free the port, when that
        client goes (logged)."""
        with self._lock:  # after this, show() publishes nothing
            if self._closed:
                return
            self._closed = True
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        for channel in self._channels.values():
            channel.close()
        stopper = threading.Thread(target=self._server.stop, name="jaxpush-live-view-stop", daemon=True)
        stopper.start()
        stopper.join(CLOSE_TIMEOUT_S)
        if stopper.is_alive():
            _log.warning("LiveView.close: a client of %s does not read; the server stops, and frees the port, "
                         "when it goes", self.url)
        elif not _freed(self._host, self.port, deadline):
            _log.warning("LiveView.close: the server of %s stopped but its port is not free yet", self.url)

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else self.url
        return f"LiveView({state}, display_hz={self.display_hz}, shown={self.shown}, published={self.published})"
