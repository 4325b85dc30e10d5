"""Recording a live session to MCAP as it runs, and running it again offline.

:class:`Recorder` is a :class:`jaxpush.live.LiveEstimator` journal: the estimator hands it
every push and tick, in the order it handles them, and the recorder writes each one at once
(with its MCAP ``sequence`` number, in that order) beside every estimate published and every
message refused before it reached the estimator. So the file holds everything the session
received and published, and :func:`rerun` replays the same calls, in the same order, into a
fresh estimator: the estimates come out equal bit for bit (``tests/test_live.py``).

Channels (JSON, the log format's schemas, ``docs/log-format.md``): ``/fingers``, ``/tag``,
``/truth`` as received (MCAP ``log_time``: when it arrived, ``timestamp``: when it was
taken, both on the sender's clock); ``/live/tick`` (one message per tick, at its time);
``/estimate/live`` (``jaxpush.PlanarEstimate`` with the ``health`` record);
``/live/counted`` (a message refused, by the server (e.g. undecodable bytes) or by the
estimator (e.g. a NaN value), with the counter it went to and its bytes or its ``repr``,
base64). So the data channels hold only what the estimator kept. Metadata ``jaxpush.recording`` makes the file a log that
:func:`jaxpush.io.mcap.read` and ``jaxpush estimate`` read; ``jaxpush.live`` holds the
estimator's settings and parameters.
"""

from __future__ import annotations

import base64
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from jaxpush import params_file, shapes as _shapes
from jaxpush.io import schemas as S
from jaxpush.io import topics
from jaxpush.io.mcap import read_records
from jaxpush.live.estimator import Estimate, LiveEstimator
from jaxpush.params import Params

FINGERS, TAG, TRUTH = topics.FINGERS, topics.TAG, topics.TRUTH
TICK, ESTIMATE, COUNTED = topics.LIVE_TICK, topics.LIVE_ESTIMATE, topics.LIVE_COUNTED
CLOCK_JUMP = topics.LIVE_CLOCK_JUMP
FLUSH_S = 1.0  # the most of a session a crash can lose: the open chunk is closed and flushed this often
KEPT_BYTES = 1024  # of a refused message, this much is recorded (with its length)
_EXTRA_SCHEMAS = {
    "jaxpush.LiveTick": S.object_schema("jaxpush.LiveTick", "A tick of the live estimator at timestamp",
                                  timestamp=S.TIME, t={"type": "number"}),
    "jaxpush.CountedMessage": S.object_schema(
        "jaxpush.CountedMessage", "A message refused before it reached the estimator: the counter it went to "
        "and its first bytes", timestamp=S.TIME, counter={"type": "string"}, n={"type": "integer"},
        data={"type": "string", "contentEncoding": "base64"}, length={"type": "integer"}),
    "jaxpush.ClockJump": S.object_schema(
        "jaxpush.ClockJump", "The sender's clock jumped: every time the estimator held moved by delta (s)",
        timestamp=S.TIME, delta={"type": "number"}),
}
_CHANNELS = {FINGERS: "jaxpush.FingerSample", TAG: "jaxpush.PlanarPose", TRUTH: "jaxpush.PlanarPose",
             TICK: "jaxpush.LiveTick", ESTIMATE: "jaxpush.PlanarEstimate", COUNTED: "jaxpush.CountedMessage",
             CLOCK_JUMP: "jaxpush.ClockJump"}


def _ns(t) -> int:
    return max(0, int(round(float(t) * 1e9)))


def _planar(t, pose) -> dict:
    """A kept pose (3,) as a ``jaxpush.PlanarPose`` message, with ``t`` (s) exact."""
    return {**S.planar_pose(_ns(t), pose), "t": float(t)}


def _pose(m):
    return np.array([m["x"], m["y"], m["theta"]])


def estimate_message(e: Estimate) -> dict:
    """An estimate as its ``/estimate/live`` message (exact: floats as JSON round-trip)."""
    return {**S.planar_estimate(_ns(e.t), e.pose, np.asarray(e.covariance), e.health.get("fresh", True)),
            "t": float(e.t), "health": e.health}


class Recorder:
    """Writes a live session to ``path`` (``.mcap``) as it runs (module docstring).

    Pass it as the estimator's ``journal`` and call :meth:`published` with each estimate
    (the server does both); ``clock`` gives the arrival times (s, the estimator's clock);
    the other arguments are the estimator's, for :func:`rerun` (``extra_counters`` and
    ``queue_size`` too: the counters in the health record must come out the same).
    The session is written to :attr:`partial` (``<path>.<random>.partial`` beside ``path``)
    and :meth:`close` finishes it (its summary and index) and renames it to ``path``, so an
    existing file there stays whole until the new one is complete. Until then the writer
    closes its chunk and flushes it every :data:`FLUSH_S` seconds, so a session that ends
    without :meth:`close` (the process killed) leaves every message up to the last flush
    readable in :attr:`partial`: MCAP keeps messages in self-contained chunks, each written whole once
    closed, and :func:`jaxpush.io.mcap.read` and :func:`rerun` read the complete ones of a
    file that ends early.
    """

    def __init__(self, path, *, shape, params, finger_radius: float, num_fingers: int, size: int, iterations: int,
                 rate_hz: float, tags: str, pose0=None, clock=None, extra_counters=(), queue_size: int = 0,
                 name: str = "live"):
        self.path = Path(path)
        self.clock = clock
        self._lock = threading.Lock()
        self._sequence = self._log_ns = 0
        self._flushed = time.monotonic()
        # written beside the path until it is finished, then renamed over it: an existing file
        # there stays whole until then, and a session killed leaves its data in this one
        fd, partial = tempfile.mkstemp(dir=self.path.parent, prefix=f"{self.path.name}.", suffix=".partial")
        self.partial = Path(partial)
        self._file = os.fdopen(fd, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, enable_data_crcs=True)
        self._writer.start(profile="", library="jaxpush")
        self._channels = {}
        for topic, schema in _CHANNELS.items():
            data = json.dumps(_EXTRA_SCHEMAS[schema], sort_keys=True).encode() if schema in _EXTRA_SCHEMAS \
                else S.schema_bytes(schema)
            schema_id = self._writer.register_schema(name=schema, encoding="jsonschema", data=data)
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                  schema_id=schema_id)
        self._writer.add_metadata("jaxpush.recording", {
            "format_version": S.FORMAT_VERSION, "name": name, "shape": shape.name,
            "shape_vertices": json.dumps(np.asarray(shape.vertices).tolist()),
            "finger_radius": repr(float(finger_radius)), "num_fingers": str(int(num_fingers)), "epoch_ns": "0",
            "settings": json.dumps({"source": "jaxpush serve"})})
        self._writer.add_metadata("jaxpush.live", {
            "params": params_file.dumps(params_file.to_dict(params, shape=shape.name)), "size": str(int(size)),
            "iterations": str(int(iterations)), "rate_hz": repr(float(rate_hz)), "tags": tags,
            "num_fingers": str(int(num_fingers)), "extra_counters": json.dumps(list(extra_counters)),
            "queue_size": str(int(queue_size)),
            "pose0": json.dumps(None if pose0 is None else [float(v) for v in np.asarray(pose0).reshape(-1)])})
        self.closed = False
        self.error: str | None = None  # why writing failed (a full disk), in words, or None

    def _add(self, topic, message: dict, log_time: float | None = None):
        with self._lock:
            if self.closed or self.error is not None:
                return
            t = self.clock() if log_time is None else log_time
            # arrival order is the sequence order: log times never go back (the clock map moves)
            self._log_ns = max(_ns(t), self._log_ns)
            try:
                self._writer.add_message(self._channels[topic], log_time=self._log_ns, publish_time=self._log_ns,
                                         data=json.dumps(message).encode(), sequence=self._sequence)
                self._sequence += 1
                if time.monotonic() - self._flushed >= FLUSH_S:
                    self._writer.flush()  # the chunk closed and on disk: a crash loses at most FLUSH_S
                    self._flushed = time.monotonic()
            except OSError as error:
                self._failed(error)

    def _failed(self, error: OSError):
        """Writing failed (a full disk, a file size limit): said at once on stderr and kept in
        :attr:`error`; nothing more is written, and the estimator goes on."""
        self.error = f"writing {self.partial} failed: {error.strerror or error}"
        sys.stderr.write(f"jaxpush: recording stopped, {self.error}; the estimates go on, unrecorded from now "
                         f"(the file holds what was flushed before)\n")
        sys.stderr.flush()

    # -- the journal (called by the estimator, under its lock, in the order it handles them) --

    def finger(self, t, finger, position, force, dropped=None):
        if dropped:
            return self._dropped(dropped, FINGERS, t, finger, position, force)
        self._add(FINGERS, {"timestamp": S.time(_ns(t)), "t": float(t), "finger": int(finger),
                            "position": S.xy(position), "force": S.xy(force)})

    def tag(self, t_capture, pose, dropped=None):
        if dropped:
            return self._dropped(dropped, TAG, t_capture, pose)
        # its arrival on the mapped clock, never before its capture: the map's jitter (a median
        # of finger delays) must not make a log that says the frame came before it was taken
        self._add(TAG, _planar(t_capture, pose), log_time=max(float(self.clock()), float(t_capture)))

    def truth(self, t, pose, dropped=None):
        if dropped:
            return self._dropped(dropped, TRUTH, t, pose)
        self._add(TRUTH, _planar(t, pose))

    def tick(self, now):
        self._add(TICK, {"timestamp": S.time(_ns(now)), "t": float(now)}, log_time=now)

    def counted(self, counter: str, data: bytes | None, n: int = 1):
        """``n`` messages refused (``counter``: why), with the first :data:`KEPT_BYTES` bytes of
        one and its length (a flood of huge messages must not fill the disk)."""
        data = data or b""
        self._add(COUNTED, {"timestamp": S.time(_ns(self.clock())), "counter": counter, "n": int(n),
                            "data": base64.b64encode(data[:KEPT_BYTES]).decode(), "length": len(data)})

    def shifted(self, delta: float):
        """The sender's clock jumped: the estimator moved its times by ``delta`` (s)."""
        self._add(CLOCK_JUMP, {"timestamp": S.time(_ns(self.clock())), "delta": float(delta)})

    def _dropped(self, counter, topic, *args):
        """A push the estimator dropped: written as counted, with what it was."""
        self.counted(counter, repr((topic, *args)).encode(), 1)

    # -- output -------------------------------------------------------------------------

    def published(self, estimate: Estimate):
        """Write ``estimate`` (as published) to ``/estimate/live``."""
        self._add(ESTIMATE, estimate_message(estimate), log_time=estimate.t)

    def close(self):
        """Finish the file and rename it to :attr:`path` (idempotent); after a write failure
        (:attr:`error`) the session stays in :attr:`partial`, readable up to its last flush."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            if self.error is not None:  # the partial file stays, readable up to its last flush
                try:
                    self._file.close()
                except OSError:
                    pass
                return
            try:
                self._writer.finish()
            except OSError as error:
                self._failed(error)
                return
            finally:  # the file is closed whether or not the last write went through
                try:
                    self._file.close()
                except OSError as error:
                    if self.error is None:
                        self._failed(error)
            if self.error is not None:
                return
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(self.partial, 0o666 & ~mask)
            os.replace(self.partial, self.path)


def _messages(path):
    """The recording's metadata and its messages ``(sequence, topic, message)`` in sequence order
    (a recording cut short: those it holds whole, :func:`jaxpush.io.mcap.read_records`)."""
    records = read_records(path)
    messages = sorted(((m.sequence, c.topic, json.loads(m.data)) for _, c, m in records.messages), key=lambda m: m[0])
    return records.metadata, messages


def rerun(path) -> tuple[list[Estimate], list[dict]]:
    """Run a recording again: a fresh :class:`LiveEstimator` with the recorded settings gets
    the recorded pushes, counts and ticks in their order. Returns its estimates and the
    recorded ``/estimate/live`` messages (equal, bit for bit, for a complete recording; for
    one cut short, the estimates of what it holds, which equal the recorded ones up to the
    tick whose estimate came after the last flush)."""
    metadata, messages = _messages(path)
    recording, live = metadata["jaxpush.recording"], metadata["jaxpush.live"]
    name = recording["shape"]
    vertices = np.asarray(json.loads(recording["shape_vertices"]), np.float64)
    built_in = name in _shapes.names() and _shapes.same_vertices(_shapes.get(name).vertices, vertices)
    shape = _shapes.get(name) if built_in else _shapes.polygon(vertices, name)  # the recorded vertices win
    params = Params.from_dict(json.loads(live["params"]), str(path), shape=shape)
    pose0 = json.loads(live["pose0"])
    counters = json.loads(live["extra_counters"])
    estimator = LiveEstimator(shape, params, num_fingers=int(live["num_fingers"]), size=int(live["size"]),
                              iterations=int(live["iterations"]), rate_hz=float(live["rate_hz"]), tags=live["tags"],
                              pose0=None if pose0 is None else np.asarray(pose0), extra_counters=counters,
                              queue_size=int(live["queue_size"]))
    estimates, recorded = [], []
    for _, topic, m in messages:
        if topic == FINGERS:
            estimator.push_finger(m["t"], m["finger"], S.from_xy(m["position"]), S.from_xy(m["force"]))
        elif topic == TAG:
            estimator.push_tag(m["t"], _pose(m))
        elif topic == TRUTH:
            estimator.push_truth(m["t"], _pose(m))
        elif topic == COUNTED:
            estimator.count(m["counter"], n=m["n"])
        elif topic == CLOCK_JUMP:
            estimator.shift_clock(m["delta"])
        elif topic == TICK:
            e = estimator.tick(m["t"])
            if e is not None:
                estimates.append(e)
        elif topic == ESTIMATE:
            recorded.append(m)
    return estimates, recorded


def same(estimates: list[Estimate], recorded: list[dict]) -> bool:
    """Whether :func:`rerun`'s estimates equal the recorded ones exactly (pose, covariance,
    health, time)."""
    if len(estimates) != len(recorded):
        return False
    for e, m in zip(estimates, recorded):
        again = json.loads(json.dumps(estimate_message(e)))
        if again != m:
            return False
    return True


__all__ = ["Recorder", "rerun", "same", "estimate_message"]
